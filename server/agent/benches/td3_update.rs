//! TD3 update throughput and policy latency: ours against PyTorch's CPU reference.
//!
//! One update = sample a batch of 100 from a replay buffer of random transitions + one TD3
//! update (obs 27, act 8, [256, 256], policy delay 2), on one thread with denormals flushed, for
//! both sides. Rounds alternate ours / PyTorch back to back because this machine's speed drifts.
//!
//! `cargo bench -p hrl-agent --bench td3_update -- [--updates N] [--warmup N] [--rounds N]
//! [--no-torch]`. The PyTorch side needs `.venv-torch` (`scripts/make-torch-venv.sh`); without
//! it that part is skipped with a message.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use hrl_agent::{ReplayBuffer, Td3, Td3Config, enable_flush_denormals};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const OBS: usize = 27;
const ACT: usize = 8;
const BUFFER: usize = 100_000;

struct Args {
    updates: usize,
    warmup: usize,
    rounds: usize,
    torch: bool,
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        updates: 2000,
        warmup: 200,
        rounds: 2,
        torch: true,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut num = |name: &str| -> Result<usize> {
            it.next()
                .with_context(|| format!("{name} needs a value"))?
                .parse()
                .with_context(|| format!("{name} needs a number"))
        };
        match arg.as_str() {
            "--updates" => a.updates = num("--updates")?,
            "--warmup" => a.warmup = num("--warmup")?,
            "--rounds" => a.rounds = num("--rounds")?,
            "--no-torch" => a.torch = false,
            // cargo bench passes --bench to harness = false targets.
            "--bench" => {}
            other => bail!("unknown argument {other}"),
        }
    }
    Ok(a)
}

fn random_buffer(seed: u64) -> Result<ReplayBuffer> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rb = ReplayBuffer::new(OBS, ACT, BUFFER, seed)?;
    for _ in 0..BUFFER {
        let o: Vec<f32> = (0..OBS).map(|_| rng.sample(StandardNormal)).collect();
        let a: Vec<f32> = (0..ACT).map(|_| rng.random_range(-1.0..1.0)).collect();
        let o2: Vec<f32> = (0..OBS).map(|_| rng.sample(StandardNormal)).collect();
        let r: f32 = rng.sample(StandardNormal);
        rb.push(&o, &a, r, &o2, rng.random_bool(0.01))?;
    }
    Ok(rb)
}

/// CPU time this process has used, in seconds (Linux `/proc/self/stat`, 10 ms ticks): the
/// update rate per CPU-second is less disturbed than wall time by other work on the machine.
fn cpu_seconds() -> Result<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat")?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')').context("/proc/self/stat format")?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| -> Result<f64> {
        Ok(f.get(i).context("/proc/self/stat field")?.parse::<f64>()?)
    };
    // USER_HZ is 100 on every Linux ABI this runs on.
    Ok((ticks(11)? + ticks(12)?) / 100.0)
}

/// A rate measured two ways: per wall-clock second and per CPU-second.
#[derive(Clone, Copy)]
struct Rate {
    wall: f64,
    cpu: f64,
}

/// Updates per second over `updates` after `warmup`, from a fresh learner.
fn ours_updates(rb: &mut ReplayBuffer, warmup: usize, updates: usize, seed: u64) -> Result<Rate> {
    let cfg = Td3Config::default();
    let mut td3 = Td3::new(OBS, ACT, &cfg, seed)?;
    let mut batch = Default::default();
    for _ in 0..warmup {
        rb.sample_into(cfg.batch_size, &mut batch)?;
        td3.update(&batch)?;
    }
    let (start, cpu0) = (Instant::now(), cpu_seconds()?);
    for _ in 0..updates {
        rb.sample_into(cfg.batch_size, &mut batch)?;
        td3.update(&batch)?;
    }
    Ok(Rate {
        wall: updates as f64 / start.elapsed().as_secs_f64(),
        cpu: updates as f64 / (cpu_seconds()? - cpu0),
    })
}

/// Median latency in µs of `act` on one observation.
fn ours_act_us(calls: usize) -> Result<f64> {
    let td3 = Td3::new(OBS, ACT, &Td3Config::default(), 0)?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let obs: Vec<f32> = (0..OBS).map(|_| rng.sample(StandardNormal)).collect();
    for _ in 0..100 {
        td3.act(&obs)?;
    }
    let mut lat = Vec::with_capacity(calls);
    for _ in 0..calls {
        let t = Instant::now();
        std::hint::black_box(td3.act(std::hint::black_box(&obs))?);
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    lat.sort_by(f64::total_cmp);
    Ok(lat[calls / 2])
}

struct TorchResult {
    updates: Rate,
    act_median_us: f64,
    version: String,
    fused_adam: bool,
}

fn torch_python() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv-torch/bin/python")
}

fn torch_run(a: &Args) -> Result<TorchResult> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/td3_update_torch.py");
    let out = Command::new(torch_python())
        .arg(script)
        .args([
            "--updates",
            &a.updates.to_string(),
            "--warmup",
            &a.warmup.to_string(),
        ])
        .output()
        .context("running the PyTorch reference")?;
    if !out.status.success() {
        bail!(
            "PyTorch reference failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).context("PyTorch output")?;
    let num = |k: &str| {
        v[k].as_f64()
            .with_context(|| format!("PyTorch output lacks {k}"))
    };
    Ok(TorchResult {
        updates: Rate {
            wall: num("updates_per_s")?,
            cpu: num("updates_per_cpu_s")?,
        },
        act_median_us: num("act_median_us")?,
        version: v["torch"].as_str().unwrap_or("?").to_string(),
        fused_adam: v["fused_adam"].as_bool().unwrap_or(false),
    })
}

#[allow(clippy::print_stdout)]
fn main() -> Result<()> {
    // candle re-reads RAYON_NUM_THREADS before every matmul and would otherwise use all cores;
    // setting it in-process is `unsafe` in edition 2024, so re-run this binary with it set.
    if std::env::var("RAYON_NUM_THREADS").as_deref() != Ok("1") {
        let status = Command::new(std::env::current_exe()?)
            .args(std::env::args_os().skip(1))
            .env("RAYON_NUM_THREADS", "1")
            .status()?;
        std::process::exit(status.code().unwrap_or(1));
    }
    let a = parse_args()?;
    let flushed = enable_flush_denormals();
    let torch = a.torch && torch_python().exists();
    if a.torch && !torch {
        println!(
            "PyTorch reference skipped: {} not found; create it with scripts/make-torch-venv.sh",
            torch_python().display()
        );
    }
    println!(
        "TD3 update: batch 100, obs {OBS}, act {ACT}, hidden [256, 256], 1 thread, FTZ|DAZ {}; \
         {} timed updates after {} warm-up, {} rounds",
        if flushed { "on" } else { "unavailable" },
        a.updates,
        a.warmup,
        a.rounds
    );
    let mut rb = random_buffer(0)?;
    let mut ratios = Vec::new();
    let mut torch_act = None;
    let mut version = None;
    println!("updates/s, per wall-clock second [per CPU-second]:");
    for round in 0..a.rounds {
        let ours = ours_updates(&mut rb, a.warmup, a.updates, round as u64)?;
        print!("round {round}: ours {:6.1} [{:6.1}]", ours.wall, ours.cpu);
        if torch {
            let t = torch_run(&a)?;
            let ratio = Rate {
                wall: ours.wall / t.updates.wall,
                cpu: ours.cpu / t.updates.cpu,
            };
            println!(
                "   PyTorch {:6.1} [{:6.1}]   ratio {:.2}x [{:.2}x]",
                t.updates.wall, t.updates.cpu, ratio.wall, ratio.cpu
            );
            ratios.push(ratio);
            torch_act = Some(t.act_median_us);
            version = Some(format!("{} (fused Adam: {})", t.version, t.fused_adam));
        } else {
            println!();
        }
    }
    if !ratios.is_empty() {
        let n = ratios.len() as f64;
        let wall = ratios.iter().map(|r| r.wall).sum::<f64>() / n;
        let cpu = ratios.iter().map(|r| r.cpu).sum::<f64>() / n;
        println!("mean ratio ours / PyTorch: {wall:.2}x [{cpu:.2}x]");
        if let Some(v) = version {
            println!("PyTorch {v}");
        }
    }
    let act = ours_act_us(20_000)?;
    print!("policy inference, 1 x {OBS} -> {ACT}, median: ours {act:.1} µs");
    match torch_act {
        Some(t) => println!("   PyTorch {t:.1} µs"),
        None => println!(),
    }
    Ok(())
}
