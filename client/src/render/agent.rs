//! Agents, their graphs and navigations.

use std::collections::BTreeMap;
use std::path::Path;

use hrl_client::{Navigation, json, proto};
use serde_json::Value;

use super::{Listed, Render, table_time};
use crate::table::Align::{self, Left, Right};

impl Listed for proto::Video {
    const KEY: &'static str = "videos";
    const COLUMNS: &'static [(&'static str, Align)] = &[
        ("ID", Left),
        ("AGENT", Left),
        ("SOURCE", Left),
        ("CAMERA", Left),
        ("SIZE", Left),
        ("FRAMES", Right),
        ("SECONDS", Right),
        ("MB", Right),
        ("CREATED", Left),
    ];

    fn row(&self) -> Vec<String> {
        let source = if !self.batch_id.is_empty() {
            format!("{} {} #{}", self.source, self.batch_id, self.run_index)
        } else if !self.operation_id.is_empty() {
            format!("{} {}", self.source, self.operation_id)
        } else {
            self.source.clone()
        };
        vec![
            self.id.clone(),
            self.agent_id.clone(),
            source,
            self.camera.clone(),
            format!("{}x{}", self.width, self.height),
            self.frames.to_string(),
            format!("{:.1}", self.duration_seconds),
            format!("{:.1}", self.size_bytes as f64 / 1e6),
            table_time(self.create_time.as_ref()),
        ]
    }

    fn item_json(&self) -> Value {
        json::video(self)
    }
}

impl Listed for proto::Agent {
    const KEY: &'static str = "agents";
    const COLUMNS: &'static [(&'static str, Align)] = &[
        ("ID", Left),
        ("LIBRARY", Left),
        ("ENV", Left),
        ("ARENA", Left),
        ("VISITED", Right),
        ("STEPS", Right),
        ("OWNER", Left),
        ("CREATED", Left),
    ];

    fn row(&self) -> Vec<String> {
        let c = self.counts.unwrap_or_default();
        vec![
            self.id.clone(),
            self.library_id.clone(),
            if self.env_live {
                self.env_id.clone()
            } else {
                format!("{} (gone)", self.env_id)
            },
            self.arena.clone(),
            format!("{}/{}", c.visited, c.nodes),
            (self.explore_steps + self.navigate_steps).to_string(),
            self.owner.clone(),
            table_time(self.create_time.as_ref()),
        ]
    }

    fn item_json(&self) -> Value {
        json::agent(self)
    }
}

impl Render for proto::Agent {
    fn human(&self) {
        let c = self.counts.unwrap_or_default();
        outln!("id        {}", self.id);
        outln!("library   {}", self.library_id);
        outln!(
            "env       {} ({}, gear {}){}",
            self.env_id,
            self.arena,
            self.gear,
            if self.env_live { "" } else { " — gone" }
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
            self.explore_steps,
            self.navigate_steps,
            self.falls
        );
        outln!("position  ({:.2}, {:.2})", self.x, self.y);
        if !self.busy_with.is_empty() {
            outln!("busy      {}", self.busy_with);
        }
        outln!("created   {}", table_time(self.create_time.as_ref()));
    }

    fn json(&self) -> Value {
        json::agent(self)
    }
}

/// Tells people where `--svg` wrote the picture.
fn print_wrote(svg: Option<&Path>) {
    if let Some(path) = svg {
        outln!("wrote {}", path.display());
    }
}

/// What `hrl agent graph` shows: the grid and its counts (the SVG goes to `--svg`).
pub struct GraphView<'a> {
    /// The agent's graph.
    pub graph: &'a proto::Graph,
    /// Where its picture was written.
    pub svg: Option<&'a Path>,
}

impl Render for GraphView<'_> {
    fn human(&self) {
        let g = self.graph;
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
        print_wrote(self.svg);
    }

    fn json(&self) -> Value {
        json::graph(self.graph)
    }
}

/// What `hrl agent navigate` shows: a summary for people, every step for scripts.
pub struct NavigationView<'a> {
    /// The finished navigation.
    pub navigation: &'a Navigation,
    /// Where its picture was written.
    pub svg: Option<&'a Path>,
}

impl Render for NavigationView<'_> {
    fn human(&self) {
        let r = &self.navigation.result;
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
        let mut used: BTreeMap<&str, u64> = BTreeMap::new();
        for s in &self.navigation.steps {
            *used.entry(s.behaviour_name.as_str()).or_default() += 1;
        }
        if !used.is_empty() {
            let used: Vec<String> = used.iter().map(|(k, v)| format!("{k} {v}")).collect();
            outln!("behaviours: {}", used.join(", "));
        }
        print_wrote(self.svg);
    }

    fn json(&self) -> Value {
        json::navigation(self.navigation)
    }
}
