//! Rendering throughput: frames per second of each camera at 480 × 480 (software EGL on a
//! machine without a GPU), beside Gymnasium Ant-v5's own `render()` measured in the same run
//! (`gymnasium_render_fps.py`, in the test venv), and stepping with rendering off.
//!
//! `cargo bench -p hrl-sim --bench render_throughput` (release; needs EGL and
//! `.venv-test`). Without `--bench` on the command line (as under `cargo test --all-targets`)
//! it renders a few frames only, as a smoke test, and skips Gymnasium.
//! `HRL_BENCH_FRAMES` sets the frames per camera (default 200); each rate is the best of three
//! rounds, Gymnasium's too.
//!
//! The video pipeline: a walk of the complex maze filmed by [`VideoRecorder`] (`top` camera,
//! an overlay of a few hundred marks, a frame every 2 steps, H.264), timed from the recorder's
//! start to the finished MP4, against the time its frames take alone at the `top`-with-overlay
//! frame rate measured just before (the target is at most 1.2×).
#![allow(clippy::print_stdout)]

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use hrl_sim::{
    AntEnv, Arena, Camera, EnvConfig, FrameRequest, Mark, Overlay, Renderer, VideoFormat,
    VideoOptions, VideoRecorder, bench,
};

/// A graph-like overlay: a 20 × 10 grid of nodes 1 m apart with their edges, a path and the
/// two balls (about 600 marks, an explored maze's order of size).
fn grid_overlay() -> Overlay {
    let mut o = Overlay::default();
    for i in 0..20 {
        for j in 0..10 {
            let p = [f64::from(i) - 10.0, f64::from(j) - 5.0];
            o.points.push((p, Mark::VisitedNode));
            o.segments.push((p, [p[0] + 1.0, p[1]], Mark::FeasibleEdge));
            o.segments.push((p, [p[0], p[1] + 1.0], Mark::BlockedEdge));
        }
    }
    o.segments.push(([-10.0, -5.0], [9.0, 4.0], Mark::Path));
    o.points.push(([0.0, 0.0], Mark::Subgoal));
    o.points.push(([9.0, 4.0], Mark::Goal));
    o
}

fn fps(env: &mut AntEnv, camera: &Camera, frames: u32) -> anyhow::Result<f64> {
    fps_with(env, camera, None, frames)
}

fn fps_with(
    env: &mut AntEnv,
    camera: &Camera,
    overlay: Option<&Overlay>,
    frames: u32,
) -> anyhow::Result<f64> {
    let mut renderer = Renderer::new();
    let request = FrameRequest {
        camera: camera.clone(),
        width: 480,
        height: 480,
        depth: false,
    };
    renderer.render_with(env, &request, overlay)?; // the GL context is made here
    let mut best = 0.0_f64;
    for _ in 0..3 {
        let start = Instant::now();
        for _ in 0..frames {
            renderer.render_with(env, &request, overlay)?;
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
    let overlaid = fps_with(&mut maze, &Camera::Top, Some(&grid_overlay()), frames)?;
    println!("top camera + overlay (600 marks): {overlaid:>6.1} frames/s");
    video(&maze, frames, overlaid)?;
    let steps = if full { 20_000 } else { 200 };
    let env = bench::env_steps_per_sec(&EnvConfig::default(), steps)?;
    println!("AntEnv::step, rendering off:    {env:>8.0} env steps/s");
    Ok(())
}

/// Films a walk of `2 * frames` random steps and compares its wall time with `frames` frames
/// at `fps` (the rate the frames alone take).
fn video(maze: &AntEnv, frames: u32, fps: f64) -> anyhow::Result<()> {
    let mut env = AntEnv::new(maze.config().clone())?;
    let options = VideoOptions {
        camera: Camera::Top,
        format: VideoFormat {
            width: 480,
            height: 480,
            fps: 30,
        },
        stride: 2,
        max_frames: u64::MAX,
    };
    let overlay = grid_overlay();
    let started = Instant::now();
    let mut recorder = VideoRecorder::start(&env, options, Some(overlay.clone()))?;
    // Making the render thread's GL context and its first frame; the frame rate above was
    // measured after that.
    let setup = started.elapsed().as_secs_f64();
    let mut rng = 1_u64;
    for _ in 0..2 * frames {
        let action: Vec<f64> = (0..8)
            .map(|_| {
                rng = rng.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                (rng >> 11) as f64 / (1_u64 << 53) as f64 * 2.0 - 1.0
            })
            .collect();
        env.step(&action)?;
        recorder.step(&env, || Some(overlay.clone()));
    }
    let recording = recorder.finish()?;
    let wall = started.elapsed().as_secs_f64();
    let alone = recording.frames as f64 / fps;
    println!(
        "video, {} frames (top + overlay, stride 2, 480x480 H.264, {:.1} MB): ready in {wall:.2} s \
         = {:.2}x the {alone:.2} s its frames take alone ({:.2}x after the {setup:.2} s of GL \
         setup and first frame); render thread {:.2} s, encoder {:.2} s",
        recording.frames,
        recording.mp4.len() as f64 / 1e6,
        wall / alone,
        (wall - setup) / alone,
        recording.render_secs,
        recording.encode_secs
    );
    Ok(())
}
