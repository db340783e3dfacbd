//! Simulation throughput: (a) a bare `mj_step` loop, (b) `AntEnv::step`, both on one thread and on
//! the same trajectory, and (c) one `AntEnv` per core on `std::thread`s (default config).
//!
//! `cargo bench -p hrl-sim --bench sim_throughput` (release). Without `--bench` on the command line
//! (as under `cargo test --all-targets`) it runs a few steps only, as a smoke test.
//! `HRL_BENCH_STEPS` overrides the number of environment steps per measurement (default 20000).
#![allow(clippy::print_stdout)]

use hrl_sim::{EnvConfig, bench};

fn main() -> anyhow::Result<()> {
    let full = std::env::args().any(|a| a == "--bench");
    let n: u64 = match std::env::var("HRL_BENCH_STEPS") {
        Ok(s) => s.parse()?,
        Err(_) if full => 20_000,
        Err(_) => 200,
    };
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    // Recovery off for (a) vs (b): both loops then simulate the very same trajectory (same reset
    // state, same actions), so the ratio is the env's overhead and not a difference in contacts.
    let cfg = EnvConfig {
        recover_falls: false,
        ..EnvConfig::default()
    };
    let default_cfg = EnvConfig::default();
    println!(
        "hrl-sim throughput: Ant, free arena, gear 150, {n} env steps (5 mj_step each) per run"
    );

    // Warm up caches and the CPU clock once, then alternate (a) and (b) so that drift on a shared
    // machine hits both alike; report the best of three for each.
    bench::raw_physics_steps_per_sec(&cfg, n / 10 + 1)?;
    let (mut raw, mut env) = (0.0_f64, 0.0_f64);
    for _ in 0..3 {
        raw = raw.max(bench::raw_physics_steps_per_sec(&cfg, n)?);
        env = env.max(bench::env_steps_per_sec(&cfg, n)?);
    }
    println!("(a) raw mj_step loop, 1 thread:        {raw:>10.0} env steps/s");
    println!("(b) AntEnv::step, 1 thread:            {env:>10.0} env steps/s");
    println!("    ratio (b)/(a):                     {:>10.3}", env / raw);
    let rec = bench::env_steps_per_sec(&default_cfg, n)?;
    println!("    AntEnv::step, default config (fall recovery on), 1 thread: {rec:.0} env steps/s");
    let par = bench::parallel_env_steps_per_sec(&default_cfg, cores, n)?;
    println!(
        "(c) AntEnv::step, {cores} threads (1 per core): {par:>10.0} env steps/s aggregate ({:.0} per thread)",
        par / cores as f64
    );
    Ok(())
}
