//! Rendering throughput: frames per second of each camera at 480 × 480 (software EGL on a
//! machine without a GPU), beside Gymnasium Ant-v5's own `render()` measured in the same run
//! (`gymnasium_render_fps.py`, in the test venv), and stepping with rendering off.
//!
//! `cargo bench -p hrl-sim --bench render_throughput` (release; needs EGL and
//! `.venv-test`). Without `--bench` on the command line (as under `cargo test --all-targets`)
//! it renders a few frames only, as a smoke test, and skips Gymnasium.
//! `HRL_BENCH_FRAMES` sets the frames per camera (default 200); each rate is the best of three
//! rounds, Gymnasium's too.
#![allow(clippy::print_stdout)]

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use hrl_sim::{AntEnv, Arena, Camera, EnvConfig, FrameRequest, Renderer, bench};

fn fps(env: &mut AntEnv, camera: &Camera, frames: u32) -> anyhow::Result<f64> {
    let mut renderer = Renderer::new();
    let request = FrameRequest {
        camera: camera.clone(),
        width: 480,
        height: 480,
        depth: false,
    };
    renderer.render(env, &request)?; // the GL context is made here
    let mut best = 0.0_f64;
    for _ in 0..3 {
        let start = Instant::now();
        for _ in 0..frames {
            renderer.render(env, &request)?;
        }
        best = best.max(f64::from(frames) / start.elapsed().as_secs_f64());
    }
    Ok(best)
}

fn gymnasium(frames: u32) -> anyhow::Result<serde_json::Value> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let python = root.join("../../.venv-test/bin/python");
    let out = Command::new(python)
        .arg(root.join("benches/gymnasium_render_fps.py"))
        .arg(frames.to_string())
        .env("MUJOCO_GL", "egl")
        .output()?;
    anyhow::ensure!(
        out.status.success(),
        "gymnasium_render_fps.py failed (run `make test-venv` first): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout)?;
    Ok(serde_json::from_str(text.lines().last().unwrap_or("{}"))?)
}

fn main() -> anyhow::Result<()> {
    let full = std::env::args().any(|a| a == "--bench");
    let frames: u32 = match std::env::var("HRL_BENCH_FRAMES") {
        Ok(s) => s.parse()?,
        Err(_) if full => 200,
        Err(_) => 3,
    };
    println!("hrl-sim rendering: 480x480 RGB frames, {frames} per camera");
    let mut free = AntEnv::new(EnvConfig::default())?;
    let mut maze = AntEnv::new(EnvConfig {
        arena: Arena::builtin("complex")?,
        ..EnvConfig::default()
    })?;
    let ours = fps(&mut free, &Camera::Gymnasium, frames)?;
    let track = fps(&mut maze, &Camera::Track, frames)?;
    let top = fps(&mut maze, &Camera::Top, frames)?;
    if full {
        let gym = gymnasium(frames)?;
        let theirs = gym["render_fps"].as_f64().unwrap_or(f64::NAN);
        println!("Gymnasium Ant-v5 render():      {theirs:>8.1} frames/s");
        println!(
            "gymnasium camera (free arena):  {ours:>8.1} frames/s  ({:.2}x Gymnasium)",
            ours / theirs
        );
        println!(
            "Gymnasium Ant-v5 step():        {:>8.0} steps/s",
            gym["steps_per_sec"].as_f64().unwrap_or(f64::NAN)
        );
    } else {
        println!("gymnasium camera (free arena):  {ours:>8.1} frames/s");
    }
    println!("track camera (complex maze):    {track:>8.1} frames/s");
    println!("top camera (complex maze):      {top:>8.1} frames/s");
    let steps = if full { 20_000 } else { 200 };
    let env = bench::env_steps_per_sec(&EnvConfig::default(), steps)?;
    println!("AntEnv::step, rendering off:    {env:>8.0} env steps/s");
    Ok(())
}
