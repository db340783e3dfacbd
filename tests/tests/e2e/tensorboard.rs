//! TensorBoard: a library training and an exploration write event files that TensorBoard's
//! own reader (`tensorboard`'s EventAccumulator, from PyPI) reads back: each behaviour's
//! scalars in a run of its own at its steps, the exploration's counters at its environment steps, the last
//! values equal to the operation's own; a batch's finished runs each in a run with their
//! metrics. `hrl op tensorboard`, `hrl batch tensorboard` and `Client::download_tensorboard`
//! fetch them; deleting the operation or the batch deletes them.

use std::ffi::OsStr;
use std::path::Path;

use hrl_client::{BlockingClient, builtin_arena, proto};
use hrl_tests::{TestServer, python, repo_root};

/// Every scalar tag of the event files in a directory, with its (step, value) points.
const READ: &str = r#"
import json, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
acc.Reload()
print(json.dumps({t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}))
"#;

fn read(dir: &Path) -> anyhow::Result<serde_json::Value> {
    let out = python(
        &[OsStr::new("-c"), OsStr::new(READ), dir.as_os_str()],
        &repo_root(),
        &[],
    )?
    .ok()?;
    Ok(serde_json::from_str(
        out.stdout.lines().last().unwrap_or(""),
    )?)
}

/// The last value of `tag`, checking that its steps never go back.
fn last(scalars: &serde_json::Value, tag: &str) -> Option<f64> {
    let points = scalars[tag].as_array()?;
    let steps: Vec<u64> = points.iter().filter_map(|p| p[0].as_u64()).collect();
    assert!(
        steps.windows(2).all(|w| w[0] <= w[1]),
        "{tag}: steps {steps:?}"
    );
    points.last()?[1].as_f64()
}

#[test]
fn trainings_and_explorations_write_event_files_tensorboard_reads() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .config(serde_json::json!({
            "libraries": { "import_dirs": [repo_root().join("assets/libraries")] },
            "jobs": { "progress_persist_secs": 1 }
        }))
        .start()?;
    let client = BlockingClient::connect(&server.url())?;

    // A library training: per behaviour, at its own steps.
    let spec = hrl_tests::tiny_library_spec("tb", 2, 400, 400, 200);
    let op = client.train_library(&spec.to_string())?;
    let op = client.wait_operation(&op.id, |_| {})?;
    assert_eq!(op.state, proto::OperationState::Succeeded as i32, "{op:?}");
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("training");
    let out_arg = out.to_string_lossy().into_owned();
    server
        .hrl(&["op", "tensorboard", &op.id, "--out", &out_arg])?
        .ok()?;
    let progress = op.progress.clone().unwrap_or_default();
    assert_eq!(progress.behaviours.len(), 2, "{op:?}");
    // One TensorBoard run (directory) per behaviour, so that their curves overlay.
    for b in &progress.behaviours {
        let scalars = read(&out.join(&b.name))?;
        for what in ["episodes", "falls", "updates", "critic_loss", "actor_loss"] {
            assert!(scalars.get(what).is_some(), "{} {what}: {scalars}", b.name);
        }
        assert_eq!(
            last(&scalars, "updates"),
            Some(b.updates as f64),
            "{scalars}"
        );
        assert_eq!(
            last(&scalars, "episodes"),
            Some(b.episodes as f64),
            "{scalars}"
        );
        let steps = scalars["updates"].as_array().map_or(0, Vec::len);
        assert!(steps >= 2, "progress written as it went: {scalars}");
    }

    // An exploration: its counters at its environment steps.
    let env = client.create_environment(proto::CreateEnvironmentRequest {
        arena: Some(builtin_arena("antmaze-umaze")),
        gear: 150,
        seed: 3,
        ..Default::default()
    })?;
    let agent = client.create_agent("gear150", &env.id, "")?;
    let explore = client.explore(&agent.id, 1500)?;
    let explore = client.wait_operation(&explore.id, |_| {})?;
    assert_eq!(
        explore.state,
        proto::OperationState::Succeeded as i32,
        "{explore:?}"
    );
    let out = dir.path().join("explore");
    let files = client.download_tensorboard(&explore.id, &out)?;
    assert_eq!(files.len(), 1, "{files:?}");
    let scalars = read(&out)?;
    let counters = explore.progress.clone().unwrap_or_default().counters;
    for tag in [
        "nodes_visited",
        "frontier",
        "falls",
        "edges_blocked",
        "env_steps",
    ] {
        let want = counters.get(tag).copied();
        assert_eq!(last(&scalars, tag), want, "{tag}: {scalars}");
    }
    assert!(
        scalars["env_steps"]
            .as_array()
            .is_some_and(|p| p.len() >= 2 && p.iter().all(|p| p[0].as_f64() == p[1].as_f64())),
        "counters are written at their env_steps: {scalars}"
    );

    // A batch: each finished run in a run of its own, its metrics at its last step.
    let spec = serde_json::json!({ "library": "gear150",
        "runs": [crate::batches::free_space(0, 30), crate::batches::free_space(1, 30)] });
    let batch = client.submit_batch(&spec.to_string())?;
    let batch = client.wait_batch(&batch.id, |_| {})?;
    assert_eq!(
        batch.state,
        proto::BatchState::Succeeded as i32,
        "{batch:?}"
    );
    let out = dir.path().join("batch");
    let out_arg = out.to_string_lossy().into_owned();
    server
        .hrl(&["batch", "tensorboard", &batch.id, "--out", &out_arg])?
        .ok()?;
    let results = client.batch_results(&batch.id, false)?;
    for (i, run) in results.runs.iter().enumerate() {
        let scalars = read(&out.join(format!("{i:04}-free_space-s{}", run.seed)))?;
        let distance = run.metrics.get("normalised_distance").copied();
        let got = last(&scalars, "metrics/normalised_distance");
        assert_eq!(
            got,
            distance.map(|d| f64::from(d as f32)),
            "run {i}: {scalars}"
        );
        assert_eq!(
            scalars["falls"][0][0].as_u64(),
            Some(run.env_steps),
            "metrics at the run's last step: {scalars}"
        );
    }
    client.delete_batch(&batch.id)?;
    assert!(
        client
            .download_tensorboard(&batch.id, &dir.path().join("gone"))
            .is_err()
    );

    // Deleting the operation deletes its events.
    client.delete_operation(&explore.id)?;
    let gone = client.download_tensorboard(&explore.id, &dir.path().join("gone"));
    assert!(
        matches!(
            &gone,
            Err(hrl_client::ClientError::Rpc {
                code: tonic::Code::NotFound,
                ..
            })
        ),
        "{gone:?}"
    );
    server.assert_serving()
}
