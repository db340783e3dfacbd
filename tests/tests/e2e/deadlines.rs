//! Deadlines: a client that gives up on a huge StepEnvironment batch gets DEADLINE_EXCEEDED,
//! and the server stops stepping between actions instead of finishing the batch for nobody.

use std::time::{Duration, Instant};

use hrl_client::{Client, ClientError, ConnectOptions, builtin_arena, proto, step_request};
use hrl_tests::TestServer;
use tonic::Code;

/// Far more actions than fit in the deadline (tens of seconds of stepping).
const HUGE: usize = 400_000;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn short_deadline_on_a_huge_batch_stops_it_early() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .config(serde_json::json!({
            "server": { "max_message_bytes": 64 * 1024 * 1024 },
            "limits": { "max_actions_per_step": HUGE }
        }))
        .start()?;
    let client = server.client().await?;
    let env = client
        .create_environment(proto::CreateEnvironmentRequest {
            arena: Some(builtin_arena("free")),
            gear: 150,
            seed: 2,
            contact_forces: false,
            ..Default::default()
        })
        .await?;

    let hurried = Client::connect_with(
        &server.url(),
        &ConnectOptions {
            timeout: Some(Duration::from_millis(700)),
            ..server.connect_options()
        },
    )
    .await?;
    let started = Instant::now();
    let r = hurried
        .step_environment(step_request(&env.id, vec![vec![0.1; 8]; HUGE], false, true))
        .await;
    let took = started.elapsed();
    match r {
        Err(ClientError::Rpc {
            code: Code::DeadlineExceeded,
            ..
        }) => {}
        other => anyhow::bail!("expected DEADLINE_EXCEEDED, got {other:?}"),
    }
    anyhow::ensure!(
        took < Duration::from_secs(5),
        "the deadline took {took:?} to fire"
    );

    // The worker stopped between actions: fewer steps than asked. (The state call is served
    // after the batch, on the same worker; the next step below shows that nothing ran since.)
    let steps = client.get_environment_state(&env.id).await?.steps;
    anyhow::ensure!(steps < HUGE as u64, "the whole batch ran: {steps} steps");
    eprintln!("deadline test: {steps} of {HUGE} actions ran before the 700 ms deadline");

    // The environment is fine afterwards.
    let out = client
        .step(&env.id, vec![vec![0.0; 8]; 4], false, true)
        .await?;
    assert_eq!(
        out.steps,
        steps + 4,
        "steps ran after the deadline, or the next batch did not run whole"
    );

    // grpcurl's own deadline (-max-time) is honoured the same way.
    let addr = server.addr();
    let body = serde_json::json!({
        "id": env.id,
        "actions": vec![serde_json::json!({"values": [0, 0, 0, 0, 0, 0, 0, 0]}); 50_000],
        "lastOnly": true
    })
    .to_string();
    let cwd = tempfile::tempdir()?;
    let mut cmd = std::process::Command::new(hrl_tests::grpcurl_bin()?);
    cmd.args(["-plaintext", "-max-time", "0.3", "-d", "@", &addr])
        .arg("hrl.v1.EnvironmentService/StepEnvironment")
        .current_dir(cwd.path());
    let out = hrl_tests::run(cmd, Some(body.as_bytes()), Duration::from_secs(30))?.failed()?;
    anyhow::ensure!(out.stderr.contains("DeadlineExceeded"), "{out}");
    let after = client.get_environment_state(&env.id).await?.steps;
    anyhow::ensure!(after < steps + 4 + 50_000, "grpcurl's batch ran to the end");
    server.assert_serving()
}
