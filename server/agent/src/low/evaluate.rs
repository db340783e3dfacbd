//! How well each behaviour of a library does what its v asks, from rest.
//!
//! Per behaviour, `rollouts` rollouts: a seeded Gymnasium reset at the origin, then `steps`
//! steps of the deterministic policy with fall recovery on (the ant is set upright in place and
//! the rollout goes on — never teleported). Measured on the torso's x-y path:
//!
//! - progress: displacement along v's x-y direction `v̂ = (v_x, v_y) / |(v_x, v_y)|`;
//! - drift: |displacement across v̂| (sideways);
//! - heading change: the torso's yaw change in degrees, unwrapped step by step (a full turn is
//!   360, not 0);
//! - falls: recoveries during the rollouts.
//!
//! A behaviour whose v has no x-y part (e.g. a pure turn) has no direction: its progress is 0
//! and its drift the whole planar displacement.

use hrl_sim::{AntEnv, DT};
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::low::library::BehaviourLibrary;
use crate::low::spec::LibrarySpec;
use crate::seeds::derive_seed;

/// What one rollout did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutMetrics {
    /// Displacement along v̂, metres.
    pub progress: f64,
    /// |Displacement perpendicular to v̂|, metres.
    pub drift: f64,
    /// Signed yaw change (counter-clockwise positive), degrees, unwrapped.
    pub heading_change_deg: f64,
    /// Net torso x-y displacement, metres.
    pub displacement: [f64; 2],
    /// Falls (recoveries) in the rollout.
    pub falls: u64,
}

/// One behaviour's evaluation over all its rollouts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BehaviourEvaluation {
    /// Behaviour name.
    pub name: String,
    /// Mean progress along v̂, metres.
    pub progress_mean: f64,
    /// Sample standard deviation of the progress (0 for one rollout), metres.
    pub progress_std: f64,
    /// Mean |sideways drift|, metres.
    pub drift_mean: f64,
    /// Mean signed heading change, degrees.
    pub heading_change_mean_deg: f64,
    /// Mean |heading change|, degrees (turns left and right do not cancel).
    pub heading_change_abs_mean_deg: f64,
    /// Falls over all rollouts.
    pub falls: u64,
    /// Rollouts run.
    pub rollouts: usize,
    /// Steps per rollout.
    pub steps: usize,
    /// What v asks for over a rollout: |(v_x, v_y)| · steps, metres.
    pub commanded_distance: f64,
    /// Mean progress per simulated second, m/s.
    pub speed_mean: f64,
    /// Each rollout's numbers.
    pub per_rollout: Vec<RolloutMetrics>,
}

/// Yaw (heading about world z) of a unit quaternion (w, x, y, z), radians.
pub fn yaw_of(q: &[f64]) -> f64 {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Accumulates the metrics of one rollout from its s^m trajectory.
#[derive(Debug, Clone)]
pub struct RolloutTracker {
    dir: Option<[f64; 2]>,
    start: [f64; 2],
    last: [f64; 2],
    yaw: f64,
    turned: f64,
}

impl RolloutTracker {
    /// Starts at s^m `mid0` (x y z qw qx qy qz) for a behaviour with per-step change `v`.
    pub fn new(v: &[f64], mid0: &[f64]) -> Self {
        let n = v[0].hypot(v[1]);
        Self {
            dir: (n > 0.0).then(|| [v[0] / n, v[1] / n]),
            start: [mid0[0], mid0[1]],
            last: [mid0[0], mid0[1]],
            yaw: yaw_of(&mid0[3..7]),
            turned: 0.0,
        }
    }

    /// Adds the next s^m of the trajectory.
    pub fn push(&mut self, mid: &[f64]) {
        self.last = [mid[0], mid[1]];
        let yaw = yaw_of(&mid[3..7]);
        // Per-step change wrapped into (-pi, pi]: the torso never turns half a turn in 0.05 s.
        let mut d = yaw - self.yaw;
        d -= std::f64::consts::TAU * ((d + std::f64::consts::PI) / std::f64::consts::TAU).floor();
        self.turned += d;
        self.yaw = yaw;
    }

    /// The metrics so far, with `falls` as counted by the caller.
    pub fn metrics(&self, falls: u64) -> RolloutMetrics {
        let dx = [self.last[0] - self.start[0], self.last[1] - self.start[1]];
        let (progress, drift) = match self.dir {
            Some(u) => (
                dx[0] * u[0] + dx[1] * u[1],
                (dx[0] * u[1] - dx[1] * u[0]).abs(),
            ),
            None => (0.0, dx[0].hypot(dx[1])),
        };
        RolloutMetrics {
            progress,
            drift,
            heading_change_deg: self.turned.to_degrees(),
            displacement: dx,
            falls,
        }
    }
}

/// Summary of one behaviour's rollouts.
pub fn summarise(
    name: &str,
    v: &[f64],
    steps: usize,
    per_rollout: Vec<RolloutMetrics>,
) -> BehaviourEvaluation {
    let n = per_rollout.len().max(1) as f64;
    let mean = |f: &dyn Fn(&RolloutMetrics) -> f64| per_rollout.iter().map(f).sum::<f64>() / n;
    let progress_mean = mean(&|r| r.progress);
    let progress_std = if per_rollout.len() > 1 {
        let ss: f64 = per_rollout
            .iter()
            .map(|r| (r.progress - progress_mean).powi(2))
            .sum();
        (ss / (per_rollout.len() - 1) as f64).sqrt()
    } else {
        0.0
    };
    BehaviourEvaluation {
        name: name.to_string(),
        progress_mean,
        progress_std,
        drift_mean: mean(&|r| r.drift),
        heading_change_mean_deg: mean(&|r| r.heading_change_deg),
        heading_change_abs_mean_deg: mean(&|r| r.heading_change_deg.abs()),
        falls: per_rollout.iter().map(|r| r.falls).sum(),
        rollouts: per_rollout.len(),
        steps,
        commanded_distance: v[0].hypot(v[1]) * steps as f64,
        speed_mean: progress_mean / (steps as f64 * DT),
        per_rollout,
    }
}

/// Evaluates every behaviour of `lib`: `rollouts` rollouts of `steps` steps from a seeded reset
/// at the origin (rollout `r` starts from the same state for every behaviour), policy
/// deterministic, falls recovered in place. Deterministic for a given `seed`.
pub fn evaluate(
    lib: &BehaviourLibrary,
    rollouts: usize,
    steps: usize,
    seed: u64,
) -> Result<Vec<BehaviourEvaluation>> {
    let spec = &lib.manifest().spec;
    lib.manifest()
        .behaviours
        .iter()
        .enumerate()
        .map(|(b, entry)| {
            evaluate_policy(
                spec,
                &entry.name,
                &entry.v,
                |low| lib.act(b, low),
                rollouts,
                steps,
                seed,
            )
        })
        .collect()
}

/// [`evaluate`] for one policy `act` (s^l to action) of behaviour `name` with change `v`, in
/// the environment of `spec`.
pub(crate) fn evaluate_policy(
    spec: &LibrarySpec,
    name: &str,
    v: &[f64],
    mut act: impl FnMut(&[f64]) -> Result<Vec<f64>>,
    rollouts: usize,
    steps: usize,
    seed: u64,
) -> Result<BehaviourEvaluation> {
    for (field, v) in [("rollouts", rollouts), ("steps", steps)] {
        if v == 0 {
            return Err(AgentError::BadInput {
                field,
                expected: "at least 1".into(),
                got: "0".into(),
            });
        }
    }
    let mut env = AntEnv::new(spec.env_config(seed, true)?)?;
    let mut per_rollout = Vec::with_capacity(rollouts);
    for r in 0..rollouts {
        env.reseed(derive_seed(seed, r as u64));
        let mut obs = env.reset();
        let mut tracker = RolloutTracker::new(v, &obs.mid);
        for _ in 0..steps {
            let action = act(&obs.low)?;
            obs = env.step(&action)?.observation;
            tracker.push(&obs.mid);
        }
        per_rollout.push(tracker.metrics(env.falls()));
    }
    let e = summarise(name, v, steps, per_rollout);
    tracing::debug!(behaviour = %e.name, progress = e.progress_mean, drift = e.drift_mean, falls = e.falls, "evaluated");
    Ok(e)
}

/// Whether an evaluation clears the bar every shipped behaviour must: mean progress at least
/// half the commanded distance (gear 150: 2.5 m in 100 steps), mean drift at most a third of
/// the progress, and at most one fall per ten rollouts.
pub fn meets_bar(e: &BehaviourEvaluation) -> bool {
    e.progress_mean >= 0.5 * e.commanded_distance
        && e.drift_mean <= e.progress_mean / 3.0
        && e.falls * 10 <= e.rollouts as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quat_yaw(yaw: f64) -> [f64; 4] {
        [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
    }

    fn mid(x: f64, y: f64, yaw: f64) -> Vec<f64> {
        let q = quat_yaw(yaw);
        vec![x, y, 0.55, q[0], q[1], q[2], q[3]]
    }

    #[test]
    fn progress_drift_and_heading_on_a_synthetic_trajectory() {
        // Behaviour +y; the ant walks 3 m along +y and 1 m along -x while turning 90° left,
        // starting off-origin with heading 170° so the yaw crosses ±180°.
        let v = [0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0];
        let start = 170_f64.to_radians();
        let mut t = RolloutTracker::new(&v, &mid(2.0, -1.0, start));
        let n = 100;
        for k in 1..=n {
            let f = k as f64 / n as f64;
            t.push(&mid(
                2.0 - f,
                -1.0 + 3.0 * f,
                start + f * 90_f64.to_radians(),
            ));
        }
        let m = t.metrics(2);
        assert!((m.progress - 3.0).abs() < 1e-12, "{m:?}");
        assert!((m.drift - 1.0).abs() < 1e-12, "{m:?}");
        assert!((m.heading_change_deg - 90.0).abs() < 1e-9, "{m:?}");
        assert_eq!(m.falls, 2);

        // Behaviour -x: the same path has progress +1 (it moved 1 m along -x) and drift 3.
        let v = [-0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut t = RolloutTracker::new(&v, &mid(2.0, -1.0, 0.0));
        t.push(&mid(1.0, 2.0, -0.5));
        let m = t.metrics(0);
        assert!(
            (m.progress - 1.0).abs() < 1e-12 && (m.drift - 3.0).abs() < 1e-12,
            "{m:?}"
        );
        assert!((m.heading_change_deg + 0.5_f64.to_degrees()).abs() < 1e-9);

        // A full turn in small steps counts 360, not 0.
        let mut t = RolloutTracker::new(&v, &mid(0.0, 0.0, 0.0));
        for k in 1..=36 {
            t.push(&mid(0.0, 0.0, (10.0 * k as f64).to_radians()));
        }
        assert!((t.metrics(0).heading_change_deg - 360.0).abs() < 1e-9);
    }

    #[test]
    fn summary_statistics() {
        let r = |p: f64, d: f64, h: f64| RolloutMetrics {
            progress: p,
            drift: d,
            heading_change_deg: h,
            displacement: [p, d],
            falls: 1,
        };
        let v = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let e = summarise("+x", &v, 100, vec![r(2.0, 0.5, 10.0), r(4.0, 0.1, -30.0)]);
        assert_eq!(e.progress_mean, 3.0);
        assert!((e.progress_std - 2.0_f64.sqrt()).abs() < 1e-12);
        assert!((e.drift_mean - 0.3).abs() < 1e-12);
        assert_eq!(e.heading_change_mean_deg, -10.0);
        assert_eq!(e.heading_change_abs_mean_deg, 20.0);
        assert_eq!(e.falls, 2);
        assert!((e.commanded_distance - 5.0).abs() < 1e-12);
        assert!((e.speed_mean - 0.6).abs() < 1e-12);
        assert_eq!(
            summarise("+x", &v, 100, vec![r(2.0, 0.0, 0.0)]).progress_std,
            0.0
        );
    }
}
