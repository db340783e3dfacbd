//! `hrl agent ...`: dynamics training, agents, exploration, graphs and navigation.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::Subcommand;
use hrl_client::{Client, proto};
use serde_json::{Value, json};

use crate::table::{Align, Table};
use crate::{created, print_json, watch_to_end};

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
        /// Follow the operation until it is done.
        #[arg(long)]
        watch: bool,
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
    },
}

/// JSON text given inline, or the contents of the file it names ("" when absent).
fn json_arg(flag: &str, v: Option<&str>) -> anyhow::Result<String> {
    match v {
        None => Ok(String::new()),
        Some(t) if t.trim_start().starts_with('{') => Ok(t.to_owned()),
        Some(path) => {
            std::fs::read_to_string(path).with_context(|| format!("{flag} {path}: cannot read"))
        }
    }
}

fn write_svg(path: &Path, svg: &str) -> anyhow::Result<()> {
    std::fs::write(path, svg).with_context(|| format!("--svg {}: cannot write", path.display()))
}

fn counts_json(c: Option<&proto::GraphCounts>) -> Value {
    let c = c.copied().unwrap_or_default();
    json!({
        "nodes": c.nodes, "visited": c.visited, "edges": c.edges,
        "feasible": c.feasible, "blocked": c.blocked, "unknown": c.unknown,
    })
}

/// An agent as JSON.
pub fn agent_json(a: &proto::Agent) -> Value {
    json!({
        "id": a.id,
        "library_id": a.library_id,
        "env_id": a.env_id,
        "env_live": a.env_live,
        "arena": a.arena,
        "gear": a.gear,
        "graph_config": serde_json::from_str::<Value>(&a.graph_config_json).unwrap_or(Value::Null),
        "counts": counts_json(a.counts.as_ref()),
        "explore_steps": a.explore_steps,
        "navigate_steps": a.navigate_steps,
        "falls": a.falls,
        "position": [a.x, a.y],
        "busy_with": a.busy_with,
        "create_time": hrl_client::json::timestamp(a.create_time.as_ref()),
        "update_time": hrl_client::json::timestamp(a.update_time.as_ref()),
    })
}

fn node_state(v: i32) -> &'static str {
    let n = proto::NodeState::try_from(v)
        .unwrap_or(proto::NodeState::Unspecified)
        .as_str_name();
    n.strip_prefix("NODE_STATE_").unwrap_or(n)
}

fn edge_state(v: i32) -> &'static str {
    let n = proto::EdgeState::try_from(v)
        .unwrap_or(proto::EdgeState::Unspecified)
        .as_str_name();
    n.strip_prefix("EDGE_STATE_").unwrap_or(n)
}

fn node_json(n: Option<&proto::GraphNode>) -> Value {
    n.map_or(
        Value::Null,
        |n| json!({ "ix": n.ix, "iy": n.iy, "x": n.x, "y": n.y, "state": node_state(n.state) }),
    )
}

/// A graph as JSON (without its SVG, which `--svg` writes).
pub fn graph_json(g: &proto::Graph) -> Value {
    json!({
        "agent_id": g.agent_id,
        "origin": [g.origin_x, g.origin_y],
        "spacing": [g.spacing_x, g.spacing_y],
        "shape": [g.columns, g.rows],
        "counts": counts_json(g.counts.as_ref()),
        "nodes": g.nodes.iter().map(|n| node_json(Some(n))).collect::<Vec<_>>(),
        "edges": g.edges.iter().map(|e| json!({
            "a": node_json(e.a.as_ref()), "b": node_json(e.b.as_ref()), "state": edge_state(e.state),
        })).collect::<Vec<_>>(),
        "position": [g.x, g.y],
        "position_node": node_json(g.position_node.as_ref()),
        "svg_bytes": g.svg.len(),
    })
}

fn step_json(s: &proto::NavigationStep) -> Value {
    json!({
        "step": s.step, "x": s.x, "y": s.y, "behaviour": s.behaviour,
        "behaviour_name": s.behaviour_name, "predicted": [s.predicted_dx, s.predicted_dy],
        "actual": [s.dx, s.dy], "fell": s.fell, "distance": s.distance,
    })
}

fn result_json(r: &proto::NavigationResult) -> Value {
    json!({
        "status": r.status, "reached": r.reached, "steps": r.steps, "falls": r.falls,
        "final_distance": r.final_distance, "final_position": [r.final_x, r.final_y],
        "goal": [r.goal_x, r.goal_y], "plans": r.plans, "blocked_edges": r.blocked_edges,
    })
}

fn print_agent(a: &proto::Agent) {
    let c = a.counts.unwrap_or_default();
    outln!("id        {}", a.id);
    outln!("library   {}", a.library_id);
    outln!(
        "env       {} ({}, gear {}){}",
        a.env_id,
        a.arena,
        a.gear,
        if a.env_live { "" } else { " — gone" }
    );
    outln!(
        "graph     {} of {} nodes visited, {} feasible / {} blocked edges",
        c.visited,
        c.nodes,
        c.feasible,
        c.blocked
    );
    outln!(
        "steps     {} exploring, {} navigating, {} falls",
        a.explore_steps,
        a.navigate_steps,
        a.falls
    );
    outln!("position  ({:.2}, {:.2})", a.x, a.y);
    if !a.busy_with.is_empty() {
        outln!("busy      {}", a.busy_with);
    }
    outln!("created   {}", created(a.create_time.as_ref()));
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
            if as_json {
                print_json(&agent_json(&a));
            } else {
                outln!("{}", a.id);
            }
        }
        AgentCommand::List => {
            let agents = client.list_agents().await?;
            if as_json {
                let list: Vec<Value> = agents.iter().map(agent_json).collect();
                print_json(&json!({ "agents": list }));
            } else if agents.is_empty() {
                outln!("no agents");
            } else {
                let mut t = Table::new(
                    &[
                        "ID", "LIBRARY", "ENV", "ARENA", "VISITED", "STEPS", "CREATED",
                    ],
                    &[
                        Align::Left,
                        Align::Left,
                        Align::Left,
                        Align::Left,
                        Align::Right,
                        Align::Right,
                        Align::Left,
                    ],
                );
                for a in &agents {
                    let c = a.counts.unwrap_or_default();
                    t.row(vec![
                        a.id.clone(),
                        a.library_id.clone(),
                        if a.env_live {
                            a.env_id.clone()
                        } else {
                            format!("{} (gone)", a.env_id)
                        },
                        a.arena.clone(),
                        format!("{}/{}", c.visited, c.nodes),
                        (a.explore_steps + a.navigate_steps).to_string(),
                        created(a.create_time.as_ref()),
                    ]);
                }
                out!("{}", t.render());
            }
        }
        AgentCommand::Show { id } => {
            let a = client.get_agent(&id).await?;
            if as_json {
                print_json(&agent_json(&a));
            } else {
                print_agent(&a);
            }
        }
        AgentCommand::Delete { id } => {
            client.delete_agent(&id).await?;
            if as_json {
                print_json(&json!({ "deleted": id }));
            } else {
                outln!("deleted {id}");
            }
        }
        AgentCommand::Attach { id, env } => {
            let a = client.attach_environment(&id, &env).await?;
            if as_json {
                print_json(&agent_json(&a));
            } else {
                outln!("{} now drives {}", a.id, a.env_id);
            }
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
        AgentCommand::Explore { id, budget, watch } => {
            let op = client.explore(&id, budget).await?;
            return started(client, &op, watch, as_json).await;
        }
        AgentCommand::Graph { id, svg } => {
            let g = client.get_graph(&id).await?;
            if let Some(path) = &svg {
                write_svg(path, &g.svg)?;
            }
            if as_json {
                print_json(&graph_json(&g));
            } else {
                let c = g.counts.unwrap_or_default();
                outln!(
                    "graph of {}: {} x {} nodes from ({}, {}) spacing ({}, {})",
                    g.agent_id,
                    g.columns,
                    g.rows,
                    g.origin_x,
                    g.origin_y,
                    g.spacing_x,
                    g.spacing_y
                );
                outln!(
                    "{} visited, {} feasible and {} blocked edges, ant at ({:.2}, {:.2})",
                    c.visited,
                    c.feasible,
                    c.blocked,
                    g.x,
                    g.y
                );
                if let Some(path) = &svg {
                    outln!("wrote {}", path.display());
                }
            }
        }
        AgentCommand::Navigate {
            id,
            goal,
            max_steps,
            direct,
            svg,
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
            };
            let nav = client.navigate(request, |_| {}).await?;
            if let Some(path) = &svg {
                write_svg(path, &nav.result.svg)?;
            }
            let r = &nav.result;
            if as_json {
                let steps: Vec<Value> = nav.steps.iter().map(step_json).collect();
                print_json(&json!({ "steps": steps, "result": result_json(r) }));
            } else {
                let mut counts: std::collections::BTreeMap<&str, u64> = Default::default();
                for s in &nav.steps {
                    *counts.entry(s.behaviour_name.as_str()).or_default() += 1;
                }
                outln!(
                    "{}: {} steps, final distance {:.2} m to ({}, {}), at ({:.2}, {:.2}), {} falls",
                    r.status,
                    r.steps,
                    r.final_distance,
                    r.goal_x,
                    r.goal_y,
                    r.final_x,
                    r.final_y,
                    r.falls
                );
                if r.plans > 0 {
                    outln!(
                        "{} plan(s), {} edge(s) found blocked",
                        r.plans,
                        r.blocked_edges
                    );
                }
                let used: Vec<String> = counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
                if !used.is_empty() {
                    outln!("behaviours: {}", used.join(", "));
                }
                if let Some(path) = &svg {
                    outln!("wrote {}", path.display());
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Prints a started operation, or follows it with `--watch`.
async fn started(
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
    if as_json {
        print_json(&hrl_client::json::operation(op));
    } else {
        outln!("{}", op.id);
    }
    Ok(ExitCode::SUCCESS)
}
