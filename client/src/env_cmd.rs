//! `hrl env ...`: remote Ant environments.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Args, Subcommand};
use hrl_client::{Client, builtin_arena, json, maze_arena, proto, step_request};
use serde_json::json;

use crate::input::{read_input, write_bytes};
use crate::render::{Line, List, Steps, show};

/// `hrl env` verbs.
#[derive(Debug, Subcommand)]
pub enum EnvCommand {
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
    /// Render the current state as a PNG file (MuJoCo's renderer on the server).
    Render {
        /// Environment id.
        id: String,
        /// Camera: gymnasium (Ant-v5's render()), track (follows the torso), top (the whole
        /// arena from above) or one the model names.
        #[arg(long, default_value = "gymnasium")]
        camera: String,
        /// Width in pixels.
        #[arg(long, default_value_t = 480)]
        width: u32,
        /// Height in pixels.
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Where to write the PNG.
        #[arg(long)]
        out: PathBuf,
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

/// `hrl env create`.
#[derive(Debug, Args)]
pub struct CreateArgs {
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

/// Runs one `hrl env` verb.
pub async fn env_command(
    client: &Client,
    cmd: EnvCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        EnvCommand::Create(args) => {
            let env = client.create_environment(create_request(&args)?).await?;
            show(&Line(env.id.clone(), json::environment(&env)), as_json);
        }
        EnvCommand::Reset { id, qpos, qvel } => {
            show(&client.reset_environment(&id, qpos, qvel).await?, as_json);
        }
        EnvCommand::State { id } => show(&client.get_environment_state(&id).await?, as_json),
        EnvCommand::Step {
            id,
            actions,
            raw,
            last_only,
        } => {
            let actions = read_actions(&actions)?;
            let sent = actions.len() as u64;
            let response = client
                .step_environment(step_request(&id, actions, raw, last_only))
                .await?;
            let steps = Steps {
                response: &response,
                sent,
                raw,
            };
            show(&steps, as_json);
        }
        EnvCommand::Render {
            id,
            camera,
            width,
            height,
            out,
        } => {
            let frame = client
                .render_environment(proto::RenderEnvironmentRequest {
                    id: id.clone(),
                    camera,
                    width,
                    height,
                    format: proto::FrameFormat::Png as i32,
                    depth: false,
                    goal: Vec::new(),
                })
                .await?;
            write_bytes("--out", &out, &frame.data)?;
            show(
                &Line(
                    format!(
                        "{} ({}x{}, camera {}, step {})",
                        out.display(),
                        frame.width,
                        frame.height,
                        frame.camera,
                        frame.episode_steps
                    ),
                    json!({ "env": id, "out": out, "width": frame.width, "height": frame.height,
                            "camera": frame.camera, "episode_steps": frame.episode_steps }),
                ),
                as_json,
            );
        }
        EnvCommand::List => show(&List(&client.list_environments().await?), as_json),
        EnvCommand::Delete { id } => {
            client.delete_environment(&id).await?;
            show(
                &Line(format!("deleted {id}"), json!({ "deleted": id })),
                as_json,
            );
        }
        EnvCommand::Arenas => show(&List(&client.list_arenas().await?), as_json),
    }
    Ok(ExitCode::SUCCESS)
}

/// The CreateEnvironment request `hrl env create`'s flags ask for.
fn create_request(args: &CreateArgs) -> anyhow::Result<proto::CreateEnvironmentRequest> {
    let arena = match (&args.arena.arena, &args.arena.map) {
        (Some(name), _) => builtin_arena(name),
        (None, Some(path)) => maze_arena(
            read_map(path)?,
            args.scale.unwrap_or(0.0),
            args.wall_height.unwrap_or(0.0),
        ),
        (None, None) => bail!("give --arena NAME or --map FILE"),
    };
    // 0 (unspecified) leaves each to the server's default.
    let gymnasium = |v: i32| if args.gymnasium { v } else { 0 };
    Ok(proto::CreateEnvironmentRequest {
        arena: Some(arena),
        gear: args.gear,
        seed: args.seed,
        contact_forces: args.contact_forces,
        fall_handling: gymnasium(proto::FallHandling::Terminate as i32),
        health_rule: gymnasium(proto::HealthRule::Gymnasium as i32),
        reward: gymnasium(proto::RewardKind::AntV5 as i32),
        ..Default::default()
    })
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
    let text = read_input("--actions", source)?;
    parse_actions(&text).with_context(|| format!("--actions {source}"))
}

fn parse_actions(text: &str) -> anyhow::Result<Vec<Vec<f64>>> {
    serde_json::from_str::<Vec<Vec<f64>>>(text)
        .context("expected a JSON array of arrays of numbers, e.g. [[0,0,0,0,0,0,0,0]]")
}

#[cfg(test)]
mod tests {
    use super::*;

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
