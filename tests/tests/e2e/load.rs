//! Load: 32 concurrent clients (one connection each) create, reset, step and delete
//! environments against a server capped at 16, while a tiny training job runs. Creates above
//! the cap get RESOURCE_EXHAUSTED naming `limits.max_environments`; nothing else may fail, no
//! environment may leak, and the server must stay SERVING.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use hrl_client::{Client, ClientError, builtin_arena, proto};
use hrl_tests::{TestServer, random_actions};
use serde_json::json;
use tonic::Code;

const CLIENTS: usize = 32;
const MAX_ENVIRONMENTS: usize = 16;
const ROUNDS: usize = 3;
const BATCHES: usize = 3;
const BATCH: usize = 40;

/// One client's work; returns how many creates were refused for the cap.
async fn one_client(
    url: String,
    index: usize,
    start: Arc<tokio::sync::Barrier>,
) -> anyhow::Result<usize> {
    let client = Client::connect(&url).await?;
    start.wait().await;
    let mut refused = 0;
    for round in 0..ROUNDS {
        let seed = (index * ROUNDS + round) as u64;
        let env = loop {
            let r = client
                .create_environment(proto::CreateEnvironmentRequest {
                    arena: Some(builtin_arena("free")),
                    gear: 150,
                    seed,
                    contact_forces: false,
                    ..Default::default()
                })
                .await;
            match r {
                Ok(env) => break env,
                Err(ClientError::Rpc {
                    code: Code::ResourceExhausted,
                    message,
                }) => {
                    anyhow::ensure!(
                        message.contains("limits.max_environments"),
                        "client {index}: {message}"
                    );
                    refused += 1;
                    // Back off a little (jittered by index) before trying again.
                    tokio::time::sleep(Duration::from_millis(5 + (index as u64 % 7) * 3)).await;
                }
                Err(e) => anyhow::bail!("client {index}: create failed: {e}"),
            }
        };
        client.reset_environment(&env.id, vec![], vec![]).await?;
        for b in 0..BATCHES {
            let actions = random_actions(BATCH, 8, seed * 100 + b as u64);
            let out = client.step(&env.id, actions, false, true).await?;
            anyhow::ensure!(
                out.steps == ((b + 1) * BATCH) as u64,
                "client {index}: {out:?}"
            );
        }
        let state = client.get_environment_state(&env.id).await?;
        anyhow::ensure!(state.steps == (BATCHES * BATCH) as u64);
        client.delete_environment(&env.id).await?;
    }
    Ok(refused)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thirty_two_clients_against_a_cap_of_sixteen() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .config(json!({
            "limits": { "max_environments": MAX_ENVIRONMENTS },
            "jobs": { "workers": 1 }
        }))
        .metrics()
        .start()?;
    let url = server.url();
    let control = server.client().await?;
    let started = Instant::now();

    // A tiny training job runs alongside the load.
    let op = control
        .train_library(&hrl_tests::tiny_library_spec("load-test", 2, 300, 100, 100).to_string())
        .await?;

    let barrier = Arc::new(tokio::sync::Barrier::new(CLIENTS));
    let refused = Arc::new(AtomicUsize::new(0));
    let tasks: Vec<_> = (0..CLIENTS)
        .map(|i| {
            let (url, barrier, refused) = (url.clone(), Arc::clone(&barrier), Arc::clone(&refused));
            tokio::spawn(async move {
                let n = one_client(url, i, barrier).await?;
                refused.fetch_add(n, Ordering::Relaxed);
                anyhow::Ok(())
            })
        })
        .collect();
    let all = futures_join(tasks);
    let results = tokio::time::timeout(Duration::from_secs(60), all)
        .await
        .map_err(|_| anyhow::anyhow!("the load did not finish within 60 s"))?;
    for r in results {
        r??;
    }
    let refused = refused.load(Ordering::Relaxed);
    eprintln!(
        "load test: {CLIENTS} clients x {ROUNDS} rounds in {:?}, {refused} creates refused at the cap",
        started.elapsed()
    );
    anyhow::ensure!(
        refused > 0,
        "32 simultaneous creates against a cap of 16 were all accepted"
    );

    let done = tokio::time::timeout(
        Duration::from_secs(60),
        control.wait_operation(&op.id, |_| {}),
    )
    .await
    .map_err(|_| anyhow::anyhow!("the training job did not finish within 60 s"))??;
    anyhow::ensure!(
        hrl_client::operation_state_name(&done) == "SUCCEEDED",
        "training during the load: {done:?}"
    );

    // No leaks: every environment was deleted, and the gauge agrees.
    anyhow::ensure!(
        control.list_environments().await?.is_empty(),
        "environments leaked"
    );
    let metrics = server.metrics()?;
    anyhow::ensure!(
        hrl_tests::sample(&metrics, "hrl_environments") == Some(0.0),
        "{metrics}"
    );
    let steps = hrl_tests::sample(&metrics, "hrl_env_steps_total{source=\"rpc\"}").unwrap_or(0.0);
    anyhow::ensure!(
        steps == (CLIENTS * ROUNDS * BATCHES * BATCH) as f64,
        "steps counted: {steps}"
    );
    // The job manager's hooks: 2 behaviours x 300 steps, each with 50 updates at steps 100,
    // 150, 200 and 250; and the job is counted as succeeded.
    let training = hrl_tests::sample(&metrics, "hrl_env_steps_total{source=\"training\"}");
    anyhow::ensure!(
        training == Some(600.0),
        "training steps {training:?}:\n{metrics}"
    );
    let updates = hrl_tests::sample(&metrics, "hrl_td3_updates_total");
    anyhow::ensure!(
        updates == Some(400.0),
        "TD3 updates {updates:?}:\n{metrics}"
    );
    let succeeded = hrl_tests::sample(&metrics, "hrl_jobs{state=\"succeeded\"}");
    anyhow::ensure!(succeeded == Some(1.0), "jobs {succeeded:?}:\n{metrics}");
    anyhow::ensure!(
        hrl_tests::sample(
            &metrics,
            "hrl_rpc_duration_seconds_count{method=\"hrl.v1.EnvironmentService/CreateEnvironment\",code=\"RESOURCE_EXHAUSTED\"}"
        )
        .is_some_and(|n| n > 0.0),
        "{metrics}"
    );
    server.assert_serving()
}

/// Awaits every task (join_all without another dependency).
async fn futures_join<T>(
    tasks: Vec<tokio::task::JoinHandle<T>>,
) -> Vec<Result<T, tokio::task::JoinError>> {
    let mut out = Vec::with_capacity(tasks.len());
    for t in tasks {
        out.push(t.await);
    }
    out
}
