//! SIGTERM stops the server gracefully: exit code 0, within a few seconds, even with live
//! environments (whose worker threads must be stopped and joined).

use std::time::Duration;

use hrl_client::{BlockingClient, Client, builtin_arena, proto};
use hrl_tests::{TestServer, random_actions};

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
    let (status, took) = server.terminate(Duration::from_secs(15))?;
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
    let (status, took) = server.terminate(Duration::from_secs(15))?;
    assert!(
        status.success(),
        "exit status {status}; log:\n{}",
        server.log()
    );
    assert!(
        took < Duration::from_secs(4),
        "took {took:?} to stop; log:\n{}",
        server.log()
    );
    drop(client);
    Ok(())
}
