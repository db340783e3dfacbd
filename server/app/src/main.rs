//! `hrl-server [--config FILE] [--listen HOST:PORT] [--data-dir DIR]`
//! `hrl-server run --spec FILE --index N [--library-dir DIR] [--out FILE] [--progress FILE]`
//! `hrl-server train --spec FILE --behaviour I --checkpoint-dir DIR [--progress FILE]`
//!
//! Thin: configuration → bind → announce → serve until SIGINT/SIGTERM → drain; or, with `run`,
//! execute one run of a batch spec and print its result (the queue's code path, DESIGN §7).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use hrl_server::config::{CliOverrides, ServerConfig};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The hrl gRPC server (package hrl.v1). Configuration layers: the embedded default,
/// then --config FILE, then HRL__SECTION__KEY environment variables, then these flags.
#[derive(Debug, Parser)]
#[command(name = "hrl-server", version)]
struct Args {
    /// JSON configuration file (any subset of the keys of configs/server.json).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Address to listen on (port 0 picks a free port). Overrides server.listen.
    #[arg(long, value_name = "HOST:PORT")]
    listen: Option<String>,
    /// Directory for persistent data. Overrides server.data_dir.
    #[arg(long, value_name = "DIR")]
    data_dir: Option<PathBuf>,
    /// Print the effective configuration as JSON and exit.
    #[arg(long)]
    print_config: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Execute run N of a batch spec once, without serving, and print its TaskResult as JSON
    /// on stdout (the same code path as the batch queue: one run per pod when a batch is
    /// fanned out). Logs go to stderr.
    Run {
        /// Batch spec, JSON (as `hrl batch submit FILE` takes).
        #[arg(long, value_name = "FILE")]
        spec: PathBuf,
        /// Index of the run in the expanded batch (0-based; `hrl batch watch` lists them).
        #[arg(long, value_name = "N")]
        index: usize,
        /// Library directory (with its `dynamics/`); without it the spec's library is looked
        /// up in the data dir.
        #[arg(long, value_name = "DIR")]
        library_dir: Option<PathBuf>,
        /// Also write the outcome, `{"result": ...}` or `{"error": {"code", "message"}}`, to
        /// FILE (temp file, then rename): how a cluster task hands its run back.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Write the run's latest progress (JSON) to FILE every second, for a coordinator.
        #[arg(long, value_name = "FILE")]
        progress: Option<PathBuf>,
    },
    /// Train behaviour I of a library spec to its end, without serving, resuming from
    /// --checkpoint-dir when it holds a checkpoint and checkpointing there as it goes (one
    /// Slurm array task of a training on `jobs.backend = "slurm"`). Logs go to stderr.
    Train {
        /// Library spec, JSON (as `hrl behaviours train --spec FILE` takes).
        #[arg(long, value_name = "FILE")]
        spec: PathBuf,
        /// Index of the behaviour in the spec (0-based).
        #[arg(long, value_name = "I")]
        behaviour: usize,
        /// Directory of the behaviour's checkpoint (created; resumed from when present).
        #[arg(long, value_name = "DIR")]
        checkpoint_dir: PathBuf,
        /// Write the latest progress (JSON) to FILE as the training goes.
        #[arg(long, value_name = "FILE")]
        progress: Option<PathBuf>,
    },
}

/// Environment variable candle's matrix products read on every call (see below).
const RAYON_THREADS_ENV: &str = "RAYON_NUM_THREADS";

/// Training runs one TD3 learner per job worker thread; candle would otherwise spread each
/// learner's matmuls over every core, which was slower (hrl-agent's threading rules). Setting
/// the variable in-process is `unsafe` in edition 2024, so when it is unset the server
/// re-executes itself with it set: `exec` keeps the process id, so signals (and `kill -9`)
/// still reach the server itself. An explicit value is respected.
#[cfg(unix)]
fn ensure_single_threaded_matmuls() -> Result<(), String> {
    use std::os::unix::process::CommandExt as _;
    if std::env::var_os(RAYON_THREADS_ENV).is_some() {
        return Ok(());
    }
    let exe = std::env::current_exe().map_err(|e| format!("cannot find the executable: {e}"))?;
    let err = std::process::Command::new(exe)
        .args(std::env::args_os().skip(1))
        .env(RAYON_THREADS_ENV, "1")
        .exec();
    Err(format!(
        "cannot re-execute with {RAYON_THREADS_ENV}=1: {err}"
    ))
}

#[cfg(not(unix))]
fn ensure_single_threaded_matmuls() -> Result<(), String> {
    Ok(())
}

fn main() -> ExitCode {
    // mimalloc backs the heap with transparent huge pages, so RSS grows in 2 MiB steps and a
    // request of a few kB can cost 2 MiB (python/bench/spec_memory_bench.py). Training was no
    // slower without them (SESSION-24). A kernel without the flag keeps its huge pages.
    #[cfg(target_os = "linux")]
    let _ = rustix::thread::disable_transparent_huge_pages(true);
    let args = Args::parse();
    if let Err(e) = ensure_single_threaded_matmuls() {
        eprintln!("hrl-server: {e}");
        return ExitCode::FAILURE;
    }
    let overrides = CliOverrides {
        listen: args.listen,
        data_dir: args.data_dir,
    };
    let config = match ServerConfig::load(args.config.as_deref(), &overrides) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("hrl-server: {e}");
            return ExitCode::FAILURE;
        }
    };
    if args.print_config {
        match serde_json::to_string_pretty(&config) {
            Ok(s) => {
                #[allow(clippy::print_stdout)]
                {
                    println!("{s}");
                }
                return ExitCode::SUCCESS;
            }
            Err(e) => {
                eprintln!("hrl-server: {e}");
                return ExitCode::FAILURE;
            }
        }
    }
    if let Err(e) = hrl_server::telemetry::init(&config.telemetry) {
        eprintln!("hrl-server: {e}");
        return ExitCode::FAILURE;
    }
    if let Some(Command::Train {
        spec,
        behaviour,
        checkpoint_dir,
        progress,
    }) = &args.command
    {
        return match hrl_server::slurm_training::train_one(
            spec,
            *behaviour,
            checkpoint_dir,
            progress.as_deref(),
        ) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                tracing::error!(error = %e, "the training failed");
                eprintln!("hrl-server train: {e}");
                ExitCode::FAILURE
            }
        };
    }
    if let Some(Command::Run {
        spec,
        index,
        library_dir,
        out,
        progress,
    }) = &args.command
    {
        let files = RunFiles {
            library_dir: library_dir.as_deref(),
            out: out.as_deref(),
            progress: progress.as_deref(),
        };
        return run_once(&config, spec, *index, &files);
    }
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("hrl-rpc")
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("hrl-server: cannot start the tokio runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run(config)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %e, "hrl-server stopped with an error");
            eprintln!("hrl-server: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The optional paths of `hrl-server run`.
struct RunFiles<'a> {
    library_dir: Option<&'a std::path::Path>,
    out: Option<&'a std::path::Path>,
    progress: Option<&'a std::path::Path>,
}

/// `hrl-server run`: one run, its TaskResult JSON on stdout (and its outcome in `out`).
fn run_once(
    config: &ServerConfig,
    spec: &std::path::Path,
    index: usize,
    files: &RunFiles<'_>,
) -> ExitCode {
    let result = hrl_server::batches::run_once(
        spec,
        index,
        files.library_dir,
        files.progress,
        &config.server.data_dir,
        &config.batches,
        &config.limits,
    );
    if let Some(path) = files.out {
        let outcome = hrl_server::batches::RunOutcome::of(&result);
        if let Err(e) = outcome.write(path) {
            tracing::error!(error = %e, "cannot write the run's outcome");
            eprintln!("hrl-server run: {e}");
            return ExitCode::FAILURE;
        }
    }
    let result = result.and_then(|r| {
        serde_json::to_string(&r)
            .map_err(|e| hrl_server::ServerError::Store(format!("serialising the result: {e}")))
    });
    match result {
        Ok(json) => {
            #[allow(clippy::print_stdout)]
            {
                println!("{json}");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!(error = %e, "the run failed");
            eprintln!("hrl-server run: {e}");
            ExitCode::FAILURE
        }
    }
}

async fn run(config: ServerConfig) -> Result<(), hrl_server::ServerError> {
    let listener = hrl_server::bind(&config.server.listen).await?;
    let addr = hrl_server::local_addr(&listener)?;
    // Scripts and the end-to-end tests parse the port from this exact line (stdout), so it is
    // printed, not logged; the log line below carries the same text on stderr.
    #[allow(clippy::print_stdout)]
    {
        println!("hrl-server listening on {addr}");
    }
    tracing::info!(data_dir = %config.server.data_dir.display(), "hrl-server listening on {addr}");
    let grace = std::time::Duration::from_secs(config.server.shutdown_grace_secs);
    let shutdown = async move {
        hrl_server::shutdown_signal().await;
        exit_after(grace + EXIT_SLACK);
    };
    hrl_server::serve(config, listener, shutdown).await?;
    tracing::info!("hrl-server stopped");
    Ok(())
}

/// How long after the grace period a stop may take before the process exits anyway.
const EXIT_SLACK: std::time::Duration = std::time::Duration::from_millis(900);

/// The last line of defence behind the graceful stop: whatever is still running `after` the
/// signal, the process exits 0 then (a stop must never hang). Everything durable is written
/// temp-then-rename, so what is cut short resumes from its last checkpoint; the next start
/// counts it as an unclean stop (see `jobs.max_crashes`).
fn exit_after(after: std::time::Duration) {
    let spawned = std::thread::Builder::new()
        .name("hrl-exit-watchdog".into())
        .spawn(move || {
            std::thread::sleep(after);
            tracing::error!(
                after_ms = after.as_millis() as u64,
                "the stop took longer than server.shutdown_grace_secs allows; exiting now"
            );
            std::process::exit(0);
        });
    if let Err(e) = spawned {
        tracing::error!(error = %e, "cannot start the exit watchdog");
    }
}
