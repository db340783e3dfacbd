//! The mid-level navigation primitive: drive the agent to a goal in s^h with MPC over the
//! behaviour library, one environment step at a time.
//!
//! Every step plans with [`Mpc::decide`], runs ONE low-level step of the chosen behaviour's
//! policy on s^l, and replans at the next step. [`Navigator`] does it step by step (for a server
//! that streams progress, and for the top level, which hands it one subgoal after another);
//! [`go_to`] runs it to the end.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, Result};
use crate::mid::dynamics::DynamicsSet;
use crate::mid::environment::{BehaviourPolicies, Environment};
use crate::mid::mpc::{Mpc, MpcConfig};

/// Navigation settings; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavigationConfig {
    /// T: the goal counts as reached when the distance on the cost dims (x-y) is below this
    /// (paper: 0.5).
    pub threshold: f64,
    /// Stop when the goal is reached (true). With false, control goes on until the budget ends
    /// (tasks that score every step, like free_space).
    pub stop_at_goal: bool,
    /// Keep a [`StepRecord`] of every step in the result (true). Long explorations can turn it
    /// off; the counters are kept either way.
    pub record: bool,
    /// The MPC that picks the behaviour at each step.
    pub mpc: MpcConfig,
}

impl Default for NavigationConfig {
    fn default() -> Self {
        Self {
            threshold: 0.5,
            stop_at_goal: true,
            record: true,
            mpc: MpcConfig::default(),
        }
    }
}

impl NavigationConfig {
    /// Checks every field; the error names the field at fault.
    pub fn validate(&self) -> Result<()> {
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            return Err(AgentError::InvalidConfig {
                field: "threshold",
                reason: format!(
                    "must be positive and finite (paper: 0.5), got {}",
                    self.threshold
                ),
            });
        }
        self.mpc.validate()
    }
}

/// Where a navigation stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NavigationStatus {
    /// Steps remain and the goal is not reached (or reaching it does not stop the run).
    Running,
    /// Within the threshold of the goal, with `stop_at_goal`.
    Reached,
    /// The step budget is spent.
    BudgetExhausted,
}

/// One control step of a navigation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// 1 for the first step of this navigation.
    pub step: u64,
    /// The behaviour that ran.
    pub behaviour: usize,
    /// Position (cost dims) after the step.
    pub position: Vec<f64>,
    /// Actual change of the position in this one step.
    pub displacement: Vec<f64>,
    /// The MPC's predicted change over L steps of `behaviour` from the state before the step.
    pub predicted_displacement: Vec<f64>,
    /// The MPC cost of the chosen sequence.
    pub cost: f64,
    /// Distance to the goal after the step.
    pub distance: f64,
    /// The agent fell in this step (and was set upright in place by the environment).
    pub fell: bool,
}

/// The outcome of a navigation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NavigationResult {
    /// The goal (cost dims).
    pub goal: Vec<f64>,
    /// Position at the start.
    pub start: Vec<f64>,
    /// Position at the end.
    pub final_position: Vec<f64>,
    /// Distance to the goal at the end.
    pub final_distance: f64,
    /// Whether the goal was reached (distance below the threshold after some step, or at the
    /// start).
    pub reached: bool,
    /// The step after which it was first reached (0: already there at the start).
    pub reached_at: Option<u64>,
    /// Steps taken.
    pub steps: u64,
    /// Falls (each recovered in place by the environment).
    pub falls: u64,
    /// How often each behaviour ran.
    pub behaviour_counts: Vec<u64>,
    /// Per-step records (empty when [`NavigationConfig::record`] is off).
    pub records: Vec<StepRecord>,
    /// Why it ended.
    pub status: NavigationStatus,
}

impl NavigationResult {
    /// Prediction errors of the dynamics along the run: for every step `t` that starts `l`
    /// consecutive steps of the same behaviour, `||actual change over those l steps -
    /// predicted_displacement at t||`. Pass the dynamics' L.
    pub fn prediction_errors(&self, l: usize) -> Vec<f64> {
        let r = &self.records;
        if l == 0 || r.len() < l {
            return Vec::new();
        }
        (0..=r.len() - l)
            .filter(|&t| {
                r[t..t + l]
                    .iter()
                    .all(|s| s.behaviour == r[t].behaviour && !s.fell)
            })
            .map(|t| {
                let mut sq = 0.0;
                for (d, p) in r[t].predicted_displacement.iter().enumerate() {
                    let actual: f64 = r[t..t + l].iter().map(|s| s.displacement[d]).sum();
                    sq += (actual - p).powi(2);
                }
                sq.sqrt()
            })
            .collect()
    }
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// A navigation in progress: goal, budget, MPC and what happened so far. It holds no borrow of
/// the environment, the policies or the dynamics; [`step`](Self::step) takes them.
#[derive(Debug, Clone)]
pub struct Navigator {
    cfg: NavigationConfig,
    mpc: Mpc,
    goal: Vec<f64>,
    budget: u64,
    start: Vec<f64>,
    position: Vec<f64>,
    steps: u64,
    falls: u64,
    reached_at: Option<u64>,
    behaviour_counts: Vec<u64>,
    records: Vec<StepRecord>,
    /// Where the MPC steers when not at the goal itself (see [`Self::set_aim`]).
    aim: Option<Vec<f64>>,
    /// Half-width of the uniform noise added to every action (see [`Self::set_action_noise`]).
    action_noise: f64,
    /// Draws the action noise; seeded from the MPC's seed, so runs repeat exactly.
    noise_rng: ChaCha8Rng,
}

/// Mixed into the MPC's seed for the action-noise generator, so the two streams differ.
const NOISE_SEED_SALT: u64 = 0x006e_6f69_7365;

impl Navigator {
    /// Starts a navigation of at most `budget` steps from `env`'s current state to `goal`
    /// (values of the MPC's cost dims, e.g. x-y).
    pub fn new<E: Environment + ?Sized>(
        env: &E,
        goal: &[f64],
        budget: u64,
        cfg: &NavigationConfig,
    ) -> Result<Self> {
        cfg.validate()?;
        let dims = &cfg.mpc.cost_dims;
        if goal.len() != dims.len() || goal.iter().any(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "goal",
                expected: format!("{} finite values (one per cost dim)", dims.len()),
                got: format!("{goal:?}"),
            });
        }
        let mut nav = Self {
            mpc: Mpc::new(&cfg.mpc)?,
            cfg: cfg.clone(),
            goal: goal.to_vec(),
            budget,
            start: Vec::new(),
            position: Vec::new(),
            steps: 0,
            falls: 0,
            reached_at: None,
            behaviour_counts: Vec::new(),
            records: Vec::new(),
            aim: None,
            action_noise: 0.0,
            noise_rng: ChaCha8Rng::seed_from_u64(cfg.mpc.seed ^ NOISE_SEED_SALT),
        };
        nav.start = nav.position_of(&env.observation().mid)?;
        nav.position = nav.start.clone();
        if distance(&nav.position, &nav.goal) < cfg.threshold {
            nav.reached_at = Some(0);
        }
        Ok(nav)
    }

    fn position_of(&self, mid: &[f64]) -> Result<Vec<f64>> {
        self.cfg
            .mpc
            .cost_dims
            .iter()
            .map(|&d| {
                mid.get(d).copied().ok_or_else(|| AgentError::BadInput {
                    field: "observation.mid",
                    expected: format!("at least {} values", d + 1),
                    got: mid.len().to_string(),
                })
            })
            .collect()
    }

    /// Gives the navigator a new goal and `budget` more steps, keeping its MPC sampler state,
    /// step and fall counts and records (the top level's next subgoal). `env` gives the
    /// current position.
    pub fn set_goal<E: Environment + ?Sized>(
        &mut self,
        env: &E,
        goal: &[f64],
        budget: u64,
    ) -> Result<()> {
        if goal.len() != self.goal.len() || goal.iter().any(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "goal",
                expected: format!("{} finite values (one per cost dim)", self.goal.len()),
                got: format!("{goal:?}"),
            });
        }
        self.goal = goal.to_vec();
        self.aim = None;
        self.budget = self.steps.saturating_add(budget);
        self.position = self.position_of(&env.observation().mid)?;
        self.reached_at =
            (distance(&self.position, &self.goal) < self.cfg.threshold).then_some(self.steps);
        Ok(())
    }

    /// Turns the MPC's warm start ([`MpcConfig::warm_start`]) on or off from the next step;
    /// `true` restores it only where the config has it.
    pub fn set_warm_start(&mut self, on: bool) {
        self.mpc.set_warm_start(on && self.cfg.mpc.warm_start);
    }

    /// Adds noise drawn uniformly from [-`half_width`, `half_width`] to each component of
    /// every action from the next step on, clipped to the action range [-1, 1] (0: none, the
    /// default). The top level shakes a pinned agent this way: a deterministic policy in a
    /// state that does not change gives the same action for ever.
    pub fn set_action_noise(&mut self, half_width: f64) {
        self.action_noise = half_width.max(0.0);
    }

    /// Sets an agent that its own actions no longer move upright in place
    /// ([`Environment::stand_up`]), counted as a fall. False where the environment has no such
    /// recovery.
    pub fn stand_up<E: Environment + ?Sized>(&mut self, env: &mut E) -> Result<bool> {
        let Some(obs) = env.stand_up() else {
            return Ok(false);
        };
        self.falls += 1;
        self.position = self.position_of(&obs.mid)?;
        Ok(true)
    }

    /// Makes the MPC steer at `aim` instead of the goal until the next [`Self::set_goal`];
    /// reaching is still judged on the goal. The top level aims past a subgoal that lies on a
    /// straight run of its path, so that the ant keeps its gait through the subgoal instead of
    /// correcting sideways to hit it.
    pub fn set_aim(&mut self, aim: &[f64]) -> Result<()> {
        if aim.len() != self.goal.len() || aim.iter().any(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "aim",
                expected: format!("{} finite values (one per cost dim)", self.goal.len()),
                got: format!("{aim:?}"),
            });
        }
        self.aim = Some(aim.to_vec());
        Ok(())
    }

    /// Where the navigation stands.
    pub fn status(&self) -> NavigationStatus {
        if self.cfg.stop_at_goal && self.reached_at.is_some() {
            NavigationStatus::Reached
        } else if self.steps >= self.budget {
            NavigationStatus::BudgetExhausted
        } else {
            NavigationStatus::Running
        }
    }

    /// Whether no more steps will be taken.
    pub fn is_done(&self) -> bool {
        self.status() != NavigationStatus::Running
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Falls so far.
    pub fn falls(&self) -> u64 {
        self.falls
    }

    /// The current goal.
    pub fn goal(&self) -> &[f64] {
        &self.goal
    }

    /// Current position on the cost dims (as of the last step).
    pub fn position(&self) -> &[f64] {
        &self.position
    }

    /// Distance from the current position to the goal.
    pub fn distance(&self) -> f64 {
        distance(&self.position, &self.goal)
    }

    /// The records so far.
    pub fn records(&self) -> &[StepRecord] {
        &self.records
    }

    /// One control step: MPC decision from the current s^m, one step of the chosen behaviour's
    /// policy on s^l, bookkeeping. Errors when the navigation is done, or when the library and
    /// the dynamics disagree on the number of behaviours.
    pub fn step<E, P>(
        &mut self,
        env: &mut E,
        policies: &P,
        dynamics: &DynamicsSet,
    ) -> Result<StepRecord>
    where
        E: Environment + ?Sized,
        P: BehaviourPolicies + ?Sized,
    {
        let status = self.status();
        if status != NavigationStatus::Running {
            return Err(AgentError::InvalidState(format!(
                "navigation is over ({status:?} after {} steps); set a new goal to go on",
                self.steps
            )));
        }
        if policies.len() != dynamics.len() {
            return Err(AgentError::InvalidState(format!(
                "the behaviour library has {} behaviours but the dynamics set {} models",
                policies.len(),
                dynamics.len()
            )));
        }
        let obs = env.observation();
        let before = self.position_of(&obs.mid)?;
        let decision = self.mpc.decide(
            dynamics,
            &obs.mid,
            self.aim.as_deref().unwrap_or(&self.goal),
        )?;
        let mut action = policies.act(decision.behaviour, &obs.low)?;
        if self.action_noise > 0.0 {
            let w = self.action_noise;
            for a in &mut action {
                *a = (*a + self.noise_rng.random_range(-w..=w)).clamp(-1.0, 1.0);
            }
        }
        let outcome = env.step(&action)?;
        let after = self.position_of(&outcome.observation.mid)?;
        self.steps += 1;
        if outcome.fell {
            self.falls += 1;
        }
        if self.behaviour_counts.len() < dynamics.len() {
            self.behaviour_counts.resize(dynamics.len(), 0);
        }
        self.behaviour_counts[decision.behaviour] += 1;
        let dist = distance(&after, &self.goal);
        if dist < self.cfg.threshold && self.reached_at.is_none() {
            self.reached_at = Some(self.steps);
        }
        let record = StepRecord {
            step: self.steps,
            behaviour: decision.behaviour,
            displacement: after.iter().zip(&before).map(|(a, b)| a - b).collect(),
            position: after.clone(),
            predicted_displacement: decision.predicted_displacement,
            cost: decision.cost,
            distance: dist,
            fell: outcome.fell,
        };
        self.position = after;
        if self.cfg.record {
            self.records.push(record.clone());
        }
        Ok(record)
    }

    /// The result so far (the navigation may go on).
    pub fn result(&self) -> NavigationResult {
        NavigationResult {
            goal: self.goal.clone(),
            start: self.start.clone(),
            final_position: self.position.clone(),
            final_distance: self.distance(),
            reached: self.reached_at.is_some(),
            reached_at: self.reached_at,
            steps: self.steps,
            falls: self.falls,
            behaviour_counts: self.behaviour_counts.clone(),
            records: self.records.clone(),
            status: self.status(),
        }
    }

    /// The result, consuming the navigator (no copy of the records).
    pub fn finish(self) -> NavigationResult {
        let status = self.status();
        let final_distance = self.distance();
        NavigationResult {
            goal: self.goal,
            start: self.start,
            final_position: self.position,
            final_distance,
            reached: self.reached_at.is_some(),
            reached_at: self.reached_at,
            steps: self.steps,
            falls: self.falls,
            behaviour_counts: self.behaviour_counts,
            records: self.records,
            status,
        }
    }
}

/// Drives the agent in `env` towards `goal` (x-y, or whatever the MPC's cost dims are) with the
/// library's `policies` and their `dynamics`, replanning every step, until within
/// `cfg.threshold` (with `stop_at_goal`) or `budget` steps are spent.
pub fn go_to<E, P>(
    env: &mut E,
    policies: &P,
    dynamics: &DynamicsSet,
    goal: &[f64],
    budget: u64,
    cfg: &NavigationConfig,
) -> Result<NavigationResult>
where
    E: Environment + ?Sized,
    P: BehaviourPolicies + ?Sized,
{
    let mut nav = Navigator::new(env, goal, budget, cfg)?;
    while !nav.is_done() {
        nav.step(env, policies, dynamics)?;
    }
    let result = nav.finish();
    tracing::debug!(
        steps = result.steps,
        falls = result.falls,
        reached = result.reached,
        final_distance = result.final_distance,
        "navigation finished"
    );
    Ok(result)
}
