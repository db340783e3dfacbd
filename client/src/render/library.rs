//! Behaviour libraries and their evaluations.

use hrl_client::{json, proto};
use serde_json::Value;

use super::{Listed, Render, table_time};
use crate::table::Align::{self, Left, Right};
use crate::table::{Table, escape_controls};

/// Its owner, and whether other users may use it ("everybody" for a library without owner).
fn owner(l: &proto::Library) -> String {
    match (l.owner.as_str(), l.shared) {
        ("", _) => "everybody".to_owned(),
        (o, true) => format!("{o} (shared)"),
        (o, false) => o.to_owned(),
    }
}

impl Listed for proto::Library {
    const KEY: &'static str = "libraries";
    const COLUMNS: &'static [(&'static str, Align)] = &[
        ("ID", Left),
        ("NAME", Left),
        ("GEAR", Right),
        ("BEHAVIOURS", Left),
        ("STEPS", Right),
        ("STATE", Left),
        ("OWNER", Left),
        ("CREATED", Left),
    ];

    fn row(&self) -> Vec<String> {
        let names: Vec<&str> = self.behaviours.iter().map(|b| b.name.as_str()).collect();
        let steps: u64 = self.behaviours.iter().map(|b| b.env_steps).sum();
        vec![
            self.id.clone(),
            self.name.clone(),
            self.gear.to_string(),
            names.join(" "),
            steps.to_string(),
            json::library_state(self.state).to_owned(),
            owner(self),
            table_time(self.create_time.as_ref()),
        ]
    }

    fn item_json(&self) -> Value {
        json::library(self)
    }
}

impl Render for proto::Library {
    fn human(&self) {
        outln!("id          {}", self.id);
        outln!("name        {}", escape_controls(&self.name));
        outln!("gear        {}", self.gear);
        outln!("state       {}", json::library_state(self.state));
        if !self.state_reason.is_empty() {
            outln!("reason      {}", escape_controls(&self.state_reason));
        }
        outln!("owner       {}", owner(self));
        outln!("operation   {}", self.operation_id);
        outln!("path        {}", self.path);
        outln!("size        {} bytes", self.size_bytes);
        outln!("sha256      {}", self.sha256);
        outln!("created     {}", table_time(self.create_time.as_ref()));
        outln!("obs_dim     {}", self.obs_dim);
        let columns = [
            ("BEHAVIOUR", Left),
            ("V (x y)", Left),
            ("STEPS", Right),
            ("EPISODES", Right),
            ("FALLS", Right),
            ("UPDATES", Right),
        ];
        Table::of(&columns, &self.behaviours, |b| {
            let v = |i: usize| b.v.get(i).copied().unwrap_or(0.0);
            vec![
                b.name.clone(),
                format!("{:+.3} {:+.3}", v(0), v(1)),
                b.env_steps.to_string(),
                b.episodes.to_string(),
                b.falls.to_string(),
                b.updates.to_string(),
            ]
        })
        .print();
    }

    fn json(&self) -> Value {
        json::library(self)
    }
}

impl Render for proto::EvaluateLibraryResponse {
    fn human(&self) {
        outln!(
            "library {}: {} rollouts x {} steps per behaviour (seed {})",
            self.library_id,
            self.rollouts,
            self.steps,
            self.seed
        );
        let columns = [
            ("BEHAVIOUR", Left),
            ("PROGRESS m", Right),
            ("STD m", Right),
            ("DRIFT m", Right),
            ("HEADING deg", Right),
            ("|HEADING| deg", Right),
            ("FALLS", Right),
            ("COMMANDED m", Right),
            ("SPEED m/s", Right),
        ];
        Table::of(&columns, &self.behaviours, |b| {
            vec![
                b.name.clone(),
                format!("{:.3}", b.progress_mean),
                format!("{:.3}", b.progress_std),
                format!("{:.3}", b.drift_mean),
                format!("{:.1}", b.heading_change_mean_deg),
                format!("{:.1}", b.heading_change_abs_mean_deg),
                b.falls.to_string(),
                format!("{:.2}", b.commanded_distance),
                format!("{:.3}", b.speed_mean),
            ]
        })
        .print();
    }

    fn json(&self) -> Value {
        json::evaluation(self)
    }
}
