//! Model-predictive control over behaviour sequences (paper §2.3.2).
//!
//! A decision scores candidate sequences `b_1..b_H` by `||g - f^{b_H}(...f^{b_1}(s^m_t))||²` on
//! the dimensions of interest and returns the best sequence's first behaviour. Candidates come
//! from K uniform samples of `{0..N-1}^H` (the paper) or from all `N^H` sequences.
//!
//! Evaluation is batched as a prefix tree: level `d` holds the distinct length-`d` prefixes of
//! the candidates, and one [`DynamicsSet::predict_all`] call pushes every level-`d` state
//! through all `N` models at once. For `H = 2` the first level is the `N` predictions from the
//! current state, shared by every candidate, and the second at most `N * N`: exhaustive
//! enumeration of four behaviours costs 4 + 16 network rows, not the 2 * 16 of evaluating
//! each sequence separately.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::mid::dynamics::{DynamicsSet, MID_DIM};

/// Largest number of sequences an exhaustive decision may enumerate.
pub const MAX_EXHAUSTIVE_SEQUENCES: usize = 1 << 16;

/// How candidate behaviour sequences are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampler {
    /// `samples` sequences drawn uniformly, with replacement, from `{0..N-1}^H` (the paper).
    Uniform,
    /// Every one of the `N^H` sequences, in lexicographic order.
    Exhaustive,
}

/// MPC hyperparameters; defaults are the paper's table "Model Learning Parameters".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcConfig {
    /// H, behaviours per candidate sequence (paper: 2).
    pub horizon: usize,
    /// How candidates are chosen (paper: uniform).
    pub sampler: Sampler,
    /// K, sequences drawn by the uniform sampler (paper: 16).
    pub samples: usize,
    /// Seed of the uniform sampler.
    pub seed: u64,
    /// Indices into s^m scored by the cost, the dimensions of interest s^h (x 0, y 1).
    pub cost_dims: Vec<usize>,
    /// The uniform sampler also scores the previous decision's best sequence (ours in the
    /// tasks; default false: K fresh samples only, the paper). K = 16 draws from the 16
    /// sequences of four behaviours at H = 2 miss the best one 36 % of the time, and then a
    /// sideways first step ties with the forward one.
    pub warm_start: bool,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon: 2,
            sampler: Sampler::Uniform,
            samples: 16,
            seed: 0,
            cost_dims: vec![0, 1],
            warm_start: false,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> AgentError {
    AgentError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

impl MpcConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        if self.horizon == 0 {
            return Err(invalid("horizon", "must be at least 1 (paper: 2)"));
        }
        if self.samples == 0 {
            return Err(invalid("samples", "must be at least 1 (paper: 16)"));
        }
        if self.cost_dims.is_empty() {
            return Err(invalid("cost_dims", "needs at least one s^m index"));
        }
        if let Some(&d) = self.cost_dims.iter().find(|&&d| d >= MID_DIM) {
            return Err(invalid(
                "cost_dims",
                format!("index {d} is outside s^m (0..{MID_DIM}: x y z qw qx qy qz)"),
            ));
        }
        let mut sorted = self.cost_dims.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != self.cost_dims.len() {
            return Err(invalid("cost_dims", "indices must not repeat"));
        }
        Ok(())
    }
}

/// The outcome of one MPC decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MpcDecision {
    /// The behaviour to run now: the first of [`sequence`](Self::sequence).
    pub behaviour: usize,
    /// The best candidate sequence.
    pub sequence: Vec<usize>,
    /// Its cost `||g - prediction||²` on the cost dims.
    pub cost: f64,
    /// Predicted change of the cost dims over the first behaviour's L steps.
    pub predicted_displacement: Vec<f64>,
    /// Predicted cost dims at the end of the sequence (H * L steps ahead).
    pub predicted_final: Vec<f64>,
    /// Candidate sequences scored (with repeats, for the uniform sampler).
    pub candidates: usize,
    /// Network rows evaluated (states times models), the decision's compute.
    pub evaluations: usize,
}

/// An MPC controller: its configuration and its sampler's RNG.
#[derive(Debug, Clone)]
pub struct Mpc {
    cfg: MpcConfig,
    rng: ChaCha8Rng,
    /// The last decision's best sequence, scored again by a warm-started uniform sampler.
    last_best: Option<Vec<usize>>,
}

/// Predicted states along every candidate, from the prefix-tree evaluation.
struct Rollout {
    /// s^m at the end of each candidate.
    last: Vec<[f64; MID_DIM]>,
    /// s^m after the first behaviour of each candidate.
    first: Vec<[f64; MID_DIM]>,
    evaluations: usize,
}

fn rollout(dynamics: &DynamicsSet, mid: &[f64], sequences: &[Vec<usize>]) -> Result<Rollout> {
    let n = dynamics.len();
    let h = sequences.first().map_or(0, Vec::len);
    let mut level: Vec<f64> = mid.to_vec();
    let mut node_of = vec![0usize; sequences.len()];
    let mut first = Vec::new();
    let mut evaluations = 0;
    for d in 0..h {
        let m = level.len() / MID_DIM;
        let pred = dynamics.predict_all(&level)?;
        evaluations += n * m;
        // child[parent * n + b]: index of the next-level node, created on first use.
        let mut child = vec![usize::MAX; m * n];
        let mut next = Vec::new();
        for (c, seq) in sequences.iter().enumerate() {
            let (parent, b) = (node_of[c], seq[d]);
            let slot = &mut child[parent * n + b];
            if *slot == usize::MAX {
                *slot = next.len() / MID_DIM;
                let at = (b * m + parent) * MID_DIM;
                next.extend_from_slice(&pred[at..at + MID_DIM]);
            }
            node_of[c] = *slot;
        }
        level = next;
        let state = |i: usize| -> [f64; MID_DIM] {
            let mut s = [0.0; MID_DIM];
            s.copy_from_slice(&level[i * MID_DIM..(i + 1) * MID_DIM]);
            s
        };
        if d == 0 {
            first = node_of.iter().map(|&i| state(i)).collect();
        }
        if d + 1 == h {
            return Ok(Rollout {
                last: node_of.iter().map(|&i| state(i)).collect(),
                first,
                evaluations,
            });
        }
    }
    Err(AgentError::BadInput {
        field: "sequences",
        expected: "non-empty behaviour sequences".into(),
        got: "none".into(),
    })
}

impl Mpc {
    /// A controller with `cfg`, its sampler seeded with `cfg.seed`.
    pub fn new(cfg: &MpcConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            cfg: cfg.clone(),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            last_best: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }

    /// Restarts the sampler from `seed`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.last_best = None;
    }

    /// Turns the warm start on or off; off also forgets the last best sequence.
    pub fn set_warm_start(&mut self, on: bool) {
        self.cfg.warm_start = on;
        if !on {
            self.last_best = None;
        }
    }

    /// The candidate sequences of one decision among `n` behaviours (draws from the sampler's
    /// RNG when uniform).
    fn candidates(&mut self, n: usize) -> Result<Vec<Vec<usize>>> {
        let h = self.cfg.horizon;
        match self.cfg.sampler {
            Sampler::Uniform => {
                let mut c: Vec<Vec<usize>> = (0..self.cfg.samples)
                    .map(|_| (0..h).map(|_| self.rng.random_range(0..n)).collect())
                    .collect();
                if self.cfg.warm_start
                    && let Some(last) = &self.last_best
                    && last.iter().all(|&b| b < n)
                {
                    c.push(last.clone());
                }
                Ok(c)
            }
            Sampler::Exhaustive => {
                let total = u32::try_from(h)
                    .ok()
                    .and_then(|h| n.checked_pow(h))
                    .filter(|&t| t <= MAX_EXHAUSTIVE_SEQUENCES)
                    .ok_or_else(|| {
                        invalid(
                            "horizon",
                            format!(
                                "exhaustive search over {n} behaviours with horizon {h} exceeds \
                                 {MAX_EXHAUSTIVE_SEQUENCES} sequences; use the uniform sampler"
                            ),
                        )
                    })?;
                Ok((0..total)
                    .map(|mut k| {
                        let mut seq = vec![0; h];
                        for slot in seq.iter_mut().rev() {
                            *slot = k % n;
                            k /= n;
                        }
                        seq
                    })
                    .collect())
            }
        }
    }

    fn check(&self, dynamics: &DynamicsSet, mid: &[f64], goal: &[f64]) -> Result<()> {
        if mid.len() != MID_DIM {
            return Err(AgentError::BadInput {
                field: "mid",
                expected: format!("{MID_DIM} values (s^m)"),
                got: mid.len().to_string(),
            });
        }
        if goal.len() != self.cfg.cost_dims.len() || goal.iter().any(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "goal",
                expected: format!(
                    "{} finite values (one per cost dim)",
                    self.cfg.cost_dims.len()
                ),
                got: format!("{goal:?}"),
            });
        }
        if dynamics.is_empty() {
            return Err(AgentError::InvalidState(
                "the dynamics set has no models".into(),
            ));
        }
        Ok(())
    }

    /// Costs of the given sequences (each of length `horizon`, behaviour indices below
    /// `dynamics.len()`) from `mid` towards `goal` (values of the cost dims).
    pub fn sequence_costs(
        &self,
        dynamics: &DynamicsSet,
        mid: &[f64],
        goal: &[f64],
        sequences: &[Vec<usize>],
    ) -> Result<Vec<f64>> {
        self.check(dynamics, mid, goal)?;
        if let Some(bad) = sequences
            .iter()
            .find(|s| s.len() != self.cfg.horizon || s.iter().any(|&b| b >= dynamics.len()))
        {
            return Err(AgentError::BadInput {
                field: "sequences",
                expected: format!(
                    "sequences of {} behaviour indices below {}",
                    self.cfg.horizon,
                    dynamics.len()
                ),
                got: format!("{bad:?}"),
            });
        }
        if sequences.is_empty() {
            return Ok(Vec::new());
        }
        let r = rollout(dynamics, mid, sequences)?;
        Ok(r.last.iter().map(|s| self.cost(s, goal)).collect())
    }

    fn cost(&self, state: &[f64], goal: &[f64]) -> f64 {
        self.cfg
            .cost_dims
            .iter()
            .zip(goal)
            .map(|(&d, &g)| (g - state[d]).powi(2))
            .sum()
    }

    /// One decision from s^m `mid` towards `goal` (values of the cost dims, e.g. x-y).
    /// Ties on the cost go to the candidate whose first step ends closer to the goal, then to
    /// the earlier candidate.
    pub fn decide(
        &mut self,
        dynamics: &DynamicsSet,
        mid: &[f64],
        goal: &[f64],
    ) -> Result<MpcDecision> {
        self.check(dynamics, mid, goal)?;
        let mut sequences = self.candidates(dynamics.len())?;
        let r = rollout(dynamics, mid, &sequences)?;
        // Lowest cost wins; among equal costs the candidate whose first behaviour alone gets
        // closer to the goal, then the earlier candidate. (With four compass behaviours and a
        // goal far along +x, "+y then +x" and "+x then +y" tie; the second is the better start.)
        let mut best = 0;
        let mut best_key = (f64::INFINITY, f64::INFINITY);
        for (c, (last, first)) in r.last.iter().zip(&r.first).enumerate() {
            let key = (self.cost(last, goal), self.cost(first, goal));
            if key.0 < best_key.0 || (key.0 == best_key.0 && key.1 < best_key.1) {
                best = c;
                best_key = key;
            }
        }
        let best_cost = best_key.0;
        if !best_cost.is_finite() {
            return Err(AgentError::InvalidState(format!(
                "every MPC candidate has a non-finite cost (best {best_cost}): the dynamics \
                 models predict non-finite states"
            )));
        }
        let sequence = sequences.swap_remove(best);
        if self.cfg.warm_start {
            self.last_best = Some(sequence.clone());
        }
        let dims = &self.cfg.cost_dims;
        Ok(MpcDecision {
            behaviour: sequence[0],
            cost: best_cost,
            predicted_displacement: dims.iter().map(|&d| r.first[best][d] - mid[d]).collect(),
            predicted_final: dims.iter().map(|&d| r.last[best][d]).collect(),
            sequence,
            candidates: r.last.len(),
            evaluations: r.evaluations,
        })
    }
}
