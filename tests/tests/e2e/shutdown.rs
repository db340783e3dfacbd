//! SIGTERM stops the server gracefully: exit code 0, within a few seconds, even with live
//! environments (whose worker threads must be stopped and joined), and within
//! `server.shutdown_grace_secs` + 1 s whatever is still running.

use std::time::Duration;

use hrl_client::{BlockingClient, Client, builtin_arena, proto};
use hrl_tests::{TestServer, random_actions};

/// Sends SIGTERM and requires exit status 0 in less than `limit`.
fn stops_within(server: &mut TestServer, limit: Duration) -> anyhow::Result<()> {
    let (status, took) = server.terminate(Duration::from_secs(15))?;
    anyhow::ensure!(
        status.success(),
        "exit status {status}; log:\n{}",
        server.log()
    );
    anyhow::ensure!(
        took < limit,
        "took {took:?} to stop (limit {limit:?}); log:\n{}",
        server.log()
    );
    Ok(())
}

#[test]
fn sigterm_exits_zero_quickly() -> anyhow::Result<()> {
    let mut server = TestServer::start()?;
    let client = BlockingClient::connect(&server.url())?;
    for seed in 0..3 {
        let env = client.create_environment(proto::CreateEnvironmentRequest {
            arena: Some(builtin_arena("cross")),
            gear: 150,
            seed,
            contact_forces: false,
            ..Default::default()
        })?;
        client.step(&env.id, random_actions(10, 8, seed), false, true)?;
    }
    drop(client);
    let (status, took) = server.terminate(Duration::from_secs(10))?;
    assert!(
        status.success(),
        "exit status {status}; log:\n{}",
        server.log()
    );
    assert!(
        took < Duration::from_secs(5),
        "took {took:?} to stop; log:\n{}",
        server.log()
    );
    Ok(())
}

#[test]
fn sigterm_with_an_open_idle_connection() -> anyhow::Result<()> {
    let mut server = TestServer::start()?;
    // A connected, idle async client whose runtime keeps running (as in any real async
    // program): it answers the server's GOAWAY, so shutdown does not wait on it.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let client = runtime.block_on(Client::connect(&server.url()))?;
    runtime.block_on(client.list_environments())?;
    stops_within(&mut server, Duration::from_secs(5))?;
    drop(client);
    Ok(())
}

/// A client that never reads its socket (here: a `BlockingClient`, whose current-thread
/// runtime only runs inside a call) cannot acknowledge the GOAWAY; the server gives up on it
/// after `server.shutdown_grace_secs` and still exits 0.
#[test]
fn unresponsive_client_is_cut_off_after_the_grace_period() -> anyhow::Result<()> {
    let mut server = TestServer::builder()
        .config(serde_json::json!({ "server": { "shutdown_grace_secs": 1 } }))
        .start()?;
    let client = BlockingClient::connect(&server.url())?;
    client.list_environments()?;
    stops_within(&mut server, Duration::from_secs(4))?;
    drop(client);
    Ok(())
}

/// Six StepEnvironment calls of 10,000 actions each (about 10 s each on 2 cores) and a
/// training job are running at SIGTERM: the calls get the grace period, then stop between two
/// actions; the job checkpoints during the grace. The process exits 0 within grace + 1 s.
#[test]
fn sigterm_with_long_calls_and_training_in_flight_exits_within_the_grace() -> anyhow::Result<()> {
    let grace = Duration::from_secs(1);
    let mut server = TestServer::builder()
        .config(serde_json::json!({ "server": { "shutdown_grace_secs": grace.as_secs() } }))
        .start()?;
    let client = BlockingClient::connect(&server.url())?;
    let spec = serde_json::json!({
        "name": "long",
        "td3": { "hidden_sizes": [16, 16], "total_steps": 1_000_000, "start_steps": 100,
                 "update_after": 100, "batch_size": 16, "replay_size": 10_000 },
        "checkpoint_every": 1000, "curve_every": 1000
    });
    let op = client.train_library(&spec.to_string())?;
    let mut calls = Vec::new();
    for seed in 0..6 {
        let env = client.create_environment(proto::CreateEnvironmentRequest {
            arena: Some(builtin_arena("cross")),
            gear: 150,
            seed,
            contact_forces: false,
            ..Default::default()
        })?;
        let url = server.url();
        // Whether the call was cut by the stop; a call that finished first must be whole.
        calls.push(std::thread::spawn(move || -> anyhow::Result<bool> {
            let c = BlockingClient::connect(&url)?;
            match c.step(&env.id, random_actions(10_000, 8, seed), false, true) {
                Ok(r) => {
                    anyhow::ensure!(
                        r.episode_steps == 10_000,
                        "a call answered OK after {} of its 10000 steps",
                        r.episode_steps
                    );
                    Ok(false)
                }
                // The server stopped the batch (UNAVAILABLE) or went away (transport error).
                Err(_) => Ok(true),
            }
        }));
    }
    // The calls and the job are under way.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while client
        .get_operation(&op.id)?
        .progress
        .map_or(0, |p| p.env_steps)
        == 0
    {
        anyhow::ensure!(
            std::time::Instant::now() < deadline,
            "training never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(client);
    let (status, took) = server.terminate(Duration::from_secs(30))?;
    assert!(
        status.success(),
        "exit status {status}; log:\n{}",
        server.log()
    );
    eprintln!("stopped {took:?} after SIGTERM (grace {grace:?})");
    assert!(
        took <= grace + Duration::from_secs(1),
        "took {took:?} to stop with a grace of {grace:?}; log:\n{}",
        server.log()
    );
    let mut cut = 0;
    for c in calls {
        cut += usize::from(
            c.join()
                .map_err(|_| anyhow::anyhow!("a step thread panicked"))??,
        );
    }
    // Otherwise the stop was not tested under load.
    anyhow::ensure!(cut > 0, "every step call had finished before SIGTERM");
    Ok(())
}
