//! Batches on a real single-node Slurm cluster (Debian's slurm-wlm and munge, brought up by
//! `scripts/slurm-up.sh`, stopped by pid at the end): the same 12 runs on Slurm and on the local
//! backend give the same results, number for number; a cancel reaches Slurm (scancel); a task
//! killed mid-run fails with Slurm's reason and `hrl batch retry` runs only it again; a server
//! killed with `kill -9` while array tasks run re-attaches to its job after the restart; a
//! running task's progress (`hrl-server run --progress`) shows in GetBatch. In
//! every case each run is reported exactly once and Slurm ran it exactly once per attempt.
//!
//! Without Slurm (and no root or apt-get to install it) the test says SKIPPED; with `CI=true`
//! that is a failure.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use hrl_client::{BlockingClient, proto};
use hrl_tests::{SlurmCluster, TestServer};
use serde_json::{Value, json};

use crate::batches::{data_copy, free_space, str_of, write};

/// A server whose batches can go to `cluster`, with the array throttle `throttle` and
/// `runs_per_task` runs packed into each array task.
fn slurm_server(
    data: &Path,
    cluster: &SlurmCluster,
    throttle: usize,
    runs_per_task: usize,
) -> anyhow::Result<TestServer> {
    let shared = cluster.dir("shared")?;
    TestServer::builder()
        .config(json!({ "limits": { "max_mpc_samples": 8192 }, "batches": {
            "max_concurrent_runs": 2,
            "max_runs_per_batch": 50,
            "slurm": { "shared_dir": shared, "poll_interval_ms": 200,
                       "max_concurrent_runs": throttle, "runs_per_task": runs_per_task } } }))
        .env("SLURM_CONF", &cluster.conf().to_string_lossy())
        .data_dir(data)
        .start()
}

/// Polls the batch until it is done (at most `timeout`).
fn wait_done(client: &BlockingClient, id: &str, timeout: Duration) -> anyhow::Result<proto::Batch> {
    let deadline = Instant::now() + timeout;
    loop {
        let b = client.get_batch(id)?;
        if b.done {
            return Ok(b);
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "batch {id} not done within {timeout:?}: {b:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn submit(server: &TestServer, dir: &Path, name: &str, spec: &Value) -> anyhow::Result<String> {
    let file = write(dir, &format!("{name}.json"), spec)?;
    let b = server
        .hrl(&["--json", "batch", "submit", &file])?
        .ok()?
        .json()?;
    str_of(&b, "id")
}

/// The single Slurm job of a batch (every run of one attempt is in one array).
fn only_job(b: &proto::Batch) -> anyhow::Result<String> {
    let mut jobs: Vec<&str> = b.runs.iter().map(|r| r.backend_job.as_str()).collect();
    jobs.sort_unstable();
    jobs.dedup();
    anyhow::ensure!(
        jobs.len() == 1 && !jobs[0].is_empty(),
        "one job per batch expected: {b:?}"
    );
    Ok(jobs[0].to_owned())
}

/// Submits a Slurm batch of three runs named `name` (run 1 long), waits until run 1's process
/// runs on the node and kills it with SIGKILL; returns the batch id.
fn run_1_killed_on_the_node(server: &TestServer, dir: &Path, name: &str) -> anyhow::Result<String> {
    let id = submit(
        server,
        dir,
        name,
        &json!({ "name": name, "library": "tiny", "backend": "slurm",
                 "runs": [free_space(0, 20), free_space(1, 3000), free_space(2, 20)] }),
    )?;
    let pattern = format!("batches/{id}/spec.json --index 1 ");
    hrl_tests::wait_until(
        Duration::from_secs(60),
        "run 1's process on the node",
        || {
            Ok(Command::new("pgrep")
                .args(["-f", &pattern])
                .output()?
                .status
                .success())
        },
    )?;
    let killed = Command::new("pkill")
        .args(["-9", "-f", &pattern])
        .status()?;
    anyhow::ensure!(killed.success(), "pkill found run 1");
    Ok(id)
}

/// A run's stored TaskResult without its wall time (the only field two runs may differ in).
fn result_without_wall(r: &proto::RunResult) -> anyhow::Result<Value> {
    let mut v: Value = serde_json::from_str(&r.result_json)?;
    if let Some(o) = v.as_object_mut() {
        o.remove("wall_secs");
    }
    Ok(v)
}

#[test]
fn batches_on_a_slurm_cluster() -> anyhow::Result<()> {
    let Some(cluster) = SlurmCluster::start()? else {
        return Ok(());
    };
    let (data, _f) = data_copy()?;
    let work = tempfile::tempdir()?;
    let mut server = slurm_server(data.path(), &cluster, 2, 1)?;
    let client = BlockingClient::connect(&server.url())?;

    // 1. Twelve runs on Slurm equal the same twelve on the local backend, number for number.
    let runs: Vec<Value> = (0..12).map(|s| free_space(s, 20)).collect();
    let local = submit(
        &server,
        work.path(),
        "local",
        &json!({ "name": "eq-local", "library": "tiny", "runs": runs }),
    )?;
    let on_slurm = submit(
        &server,
        work.path(),
        "slurm",
        &json!({ "name": "eq-slurm", "library": "tiny", "runs": runs,
                                   "backend": "slurm" }),
    )?;
    let l = wait_done(&client, &local, Duration::from_secs(120))?;
    let s = wait_done(&client, &on_slurm, Duration::from_secs(120))?;
    assert_eq!(l.backend, "local");
    assert_eq!(s.backend, "slurm");
    assert_eq!(s.state, proto::BatchState::Succeeded as i32, "{s:?}");
    assert_eq!(l.state, proto::BatchState::Succeeded as i32, "{l:?}");
    let job = only_job(&s)?;
    let tasks = cluster.tasks_of(&job)?;
    assert_eq!(
        tasks,
        (0..12)
            .map(|i| (i, "COMPLETED".to_owned()))
            .collect::<Vec<_>>(),
        "Slurm ran each run once"
    );
    let (lr, sr) = (
        client.batch_results(&local, true)?,
        client.batch_results(&on_slurm, true)?,
    );
    assert_eq!(sr.runs.len(), 12, "{sr:?}");
    for (a, b) in lr.runs.iter().zip(&sr.runs) {
        assert_eq!(a.index, b.index);
        assert_eq!(
            result_without_wall(a)?,
            result_without_wall(b)?,
            "run {}",
            a.index
        );
    }
    assert_eq!(lr.table_text, sr.table_text);

    // Deleting a Slurm batch removes its directory on the shared file system too (its spec,
    // scripts, logs and outcomes), and nothing of the other batches.
    let batch_dir = cluster.dir("shared")?.join("batches").join(&on_slurm);
    assert!(
        batch_dir.join("results").is_dir(),
        "{}",
        batch_dir.display()
    );
    client.delete_batch(&on_slurm)?;
    assert!(!batch_dir.exists(), "{} left behind", batch_dir.display());
    assert!(client.get_batch(&local).is_ok());

    // A node checks a run against the limits of the server that accepted it (in the spec
    // file): mpc_samples 5000 is within this server's 8192, above the default 4096.
    let above_default = submit(
        &server,
        work.path(),
        "limits",
        &json!({ "name": "limits", "library": "tiny", "backend": "slurm",
                 "runs": [{ "task": "free_space", "seed": 0, "overrides":
                     { "episodes": 1, "episode_steps": 5, "mpc_samples": 5000 } }] }),
    )?;
    let done = wait_done(&client, &above_default, Duration::from_secs(120))?;
    assert_eq!(done.state, proto::BatchState::Succeeded as i32, "{done:?}");

    // 2. Cancel: the long run and the queued ones end CANCELLED, in hrl and in Slurm.
    let id = submit(
        &server,
        work.path(),
        "cancel",
        &json!({ "name": "cancel", "library": "tiny", "backend": "slurm",
                             "runs": [free_space(0, 1_000_000), free_space(1, 1_000_000),
                                      free_space(2, 20), free_space(3, 20)] }),
    )?;
    hrl_tests::wait_until(
        Duration::from_secs(60),
        "runs 0 and 1 to run on Slurm and report progress from the node",
        || {
            let b = client.get_batch(&id)?;
            Ok(b.runs.iter().take(2).all(|r| {
                r.state == proto::RunState::Running as i32 && r.env_steps > 0 && r.fraction > 0.0
            }))
        },
    )?;
    let job = only_job(&client.get_batch(&id)?)?;
    let b = client.cancel_batch(&id)?;
    assert!(b.cancel_requested);
    let done = wait_done(&client, &id, Duration::from_secs(60))?;
    assert_eq!(done.state, proto::BatchState::Cancelled as i32, "{done:?}");
    assert_eq!(
        done.counts.as_ref().map(|c| c.cancelled),
        Some(4),
        "{done:?}"
    );
    assert_eq!(done.runs[0].error, "cancelled while running", "{done:?}");
    let mut last = Vec::new();
    let cancelled = hrl_tests::wait_until(Duration::from_secs(30), "Slurm to cancel", || {
        last = cluster.tasks_of(&job)?;
        Ok(last.iter().all(|(_, st)| st == "CANCELLED"))
    });
    assert!(cancelled.is_ok(), "job {job}'s tasks: {last:?}");
    assert!(client.batch_results(&id, false)?.runs.is_empty());

    // 3. A task killed mid-run fails with Slurm's reason; retry runs only it, once more.
    let id = run_1_killed_on_the_node(&server, work.path(), "kill-task")?;
    let done = wait_done(&client, &id, Duration::from_secs(60))?;
    assert_eq!(done.state, proto::BatchState::Failed as i32, "{done:?}");
    let failed = &done.runs[1];
    assert_eq!(failed.state, proto::RunState::Failed as i32, "{done:?}");
    assert!(
        failed.error.contains("Slurm task") && failed.error.contains("FAILED"),
        "the error names the Slurm task and its state: {}",
        failed.error
    );
    eprintln!("slurm e2e: run 1 killed with SIGKILL → {}", failed.error);
    let first_job = only_job(&done)?;
    let retried = server
        .hrl(&["--json", "batch", "retry", &id])?
        .ok()?
        .json()?;
    assert_eq!(retried["state"], "SUCCEEDED", "{retried}");
    let done = client.get_batch(&id)?;
    let attempts: Vec<u32> = done.runs.iter().map(|r| r.attempts).collect();
    assert_eq!(attempts, [1, 2, 1], "only run 1 ran again: {done:?}");
    assert_ne!(
        done.runs[1].backend_job, first_job,
        "the retry is a new job"
    );
    assert_eq!(
        cluster.tasks_of(&done.runs[1].backend_job)?,
        vec![(1, "COMPLETED".to_owned())]
    );
    assert_eq!(client.batch_results(&id, false)?.runs.len(), 3);

    // 4. kill -9 of the server while array tasks run: after the restart it re-attaches to the
    //    same job, ingests what finished meanwhile, and nothing runs twice.
    let id = submit(
        &server,
        work.path(),
        "kill-server",
        &json!({ "name": "kill-server", "library": "tiny", "backend": "slurm",
                             "runs": (0..5).map(|s| free_space(s, 1500)).collect::<Vec<_>>() }),
    )?;
    drop(client);
    let client = BlockingClient::connect(&server.url())?;
    hrl_tests::wait_until(Duration::from_secs(60), "a run to finish on Slurm", || {
        let b = client.get_batch(&id)?;
        Ok(b.counts.as_ref().is_some_and(|c| c.succeeded >= 1))
    })?;
    let before = client.get_batch(&id)?;
    anyhow::ensure!(
        !before.done,
        "the batch finished before the kill: make its runs longer"
    );
    let job = only_job(&before)?;
    drop(client);
    server.kill_hard()?;
    std::thread::sleep(Duration::from_secs(2));
    let server = slurm_server(data.path(), &cluster, 2, 1)?;
    let client = BlockingClient::connect(&server.url())?;
    let done = wait_done(&client, &id, Duration::from_secs(120))?;
    assert_eq!(
        done.state,
        proto::BatchState::Succeeded as i32,
        "{done:?}\n{}",
        server.log()
    );
    assert_eq!(
        only_job(&done)?,
        job,
        "the restarted server followed the same job"
    );
    let attempts: Vec<u32> = done.runs.iter().map(|r| r.attempts).collect();
    assert_eq!(attempts, [1; 5], "{done:?}");
    assert_eq!(
        cluster.tasks_of(&job)?,
        (0..5)
            .map(|i| (i, "COMPLETED".to_owned()))
            .collect::<Vec<_>>()
    );
    eprintln!(
        "slurm e2e: kill -9 with {} of 5 runs succeeded; after the restart: {:?}, attempts \
         {attempts:?}, job {job} tasks {:?}",
        before.counts.as_ref().map_or(0, |c| c.succeeded),
        done.counts,
        cluster.tasks_of(&job)?
    );
    let results = client.batch_results(&id, false)?;
    assert_eq!(
        results.runs.iter().map(|r| r.index).collect::<Vec<_>>(),
        [0, 1, 2, 3, 4]
    );
    server.assert_serving()?;
    drop(client);
    drop(server);

    // 5. Runs packed three to an array task (`runs_per_task`): the same results as the local
    //    backend, one task per pack; a run killed inside a pack fails alone (the pack goes on
    //    to its next run), and the retry runs only it.
    let (packed_data, _g) = data_copy()?;
    let server = slurm_server(packed_data.path(), &cluster, 2, 3)?;
    let client = BlockingClient::connect(&server.url())?;
    let id = submit(
        &server,
        work.path(),
        "packed",
        &json!({ "name": "packed", "library": "tiny", "backend": "slurm",
                 "runs": &runs[..7] }),
    )?;
    let done = wait_done(&client, &id, Duration::from_secs(120))?;
    assert_eq!(done.state, proto::BatchState::Succeeded as i32, "{done:?}");
    let job = only_job(&done)?;
    let tasks: Vec<&str> = done.runs.iter().map(|r| r.backend_task.as_str()).collect();
    let first = |i: u32| format!("{job}_{i}");
    assert_eq!(
        tasks,
        [
            first(0),
            first(0),
            first(0),
            first(3),
            first(3),
            first(3),
            first(6)
        ],
        "{done:?}"
    );
    assert_eq!(
        cluster.tasks_of(&job)?,
        [0, 3, 6].map(|i| (i, "COMPLETED".to_owned())),
        "one Slurm task per pack"
    );
    let packed = client.batch_results(&id, true)?;
    assert_eq!(packed.runs.len(), 7, "{packed:?}");
    for (a, b) in lr.runs.iter().zip(&packed.runs) {
        assert_eq!(
            result_without_wall(a)?,
            result_without_wall(b)?,
            "run {}",
            a.index
        );
    }
    let id = run_1_killed_on_the_node(&server, work.path(), "packed-kill")?;
    let done = wait_done(&client, &id, Duration::from_secs(60))?;
    let states: Vec<i32> = done.runs.iter().map(|r| r.state).collect();
    let (ok, failed) = (
        proto::RunState::Succeeded as i32,
        proto::RunState::Failed as i32,
    );
    assert_eq!(states, [ok, failed, ok], "{done:?}");
    assert!(
        done.runs[1]
            .error
            .contains(&format!("Slurm task {}_0", only_job(&done)?)),
        "the error names the pack's task: {}",
        done.runs[1].error
    );
    eprintln!("slurm e2e: run 1 of a pack killed → {}", done.runs[1].error);
    let retried = server
        .hrl(&["--json", "batch", "retry", &id])?
        .ok()?
        .json()?;
    assert_eq!(retried["state"], "SUCCEEDED", "{retried}");
    let done = client.get_batch(&id)?;
    let attempts: Vec<u32> = done.runs.iter().map(|r| r.attempts).collect();
    assert_eq!(attempts, [1, 2, 1], "only run 1 ran again: {done:?}");
    assert_eq!(
        done.runs[1].backend_task,
        format!("{}_1", done.runs[1].backend_job),
        "the retried run is a pack of its own"
    );
    server.assert_serving()?;
    drop(client);
    drop(server);

    // 6. Library training on Slurm (jobs.backend = "slurm"): one array task per behaviour,
    //    checkpoints in the shared directory; the library equals the one the same spec gives
    //    on the local workers, tensor for tensor.
    let spec = work.path().join("lib.json");
    std::fs::write(
        &spec,
        hrl_tests::tiny_library_spec("on-slurm", 2, 600, 200, 100).to_string(),
    )?;
    let spec = spec.to_string_lossy().into_owned();
    let train = |server: &TestServer| -> anyhow::Result<std::path::PathBuf> {
        let op = server
            .hrl(&["--json", "behaviours", "train", "--spec", &spec, "--watch"])?
            .ok()?
            .json()?;
        let id = str_of(&op, "library_id")?;
        Ok(server.data_dir().join("libraries").join(id))
    };
    let local_data = tempfile::tempdir()?;
    let local = TestServer::builder().data_dir(local_data.path()).start()?;
    let local_lib = train(&local)?;
    let slurm_data = tempfile::tempdir()?;
    let shared = cluster.dir("shared")?;
    let on_slurm = TestServer::builder()
        .config(json!({ "jobs": { "backend": "slurm", "workers": 2 },
                        "batches": { "slurm": { "shared_dir": shared, "poll_interval_ms": 200 } } }))
        .env("SLURM_CONF", &cluster.conf().to_string_lossy())
        .data_dir(slurm_data.path())
        .start()?;
    let slurm_lib = train(&on_slurm)?;
    for file in ["library.safetensors", "dynamics.safetensors"] {
        let (a, b) = (
            std::fs::read(local_lib.join(file))?,
            std::fs::read(slurm_lib.join(file))?,
        );
        assert_eq!(
            tensors(&a)?,
            tensors(&b)?,
            "{file} differs between the local and the Slurm training"
        );
    }
    eprintln!("slurm e2e: a 2-behaviour library trained as a job array equals the local one");

    // 7. Cancelling a training on Slurm cancels its whole array.
    let long = work.path().join("long.json");
    std::fs::write(
        &long,
        hrl_tests::tiny_library_spec("long", 2, 200_000, 1000, 100).to_string(),
    )?;
    let op = on_slurm
        .hrl(&[
            "--json",
            "behaviours",
            "train",
            "--spec",
            &long.to_string_lossy(),
        ])?
        .ok()?
        .json()?;
    let op_id = str_of(&op, "id")?;
    let job_file = shared.join("trainings").join(&op_id).join("slurm-job");
    hrl_tests::wait_until(
        Duration::from_secs(60),
        "the training's 2 tasks to run",
        || {
            let Ok(job) = std::fs::read_to_string(&job_file) else {
                return Ok(false);
            };
            let tasks = cluster.tasks_of(job.trim())?;
            Ok(tasks.len() == 2 && tasks.iter().all(|(_, st)| st == "RUNNING"))
        },
    )?;
    let job = std::fs::read_to_string(&job_file)?.trim().to_owned();
    on_slurm.hrl(&["op", "cancel", &op_id])?.ok()?;
    let mut last = Value::Null;
    let stopped = hrl_tests::wait_until(Duration::from_secs(60), "the operation to end", || {
        last = on_slurm
            .hrl(&["--json", "op", "get", &op_id])?
            .ok()?
            .json()?;
        Ok(last["state"] == "CANCELLED")
    });
    assert!(stopped.is_ok(), "{last}");
    let mut tasks = Vec::new();
    let cancelled = hrl_tests::wait_until(Duration::from_secs(30), "Slurm to cancel", || {
        tasks = cluster.tasks_of(&job)?;
        Ok(tasks.iter().all(|(_, st)| st == "CANCELLED"))
    });
    assert!(cancelled.is_ok(), "job {job}'s tasks: {tasks:?}");
    on_slurm.assert_serving()
}

/// A tensor of a safetensors file: dtype, shape, bytes.
type Tensor = (Value, Value, Vec<u8>);

/// The tensors of a safetensors file by name.
fn tensors(file: &[u8]) -> anyhow::Result<BTreeMap<String, Tensor>> {
    let n = u64::from_le_bytes(
        file.get(..8)
            .and_then(|b| b.try_into().ok())
            .unwrap_or_default(),
    );
    let n = usize::try_from(n)?;
    let header: Value = serde_json::from_slice(file.get(8..8 + n).unwrap_or_default())?;
    let data = file.get(8 + n..).unwrap_or_default();
    let mut out = BTreeMap::new();
    for (name, t) in header.as_object().into_iter().flatten() {
        if name == "__metadata__" {
            continue;
        }
        let offsets = &t["data_offsets"];
        let (from, to) = (
            offsets[0].as_u64().unwrap_or(0),
            offsets[1].as_u64().unwrap_or(0),
        );
        let bytes = data
            .get(usize::try_from(from)?..usize::try_from(to)?)
            .unwrap_or_default()
            .to_vec();
        out.insert(
            name.clone(),
            (t["dtype"].clone(), t["shape"].clone(), bytes),
        );
    }
    Ok(out)
}

/// What a requeued training task does: `hrl-server train` killed (SIGKILL) after a checkpoint
/// and started again resumes from the checkpoint, and ends with the same behaviour as a run
/// that was never interrupted. (Slurm's own `scontrol requeue` was tried by hand: it works, but
/// Slurm holds a requeued task for about 3 minutes before it starts again.)
#[test]
fn a_killed_training_task_resumes_from_its_checkpoint() -> anyhow::Result<()> {
    let work = tempfile::tempdir()?;
    let spec = work.path().join("lib.json");
    std::fs::write(
        &spec,
        hrl_tests::tiny_library_spec("resume", 1, 4000, 500, 100).to_string(),
    )?;
    let train = |dir: &Path, progress: &Path| -> anyhow::Result<std::process::Child> {
        Ok(Command::new(hrl_tests::server_bin()?)
            .args(["train", "--spec"])
            .arg(&spec)
            .args(["--behaviour", "0", "--checkpoint-dir"])
            .arg(dir)
            .arg("--progress")
            .arg(progress)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()?)
    };
    let (straight, interrupted) = (
        work.path().join("straight"),
        work.path().join("interrupted"),
    );
    let progress = work.path().join("progress.json");
    let out = train(&straight, &work.path().join("p0.json"))?.wait_with_output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let mut child = train(&interrupted, &progress)?;
    hrl_tests::wait_until(
        Duration::from_secs(60),
        "a checkpoint past step 500",
        || {
            let p: Option<Value> = std::fs::read(&progress)
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok());
            Ok(p.is_some_and(|p| p["env_steps"].as_u64().is_some_and(|s| s >= 1000)))
        },
    )?;
    child.kill()?;
    let killed = child.wait_with_output()?;
    assert!(
        !killed.status.success(),
        "it was still training when killed"
    );
    let out = train(&interrupted, &progress)?.wait_with_output()?;
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("resumed=true"),
        "the second start resumed: {log}"
    );
    // The final checkpoints hold the same networks, optimiser state and counters.
    let mut files: Vec<_> = std::fs::read_dir(&straight)?
        .map(|e| e.map(|e| e.file_name()))
        .collect::<Result<_, _>>()?;
    files.sort();
    assert!(!files.is_empty());
    for f in files {
        let (a, b) = (
            std::fs::read(straight.join(&f))?,
            std::fs::read(interrupted.join(&f))?,
        );
        if f == "checkpoint.json" {
            // Equal but for wall-clock times: when each was written, and the seconds spent
            // training (a resumed run also spent the killed run's seconds).
            let strip = |bytes: &[u8]| -> anyhow::Result<Value> {
                let mut v: Value = serde_json::from_slice(bytes)?;
                if let Some(o) = v.as_object_mut() {
                    o.remove("written_unix_s");
                }
                if let Some(state) = v.get_mut("state").and_then(Value::as_object_mut) {
                    state.remove("train_secs");
                }
                Ok(v)
            };
            let (a, b) = (strip(&a)?, strip(&b)?);
            let differing: Vec<String> = a["state"]
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(k, v)| b["state"].get(k.as_str()) != Some(v))
                .map(|(k, _)| k.clone())
                .collect();
            assert!(
                a == b,
                "checkpoint.json differs after the resume: state keys {differing:?}"
            );
        } else if f.to_string_lossy().ends_with(".safetensors") {
            // Tensor by tensor: a file may list its tensors in another order.
            assert_eq!(tensors(&a)?, tensors(&b)?, "{f:?} differs after the resume");
        } else {
            assert!(a == b, "{f:?} differs after the resume");
        }
    }
    Ok(())
}
