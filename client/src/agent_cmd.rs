//! `hrl agent ...`: dynamics training, agents, exploration, graphs and navigation.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use clap::Subcommand;
use hrl_client::{Client, json, proto};
use serde_json::json;

use crate::input::{json_arg, write_output};
use crate::op_cmd::started;
use crate::render::{GraphView, Line, List, NavigationView, show};
use crate::video_cmd::{VideoArgs, save};

/// `hrl agent` verbs.
#[derive(Debug, Subcommand)]
pub enum AgentCommand {
    /// Create an agent on a library (with dynamics) and a live environment; prints its id.
    Create {
        /// Library id (lib-... or an imported name such as gear150).
        #[arg(long)]
        library: String,
        /// Environment id (env-...), e.g. from `hrl env create --arena antmaze-umaze`.
        #[arg(long)]
        env: String,
        /// Graph config overrides, JSON text or a file (spacing, bounds, anchor,
        /// max_subgoal_steps, threshold); the free arena needs bounds.
        #[arg(long)]
        graph_config: Option<String>,
    },
    /// List agents.
    List,
    /// Show one agent.
    Show {
        /// Agent id (ag-...).
        id: String,
    },
    /// Delete an agent (record and graph; not its environment or library).
    Delete {
        /// Agent id (ag-...).
        id: String,
    },
    /// Point an agent at another live environment of its arena and gear (e.g. after a server
    /// restart); its graph is kept.
    Attach {
        /// Agent id (ag-...).
        id: String,
        /// Environment id (env-...).
        #[arg(long)]
        env: String,
    },
    /// Train a library's dynamics models (one per behaviour); prints the operation id.
    TrainDynamics {
        /// Library id.
        library: String,
        /// Dynamics config overrides, JSON text or a file (hidden_sizes, epochs, ...).
        #[arg(long)]
        config: Option<String>,
        /// Follow the operation until it is done.
        #[arg(long)]
        watch: bool,
    },
    /// Explore: grow the agent's graph (a long-running operation); prints the operation id.
    Explore {
        /// Agent id (ag-...).
        id: String,
        /// Environment steps at most (0: the server's default, 20000).
        #[arg(long, default_value_t = 0)]
        budget: u64,
        /// Follow the operation until it is done (implied by --video).
        #[arg(long)]
        watch: bool,
        #[command(flatten)]
        video: VideoArgs,
    },
    /// Show the agent's graph; --svg writes its picture.
    Graph {
        /// Agent id (ag-...).
        id: String,
        /// Write the SVG picture here.
        #[arg(long)]
        svg: Option<PathBuf>,
    },
    /// Drive the agent to a goal and print a summary; --svg writes a picture of the path.
    Navigate {
        /// Agent id (ag-...).
        id: String,
        /// Goal x,y in metres.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, num_args = 1)]
        goal: Vec<f64>,
        /// Environment steps at most (0: the server's default, 2000).
        #[arg(long, default_value_t = 0)]
        max_steps: u64,
        /// Go straight with the mid level instead of planning on the graph.
        #[arg(long)]
        direct: bool,
        /// Write an SVG picture of the graph, the path and the goal here.
        #[arg(long)]
        svg: Option<PathBuf>,
        #[command(flatten)]
        video: VideoArgs,
    },
}

/// Runs one `hrl agent` verb.
pub async fn agent_command(
    client: &Client,
    cmd: AgentCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        AgentCommand::Create {
            library,
            env,
            graph_config,
        } => {
            let cfg = json_arg("--graph-config", graph_config.as_deref())?;
            let a = client.create_agent(&library, &env, &cfg).await?;
            show(&Line(a.id.clone(), json::agent(&a)), as_json);
        }
        AgentCommand::List => show(&List(&client.list_agents().await?), as_json),
        AgentCommand::Show { id } => show(&client.get_agent(&id).await?, as_json),
        AgentCommand::Delete { id } => {
            client.delete_agent(&id).await?;
            show(
                &Line(format!("deleted {id}"), json!({ "deleted": id })),
                as_json,
            );
        }
        AgentCommand::Attach { id, env } => {
            let a = client.attach_environment(&id, &env).await?;
            let text = format!("{} now drives {}", a.id, a.env_id);
            show(&Line(text, json::agent(&a)), as_json);
        }
        AgentCommand::TrainDynamics {
            library,
            config,
            watch,
        } => {
            let cfg = json_arg("--config", config.as_deref())?;
            let op = client.train_dynamics(&library, &cfg).await?;
            return started(client, &op, watch, as_json).await;
        }
        AgentCommand::Explore {
            id,
            budget,
            watch,
            video,
        } => {
            let request = proto::ExploreRequest {
                agent_id: id,
                budget,
                video: video.options()?,
            };
            let op = client.explore_with(request).await?;
            let Some(path) = &video.video else {
                return started(client, &op, watch, as_json).await;
            };
            let code = started(client, &op, true, as_json).await?;
            // A cancelled exploration has its video too; one a restart went on with has one per
            // part, and the last is the latest.
            match client.list_videos("", &op.id, "").await?.last() {
                Some(v) => save(client, v, path).await?,
                None => eprintln!("operation {} recorded no video", op.id),
            }
            return Ok(code);
        }
        AgentCommand::Graph { id, svg } => {
            let graph = client.get_graph(&id).await?;
            if let Some(path) = &svg {
                write_output("--svg", path, &graph.svg)?;
            }
            let svg = svg.as_deref();
            show(&GraphView { graph: &graph, svg }, as_json);
        }
        AgentCommand::Navigate {
            id,
            goal,
            max_steps,
            direct,
            svg,
            video,
        } => {
            let [goal_x, goal_y] = goal[..] else {
                bail!(
                    "--goal must be X,Y (two numbers), got {} value(s)",
                    goal.len()
                );
            };
            let request = proto::NavigateRequest {
                agent_id: id,
                goal_x,
                goal_y,
                max_steps,
                direct,
                video: video.options()?,
            };
            let navigation = client.navigate(request, |_| {}).await?;
            if let Some(path) = &svg {
                write_output("--svg", path, &navigation.result.svg)?;
            }
            if let (Some(path), Some(v)) = (&video.video, &navigation.result.video) {
                save(client, v, path).await?;
            }
            let svg = svg.as_deref();
            show(
                &NavigationView {
                    navigation: &navigation,
                    svg,
                },
                as_json,
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
