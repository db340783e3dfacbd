//! Start-up shared by the `train-library` and `run-experiments` binaries.

use std::process::Command;

use anyhow::Result;

/// Re-runs this binary with `RAYON_NUM_THREADS=1` unless it is already set so (then returns).
///
/// candle re-reads RAYON_NUM_THREADS before every matmul and would otherwise spread each
/// worker's small matmuls over all cores (slower with one learner or run per thread,
/// TD3-NOTES.md); setting it in-process is `unsafe` in edition 2024.
pub fn reexec_with_one_rayon_thread() -> Result<()> {
    if std::env::var("RAYON_NUM_THREADS").as_deref() != Ok("1") {
        let status = Command::new(std::env::current_exe()?)
            .args(std::env::args_os().skip(1))
            .env("RAYON_NUM_THREADS", "1")
            .status()?;
        std::process::exit(status.code().unwrap_or(1));
    }
    Ok(())
}

/// Logs to stderr, filtered by `RUST_LOG` (default `info,mujoco=warn`).
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,mujoco=warn".into()),
        )
        .init();
}
