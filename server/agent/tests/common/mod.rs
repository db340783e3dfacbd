//! Test doubles shared by the integration tests: a point mass that respects walls, compass
//! behaviours for it, constant dynamics models, and open-loop sinusoids for the real Ant.

// Each test binary compiles this module and uses a different part of it.
#![allow(dead_code)]

use std::cell::Cell;

use anyhow::Result;
use hrl_agent::{BehaviourPolicies, DynamicsConfig, DynamicsModel, DynamicsSet, Environment};
use hrl_sim::{Observation, StepOutcome, WallBox};

/// A disc that moves by its 2-d action (clipped to `max_step` in norm) each step, at a fixed
/// heading. s^m = (x, y, 0.6, heading quaternion), s^l = its last (clipped) action.
///
/// With walls, motion is clipped per axis: the x part of a step is dropped if it would bring
/// the disc's centre within `radius` of a wall box, then likewise the y part, so the disc
/// slides along walls and never enters one.
pub struct PointMass {
    /// Position (x, y).
    pub pos: [f64; 2],
    /// Last clipped action.
    pub last: [f64; 2],
    /// Fixed heading (rad).
    pub yaw: f64,
    /// Largest move per step.
    pub max_step: f64,
    /// Wall boxes it cannot enter.
    pub walls: Vec<WallBox>,
    /// Disc radius: the closest its centre gets to a wall.
    pub radius: f64,
    /// Where `reset_at_rest` puts it.
    pub start: [f64; 2],
}

impl PointMass {
    /// At the origin, no walls.
    pub fn new(yaw: f64) -> Self {
        Self {
            pos: [0.0; 2],
            last: [0.0; 2],
            yaw,
            max_step: 0.2,
            walls: Vec::new(),
            radius: 0.2,
            start: [0.0; 2],
        }
    }

    /// At `start` among `walls`.
    pub fn among(walls: Vec<WallBox>, start: [f64; 2]) -> Self {
        Self {
            pos: start,
            start,
            walls,
            ..Self::new(0.0)
        }
    }

    /// Whether the disc centred at `p` would overlap a wall.
    pub fn collides(&self, p: [f64; 2]) -> bool {
        self.walls.iter().any(|w| w.contains(p, self.radius))
    }
}

impl Environment for PointMass {
    fn observation(&self) -> Observation {
        let (s, c) = (self.yaw / 2.0).sin_cos();
        Observation {
            low: self.last.to_vec(),
            mid: vec![self.pos[0], self.pos[1], 0.6, c, 0.0, 0.0, s],
            high: self.pos.to_vec(),
        }
    }

    fn step(&mut self, action: &[f64]) -> hrl_agent::Result<StepOutcome> {
        let n = action[0].hypot(action[1]);
        let k = if n > self.max_step {
            self.max_step / n
        } else {
            1.0
        };
        self.last = [k * action[0], k * action[1]];
        for d in 0..2 {
            let mut p = self.pos;
            p[d] += self.last[d];
            if !self.collides(p) {
                self.pos = p;
            }
        }
        Ok(StepOutcome {
            observation: self.observation(),
            fell: false,
            terminated: false,
            ant_v5_reward: None,
        })
    }

    fn reset_at_rest(&mut self) -> hrl_agent::Result<Observation> {
        self.pos = self.start;
        self.last = [0.0; 2];
        Ok(self.observation())
    }
}

/// Four behaviours for the point mass: +x, -x, +y, -y at `speed` per step.
pub struct Compass {
    /// Distance per step.
    pub speed: f64,
}

impl BehaviourPolicies for Compass {
    fn len(&self) -> usize {
        4
    }

    fn act(&self, behaviour: usize, _low: &[f64]) -> hrl_agent::Result<Vec<f64>> {
        let s = self.speed;
        Ok(match behaviour {
            0 => vec![s, 0.0],
            1 => vec![-s, 0.0],
            2 => vec![0.0, s],
            _ => vec![0.0, -s],
        })
    }
}

/// Hand-made dynamics for [`Compass`]: behaviour `i` moves `step * l` along its axis in `l`
/// steps, from every state.
pub fn constant_models(step: f64, l: usize) -> Result<DynamicsSet> {
    let cfg = DynamicsConfig {
        hidden_sizes: vec![8],
        time_scale: l,
        ..DynamicsConfig::default()
    };
    let d = step * l as f64;
    let models = [(d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)]
        .iter()
        .map(|&(dx, dy)| DynamicsModel::constant("c", &[dx, dy, 0.0, 0.0, 0.0, 0.0, 0.0], &cfg))
        .collect::<hrl_agent::Result<Vec<_>>>()?;
    Ok(DynamicsSet::new(models)?)
}

/// Open-loop "gaits" for the Ant: behaviour `b` drives every motor with a sinusoid whose phase
/// depends on the motor and on `b`. Not a walking controller; enough to move and sometimes flip
/// the ant, which is all the loop tests need.
pub struct Sinusoids {
    /// Calls so far (the sinusoids' clock).
    pub t: Cell<u64>,
}

impl Sinusoids {
    /// The clock at 0.
    pub fn new() -> Self {
        Self { t: Cell::new(0) }
    }
}

impl BehaviourPolicies for Sinusoids {
    fn len(&self) -> usize {
        4
    }

    fn act(&self, behaviour: usize, _low: &[f64]) -> hrl_agent::Result<Vec<f64>> {
        let t = self.t.get();
        self.t.set(t + 1);
        Ok((0..8)
            .map(|j| (0.5 * t as f64 + 1.3 * j as f64 + 0.9 * behaviour as f64).sin())
            .collect())
    }
}
