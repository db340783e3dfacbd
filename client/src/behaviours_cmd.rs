//! `hrl behaviours ...`: behaviour libraries (train, list, show, evaluate, share, delete).

use std::process::ExitCode;

use anyhow::Context as _;
use clap::Subcommand;
use hrl_client::Client;
use serde_json::json;

use crate::input::read_input;
use crate::op_cmd::started;
use crate::render::{Line, List, show};

/// `hrl behaviours` verbs.
#[derive(Debug, Subcommand)]
pub enum BehavioursCommand {
    /// Start training a library; prints the operation id (with --watch: waits, showing
    /// progress on stderr, and exits non-zero unless it SUCCEEDED).
    Train {
        /// Library spec, JSON (any subset of configs/behaviours-gear150.json; `-` reads stdin).
        #[arg(long)]
        spec: String,
        /// Follow the operation until it is done, with a progress bar on stderr.
        #[arg(long)]
        watch: bool,
    },
    /// List the libraries the server holds.
    List,
    /// Show one library: key fields, behaviours, and (with --json) its manifest.
    Show {
        /// Library id (lib-...).
        id: String,
        /// Include every behaviour's learning curve in the manifest.
        #[arg(long)]
        curves: bool,
    },
    /// Run every behaviour from rest and tabulate what it does.
    Evaluate {
        /// Library id (lib-...).
        id: String,
        /// Rollouts per behaviour.
        #[arg(long, default_value_t = 10)]
        rollouts: u32,
        /// Steps per rollout (100 steps = 5 simulated seconds).
        #[arg(long, default_value_t = 100)]
        steps: u32,
        /// Seed of the rollouts' resets.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Let every user of the server use a library you trained (list, show, build agents and
    /// batches on it); with --off, keep it to yourself again.
    Share {
        /// Library id (lib-...).
        id: String,
        /// Stop sharing it.
        #[arg(long)]
        off: bool,
    },
    /// Delete a library (record and files).
    Delete {
        /// Library id (lib-...).
        id: String,
    },
}

/// Runs one `hrl behaviours` verb.
pub async fn behaviours_command(
    client: &Client,
    cmd: BehavioursCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        BehavioursCommand::Train { spec, watch } => {
            // The server validates the spec.
            let text = read_input("--spec", &spec)?;
            let op = client
                .train_library(&text)
                .await
                .with_context(|| format!("--spec {spec}"))?;
            return started(client, &op, watch, as_json).await;
        }
        BehavioursCommand::List => show(&List(&client.list_libraries().await?), as_json),
        BehavioursCommand::Show { id, curves } => {
            show(&client.get_library(&id, curves).await?, as_json);
        }
        BehavioursCommand::Evaluate {
            id,
            rollouts,
            steps,
            seed,
        } => {
            let eval = client.evaluate_library(&id, rollouts, steps, seed).await?;
            show(&eval, as_json);
        }
        BehavioursCommand::Share { id, off } => {
            show(&client.share_library(&id, !off).await?, as_json);
        }
        BehavioursCommand::Delete { id } => {
            client.delete_library(&id).await?;
            show(
                &Line(format!("deleted {id}"), json!({ "deleted": id })),
                as_json,
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
