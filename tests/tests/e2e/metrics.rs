//! The Prometheus endpoint, scraped after some work: step counters, the live-environment
//! gauge and the RPC latency histogram by method and code.

use hrl_client::{ClientError, builtin_arena, proto};
use hrl_tests::{TestServer, http_get, sample};

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn scrape_after_steps_shows_counters_and_latency() -> anyhow::Result<()> {
    let server = TestServer::builder().metrics().start()?;
    let client = server.client().await?;
    let env = client
        .create_environment(proto::CreateEnvironmentRequest {
            arena: Some(builtin_arena("free")),
            gear: 150,
            seed: 1,
            contact_forces: false,
            ..Default::default()
        })
        .await?;
    for _ in 0..3 {
        client
            .step(&env.id, vec![vec![0.2; 8]; 25], false, true)
            .await?;
    }
    // One failing call, so the histogram has a non-OK code too.
    let missing = client.get_environment_state("env-nope").await;
    assert!(matches!(
        missing,
        Err(ClientError::Rpc {
            code: tonic::Code::NotFound,
            ..
        })
    ));

    let text = server.metrics()?;
    let get = |series: &str| {
        sample(&text, series).ok_or_else(|| anyhow::anyhow!("no {series} in:\n{text}"))
    };
    anyhow::ensure!(get("hrl_env_steps_total{source=\"rpc\"}")? >= 75.0);
    anyhow::ensure!(get("hrl_environments")? == 1.0);
    let step = "method=\"hrl.v1.EnvironmentService/StepEnvironment\",code=\"OK\"";
    anyhow::ensure!(get(&format!("hrl_rpc_duration_seconds_count{{{step}}}"))? == 3.0);
    anyhow::ensure!(
        get(&format!(
            "hrl_rpc_duration_seconds_bucket{{{step},le=\"+Inf\"}}"
        ))? == 3.0
    );
    anyhow::ensure!(get(&format!("hrl_rpc_duration_seconds_sum{{{step}}}"))? > 0.0);
    let not_found = "method=\"hrl.v1.EnvironmentService/GetEnvironmentState\",code=\"NOT_FOUND\"";
    anyhow::ensure!(get(&format!("hrl_rpc_duration_seconds_count{{{not_found}}}"))? == 1.0);
    // The harness's health probes are timed too.
    anyhow::ensure!(
        sample(
            &text,
            "hrl_rpc_duration_seconds_count{method=\"grpc.health.v1.Health/Check\",code=\"OK\"}"
        )
        .is_some_and(|n| n > 0.0)
    );
    for name in [
        "# TYPE hrl_env_steps_total counter",
        "# TYPE hrl_rpc_duration_seconds histogram",
        "# TYPE hrl_td3_updates_total counter",
        "# TYPE hrl_jobs gauge",
        "# TYPE hrl_env_steps_per_second gauge",
    ] {
        anyhow::ensure!(text.contains(name), "{name} missing:\n{text}");
    }

    client.delete_environment(&env.id).await?;
    let text = server.metrics()?;
    anyhow::ensure!(sample(&text, "hrl_environments") == Some(0.0), "{text}");
    // Anything but /metrics is a 404 that says where to look.
    let (status, body) = http_get(server.metrics_port().unwrap_or(0), "/nope")?;
    anyhow::ensure!(
        status == 404 && body.contains("/metrics"),
        "{status} {body}"
    );
    server.assert_serving()
}
