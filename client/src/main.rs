//! `hrl`: the command-line client of hrl-server.
//!
//! Human-readable output by default; with `--json` every command prints exactly one JSON
//! document on stdout. Errors go to stderr as `error: CODE: message` with exit code 1.

// Printing is this binary's job.
#![allow(clippy::print_stdout)]

#[macro_use]
mod output;
mod agent_cmd;
mod batch_cmd;
mod progress;
mod table;

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Args, Parser, Subcommand};
use hrl_client::{
    Client, ConnectOptions, ServingStatus, TOKEN_ENV, builtin_arena, json, maze_arena,
    operation_state_name, proto, step_request,
};
use serde_json::Value;
use table::{Align, Table, escape_controls};

#[derive(Debug, Parser)]
#[command(name = "hrl", version, about = "Command-line client for hrl-server")]
struct Cli {
    /// Server URL.
    #[arg(
        long,
        global = true,
        env = "HRL_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    server: String,
    /// Print exactly one JSON document on stdout instead of text.
    #[arg(long, global = true)]
    json: bool,
    /// File holding the server's bearer token (sent as `authorization: Bearer <token>`).
    /// Without it, the token is read from the HRL_TOKEN environment variable, if set.
    #[arg(long, global = true, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// PEM CA certificate that signed the server's TLS certificate (needs an https:// URL;
    /// without it, https:// uses the system roots).
    #[arg(long, global = true, value_name = "FILE")]
    ca_file: Option<PathBuf>,
    /// Host name to verify the server's certificate against, when it differs from the URL's.
    #[arg(long, global = true, value_name = "NAME")]
    tls_domain: Option<String>,
    /// Deadline of each call in seconds (the server stops the call's work at it).
    #[arg(long, global = true, value_name = "SECONDS")]
    timeout: Option<f64>,
    #[command(subcommand)]
    command: Command,
}

impl Cli {
    /// Connection options from the flags and HRL_TOKEN (`--token-file` wins over HRL_TOKEN).
    fn connect_options(&self) -> anyhow::Result<ConnectOptions> {
        let token = match &self.token_file {
            Some(path) => Some(ConnectOptions::read_token_file(path)?),
            None => std::env::var(TOKEN_ENV)
                .ok()
                .filter(|t| !t.trim().is_empty()),
        };
        let ca_pem = match &self.ca_file {
            Some(path) => Some(
                std::fs::read(path)
                    .with_context(|| format!("--ca-file {}: cannot read", path.display()))?,
            ),
            None => None,
        };
        let timeout = match self.timeout {
            None => None,
            Some(t) if t.is_finite() && t > 0.0 => Some(std::time::Duration::from_secs_f64(t)),
            Some(t) => bail!("--timeout {t}: must be a positive number of seconds"),
        };
        Ok(ConnectOptions {
            token,
            ca_pem,
            tls_domain: self.tls_domain.clone(),
            timeout,
            connect_timeout: None,
        })
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// grpc.health.v1 check; exits 0 only when the service is SERVING.
    Health {
        /// Service to check ("" is the whole server, or e.g. hrl.v1.EnvironmentService).
        #[arg(long, default_value = "")]
        service: String,
    },
    /// Remote Ant environments.
    #[command(subcommand)]
    Env(EnvCommand),
    /// Behaviour libraries: train (a long-running operation), list, show, evaluate, delete.
    #[command(subcommand, alias = "behaviors")]
    Behaviours(BehavioursCommand),
    /// Long-running operations (training jobs).
    #[command(subcommand)]
    Op(OpCommand),
    /// Agents: train dynamics, create, explore (grow the graph), graph pictures, navigate.
    #[command(subcommand)]
    Agent(agent_cmd::AgentCommand),
    /// Experiment batches: many task × seed runs (submit, watch, results, list, cancel).
    #[command(subcommand)]
    Batch(batch_cmd::BatchCommand),
    /// The paper's experiments: run one task over seeds as a batch and print the results.
    #[command(subcommand)]
    Experiment(batch_cmd::ExperimentCommand),
}

#[derive(Debug, Subcommand)]
enum BehavioursCommand {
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
    /// Delete a library (record and files).
    Delete {
        /// Library id (lib-...).
        id: String,
    },
}

#[derive(Debug, Subcommand)]
enum OpCommand {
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
}

#[derive(Debug, Subcommand)]
enum EnvCommand {
    /// Create an environment and print its id.
    Create(CreateArgs),
    /// Reset to a seeded random state, or to the given qpos and qvel.
    Reset {
        /// Environment id.
        id: String,
        /// Generalised positions, nq comma-separated numbers (needs --qvel).
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            requires = "qvel"
        )]
        qpos: Vec<f64>,
        /// Generalised velocities, nv comma-separated numbers (needs --qpos).
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            requires = "qpos"
        )]
        qvel: Vec<f64>,
    },
    /// Apply a batch of actions, one step each, in order.
    Step {
        /// Environment id.
        id: String,
        /// JSON file holding an array of action arrays (`-` reads stdin).
        #[arg(long)]
        actions: String,
        /// Add qpos/qvel to every transition.
        #[arg(long)]
        raw: bool,
        /// Return only the last transition.
        #[arg(long)]
        last_only: bool,
    },
    /// Show the current observation and raw state without stepping.
    State {
        /// Environment id.
        id: String,
    },
    /// List live environments.
    List,
    /// Delete an environment and stop its worker.
    Delete {
        /// Environment id.
        id: String,
    },
    /// List the built-in arenas.
    Arenas,
}

#[derive(Debug, Args)]
struct CreateArgs {
    #[command(flatten)]
    arena: ArenaChoice,
    /// Actuator gear: 150 (Ant-v5) or 30.
    #[arg(long, default_value_t = 150)]
    gear: u32,
    /// Seed of the reset noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Maze cell size in metres (with --map; default 4.0 on the server).
    #[arg(long, requires = "map")]
    scale: Option<f64>,
    /// Maze wall height in metres (with --map; default 1.0 on the server).
    #[arg(long, requires = "map")]
    wall_height: Option<f64>,
    /// Append contact forces to s^l.
    #[arg(long)]
    contact_forces: bool,
    /// Gymnasium Ant-v5's semantics: falls end the episode instead of being recovered, Ant-v5's
    /// health test, and its reward on every transition (add --contact-forces for its 105-value
    /// observation).
    #[arg(long)]
    gymnasium: bool,
}

#[derive(Debug, Args)]
#[group(required = true, multiple = false)]
struct ArenaChoice {
    /// A built-in arena (see `hrl env arenas`).
    #[arg(long)]
    arena: Option<String>,
    /// A maze map file: one row per line, characters 1 0 r g c.
    #[arg(long)]
    map: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the tokio runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let as_json = cli.json;
    match runtime.block_on(run(cli)) {
        Ok(code) => code,
        Err(e) if as_json => {
            // One JSON document on stderr, so that scripts read errors the way they read output.
            let code = e
                .chain()
                .find_map(|c| c.downcast_ref::<hrl_client::ClientError>())
                .and_then(hrl_client::ClientError::code)
                .map(hrl_client::code_name);
            eprintln!(
                "{}",
                serde_json::json!({ "error": { "code": code, "message": format!("{e:#}") } })
            );
            ExitCode::FAILURE
        }
        Err(e) => {
            // ClientError already reads "CODE: message"; context chains add what we were doing.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Prints one JSON document (compact: step outputs can be large).
fn print_json(v: &Value) {
    outln!("{v}");
}

async fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let client = Client::connect_with(&cli.server, &cli.connect_options()?).await?;
    match cli.command {
        Command::Health { service } => {
            let status = client.health(&service).await?;
            let name = status.as_str_name();
            if cli.json {
                print_json(&serde_json::json!({ "service": service, "status": name }));
            } else {
                outln!("{name}");
            }
            Ok(if status == ServingStatus::Serving {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Command::Env(cmd) => {
            env_command(&client, cmd, cli.json).await?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Behaviours(cmd) => behaviours_command(&client, cmd, cli.json).await,
        Command::Op(cmd) => op_command(&client, cmd, cli.json).await,
        Command::Agent(cmd) => agent_cmd::agent_command(&client, cmd, cli.json).await,
        Command::Batch(cmd) => batch_cmd::batch_command(&client, cmd, cli.json).await,
        Command::Experiment(cmd) => batch_cmd::experiment_command(&client, cmd, cli.json).await,
    }
}

/// Reads `--spec FILE|-`; the server validates the contents.
fn read_spec(source: &str) -> anyhow::Result<String> {
    if source == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .context("--spec -: cannot read stdin")?;
        Ok(s)
    } else {
        std::fs::read_to_string(source).with_context(|| format!("--spec {source}: cannot read"))
    }
}

/// Follows an operation to its end with a progress bar on stderr, prints the final operation
/// (`--json`: as JSON on stdout), and turns anything but SUCCEEDED into a failure exit.
async fn watch_to_end(client: &Client, id: &str, as_json: bool) -> anyhow::Result<ExitCode> {
    let mut bar = progress::OperationBar::new();
    let op = client
        .wait_operation(id, |op| bar.update(op))
        .await
        .with_context(|| format!("watching operation {id}"))?;
    bar.finish(&op);
    if as_json {
        print_json(&json::operation(&op));
    } else {
        print_operation(&op);
    }
    if op.state == proto::OperationState::Succeeded as i32 {
        Ok(ExitCode::SUCCESS)
    } else {
        let why = op
            .error
            .as_ref()
            .map(|e| format!(": {}", e.message))
            .unwrap_or_default();
        eprintln!("error: operation {id} {}{why}", operation_state_name(&op));
        Ok(ExitCode::FAILURE)
    }
}

async fn behaviours_command(
    client: &Client,
    cmd: BehavioursCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        BehavioursCommand::Train { spec, watch } => {
            let text = read_spec(&spec)?;
            let op = client
                .train_library(&text)
                .await
                .with_context(|| format!("--spec {spec}"))?;
            if watch {
                if !as_json {
                    eprintln!("operation {}", op.id);
                }
                return watch_to_end(client, &op.id, as_json).await;
            }
            if as_json {
                print_json(&json::operation(&op));
            } else {
                outln!("{}", op.id);
            }
        }
        BehavioursCommand::List => {
            let libs = client.list_libraries().await?;
            if as_json {
                let list: Vec<Value> = libs.iter().map(json::library).collect();
                print_json(&serde_json::json!({ "libraries": list }));
            } else if libs.is_empty() {
                outln!("no libraries");
            } else {
                let mut t = Table::new(
                    &[
                        "ID",
                        "NAME",
                        "GEAR",
                        "BEHAVIOURS",
                        "STEPS",
                        "STATE",
                        "CREATED",
                    ],
                    &[
                        Align::Left,
                        Align::Left,
                        Align::Right,
                        Align::Left,
                        Align::Right,
                        Align::Left,
                        Align::Left,
                    ],
                );
                for l in &libs {
                    let names: Vec<&str> = l.behaviours.iter().map(|b| b.name.as_str()).collect();
                    let steps: u64 = l.behaviours.iter().map(|b| b.env_steps).sum();
                    t.row(vec![
                        l.id.clone(),
                        l.name.clone(),
                        l.gear.to_string(),
                        names.join(" "),
                        steps.to_string(),
                        json::library_state(l.state).to_owned(),
                        created(l.create_time.as_ref()),
                    ]);
                }
                out!("{}", t.render());
            }
        }
        BehavioursCommand::Show { id, curves } => {
            let lib = client.get_library(&id, curves).await?;
            if as_json {
                print_json(&json::library(&lib));
            } else {
                print_library(&lib);
            }
        }
        BehavioursCommand::Evaluate {
            id,
            rollouts,
            steps,
            seed,
        } => {
            let eval = client.evaluate_library(&id, rollouts, steps, seed).await?;
            if as_json {
                print_json(&json::evaluation(&eval));
            } else {
                print_evaluation(&eval);
            }
        }
        BehavioursCommand::Delete { id } => {
            client.delete_library(&id).await?;
            if as_json {
                print_json(&serde_json::json!({ "deleted": id }));
            } else {
                outln!("deleted {id}");
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

async fn op_command(client: &Client, cmd: OpCommand, as_json: bool) -> anyhow::Result<ExitCode> {
    match cmd {
        OpCommand::List => {
            let ops = client.list_operations().await?;
            if as_json {
                let list: Vec<Value> = ops.iter().map(json::operation).collect();
                print_json(&serde_json::json!({ "operations": list }));
            } else if ops.is_empty() {
                outln!("no operations");
            } else {
                let mut t = Table::new(
                    &["ID", "KIND", "STATE", "STEPS", "CREATED", "RESULT"],
                    &[
                        Align::Left,
                        Align::Left,
                        Align::Left,
                        Align::Right,
                        Align::Left,
                    ],
                );
                for o in &ops {
                    let (done, total) = o
                        .progress
                        .as_ref()
                        .map_or((0, 0), |p| (p.env_steps, p.total_steps));
                    t.row(vec![
                        o.id.clone(),
                        o.kind.clone(),
                        operation_state_name(o).to_owned(),
                        format!("{done}/{total}"),
                        created(o.create_time.as_ref()),
                        o.result.clone(),
                    ]);
                }
                out!("{}", t.render());
            }
            Ok(ExitCode::SUCCESS)
        }
        OpCommand::Get { id } => {
            let op = client.get_operation(&id).await?;
            if as_json {
                print_json(&json::operation(&op));
            } else {
                print_operation(&op);
            }
            Ok(ExitCode::SUCCESS)
        }
        OpCommand::Watch { id } => watch_to_end(client, &id, as_json).await,
        OpCommand::Delete { id } => {
            client.delete_operation(&id).await?;
            if as_json {
                print_json(&serde_json::json!({ "id": id, "deleted": true }));
            } else {
                outln!("{id} deleted");
            }
            Ok(ExitCode::SUCCESS)
        }
        OpCommand::Cancel { id, no_wait } => {
            let mut op = client.cancel_operation(&id).await?;
            if !no_wait && !op.done {
                op = client.wait_operation(&id, |_| {}).await?;
            }
            if as_json {
                print_json(&json::operation(&op));
            } else {
                outln!("{} {}", op.id, operation_state_name(&op));
            }
            let cancelled = op.state == proto::OperationState::Cancelled as i32;
            if no_wait || cancelled {
                Ok(ExitCode::SUCCESS)
            } else {
                eprintln!(
                    "error: operation {id} finished as {} before the cancel took effect",
                    operation_state_name(&op)
                );
                Ok(ExitCode::FAILURE)
            }
        }
    }
}

/// A creation time for tables (`2026-01-31 12:00:00`).
fn created(t: Option<&prost_types::Timestamp>) -> String {
    t.map_or_else(String::new, |t| {
        json::rfc3339(t)
            .get(..19)
            .unwrap_or_default()
            .replace('T', " ")
    })
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
}

fn print_operation(op: &proto::Operation) {
    outln!("id        {}", op.id);
    outln!("kind      {}", op.kind);
    outln!("state     {}", operation_state_name(op));
    outln!("created   {}", created(op.create_time.as_ref()));
    outln!("updated   {}", created(op.update_time.as_ref()));
    if !op.library_id.is_empty() {
        outln!("library   {}", op.library_id);
    }
    if let Some(e) = &op.error {
        outln!("error     {} (code {})", e.message, e.code);
    }
    if op.resume_count > 0 {
        outln!("resumed   {} time(s) after a restart", op.resume_count);
    }
    if let Some(p) = &op.progress {
        outln!(
            "steps     {}/{} ({:.1}%)",
            p.env_steps,
            p.total_steps,
            100.0 * p.fraction
        );
        if p.behaviours.is_empty() && !p.counters.is_empty() {
            // Operations other than library training (train_dynamics, explore).
            outln!("progress  {}", progress::summary(p));
            if !op.result_json.is_empty() {
                outln!("result    {}", op.result_json);
            }
            for n in &op.notes {
                outln!("note      {}", escape_controls(n));
            }
            return;
        }
        if !op.done {
            outln!(
                "rate      {:.0} steps/s, {:.0} updates/s, ETA {}",
                p.env_steps_per_sec,
                p.updates_per_sec,
                progress::fmt_eta(p.eta_seconds)
            );
        }
        let mut t = Table::new(
            &[
                "#",
                "BEHAVIOUR",
                "STATE",
                "STEPS",
                "EPISODES",
                "RETURN",
                "MEAN10",
                "CRITIC",
                "ACTOR",
                "CHECKPOINT",
            ],
            &[
                Align::Right,
                Align::Left,
                Align::Left,
                Align::Right,
                Align::Right,
                Align::Right,
                Align::Right,
                Align::Right,
                Align::Right,
                Align::Right,
            ],
        );
        for b in &p.behaviours {
            let state = proto::BehaviourTrainingState::try_from(b.state)
                .unwrap_or(proto::BehaviourTrainingState::Unspecified)
                .as_str_name();
            t.row(vec![
                b.index.to_string(),
                b.name.clone(),
                state
                    .strip_prefix("BEHAVIOUR_TRAINING_STATE_")
                    .unwrap_or(state)
                    .to_owned(),
                format!("{}/{}", b.env_steps, b.total_steps),
                b.episodes.to_string(),
                opt(b.last_episode_return),
                opt(b.mean_return_10),
                opt(b.critic_loss),
                opt(b.actor_loss),
                b.checkpoint_step.to_string(),
            ]);
        }
        out!("{}", t.render());
    }
    for n in &op.notes {
        outln!("note      {}", escape_controls(n));
    }
}

fn print_library(lib: &proto::Library) {
    outln!("id          {}", lib.id);
    outln!("name        {}", escape_controls(&lib.name));
    outln!("gear        {}", lib.gear);
    outln!("state       {}", json::library_state(lib.state));
    if !lib.state_reason.is_empty() {
        outln!("reason      {}", escape_controls(&lib.state_reason));
    }
    outln!("operation   {}", lib.operation_id);
    outln!("path        {}", lib.path);
    outln!("size        {} bytes", lib.size_bytes);
    outln!("sha256      {}", lib.sha256);
    outln!("created     {}", created(lib.create_time.as_ref()));
    outln!("obs_dim     {}", lib.obs_dim);
    let mut t = Table::new(
        &[
            "BEHAVIOUR",
            "V (x y)",
            "STEPS",
            "EPISODES",
            "FALLS",
            "UPDATES",
        ],
        &[
            Align::Left,
            Align::Left,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
        ],
    );
    for b in &lib.behaviours {
        t.row(vec![
            b.name.clone(),
            format!(
                "{:+.3} {:+.3}",
                b.v.first().copied().unwrap_or(0.0),
                b.v.get(1).copied().unwrap_or(0.0)
            ),
            b.env_steps.to_string(),
            b.episodes.to_string(),
            b.falls.to_string(),
            b.updates.to_string(),
        ]);
    }
    out!("{}", t.render());
}

fn print_evaluation(e: &proto::EvaluateLibraryResponse) {
    outln!(
        "library {}: {} rollouts x {} steps per behaviour (seed {})",
        e.library_id,
        e.rollouts,
        e.steps,
        e.seed
    );
    let mut t = Table::new(
        &[
            "BEHAVIOUR",
            "PROGRESS m",
            "STD m",
            "DRIFT m",
            "HEADING deg",
            "|HEADING| deg",
            "FALLS",
            "COMMANDED m",
            "SPEED m/s",
        ],
        &[
            Align::Left,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
        ],
    );
    for b in &e.behaviours {
        t.row(vec![
            b.name.clone(),
            format!("{:.3}", b.progress_mean),
            format!("{:.3}", b.progress_std),
            format!("{:.3}", b.drift_mean),
            format!("{:.1}", b.heading_change_mean_deg),
            format!("{:.1}", b.heading_change_abs_mean_deg),
            b.falls.to_string(),
            format!("{:.2}", b.commanded_distance),
            format!("{:.3}", b.speed_mean),
        ]);
    }
    out!("{}", t.render());
}

async fn env_command(client: &Client, cmd: EnvCommand, as_json: bool) -> anyhow::Result<()> {
    match cmd {
        EnvCommand::Create(args) => {
            let arena = match (&args.arena.arena, &args.arena.map) {
                (Some(name), _) => builtin_arena(name),
                (None, Some(path)) => maze_arena(
                    read_map(path)?,
                    args.scale.unwrap_or(0.0),
                    args.wall_height.unwrap_or(0.0),
                ),
                (None, None) => bail!("give --arena NAME or --map FILE"),
            };
            let env = client
                .create_environment(proto::CreateEnvironmentRequest {
                    arena: Some(arena),
                    gear: args.gear,
                    seed: args.seed,
                    contact_forces: args.contact_forces,
                    fall_handling: if args.gymnasium {
                        proto::FallHandling::Terminate as i32
                    } else {
                        0
                    },
                    health_rule: if args.gymnasium {
                        proto::HealthRule::Gymnasium as i32
                    } else {
                        0
                    },
                    reward: if args.gymnasium {
                        proto::RewardKind::AntV5 as i32
                    } else {
                        0
                    },
                })
                .await?;
            if as_json {
                print_json(&json::environment(&env));
            } else {
                outln!("{}", env.id);
            }
        }
        EnvCommand::Reset { id, qpos, qvel } => {
            let state = client.reset_environment(&id, qpos, qvel).await?;
            print_state(&state, as_json);
        }
        EnvCommand::State { id } => {
            let state = client.get_environment_state(&id).await?;
            print_state(&state, as_json);
        }
        EnvCommand::Step {
            id,
            actions,
            raw,
            last_only,
        } => {
            let actions = read_actions(&actions)?;
            let n = actions.len() as u64;
            let resp = client
                .step_environment(step_request(&id, actions, raw, last_only))
                .await?;
            if as_json {
                print_json(&json::step_response(&resp));
            } else {
                print_step(&resp, n, raw);
            }
        }
        EnvCommand::List => {
            let envs = client.list_environments().await?;
            if as_json {
                let list: Vec<Value> = envs.iter().map(json::environment).collect();
                print_json(&serde_json::json!({ "environments": list }));
            } else if envs.is_empty() {
                outln!("no environments");
            } else {
                let mut t = Table::new(
                    &["ID", "ARENA", "GEAR", "SEED", "STEPS", "FALLS"],
                    &[
                        Align::Left,
                        Align::Left,
                        Align::Right,
                        Align::Right,
                        Align::Right,
                        Align::Right,
                    ],
                );
                for e in &envs {
                    t.row(vec![
                        e.id.clone(),
                        e.arena.clone(),
                        e.gear.to_string(),
                        e.seed.to_string(),
                        e.steps.to_string(),
                        e.falls.to_string(),
                    ]);
                }
                out!("{}", t.render());
            }
        }
        EnvCommand::Delete { id } => {
            client.delete_environment(&id).await?;
            if as_json {
                print_json(&serde_json::json!({ "deleted": id }));
            } else {
                outln!("deleted {id}");
            }
        }
        EnvCommand::Arenas => {
            let arenas = client.list_arenas().await?;
            if as_json {
                let list: Vec<Value> = arenas.iter().map(json::builtin_arena).collect();
                print_json(&serde_json::json!({ "arenas": list }));
            } else {
                let mut t = Table::new(&["NAME", "LAYOUT", "DESCRIPTION"], &[]);
                for a in &arenas {
                    let size = match &a.maze {
                        Some(m) if !m.rows.is_empty() => format!(
                            "{}x{} cells of {} m",
                            m.rows.len(),
                            m.rows.first().map_or(0, |r| r.chars().count()),
                            m.scale
                        ),
                        _ => match &a.walls {
                            Some(w) => format!("{} wall boxes", w.walls.len()),
                            None => "-".to_owned(),
                        },
                    };
                    t.row(vec![a.name.clone(), size, a.description.clone()]);
                }
                out!("{}", t.render());
            }
        }
    }
    Ok(())
}

/// Reads a maze map: one row per line; blank lines, spaces and commas are ignored so that
/// `1 1 1` and `1,1,1` read the same as `111`.
fn read_map(path: &Path) -> anyhow::Result<Vec<String>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--map {}: cannot read", path.display()))?;
    let rows: Vec<String> = text
        .lines()
        .map(|l| {
            l.chars()
                .filter(|c| !c.is_whitespace() && *c != ',')
                .collect::<String>()
        })
        .filter(|r| !r.is_empty())
        .collect();
    if rows.is_empty() {
        bail!("--map {}: the file has no rows", path.display());
    }
    Ok(rows)
}

/// Parses `--actions FILE|-`: a JSON array of arrays of numbers.
fn read_actions(source: &str) -> anyhow::Result<Vec<Vec<f64>>> {
    let text = if source == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .context("--actions -: cannot read stdin")?;
        s
    } else {
        std::fs::read_to_string(source)
            .with_context(|| format!("--actions {source}: cannot read"))?
    };
    parse_actions(&text).with_context(|| format!("--actions {source}"))
}

fn parse_actions(text: &str) -> anyhow::Result<Vec<Vec<f64>>> {
    serde_json::from_str::<Vec<Vec<f64>>>(text)
        .context("expected a JSON array of arrays of numbers, e.g. [[0,0,0,0,0,0,0,0]]")
}

fn fmt_values(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.4}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn print_state(state: &proto::EnvironmentState, as_json: bool) {
    if as_json {
        print_json(&json::environment_state(state));
        return;
    }
    outln!("id     {}", state.id);
    outln!("steps  {}", state.steps);
    outln!("falls  {}", state.falls);
    if let Some(o) = &state.observation {
        outln!("high   {}", fmt_values(&o.high));
        outln!("mid    {}", fmt_values(&o.mid));
        outln!("low    {}", fmt_values(&o.low));
    }
    if let Some(r) = &state.raw {
        outln!("qpos   {}", fmt_values(&r.qpos));
        outln!("qvel   {}", fmt_values(&r.qvel));
    }
}

fn print_step(resp: &proto::StepEnvironmentResponse, sent: u64, raw: bool) {
    let mut t = Table::new(
        &["STEP", "X", "Y", "Z", "FELL"],
        &[Align::Right, Align::Right, Align::Right, Align::Right],
    );
    // Global step number of the first transition shown (last_only shows only the last).
    let shown = resp.transitions.len() as u64;
    let first = (resp.steps + 1).saturating_sub(shown.min(sent));
    for (i, tr) in resp.transitions.iter().enumerate() {
        let (x, y, z) = tr
            .observation
            .as_ref()
            .map_or((f64::NAN, f64::NAN, f64::NAN), |o| {
                (
                    o.mid.first().copied().unwrap_or(f64::NAN),
                    o.mid.get(1).copied().unwrap_or(f64::NAN),
                    o.mid.get(2).copied().unwrap_or(f64::NAN),
                )
            });
        t.row(vec![
            (first + i as u64).to_string(),
            format!("{x:.3}"),
            format!("{y:.3}"),
            format!("{z:.3}"),
            if tr.fell { "yes".into() } else { "".into() },
        ]);
    }
    out!("{}", t.render());
    if raw && let Some(r) = resp.transitions.last().and_then(|t| t.raw.as_ref()) {
        outln!("qpos   {}", fmt_values(&r.qpos));
        outln!("qvel   {}", fmt_values(&r.qvel));
    }
    outln!("steps {}  falls {}", resp.steps, resp.falls);
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory as _;

    #[test]
    fn connection_flags() {
        let cli = Cli::try_parse_from([
            "hrl",
            "--timeout",
            "2.5",
            "--ca-file",
            "/nonexistent/ca.pem",
            "health",
        ]);
        let cli = cli.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(cli.timeout, Some(2.5));
        // The CA file is read when connecting: a missing one names the flag.
        let err = cli
            .connect_options()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("--ca-file"), "{err}");
        let cli = Cli::try_parse_from(["hrl", "--timeout", "-1", "env", "list"]);
        let err = cli.map(|c| c.connect_options().is_err());
        assert!(err.unwrap_or(true), "a negative --timeout is refused");
    }

    #[test]
    fn cli_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn parses_contract_commands() {
        let c = Cli::try_parse_from([
            "hrl", "--json", "env", "create", "--arena", "cross", "--gear", "30", "--seed", "7",
        ]);
        assert!(c.is_ok(), "{c:?}");
        let c = Cli::try_parse_from([
            "hrl", "env", "reset", "e1", "--qpos", "-0.5,1,2", "--qvel", "0,-1",
        ])
        .map(|c| c.command);
        match c {
            Ok(Command::Env(EnvCommand::Reset { qpos, qvel, .. })) => {
                assert_eq!(qpos, vec![-0.5, 1.0, 2.0]);
                assert_eq!(qvel, vec![0.0, -1.0]);
            }
            other => panic!("unexpected {other:?}"),
        }
        // --arena and --map are exclusive, one is required.
        assert!(Cli::try_parse_from(["hrl", "env", "create"]).is_err());
        assert!(
            Cli::try_parse_from(["hrl", "env", "create", "--arena", "x", "--map", "f"]).is_err()
        );
        assert!(
            Cli::try_parse_from(["hrl", "env", "step", "e", "--actions", "-", "--raw"]).is_ok()
        );
    }

    #[test]
    fn parses_behaviour_and_op_commands() {
        let c = Cli::try_parse_from(["hrl", "behaviours", "train", "--spec", "s.json", "--watch"])
            .map(|c| c.command);
        assert!(
            matches!(
                c,
                Ok(Command::Behaviours(BehavioursCommand::Train {
                    watch: true,
                    ..
                }))
            ),
            "{c:?}"
        );
        let c = Cli::try_parse_from(["hrl", "behaviours", "evaluate", "lib-1", "--rollouts", "2"])
            .map(|c| c.command);
        match c {
            Ok(Command::Behaviours(BehavioursCommand::Evaluate {
                rollouts, steps, ..
            })) => assert_eq!((rollouts, steps), (2, 100)),
            other => panic!("unexpected {other:?}"),
        }
        for args in [
            &["hrl", "behaviours", "list"][..],
            &["hrl", "behaviours", "show", "lib-1"],
            &["hrl", "behaviours", "delete", "lib-1"],
            &["hrl", "op", "list"],
            &["hrl", "op", "get", "op-1"],
            &["hrl", "op", "watch", "op-1"],
            &["hrl", "op", "cancel", "op-1", "--no-wait"],
        ] {
            assert!(Cli::try_parse_from(args).is_ok(), "{args:?}");
        }
        assert!(Cli::try_parse_from(["hrl", "behaviours", "train"]).is_err());
    }

    #[test]
    fn actions_must_be_array_of_arrays() {
        assert_eq!(
            parse_actions("[[1, 2.5], [0, -1]]").ok(),
            Some(vec![vec![1.0, 2.5], vec![0.0, -1.0]])
        );
        assert!(parse_actions("[1, 2]").is_err());
        assert!(parse_actions("{\"a\": 1}").is_err());
    }
}
