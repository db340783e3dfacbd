//! Experiment batches end to end: submit → watch → results through the CLI (and the same run
//! through `hrl-server run --spec FILE --index N`, which must agree), bad specs with their
//! codes, cancel, the Python example, and `kill -9` during a batch: finished runs keep their
//! results, the interrupted run is requeued and finished, nothing is run or reported twice.
//!
//! One fixture data dir (a tiny library with dynamics models, and one without) is trained once
//! and copied for every test. Runs are `free_space` with one short episode, so each takes well
//! under a second; the longer runs (cancel, kill) only last until they are interrupted, plus one
//! rerun.

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use hrl_client::{BlockingClient, proto};
use hrl_tests::{COMMAND_TIMEOUT, TestServer, python, python_bin, repo_root, run, server_bin};
use serde_json::{Value, json};

/// The fixture: a data dir holding `with` (a library with `dynamics/`) and `without` (none).
pub(crate) struct Fixture {
    dir: tempfile::TempDir,
    with: String,
    without: String,
}

pub(crate) fn str_of(v: &Value, key: &str) -> anyhow::Result<String> {
    v[key]
        .as_str()
        .map(str::to_owned)
        .ok_or_else(|| anyhow::anyhow!("{key} is not a string in {v}"))
}

fn train_library(server: &TestServer, dir: &Path, name: &str) -> anyhow::Result<String> {
    let spec = dir.join(format!("{name}.json"));
    std::fs::write(
        &spec,
        hrl_tests::tiny_library_spec(name, 4, 300, 300, 200).to_string(),
    )?;
    let spec = spec.to_string_lossy().into_owned();
    let op = server
        .hrl(&["--json", "behaviours", "train", "--spec", &spec, "--watch"])?
        .ok()?
        .json()?;
    str_of(&op, "library_id")
}

fn build_fixture() -> anyhow::Result<Fixture> {
    let dir = tempfile::Builder::new()
        .prefix("hrl-e2e-batches-fixture-")
        .tempdir()?;
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data)?;
    let mut server = TestServer::builder()
        .config(json!({ "jobs": { "workers": 2 } }))
        .data_dir(&data)
        .start()?;
    let with = train_library(&server, dir.path(), "tiny")?;
    let without = train_library(&server, dir.path(), "nodyn")?;
    let cfg = json!({ "hidden_sizes": [16, 16], "epochs": 5, "batch_size": 32 }).to_string();
    server
        .hrl(&[
            "--json",
            "agent",
            "train-dynamics",
            &with,
            "--config",
            &cfg,
            "--watch",
        ])?
        .ok()?;
    assert!(
        data.join("libraries").join(&with).join("dynamics").is_dir(),
        "train-dynamics wrote no dynamics/ into the library"
    );
    // SIGTERM: the database is closed cleanly before it is copied.
    server.terminate(Duration::from_secs(30))?;
    Ok(Fixture { dir, with, without })
}

fn fixture() -> anyhow::Result<&'static Fixture> {
    static FIXTURE: OnceLock<Result<Fixture, String>> = OnceLock::new();
    FIXTURE
        .get_or_init(|| build_fixture().map_err(|e| format!("{e:#}")))
        .as_ref()
        .map_err(|e| anyhow::anyhow!("building the batches fixture failed: {e}"))
}

fn copy_dir(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        let target = to.join(entry.file_name());
        if entry.file_type()?.is_dir() {
            copy_dir(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), &target)?;
        }
    }
    Ok(())
}

/// A fresh copy of the fixture's data dir (the caller keeps the TempDir alive).
pub(crate) fn data_copy() -> anyhow::Result<(tempfile::TempDir, &'static Fixture)> {
    let f = fixture()?;
    let dir = tempfile::Builder::new()
        .prefix("hrl-e2e-batches-data-")
        .tempdir()?;
    copy_dir(&f.dir.path().join("data"), dir.path())?;
    Ok((dir, f))
}

fn server(data: &Path, metrics: bool) -> anyhow::Result<TestServer> {
    let mut b = TestServer::builder()
        .config(json!({ "batches": { "max_concurrent_runs": 1, "max_runs_per_batch": 50 } }))
        .data_dir(data);
    if metrics {
        b = b.metrics();
    }
    b.start()
}

/// Free space, one episode of `steps` control steps.
pub(crate) fn free_space(seed: u64, steps: u64) -> Value {
    json!({ "task": "free_space", "seed": seed,
            "overrides": { "episodes": 1, "episode_steps": steps } })
}

pub(crate) fn write(dir: &Path, name: &str, v: &Value) -> anyhow::Result<String> {
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_vec_pretty(v)?)?;
    Ok(p.to_string_lossy().into_owned())
}

fn metrics_of(run: &Value) -> BTreeMap<String, f64> {
    run["metrics"]
        .as_object()
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| v.as_f64().map(|f| (k.clone(), f)))
                .collect()
        })
        .unwrap_or_default()
}

fn running_with_progress(b: &proto::Batch, index: u32) -> bool {
    b.runs
        .iter()
        .any(|r| r.index == index && r.state == proto::RunState::Running as i32 && r.env_steps > 0)
}

#[test]
fn submit_watch_results_and_the_run_command_agree() -> anyhow::Result<()> {
    let (data, f) = data_copy()?;
    let server = server(data.path(), true)?;
    let work = tempfile::tempdir()?;
    let spec = json!({
        "name": "fs",
        "library": "tiny",
        "grid": { "tasks": ["free_space"], "seeds": 3,
                  "overrides": [{ "episodes": 1, "episode_steps": 20 }] }
    });
    let spec_file = write(work.path(), "spec.json", &spec)?;

    let out = server
        .hrl(&["--json", "batch", "submit", &spec_file, "--watch"])?
        .ok()?
        .json()?;
    let batch = &out["batch"];
    assert_eq!(batch["state"], "SUCCEEDED", "{out}");
    assert_eq!(batch["done"], true);
    assert_eq!(batch["counts"]["succeeded"], 3, "{out}");
    assert_eq!(batch["fraction"], 1.0);
    let id = str_of(batch, "id")?;
    let runs = batch["runs"]
        .as_array()
        .with_context(|| format!("no runs in {batch}"))?;
    assert_eq!(runs.len(), 3, "{batch}");
    for (i, r) in runs.iter().enumerate() {
        assert_eq!(r["index"], i, "{r}");
        assert_eq!(r["seed"], i, "{r}");
        assert_eq!(
            r["library_id"],
            f.with.as_str(),
            "the name resolved to the id: {r}"
        );
        assert_eq!(r["attempts"], 1, "{r}");
        assert_eq!(r["state"], "SUCCEEDED", "{r}");
    }
    let runs = out["results"]["runs"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert_eq!(runs.len(), 3, "{out}");
    for r in &runs {
        let m = metrics_of(r);
        assert!(
            m.get("normalised_distance").is_some_and(|d| d.is_finite()),
            "{r}"
        );
        assert_eq!(r["env_steps"], 20, "one episode of 20 steps: {r}");
    }
    let summary = out["results"]["summary"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let nd = summary
        .iter()
        .find(|s| s["task"] == "free_space" && s["metric"] == "normalised_distance")
        .ok_or_else(|| anyhow::anyhow!("no normalised_distance summary: {out}"))?;
    assert_eq!(nd["runs"], 3);
    let mean: f64 = runs
        .iter()
        .filter_map(|r| metrics_of(r).get("normalised_distance").copied())
        .sum::<f64>()
        / 3.0;
    assert!(
        (nd["mean"].as_f64().unwrap_or(f64::NAN) - mean).abs() < 1e-9,
        "{nd}"
    );

    // Text results and the per-run CSV.
    let csv = work.path().join("runs.csv");
    let text = server
        .hrl(&["batch", "results", &id, "--csv", &csv.to_string_lossy()])?
        .ok()?;
    assert!(
        text.stdout.contains("free_space") && text.stdout.contains("normalised_distance"),
        "{text}"
    );
    let csv = std::fs::read_to_string(&csv)?;
    assert_eq!(csv.lines().count(), 4, "header + 3 runs:\n{csv}");
    assert!(
        csv.lines().next().is_some_and(|h| h.contains("seed")),
        "{csv}"
    );

    let list = server.hrl(&["--json", "batch", "list"])?.ok()?.json()?;
    let batches = list["batches"].as_array().cloned().unwrap_or_default();
    assert_eq!(batches.len(), 1, "{list}");
    assert_eq!(batches[0]["state"], "SUCCEEDED");
    assert_eq!(batches[0]["counts"]["total"], 3);

    // The experiment shortcut: a one-task grid; seed 0 with the same overrides is the same run.
    let exp_csv = work.path().join("exp.csv");
    let exp = server
        .hrl(&[
            "--json",
            "experiment",
            "run",
            "free_space",
            "--seeds",
            "2",
            "--library",
            &f.with,
            "--override",
            "episodes=1",
            "--override",
            "episode_steps=20",
            "--csv",
            &exp_csv.to_string_lossy(),
        ])?
        .ok()?
        .json()?;
    assert_eq!(exp["batch"]["state"], "SUCCEEDED", "{exp}");
    let exp_runs = exp["results"]["runs"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert_eq!(exp_runs.len(), 2, "{exp}");
    assert_eq!(
        metrics_of(&exp_runs[0]),
        metrics_of(&runs[0]),
        "seeded runs repeat exactly"
    );
    assert_eq!(std::fs::read_to_string(&exp_csv)?.lines().count(), 3);

    // DESIGN §7: run 1 of the same spec from the command line gives the queue's result.
    let mut cmd = Command::new(server_bin()?);
    cmd.arg("--data-dir")
        .arg(data.path())
        .args(["run", "--spec", &spec_file, "--index", "1"]);
    let once = run(cmd, None, COMMAND_TIMEOUT)?.ok()?.json()?;
    assert_eq!(once["task"], "free_space", "{once}");
    assert_eq!(once["seed"], 1);
    assert_eq!(once["env_steps"], runs[1]["env_steps"]);
    assert_eq!(metrics_of(&once), metrics_of(&runs[1]), "{once}");
    // ... and with the library directory given.
    let mut cmd = Command::new(server_bin()?);
    cmd.args(["run", "--spec", &spec_file, "--index", "1", "--library-dir"])
        .arg(data.path().join("libraries").join(&f.with));
    let once_dir = run(cmd, None, COMMAND_TIMEOUT)?.ok()?.json()?;
    assert_eq!(metrics_of(&once_dir), metrics_of(&runs[1]));
    let mut cmd = Command::new(server_bin()?);
    cmd.arg("--data-dir")
        .arg(data.path())
        .args(["run", "--spec", &spec_file, "--index", "3"]);
    let out_of_range = run(cmd, None, COMMAND_TIMEOUT)?.failed()?;
    assert!(
        out_of_range.stderr.contains("--index") && out_of_range.stderr.contains("3 runs"),
        "{out_of_range}"
    );

    // Batch runs by state on the metrics endpoint.
    let text = server.metrics()?;
    assert!(
        text.contains("hrl_batch_runs{state=\"succeeded\"} 5"),
        "{}",
        text.lines()
            .filter(|l| l.contains("batch"))
            .collect::<Vec<_>>()
            .join("\n")
    );
    assert!(text.contains("hrl_batch_runs{state=\"queued\"} 0"));
    server.assert_serving()
}

#[test]
fn bad_specs_are_rejected_with_codes_that_name_the_field() -> anyhow::Result<()> {
    let (data, f) = data_copy()?;
    let server = server(data.path(), false)?;
    let work = tempfile::tempdir()?;
    let submit = |name: &str, spec: &Value| -> anyhow::Result<String> {
        let file = write(work.path(), name, spec)?;
        Ok(server.hrl(&["batch", "submit", &file])?.failed()?.stderr)
    };

    let e = submit(
        "task.json",
        &json!({ "runs": [free_space(0, 20), { "task": "moon_walk", "seed": 1 }] }),
    )?;
    assert!(e.contains("INVALID_ARGUMENT"), "{e}");
    assert!(e.contains("runs[1].task") && e.contains("moon_walk"), "{e}");
    assert!(e.contains("free_space"), "the message lists the tasks: {e}");

    let e = submit(
        "many.json",
        &json!({ "grid": { "tasks": ["free_space", "waypoints"], "seeds": 40 } }),
    )?;
    assert!(e.contains("RESOURCE_EXHAUSTED"), "{e}");
    assert!(
        e.contains("80 runs") && e.contains("50") && e.contains("batches.max_runs_per_batch"),
        "{e}"
    );

    let e = submit(
        "override.json",
        &json!({ "runs": [free_space(0, 20), { "task": "free_space", "seed": 1,
                                               "overrides": { "episodez": 2 } }] }),
    )?;
    assert!(e.contains("INVALID_ARGUMENT"), "{e}");
    assert!(e.contains("runs[1]") && e.contains("episodez"), "{e}");

    let e = submit(
        "grid-override.json",
        &json!({ "grid": { "tasks": ["free_space"], "seeds": 2,
                           "overrides": [{}, { "episodez": 2 }] } }),
    )?;
    assert!(e.contains("INVALID_ARGUMENT"), "{e}");
    assert!(e.contains("overrides[1]") && e.contains("episodez"), "{e}");

    let e = submit(
        "library.json",
        &json!({ "library": "lib-nope", "runs": [free_space(0, 20)] }),
    )?;
    assert!(e.contains("NOT_FOUND") && e.contains("lib-nope"), "{e}");

    let e = submit("unknown-key.json", &json!({ "runz": [] }))?;
    assert!(e.contains("INVALID_ARGUMENT") && e.contains("runz"), "{e}");

    let e = submit("empty.json", &json!({ "name": "nothing" }))?;
    assert!(
        e.contains("INVALID_ARGUMENT") && e.contains("no runs"),
        "{e}"
    );

    let e = server
        .hrl(&["batch", "show", "batch-nope"])?
        .failed()?
        .stderr;
    assert!(e.contains("NOT_FOUND") && e.contains("batch-nope"), "{e}");
    let e = server
        .hrl(&["batch", "cancel", "batch-nope"])?
        .failed()?
        .stderr;
    assert!(e.contains("NOT_FOUND"), "{e}");

    // Nothing was recorded by the rejected submissions.
    let list = server.hrl(&["--json", "batch", "list"])?.ok()?.json()?;
    assert_eq!(list["batches"], json!([]), "{list}");

    // A library without dynamics models: accepted, and the run fails saying why.
    let file = write(
        work.path(),
        "nodyn.json",
        &json!({ "library": f.without, "runs": [free_space(0, 20)] }),
    )?;
    let out = server
        .hrl(&["--json", "batch", "submit", &file, "--watch"])?
        .failed()?;
    let doc = out.json()?;
    assert_eq!(doc["batch"]["state"], "FAILED", "{out}");
    let err = doc["batch"]["runs"][0]["error"]
        .as_str()
        .unwrap_or_default();
    assert!(err.contains("dynamics"), "{doc}");
    assert!(out.stderr.contains("dynamics"), "{out}");

    // Retry on the local backend queues the failed run again (it fails again, for the same
    // reason, as its second attempt); a batch with nothing failed is returned as it is.
    let id = str_of(&doc["batch"], "id")?;
    let retried = server.hrl(&["--json", "batch", "retry", &id])?.failed()?;
    let again = retried.json()?;
    assert_eq!(again["state"], "FAILED", "{retried}");
    assert_eq!(again["runs"][0]["attempts"], 2, "{again}");
    assert!(
        again["notes"].as_array().is_some_and(|n| n
            .iter()
            .any(|n| n.as_str().is_some_and(|n| n.contains("retry")))),
        "{again}"
    );
    let missing = server.hrl(&["batch", "retry", "batch-nope"])?.failed()?;
    assert!(missing.stderr.contains("NOT_FOUND"), "{missing}");
    server.assert_serving()
}

#[test]
fn cancel_stops_the_running_run_and_the_queued_ones() -> anyhow::Result<()> {
    let (data, _f) = data_copy()?;
    let server = server(data.path(), false)?;
    let work = tempfile::tempdir()?;
    let spec = json!({ "name": "to-cancel", "library": "tiny",
                       "runs": [free_space(0, 1_000_000), free_space(1, 20), free_space(2, 20)] });
    let file = write(work.path(), "spec.json", &spec)?;
    let b = server
        .hrl(&["--json", "batch", "submit", &file])?
        .ok()?
        .json()?;
    let id = str_of(&b, "id")?;
    assert_eq!(b["state"], "QUEUED", "{b}");
    let client = BlockingClient::connect(&server.url())?;
    hrl_tests::wait_until(Duration::from_secs(30), "run 0 to make progress", || {
        Ok(running_with_progress(&client.get_batch(&id)?, 0))
    })?;
    let started = Instant::now();
    let done = server
        .hrl(&["--json", "batch", "cancel", &id])?
        .ok()?
        .json()?;
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "cancel took {:?}",
        started.elapsed()
    );
    assert_eq!(done["state"], "CANCELLED", "{done}");
    assert_eq!(done["done"], true);
    assert_eq!(done["cancel_requested"], true);
    assert_eq!(done["counts"]["cancelled"], 3, "{done}");
    assert_eq!(
        done["runs"][0]["error"], "cancelled while running",
        "{done}"
    );
    assert_eq!(done["runs"][1]["error"], "cancelled before it started");
    assert_eq!(done["runs"][1]["attempts"], 0);
    let results = server
        .hrl(&["--json", "batch", "results", &id])?
        .ok()?
        .json()?;
    assert_eq!(results["runs"], json!([]), "{results}");
    // Cancelling again is a no-op; watching a done batch ends at once.
    let again = server
        .hrl(&["--json", "batch", "cancel", &id])?
        .ok()?
        .json()?;
    assert_eq!(again["state"], "CANCELLED");
    let watched = server.hrl(&["--json", "batch", "watch", &id])?.failed()?;
    assert!(watched.stderr.contains("CANCELLED"), "{watched}");
    server.assert_serving()
}

/// One page of ListBatches through the generated stub.
fn batch_page(
    server: &TestServer,
    page_size: i32,
    page_token: &str,
) -> anyhow::Result<proto::ListBatchesResponse> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut stub =
            proto::experiment_service_client::ExperimentServiceClient::connect(server.url())
                .await?;
        let request = proto::ListBatchesRequest {
            page_size,
            page_token: page_token.to_owned(),
        };
        Ok(stub.list_batches(request).await?.into_inner())
    })
}

#[test]
fn listings_page_and_finished_batches_and_operations_can_be_deleted() -> anyhow::Result<()> {
    let (data, _f) = data_copy()?;
    let server = server(data.path(), false)?;
    let client = BlockingClient::connect(&server.url())?;
    // A batch with a run still going cannot be deleted.
    let long = json!({ "library": "tiny", "runs": [free_space(0, 1_000_000)] });
    let long = client.submit_batch(&long.to_string())?.id;
    let refused = server.hrl(&["batch", "delete", &long])?.failed()?;
    assert!(
        refused.stderr.contains("FAILED_PRECONDITION")
            && refused.stderr.contains("cancel it first"),
        "{refused}"
    );
    client.cancel_batch(&long)?;
    client.wait_batch(&long, |_| {})?;
    let mut ids = vec![long];
    for seed in 1..3 {
        let spec = json!({ "library": "tiny", "runs": [free_space(seed, 20)] });
        let id = client.submit_batch(&spec.to_string())?.id;
        client.wait_batch(&id, |_| {})?;
        ids.push(id);
    }
    // Pages of two: every batch once, oldest first, and no token after the last page.
    let first = batch_page(&server, 2, "")?;
    assert_eq!(first.batches.len(), 2);
    assert!(!first.next_page_token.is_empty());
    let second = batch_page(&server, 2, &first.next_page_token)?;
    assert!(second.next_page_token.is_empty(), "{second:?}");
    let paged: Vec<String> = first
        .batches
        .iter()
        .chain(&second.batches)
        .map(|b| b.id.clone())
        .collect();
    assert_eq!(paged, ids);
    let bad = batch_page(&server, 2, "not-a-token");
    assert!(
        bad.as_ref()
            .is_err_and(|e| e.to_string().contains("page_token")),
        "{bad:?}"
    );
    // Deleting a finished batch takes its runs and results with it.
    let out = server
        .hrl(&["--json", "batch", "delete", &ids[1]])?
        .ok()?
        .json()?;
    assert_eq!(out["deleted"], true, "{out}");
    let left: Vec<String> = client.list_batches()?.into_iter().map(|b| b.id).collect();
    assert_eq!(left, vec![ids[0].clone(), ids[2].clone()]);
    let gone = server.hrl(&["batch", "results", &ids[1]])?.failed()?;
    assert!(gone.stderr.contains("NOT_FOUND"), "{gone}");
    // The fixture's finished training operations can be deleted; their libraries stay.
    let ops = client.list_operations()?;
    let op = ops
        .iter()
        .find(|o| o.done)
        .ok_or_else(|| anyhow::anyhow!("the fixture has no finished operation: {ops:?}"))?;
    let libraries = client.list_libraries()?.len();
    server.hrl(&["op", "delete", &op.id])?.ok()?;
    assert_eq!(client.list_operations()?.len(), ops.len() - 1);
    assert_eq!(client.list_libraries()?.len(), libraries);
    let again = server.hrl(&["op", "delete", &op.id])?.failed()?;
    assert!(again.stderr.contains("NOT_FOUND"), "{again}");
    server.assert_serving()
}

#[test]
fn kill_9_during_a_batch_requeues_only_the_interrupted_run() -> anyhow::Result<()> {
    let (data, _f) = data_copy()?;
    let mut first = server(data.path(), false)?;
    let work = tempfile::tempdir()?;
    // Run 2 is long enough to be caught running; the rest are short.
    let spec = json!({ "name": "crash", "library": "tiny",
                       "runs": [free_space(0, 20), free_space(1, 20), free_space(2, 6000),
                                free_space(3, 20)] });
    let file = write(work.path(), "spec.json", &spec)?;
    let b = first
        .hrl(&["--json", "batch", "submit", &file])?
        .ok()?
        .json()?;
    let id = str_of(&b, "id")?;
    let client = BlockingClient::connect(&first.url())?;
    hrl_tests::wait_until(Duration::from_secs(60), "run 2 to make progress", || {
        Ok(running_with_progress(&client.get_batch(&id)?, 2))
    })?;
    let before = client.batch_results(&id, true)?;
    let before_batch = client.get_batch(&id)?;
    drop(client);
    let killed = first.kill_hard()?;
    assert!(!killed.success(), "SIGKILL: {killed}");
    assert_eq!(
        before.runs.iter().map(|r| r.index).collect::<Vec<_>>(),
        [0, 1],
        "runs 0 and 1 had finished: {before_batch:?}"
    );
    assert!(
        !before_batch.done,
        "the batch finished before the kill, so nothing is tested: make run 2 longer"
    );

    let second = server(data.path(), false)?;
    let client = BlockingClient::connect(&second.url())?;
    let done = client.wait_batch(&id, |_| {})?;
    let log = second.log();
    assert_eq!(
        done.state,
        proto::BatchState::Succeeded as i32,
        "{done:?}\nlog:\n{log}"
    );
    let attempts: Vec<u32> = done.runs.iter().map(|r| r.attempts).collect();
    assert_eq!(attempts, [1, 1, 2, 1], "only run 2 ran again: {done:?}");
    assert!(
        done.notes
            .iter()
            .any(|n| n.contains("run 2") && n.contains("requeued")),
        "{:?}",
        done.notes
    );
    let after = client.batch_results(&id, true)?;
    let indices: Vec<u32> = after.runs.iter().map(|r| r.index).collect();
    assert_eq!(indices, [0, 1, 2, 3], "each run reported once");
    for (b, a) in before.runs.iter().zip(&after.runs) {
        assert_eq!(
            b.result_json, a.result_json,
            "run {}'s stored result is untouched",
            b.index
        );
    }
    assert_eq!(after.runs[2].env_steps, 6000, "{:?}", after.runs[2]);
    assert_eq!(after.runs_csv.lines().count(), 5, "{}", after.runs_csv);
    second.assert_serving()
}

/// SIGTERM during a run stops within the grace period and requeues the run without counting
/// it as a crash; a run the server is killed under `batches.max_crashes` times is FAILED at the
/// next start instead of requeued (a run that crashed the server must not do it at every start).
#[test]
fn sigterm_requeues_a_run_and_a_run_killed_under_twice_is_failed() -> anyhow::Result<()> {
    let (data, _f) = data_copy()?;
    let start = || {
        TestServer::builder()
            .config(json!({ "server": { "shutdown_grace_secs": 1 },
                            "batches": { "max_crashes": 2 } }))
            .data_dir(data.path())
            .start()
    };
    let mut server = start()?;
    let client = BlockingClient::connect(&server.url())?;
    let spec = json!({ "library": "tiny", "runs": [free_space(0, 1_000_000)] });
    let id = client.submit_batch(&spec.to_string())?.id;
    let progress = |client: &BlockingClient| {
        hrl_tests::wait_until(Duration::from_secs(60), "the run to make progress", || {
            Ok(running_with_progress(&client.get_batch(&id)?, 0))
        })
    };
    progress(&client)?;
    drop(client);
    let (status, took) = server.terminate(Duration::from_secs(30))?;
    assert!(status.success(), "{status}; log:\n{}", server.log());
    assert!(
        took <= Duration::from_secs(2),
        "took {took:?}; log:\n{}",
        server.log()
    );
    // Two deaths while it runs: the first requeues it, the second reaches max_crashes.
    for _ in 0..2 {
        let mut server = start()?;
        progress(&BlockingClient::connect(&server.url())?)?;
        assert!(!server.kill_hard()?.success());
    }
    let server = start()?;
    let b = BlockingClient::connect(&server.url())?.get_batch(&id)?;
    let run = &b.runs[0];
    assert_eq!(run.state, proto::RunState::Failed as i32, "{b:?}");
    assert_eq!(
        run.attempts, 3,
        "the stop and both deaths were attempts: {b:?}"
    );
    assert!(
        run.error.contains("died 2 times") && run.error.contains("batches.max_crashes"),
        "{b:?}"
    );
    assert!(b.done, "{b:?}");
    server.assert_serving()
}

/// A tmpfs mounted on a temporary directory (unmounted on drop), to fill a data dir's file
/// system for real. Mounting needs root, which CI has.
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    /// `None` (said loudly) where it cannot be mounted; with `CI=true` that is an error.
    fn mount(megabytes: u32) -> anyhow::Result<Option<Self>> {
        let dir = tempfile::Builder::new()
            .prefix("hrl-e2e-tmpfs-")
            .tempdir()?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={megabytes}m"), "tmpfs"])
            .arg(dir.path())
            .output()?;
        if out.status.success() {
            return Ok(Some(Self { dir }));
        }
        let why = String::from_utf8_lossy(&out.stderr).into_owned();
        anyhow::ensure!(
            std::env::var("CI").as_deref() != Ok("true"),
            "cannot mount a tmpfs (root is needed): {why}"
        );
        eprintln!("SKIPPED: the disk-full test needs root to mount a tmpfs: {why}");
        Ok(None)
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount")
            .arg("-l")
            .arg(self.dir.path())
            .status();
    }
}

/// Writes `path` until the file system is full; returns the bytes written.
fn fill_disk(path: &Path) -> anyhow::Result<u64> {
    use std::io::Write as _;
    let mut f = std::fs::File::create(path)?;
    let chunk = vec![0u8; 1 << 20];
    let mut written = 0;
    loop {
        match f.write(&chunk) {
            Ok(0) => break,
            Ok(n) => written += n as u64,
            Err(e) if e.raw_os_error() == Some(28) => break,
            Err(e) => return Err(e.into()),
        }
    }
    let _ = f.sync_all();
    Ok(written)
}

/// A full disk during a batch and a training job: new work is RESOURCE_EXHAUSTED, nothing
/// fails or hangs, and once space is freed every run and the job finish, each run reported once.
#[test]
fn a_full_disk_pauses_a_batch_and_a_training_job_until_space_is_freed() -> anyhow::Result<()> {
    // Room for the data and the job's checkpoints above server.min_free_disk_bytes (64 MiB).
    let Some(fs) = Tmpfs::mount(128)? else {
        return Ok(());
    };
    let data = fs.path().join("data");
    copy_dir(&fixture()?.dir.path().join("data"), &data)?;
    let server = server(&data, false)?;
    let client = BlockingClient::connect(&server.url())?;
    let spec = json!({ "library": "tiny",
                       "runs": [free_space(0, 4000), free_space(1, 20), free_space(2, 20)] });
    let id = client.submit_batch(&spec.to_string())?.id;
    let mut training = hrl_tests::tiny_library_spec("full", 4, 300, 300, 200);
    training["behaviours"] = json!([{ "name": "+x", "v": [0.05, 0, 0, 0, 0, 0, 0] }]);
    training["td3"]["total_steps"] = json!(6000);
    training["checkpoint_every"] = json!(200);
    let op = client.train_library(&training.to_string())?.id;
    hrl_tests::wait_until(
        Duration::from_secs(60),
        "the run and the job to start",
        || {
            let trained = client
                .get_operation(&op)?
                .progress
                .map_or(0, |p| p.env_steps);
            Ok(running_with_progress(&client.get_batch(&id)?, 0) && trained > 0)
        },
    )?;
    let filler = fs.path().join("filler");
    fill_disk(&filler)?;
    // Refused by the free-space floor, not by SQLite: an insert can still fit in pages or
    // WAL space the database allocated earlier.
    let refused = client.submit_batch(&spec.to_string());
    assert!(
        refused
            .as_ref()
            .is_err_and(|e| e.code() == Some(tonic::Code::ResourceExhausted)
                && e.to_string().contains("server.min_free_disk_bytes")),
        "{refused:?}"
    );
    hrl_tests::wait_until(
        Duration::from_secs(60),
        "the job to meet the full disk",
        || {
            Ok(client
                .get_operation(&op)?
                .notes
                .iter()
                .any(|n| n.contains("the disk is full")))
        },
    )?;
    // A retry updates the job's note instead of adding one.
    hrl_tests::wait_until(Duration::from_secs(60), "the job to retry", || {
        Ok(client
            .get_operation(&op)?
            .notes
            .iter()
            .any(|n| n.contains("the disk is full") && n.ends_with("(retry 1)")))
    })?;
    server.assert_serving()?;
    std::fs::remove_file(&filler)?;
    let done = client.wait_batch(&id, |_| {})?;
    assert_eq!(done.state, proto::BatchState::Succeeded as i32, "{done:?}");
    let results = client.batch_results(&id, false)?;
    let indices: Vec<u32> = results.runs.iter().map(|r| r.index).collect();
    assert_eq!(indices, [0, 1, 2], "each run reported once");
    let trained = client.wait_operation(&op, |_| {})?;
    assert_eq!(
        trained.state,
        proto::OperationState::Succeeded as i32,
        "{trained:?}\nlog:\n{}",
        server.log()
    );
    let full: Vec<&String> = trained
        .notes
        .iter()
        .filter(|n| n.contains("the disk is full"))
        .collect();
    assert!(
        (1..=2).contains(&full.len()),
        "one note per behaviour (and the library's save) that met the full disk: {:?}",
        trained.notes
    );
    server.assert_serving()
}

#[test]
fn python_example_submits_and_prints_results() -> anyhow::Result<()> {
    let python_path = python_bin()?;
    let (data, _f) = data_copy()?;
    let server = server(data.path(), false)?;
    let gen_dir = tempfile::Builder::new()
        .prefix("hrl-e2e-pygen-")
        .tempdir()?;
    let repo = repo_root();
    let mut generate = Command::new(repo.join("examples/python/generate_client.sh"));
    generate.arg(gen_dir.path()).env("PYTHON", &python_path);
    run(generate, None, COMMAND_TIMEOUT)?.ok()?;
    let spec = write(
        gen_dir.path(),
        "spec.json",
        &json!({ "name": "py", "library": "tiny",
                 "grid": { "tasks": ["free_space"], "seeds": [5, 6],
                           "overrides": [{ "episodes": 1, "episode_steps": 20 }] } }),
    )?;
    let script: PathBuf = repo.join("examples/python/batch_submit.py");
    let addr = server.addr();
    let out = python(
        &[
            script.as_os_str(),
            OsStr::new(&addr),
            OsStr::new(&spec),
            OsStr::new("--gen-dir"),
            gen_dir.path().as_os_str(),
        ],
        gen_dir.path(),
        &[],
    )?
    .ok()?;
    let doc = out.json()?;
    assert_eq!(doc["state"], "SUCCEEDED", "{out}");
    assert_eq!(doc["counts"]["succeeded"], 2, "{out}");
    let seeds: Vec<u64> = doc["runs"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|r| r["seed"].as_u64())
        .collect();
    assert_eq!(seeds, [5, 6], "{out}");
    assert!(doc["updates"].as_u64().is_some_and(|n| n >= 1), "{out}");
    assert!(
        doc["summary"]
            .as_array()
            .into_iter()
            .flatten()
            .any(|s| s["metric"] == "normalised_distance" && s["runs"] == 2),
        "{out}"
    );

    // A bad spec: the gRPC code on stderr, exit 1.
    let bad = write(
        gen_dir.path(),
        "bad.json",
        &json!({ "grid": { "tasks": ["nope"] } }),
    )?;
    let out = python(
        &[
            script.as_os_str(),
            OsStr::new(&addr),
            OsStr::new(&bad),
            OsStr::new("--gen-dir"),
            gen_dir.path().as_os_str(),
        ],
        gen_dir.path(),
        &[],
    )?
    .failed()?;
    assert!(
        out.stderr.contains("INVALID_ARGUMENT") && out.stderr.contains("grid.tasks[0]"),
        "{out}"
    );
    server.assert_serving()
}

/// `spec`'s JSON with `pad` bytes of whitespace after its opening brace.
fn padded(spec: &Value, pad: usize) -> anyhow::Result<String> {
    let compact = serde_json::to_string(spec)?;
    Ok(format!("{{{}{}", " ".repeat(pad), &compact[1..]))
}

/// Specs are stored without their padding and bounded: two 9 MB padded SubmitBatch specs (or
/// TrainLibrary specs) used to be stored whole, and ListBatches (ListOperations) answered
/// OUT_OF_RANGE from then on. Now a 3 MiB padded spec is stored compact, lists leave specs
/// out, and a 9 MB one is refused before it is parsed.
#[test]
fn padded_specs_are_stored_compact_and_lists_stay_small() -> anyhow::Result<()> {
    let (data, _f) = data_copy()?;
    let server = server(data.path(), false)?;
    let client = BlockingClient::connect(&server.url())?;
    let spec = json!({ "name": "padded", "library": "tiny", "runs": [free_space(0, 5)] });
    let library = hrl_tests::tiny_library_spec("padded-lib", 2, 200, 100, 100);
    for _ in 0..2 {
        let b = client.submit_batch(&padded(&spec, 3 << 20)?)?;
        assert!(
            b.spec_json.len() < 200,
            "stored padded: {} bytes",
            b.spec_json.len()
        );
        assert_eq!(serde_json::from_str::<Value>(&b.spec_json)?, spec);
        let got = client.get_batch(&b.id)?;
        assert_eq!(got.spec_json, b.spec_json);
        let op = client.train_library(&padded(&library, 3 << 20)?)?;
        let got = client.get_operation(&op.id)?;
        assert!(got.spec_json.len() < 1000, "{}", got.spec_json.len());
        assert_eq!(serde_json::from_str::<Value>(&got.spec_json)?, library);
        client.cancel_operation(&op.id)?;
    }
    let listed = client.list_batches()?;
    assert_eq!(listed.len(), 2);
    assert!(
        listed
            .iter()
            .all(|b| b.spec_json.is_empty() && b.runs.is_empty())
    );
    let ops = client.list_operations()?;
    assert!(ops.len() >= 2, "{ops:?}");
    assert!(ops.iter().all(|o| o.spec_json.is_empty()));

    for refused in [
        client.submit_batch(&padded(&spec, 9 << 20)?).err(),
        client.train_library(&padded(&library, 9 << 20)?).err(),
    ] {
        let e = refused.map(|e| e.to_string()).unwrap_or_default();
        assert!(
            e.contains("RESOURCE_EXHAUSTED") && e.contains("limits.max_spec_bytes"),
            "{e}"
        );
    }
    assert_eq!(client.list_batches()?.len(), 2, "nothing recorded");
    server.assert_serving()
}
