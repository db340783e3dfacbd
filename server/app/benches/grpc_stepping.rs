//! Stepping throughput through gRPC versus the bare physics loop, in one run.
//!
//! ```text
//! cargo bench -p hrl-server --bench grpc_stepping [-- --steps N]
//! ```
//!
//! Measures (a) `hrl_sim::bench::raw_physics_steps_per_sec` (copy controls + 5 × mj_step, no
//! observation), (b) `AntEnv::step` in a loop, and (c) StepEnvironment calls from `hrl-client`
//! against an in-process server on 127.0.0.1:0, with batches of 100 and 1000 actions, last_only
//! false and true. Prints steps/s and the ratios to (a) (target ≥ 0.8) and to (b) (the cost of
//! gRPC alone). Client, server and physics share this machine's cores, so (a) and (b) are
//! re-measured around each row.

use std::time::Instant;

use anyhow::{Context as _, bail};
use hrl_client::{Client, builtin_arena, proto, step_request};
use hrl_server::{ServerConfig, ServerHandle};
use hrl_sim::EnvConfig;

fn parse_steps() -> anyhow::Result<u64> {
    let mut steps = 20_000;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        // cargo bench passes --bench; anything but --steps is ignored.
        if a == "--steps" {
            steps = args
                .next()
                .context("--steps needs a number")?
                .parse()
                .context("--steps needs a number")?;
        }
    }
    if steps == 0 {
        bail!("--steps must be at least 1");
    }
    Ok(steps)
}

#[allow(clippy::print_stdout)]
fn main() -> anyhow::Result<()> {
    let steps = parse_steps()?;
    let cfg = EnvConfig::default();
    // Warm the caches and the CPU clock once before timing anything.
    hrl_sim::bench::raw_physics_steps_per_sec(&cfg, steps / 10 + 1)?;
    let raw = || hrl_sim::bench::raw_physics_steps_per_sec(&cfg, steps);
    let env_loop = || hrl_sim::bench::env_steps_per_sec(&cfg, steps);
    // (a) then (b) before and after each gRPC row; each ratio uses the mean of the two, so that
    // load from other processes affects both sides alike.
    let baselines = || -> anyhow::Result<(f64, f64)> { Ok((raw()?, env_loop()?)) };
    let (raw0, env0) = baselines()?;
    let (raw1, env1) = baselines()?;
    println!("steps per measurement: {steps}; ant gear 150, free arena");
    println!(
        "(a) and (b) are re-measured before and after every gRPC row; ratios use their means."
    );
    println!(
        "{:<40} {:>10} {:>10} {:>10} {:>7} {:>7}",
        "loop", "steps/s", "(a) mean", "(b) mean", "vs (a)", "vs (b)"
    );
    let row = |name: &str, sps: f64, a: f64, b: f64| {
        println!(
            "{name:<40} {sps:>10.0} {a:>10.0} {b:>10.0} {:>7.3} {:>7.3}",
            sps / a,
            sps / b
        );
    };
    let (a, b) = ((raw0 + raw1) / 2.0, (env0 + env1) / 2.0);
    row("(a) raw mj_step loop (hrl_sim::bench)", a, a, b);
    row("(b) AntEnv::step (observation, health)", b, a, b);

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let dir = tempfile::tempdir()?;
        let mut config = ServerConfig::default();
        config.server.listen = "127.0.0.1:0".to_owned();
        config.server.data_dir = dir.path().to_path_buf();
        let mut server = ServerHandle::spawn(config).await?;
        tokio::time::timeout(std::time::Duration::from_secs(30), server.ready())
            .await
            .map_err(|_| anyhow::anyhow!("server not SERVING after 30 s"))??;
        let client = Client::connect(&server.url()).await?;
        let env = client
            .create_environment(proto::CreateEnvironmentRequest {
                arena: Some(builtin_arena("free")),
                gear: 150,
                seed: cfg.seed,
                contact_forces: false,
                ..Default::default()
            })
            .await?;
        let table = hrl_sim::bench::random_actions(cfg.seed);
        for (batch, last_only) in [(100, false), (100, true), (1000, false), (1000, true)] {
            let actions: Vec<Vec<f64>> = (0..batch)
                .map(|i| table[i % table.len()].to_vec())
                .collect();
            let request = step_request(&env.id, actions, false, last_only);
            let calls = steps.div_ceil(batch as u64).max(2);
            // One untimed call: connection and allocator warm-up.
            client.step_environment(request.clone()).await?;
            let (raw0, env0) = baselines()?;
            let t = Instant::now();
            for _ in 0..calls {
                let resp = client.step_environment(request.clone()).await?;
                std::hint::black_box(resp);
            }
            let secs = t.elapsed().as_secs_f64();
            let (raw1, env1) = baselines()?;
            let sps = (calls * batch as u64) as f64 / secs;
            row(
                &format!("(c) gRPC batch {batch}, last_only {last_only}"),
                sps,
                (raw0 + raw1) / 2.0,
                (env0 + env1) / 2.0,
            );
        }
        client.delete_environment(&env.id).await?;
        server.shutdown().await?;
        anyhow::Ok(())
    })
}
