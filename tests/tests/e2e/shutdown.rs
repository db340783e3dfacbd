//! SIGTERM stops the server gracefully: exit code 0, within a few seconds, even with live
//! environments (whose worker threads must be stopped and joined).

use std::time::Duration;

use hrl_client::{BlockingClient, builtin_arena, proto};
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
    assert!(status.success(), "exit status {status}; log:\n{}", server.log());
    assert!(took < Duration::from_secs(5), "took {took:?} to stop; log:\n{}", server.log());
    Ok(())
}

#[test]
fn sigterm_with_an_open_connection() -> anyhow::Result<()> {
    let mut server = TestServer::start()?;
    // A client that stays connected (idle HTTP/2 connection) must not hold shutdown up for long.
    let client = BlockingClient::connect(&server.url())?;
    client.list_environments()?;
    let (status, took) = server.terminate(Duration::from_secs(15))?;
    assert!(status.success(), "exit status {status}; log:\n{}", server.log());
    assert!(took < Duration::from_secs(5), "took {took:?} to stop; log:\n{}", server.log());
    drop(client);
    Ok(())
}
