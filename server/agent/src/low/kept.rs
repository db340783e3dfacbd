//! The policies kept from a behaviour's best evaluations during training
//! (`train-library --keep-best`).
//!
//! Whether a policy falls at most once in ten rollouts is noisy at ten rollouts, and after first
//! clearing the bar a behaviour clears it at only some of its later evaluations: the last policy
//! is whichever the step count ends on. Keeping the best evaluated ones lets a library ship a
//! policy that was seen to meet the bar. The best of many noisy evaluations is often a lucky
//! one, though, so [`KeptCandidates`] keeps several, and `train-library --validate-rollouts`
//! chooses among them on resets none was chosen on. The final evaluation then uses resets of
//! its own (`train-library` keeps the seeds apart).

use std::cmp::Ordering;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::low::evaluate::{BehaviourEvaluation, evaluate_policy};
use crate::low::library::Policy;
use crate::low::records::{ActorTensor, EvaluationRecord, TrainedBehaviour};
use crate::low::spec::{BehaviourSpec, LibrarySpec};
use crate::persist::{Data, TensorFile, file_error, io_err, replace_file, tensor_bytes};

const KEPT_FORMAT: &str = "hrl-kept-policy";

/// A behaviour's actor as it was at one evaluation, with that evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct KeptPolicy {
    /// The evaluation the actor was kept at.
    pub evaluation: EvaluationRecord,
    /// The actor's layers, as [`crate::TrainedBehaviour::actor`] holds them.
    pub actor: Vec<ActorTensor>,
}

impl KeptPolicy {
    /// The order of evaluations, best first: fewer falls per rollout, then more progress, then
    /// the earlier one.
    pub fn rank(a: &EvaluationRecord, b: &EvaluationRecord) -> Ordering {
        // Falls per rollout compared exactly: a.falls / a.rollouts against b.falls / b.rollouts.
        let fa = u128::from(a.falls) * b.rollouts.max(1) as u128;
        let fb = u128::from(b.falls) * a.rollouts.max(1) as u128;
        fa.cmp(&fb)
            .then(b.progress.total_cmp(&a.progress))
            .then(a.env_step.cmp(&b.env_step))
    }

    /// Evaluates this policy as behaviour `behaviour` of `spec`, as [`crate::evaluate`]
    /// evaluates a library's behaviours.
    pub fn evaluate(
        &self,
        spec: &LibrarySpec,
        behaviour: &BehaviourSpec,
        rollouts: usize,
        steps: usize,
        seed: u64,
    ) -> Result<BehaviourEvaluation> {
        let policy = Policy::new(spec, &self.actor)?;
        evaluate_policy(
            spec,
            &behaviour.name,
            &behaviour.v,
            |low| policy.act(low),
            rollouts,
            steps,
            seed,
        )
    }

    /// Writes it to `path` (safetensors, the evaluation in the metadata), atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let evaluation = serde_json::to_string(&self.evaluation)
            .map_err(|e| file_error(path, format!("cannot encode the evaluation: {e}")))?;
        let names: Vec<&str> = self.actor.iter().map(|t| t.name.as_str()).collect();
        let meta = HashMap::from([
            ("format".to_string(), KEPT_FORMAT.to_string()),
            ("evaluation".to_string(), evaluation),
            // The layer order, which safetensors does not keep.
            ("tensors".to_string(), names.join(",")),
        ]);
        let tensors: Vec<_> = self
            .actor
            .iter()
            .map(|t| (t.name.clone(), t.shape.clone(), Data::F32(&t.data)))
            .collect();
        replace_file(path, &tensor_bytes(path, &tensors, meta)?)
    }

    /// Reads one written by [`KeptPolicy::save`]; None if `path` does not exist.
    pub fn load(path: &Path) -> Result<Option<Self>> {
        match std::fs::metadata(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io_err(path, e)),
            Ok(_) => {}
        }
        let f = TensorFile::read(path)?;
        f.expect_format(KEPT_FORMAT)?;
        let evaluation: EvaluationRecord = serde_json::from_str(f.meta_str("evaluation")?)
            .map_err(|e| f.error(format!("its evaluation does not parse: {e}")))?;
        let actor = f
            .meta_str("tensors")?
            .split(',')
            .map(|name| {
                let (shape, data) = f.f32(name, None)?;
                Ok(ActorTensor {
                    name: name.to_string(),
                    shape,
                    data,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Some(Self { evaluation, actor }))
    }
}

/// Up to `capacity` policies of one behaviour whose evaluations met the bar, the best by
/// [`KeptPolicy::rank`]: one file `step-<env_step>.safetensors` each in a directory of their own.
#[derive(Debug, Clone)]
pub struct KeptCandidates {
    dir: PathBuf,
    capacity: usize,
}

impl KeptCandidates {
    /// The candidates in `dir`, at most `capacity` (at least 1) of them.
    pub fn new(dir: impl Into<PathBuf>, capacity: usize) -> Self {
        Self {
            dir: dir.into(),
            capacity: capacity.max(1),
        }
    }

    fn path(&self, env_step: u64) -> PathBuf {
        self.dir.join(format!("step-{env_step}.safetensors"))
    }

    /// Offers the policy that evaluation `e` judged (`actor` gives its layers, only asked for if
    /// it is kept). It is kept if it met the bar and is among the best `capacity`; the worst
    /// is then dropped. Returns whether it was kept.
    pub fn offer(
        &self,
        e: &EvaluationRecord,
        actor: impl FnOnce() -> Result<Vec<ActorTensor>>,
    ) -> Result<bool> {
        if !e.meets_bar {
            return Ok(false);
        }
        let kept = self.load()?;
        let worst_kept = kept.get(self.capacity - 1);
        if worst_kept.is_some_and(|k| KeptPolicy::rank(e, &k.evaluation) != Ordering::Less) {
            return Ok(false);
        }
        std::fs::create_dir_all(&self.dir).map_err(|err| io_err(&self.dir, err))?;
        KeptPolicy {
            evaluation: e.clone(),
            actor: actor()?,
        }
        .save(&self.path(e.env_step))?;
        // `e` ranks above the `capacity`-th best, and so above everything from there on.
        for k in kept.iter().skip(self.capacity - 1) {
            let path = self.path(k.evaluation.env_step);
            if path != self.path(e.env_step) {
                std::fs::remove_file(&path).map_err(|err| io_err(&path, err))?;
            }
        }
        Ok(true)
    }

    /// Every candidate, best first; none if the directory does not exist.
    pub fn load(&self) -> Result<Vec<KeptPolicy>> {
        let entries = match std::fs::read_dir(&self.dir) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(io_err(&self.dir, e)),
            Ok(entries) => entries,
        };
        let mut kept = Vec::new();
        for entry in entries {
            let path = entry.map_err(|e| io_err(&self.dir, e))?.path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            // Anything else (a temporary file of an interrupted write) is not a candidate.
            if name.starts_with("step-") && name.ends_with(".safetensors") {
                kept.extend(KeptPolicy::load(&path)?);
            }
        }
        kept.sort_by(|a, b| KeptPolicy::rank(&a.evaluation, &b.evaluation));
        Ok(kept)
    }
}

impl TrainedBehaviour {
    /// The same behaviour with the actor of `kept` instead of the last one.
    pub fn with_kept(self, kept: KeptPolicy) -> Self {
        Self {
            actor: kept.actor,
            policy_env_step: Some(kept.evaluation.env_step),
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(falls: u64, progress: f64, meets_bar: bool) -> EvaluationRecord {
        EvaluationRecord {
            env_step: 1000,
            library_env_steps: 8000,
            train_secs: 1.5,
            progress,
            drift: 0.5,
            falls,
            rollouts: 10,
            meets_bar,
        }
    }

    fn at(env_step: u64, falls: u64, progress: f64, meets_bar: bool) -> EvaluationRecord {
        EvaluationRecord {
            env_step,
            ..record(falls, progress, meets_bar)
        }
    }

    fn actor(x: f32) -> Vec<ActorTensor> {
        vec![ActorTensor {
            name: "l0.bias".into(),
            shape: vec![1],
            data: vec![x],
        }]
    }

    #[test]
    fn evaluations_rank_by_fall_rate_then_progress_then_age() {
        let rank = |a: &EvaluationRecord, b: &EvaluationRecord| KeptPolicy::rank(a, b);
        assert_eq!(
            rank(&at(5, 0, 7.0, true), &at(1, 1, 9.0, true)),
            Ordering::Less
        );
        assert_eq!(
            rank(&at(5, 1, 9.5, true), &at(1, 1, 9.0, true)),
            Ordering::Less
        );
        assert_eq!(
            rank(&at(5, 1, 9.0, true), &at(1, 1, 9.0, true)),
            Ordering::Greater
        );
        // 2 falls in 40 rollouts is a lower rate than 1 in 10.
        let forty = EvaluationRecord {
            rollouts: 40,
            ..at(5, 2, 1.0, true)
        };
        assert_eq!(rank(&forty, &at(1, 1, 9.0, true)), Ordering::Less);
    }

    #[test]
    fn candidates_keep_the_best_passing_evaluations_up_to_their_capacity() {
        let dir = tempfile::tempdir().expect("tempdir");
        let c = KeptCandidates::new(dir.path().join("behaviour-3"), 2);
        assert!(c.load().expect("load").is_empty());
        let asked = std::cell::Cell::new(0);
        let offer = |e: EvaluationRecord| {
            c.offer(&e, || {
                asked.set(asked.get() + 1);
                Ok(actor(e.env_step as f32))
            })
            .expect("offer")
        };
        assert!(offer(at(1, 1, 9.0, true)));
        assert!(!offer(at(2, 0, 9.9, false)), "it missed the bar");
        assert!(offer(at(3, 2, 9.0, true)), "there was room");
        assert!(offer(at(4, 1, 9.5, true)), "better than step 3, which goes");
        assert!(!offer(at(5, 1, 9.0, true)), "ties step 1, which came first");
        assert!(offer(at(6, 0, 7.0, true)), "better than step 1, which goes");
        assert_eq!(asked.get(), 4, "layers asked for only of the kept ones");
        let kept = c.load().expect("load");
        let steps: Vec<u64> = kept.iter().map(|k| k.evaluation.env_step).collect();
        assert_eq!(steps, [6, 4]);
        assert_eq!(kept[0].actor, actor(6.0));
        // A smaller capacity later keeps only the best.
        let one = KeptCandidates::new(dir.path().join("behaviour-3"), 1);
        assert!(
            one.offer(&at(7, 0, 8.0, true), || Ok(actor(7.0)))
                .expect("offer")
        );
        let steps: Vec<u64> = one
            .load()
            .expect("load")
            .iter()
            .map(|k| k.evaluation.env_step)
            .collect();
        assert_eq!(steps, [7]);
    }

    #[test]
    fn a_saved_policy_loads_back_equal_and_a_missing_one_is_none() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("behaviour-0.safetensors");
        assert_eq!(KeptPolicy::load(&path).expect("load"), None);
        let kept = KeptPolicy {
            evaluation: record(0, 9.25, true),
            actor: vec![
                ActorTensor {
                    name: "l0.bias".into(),
                    shape: vec![3],
                    data: vec![0.5, -1.0, 2.0],
                },
                ActorTensor {
                    name: "l0.weight".into(),
                    shape: vec![2, 3],
                    data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                },
            ],
        };
        kept.save(&path).expect("save");
        assert_eq!(KeptPolicy::load(&path).expect("load"), Some(kept));
        std::fs::write(&path, b"not safetensors").expect("write");
        assert!(KeptPolicy::load(&path).is_err());
    }
}
