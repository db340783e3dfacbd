//! RenderEnvironment: PNG and raw frames through the client, the CLI and grpcurl, clear errors
//! for bad requests, and a server without EGL that says what to install and keeps serving.

use hrl_client::{BlockingClient, builtin_arena, proto};
use hrl_tests::TestServer;

fn create(client: &BlockingClient, arena: &str) -> anyhow::Result<String> {
    Ok(client
        .create_environment(proto::CreateEnvironmentRequest {
            arena: Some(builtin_arena(arena)),
            gear: 150,
            seed: 4,
            ..Default::default()
        })?
        .id)
}

fn request(id: &str, camera: &str, width: u32, height: u32) -> proto::RenderEnvironmentRequest {
    proto::RenderEnvironmentRequest {
        id: id.to_owned(),
        camera: camera.to_owned(),
        width,
        height,
        format: proto::FrameFormat::Png as i32,
        depth: false,
        goal: Vec::new(),
    }
}

fn decode_png(bytes: &[u8]) -> anyhow::Result<(u32, u32, Vec<u8>)> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info()?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut buf)?;
    anyhow::ensure!(info.color_type == png::ColorType::Rgb, "not RGB");
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

#[test]
fn frames_come_as_png_or_rgb_and_change_nothing() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let client = BlockingClient::connect(&server.url())?;
    let id = create(&client, "cross")?;
    client.step(&id, vec![vec![0.3; 8]; 5], false, true)?;
    let before = client.get_environment_state(&id)?;

    let png = client.render_environment(request(&id, "top", 160, 120))?;
    assert_eq!(
        (png.width, png.height, png.camera.as_str()),
        (160, 120, "top")
    );
    assert_eq!(png.episode_steps, 5);
    let (w, h, pixels) = decode_png(&png.data)?;
    assert_eq!((w, h), (160, 120));
    let raw = client.render_environment(proto::RenderEnvironmentRequest {
        format: proto::FrameFormat::Rgb8 as i32,
        depth: true,
        ..request(&id, "top", 160, 120)
    })?;
    assert_eq!(
        raw.data, pixels,
        "the PNG holds the same pixels as the raw frame"
    );
    assert_eq!(raw.depth.len(), 160 * 120 * 4);
    // A goal is drawn into the same picture, and changes nothing else.
    let with_goal = client.render_environment(proto::RenderEnvironmentRequest {
        format: proto::FrameFormat::Rgb8 as i32,
        goal: vec![2.0, 1.0],
        ..request(&id, "top", 160, 120)
    })?;
    let changed = with_goal
        .data
        .chunks(3)
        .zip(raw.data.chunks(3))
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        (10..160 * 120 / 4).contains(&changed),
        "the goal ball changed {changed} pixels"
    );
    assert_eq!(with_goal.episode_steps, png.episode_steps);
    // Defaults: Gymnasium's camera at Gymnasium's 480 x 480.
    let default = client.render_environment(proto::RenderEnvironmentRequest {
        format: proto::FrameFormat::Rgb8 as i32,
        ..request(&id, "", 0, 0)
    })?;
    assert_eq!((default.width, default.height), (480, 480));
    assert_eq!(default.camera, "gymnasium");
    assert_eq!(default.data.len(), 480 * 480 * 3);
    assert!(
        default.data.iter().any(|&b| b != default.data[0]),
        "a blank frame"
    );
    // Rendering neither steps nor moves the ant.
    assert_eq!(client.get_environment_state(&id)?, before);

    // The CLI writes the PNG.
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("frame.png");
    let cli = server.hrl(&[
        "env",
        "render",
        &id,
        "--camera",
        "track",
        "--width",
        "64",
        "--height",
        "48",
        "--out",
        out.to_str().unwrap_or_default(),
    ])?;
    let cli = cli.ok()?;
    assert!(cli.stdout.contains("64x48, camera track"), "{cli}");
    assert_eq!(decode_png(&std::fs::read(&out)?)?.0, 64);
    server.assert_serving()
}

#[test]
fn bad_render_requests_say_what_to_fix() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let client = BlockingClient::connect(&server.url())?;
    let id = create(&client, "free")?;
    let cases = [
        (
            request(&id, "top", 5000, 10),
            tonic::Code::ResourceExhausted,
            "limits.max_frame_width",
        ),
        (
            request(&id, "top", 10, 1025),
            tonic::Code::ResourceExhausted,
            "limits.max_frame_height",
        ),
        (
            request(&id, "overhead", 10, 10),
            tonic::Code::InvalidArgument,
            "gymnasium, track, top",
        ),
        (
            request(&id, "a\u{7}b", 10, 10),
            tonic::Code::InvalidArgument,
            "camera",
        ),
        (
            proto::RenderEnvironmentRequest {
                format: 9,
                ..request(&id, "top", 10, 10)
            },
            tonic::Code::InvalidArgument,
            "FRAME_FORMAT_PNG",
        ),
        (
            proto::RenderEnvironmentRequest {
                goal: vec![f64::NAN, 0.0],
                ..request(&id, "top", 10, 10)
            },
            tonic::Code::InvalidArgument,
            "goal",
        ),
        (
            request("env-nope", "top", 10, 10),
            tonic::Code::NotFound,
            "env-nope",
        ),
    ];
    for (req, code, says) in cases {
        let e = client.render_environment(req).expect_err("refused");
        assert_eq!(e.code(), Some(code), "{e}");
        assert!(e.to_string().contains(says), "{e}");
    }
    client.delete_environment(&id)?;
    let e = client
        .render_environment(request(&id, "top", 10, 10))
        .expect_err("deleted");
    assert_eq!(e.code(), Some(tonic::Code::NotFound), "{e}");
    server.assert_serving()
}

#[test]
fn grpcurl_renders_a_png() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let client = BlockingClient::connect(&server.url())?;
    let id = create(&client, "cross")?;
    let body = serde_json::json!({ "id": id, "camera": "top", "width": 32, "height": 24 });
    let out = server
        .grpcurl(&[
            "-d",
            &body.to_string(),
            &server.addr(),
            "hrl.v1.EnvironmentService/RenderEnvironment",
        ])?
        .ok()?;
    let frame = out.json()?;
    assert_eq!(frame["width"], 32, "{out}");
    let data = frame["data"].as_str().unwrap_or_default();
    // grpcurl prints bytes as base64; a PNG starts with \x89PNG, "iVBORw0KGgo" in base64.
    assert!(data.starts_with("iVBORw0KGgo"), "{out}");
    Ok(())
}

#[test]
fn without_egl_rendering_names_the_packages_and_the_server_stays_up() -> anyhow::Result<()> {
    // glvnd finds no EGL vendor library: what a machine without Mesa's EGL looks like.
    let server = TestServer::builder()
        .env(
            "__EGL_VENDOR_LIBRARY_FILENAMES",
            "/nonexistent/egl_vendor.json",
        )
        .start()?;
    let client = BlockingClient::connect(&server.url())?;
    let id = create(&client, "free")?;
    for _ in 0..2 {
        let e = client
            .render_environment(request(&id, "top", 32, 32))
            .expect_err("no EGL");
        assert_eq!(e.code(), Some(tonic::Code::FailedPrecondition), "{e}");
        assert!(
            e.to_string().contains("libegl1") && e.to_string().contains("libgl1-mesa-dri"),
            "{e}"
        );
    }
    // Everything else still works on that environment.
    client.step(&id, vec![vec![0.0; 8]; 3], false, true)?;
    server.assert_serving()
}

#[test]
fn steps_bring_frames_every_n_steps() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let client = BlockingClient::connect(&server.url())?;
    let id = create(&client, "cross")?;
    let render = |every, width| proto::RenderOptions {
        camera: "track".into(),
        width,
        height: 48,
        every,
        format: proto::FrameFormat::Png as i32,
    };
    let mut step = hrl_client::step_request(&id, vec![vec![0.2; 8]; 20], false, true);
    step.render = Some(render(5, 64));
    let out = client.step_environment(step.clone())?;
    let steps: Vec<u64> = out.frames.iter().map(|f| f.episode_steps).collect();
    assert_eq!(steps, [5, 10, 15, 20]);
    for f in &out.frames {
        assert_eq!(decode_png(&f.data)?.0, 64);
        assert_eq!(f.camera, "track");
    }
    // A frame after the batch equals the one rendered with its last step.
    let after = client.render_environment(request(&id, "track", 64, 48))?;
    assert_eq!(after.data, out.frames[3].data);
    // Too many pixels for one answer: refused before a step is taken.
    step.render = Some(render(1, 1024));
    step.actions = vec![
        proto::Action {
            values: vec![0.0; 8]
        };
        200
    ];
    let e = client.step_environment(step).expect_err("too many frames");
    assert_eq!(e.code(), Some(tonic::Code::ResourceExhausted), "{e}");
    assert!(e.to_string().contains("render.every"), "{e}");
    assert_eq!(client.get_environment_state(&id)?.episode_steps, 20);
    server.assert_serving()
}
