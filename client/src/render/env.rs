//! Environments: lists, states, step tables and arenas.

use hrl_client::{json, proto};
use serde_json::Value;

use super::{Listed, Render};
use crate::table::Align::{self, Left, Right};
use crate::table::Table;

impl Listed for proto::Environment {
    const KEY: &'static str = "environments";
    const COLUMNS: &'static [(&'static str, Align)] = &[
        ("ID", Left),
        ("ARENA", Left),
        ("GEAR", Right),
        ("SEED", Right),
        ("STEPS", Right),
        ("FALLS", Right),
        ("LEASE", Left),
        ("OWNER", Left),
    ];

    fn row(&self) -> Vec<String> {
        vec![
            self.id.clone(),
            self.arena.clone(),
            self.gear.to_string(),
            self.seed.to_string(),
            self.steps.to_string(),
            self.falls.to_string(),
            self.lease.clone(),
            self.owner.clone(),
        ]
    }

    fn item_json(&self) -> Value {
        json::environment(self)
    }
}

impl Listed for proto::BuiltinArena {
    const KEY: &'static str = "arenas";
    const SAYS_NONE: bool = false;
    const COLUMNS: &'static [(&'static str, Align)] =
        &[("NAME", Left), ("LAYOUT", Left), ("DESCRIPTION", Left)];

    fn row(&self) -> Vec<String> {
        let layout = match &self.maze {
            Some(m) if !m.rows.is_empty() => format!(
                "{}x{} cells of {} m",
                m.rows.len(),
                m.rows.first().map_or(0, |r| r.chars().count()),
                m.scale
            ),
            _ => match &self.walls {
                Some(w) => format!("{} wall boxes", w.walls.len()),
                None => "-".to_owned(),
            },
        };
        vec![self.name.clone(), layout, self.description.clone()]
    }

    fn item_json(&self) -> Value {
        json::builtin_arena(self)
    }
}

/// Numbers as a table cell shows them: four decimals, space-separated.
fn values(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.4}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn print_raw(r: &proto::RawState) {
    outln!("qpos   {}", values(&r.qpos));
    outln!("qvel   {}", values(&r.qvel));
}

impl Render for proto::EnvironmentState {
    fn human(&self) {
        outln!("id     {}", self.id);
        outln!("steps  {}", self.steps);
        outln!("falls  {}", self.falls);
        if let Some(o) = &self.observation {
            outln!("high   {}", values(&o.high));
            outln!("mid    {}", values(&o.mid));
            outln!("low    {}", values(&o.low));
        }
        if let Some(r) = &self.raw {
            print_raw(r);
        }
    }

    fn json(&self) -> Value {
        json::environment_state(self)
    }
}

/// What `hrl env step` shows: one row per transition with the ant's position.
pub struct Steps<'a> {
    /// The server's answer.
    pub response: &'a proto::StepEnvironmentResponse,
    /// How many actions were sent (the first row's step number depends on it).
    pub sent: u64,
    /// Whether `--raw` asked for qpos/qvel (the last transition's are shown).
    pub raw: bool,
}

impl Render for Steps<'_> {
    fn human(&self) {
        let resp = self.response;
        // Global step number of the first transition shown (last_only shows only the last).
        let shown = resp.transitions.len() as u64;
        let first = (resp.steps + 1).saturating_sub(shown.min(self.sent));
        let mut t = Table::new(&[
            ("STEP", Right),
            ("X", Right),
            ("Y", Right),
            ("Z", Right),
            ("FELL", Left),
        ]);
        for (i, tr) in resp.transitions.iter().enumerate() {
            let xyz = |k: usize| {
                tr.observation
                    .as_ref()
                    .and_then(|o| o.mid.get(k).copied())
                    .unwrap_or(f64::NAN)
            };
            t.row(vec![
                (first + i as u64).to_string(),
                format!("{:.3}", xyz(0)),
                format!("{:.3}", xyz(1)),
                format!("{:.3}", xyz(2)),
                if tr.fell { "yes" } else { "" }.to_owned(),
            ]);
        }
        t.print();
        if self.raw
            && let Some(r) = resp.transitions.last().and_then(|t| t.raw.as_ref())
        {
            print_raw(r);
        }
        outln!("steps {}  falls {}", resp.steps, resp.falls);
    }

    fn json(&self) -> Value {
        json::step_response(self.response)
    }
}
