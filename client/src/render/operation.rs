//! Long-running operations (training jobs, dynamics, exploration).

use hrl_client::{json, operation_state_name, proto};
use serde_json::Value;

use super::{Listed, Render, or_dash, table_time};
use crate::progress;
use crate::table::Align::{self, Left, Right};
use crate::table::{Table, escape_controls};

impl Listed for proto::Operation {
    const KEY: &'static str = "operations";
    const COLUMNS: &'static [(&'static str, Align)] = &[
        ("ID", Left),
        ("KIND", Left),
        ("STATE", Left),
        ("STEPS", Right),
        ("OWNER", Left),
        ("CREATED", Left),
        ("RESULT", Left),
    ];

    fn row(&self) -> Vec<String> {
        let (done, total) = self
            .progress
            .as_ref()
            .map_or((0, 0), |p| (p.env_steps, p.total_steps));
        vec![
            self.id.clone(),
            self.kind.clone(),
            operation_state_name(self).to_owned(),
            format!("{done}/{total}"),
            self.owner.clone(),
            table_time(self.create_time.as_ref()),
            self.result.clone(),
        ]
    }

    fn item_json(&self) -> Value {
        json::operation(self)
    }
}

impl Render for proto::Operation {
    fn human(&self) {
        outln!("id        {}", self.id);
        outln!("kind      {}", self.kind);
        outln!("state     {}", operation_state_name(self));
        outln!("created   {}", table_time(self.create_time.as_ref()));
        outln!("updated   {}", table_time(self.update_time.as_ref()));
        if !self.library_id.is_empty() {
            outln!("library   {}", self.library_id);
        }
        if let Some(e) = &self.error {
            outln!("error     {} (code {})", e.message, e.code);
        }
        if self.resume_count > 0 {
            outln!("resumed   {} time(s) after a restart", self.resume_count);
        }
        if let Some(p) = &self.progress {
            print_progress(self, p);
        }
        for n in &self.notes {
            outln!("note      {}", escape_controls(n));
        }
    }

    fn json(&self) -> Value {
        json::operation(self)
    }
}

/// The progress part of `hrl op get`: counters for train_dynamics and explore, a table of
/// behaviours for library training.
fn print_progress(op: &proto::Operation, p: &proto::TrainingProgress) {
    outln!(
        "steps     {}/{} ({:.1}%)",
        p.env_steps,
        p.total_steps,
        100.0 * p.fraction
    );
    if p.behaviours.is_empty() && !p.counters.is_empty() {
        outln!("progress  {}", progress::summary(p));
        if !op.result_json.is_empty() {
            outln!("result    {}", op.result_json);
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
    let columns = [
        ("#", Right),
        ("BEHAVIOUR", Left),
        ("STATE", Left),
        ("STEPS", Right),
        ("EPISODES", Right),
        ("RETURN", Right),
        ("MEAN10", Right),
        ("CRITIC", Right),
        ("ACTOR", Right),
        ("CHECKPOINT", Right),
    ];
    Table::of(&columns, &p.behaviours, |b| {
        vec![
            b.index.to_string(),
            b.name.clone(),
            json::behaviour_state(b.state).to_owned(),
            format!("{}/{}", b.env_steps, b.total_steps),
            b.episodes.to_string(),
            or_dash(b.last_episode_return, 3),
            or_dash(b.mean_return_10, 3),
            or_dash(b.critic_loss, 3),
            or_dash(b.actor_loss, 3),
            b.checkpoint_step.to_string(),
        ]
    })
    .print();
}
