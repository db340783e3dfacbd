//! Recorded runs of s^m and the training pairs cut from them.

use serde::{Deserialize, Serialize};

use super::*;
use crate::error::{AgentError, Result};
use crate::low::records::DynamicsSamples;

/// One recorded transition of s^m, as the behaviour trainer keeps them.
#[derive(Debug, Clone, Copy)]
pub struct MidTransition<'a> {
    /// s^m before the step.
    pub mid: &'a [f64],
    /// s^m after the step.
    pub next_mid: &'a [f64],
    /// The episode ended at `next_mid` (terminated or truncated): the next transition, if any,
    /// starts a new segment.
    pub done: bool,
    /// The ant fell during this step and `next_mid` is the state after the in-place recovery:
    /// the transition is not the behaviour's doing, so it is dropped and a new segment starts at
    /// `next_mid`.
    pub fell: bool,
}

/// A recorded sequence of s^m states of one behaviour, split into segments of consecutive
/// steps (episodes, or runs between falls). Training pairs are taken within segments only.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MidTrajectory {
    dim: usize,
    /// Row-major states, `len * dim` values.
    states: Vec<f64>,
    /// `starts[i]`: state `i` begins a new segment (state 0 always does).
    starts: Vec<bool>,
}

impl MidTrajectory {
    /// An empty trajectory of `dim`-dimensional states (s^m: [`MID_DIM`]).
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            states: Vec::new(),
            starts: Vec::new(),
        }
    }

    /// Appends a state. `new_segment` marks a break: the state does not follow the previous one
    /// by one step of the behaviour (a reset, a recovered fall, a gap in the recording).
    pub fn push(&mut self, mid: &[f64], new_segment: bool) -> Result<()> {
        if mid.len() != self.dim {
            return Err(AgentError::BadInput {
                field: "mid",
                expected: format!("{} values", self.dim),
                got: mid.len().to_string(),
            });
        }
        if let Some(v) = mid.iter().find(|v| !v.is_finite()) {
            return Err(AgentError::BadInput {
                field: "mid",
                expected: "finite values".into(),
                got: v.to_string(),
            });
        }
        self.states.extend_from_slice(mid);
        self.starts.push(new_segment || self.starts.is_empty());
        Ok(())
    }

    /// Builds a trajectory from transitions in recording order. A new segment starts at the
    /// first transition, after a `done`, after a `fell` (whose transition is dropped), and
    /// wherever a transition's `mid` is not bit-identical to the previous `next_mid` (a gap).
    pub fn from_transitions<'a>(
        dim: usize,
        transitions: impl IntoIterator<Item = MidTransition<'a>>,
    ) -> Result<Self> {
        let mut traj = Self::new(dim);
        // Whether the last pushed state may be continued by the next transition.
        let mut open = false;
        for tr in transitions {
            let continues = open && traj.last() == Some(tr.mid);
            if tr.fell {
                traj.push(tr.next_mid, true)?;
            } else {
                if !continues {
                    traj.push(tr.mid, true)?;
                }
                traj.push(tr.next_mid, false)?;
            }
            open = !tr.done;
        }
        Ok(traj)
    }

    /// The trajectory of the s^m samples a [`BehaviourTrainer`](crate::BehaviourTrainer) kept
    /// from the end of training: episodes end at `episode_end`, and a transition that ended its
    /// episode by a fall (`terminated`) is dropped.
    pub fn from_samples(samples: &DynamicsSamples) -> Result<Self> {
        samples.check()?;
        let mid: Vec<f64> = samples.mid.iter().map(|&v| f64::from(v)).collect();
        let next: Vec<f64> = samples.next_mid.iter().map(|&v| f64::from(v)).collect();
        Self::from_transitions(
            MID_DIM,
            (0..samples.len()).map(|i| MidTransition {
                mid: &mid[i * MID_DIM..(i + 1) * MID_DIM],
                next_mid: &next[i * MID_DIM..(i + 1) * MID_DIM],
                done: samples.episode_end[i],
                fell: samples.terminated[i],
            }),
        )
    }

    fn last(&self) -> Option<&[f64]> {
        self.len().checked_sub(1).map(|i| self.state(i))
    }

    /// Width of a state.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of states.
    pub fn len(&self) -> usize {
        self.starts.len()
    }

    /// Whether no state was recorded.
    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }

    /// State `i` (panics if `i >= len()`, like slice indexing).
    pub fn state(&self, i: usize) -> &[f64] {
        &self.states[i * self.dim..(i + 1) * self.dim]
    }

    /// Whether state `i` begins a segment.
    pub fn starts_segment(&self, i: usize) -> bool {
        self.starts[i]
    }

    /// Number of segments.
    pub fn segments(&self) -> usize {
        self.starts.iter().filter(|&&s| s).count()
    }

    /// The `(t, t + l)` index pairs with both states in the same segment, in time order.
    pub fn pairs(&self, l: usize) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let n = self.len();
        let mut seg_start = 0;
        for i in 0..=n {
            if i == n || (i > 0 && self.starts[i]) {
                // Segment [seg_start, i).
                if i - seg_start > l {
                    out.extend((seg_start..i - l).map(|t| (t, t + l)));
                }
                seg_start = i;
            }
        }
        out
    }
}
