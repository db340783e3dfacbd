//! `hrl op ...`: long-running operations, and following one to its end (`--watch`).

use std::process::ExitCode;

use anyhow::Context as _;
use clap::Subcommand;
use hrl_client::{Client, json, operation_state_name, proto};
use serde_json::json;

use crate::progress;
use crate::render::{Line, List, show};

/// `hrl op` verbs.
#[derive(Debug, Subcommand)]
pub enum OpCommand {
    /// List every operation, oldest first.
    List,
    /// Show one operation.
    Get {
        /// Operation id (op-...).
        id: String,
    },
    /// Follow an operation until it is done (progress bar on stderr); exits non-zero unless it
    /// SUCCEEDED.
    Watch {
        /// Operation id (op-...).
        id: String,
    },
    /// Cancel a queued or running operation and wait until it has stopped.
    Cancel {
        /// Operation id (op-...).
        id: String,
        /// Return right after the request instead of waiting for CANCELLED.
        #[arg(long)]
        no_wait: bool,
    },
    /// Forget a finished operation (what it produced, such as a library, stays).
    Delete {
        /// Operation id (op-...).
        id: String,
    },
    /// Download an operation's TensorBoard event files (then `tensorboard --logdir DIR`).
    Tensorboard {
        /// Operation id (op-...).
        id: String,
        /// Write the event files into this directory.
        #[arg(long)]
        out: std::path::PathBuf,
    },
}

/// Runs one `hrl op` verb.
pub async fn op_command(
    client: &Client,
    cmd: OpCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        OpCommand::List => show(&List(&client.list_operations().await?), as_json),
        OpCommand::Get { id } => show(&client.get_operation(&id).await?, as_json),
        OpCommand::Watch { id } => return watch_to_end(client, &id, as_json).await,
        OpCommand::Tensorboard { id, out } => {
            download_tensorboard(client, &id, &out, as_json).await?
        }
        OpCommand::Delete { id } => {
            client.delete_operation(&id).await?;
            let deleted = json!({ "id": id, "deleted": true });
            show(&Line(format!("{id} deleted"), deleted), as_json);
        }
        OpCommand::Cancel { id, no_wait } => {
            let mut op = client.cancel_operation(&id).await?;
            if !no_wait && !op.done {
                op = client.wait_operation(&id, |_| {}).await?;
            }
            let state = operation_state_name(&op);
            show(
                &Line(format!("{} {state}", op.id), json::operation(&op)),
                as_json,
            );
            if !no_wait && op.state != proto::OperationState::Cancelled as i32 {
                eprintln!(
                    "error: operation {id} finished as {state} before the cancel took effect"
                );
                return Ok(ExitCode::FAILURE);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Shows an operation a command started (its id, or with `--json` all of it), or with
/// `--watch` follows it to its end.
pub async fn started(
    client: &Client,
    op: &proto::Operation,
    watch: bool,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    if watch {
        if !as_json {
            eprintln!("operation {}", op.id);
        }
        return watch_to_end(client, &op.id, as_json).await;
    }
    show(&Line(op.id.clone(), json::operation(op)), as_json);
    Ok(ExitCode::SUCCESS)
}

/// Follows an operation to its end with a progress bar on stderr, shows the final operation,
/// and turns anything but SUCCEEDED into a failure exit.
pub async fn watch_to_end(client: &Client, id: &str, as_json: bool) -> anyhow::Result<ExitCode> {
    let mut bar = progress::OperationBar::new();
    let op = client
        .wait_operation(id, |op| bar.update(op))
        .await
        .with_context(|| format!("watching operation {id}"))?;
    bar.finish(&op);
    show(&op, as_json);
    if op.state == proto::OperationState::Succeeded as i32 {
        return Ok(ExitCode::SUCCESS);
    }
    let why = op
        .error
        .as_ref()
        .map(|e| format!(": {}", e.message))
        .unwrap_or_default();
    eprintln!("error: operation {id} {}{why}", operation_state_name(&op));
    Ok(ExitCode::FAILURE)
}

/// `hrl op tensorboard` and `hrl batch tensorboard`: writes the event files of `id` into
/// `out` and says where.
pub async fn download_tensorboard(
    client: &Client,
    id: &str,
    out: &std::path::Path,
    as_json: bool,
) -> anyhow::Result<()> {
    let files = client.download_tensorboard(id, out).await?;
    let paths: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
    let text = format!(
        "{} event file(s) of {id} written to {}; run: tensorboard --logdir {}",
        files.len(),
        out.display(),
        out.display()
    );
    show(&Line(text, json!({ "id": id, "files": paths })), as_json);
    Ok(())
}
