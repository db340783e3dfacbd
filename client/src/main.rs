//! `hrl`: the command-line client of hrl-server.
//!
//! Human-readable output by default; with `--json` every command prints exactly one JSON
//! document on stdout. Errors go to stderr as `error: CODE: message` with exit code 1.

// Printing is this binary's job.
#![allow(clippy::print_stdout)]

mod table;

use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Args, Parser, Subcommand};
use hrl_client::{Client, ServingStatus, builtin_arena, json, maze_arena, proto, step_request};
use serde_json::Value;
use table::{Align, Table};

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
    #[command(subcommand)]
    command: Command,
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
    match runtime.block_on(run(cli)) {
        Ok(code) => code,
        Err(e) => {
            // ClientError already reads "CODE: message"; context chains add what we were doing.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Prints one JSON document (compact: step outputs can be large).
fn print_json(v: &Value) {
    println!("{v}");
}

async fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let client = Client::connect(&cli.server).await?;
    match cli.command {
        Command::Health { service } => {
            let status = client.health(&service).await?;
            let name = status.as_str_name();
            if cli.json {
                print_json(&serde_json::json!({ "service": service, "status": name }));
            } else {
                println!("{name}");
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
    }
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
                })
                .await?;
            if as_json {
                print_json(&json::environment(&env));
            } else {
                println!("{}", env.id);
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
                println!("no environments");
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
                print!("{}", t.render());
            }
        }
        EnvCommand::Delete { id } => {
            client.delete_environment(&id).await?;
            if as_json {
                print_json(&serde_json::json!({ "deleted": id }));
            } else {
                println!("deleted {id}");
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
                print!("{}", t.render());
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
    println!("id     {}", state.id);
    println!("steps  {}", state.steps);
    println!("falls  {}", state.falls);
    if let Some(o) = &state.observation {
        println!("high   {}", fmt_values(&o.high));
        println!("mid    {}", fmt_values(&o.mid));
        println!("low    {}", fmt_values(&o.low));
    }
    if let Some(r) = &state.raw {
        println!("qpos   {}", fmt_values(&r.qpos));
        println!("qvel   {}", fmt_values(&r.qvel));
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
    print!("{}", t.render());
    if raw && let Some(r) = resp.transitions.last().and_then(|t| t.raw.as_ref()) {
        println!("qpos   {}", fmt_values(&r.qpos));
        println!("qvel   {}", fmt_values(&r.qvel));
    }
    println!("steps {}  falls {}", resp.steps, resp.falls);
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory as _;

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
    fn actions_must_be_array_of_arrays() {
        assert_eq!(
            parse_actions("[[1, 2.5], [0, -1]]").ok(),
            Some(vec![vec![1.0, 2.5], vec![0.0, -1.0]])
        );
        assert!(parse_actions("[1, 2]").is_err());
        assert!(parse_actions("{\"a\": 1}").is_err());
    }
}
