//! Behaviour libraries and long-running operations, end to end: train a tiny library through
//! the CLI and watch it, list / show / evaluate / delete it, cancel a job, drive the services
//! with grpcurl, and `kill -9` the server mid-training to check that the job resumes from its
//! checkpoints on a restart with exact step counts.
//!
//! The specs are tiny (hidden [16, 16], a few hundred to a few thousand steps) so that the
//! whole file runs in well under a minute on two cores.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use hrl_client::{BlockingClient, ClientError, proto};
use hrl_tests::TestServer;
use serde_json::{Value, json};

/// TD3 updates a behaviour of [`hrl_tests::tiny_library_spec`] does in `total` steps: `update_every` of them at
/// every step t < total with t >= update_after and t a multiple of update_every.
fn expected_updates(total: u64) -> u64 {
    (0..total).filter(|t| *t >= 100 && t % 50 == 0).count() as u64 * 50
}

fn server(data_dir: Option<&Path>) -> anyhow::Result<TestServer> {
    let mut b = TestServer::builder().config(json!({ "jobs": { "workers": 2 } }));
    if let Some(dir) = data_dir {
        b = b.data_dir(dir);
    }
    b.start()
}

fn write_spec(dir: &tempfile::TempDir, spec: &Value) -> anyhow::Result<String> {
    let p = dir.path().join("spec.json");
    std::fs::write(&p, serde_json::to_vec_pretty(spec)?)?;
    Ok(p.to_string_lossy().into_owned())
}

fn str_of<'a>(v: &'a Value, key: &str) -> anyhow::Result<&'a str> {
    v[key]
        .as_str()
        .ok_or_else(|| anyhow::anyhow!("{key} is not a string in {v}"))
}

fn rpc_code<T: std::fmt::Debug>(r: Result<T, ClientError>) -> (tonic::Code, String) {
    match r {
        Err(ClientError::Rpc { code, message }) => (code, message),
        other => panic!("expected an RPC error, got {other:?}"),
    }
}

#[test]
fn cli_train_watch_list_show_evaluate_delete() -> anyhow::Result<()> {
    let server = server(None)?;
    let dir = tempfile::tempdir()?;
    let spec = write_spec(
        &dir,
        &hrl_tests::tiny_library_spec("tiny", 2, 400, 100, 100),
    )?;

    let op = server
        .hrl(&["--json", "behaviours", "train", "--spec", &spec, "--watch"])?
        .ok()?
        .json()?;
    assert_eq!(op["state"], "SUCCEEDED", "{op}");
    assert_eq!(op["done"], true);
    assert_eq!(op["progress"]["env_steps"], 800, "{op}");
    assert_eq!(op["progress"]["total_steps"], 800);
    assert_eq!(op["resume_count"], 0);
    let behaviours = op["progress"]["behaviours"]
        .as_array()
        .with_context(|| format!("no progress.behaviours in {op}"))?;
    assert_eq!(behaviours.len(), 2, "{op}");
    for b in behaviours {
        assert_eq!(b["env_steps"], 400, "{b}");
        assert_eq!(b["state"], "DONE");
        assert_eq!(b["checkpoint_step"], 400);
        assert_eq!(b["updates"], expected_updates(400));
        // 400 steps may end no episode (the cap is 1000), but updates ran from step 100.
        assert!(
            b["critic_loss"].is_number() && b["actor_loss"].is_number(),
            "{b}"
        );
    }
    let op_id = str_of(&op, "id")?.to_owned();
    let lib = str_of(&op, "library_id")?.to_owned();
    assert!(lib.starts_with("lib-"), "{op}");
    assert_eq!(op["result"], format!("libraries/{lib}"));
    // The checkpoints go once the library is saved.
    assert!(server.data_dir().join("libraries").join(&lib).is_dir());
    hrl_tests::wait_until(Duration::from_secs(5), "checkpoints to be removed", || {
        Ok(!server.data_dir().join("jobs").join(&op_id).exists())
    })?;

    let list = server
        .hrl(&["--json", "behaviours", "list"])?
        .ok()?
        .json()?;
    let libs = list["libraries"].as_array().cloned().unwrap_or_default();
    assert_eq!(libs.len(), 1, "{list}");
    assert_eq!(libs[0]["id"], lib.as_str());
    assert_eq!(libs[0]["state"], "OK");
    assert_eq!(libs[0]["operation_id"], op_id.as_str());
    assert_eq!(libs[0]["behaviours"][1]["name"], "-x");
    let text = server.hrl(&["behaviours", "list"])?.ok()?;
    assert!(
        text.stdout.contains(&lib) && text.stdout.contains("+x -x"),
        "{text}"
    );

    let show = server
        .hrl(&["--json", "behaviours", "show", &lib])?
        .ok()?
        .json()?;
    let behaviours = show["manifest"]["behaviours"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert_eq!(behaviours.len(), 2, "{show}");
    assert_eq!(behaviours[0]["env_steps"], 400);
    assert!(
        behaviours[0].get("curve").is_none(),
        "curves only when asked"
    );
    assert_eq!(
        show["manifest"]["spec"]["td3"]["hidden_sizes"],
        json!([16, 16])
    );
    assert_eq!(show["sha256"].as_str().map(str::len), Some(64));
    let curves = server
        .hrl(&["--json", "behaviours", "show", &lib, "--curves"])?
        .ok()?
        .json()?;
    assert!(
        curves["manifest"]["behaviours"][0]["curve"]["episodes"].is_array(),
        "{curves}"
    );

    let eval = server
        .hrl(&[
            "--json",
            "behaviours",
            "evaluate",
            &lib,
            "--rollouts",
            "2",
            "--steps",
            "20",
        ])?
        .ok()?
        .json()?;
    assert_eq!(
        (eval["rollouts"].clone(), eval["steps"].clone()),
        (json!(2), json!(20))
    );
    let rows = eval["behaviours"].as_array().cloned().unwrap_or_default();
    assert_eq!(rows.len(), 2, "{eval}");
    for r in &rows {
        assert!(
            r["progress_mean"].as_f64().is_some_and(f64::is_finite),
            "{r}"
        );
        assert_eq!(r["per_rollout"].as_array().map(Vec::len), Some(2));
    }
    let text = server.hrl(&[
        "behaviours",
        "evaluate",
        &lib,
        "--rollouts",
        "1",
        "--steps",
        "5",
    ])?;
    assert!(text.ok()?.stdout.contains("PROGRESS m"));
    // Over the evaluation budget: RESOURCE_EXHAUSTED naming the config key.
    let big = server
        .hrl(&[
            "behaviours",
            "evaluate",
            &lib,
            "--rollouts",
            "1000",
            "--steps",
            "1000",
        ])?
        .failed()?;
    assert!(
        big.stderr.contains("RESOURCE_EXHAUSTED")
            && big.stderr.contains("limits.max_evaluation_steps"),
        "{big}"
    );

    let ops = server.hrl(&["--json", "op", "list"])?.ok()?.json()?;
    assert_eq!(ops["operations"][0]["id"], op_id.as_str(), "{ops}");
    let got = server.hrl(&["--json", "op", "get", &op_id])?.ok()?.json()?;
    assert_eq!(got["state"], "SUCCEEDED");
    // Watching a finished operation prints it at once and exits 0.
    let watched = server
        .hrl(&["--json", "op", "watch", &op_id])?
        .ok()?
        .json()?;
    assert_eq!(watched["library_id"], lib.as_str());
    // It cannot be cancelled any more.
    let cancel = server.hrl(&["op", "cancel", &op_id])?.failed()?;
    assert!(cancel.stderr.contains("FAILED_PRECONDITION"), "{cancel}");

    let deleted = server
        .hrl(&["--json", "behaviours", "delete", &lib])?
        .ok()?
        .json()?;
    assert_eq!(deleted["deleted"], lib.as_str());
    assert!(!server.data_dir().join("libraries").join(&lib).exists());
    let list = server
        .hrl(&["--json", "behaviours", "list"])?
        .ok()?
        .json()?;
    assert_eq!(list["libraries"], json!([]));
    let gone = server.hrl(&["behaviours", "show", &lib])?.failed()?;
    assert!(
        gone.stderr.contains("NOT_FOUND") && gone.stderr.contains(&lib),
        "{gone}"
    );
    Ok(())
}

#[test]
fn bad_requests_name_the_field() -> anyhow::Result<()> {
    let server = server(None)?;
    let client = BlockingClient::connect(&server.url())?;
    let (code, msg) = rpc_code(client.train_library(r#"{"td3": {"hidden_sizes": []}}"#));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.starts_with("spec_json.td3.hidden_sizes:"), "{msg}");
    let (code, msg) = rpc_code(client.train_library(r#"{"td3": {"total_stepz": 5}}"#));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.contains("total_stepz"), "{msg}");
    let (code, msg) = rpc_code(client.train_library(r#"{"gear": 77}"#));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.starts_with("spec_json.gear:"), "{msg}");
    let (code, _) = rpc_code(client.train_library("not json"));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert_eq!(
        rpc_code(client.get_operation("op-nope")).0,
        tonic::Code::NotFound
    );
    assert_eq!(
        rpc_code(client.cancel_operation("op-nope")).0,
        tonic::Code::NotFound
    );
    assert_eq!(
        rpc_code(client.get_operation("")).0,
        tonic::Code::InvalidArgument
    );
    assert_eq!(
        rpc_code(client.get_library("lib-nope", false)).0,
        tonic::Code::NotFound
    );
    assert_eq!(
        rpc_code(client.evaluate_library("lib-nope", 1, 1, 0)).0,
        tonic::Code::NotFound
    );
    assert_eq!(
        rpc_code(client.delete_library("")).0,
        tonic::Code::InvalidArgument
    );
    // Nothing was queued by the rejected requests.
    assert!(client.list_operations()?.is_empty());
    Ok(())
}

#[test]
fn cancel_stops_a_running_job_promptly() -> anyhow::Result<()> {
    let server = server(None)?;
    let client = BlockingClient::connect(&server.url())?;
    let op = client.train_library(
        &hrl_tests::tiny_library_spec("tiny", 2, 1_000_000, 100_000, 100).to_string(),
    )?;
    assert_eq!(op.state, proto::OperationState::Queued as i32);
    hrl_tests::wait_until(Duration::from_secs(30), "training to start", || {
        let op = client.get_operation(&op.id)?;
        Ok(op.progress.is_some_and(|p| p.env_steps > 0))
    })?;
    let asked = Instant::now();
    client.cancel_operation(&op.id)?;
    let done = client.wait_operation(&op.id, |_| {})?;
    let took = asked.elapsed();
    assert_eq!(
        done.state,
        proto::OperationState::Cancelled as i32,
        "{done:?}"
    );
    assert_eq!(
        done.error.as_ref().map(|e| e.code),
        Some(tonic::Code::Cancelled as i32),
        "the cancelled operation's error is not CANCELLED: {done:?}"
    );
    assert!(done.library_id.is_empty());
    assert!(took < Duration::from_secs(10), "cancel took {took:?}");
    // Cancelling again is a no-op; nothing was produced, nothing is left behind.
    assert_eq!(
        client.cancel_operation(&op.id)?.state,
        proto::OperationState::Cancelled as i32
    );
    assert!(client.list_libraries()?.is_empty());
    hrl_tests::wait_until(Duration::from_secs(5), "checkpoints to be removed", || {
        Ok(!server.data_dir().join("jobs").join(&op.id).exists())
    })?;
    Ok(())
}

#[test]
fn grpcurl_trains_and_watches_through_reflection() -> anyhow::Result<()> {
    let server = server(None)?;
    let addr = server.addr();
    let list = server.grpcurl(&[&addr, "list"])?.ok()?;
    for want in ["hrl.v1.BehaviourService", "hrl.v1.OperationService"] {
        assert!(
            list.stdout.lines().any(|l| l.trim() == want),
            "{want}: {list}"
        );
    }
    let described = server
        .grpcurl(&[&addr, "describe", "hrl.v1.Operation"])?
        .ok()?;
    assert!(
        described
            .stdout
            .contains("google.protobuf.Timestamp create_time"),
        "{described}"
    );

    let body =
        json!({ "spec_json": hrl_tests::tiny_library_spec("tiny", 2, 200, 100, 100).to_string() })
            .to_string();
    let op: Value = server
        .grpcurl(&["-d", &body, &addr, "hrl.v1.BehaviourService/TrainLibrary"])?
        .ok()?
        .json()?;
    assert_eq!(op["state"], "OPERATION_STATE_QUEUED", "{op}");
    let id = str_of(&op, "id")?.to_owned();
    // The server stream: one JSON object per snapshot, the last one done.
    let watch = server
        .grpcurl(&[
            "-d",
            &json!({ "name": format!("operations/{id}") }).to_string(),
            &addr,
            "hrl.v1.OperationService/WatchOperation",
        ])?
        .ok()?;
    let snapshots: Vec<Value> = serde_json::Deserializer::from_str(&watch.stdout)
        .into_iter::<Value>()
        .collect::<Result<_, _>>()?;
    let last = snapshots.last().cloned().unwrap_or_default();
    assert_eq!(last["state"], "OPERATION_STATE_SUCCEEDED", "{watch}");
    assert_eq!(last["done"], true);
    assert!(
        last["createTime"]
            .as_str()
            .is_some_and(|t| t.ends_with('Z')),
        "{last}"
    );
    let lib = str_of(&last, "libraryId")?.to_owned();
    let got: Value = server
        .grpcurl(&[
            "-d",
            &json!({ "id": lib }).to_string(),
            &addr,
            "hrl.v1.BehaviourService/GetLibrary",
        ])?
        .ok()?
        .json()?;
    assert_eq!(got["state"], "LIBRARY_STATE_OK", "{got}");
    let manifest: Value = serde_json::from_str(str_of(&got, "manifestJson")?)?;
    assert_eq!(manifest["format"], "hrl-agent/behaviour-library");
    Ok(())
}

/// The restart-safety contract: a `kill -9` mid-training loses at most the steps since the
/// last checkpoint; on restart over the same data dir the job resumes from its checkpoints,
/// says so, and ends with exactly the steps and updates of an uninterrupted run.
#[test]
fn kill_dash_nine_mid_training_resumes_from_checkpoints() -> anyhow::Result<()> {
    const TOTAL: u64 = 4000;
    const EVERY: u64 = 500;
    let data = tempfile::Builder::new()
        .prefix("hrl-e2e-resume-")
        .tempdir()?;
    let mut first = server(Some(data.path()))?;
    let client = BlockingClient::connect(&first.url())?;
    let op = client
        .train_library(&hrl_tests::tiny_library_spec("tiny", 2, TOTAL, EVERY, 100).to_string())?;
    let checkpoint = data
        .path()
        .join("jobs")
        .join(&op.id)
        .join("behaviour-0")
        .join("checkpoint.json");
    hrl_tests::wait_until(Duration::from_secs(60), "the first checkpoint", || {
        Ok(checkpoint.is_file())
    })?;
    let before = client.get_operation(&op.id)?;
    assert!(
        !before.done,
        "training finished before the kill, so nothing is tested: make the spec longer"
    );
    drop(client);
    let killed = first.kill_hard()?;
    assert!(!killed.success(), "SIGKILL: {killed}");
    let steps_at_kill = before.progress.as_ref().map_or(0, |p| p.env_steps);

    let second = server(Some(data.path()))?;
    let client = BlockingClient::connect(&second.url())?;
    let done = client.wait_operation(&op.id, |_| {})?;
    let log = second.log();
    assert_eq!(
        done.state,
        proto::OperationState::Succeeded as i32,
        "{done:?}\nlog:\n{log}"
    );
    assert_eq!(done.resume_count, 1, "{done:?}");
    assert!(
        done.notes.iter().any(|n| n.contains("resumed from step")),
        "{:?}",
        done.notes
    );
    let p = done.progress.clone().unwrap_or_default();
    assert_eq!(p.env_steps, 2 * TOTAL, "exact, not double-counted: {p:?}");
    assert_eq!(p.total_steps, 2 * TOTAL);
    assert!(p.resumed_from_steps >= EVERY, "{p:?}");
    for b in &p.behaviours {
        assert_eq!(b.env_steps, TOTAL, "{b:?}");
        assert_eq!(b.updates, expected_updates(TOTAL), "{b:?}");
        if let Some(from) = b.resumed_from_step {
            assert!(from > 0 && from % EVERY == 0 && from <= TOTAL, "{b:?}");
        }
    }
    // Behaviour 0 had checkpointed before the kill, so it resumed rather than restarted.
    let resumed_b0 = p.behaviours[0].resumed_from_step.unwrap_or(0);
    assert!(
        resumed_b0 >= EVERY,
        "behaviour 0 resumed from {resumed_b0} ({steps_at_kill} steps were recorded just \
         before the kill)"
    );
    // The saved library agrees: every behaviour trained exactly TOTAL steps and updates.
    let lib = client.get_library(&done.library_id, false)?;
    assert_eq!(lib.state, proto::LibraryState::Ok as i32);
    for b in &lib.behaviours {
        assert_eq!(
            (b.env_steps, b.updates),
            (TOTAL, expected_updates(TOTAL)),
            "{b:?}"
        );
    }
    // Training is deterministic and resume is exact: the same spec trained without a crash
    // gives the same learning curves (every episode's return, every loss point).
    let again = client
        .train_library(&hrl_tests::tiny_library_spec("tiny", 2, TOTAL, EVERY, 100).to_string())?;
    let again = client.wait_operation(&again.id, |_| {})?;
    assert_eq!(again.state, proto::OperationState::Succeeded as i32);
    let curves = |id: &str| -> anyhow::Result<Value> {
        let lib = client.get_library(id, true)?;
        let manifest: Value = serde_json::from_str(&lib.manifest_json)?;
        Ok(manifest["behaviours"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|b| b["curve"].clone())
            .collect())
    };
    let (resumed, uninterrupted) = (curves(&done.library_id)?, curves(&again.library_id)?);
    assert!(
        resumed[0]["losses"]
            .as_array()
            .is_some_and(|l| !l.is_empty())
    );
    assert_eq!(
        resumed, uninterrupted,
        "resumed and uninterrupted training differ"
    );
    Ok(())
}

/// Flips one byte in the middle of `path` (same size: only the checksum can tell).
fn flip_a_byte(path: &Path) -> anyhow::Result<()> {
    let mut bytes = std::fs::read(path)?;
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(path, bytes)?;
    Ok(())
}

/// A library whose file changes under the server is never loaded: corrupted while it runs,
/// the next use finds the checksum mismatch (DATA_LOSS) and quarantines it; corrupted while
/// it is stopped, the start-up check does.
#[test]
fn corrupted_libraries_are_quarantined_never_loaded() -> anyhow::Result<()> {
    let data = tempfile::Builder::new()
        .prefix("hrl-e2e-quarantine-")
        .tempdir()?;
    let mut first = server(Some(data.path()))?;
    let client = BlockingClient::connect(&first.url())?;
    let train = || -> anyhow::Result<String> {
        let op = client
            .train_library(&hrl_tests::tiny_library_spec("tiny", 2, 200, 100, 100).to_string())?;
        let done = client.wait_operation(&op.id, |_| {})?;
        assert_eq!(
            done.state,
            proto::OperationState::Succeeded as i32,
            "{done:?}"
        );
        Ok(done.library_id)
    };
    let (a, b) = (train()?, train()?);
    let file = |lib: &str| {
        data.path()
            .join("libraries")
            .join(lib)
            .join("library.safetensors")
    };

    flip_a_byte(&file(&a))?;
    let (code, msg) = rpc_code(client.evaluate_library(&a, 1, 5, 0));
    assert_eq!(code, tonic::Code::DataLoss, "{msg}");
    assert!(
        msg.contains("library.safetensors: SHA-256 differs"),
        "{msg}"
    );
    let got = client.get_library(&a, false)?;
    assert_eq!(got.state, proto::LibraryState::Quarantined as i32);
    assert!(
        got.state_reason.contains("quarantine/"),
        "{}",
        got.state_reason
    );
    assert!(!data.path().join("libraries").join(&a).exists());
    let (code, _) = rpc_code(client.evaluate_library(&a, 1, 5, 0));
    assert_eq!(code, tonic::Code::FailedPrecondition);
    drop(client);
    first.terminate(hrl_tests::SHUTDOWN_TIMEOUT)?;

    flip_a_byte(&file(&b))?;
    let second = server(Some(data.path()))?;
    let client = BlockingClient::connect(&second.url())?;
    let libs = client.list_libraries()?;
    assert_eq!(
        libs.len(),
        2,
        "both are still listed, with their state: {libs:?}"
    );
    for l in &libs {
        assert_eq!(l.state, proto::LibraryState::Quarantined as i32, "{l:?}");
    }
    let quarantined = std::fs::read_dir(data.path().join("quarantine"))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .count();
    assert_eq!(quarantined, 2);
    // Deleting a quarantined library removes its record (its files stay in quarantine/).
    client.delete_library(&b)?;
    assert_eq!(client.list_libraries()?.len(), 1);
    Ok(())
}
