//! `compare-libraries`: how fast libraries trained with `--eval-every` reached the bar, side by
//! side (e.g. independent against shared-buffer training of the same spec and seed).
//!
//! ```text
//! cargo run --release -p hrl-agent --bin compare-libraries -- \
//!     assets/libraries/gear150 assets/libraries/gear150-shared4 --svg bar.svg
//! ```
//!
//! Prints, per library and behaviour, the first evaluation that met the bar: the library's
//! environment steps then (all behaviours' for shared training, the behaviour's own for
//! independent training) and the training seconds; then each library's total (independent:
//! the sum over its behaviours, as if each had stopped at the bar; shared: the step at which
//! the last behaviour met it). `--svg` draws every behaviour's progress per evaluation against
//! the library's environment steps.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use hrl_agent::{BehaviourLibrary, EvaluationRecord, Training, line_chart_svg};

/// Compares when the behaviours of trained libraries met the bar.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Library directories (trained with `train-library --eval-every`).
    #[arg(required = true)]
    libraries: Vec<PathBuf>,
    /// Write the progress curves of every behaviour to this SVG.
    #[arg(long)]
    svg: Option<PathBuf>,
}

#[allow(clippy::print_stdout)]
fn main() -> Result<()> {
    let args = Args::parse();
    let mut series = Vec::new();
    println!(
        "{:<22} {:<8} {:>14} {:>12} {:>10}",
        "library", "behaviour", "bar at steps", "own steps", "train s"
    );
    for dir in &args.libraries {
        let lib = BehaviourLibrary::load(dir)
            .with_context(|| format!("loading library {}", dir.display()))?;
        let m = lib.manifest();
        let shared = matches!(m.spec.training, Training::Shared { .. });
        let mut firsts: Vec<Option<&EvaluationRecord>> = Vec::new();
        for b in &m.behaviours {
            let evals = &b.curve.evaluations;
            if evals.is_empty() {
                bail!(
                    "{}: behaviour {} has no evaluations (train it with --eval-every)",
                    dir.display(),
                    b.name
                );
            }
            let first = evals.iter().find(|e| e.meets_bar);
            match first {
                Some(e) => println!(
                    "{:<22} {:<8} {:>14} {:>12} {:>10.0}",
                    m.name(),
                    b.name,
                    e.library_env_steps,
                    e.env_step,
                    e.train_secs
                ),
                None => println!(
                    "{:<22} {:<8} {:>14} {:>12} {:>10}",
                    m.name(),
                    b.name,
                    "not met",
                    "-",
                    "-"
                ),
            }
            firsts.push(first);
            series.push((
                format!("{} {}", m.name(), b.name),
                evals
                    .iter()
                    .map(|e| (e.library_env_steps as f64, e.progress))
                    .collect::<Vec<_>>(),
            ));
        }
        let all: Option<Vec<&EvaluationRecord>> = firsts.into_iter().collect();
        match all {
            Some(all) => {
                let (steps, secs) = if shared {
                    (
                        all.iter().map(|e| e.library_env_steps).max().unwrap_or(0),
                        all.iter().map(|e| e.train_secs).fold(0.0, f64::max),
                    )
                } else {
                    (
                        all.iter().map(|e| e.library_env_steps).sum(),
                        all.iter().map(|e| e.train_secs).sum(),
                    )
                };
                println!(
                    "{:<22} {:<8} {:>14} {:>12} {:>10.0}  ({})",
                    m.name(),
                    "all",
                    steps,
                    "",
                    secs,
                    if shared {
                        "shared: the last behaviour's"
                    } else {
                        "independent: summed over behaviours, one learner's seconds each"
                    }
                );
            }
            None => println!("{:<22} all      not every behaviour met the bar", m.name()),
        }
    }
    if let Some(path) = &args.svg {
        let svg = line_chart_svg(
            "progress in 100 steps from rest (bar: half the commanded distance)",
            "environment steps of the library",
            "progress (m)",
            &series,
        );
        hrl_agent::write_atomic(path, svg.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
