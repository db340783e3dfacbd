//! TensorBoard event files: an operation's progress as scalars, under
//! `<data_dir>/tensorboard/<operation id>/` (a library training's behaviours each in a
//! subdirectory, TensorBoard's "runs"), so that `tensorboard --logdir DATA/tensorboard` shows
//! every training and exploration as it runs.
//!
//! The format is TensorFlow's: TFRecord framing (length, masked CRC-32C of the length, the
//! bytes, masked CRC-32C of the bytes) around protobuf `Event` messages; the messages used are
//! declared here with prost, field numbers as in `tensorflow/core/util/event.proto` and
//! `summary.proto`. Files are appended to, as TensorBoard expects (it reads them while they
//! grow); a crash can leave a cut last record, which readers skip.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};

use prost::Message;

use crate::error::ServerError;
use crate::operation::{OperationRecord, TrainingProgress};
use hrl_agent::tasks::TaskResult;

/// Directory of the event files, inside the data directory.
pub const TENSORBOARD_DIR: &str = "tensorboard";

/// `tensorflow.Event` (the fields used).
#[derive(Clone, PartialEq, Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(string, optional, tag = "3")]
    file_version: Option<String>,
    #[prost(message, optional, tag = "5")]
    summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with a `simple_value`. That field is in a oneof there, so it
/// has presence: a 0.0 must still be written, or readers see no value at all.
#[derive(Clone, PartialEq, Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// TFRecord's masked CRC-32C.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord around `data`.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

fn wall_time() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// An event file being written (one per operation and server run: TensorBoard merges the
/// files of a directory, so a resumed operation adds a file beside the first).
#[derive(Debug)]
pub struct EventFile {
    file: File,
    path: PathBuf,
}

impl EventFile {
    /// Creates `dir` and a new event file in it, headed by the file-version event.
    pub fn create(dir: &Path) -> Result<Self, ServerError> {
        std::fs::create_dir_all(dir)
            .map_err(|e| ServerError::io(format!("creating {}", dir.display()), e))?;
        let now = wall_time();
        let name = format!(
            "events.out.tfevents.{}.hrl-server.{}",
            now as u64,
            uuid::Uuid::new_v4().simple()
        );
        let path = dir.join(name);
        let file = OpenOptions::new()
            .create_new(true)
            .append(true)
            .open(&path)
            .map_err(|e| ServerError::io(format!("creating {}", path.display()), e))?;
        let mut this = Self { file, path };
        this.write(&Event {
            wall_time: now,
            step: 0,
            file_version: Some("brain.Event:2".to_owned()),
            summary: None,
        })?;
        Ok(this)
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends the scalars `values` at `step` (non-finite values are left out).
    pub fn scalars(&mut self, step: u64, values: &[(String, f64)]) -> Result<(), ServerError> {
        let value: Vec<SummaryValue> = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(tag, v)| SummaryValue {
                tag: tag.clone(),
                simple_value: Some(*v as f32),
            })
            .collect();
        if value.is_empty() {
            return Ok(());
        }
        self.write(&Event {
            wall_time: wall_time(),
            step: i64::try_from(step).unwrap_or(i64::MAX),
            file_version: None,
            summary: Some(Summary { value }),
        })
    }

    fn write(&mut self, event: &Event) -> Result<(), ServerError> {
        self.file
            .write_all(&record(&event.encode_to_vec()))
            .map_err(|e| ServerError::io(format!("writing {}", self.path.display()), e))
    }
}

/// One group of scalars of a progress report: a TensorBoard run (`""`: the operation's own
/// directory), a step and the values at it.
pub type ScalarGroup = (String, u64, Vec<(String, f64)>);

/// What a progress report says as scalars. A library training gives one run per behaviour
/// (named after it: `episodes`, `falls`, `updates`, `mean_return_10`, `critic_loss`, ...
/// at that behaviour's environment steps, so that TensorBoard draws the behaviours over one
/// another); other operations give their counters (`nodes_visited`, `frontier`, `falls`, ...)
/// at `env_steps` (or `work_done`). Each run is a directory of its own because TensorBoard
/// expects the steps of one file to grow.
pub fn progress_scalars(p: &TrainingProgress) -> Vec<ScalarGroup> {
    let mut groups = Vec::new();
    for b in &p.behaviours {
        let mut values = vec![
            ("episodes".to_owned(), b.episodes as f64),
            ("falls".to_owned(), b.falls as f64),
            ("updates".to_owned(), b.updates as f64),
        ];
        for (what, v) in [
            ("last_episode_return", b.last_episode_return),
            ("mean_return_10", b.mean_return_10),
            ("critic_loss", b.critic_loss),
            ("actor_loss", b.actor_loss),
        ] {
            if let Some(v) = v {
                values.push((what.to_owned(), v));
            }
        }
        groups.push((run_name(&b.name), b.env_steps, values));
    }
    if !p.counters.is_empty() {
        let step = p
            .counters
            .get("env_steps")
            .or_else(|| p.counters.get("work_done"))
            .copied()
            .unwrap_or(0.0);
        let values = p
            .counters
            .iter()
            .filter(|(k, _)| !matches!(k.as_str(), "work_done" | "work_total"))
            .map(|(k, v)| (k.clone(), *v))
            .collect();
        groups.push((String::new(), step.max(0.0) as u64, values));
    }
    groups
}

/// A behaviour's name as a directory name: what is not a letter, digit, `+`, `-` or `_`
/// becomes `_` (and a name that would be empty, `_`).
fn run_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "_".to_owned() } else { s }
}

/// The event log of one operation: its progress, appended at most as often as the
/// operation's record is stored.
#[derive(Debug)]
pub struct OperationLog {
    dir: PathBuf,
    /// One file per run, made at its first write.
    files: BTreeMap<String, EventFile>,
    /// What was last written, so that an unchanged progress is not written again.
    last: Vec<ScalarGroup>,
}

impl OperationLog {
    /// The log of operation `id` under `data_dir`.
    pub fn new(data_dir: &Path, id: &str) -> Self {
        Self {
            dir: operation_dir(data_dir, id),
            files: BTreeMap::new(),
            last: Vec::new(),
        }
    }

    /// Appends `record`'s progress if it changed. Errors are logged, never returned: the
    /// event log must not stop the work it records.
    pub fn write(&mut self, record: &OperationRecord) {
        let groups = progress_scalars(&record.progress);
        if groups == self.last {
            return;
        }
        for (run, step, values) in &groups {
            if let Err(e) = self.append(run, *step, values) {
                tracing::warn!(op = %record.id, error = %e, "cannot write a TensorBoard event file");
            }
        }
        self.last = groups;
    }

    fn append(
        &mut self,
        run: &str,
        step: u64,
        values: &[(String, f64)],
    ) -> Result<(), ServerError> {
        let file = match self.files.entry(run.to_owned()) {
            std::collections::btree_map::Entry::Occupied(f) => f.into_mut(),
            std::collections::btree_map::Entry::Vacant(v) => {
                v.insert(EventFile::create(&self.dir.join(run))?)
            }
        };
        file.scalars(step, values)
    }
}

/// Writes a finished batch run's events into its own TensorBoard run of the batch's
/// directory (`<index>-<task>-s<seed>/`): its curve (`curve`: success or waypoints reached)
/// at the steps it was measured, then its metrics, `falls` and `wall_secs` at its last step.
/// Errors are logged: the run's result is recorded whatever happens here.
pub fn write_batch_run(data_dir: &Path, batch: &str, index: u32, result: &TaskResult) {
    let run = format!("{index:04}-{}-s{}", result.task.as_str(), result.seed);
    let written =
        EventFile::create(&operation_dir(data_dir, batch).join(&run)).and_then(|mut f| {
            for p in &result.curve {
                f.scalars(p.env_steps, &[("curve".to_owned(), p.value)])?;
            }
            let mut values: Vec<(String, f64)> = result
                .metrics
                .iter()
                .map(|(k, v)| (format!("metrics/{k}"), *v))
                .collect();
            values.push(("falls".to_owned(), result.falls as f64));
            values.push(("wall_secs".to_owned(), result.wall_secs));
            f.scalars(result.env_steps, &values)
        });
    if let Err(e) = written {
        tracing::warn!(batch, run = index, error = %e, "cannot write the run's TensorBoard events");
    }
}

/// The event directory of operation or batch `id`.
pub fn operation_dir(data_dir: &Path, id: &str) -> PathBuf {
    data_dir.join(TENSORBOARD_DIR).join(id)
}

/// The event files of operation or batch `id` as (path relative to its directory, bytes): its
/// own and its runs' (`<run>/events.out.tfevents...`), in path order; none when it wrote none.
/// Blocking.
pub fn operation_files(data_dir: &Path, id: &str) -> Result<Vec<(String, Vec<u8>)>, ServerError> {
    let root = operation_dir(data_dir, id);
    let mut files = Vec::new();
    collect(&root, "", &mut files)?;
    files.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(files)
}

/// The event files in `dir` (and, at the top, in its subdirectories) into `out`.
fn collect(dir: &Path, prefix: &str, out: &mut Vec<(String, Vec<u8>)>) -> Result<(), ServerError> {
    let io = |e| ServerError::io(format!("reading {}", dir.display()), e);
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(e)),
    };
    for entry in entries {
        let entry = entry.map_err(io)?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let kind = entry.file_type().map_err(io)?;
        if kind.is_dir() && prefix.is_empty() {
            collect(&entry.path(), &format!("{name}/"), out)?;
        } else if kind.is_file() && name.starts_with("events.out.tfevents.") {
            let bytes = std::fs::read(entry.path()).map_err(io)?;
            out.push((format!("{prefix}{name}"), bytes));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_frame_with_tensorflows_masked_crc() {
        // TFRecord of the empty string, as TensorFlow writes it.
        let r = record(b"");
        assert_eq!(r.len(), 16);
        assert_eq!(&r[..8], &[0; 8]);
        assert_eq!(masked_crc(b""), 0xa282_ead8);
        // crc32c("123456789") is 0xe3069283 (the CRC-32C check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    }

    #[test]
    fn an_event_file_holds_the_version_then_the_scalars() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let mut f = EventFile::create(dir.path())?;
        f.scalars(10, &[("a".to_owned(), 1.5), ("nan".to_owned(), f64::NAN)])?;
        f.scalars(11, &[("zero".to_owned(), 0.0)])?;
        let bytes = std::fs::read(f.path()).map_err(|e| ServerError::io("read", e))?;
        let mut events = Vec::new();
        let mut rest = bytes.as_slice();
        while !rest.is_empty() {
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap_or_default()) as usize;
            let data = &rest[12..12 + len];
            let crc = u32::from_le_bytes(rest[12 + len..16 + len].try_into().unwrap_or_default());
            assert_eq!(crc, masked_crc(data));
            events.push(Event::decode(data).map_err(|e| ServerError::Store(e.to_string()))?);
            rest = &rest[16 + len..];
        }
        assert_eq!(events.len(), 3);
        // A zero is on the wire (the field has presence).
        let zero = events[2].summary.as_ref().map(|s| s.value[0].simple_value);
        assert_eq!(zero, Some(Some(0.0)));
        assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
        assert_eq!(events[1].step, 10);
        let values = &events[1]
            .summary
            .as_ref()
            .map(|s| s.value.clone())
            .unwrap_or_default();
        assert_eq!(values.len(), 1, "NaN is left out: {values:?}");
        assert_eq!(
            (values[0].tag.as_str(), values[0].simple_value),
            ("a", Some(1.5))
        );
        Ok(())
    }
}
