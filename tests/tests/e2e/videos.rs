//! Videos of walks: a navigation recorded with a video takes the same steps, to the bit, as
//! the same navigation without; its MP4 is listed with the agent, downloads checked against
//! its sha256 and decodes with a real decoder (PyAV's FFmpeg) to the frame count, size and
//! length it claims; an exploration's video is listed under its operation; the CLI writes
//! one with `--video`; bad options are refused with the field to fix.

use std::ffi::OsStr;

use hrl_client::{BlockingClient, ClientError, builtin_arena, proto};
use hrl_tests::{TestServer, python, repo_root};

/// Frames, size, duration, codec and pixel format of an MP4 as FFmpeg (PyAV) decodes it.
const DECODE: &str = r#"
import json, sys, av
with av.open(sys.argv[1]) as f:
    s = f.streams.video[0]
    frames = sum(1 for _ in f.decode(s))
    print(json.dumps({
        "frames": frames, "width": s.codec_context.width, "height": s.codec_context.height,
        "codec": s.codec_context.name, "pix_fmt": s.codec_context.pix_fmt,
        "duration": float(s.duration * s.time_base), "fps": float(s.average_rate),
    }))
"#;

fn decode(path: &std::path::Path) -> anyhow::Result<serde_json::Value> {
    let repo = repo_root();
    let out = python(
        &[OsStr::new("-c"), OsStr::new(DECODE), path.as_os_str()],
        &repo,
        &[],
    )?
    .ok()?;
    Ok(serde_json::from_str(
        out.stdout.lines().last().unwrap_or(""),
    )?)
}

fn server() -> anyhow::Result<TestServer> {
    TestServer::builder()
        .config(serde_json::json!({
            "libraries": { "import_dirs": [repo_root().join("assets/libraries")] },
            "agents": { "max_video_frames": 500 }
        }))
        .start()
}

fn agent(client: &BlockingClient) -> anyhow::Result<proto::Agent> {
    let env = client.create_environment(proto::CreateEnvironmentRequest {
        arena: Some(builtin_arena("antmaze-umaze")),
        gear: 150,
        seed: 5,
        ..Default::default()
    })?;
    Ok(client.create_agent("gear150", &env.id, "")?)
}

fn video(camera: &str, width: u32, height: u32, stride: u32) -> proto::VideoOptions {
    proto::VideoOptions {
        camera: camera.to_owned(),
        width,
        height,
        fps: 20,
        stride,
        no_overlay: false,
    }
}

fn navigate(agent: &str, steps: u64, video: Option<proto::VideoOptions>) -> proto::NavigateRequest {
    proto::NavigateRequest {
        agent_id: agent.to_owned(),
        goal_x: 0.0,
        goal_y: 4.0,
        max_steps: steps,
        direct: true,
        video,
    }
}

fn rpc_code<T: std::fmt::Debug>(r: Result<T, ClientError>) -> (tonic::Code, String) {
    match r {
        Err(ClientError::Rpc { code, message }) => (code, message),
        other => panic!("expected an RPC error, got {other:?}"),
    }
}

#[test]
fn a_recorded_navigation_takes_the_same_steps_and_its_video_decodes() -> anyhow::Result<()> {
    let server = server()?;
    let client = BlockingClient::connect(&server.url())?;
    let (plain, filmed) = (agent(&client)?, agent(&client)?);
    let steps = 120;
    let without = client.navigate(navigate(&plain.id, steps, None), |_| {})?;
    let stride = 3;
    let with = client.navigate(
        navigate(&filmed.id, steps, Some(video("top", 320, 240, stride))),
        |_| {},
    )?;
    assert!(without.result.video.is_none());
    assert_eq!(without.steps.len(), with.steps.len());
    for (a, b) in without.steps.iter().zip(&with.steps) {
        assert!(
            a.x.to_bits() == b.x.to_bits() && a.y.to_bits() == b.y.to_bits(),
            "step {}: ({}, {}) without a video, ({}, {}) with one",
            a.step,
            a.x,
            a.y,
            b.x,
            b.y
        );
    }
    let v = with.result.video.clone().expect("the navigation's video");
    let taken = with.result.steps;
    assert_eq!(v.frames, 1 + taken / u64::from(stride), "{v:?}");
    assert_eq!(
        (v.width, v.height, v.fps, v.camera.as_str()),
        (320, 240, 20, "top")
    );
    assert_eq!(
        (v.source.as_str(), v.agent_id.as_str()),
        ("navigate", filmed.id.as_str())
    );
    assert!(
        v.overlay && v.size_bytes > 0 && v.sha256.len() == 64,
        "{v:?}"
    );

    let dir = tempfile::tempdir()?;
    let file = dir.path().join("nav.mp4");
    let got = client.download_video(&v.id, &file)?;
    assert_eq!(got, v);
    let decoded = decode(&file)?;
    assert_eq!(decoded["frames"].as_u64(), Some(v.frames), "{decoded}");
    assert_eq!(
        (decoded["width"].as_u64(), decoded["height"].as_u64()),
        (Some(320), Some(240)),
        "{decoded}"
    );
    assert_eq!(decoded["codec"], "h264", "{decoded}");
    assert_eq!(decoded["pix_fmt"], "yuv420p", "{decoded}");
    assert_eq!(decoded["fps"], 20.0, "{decoded}");
    let duration = decoded["duration"].as_f64().unwrap_or(0.0);
    assert!(
        (duration - v.frames as f64 / 20.0).abs() < 1e-6,
        "{decoded} vs {v:?}"
    );

    // Listed with its agent, not with the other; deleted with DeleteVideo.
    assert_eq!(client.list_videos(&filmed.id, "", "")?, vec![v.clone()]);
    assert!(client.list_videos(&plain.id, "", "")?.is_empty());
    client.delete_video(&v.id)?;
    let (code, msg) = rpc_code(client.download_video(&v.id, &file));
    assert_eq!(code, tonic::Code::NotFound, "{msg}");
    assert!(msg.contains(&v.id), "{msg}");
    server.assert_serving()
}

#[test]
fn explorations_record_videos_and_bad_options_name_the_field() -> anyhow::Result<()> {
    let server = server()?;
    let client = BlockingClient::connect(&server.url())?;
    let a = agent(&client)?;
    let op = client.explore_with(proto::ExploreRequest {
        agent_id: a.id.clone(),
        budget: 150,
        video: Some(video("top", 160, 160, 5)),
    })?;
    let op = client.wait_operation(&op.id, |_| {})?;
    assert_eq!(
        op.state,
        proto::OperationState::Succeeded as i32,
        "{:?}",
        op.error
    );
    let result: serde_json::Value = serde_json::from_str(&op.result_json)?;
    let listed = client.list_videos("", &op.id, "")?;
    assert_eq!(listed.len(), 1, "{listed:?}");
    let v = &listed[0];
    assert_eq!(result["video_id"], v.id.as_str(), "{result}");
    assert_eq!(
        (v.source.as_str(), v.operation_id.as_str()),
        ("explore", op.id.as_str())
    );
    assert_eq!(v.frames, 1 + 150 / 5);

    // Bad options: the field and what fits.
    let bad = |options: proto::VideoOptions, budget: u64| {
        rpc_code(client.explore_with(proto::ExploreRequest {
            agent_id: a.id.clone(),
            budget,
            video: Some(options),
        }))
    };
    let (code, msg) = bad(video("top", 161, 160, 5), 100);
    assert_eq!(code, tonic::Code::InvalidArgument, "{msg}");
    assert!(msg.contains("video.width") && msg.contains("even"), "{msg}");
    let (code, msg) = bad(video("top", 160, 160, 1), 10_000);
    assert_eq!(code, tonic::Code::InvalidArgument, "{msg}");
    assert!(
        msg.contains("agents.max_video_frames (500)") && msg.contains("stride of at least 21"),
        "{msg}"
    );
    let (code, msg) = bad(video("top", 4096, 160, 5), 100);
    assert_eq!(code, tonic::Code::ResourceExhausted, "{msg}");
    assert!(msg.contains("limits.max_frame_width"), "{msg}");
    // An unknown camera ends the navigation before its first step.
    let (code, msg) = rpc_code(client.navigate(
        navigate(&a.id, 20, Some(video("nope", 160, 160, 1))),
        |_| {},
    ));
    assert_eq!(code, tonic::Code::InvalidArgument, "{msg}");
    assert!(msg.contains("no camera \"nope\""), "{msg}");

    // The CLI: --video writes the MP4, `hrl video list` shows it.
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("cli.mp4");
    let file_arg = file.to_string_lossy().into_owned();
    server
        .hrl(&[
            "agent",
            "navigate",
            &a.id,
            "--goal",
            "0,4",
            "--max-steps",
            "30",
            "--direct",
            "--video",
            &file_arg,
            "--video-size",
            "160x128",
            "--stride",
            "3",
        ])?
        .ok()?;
    let decoded = decode(&file)?;
    assert_eq!(decoded["frames"].as_u64(), Some(1 + 30 / 3), "{decoded}");
    let out = server
        .hrl(&["--json", "video", "list", "--agent", &a.id])?
        .ok()?;
    let list: serde_json::Value = serde_json::from_str(&out.stdout)?;
    assert_eq!(list["videos"].as_array().map(Vec::len), Some(2), "{list}");
    // Deleting the agent deletes its videos.
    client.delete_agent(&a.id)?;
    assert!(client.list_videos(&a.id, "", "")?.is_empty());
    server.assert_serving()
}

/// A batch spec's `"video"` films the runs it names: one video per filmed run, listed with
/// its batch and run index, covering the run's steps, decoding to its frame count; bad video
/// options and unknown runs are refused at submit; deleting the batch deletes its videos.
#[test]
fn batch_runs_are_filmed_as_their_spec_asks() -> anyhow::Result<()> {
    let server = server()?;
    let client = BlockingClient::connect(&server.url())?;
    let run = |seed: u64| crate::batches::free_space(seed, 40);
    let spec = |video: serde_json::Value| {
        serde_json::json!({ "library": "gear150", "runs": [run(0), run(1)], "video": video })
            .to_string()
    };
    let filmed = serde_json::json!({ "camera": "track", "width": 160, "height": 128,
                                     "fps": 25, "stride": 4, "runs": [1] });
    let id = client.submit_batch(&spec(filmed))?.id;
    let batch = client.wait_batch(&id, |_| {})?;
    assert_eq!(
        batch.state,
        proto::BatchState::Succeeded as i32,
        "{batch:?}"
    );
    let videos = client.list_videos("", "", &id)?;
    assert_eq!(videos.len(), 1, "only run 1 is filmed: {videos:?}");
    let v = &videos[0];
    let steps = batch.runs[1].env_steps;
    assert!(steps > 0, "{batch:?}");
    assert_eq!(
        (
            v.source.as_str(),
            v.batch_id.as_str(),
            v.run_index,
            v.agent_id.as_str()
        ),
        ("run", id.as_str(), 1, "")
    );
    assert_eq!(
        (v.camera.as_str(), v.width, v.height, v.fps),
        ("track", 160, 128, 25)
    );
    assert!(!v.overlay, "{v:?}");
    assert_eq!((v.env_steps, v.frames), (steps, 1 + steps / 4), "{v:?}");
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("run.mp4");
    client.download_video(&v.id, &file)?;
    let decoded = decode(&file)?;
    assert_eq!(decoded["frames"].as_u64(), Some(v.frames), "{decoded}");
    assert_eq!(decoded["fps"], 25.0, "{decoded}");

    // Bad options name the spec's field; a filmed run must exist.
    for (video, needles) in [
        (
            serde_json::json!({ "width": 161 }),
            &["spec_json.video.width", "even"][..],
        ),
        (
            serde_json::json!({ "runs": [2] }),
            &["spec_json.video.runs", "run 2 does not exist"][..],
        ),
        (
            serde_json::json!({ "colour": true }),
            &["spec_json.video", "colour"][..],
        ),
    ] {
        let (code, msg) = rpc_code(client.submit_batch(&spec(video)));
        assert_eq!(code, tonic::Code::InvalidArgument, "{msg}");
        assert!(needles.iter().all(|n| msg.contains(n)), "{msg}");
    }
    client.delete_batch(&id)?;
    assert!(client.list_videos("", "", &id)?.is_empty());
    server.assert_serving()
}
