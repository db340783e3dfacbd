//! Agents end to end: a tiny library trained over the API, its dynamics trained over the API,
//! an agent on the U maze that explores (watched, cancelled), its graph with an SVG, navigation
//! streams (direct and on the graph), bad input with its codes, a restart that keeps the agent
//! and its graph, the import of a pretrained library directory, and the CLI verbs.
//!
//! Everything is tiny (hidden [16, 16], 400 steps per behaviour, a few hundred exploration
//! steps), so the file runs in well under a minute on two cores.

use std::time::Duration;

use anyhow::Context as _;
use hrl_client::{BlockingClient, ClientError, builtin_arena, proto};
use hrl_tests::TestServer;
use serde_json::{Value, json};

/// A dynamics config that trains in a blink.
const TINY_DYNAMICS: &str = r#"{"hidden_sizes": [16, 16], "epochs": 3, "batch_size": 32}"#;

fn rpc_code<T: std::fmt::Debug>(r: Result<T, ClientError>) -> (tonic::Code, String) {
    match r {
        Err(ClientError::Rpc { code, message }) => (code, message),
        other => panic!("expected an RPC error, got {other:?}"),
    }
}

fn server(dir: &std::path::Path, extra: Value) -> anyhow::Result<TestServer> {
    let mut config = json!({ "jobs": { "workers": 2, "progress_persist_secs": 0 } });
    if let (Some(c), Some(e)) = (config.as_object_mut(), extra.as_object()) {
        for (k, v) in e {
            c.insert(k.clone(), v.clone());
        }
    }
    TestServer::builder().config(config).data_dir(dir).start()
}

fn succeeded(op: &proto::Operation) -> anyhow::Result<()> {
    anyhow::ensure!(
        op.state == proto::OperationState::Succeeded as i32,
        "operation {} ended {}: {:?}",
        op.id,
        hrl_client::operation_state_name(op),
        op.error
    );
    Ok(())
}

fn umaze(client: &BlockingClient) -> anyhow::Result<proto::Environment> {
    Ok(client.create_environment(proto::CreateEnvironmentRequest {
        arena: Some(builtin_arena("antmaze-umaze")),
        gear: 150,
        seed: 3,
        contact_forces: false,
        ..Default::default()
    })?)
}

fn navigate(agent: &str, goal: [f64; 2], max_steps: u64, direct: bool) -> proto::NavigateRequest {
    proto::NavigateRequest {
        agent_id: agent.to_owned(),
        goal_x: goal[0],
        goal_y: goal[1],
        max_steps,
        direct,
        video: None,
    }
}

#[test]
fn dynamics_agents_explore_graph_navigate_restart_import() -> anyhow::Result<()> {
    let data = tempfile::tempdir()?;
    let first = server(data.path(), json!({}))?;
    let client = BlockingClient::connect(&first.url())?;

    // A library, then an agent on it before it has dynamics: refused, saying what to do.
    let op = client
        .train_library(&hrl_tests::tiny_library_spec("tiny", 2, 400, 400, 200).to_string())?;
    let op = client.wait_operation(&op.id, |_| {})?;
    succeeded(&op)?;
    let lib = op.library_id.clone();
    let env = umaze(&client)?;
    let (code, msg) = rpc_code(client.create_agent(&lib, &env.id, ""));
    assert_eq!(code, tonic::Code::FailedPrecondition, "{msg}");
    assert!(
        msg.contains(&format!(
            "train dynamics first: hrl agent train-dynamics {lib}"
        )),
        "{msg}"
    );
    // Bad dynamics config and unknown library.
    let (code, msg) = rpc_code(client.train_dynamics(&lib, r#"{"epochs": "many"}"#));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.starts_with("config_json.epochs"), "{msg}");
    let (code, _) = rpc_code(client.train_dynamics("lib-nope", ""));
    assert_eq!(code, tonic::Code::NotFound);

    // Dynamics over the API: progress counts models, the result has the held-out errors.
    let op = client.train_dynamics(&lib, TINY_DYNAMICS)?;
    assert_eq!(op.kind, "train_dynamics");
    let mut seen_models = 0.0f64;
    let done = client.wait_operation(&op.id, |o| {
        if let Some(p) = &o.progress {
            seen_models = seen_models.max(p.counters.get("models_done").copied().unwrap_or(0.0));
        }
    })?;
    succeeded(&done)?;
    assert_eq!(seen_models, 2.0, "{done:?}");
    assert_eq!(done.result, format!("libraries/{lib}"));
    let result: Value = serde_json::from_str(&done.result_json)?;
    let models = result["models"].as_array().cloned().unwrap_or_default();
    assert_eq!(models.len(), 2, "{result}");
    assert_eq!(models[0]["behaviour"], "+x");
    assert!(models[0]["heldout_xy_error_mean"].is_number(), "{result}");
    assert!(models[0]["heldout_xy_error_p95"].is_number(), "{result}");
    assert!(
        first
            .data_dir()
            .join("libraries")
            .join(&lib)
            .join("dynamics/manifest.json")
            .is_file()
    );

    // The agent, its graph over the U maze.
    let agent = client.create_agent(&lib, &env.id, "")?;
    assert!(agent.id.starts_with("ag-"), "{agent:?}");
    assert!(
        agent.env_live && agent.arena == "antmaze-umaze",
        "{agent:?}"
    );
    let counts = agent.counts.unwrap_or_default();
    assert!(counts.nodes > 0 && counts.visited == 0, "{counts:?}");
    // One ant cannot be driven by two agents.
    let (code, msg) = rpc_code(client.create_agent(&lib, &env.id, ""));
    assert_eq!(code, tonic::Code::FailedPrecondition, "{msg}");
    assert!(
        msg.contains(&format!("is driven by agent '{}'", agent.id)),
        "{msg}"
    );
    assert_eq!(client.list_agents()?.len(), 1);

    // Explore a little: counters in the operation, the graph saved at the end.
    let op = client.explore(&agent.id, 300)?;
    assert_eq!(op.kind, "explore");
    let mut last_steps = 0.0f64;
    let done = client.wait_operation(&op.id, |o| {
        if let Some(p) = &o.progress {
            last_steps = p.counters.get("env_steps").copied().unwrap_or(0.0);
        }
    })?;
    succeeded(&done)?;
    let p = done.progress.clone().unwrap_or_default();
    for key in [
        "env_steps",
        "nodes_visited",
        "edges_known",
        "edges_feasible",
        "edges_blocked",
        "falls",
    ] {
        assert!(p.counters.contains_key(key), "{key} missing: {p:?}");
    }
    assert!(p.env_steps > 0 && p.env_steps <= 300, "{p:?}");
    assert_eq!(p.total_steps, 300);
    assert!(
        p.env_steps_per_sec > 0.0,
        "explorations report their speed: {p:?}"
    );
    assert_eq!(last_steps, p.env_steps as f64);
    let after = client.get_agent(&agent.id)?;
    assert_eq!(after.explore_steps, p.env_steps);
    let visited = after.counts.unwrap_or_default().visited;
    assert!(visited >= 1, "{after:?}");

    let graph = client.get_graph(&agent.id)?;
    assert!(
        graph.svg.contains("<svg"),
        "{}",
        &graph.svg[..graph.svg.len().min(200)]
    );
    assert_eq!(graph.nodes.len() as u64, visited);
    assert!(graph.columns > 0 && graph.rows > 0);
    assert!(graph.graph_json.contains("format_version"));

    // A cancelled exploration ends CANCELLED at its next step, with the graph saved.
    let long = client.explore(&agent.id, 200_000)?;
    client.cancel_operation(&long.id)?;
    let cancelled = client.wait_operation(&long.id, |_| {})?;
    assert_eq!(
        cancelled.state,
        proto::OperationState::Cancelled as i32,
        "{cancelled:?}"
    );
    assert!(cancelled.result_json.contains("agent_id"), "{cancelled:?}");
    // Work on the agent holds its environment: plain stepping is refused, naming the holder.
    // (A navigation on its own connection with a 3 s deadline, which then stops it.)
    let url = first.url();
    let agent_id = agent.id.clone();
    let holder = std::thread::spawn(move || -> anyhow::Result<ClientError> {
        let options = hrl_client::ConnectOptions {
            timeout: Some(Duration::from_secs(3)),
            ..hrl_client::ConnectOptions::default()
        };
        let c = BlockingClient::connect_with(&url, &options)?;
        match c.navigate(navigate(&agent_id, [100.0, 100.0], 100_000, true), |_| {}) {
            Ok(n) => anyhow::bail!("a 100000-step navigation finished in 3 s: {:?}", n.result),
            Err(e) => Ok(e),
        }
    });
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while client.get_agent(&agent.id)?.busy_with.is_empty() {
        anyhow::ensure!(
            std::time::Instant::now() < deadline,
            "the navigation never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, msg) = rpc_code(client.step(&env.id, vec![vec![0.0; 8]], false, true));
    assert_eq!(code, tonic::Code::FailedPrecondition, "{msg}");
    assert!(msg.contains("busy") && msg.contains(&agent.id), "{msg}");
    let (code, _) = rpc_code(client.explore(&agent.id, 10));
    assert_eq!(code, tonic::Code::FailedPrecondition);
    let (code, _) = rpc_code(client.delete_agent(&agent.id));
    assert_eq!(code, tonic::Code::FailedPrecondition);
    let graph_while_busy = client.get_graph(&agent.id)?;
    assert!(graph_while_busy.svg.contains("<svg"));
    let ended = holder
        .join()
        .map_err(|_| anyhow::anyhow!("the navigation thread panicked"))??;
    assert!(
        matches!(&ended, ClientError::Rpc { code, .. } if *code == tonic::Code::DeadlineExceeded || *code == tonic::Code::Cancelled),
        "{ended:?}"
    );
    // The deadline dropped the stream, which stopped the work and freed the environment.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while client
        .step(&env.id, vec![vec![0.0; 8]], false, true)
        .is_err()
    {
        anyhow::ensure!(
            std::time::Instant::now() < deadline,
            "the environment stayed busy"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // The cancelled run's steps (maybe none: it was cancelled at once) are counted.
    let steps_after_cancel = client.get_agent(&agent.id)?.explore_steps;
    assert!(steps_after_cancel >= p.env_steps);

    // Navigation, straight with the mid level: a step event per step, then the result.
    let state = client.get_environment_state(&env.id)?;
    let mid = state.observation.clone().unwrap_or_default().mid;
    let goal = [mid[0] + 1.0, mid[1]];
    let nav = client.navigate(navigate(&agent.id, goal, 40, true), |_| {})?;
    let r = &nav.result;
    assert_eq!(r.steps, nav.steps.len() as u64, "{r:?}");
    assert!(r.steps > 0 && r.steps <= 40, "{r:?}");
    assert!(
        matches!(r.status.as_str(), "reached" | "budget_exhausted"),
        "{r:?}"
    );
    assert_eq!((r.goal_x, r.goal_y), (goal[0], goal[1]));
    assert!(r.svg.contains("<svg"));
    for (i, s) in nav.steps.iter().enumerate() {
        assert_eq!(s.step, i as u64 + 1);
        assert!(
            s.behaviour_name == "+x" || s.behaviour_name == "-x",
            "{s:?}"
        );
        assert!(s.x.is_finite() && s.predicted_dx.is_finite() && s.dx.is_finite());
    }
    let last = nav
        .steps
        .last()
        .context("the navigation streamed no steps")?;
    assert!((last.x - r.final_x).abs() < 1e-9 && (last.y - r.final_y).abs() < 1e-9);
    // On the graph, to the node the ant stands on. The test library barely walks, so the
    // leg ends there or out of budget, never blocked or failed.
    let here = client.get_graph(&agent.id)?;
    let node = here
        .position_node
        .context("the graph has no node under the ant")?;
    let nav = client.navigate(navigate(&agent.id, [node.x, node.y], 50, false), |_| {})?;
    assert!(
        (nav.result.status == "reached" || nav.result.status == "budget_exhausted")
            && nav.result.steps <= 50,
        "navigating to the node under the ant: {:?}",
        nav.result
    );

    // Bad input: the field is named, the code says what kind of mistake.
    let (code, msg) =
        rpc_code(client.navigate(navigate(&agent.id, [f64::NAN, 0.0], 10, true), |_| {}));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.starts_with("goal_x"), "{msg}");
    let (code, msg) =
        rpc_code(client.navigate(navigate(&agent.id, [0.0, f64::INFINITY], 10, true), |_| {}));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.starts_with("goal_y"), "{msg}");
    let (code, msg) =
        rpc_code(client.navigate(navigate(&agent.id, [500.0, 0.0], 10, false), |_| {}));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.starts_with("goal:") && msg.contains("outside"), "{msg}");
    let (code, msg) = rpc_code(client.navigate(navigate("ag-nope", [0.0, 0.0], 10, true), |_| {}));
    assert_eq!(code, tonic::Code::NotFound);
    assert!(msg.contains("agent 'ag-nope' not found"), "{msg}");
    let (code, _) = rpc_code(client.get_graph(""));
    assert_eq!(code, tonic::Code::InvalidArgument);
    let (code, msg) = rpc_code(client.explore(&agent.id, 5_000_000));
    assert_eq!(code, tonic::Code::ResourceExhausted);
    assert!(msg.contains("agents.max_explore_budget"), "{msg}");
    let (code, _) = rpc_code(client.create_agent(&lib, "env-nope", ""));
    assert_eq!(code, tonic::Code::NotFound);
    let (code, msg) = rpc_code(client.create_agent(&lib, &env.id, r#"{"spacing": [0, 1]}"#));
    assert_eq!(code, tonic::Code::InvalidArgument);
    assert!(msg.starts_with("graph_config_json.spacing"), "{msg}");

    // The CLI: graph with its picture, navigation with a picture of the path.
    let svg = data.path().join("graph.svg");
    let svg_arg = svg.to_string_lossy().into_owned();
    let out = first
        .hrl(&["--json", "agent", "graph", &agent.id, "--svg", &svg_arg])?
        .ok()?
        .json()?;
    assert_eq!(out["agent_id"], agent.id.as_str(), "{out}");
    assert!(std::fs::read_to_string(&svg)?.contains("<svg"));
    let path_svg = data.path().join("path.svg");
    let path_arg = path_svg.to_string_lossy().into_owned();
    let goal_arg = format!("{},{}", goal[0], goal[1]);
    let text = first
        .hrl(&[
            "agent",
            "navigate",
            &agent.id,
            "--goal",
            &goal_arg,
            "--max-steps",
            "20",
            "--direct",
            "--svg",
            &path_arg,
        ])?
        .ok()?;
    assert!(
        text.stdout.contains("steps, final distance"),
        "{}",
        text.stdout
    );
    assert!(std::fs::read_to_string(&path_svg)?.contains("<svg"));
    let shown = first
        .hrl(&["--json", "agent", "show", &agent.id])?
        .ok()?
        .json()?;
    assert_eq!(shown["library_id"], lib.as_str(), "{shown}");
    let listed = first.hrl(&["agent", "list"])?.ok()?;
    assert!(listed.stdout.contains(&agent.id), "{}", listed.stdout);
    let before_restart = client.get_agent(&agent.id)?;
    drop(client);
    drop(first);

    // A restart keeps the agent and its graph; its environment is gone, which is said.
    // The tiny library, copied out as an import directory, comes back under its name.
    let import = tempfile::tempdir()?;
    let lib_dir = data.path().join("libraries").join(&lib);
    let dest = import.path().join("tinylib");
    copy_dir(&lib_dir, &dest)?;
    let second = server(
        data.path(),
        json!({ "libraries": { "import_dirs": [import.path()] } }),
    )?;
    let client = BlockingClient::connect(&second.url())?;
    let again = client.get_agent(&agent.id)?;
    assert!(!again.env_live, "{again:?}");
    assert_eq!(again.counts, before_restart.counts);
    assert_eq!(again.explore_steps, before_restart.explore_steps);
    let graph = client.get_graph(&agent.id)?;
    assert!(graph.svg.contains("<svg"));
    let (code, msg) = rpc_code(client.explore(&agent.id, 10));
    assert_eq!(code, tonic::Code::FailedPrecondition);
    assert!(
        msg.contains("no longer exists") && msg.contains("attach"),
        "{msg}"
    );
    // A new environment of the same arena brings it back to work, graph and all; another
    // arena is refused.
    let free = client.create_environment(proto::CreateEnvironmentRequest {
        arena: Some(builtin_arena("free")),
        gear: 150,
        seed: 0,
        contact_forces: false,
        ..Default::default()
    })?;
    let (code, msg) = rpc_code(client.attach_environment(&agent.id, &free.id));
    assert_eq!(code, tonic::Code::FailedPrecondition);
    assert!(msg.contains("not the agent's arena"), "{msg}");
    let env3 = umaze(&client)?;
    let attached = client.attach_environment(&agent.id, &env3.id)?;
    assert!(
        attached.env_live && attached.env_id == env3.id,
        "{attached:?}"
    );
    let op = client.explore(&agent.id, 20)?;
    succeeded(&client.wait_operation(&op.id, |_| {})?)?;
    let resumed = client.get_agent(&agent.id)?;
    // (At most 20 more steps: fewer only if nothing was left to explore.)
    let more = resumed.explore_steps - before_restart.explore_steps;
    assert!(more <= 20, "{resumed:?}");
    assert!(resumed.counts.unwrap_or_default().visited >= visited);
    let libs = client.list_libraries()?;
    assert!(
        libs.iter().any(|l| l.id == "tinylib" && l.name == "tiny"),
        "{libs:?}"
    );
    // The imported copy has its dynamics: an agent on it works at once.
    let env2 = umaze(&client)?;
    let a2 = client.create_agent("tinylib", &env2.id, "")?;
    let nav = client.navigate(navigate(&a2.id, [0.0, 0.0], 5, true), |_| {})?;
    assert_eq!(nav.result.steps, nav.steps.len() as u64);
    client.delete_agent(&a2.id)?;
    let (code, _) = rpc_code(client.get_agent(&a2.id));
    assert_eq!(code, tonic::Code::NotFound);
    Ok(())
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let dest = to.join(e.file_name());
        if e.file_type()?.is_dir() {
            copy_dir(&e.path(), &dest)?;
        } else {
            std::fs::copy(e.path(), dest)?;
        }
    }
    Ok(())
}

/// kill -9 and SIGTERM during an exploration, kill -9 during a dynamics training: each goes
/// on at the next start under its own id. The exploration in a new environment, with the ant
/// where its last checkpoint saw it and the graph saved then; the dynamics from the beginning.
#[test]
fn explorations_and_dynamics_trainings_go_on_after_kill_9_and_sigterm() -> anyhow::Result<()> {
    let data = tempfile::tempdir()?;
    // Progress is persisted once an hour: after kill -9 the operation's stored counters are
    // older than the graph, and the resume must go on from the graph's step regardless.
    let extra = json!({ "agents": { "explore_checkpoint_steps": 100 },
                        "jobs": { "progress_persist_secs": 3600 },
                        "server": { "shutdown_grace_secs": 1 } });
    let start = || server(data.path(), extra.clone());
    let counter = |op: &proto::Operation, key: &str| {
        op.progress
            .as_ref()
            .and_then(|p| p.counters.get(key).copied())
            .unwrap_or(0.0)
    };
    let wait_for = |client: &BlockingClient, op: &str, key: &str, at_least: f64| {
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        loop {
            let o = client.get_operation(op)?;
            if counter(&o, key) >= at_least {
                return anyhow::Ok(o);
            }
            anyhow::ensure!(
                std::time::Instant::now() < deadline,
                "{key} never reached {at_least}: {o:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    let mut first = start()?;
    let client = BlockingClient::connect(&first.url())?;
    let op = client.wait_operation(
        &client
            .train_library(&hrl_tests::tiny_library_spec("tiny", 2, 400, 400, 200).to_string())?
            .id,
        |_| {},
    )?;
    succeeded(&op)?;
    let lib = op.library_id.clone();
    succeeded(&client.wait_operation(&client.train_dynamics(&lib, TINY_DYNAMICS)?.id, |_| {})?)?;
    let env = umaze(&client)?;
    let agent = client.create_agent(&lib, &env.id, "")?.id;
    let explore = client.explore(&agent, 100_000)?.id;
    wait_for(&client, &explore, "graph_saved_at_step", 200.0)?;
    drop(client);
    assert!(!first.kill_hard()?.success());

    // kill -9: the exploration goes on from its last checkpoint in a new environment.
    let mut second = start()?;
    let client = BlockingClient::connect(&second.url())?;
    let op = client.get_operation(&explore)?;
    assert_eq!(op.state, proto::OperationState::Running as i32, "{op:?}");
    assert_eq!(op.resume_count, 1, "{op:?}");
    let went_on: Option<f64> = op.notes.iter().find_map(|n| {
        n.split("went on from step ")
            .nth(1)?
            .split(' ')
            .next()?
            .parse()
            .ok()
    });
    let saved = counter(&op, "graph_saved_at_step");
    assert!(saved >= 200.0, "{op:?}");
    assert_eq!(went_on, Some(saved), "{:?}", op.notes);
    let moved = client.get_agent(&agent)?;
    assert!(moved.env_live && moved.env_id != env.id, "{moved:?}");
    assert!(moved.explore_steps >= 200, "{moved:?}");
    wait_for(&client, &explore, "env_steps", saved + 200.0)?;
    client.cancel_operation(&explore)?;
    let cancelled = client.wait_operation(&explore, |_| {})?;
    assert_eq!(cancelled.state, proto::OperationState::Cancelled as i32);

    // A dynamics training long enough to be caught running.
    let long = r#"{"hidden_sizes": [16, 16], "epochs": 8000, "batch_size": 32}"#;
    let dynamics = client.train_dynamics(&lib, long)?.id;
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let running = loop {
        let op = client.get_operation(&dynamics)?;
        if op.state == proto::OperationState::Running as i32 {
            break op;
        }
        anyhow::ensure!(std::time::Instant::now() < deadline, "dynamics never ran");
        std::thread::sleep(Duration::from_millis(20));
    };
    // RUNNING from its first model on (it showed QUEUED until the first model was done).
    assert_eq!(counter(&running, "models_done"), 0.0, "{running:?}");
    drop(client);
    assert!(!second.kill_hard()?.success());

    let mut third = start()?;
    let client = BlockingClient::connect(&third.url())?;
    let done = client.wait_operation(&dynamics, |_| {})?;
    succeeded(&done)?;
    assert_eq!(done.resume_count, 1, "{done:?}");
    assert!(
        done.notes
            .iter()
            .any(|n| n.contains("started again from the beginning")),
        "{:?}",
        done.notes
    );
    // SIGTERM during an exploration: exits within the grace period, and the next start goes
    // on with it (a clean stop is not counted as a crash).
    client.attach_environment(&agent, &umaze(&client)?.id)?;
    let explore = client.explore(&agent, 100_000)?.id;
    wait_for(&client, &explore, "env_steps", 100.0)?;
    drop(client);
    let (status, took) = third.terminate(Duration::from_secs(30))?;
    assert!(status.success(), "{status}; log:\n{}", third.log());
    assert!(
        took <= Duration::from_secs(2),
        "took {took:?}; log:\n{}",
        third.log()
    );
    let fourth = start()?;
    let client = BlockingClient::connect(&fourth.url())?;
    let op = client.get_operation(&explore)?;
    assert_eq!(op.state, proto::OperationState::Running as i32, "{op:?}");
    assert!(
        op.notes
            .iter()
            .any(|n| n.contains("the server stopped at step")),
        "{:?}",
        op.notes
    );
    client.cancel_operation(&explore)?;
    client.wait_operation(&explore, |_| {})?;
    fourth.assert_serving()
}

#[test]
fn dropped_navigation_stream_frees_the_environment() -> anyhow::Result<()> {
    let data = tempfile::tempdir()?;
    let server = server(data.path(), json!({}))?;
    let client = BlockingClient::connect(&server.url())?;
    let op = client
        .train_library(&hrl_tests::tiny_library_spec("tiny", 2, 400, 400, 200).to_string())?;
    let op = client.wait_operation(&op.id, |_| {})?;
    succeeded(&op)?;
    let lib = op.library_id.clone();
    succeeded(&client.wait_operation(&client.train_dynamics(&lib, TINY_DYNAMICS)?.id, |_| {})?)?;
    let env = umaze(&client)?;
    let agent = client.create_agent(&lib, &env.id, "")?;
    // Read a few events of a long navigation, then drop the stream.
    let async_client = client.async_client().clone();
    let agent_id = agent.id.clone();
    let got = hrl_tests::block_on_fresh(async move {
        let mut stream = async_client
            .navigate_stream(navigate(&agent_id, [100.0, 100.0], 100_000, true))
            .await?;
        let mut n = 0;
        while n < 5 {
            match stream.message().await? {
                Some(_) => n += 1,
                None => anyhow::bail!("the navigation stream ended after {n} events"),
            }
        }
        anyhow::Ok(n)
    })??;
    assert_eq!(got, 5);
    // The work stops and the environment is free again within a moment.
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    loop {
        match client.step(&env.id, vec![vec![0.0; 8]], false, true) {
            Ok(_) => break,
            Err(ClientError::Rpc {
                code: tonic::Code::FailedPrecondition,
                ..
            }) => {
                anyhow::ensure!(
                    std::time::Instant::now() < deadline,
                    "the environment stayed busy after the stream was dropped"
                );
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => return Err(e.into()),
        }
    }
    let a = client.get_agent(&agent.id)?;
    assert!(a.navigate_steps >= 5 && a.navigate_steps < 100_000, "{a:?}");
    Ok(())
}
