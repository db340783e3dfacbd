//! A Python client generated from proto/hrl/v1/*.proto at test time (grpcio-tools), running
//! examples/python/env_random_walk.py: the any-language path of the API.

use std::ffi::OsStr;
use std::process::Command;
use std::time::Duration;

use hrl_tests::{
    COMMAND_TIMEOUT, TestServer, python, python_bin, repo_root, run, torch_python_bin,
};

#[test]
fn generated_python_client_walks_the_ant() -> anyhow::Result<()> {
    let python_path = python_bin()?;
    let server = TestServer::start()?;
    let gen_dir = tempfile::Builder::new()
        .prefix("hrl-e2e-pygen-")
        .tempdir()?;
    let repo = repo_root();

    // Generate the client the way the example's docs say.
    let mut generate = Command::new(repo.join("examples/python/generate_client.sh"));
    generate.arg(gen_dir.path()).env("PYTHON", &python_path);
    run(generate, None, COMMAND_TIMEOUT)?.ok()?;
    for f in [
        "hrl/v1/environment_pb2.py",
        "hrl/v1/environment_pb2_grpc.py",
    ] {
        assert!(gen_dir.path().join(f).is_file(), "protoc did not write {f}");
    }

    let script = repo.join("examples/python/env_random_walk.py");
    let addr = server.addr();
    let out = python(
        &[
            script.as_os_str(),
            OsStr::new(&addr),
            OsStr::new("--gen-dir"),
            gen_dir.path().as_os_str(),
            OsStr::new("--arena"),
            OsStr::new("cross"),
            OsStr::new("--seed"),
            OsStr::new("4"),
            OsStr::new("--batches"),
            OsStr::new("3"),
            OsStr::new("--batch-size"),
            OsStr::new("25"),
        ],
        gen_dir.path(),
        &[],
    )?
    .ok()?;
    let summary = out.json()?;
    assert_eq!(summary["arena"], "cross", "{out}");
    assert_eq!(summary["seed"], 4, "{out}");
    assert_eq!(summary["transitions"], 75, "{out}");
    assert_eq!(summary["steps"], 75, "{out}");
    assert_eq!(summary["observation_dims_ok"], true, "{out}");
    assert_eq!(
        summary["layout"],
        serde_json::json!({"low": 27, "mid": 7, "high": 2, "action_dim": 8, "nq": 15, "nv": 14}),
        "{out}"
    );
    assert!(summary["falls"].as_u64().is_some_and(|f| f <= 75), "{out}");
    assert_ne!(
        summary["start_xy"], summary["final_xy"],
        "the ant moved: {out}"
    );
    assert_eq!(summary["deleted"], true, "{out}");

    // The script cleaned up after itself, and the server is fine.
    let client = hrl_client::BlockingClient::connect(&server.url())?;
    assert!(client.list_environments()?.is_empty());
    server.assert_serving()
}

#[test]
fn python_example_reports_grpc_errors() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let gen_dir = tempfile::Builder::new()
        .prefix("hrl-e2e-pygen-")
        .tempdir()?;
    let mut generate = Command::new(repo_root().join("examples/python/generate_client.sh"));
    generate.arg(gen_dir.path()).env("PYTHON", python_bin()?);
    run(generate, None, COMMAND_TIMEOUT)?.ok()?;
    let script = repo_root().join("examples/python/env_random_walk.py");
    let addr = server.addr();
    let out = python(
        &[
            script.as_os_str(),
            OsStr::new(&addr),
            OsStr::new("--gen-dir"),
            gen_dir.path().as_os_str(),
            OsStr::new("--arena"),
            OsStr::new("atlantis"),
        ],
        gen_dir.path(),
        &[],
    )?
    .failed()?;
    assert!(out.stderr.contains("INVALID_ARGUMENT"), "{out}");
    assert!(out.stderr.contains("arena"), "{out}");
    Ok(())
}

/// Runs a script of the Python package (`python/` on the path) and parses the JSON summary it
/// prints as its last line.
fn python_summary(args: &[&OsStr]) -> anyhow::Result<serde_json::Value> {
    let repo = repo_root();
    let python_path = repo.join("python");
    let out = python(args, &repo, &[("PYTHONPATH", python_path.as_os_str())])?.ok()?;
    let last = out
        .stdout
        .lines()
        .last()
        .ok_or_else(|| anyhow::anyhow!("no output: {out}"))?;
    Ok(serde_json::from_str(last)?)
}

/// The Python package (`python/`): its generated code is what `proto/` generates now, and
/// `python/tests/test_remote_ant.py` passes against this server: Gymnasium's env checker,
/// `hrl/RemoteAnt-v0` equal to a local `gymnasium.make("Ant-v5")` (same seeds and actions, two
/// runs of 1200 steps through terminations and truncations), `RemoteAntVector` equal to a
/// `SyncVectorEnv` of two, `RemoteEnvPool` (StepPool) equal to one Ant-v5 per environment,
/// errors that say what to fix.
#[test]
fn python_package_is_fresh_and_remote_ant_equals_ant_v5() -> anyhow::Result<()> {
    let repo = repo_root();
    let gen_dir = tempfile::Builder::new()
        .prefix("hrl-e2e-pyfresh-")
        .tempdir()?;
    let mut generate = Command::new(repo.join("examples/python/generate_client.sh"));
    generate.arg(gen_dir.path()).env("PYTHON", python_bin()?);
    run(generate, None, COMMAND_TIMEOUT)?.ok()?;
    for entry in std::fs::read_dir(gen_dir.path().join("hrl/v1"))? {
        let path = entry?.path();
        let name = path.file_name().unwrap_or_default();
        let committed = repo.join("python/hrl/v1").join(name);
        assert!(
            std::fs::read(&committed).ok() == Some(std::fs::read(&path)?),
            "python/hrl/v1/{} is stale: regenerate it with examples/python/generate_client.sh \
             python",
            name.to_string_lossy()
        );
    }

    let server = TestServer::start()?;
    let script = repo.join("python/tests/test_remote_ant.py");
    let addr = server.addr();
    let summary = python_summary(&[script.as_os_str(), OsStr::new(&addr)])?;
    let worst = |k: &str| summary[k].as_f64().unwrap_or(f64::INFINITY);
    assert!(worst("worst_obs") <= 1e-9, "{summary}");
    assert!(worst("worst_reward") <= 1e-9, "{summary}");
    // Ant-v5's info keys (positions, velocities, reward terms), at reset and every step.
    assert!(worst("worst_info") <= 1e-9, "{summary}");
    let ends: u64 = summary["runs"]
        .as_array()
        .map(|r| r.iter().filter_map(|r| r["episode_ends"].as_u64()).sum())
        .unwrap_or(0);
    assert!(
        ends > 0,
        "no episode ended, so terminations went untested: {summary}"
    );
    // gym.make_vec (RemoteAntVector) against gymnasium.vector.SyncVectorEnv of two Ant-v5,
    // in both autoreset modes: observations, rewards, ends and every info key with its mask.
    for key in ["vector", "vector_same_step"] {
        let vector = &summary[key];
        for what in ["obs", "reward", "info"] {
            assert!(
                vector[what].as_f64().is_some_and(|d| d <= 1e-9),
                "{key} {what}: {summary}"
            );
        }
        assert!(
            vector["episode_ends"].as_u64().is_some_and(|n| n > 0),
            "{key}: {summary}"
        );
        let has = |k: &str| {
            vector["info_keys"]
                .as_array()
                .is_some_and(|keys| keys.iter().any(|x| x == k))
        };
        assert!(has("x_position") && has("_x_position"), "{key}: {summary}");
        if key == "vector_same_step" {
            assert!(has("final_obs") && has("final_info"), "{key}: {summary}");
        }
    }
    // hrl.envpool.RemoteEnvPool (4 environments received 2 at a time over one StepPool call)
    // against a local Ant-v5 per environment: equal, through resets, in any finishing order.
    let pool = &summary["envpool"];
    for what in ["obs", "reward"] {
        assert!(
            pool[what].as_f64().is_some_and(|d| d <= 1e-9),
            "envpool {what}: {summary}"
        );
    }
    assert!(
        pool["episode_ends"].as_u64().is_some_and(|n| n > 0),
        "{summary}"
    );
    assert!(
        pool["orders"].as_u64().is_some_and(|n| n > 1),
        "the environments always finished in one order: {summary}"
    );
    let errors = &summary["errors"];
    assert!(
        errors["wrong_shape"]
            .as_str()
            .is_some_and(|m| m.contains("expected (8,)")),
        "{summary}"
    );
    assert!(
        errors["dead_server"]
            .as_str()
            .is_some_and(|m| m.contains("is the server running")),
        "{summary}"
    );
    server.assert_serving()
}

/// `python/tests/test_render.py`: `hrl/RemoteAnt-v0` with `render_mode="rgb_array"` renders
/// the frames a local `gymnasium.make("Ant-v5", render_mode="rgb_array")` does (same seed and
/// actions, pixel for pixel), `RecordVideo` over it writes an H.264 MP4 that ffmpeg decodes
/// with a frame per step plus the reset's, `RemoteAntVector.render()` and depth frames work,
/// and bad modes, cameras and sizes are refused with what to fix.
#[test]
fn python_remote_ant_renders_like_ant_v5_and_records_video() -> anyhow::Result<()> {
    let repo = repo_root();
    let server = TestServer::start()?;
    let videos = tempfile::Builder::new()
        .prefix("hrl-e2e-video-")
        .tempdir()?;
    let script = repo.join("python/tests/test_render.py");
    let python_path = repo.join("python");
    let addr = server.addr();
    let out = python(
        &[
            script.as_os_str(),
            OsStr::new(&addr),
            videos.path().as_os_str(),
        ],
        &repo,
        &[
            ("PYTHONPATH", python_path.as_os_str()),
            ("MUJOCO_GL", OsStr::new("egl")),
        ],
    )?
    .ok()?;
    let summary: serde_json::Value = serde_json::from_str(out.stdout.lines().last().unwrap_or(""))?;
    let equal = &summary["equal"];
    assert!(equal["frames_compared"].as_u64() >= Some(3), "{summary}");
    assert_eq!(equal["worst_differing_bytes"], 0, "{summary}");
    let video = &summary["video"];
    assert_eq!(video["codec"], "h264", "{summary}");
    assert_eq!(
        video["video_size"],
        serde_json::json!([320, 240]),
        "{summary}"
    );
    assert_eq!(video["video_fps"], 20.0, "{summary}");
    // RecordVideo keeps the reset's frame and one per step; moviepy then writes
    // floor(n / fps * fps) of them, which drops the last one when n / fps rounds down.
    let recorded = video["recorded_frames"].as_u64().unwrap_or(0);
    assert_eq!(
        Some(recorded),
        video["steps"].as_u64().map(|s| s + 1),
        "{summary}"
    );
    let decoded = video["video_frames"].as_u64().unwrap_or(0);
    assert!(decoded == recorded || decoded + 1 == recorded, "{summary}");
    assert_eq!(summary["vector_depth"]["vector_frames"], 2, "{summary}");
    let errors = &summary["errors"];
    for (k, says) in [
        ("bad_mode", "rgb_array"),
        ("unknown_camera", "overhead"),
        ("too_wide", "limits.max_frame_width"),
    ] {
        assert!(
            errors[k].as_str().is_some_and(|m| m.contains(says)),
            "{k}: {summary}"
        );
    }
    server.assert_serving()
}

/// `python/tests/test_antmaze.py`: `hrl/AntMaze_*-v5` equal to Gymnasium-Robotics' own
/// `AntMaze_*-v5` (`gymnasium_robotics` from PyPI): the same maps, and with the same seeds,
/// actions and reset options the same observations, rewards, terminated, truncated and `info`
/// (`success` included) over 1,920 steps, through the U-maze's 700-step limit, tasks that end
/// at the goal, targets that move, a map of one's own and Ant-v5's keyword arguments; HER's
/// vectorised `compute_reward`; Gymnasium's env checker; `render()` drawing the goal; errors
/// for bad reset options.
#[test]
fn antmaze_equals_gymnasium_robotics() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let script = repo_root().join("python/tests/test_antmaze.py");
    let summary = python_summary(&[script.as_os_str(), OsStr::new(&server.addr())])?;
    for k in [
        "worst_obs",
        "worst_reward",
        "worst_info",
        "worst_her_reward",
    ] {
        assert!(
            summary[k].as_f64().is_some_and(|d| d <= 1e-9),
            "{k}: {summary}"
        );
    }
    // Every path of Gymnasium-Robotics' goal logic was taken, not only the common one.
    for k in ["truncations", "terminations", "successes", "goal_moves"] {
        assert!(summary[k].as_u64().is_some_and(|n| n > 0), "{k}: {summary}");
    }
    // Only the checker's note on unbounded Boxes, which Ant-v5 gets too.
    let warnings = summary["check_env_warnings"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert!(
        warnings
            .iter()
            .all(|w| w.as_str().is_some_and(|w| w.contains("infinity"))),
        "{summary}"
    );
    let error = |k: &str, needle: &str| {
        assert!(
            summary["errors"][k]
                .as_str()
                .is_some_and(|m| m.contains(needle)),
            "{k}: {summary}"
        );
    };
    // render() shows the goal: a ball of some pixels in a 160 x 160 frame from the top.
    assert_eq!(summary["frame_shape"], serde_json::json!([160, 160, 3]));
    assert!(
        summary["goal_pixels"]
            .as_u64()
            .is_some_and(|n| (4..2000).contains(&n)),
        "{summary}"
    );
    error("wall_cell", "is a wall cell");
    error("outside", "lies outside");
    error("unknown_option", "only 'goal_cell' and 'reset_cell'");
    server.assert_serving()
}

/// `python/tests/test_sb3.py` in the PyTorch venv: Stable-Baselines3's SAC (300 steps) and
/// PPO (256 steps) through `hrl.sb3.RemoteVecEnv` and through SB3's `make_vec_env` on
/// `hrl/RemoteAnt-v0`, each beside the same algorithm and seed on local Ant-v5s. Learning
/// moved the weights, and the two sides end with the same weights and replay buffers, through
/// time limits and falls; SB3's env checker passes on RemoteAnt; CleanRL's env setup works
/// from `--env-id hrl:hrl/RemoteAnt-v0` and `$HRL_ADDRESS` alone.
#[test]
fn stable_baselines3_trains_the_same_as_on_local_ant_v5() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let repo = repo_root();
    let mut cmd = Command::new(torch_python_bin()?);
    cmd.arg(repo.join("python/tests/test_sb3.py"))
        .arg(server.addr())
        .current_dir(&repo)
        .env("PYTHONPATH", repo.join("python"));
    let out = run(cmd, None, COMMAND_TIMEOUT)?.ok()?;
    let summary: serde_json::Value = serde_json::from_str(
        out.stdout
            .lines()
            .last()
            .ok_or_else(|| anyhow::anyhow!("no output: {out}"))?,
    )?;
    for run in [
        "sac_remote_vec_env",
        "ppo_remote_vec_env",
        "sac_make_vec_env",
        "ppo_make_vec_env",
    ] {
        let r = &summary[run];
        assert!(
            r["moved"].as_f64().is_some_and(|m| m > 0.0),
            "{run}: {summary}"
        );
        assert_eq!(r["weights"].as_f64(), Some(0.0), "{run}: {summary}");
        if run.starts_with("sac") {
            assert_eq!(r["buffer"].as_f64(), Some(0.0), "{run}: {summary}");
            assert!(
                r["episode_ends"].as_u64().is_some_and(|n| n > 0),
                "{run}: {summary}"
            );
        }
    }
    // CleanRL's env setup, from the env id alone: 300 steps into SB3's ReplayBuffer, and
    // RecordEpisodeStatistics saw the episodes end.
    let recipe = &summary["cleanrl_recipe"];
    assert_eq!(recipe["steps"].as_u64(), Some(300), "{summary}");
    assert!(
        recipe["episodes"].as_u64().is_some_and(|n| n > 0),
        "{summary}"
    );
    server.assert_serving()
}

/// `python/tests/test_connection.py`: every built-in arena resets at its start (30 zero-action
/// steps stand without a termination and move the ant less than 0.3 m), no warnings at
/// construction, `token=` and `$HRL_TOKEN` against a server that requires a token, and a
/// frozen server (SIGSTOP) raising `ConnectionError` from `step()`, `reset()` and `hrl.Client`
/// within their 3 s timeout; `hrl.Unavailable` is a `ConnectionError`; and TLS with a token,
/// through `root_certificates=` (RemoteAnt) and `credentials=` (hrl.Client).
#[test]
fn python_classes_start_in_the_arena_send_tokens_and_time_out() -> anyhow::Result<()> {
    let repo = repo_root();
    let server = TestServer::start()?;
    let token = "py-gym-token";
    let guarded = TestServer::builder().auth_token(token).start()?;
    let frozen = TestServer::start()?;
    let certificate = std::sync::Arc::new(hrl_tests::TestTls::generate()?);
    let secure = TestServer::builder()
        .tls(std::sync::Arc::clone(&certificate))
        .auth_token(token)
        .start()?;
    let pid = frozen
        .pid()
        .ok_or_else(|| anyhow::anyhow!("the server has no pid"))?
        .to_string();
    let script = repo.join("python/tests/test_connection.py");
    let (addr, guarded_addr, frozen_addr) = (server.addr(), guarded.addr(), frozen.addr());
    let summary = python_summary(&[
        script.as_os_str(),
        OsStr::new(&addr),
        OsStr::new(&guarded_addr),
        OsStr::new(token),
        OsStr::new(&frozen_addr),
        OsStr::new(&pid),
        OsStr::new(&secure.addr()),
        certificate.cert_file().as_os_str(),
    ])?;
    let arenas = summary["arenas"]
        .as_object()
        .map_or(0, serde_json::Map::len);
    assert!(arenas >= 7, "every built-in arena: {summary}");
    assert_eq!(
        summary["construction_warnings"],
        serde_json::json!([]),
        "{summary}"
    );
    assert!(
        summary["tokens"]["without"]
            .as_str()
            .is_some_and(|m| m.contains("UNAUTHENTICATED") && m.contains("HRL_TOKEN")),
        "{summary}"
    );
    let frozen_secs = &summary["frozen"];
    for k in ["step_secs", "reset_secs", "client_secs"] {
        assert!(
            frozen_secs[k]
                .as_f64()
                .is_some_and(|s| (2.5..6.0).contains(&s)),
            "{k}: {summary}"
        );
    }
    assert_eq!(summary["dead"]["client"], "Unavailable", "{summary}");
    assert_eq!(summary["tls"]["remote_ant"], "ok", "{summary}");
    frozen.assert_serving()?;
    secure.assert_serving()?;
    server.assert_serving()
}

/// `python/tests/test_floors.py`: a venv with exactly the lowest versions `pyproject.toml`
/// allows installs the package and imports it, generated gRPC code included.
#[test]
fn python_dependency_floors_are_true() -> anyhow::Result<()> {
    let repo = repo_root();
    let dir = tempfile::Builder::new()
        .prefix("hrl-e2e-floors-")
        .tempdir()?;
    let target = dir.path().join("venv");
    let script = repo.join("python/tests/test_floors.py");
    let summary = python_summary(&[script.as_os_str(), target.as_os_str()])?;
    let imported = &summary["imported"];
    for (k, want) in [
        ("grpcio", "1.85.1"),
        ("protobuf", "7.35.1"),
        ("gymnasium", "1.1.0"),
    ] {
        assert_eq!(imported[k], want, "{summary}");
    }
    Ok(())
}

/// Environments a client leaves behind go: `python/tests/test_cleanup.py` drops a RemoteAnt
/// (garbage collection deletes its environment at once) and then kills itself with SIGKILL
/// with a second one live, which the server deletes after `limits.environment_idle_secs`; an
/// environment an agent is attached to stays however idle.
#[test]
fn environments_of_gone_clients_are_deleted_and_agents_keep_theirs() -> anyhow::Result<()> {
    use std::os::unix::process::ExitStatusExt as _;
    let repo = repo_root();
    let server = TestServer::builder()
        .config(serde_json::json!({
            "limits": { "environment_idle_secs": 2 },
            "libraries": { "import_dirs": [repo.join("assets/libraries")] }
        }))
        .start()?;
    let client = hrl_client::BlockingClient::connect(&server.url())?;
    let kept = client
        .create_environment(hrl_client::proto::CreateEnvironmentRequest {
            arena: Some(hrl_client::builtin_arena("cross")),
            gear: 150,
            ..Default::default()
        })?
        .id;
    let agent = client.create_agent("gear150", &kept, "")?;
    let script = repo.join("python/tests/test_cleanup.py");
    let python_path = repo.join("python");
    let addr = server.addr();
    let out = python(
        &[script.as_os_str(), OsStr::new(&addr)],
        &repo,
        &[("PYTHONPATH", python_path.as_os_str())],
    )?;
    assert_eq!(
        out.status.signal(),
        Some(9),
        "the script kills itself: {out}"
    );
    let ids: serde_json::Value = serde_json::from_str(out.stdout.lines().last().unwrap_or(""))?;
    let listed = |id: &serde_json::Value| -> anyhow::Result<bool> {
        Ok(client
            .list_environments()?
            .iter()
            .any(|e| id.as_str() == Some(e.id.as_str())))
    };
    assert!(
        !listed(&ids["collected"])?,
        "garbage collection deleted it: {ids}"
    );
    assert!(
        listed(&ids["left"])?,
        "the killed client's environment is still there: {ids}"
    );
    hrl_tests::wait_until(
        Duration::from_secs(15),
        "the idle environment to go",
        || Ok(!listed(&ids["left"])?),
    )?;
    assert!(
        client.list_environments()?.iter().any(|e| e.id == kept),
        "the agent's environment stays"
    );
    assert_eq!(client.get_agent(&agent.id)?.env_id, kept);
    server.assert_serving()
}

/// Leases (`python/tests/test_lease.py`, idle limit 2 s): calls on one environment of a lease
/// keep its other environments alive for 5 s while those of other leases go; RenewLease and
/// ReleaseLease (every environment of the lease deleted at once); ListEnvironments by lease;
/// the limit's message names the leases; RemoteAnt's default lease is its process's own; an
/// unknown lease is NOT_FOUND and a malformed one INVALID_ARGUMENT.
#[test]
fn a_lease_keeps_its_environments_together_and_releases_them_at_once() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .config(serde_json::json!({
            "limits": { "environment_idle_secs": 2, "max_environments": 4 }
        }))
        .start()?;
    let script = repo_root().join("python/tests/test_lease.py");
    let summary = python_summary(&[script.as_os_str(), OsStr::new(&server.addr())])?;
    let yes = |k: &str| summary[k] == serde_json::json!(true);
    for k in [
        "default_lease_is_the_process's",
        "a",
        "b",
        "renewed",
        "listed_by_lease",
        "released",
    ] {
        assert!(yes(k), "{k}: {summary}");
    }
    assert!(
        !yes("c") && !yes("mine"),
        "the other leases' idle environments went: {summary}"
    );
    assert_eq!(summary["left_after_release"], 0, "{summary}");
    assert_eq!(summary["idle_secs"], 2, "{summary}");
    let says = |k: &str, needle: &str| {
        assert!(
            summary[k].as_str().is_some_and(|m| m.contains(needle)),
            "{k}: {summary}"
        );
    };
    says("limit", "2 created from 127.0.0.1 (lease 'test-lease')");
    says("renew_unknown", "NotFound");
    says("renew_bad", "InvalidArgument");
    server.assert_serving()
}

/// `hrl.client.Client` (`python/tests/test_client.py`) against a server that imported the
/// pretrained libraries: gear150 listed, an environment created, stepped and deleted, typed
/// errors (`NotFound` naming the id, `InvalidArgument`, `Unavailable`, `Unauthenticated`
/// against a second server that requires a token), an agent on gear150 in the cross arena
/// exploring 300 steps followed with `watch()` to the end, a short navigation stream, a filmed
/// navigation whose video is listed, downloaded (size and sha256 checked) and deleted, and a
/// one-run `free_space` batch watched to the end with its results.
#[test]
fn python_typed_client_drives_agents_and_batches() -> anyhow::Result<()> {
    let repo = repo_root();
    // The server runs in its data dir, so the import directory is given absolute.
    let server = TestServer::builder()
        .config(serde_json::json!({
            "libraries": { "import_dirs": [repo.join("assets/libraries")] }
        }))
        .start()?;
    let token = "py-client-token";
    let guarded = TestServer::builder().auth_token(token).start()?;
    let script = repo.join("python/tests/test_client.py");
    let (addr, guarded_addr) = (server.addr(), guarded.addr());
    let summary = python_summary(&[
        script.as_os_str(),
        OsStr::new(&addr),
        OsStr::new("--auth"),
        OsStr::new(&guarded_addr),
        OsStr::new(token),
    ])?;
    let text = |v: &serde_json::Value, needles: &[&str]| {
        v.as_str()
            .is_some_and(|s| needles.iter().all(|n| s.contains(n)))
    };
    assert!(
        summary["libraries"]
            .as_array()
            .is_some_and(|l| l.iter().any(|id| id == "gear150")),
        "{summary}"
    );
    let env = &summary["environment"];
    assert_eq!(env["transitions"], 5, "{summary}");
    assert_eq!(env["deleted"], true, "{summary}");
    assert!(
        text(
            &env["invalid_argument"],
            &["INVALID_ARGUMENT", "expected 8"]
        ),
        "{summary}"
    );
    assert!(
        text(&summary["not_found"], &["NOT_FOUND", "env-doesnotexist"]),
        "{summary}"
    );
    assert!(
        text(&summary["watch_unknown"], &["NOT_FOUND", "op-doesnotexist"]),
        "{summary}"
    );
    let agent = &summary["agent"];
    assert_eq!(agent["agent_arena"], "cross", "{summary}");
    assert!(
        agent["snapshots"].as_u64().is_some_and(|n| n >= 3),
        "watch() yielded several snapshots: {summary}"
    );
    assert_eq!(agent["last_done"], true, "{summary}");
    assert_eq!(
        agent["last_state"], "OPERATION_STATE_SUCCEEDED",
        "{summary}"
    );
    assert_eq!(agent["result"]["env_steps"], 300, "{summary}");
    assert!(
        agent["visited"].as_u64().is_some_and(|n| n > 1),
        "{summary}"
    );
    assert_eq!(agent["svg"], true, "{summary}");
    assert_eq!(
        agent["navigate_steps"], agent["navigate_result_steps"],
        "{summary}"
    );
    assert!(
        agent["navigate_steps"]
            .as_u64()
            .is_some_and(|n| (1..=40).contains(&n)),
        "{summary}"
    );
    // The exploration's TensorBoard events: one file (its counters), more than the header.
    assert_eq!(agent["tensorboard_files"], 1, "{summary}");
    assert!(
        agent["tensorboard_bytes"][0]
            .as_u64()
            .is_some_and(|n| n > 64),
        "{summary}"
    );
    // The short navigation's video: one frame at the start and one every 4 steps, downloaded
    // whole and checked, then deleted.
    let video = &agent["video"];
    let steps = video["steps"].as_u64().unwrap_or(0);
    assert_eq!(video["frames"].as_u64(), Some(1 + steps / 4), "{summary}");
    assert_eq!(video["size"], serde_json::json!([160, 120]), "{summary}");
    for key in ["bytes_match", "sha256_match", "mp4"] {
        assert_eq!(video[key], true, "{key}: {summary}");
    }
    assert_eq!(
        video["files_left"],
        serde_json::json!(["leg.mp4"]),
        "{summary}"
    );
    assert!(
        text(&video["not_found_after_delete"], &["NOT_FOUND", "vid-"]),
        "{summary}"
    );
    assert_eq!(video["listed_after_delete"], false, "{summary}");
    let batch = &summary["batch"];
    assert_eq!(batch["last_done"], true, "{summary}");
    assert_eq!(batch["state"], "BATCH_STATE_SUCCEEDED", "{summary}");
    assert_eq!(batch["runs"], 1, "{summary}");
    assert_eq!(batch["env_steps"], 20, "{summary}");
    assert_eq!(batch["normalised_distance_finite"], true, "{summary}");
    assert!(
        text(&batch["bad_spec"], &["INVALID_ARGUMENT", "runz"]),
        "{summary}"
    );
    assert!(text(&summary["unavailable"], &["UNAVAILABLE"]), "{summary}");
    let auth = &summary["auth"];
    assert!(
        text(&auth["missing"], &["UNAUTHENTICATED", "authorization"]),
        "{summary}"
    );
    assert!(text(&auth["wrong"], &["UNAUTHENTICATED"]), "{summary}");
    assert_eq!(auth["right_lists"], 0, "{summary}");

    // The script cleaned up after itself, and the servers are fine.
    let client = hrl_client::BlockingClient::connect(&server.url())?;
    assert!(client.list_environments()?.is_empty());
    assert!(client.list_agents()?.is_empty());
    guarded.assert_serving()?;
    server.assert_serving()
}
