//! The replay buffer: a ring of transitions in flat f32 arrays, sampled uniformly with
//! replacement from its own seeded RNG (Spinning Up's `ReplayBuffer`).

use std::collections::HashMap;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{AgentError, Result, check_len};
use crate::persist::{Data, TensorFile, replace_file, rng_from_meta, rng_to_meta, tensor_bytes};

/// A minibatch of transitions, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Observations, `len * obs_dim` values.
    pub obs: Vec<f32>,
    /// Actions taken, `len * act_dim` values.
    pub act: Vec<f32>,
    /// Rewards, `len` values.
    pub rew: Vec<f32>,
    /// Next observations, `len * obs_dim` values.
    pub next_obs: Vec<f32>,
    /// 1.0 where the episode *terminated* at this transition (no bootstrapping), else 0.0.
    /// Time-limit truncations are 0.0 here.
    pub done: Vec<f32>,
}

impl Batch {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rew.len()
    }

    /// Whether the batch holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.rew.is_empty()
    }

    /// Checks every field's length against `obs_dim` and `act_dim`; the error names the field.
    pub fn validate(&self, obs_dim: usize, act_dim: usize) -> Result<()> {
        let n = self.len();
        if n == 0 {
            return Err(AgentError::BadInput {
                field: "batch.rew",
                expected: "at least one transition".into(),
                got: "0".into(),
            });
        }
        check_len("batch.obs", n * obs_dim, self.obs.len())?;
        check_len("batch.act", n * act_dim, self.act.len())?;
        check_len("batch.next_obs", n * obs_dim, self.next_obs.len())?;
        check_len("batch.done", n, self.done.len())?;
        Ok(())
    }
}

/// Fixed-capacity ring buffer of `(obs, act, rew, next_obs, done)` transitions.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    done: Vec<f32>,
    /// Slot the next push writes.
    next: usize,
    rng: ChaCha8Rng,
}

const FORMAT: &str = "hrl-agent/replay-v1";

impl ReplayBuffer {
    /// An empty buffer holding up to `capacity` transitions; sampling draws from a ChaCha8 RNG
    /// seeded with `seed`. Memory grows with use, up to `capacity * (2 obs_dim + act_dim + 2)`
    /// floats.
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize, seed: u64) -> Result<Self> {
        for (field, v) in [
            ("obs_dim", obs_dim),
            ("act_dim", act_dim),
            ("capacity", capacity),
        ] {
            if v == 0 {
                return Err(AgentError::BadInput {
                    field,
                    expected: "a positive size".into(),
                    got: "0".into(),
                });
            }
        }
        Ok(Self {
            obs_dim,
            act_dim,
            capacity,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            next_obs: Vec::new(),
            done: Vec::new(),
            next: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// Transitions stored (at most the capacity).
    pub fn len(&self) -> usize {
        self.rew.len()
    }

    /// Whether nothing has been pushed yet.
    pub fn is_empty(&self) -> bool {
        self.rew.is_empty()
    }

    /// The maximum number of transitions kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Stores one transition, overwriting the oldest once full. `done` is the termination flag
    /// only: pass `false` for a time-limit truncation.
    pub fn push(
        &mut self,
        obs: &[f32],
        act: &[f32],
        rew: f32,
        next_obs: &[f32],
        done: bool,
    ) -> Result<()> {
        check_len("obs", self.obs_dim, obs.len())?;
        check_len("act", self.act_dim, act.len())?;
        check_len("next_obs", self.obs_dim, next_obs.len())?;
        let done = if done { 1.0 } else { 0.0 };
        if self.rew.len() < self.capacity {
            self.obs.extend_from_slice(obs);
            self.act.extend_from_slice(act);
            self.rew.push(rew);
            self.next_obs.extend_from_slice(next_obs);
            self.done.push(done);
        } else {
            let i = self.next;
            let (o, a) = (self.obs_dim, self.act_dim);
            self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
            self.act[i * a..(i + 1) * a].copy_from_slice(act);
            self.rew[i] = rew;
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(next_obs);
            self.done[i] = done;
        }
        self.next = (self.next + 1) % self.capacity;
        Ok(())
    }

    /// Draws `batch_size` transitions uniformly with replacement.
    pub fn sample(&mut self, batch_size: usize) -> Result<Batch> {
        let mut batch = Batch::default();
        self.sample_into(batch_size, &mut batch)?;
        Ok(batch)
    }

    /// As [`ReplayBuffer::sample`], reusing `batch`'s allocations.
    pub fn sample_into(&mut self, batch_size: usize, batch: &mut Batch) -> Result<()> {
        let mut rng = self.rng.clone();
        let drawn = self.sample_with(&mut rng, batch_size, batch, None);
        self.rng = rng;
        drawn
    }

    /// Draws `batch_size` transitions uniformly with replacement from `rng` instead of the
    /// buffer's own, so that several learners can sample one buffer in parallel, each from its
    /// own stream; `slots` (when given) receives the slot of every row drawn.
    pub(crate) fn sample_with(
        &self,
        rng: &mut ChaCha8Rng,
        batch_size: usize,
        batch: &mut Batch,
        mut slots: Option<&mut Vec<usize>>,
    ) -> Result<()> {
        if self.is_empty() {
            return Err(AgentError::EmptyReplay);
        }
        let (o, a, n) = (self.obs_dim, self.act_dim, self.len());
        batch.obs.clear();
        batch.act.clear();
        batch.rew.clear();
        batch.next_obs.clear();
        batch.done.clear();
        if let Some(s) = slots.as_deref_mut() {
            s.clear();
        }
        for _ in 0..batch_size {
            let i = rng.random_range(0..n);
            if let Some(s) = slots.as_deref_mut() {
                s.push(i);
            }
            batch.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            batch.act.extend_from_slice(&self.act[i * a..(i + 1) * a]);
            batch.rew.push(self.rew[i]);
            batch
                .next_obs
                .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            batch.done.push(self.done[i]);
        }
        Ok(())
    }

    /// The slot the next [`ReplayBuffer::push`] writes.
    pub(crate) fn next_slot(&self) -> usize {
        self.next
    }

    /// The buffer's own sampling stream (a learner of a shared buffer keeps its stream here).
    pub(crate) fn rng_mut(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    /// Writes the buffer (contents, write position and sampling-RNG state) to a safetensors
    /// file, atomically (temporary file, then rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let n = self.len();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("obs_dim".to_string(), self.obs_dim.to_string());
        meta.insert("act_dim".to_string(), self.act_dim.to_string());
        meta.insert("capacity".to_string(), self.capacity.to_string());
        meta.insert("next".to_string(), self.next.to_string());
        rng_to_meta(&self.rng, &mut meta, "rng");
        let tensors = vec![
            (
                "obs".to_string(),
                vec![n, self.obs_dim],
                Data::F32(&self.obs),
            ),
            (
                "act".to_string(),
                vec![n, self.act_dim],
                Data::F32(&self.act),
            ),
            ("rew".to_string(), vec![n], Data::F32(&self.rew)),
            (
                "next_obs".to_string(),
                vec![n, self.obs_dim],
                Data::F32(&self.next_obs),
            ),
            ("done".to_string(), vec![n], Data::F32(&self.done)),
        ];
        let path = path.as_ref();
        replace_file(path, &tensor_bytes(path, &tensors, meta)?)
    }

    /// Reads a buffer written by [`ReplayBuffer::save`]; sampling continues exactly where the
    /// saved buffer would have.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let ck = TensorFile::read(path.as_ref())?;
        ck.expect_format(FORMAT)?;
        let obs_dim = ck.meta_parse("obs_dim")?;
        let act_dim = ck.meta_parse("act_dim")?;
        let capacity = ck.meta_parse("capacity")?;
        let next = ck.meta_parse("next")?;
        let rew = ck.f32_data("rew", None)?;
        let n = rew.len();
        if n > capacity || next >= capacity.max(1) {
            return Err(ck.error(format!(
                "{n} transitions, next slot {next}, capacity {capacity}"
            )));
        }
        Ok(Self {
            obs_dim,
            act_dim,
            capacity,
            obs: ck.f32_data("obs", Some(&[n, obs_dim]))?,
            act: ck.f32_data("act", Some(&[n, act_dim]))?,
            rew,
            next_obs: ck.f32_data("next_obs", Some(&[n, obs_dim]))?,
            done: ck.f32_data("done", Some(&[n]))?,
            next,
            rng: rng_from_meta(ck.meta(), "rng").map_err(|e| ck.error(e))?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filled(capacity: usize, pushes: usize) -> ReplayBuffer {
        let mut rb = ReplayBuffer::new(2, 1, capacity, 7).expect("new");
        for i in 0..pushes {
            let x = i as f32;
            rb.push(
                &[x, -x],
                &[0.5 * x],
                x,
                &[x + 1.0, -x - 1.0],
                i.is_multiple_of(3),
            )
            .expect("push");
        }
        rb
    }

    #[test]
    fn ring_overwrites_oldest_and_samples_consistent_rows() {
        let mut rb = filled(4, 6);
        assert_eq!(rb.len(), 4);
        // Slots 0 and 1 now hold transitions 4 and 5.
        let mut rews: Vec<f32> = rb.rew.clone();
        rews.sort_by(f32::total_cmp);
        assert_eq!(rews, vec![2.0, 3.0, 4.0, 5.0]);
        let b = rb.sample(64).expect("sample");
        assert_eq!(b.len(), 64);
        b.validate(2, 1).expect("shape");
        for k in 0..64 {
            let x = b.rew[k];
            assert_eq!(&b.obs[2 * k..2 * k + 2], &[x, -x]);
            assert_eq!(b.act[k], 0.5 * x);
            assert_eq!(&b.next_obs[2 * k..2 * k + 2], &[x + 1.0, -x - 1.0]);
            assert_eq!(
                b.done[k],
                if (x as usize).is_multiple_of(3) {
                    1.0
                } else {
                    0.0
                }
            );
        }
    }

    #[test]
    fn bad_sizes_and_empty_sampling_are_errors() {
        let mut rb = ReplayBuffer::new(2, 1, 4, 0).expect("new");
        assert!(matches!(rb.sample(1), Err(AgentError::EmptyReplay)));
        let err = rb
            .push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false)
            .expect_err("short obs");
        assert!(err.to_string().contains("`obs`"), "{err}");
        assert!(ReplayBuffer::new(0, 1, 4, 0).is_err());
    }

    #[test]
    fn save_load_round_trips_contents_and_rng() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("rb.safetensors");
        let mut rb = filled(5, 7);
        rb.sample(3).expect("advance rng");
        rb.save(&path).expect("save");
        let mut back = ReplayBuffer::load(&path).expect("load");
        assert_eq!(back.obs, rb.obs);
        assert_eq!(back.done, rb.done);
        assert_eq!(back.next, rb.next);
        assert_eq!(back.sample(10).expect("a"), rb.sample(10).expect("b"));
        back.push(&[9.0, 9.0], &[9.0], 9.0, &[9.0, 9.0], false)
            .expect("push");
        rb.push(&[9.0, 9.0], &[9.0], 9.0, &[9.0, 9.0], false)
            .expect("push");
        assert_eq!(back.rew, rb.rew);
    }
}
