//! The policy kept from a behaviour's best evaluation during training
//! (`train-library --keep-best`).
//!
//! Whether a policy falls at most once in ten rollouts is noisy at ten rollouts, and after first
//! clearing the bar a behaviour clears it at only some of its later evaluations: the last policy
//! is whichever the step count ends on. Keeping the best evaluated one lets a library ship a
//! policy that was seen to meet the bar. The final evaluation should then use resets the choice
//! was not made on (`train-library` keeps the two seeds apart).

use std::collections::HashMap;
use std::path::Path;

use crate::error::Result;
use crate::low::behaviour::{ActorTensor, EvaluationRecord};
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
    /// Whether evaluation `e` should replace the one kept (`kept`, None if none yet): it meets
    /// the bar and falls less often, or as often with more progress.
    pub fn improves(e: &EvaluationRecord, kept: Option<&EvaluationRecord>) -> bool {
        let fall_rate = |r: &EvaluationRecord| r.falls as f64 / r.rollouts.max(1) as f64;
        e.meets_bar
            && kept.is_none_or(|k| {
                let (a, b) = (fall_rate(e), fall_rate(k));
                a < b || (a == b && e.progress > k.progress)
            })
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

    #[test]
    fn only_a_passing_evaluation_with_fewer_falls_or_more_progress_replaces_the_kept_one() {
        assert!(!KeptPolicy::improves(&record(0, 9.0, false), None));
        assert!(KeptPolicy::improves(&record(1, 9.0, true), None));
        let kept = record(1, 9.0, true);
        assert!(KeptPolicy::improves(&record(0, 7.0, true), Some(&kept)));
        assert!(KeptPolicy::improves(&record(1, 9.5, true), Some(&kept)));
        assert!(!KeptPolicy::improves(&record(1, 9.0, true), Some(&kept)));
        assert!(!KeptPolicy::improves(&record(1, 8.0, true), Some(&kept)));
        assert!(!KeptPolicy::improves(&record(0, 9.9, false), Some(&kept)));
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
