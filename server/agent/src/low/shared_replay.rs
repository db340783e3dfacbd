//! The replay buffer of shared-buffer training ([`crate::Training::Shared`]): every
//! behaviour's transitions, each with the change of s^m over it, from which a minibatch's
//! rewards are recomputed for whichever behaviour it trains.

use std::collections::HashMap;
use std::path::Path;

use hrl_sim::ACTION_DIM;
use rand_chacha::ChaCha8Rng;

use crate::error::Result;
use crate::low::replay::{Batch, ReplayBuffer};
use crate::low::reward::MID_DIM;
use crate::low::spec::LibrarySpec;
use crate::persist::{Data, TensorFile, write_tensors};

/// One environment step as a replay buffer stores it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Collected {
    pub(crate) obs: Vec<f32>,
    pub(crate) act: Vec<f32>,
    /// The reward of the behaviour that collected it.
    pub(crate) reward: f32,
    pub(crate) next_obs: Vec<f32>,
    pub(crate) terminated: bool,
    /// `next_mid - mid`: what any behaviour's reward is recomputed from.
    pub(crate) change: [f32; MID_DIM],
}

/// Format tag of a shared-training checkpoint's `shared.json`.
pub const SHARED_CHECKPOINT_FORMAT: &str = "hrl-agent/shared-checkpoint-v1";
const REPLAY_FILE: &str = "replay.safetensors";
const CHANGES_FILE: &str = "changes.safetensors";

/// The shared replay buffer: the transitions, and the change of s^m of each, slot for slot.
#[derive(Debug, Clone)]
pub(crate) struct SharedReplay {
    buffer: ReplayBuffer,
    /// `len * MID_DIM` values, row `i` belonging to the buffer's slot `i`.
    changes: Vec<f32>,
}

impl SharedReplay {
    pub(crate) fn new(obs_dim: usize, capacity: usize, seed: u64) -> Result<Self> {
        Ok(Self {
            buffer: ReplayBuffer::new(obs_dim, ACTION_DIM, capacity, seed)?,
            changes: Vec::new(),
        })
    }

    pub(crate) fn push(&mut self, c: &Collected) -> Result<()> {
        let slot = self.buffer.next_slot();
        // The stored reward is the collector's; every draw recomputes it.
        self.buffer
            .push(&c.obs, &c.act, c.reward, &c.next_obs, c.terminated)?;
        if slot * MID_DIM == self.changes.len() {
            self.changes.extend_from_slice(&c.change);
        } else {
            self.changes[slot * MID_DIM..(slot + 1) * MID_DIM].copy_from_slice(&c.change);
        }
        Ok(())
    }

    /// Transitions stored.
    pub(crate) fn len(&self) -> usize {
        self.buffer.len()
    }

    /// Most transitions it keeps.
    pub(crate) fn capacity(&self) -> usize {
        self.buffer.capacity()
    }

    /// A minibatch drawn with `rng`, its rewards those of behaviour `v` under `spec`'s reward.
    pub(crate) fn sample_relabelled(
        &self,
        rng: &mut ChaCha8Rng,
        batch_size: usize,
        batch: &mut Batch,
        slots: &mut Vec<usize>,
        spec: &LibrarySpec,
        v: &[f64],
    ) -> Result<()> {
        self.buffer
            .sample_with(rng, batch_size, batch, Some(&mut *slots))?;
        for (k, &i) in slots.iter().enumerate() {
            let mut change = [0.0; MID_DIM];
            for (d, &s) in change
                .iter_mut()
                .zip(&self.changes[i * MID_DIM..(i + 1) * MID_DIM])
            {
                *d = f64::from(s);
            }
            let act = &batch.act[k * ACTION_DIM..(k + 1) * ACTION_DIM];
            let fell = batch.done[k] > 0.5;
            batch.rew[k] = spec
                .reward
                .reward_of_change(&change, v, &spec.reward_weights, act, fell)
                as f32;
        }
        Ok(())
    }

    pub(crate) fn save(&self, dir: &Path) -> Result<()> {
        self.buffer.save(dir.join(REPLAY_FILE))?;
        let n = self.len();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), SHARED_CHECKPOINT_FORMAT.to_string());
        write_tensors(
            &dir.join(CHANGES_FILE),
            &[("changes".into(), vec![n, MID_DIM], Data::F32(&self.changes))],
            meta,
        )
    }

    pub(crate) fn load(dir: &Path) -> Result<Self> {
        let buffer = ReplayBuffer::load(dir.join(REPLAY_FILE))?;
        let tf = TensorFile::read(&dir.join(CHANGES_FILE))?;
        tf.expect_format(SHARED_CHECKPOINT_FORMAT)?;
        let changes = tf.f32_data("changes", Some(&[buffer.len(), MID_DIM]))?;
        Ok(Self { buffer, changes })
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::low::reward::RewardKind;

    fn collected(i: usize) -> Collected {
        let x = i as f32;
        Collected {
            obs: vec![x, -x],
            act: vec![0.05 * x; ACTION_DIM],
            reward: -99.0,
            next_obs: vec![x + 1.0, -x - 1.0],
            terminated: i.is_multiple_of(3),
            change: [0.01 * x, -0.02 * x, 0.001, 0.0, 0.0, 0.0, 0.003 * x],
        }
    }

    #[test]
    fn draws_are_relabelled_for_the_behaviour_being_updated_falls_included() {
        let spec = LibrarySpec {
            reward: RewardKind::Progress {
                healthy: 1.0,
                forward_weight: 4.0,
                max_speed: Some(2.0),
                lateral_weight: 2.0,
                ctrl_cost_weight: 0.5,
                fall_penalty: 10.0,
            },
            ..LibrarySpec::default()
        };
        // A ring of 10 slots after 25 pushes: the changes must follow their transitions.
        let mut replay = SharedReplay::new(2, 10, 0).expect("new");
        for i in 0..25 {
            replay.push(&collected(i)).expect("push");
        }
        assert_eq!(replay.len(), 10);
        let behaviours = spec.behaviours();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut batch, mut slots) = (Batch::default(), Vec::new());
        let mut rewards = Vec::new();
        for b in &behaviours {
            replay
                .sample_relabelled(&mut rng, 64, &mut batch, &mut slots, &spec, &b.v)
                .expect("sample");
            for (k, &slot) in slots.iter().enumerate() {
                let i = batch.obs[2 * k] as usize;
                assert!((15..25).contains(&i), "row {i} was overwritten");
                let c = collected(i);
                let change = c.change.map(f64::from);
                let fall = if c.terminated { 10.0 } else { 0.0 };
                let expect = (spec.reward.reward_of_change(
                    &change,
                    &b.v,
                    &spec.reward_weights,
                    &c.act,
                    false,
                ) - fall) as f32;
                assert_eq!(batch.rew[k], expect, "behaviour {}, row {i}", b.name);
                assert_eq!(
                    &replay.changes[slot * MID_DIM..(slot + 1) * MID_DIM],
                    &c.change
                );
            }
            rewards.push(batch.rew[0]);
        }
        // The same transition pays differently for +x and -x.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        replay
            .sample_relabelled(&mut rng, 1, &mut batch, &mut slots, &spec, &behaviours[0].v)
            .expect("sample");
        let plus = batch.rew[0];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        replay
            .sample_relabelled(&mut rng, 1, &mut batch, &mut slots, &spec, &behaviours[1].v)
            .expect("sample");
        assert!(plus > batch.rew[0], "+x {plus} vs -x {}", batch.rew[0]);
        assert!(rewards.iter().all(|&r| r != -99.0));
    }
}
