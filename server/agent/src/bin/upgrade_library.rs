//! `upgrade-library`: rewrites behaviour libraries in the current file format (smaller files;
//! older versions still load as they are).
//!
//! ```text
//! cargo run --release -p hrl-agent --bin upgrade-library -- assets/libraries/gear150 ...
//! ```
//!
//! Each library's `manifest.json`, `library.safetensors` and `dynamics.safetensors` are
//! rewritten and every other file in its directory is kept, in one atomic swap of the
//! directory. Weights, samples and curves load back bit for bit.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use hrl_agent::{BehaviourLibrary, LIBRARY_FORMAT_VERSION};

/// Rewrites behaviour libraries in the current file format.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Library directories.
    #[arg(required = true)]
    libraries: Vec<PathBuf>,
}

#[allow(clippy::print_stdout)]
fn main() -> Result<()> {
    let args = Args::parse();
    for dir in &args.libraries {
        let was = BehaviourLibrary::upgrade(dir)
            .with_context(|| format!("upgrading {}", dir.display()))?;
        if was == LIBRARY_FORMAT_VERSION {
            println!("{}: already format version {was}", dir.display());
        } else {
            println!(
                "{}: format version {was} -> {LIBRARY_FORMAT_VERSION}",
                dir.display()
            );
        }
    }
    Ok(())
}
