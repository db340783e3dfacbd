//! Experiment batches and their results.

use hrl_client::{batch_state_name, json, proto, run_state_name};
use serde_json::Value;

use super::{Listed, Render};
use crate::table::Align::{self, Left, Right};
use crate::table::{Table, escape_controls};

/// A batch's run counts in one line (`3/5 done: 2 succeeded, ...`).
pub fn counts_line(c: Option<&proto::RunCounts>) -> String {
    let c = c.copied().unwrap_or_default();
    format!(
        "{}/{} done: {} succeeded, {} failed, {} cancelled; {} running, {} queued",
        c.succeeded + c.failed + c.cancelled,
        c.total,
        c.succeeded,
        c.failed,
        c.cancelled,
        c.running,
        c.queued
    )
}

impl Listed for proto::Batch {
    const KEY: &'static str = "batches";
    const COLUMNS: &'static [(&'static str, Align)] = &[
        ("ID", Left),
        ("NAME", Left),
        ("STATE", Left),
        ("RUNS", Right),
        ("DONE", Right),
        ("FAILED", Right),
        ("OWNER", Left),
        ("CREATED", Left),
    ];

    fn row(&self) -> Vec<String> {
        let c = self.counts.unwrap_or_default();
        vec![
            self.id.clone(),
            self.display_name.clone(),
            batch_state_name(self).to_owned(),
            c.total.to_string(),
            format!("{:.0}%", self.fraction * 100.0),
            c.failed.to_string(),
            self.owner.clone(),
            // The full RFC 3339 time, unlike the other lists' table_time.
            self.create_time
                .as_ref()
                .map(json::rfc3339)
                .unwrap_or_default(),
        ]
    }

    fn item_json(&self) -> Value {
        json::batch(self)
    }
}

impl Render for proto::Batch {
    fn human(&self) {
        outln!("batch       {}", self.id);
        if !self.display_name.is_empty() {
            outln!("name        {}", escape_controls(&self.display_name));
        }
        outln!("state       {}", batch_state_name(self));
        outln!("runs        {}", counts_line(self.counts.as_ref()));
        outln!("progress    {:.1}%", self.fraction * 100.0);
        for n in &self.notes {
            outln!("note        {}", escape_controls(n));
        }
        if self.runs.is_empty() {
            return;
        }
        let columns = [
            ("RUN", Right),
            ("TASK", Left),
            ("SEED", Right),
            ("STATE", Left),
            ("DONE", Right),
            ("STEPS", Right),
            ("ATTEMPTS", Right),
            ("LIBRARY", Left),
            ("ERROR", Left),
        ];
        Table::of(&columns, &self.runs, |r| {
            vec![
                r.index.to_string(),
                r.task.clone(),
                r.seed.to_string(),
                run_state_name(r.state).to_owned(),
                format!("{:.0}%", r.fraction * 100.0),
                r.env_steps.to_string(),
                r.attempts.to_string(),
                r.library_id.clone(),
                r.error.clone(),
            ]
        })
        .print();
    }

    fn json(&self) -> Value {
        json::batch(self)
    }
}

impl Render for proto::BatchResults {
    fn human(&self) {
        if let Some(b) = &self.batch {
            outln!(
                "batch {} {}: {}",
                self.batch_id,
                batch_state_name(b),
                counts_line(b.counts.as_ref())
            );
        }
        if self.runs.is_empty() {
            outln!("no finished runs yet");
            return;
        }
        let columns = [
            ("TASK", Left),
            ("METRIC", Left),
            ("RUNS", Right),
            ("MEAN", Right),
            ("STD", Right),
            ("MIN", Right),
            ("MAX", Right),
        ];
        let summary = Table::of(&columns, &self.summary, |s| {
            vec![
                s.task.clone(),
                s.metric.clone(),
                s.runs.to_string(),
                format!("{:.4}", s.mean),
                format!("{:.4}", s.std),
                format!("{:.4}", s.min),
                format!("{:.4}", s.max),
            ]
        })
        .render();
        out!("{summary}");
        // The server's paper table, unless it is the same table again.
        if !self.table_text.trim().is_empty() && self.table_text != summary {
            outln!();
            out!("{}", self.table_text);
            if !self.table_text.ends_with('\n') {
                outln!();
            }
        }
    }

    fn json(&self) -> Value {
        json::batch_results(self)
    }
}

/// What a watched batch ends with: its results for people, the final batch and its results
/// for scripts.
pub struct Report<'a> {
    /// The batch as it finished.
    pub batch: &'a proto::Batch,
    /// Its results.
    pub results: &'a proto::BatchResults,
}

impl Render for Report<'_> {
    fn human(&self) {
        self.results.human();
    }

    fn json(&self) -> Value {
        serde_json::json!({ "batch": json::batch(self.batch), "results": json::batch_results(self.results) })
    }
}
