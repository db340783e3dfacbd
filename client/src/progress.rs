//! The progress bars of `--watch` (on stderr, so `--json` output stays clean). Operations:
//! environment steps of all behaviours against their total with the server's rates and ETA,
//! and one bar per behaviour with its latest episode returns and losses. Batches: the runs'
//! completion, and one bar per running run.

use hrl_client::{batch_state_name, proto};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::render::{counts_line, or_dash};

/// Formats an ETA in seconds as `H:MM:SS` (`?` while unknown).
pub fn fmt_eta(secs: Option<f64>) -> String {
    match secs {
        Some(s) if s.is_finite() && s >= 0.0 => {
            let s = s.round() as u64;
            format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
        }
        _ => "?".to_owned(),
    }
}

/// The summary line: rates and ETA over all behaviours.
pub fn summary(p: &proto::TrainingProgress) -> String {
    if p.behaviours.is_empty() && !p.counters.is_empty() {
        // Operations other than training (train_dynamics, explore) report named counters.
        let mut parts: Vec<String> = p
            .counters
            .iter()
            .filter(|(k, _)| !k.starts_with("work_"))
            .map(|(k, v)| format!("{k}={}", (v * 100.0).round() / 100.0))
            .collect();
        parts.sort();
        return parts.join(" ");
    }
    format!(
        "{:.0} steps/s {:.0} upd/s ETA {}",
        p.env_steps_per_sec,
        p.updates_per_sec,
        fmt_eta(p.eta_seconds)
    )
}

/// One behaviour's line: mean return of the last 10 episodes (else the last one), critic and
/// actor losses, its own rate.
pub fn behaviour_line(b: &proto::BehaviourProgress) -> String {
    format!(
        "R={} Lq={} Lpi={} {:.0} steps/s",
        or_dash(b.mean_return_10.or(b.last_episode_return), 2),
        or_dash(b.critic_loss, 2),
        or_dash(b.actor_loss, 2),
        b.env_steps_per_sec
    )
}

/// indicatif bars fed with operation snapshots: one for the whole operation, one per
/// behaviour. Drawn on stderr, and only when it is a terminal.
pub struct OperationBar {
    multi: MultiProgress,
    total: Option<ProgressBar>,
    behaviours: Vec<ProgressBar>,
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

impl OperationBar {
    /// No bars until the first snapshot says how many behaviours and steps there are.
    pub fn new() -> Self {
        Self {
            multi: MultiProgress::with_draw_target(ProgressDrawTarget::stderr()),
            total: None,
            behaviours: Vec::new(),
        }
    }

    /// Shows a snapshot.
    pub fn update(&mut self, op: &proto::Operation) {
        let Some(p) = &op.progress else { return };
        let total = self.total.get_or_insert_with(|| {
            let bar = self.multi.add(ProgressBar::new(p.total_steps));
            bar.set_style(style("{prefix:<9} [{bar:30}] {pos}/{len} steps {wide_msg}"));
            bar
        });
        total.set_prefix(hrl_client::operation_state_name(op));
        total.set_length(p.total_steps);
        total.set_position(p.env_steps);
        total.set_message(summary(p));
        while self.behaviours.len() < p.behaviours.len() {
            let bar = self.multi.add(ProgressBar::new(0));
            bar.set_style(style("  {prefix:<7} [{bar:30}] {pos}/{len} {wide_msg}"));
            self.behaviours.push(bar);
        }
        for (bar, b) in self.behaviours.iter().zip(&p.behaviours) {
            bar.set_prefix(b.name.clone());
            bar.set_length(b.total_steps);
            bar.set_position(b.env_steps);
            bar.set_message(behaviour_line(b));
        }
    }

    /// Leaves the final state on screen.
    pub fn finish(&mut self, op: &proto::Operation) {
        self.update(op);
        for bar in self.total.iter().chain(&self.behaviours) {
            bar.abandon();
        }
    }
}

/// indicatif bars fed with batch snapshots: one for the whole batch (runs' completion), one per
/// running run. Drawn on stderr, and only when it is a terminal.
pub struct BatchBar {
    multi: MultiProgress,
    total: Option<ProgressBar>,
    runs: Vec<(u32, ProgressBar)>,
}

/// Bar resolution: positions are fractions × this.
const STEPS: u64 = 1000;

impl BatchBar {
    /// No bars until the first snapshot.
    pub fn new() -> Self {
        Self {
            multi: MultiProgress::with_draw_target(ProgressDrawTarget::stderr()),
            total: None,
            runs: Vec::new(),
        }
    }

    /// Shows a snapshot.
    pub fn update(&mut self, b: &proto::Batch) {
        let total = self.total.get_or_insert_with(|| {
            let bar = self.multi.add(ProgressBar::new(STEPS));
            bar.set_style(style("{prefix:<9} [{bar:30}] {percent:>3}% {wide_msg}"));
            bar
        });
        total.set_prefix(batch_state_name(b));
        total.set_position((b.fraction.clamp(0.0, 1.0) * STEPS as f64) as u64);
        total.set_message(counts_line(b.counts.as_ref()));
        let running: Vec<&proto::BatchRun> = b
            .runs
            .iter()
            .filter(|r| r.state == proto::RunState::Running as i32)
            .collect();
        // Bars of runs that stopped running go.
        self.runs.retain(|(i, bar)| {
            let keep = running.iter().any(|r| r.index == *i);
            if !keep {
                bar.finish_and_clear();
            }
            keep
        });
        for r in running {
            let bar = match self.runs.iter().find(|(i, _)| *i == r.index) {
                Some((_, bar)) => bar.clone(),
                None => {
                    let bar = self.multi.add(ProgressBar::new(STEPS));
                    bar.set_style(style("  {prefix:<24} [{bar:30}] {percent:>3}% {wide_msg}"));
                    bar.set_prefix(format!("#{} {} seed {}", r.index, r.task, r.seed));
                    self.runs.push((r.index, bar.clone()));
                    bar
                }
            };
            bar.set_position((r.fraction.clamp(0.0, 1.0) * STEPS as f64) as u64);
            bar.set_message(format!("{} {} steps", r.phase, r.env_steps));
        }
    }

    /// Leaves the final state on screen.
    pub fn finish(&mut self, b: &proto::Batch) {
        self.update(b);
        for (_, bar) in self.runs.drain(..) {
            bar.finish_and_clear();
        }
        if let Some(t) = &self.total {
            t.abandon();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_and_summary() {
        assert_eq!(fmt_eta(Some(3725.4)), "1:02:05");
        assert_eq!(fmt_eta(None), "?");
        assert_eq!(fmt_eta(Some(f64::NAN)), "?");
        let p = proto::TrainingProgress {
            env_steps_per_sec: 1234.4,
            updates_per_sec: 99.6,
            eta_seconds: Some(61.0),
            behaviours: vec![proto::BehaviourProgress {
                name: "+x".into(),
                mean_return_10: Some(0.812),
                critic_loss: Some(0.0123),
                ..proto::BehaviourProgress::default()
            }],
            ..proto::TrainingProgress::default()
        };
        assert_eq!(summary(&p), "1234 steps/s 100 upd/s ETA 0:01:01");
        assert_eq!(
            behaviour_line(&p.behaviours[0]),
            "R=0.81 Lq=0.01 Lpi=- 0 steps/s"
        );
    }
}
