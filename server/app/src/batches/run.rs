//! One run, self-contained: the seam that `hrl-server run --spec FILE --index N` and the
//! queue share (DESIGN §7).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hrl_agent::tasks::{TaskName, TaskObserver, TaskProgress, TaskResult, TaskSpec};
use hrl_agent::{BehaviourLibrary, DynamicsSet};
use hrl_sim::{Recording, VideoOptions};
use serde::{Deserialize, Serialize};

use crate::bounds::Limits;
use crate::error::ServerError;
use crate::libraries::{Libraries, meta};
use crate::store::ArtefactState;
use crate::store::Store;
use crate::store::s3::{S3Bucket, S3Url};

use super::config::BatchesConfig;
use super::spec::BatchSpec;

/// Name of the directory, inside a library's directory, that holds its dynamics models
/// (`DynamicsSet::save` / `load`).
pub const DYNAMICS_DIR: &str = "dynamics";

/// Parses a batch spec file's text and returns its run `index` (for `hrl-server run`).
pub fn run_of_spec(
    json: &str,
    index: usize,
    max_runs: usize,
    limits: &Limits,
) -> Result<TaskSpec, ServerError> {
    let spec = BatchSpec::parse(json)?;
    let runs = spec.expand(max_runs, limits)?;
    let n = runs.len();
    runs.into_iter().nth(index).ok_or_else(|| {
        ServerError::invalid(
            "--index",
            format!("{index} is out of range: the batch has {n} runs (indices 0..{n})"),
        )
    })
}

/// Runs one task against the library in `library_dir` and the dynamics models in its
/// `dynamics/` directory, filmed when `video` is given. The single code path of the batch
/// queue and `hrl-server run`. Blocking and CPU-bound: call it on a worker thread.
pub fn execute_run(
    spec: &TaskSpec,
    library_dir: &Path,
    observer: &mut dyn TaskObserver,
    video: Option<VideoOptions>,
) -> Result<(TaskResult, Option<Recording>), ServerError> {
    let dynamics_dir = library_dir.join(DYNAMICS_DIR);
    if !dynamics_dir.is_dir() {
        return Err(ServerError::precondition(format!(
            "the library at {} has no {DYNAMICS_DIR}/ directory (its mid-level dynamics \
             models); train them first (hrl agent train-dynamics LIBRARY, or the train-library \
             binary, which writes them) and submit again",
            library_dir.display()
        )));
    }
    let library = BehaviourLibrary::load(library_dir)?;
    let dynamics = DynamicsSet::load(&dynamics_dir)?;
    Ok(match video {
        Some(video) => {
            let (result, recording) =
                hrl_agent::tasks::run_task_filmed(spec, &library, &dynamics, observer, video)?;
            (result, Some(recording))
        }
        None => (
            hrl_agent::tasks::run_task(spec, &library, &dynamics, observer)?,
            None,
        ),
    })
}

/// The library directory `hrl-server run` uses without `--library-dir`: the spec's library
/// (or the newest usable one with the task's gear) in `data_dir`, checksums verified.
pub fn library_dir_in_data_dir(
    data_dir: &Path,
    wanted: Option<&str>,
    task: TaskName,
) -> Result<PathBuf, ServerError> {
    let store = Arc::new(Store::open(&data_dir.join(crate::store::DATABASE_FILE))?);
    let storage: Arc<dyn crate::store::ArtefactStorage> =
        Arc::new(crate::store::LocalDirStorage::new(data_dir)?);
    let libraries = Libraries::new(store, storage, 1, 1);
    let id = resolve_library(&libraries, wanted, task)?;
    libraries.verified_dir(&id)
}

/// The library a run uses: `wanted` (an id or a name), else the newest usable library
/// with the task's gear.
pub(super) fn resolve_library(
    libraries: &Libraries,
    wanted: Option<&str>,
    task: TaskName,
) -> Result<String, ServerError> {
    let libs = libraries.list()?;
    let usable = |state: ArtefactState| state == ArtefactState::Ok;
    match wanted {
        // An id (`lib-...`, or an imported library's directory name) first, then a name.
        Some(w) if libs.iter().any(|l| l.id == w) => {
            let rec = libs
                .iter()
                .find(|l| l.id == w)
                .ok_or_else(|| ServerError::LibraryNotFound { id: w.to_owned() })?;
            if !usable(rec.state) {
                return Err(ServerError::precondition(format!(
                    "library '{w}' is {} ({}); train it again or name another one in \
                     \"library\"",
                    rec.state.as_str(),
                    rec.state_reason
                )));
            }
            Ok(rec.id.clone())
        }
        Some(name) => libs
            .iter()
            .rev()
            .find(|l| usable(l.state) && meta(l).name == name)
            .map(|l| l.id.clone())
            .ok_or_else(|| ServerError::LibraryNotFound {
                id: name.to_owned(),
            }),
        None => {
            let gear = task.gear();
            libs.iter()
                .rev()
                .find(|l| usable(l.state) && meta(l).gear == gear)
                .map(|l| l.id.clone())
                .ok_or_else(|| {
                    ServerError::precondition(format!(
                        "no usable library with gear {gear} (the gear of task {}): train \
                         one (hrl behaviours train) or name one in the spec's \"library\"",
                        task.as_str()
                    ))
                })
        }
    }
}

/// What `hrl-server run --out FILE` writes (temp file, then rename): the run's result, or why
/// it failed. A cluster backend ingests it exactly as the queue records a local run's end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunOutcome {
    /// The run finished: `{"result": TaskResult}`.
    Result(Box<TaskResult>),
    /// The run failed: `{"error": {"code": "INVALID_ARGUMENT", "message": "..."}}`.
    Error {
        /// The gRPC code the error maps to, by name.
        code: String,
        /// What went wrong.
        message: String,
    },
}

impl RunOutcome {
    /// The outcome of a run that ended with `result`.
    pub fn of(result: &Result<TaskResult, ServerError>) -> Self {
        match result {
            Ok(r) => Self::Result(Box::new(r.clone())),
            Err(e) => Self::Error {
                code: format!("{:?}", e.code()),
                message: e.to_string(),
            },
        }
    }

    /// Writes it to `path` atomically: a file (temp file, then rename) or an `s3://` object
    /// (one PUT).
    pub fn write(&self, path: &Path) -> Result<(), ServerError> {
        let json = serde_json::to_vec(self)
            .map_err(|e| ServerError::Store(format!("serialising the run's outcome: {e}")))?;
        match s3_url(path) {
            Some(url) => {
                let url = url?;
                S3Bucket::from_env(&url.bucket)?.put(&url.key, json)
            }
            None => hrl_agent::write_atomic(path, &json)
                .map_err(|e| ServerError::io(format!("writing --out {}", path.display()), e)),
        }
    }

    /// Reads the outcome at `path`; `None` when there is none (yet).
    pub fn read(path: &Path) -> Result<Option<Self>, ServerError> {
        match std::fs::read(path) {
            Ok(bytes) => {
                serde_json::from_slice(&bytes)
                    .map(Some)
                    .map_err(|e| ServerError::DataLoss {
                        message: format!("{} is not a run outcome document: {e}", path.display()),
                    })
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(ServerError::io(format!("reading {}", path.display()), e)),
        }
    }
}

/// `path` as an `s3://` URL, if it is one.
fn s3_url(path: &Path) -> Option<Result<S3Url, ServerError>> {
    path.to_str().and_then(S3Url::parse)
}

/// The text of `--spec`: a file or an `s3://` object.
fn read_spec(path: &Path) -> Result<String, ServerError> {
    let bytes = match s3_url(path) {
        Some(url) => {
            let url = url?;
            S3Bucket::from_env(&url.bucket)?
                .get(&url.key)?
                .ok_or_else(|| ServerError::invalid("--spec", format!("{url} does not exist")))?
        }
        None => std::fs::read(path)
            .map_err(|e| ServerError::io(format!("reading --spec {}", path.display()), e))?,
    };
    String::from_utf8(bytes)
        .map_err(|_| ServerError::invalid("--spec", format!("{} is not UTF-8", path.display())))
}

/// A local directory for `--library-dir`: the directory itself, or an `s3://` upload downloaded
/// (and verified) into `<tmp>/hrl-libraries/<sha256>` once. A key ending in a sha256 (as the
/// exports write them) must hold exactly that content.
fn library_input(path: &Path) -> Result<PathBuf, ServerError> {
    let Some(url) = s3_url(path) else {
        return Ok(path.to_path_buf());
    };
    let url = url?;
    let last = url.key.rsplit('/').next().unwrap_or_default();
    let expect = (last.len() == 64 && last.bytes().all(|b| b.is_ascii_hexdigit())).then_some(last);
    let bucket = S3Bucket::from_env(&url.bucket)?;
    let sha = match expect {
        Some(sha) => sha.to_owned(),
        None => {
            bucket
                .digest(&url.key)?
                .ok_or_else(|| {
                    ServerError::invalid("--library-dir", format!("{url} holds no upload"))
                })?
                .sha256
        }
    };
    let cache = std::env::temp_dir().join("hrl-libraries");
    std::fs::create_dir_all(&cache)
        .map_err(|e| ServerError::io(format!("creating {}", cache.display()), e))?;
    let dir = cache.join(&sha);
    if crate::store::artefacts::digest_path(&dir)?.is_some_and(|d| d.sha256 == sha) {
        return Ok(dir);
    }
    let _ = std::fs::remove_dir_all(&dir);
    bucket.download_dir(&url.key, &dir, Some(&sha))?;
    Ok(dir)
}

/// Observer of `hrl-server run`: logs progress every 5 s and, given a file, writes the latest
/// [`TaskProgress`] there (temp file, then rename) every second, where a cluster backend's
/// coordinator reads it; never stops the run.
#[derive(Debug, Default)]
pub struct LogObserver {
    last_log: Option<Instant>,
    last_write: Option<Instant>,
    progress_file: Option<PathBuf>,
}

impl LogObserver {
    /// An observer that also writes its progress to `file`.
    pub fn writing_to(file: Option<&Path>) -> Self {
        Self {
            progress_file: file.map(Path::to_path_buf),
            ..Self::default()
        }
    }
}

impl TaskObserver for LogObserver {
    fn progress(&mut self, p: &TaskProgress) -> bool {
        let due = |t: Option<Instant>, every| t.is_none_or(|t| t.elapsed() >= every);
        if due(self.last_log, Duration::from_secs(5)) {
            self.last_log = Some(Instant::now());
            tracing::info!(env_steps = p.env_steps, phase = %p.phase, fraction = p.fraction, "progress");
        }
        if let Some(file) = &self.progress_file
            && due(self.last_write, Duration::from_secs(1))
        {
            self.last_write = Some(Instant::now());
            let written = serde_json::to_vec(p)
                .map_err(std::io::Error::other)
                .and_then(|json| hrl_agent::write_atomic(file, &json));
            if let Err(e) = written {
                tracing::warn!(file = %file.display(), error = %e, "cannot write the progress file");
            }
        }
        true
    }
}

/// `hrl-server run --spec FILE --index N [--library-dir DIR] [--progress FILE]`: run `index`
/// of the batch spec in `spec_path`, once, with [`execute_run`] (the queue's code path).
/// Without `library_dir` the spec's library is looked up in `data_dir`.
pub fn run_once(
    spec_path: &Path,
    index: usize,
    library_dir: Option<&Path>,
    progress_file: Option<&Path>,
    data_dir: &Path,
    cfg: &BatchesConfig,
    limits: &Limits,
) -> Result<TaskResult, ServerError> {
    let text = read_spec(spec_path)?;
    let spec = BatchSpec::parse(&text)?;
    // A cluster task's spec file carries the limits its batch was accepted under.
    let (limits, max_runs) = match &spec.server_limits {
        Some(server) => (&server.limits, server.max_runs_per_batch),
        None => (limits, cfg.max_runs_per_batch),
    };
    let run = run_of_spec(&text, index, max_runs, limits)?;
    let dir = match library_dir {
        Some(d) => library_input(d)?,
        None => library_dir_in_data_dir(data_dir, spec.library.as_deref(), run.task)?,
    };
    let span = tracing::info_span!("batch_run", spec = %spec_path.display(), run = index);
    let _entered = span.enter();
    tracing::info!(task = run.task.as_str(), seed = run.seed, library = %dir.display(), "run started");
    let (result, _) = execute_run(
        &run,
        &dir,
        &mut LogObserver::writing_to(progress_file),
        None,
    )?;
    Ok(result)
}
