//! Batch records: the `batches` and `batch_runs` tables (see [`super::migrations`]).
//!
//! A run's state only moves forward through guarded updates (`... WHERE state = 'QUEUED'`),
//! each in its own transaction, so a run is claimed by one worker at most, and a finished run
//! (its result recorded with its SUCCEEDED state in one statement) is never run or counted
//! again — not after a cancel race, not after a crash.

use std::collections::BTreeMap;

use rusqlite::{OptionalExtension as _, Row, params};
use serde::{Deserialize, Serialize};

use super::{Store, parse_json, to_i64};
use crate::error::ServerError;

/// Where one run of a batch stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum RunState {
    /// Waiting for a worker thread.
    Queued,
    /// A worker runs it.
    Running,
    /// Finished; its result is recorded.
    Succeeded,
    /// Stopped by an error.
    Failed,
    /// Stopped, or never started, because the batch was cancelled.
    Cancelled,
}

impl RunState {
    /// Every state, in lifecycle order.
    pub const ALL: [RunState; 5] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    /// The name stored in SQLite (`QUEUED`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "QUEUED",
            Self::Running => "RUNNING",
            Self::Succeeded => "SUCCEEDED",
            Self::Failed => "FAILED",
            Self::Cancelled => "CANCELLED",
        }
    }

    /// Parses a stored name.
    pub fn parse(s: &str) -> Result<Self, ServerError> {
        Self::ALL
            .into_iter()
            .find(|st| st.as_str() == s)
            .ok_or_else(|| {
                ServerError::Store(format!(
                    "batch run state {s:?} in the database is not one this server knows"
                ))
            })
    }

    /// SUCCEEDED, FAILED or CANCELLED: nothing changes any more.
    pub fn is_done(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }
}

/// Where a batch's runs execute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// The server's own worker threads (`batches.max_concurrent_runs` at once).
    #[default]
    Local,
    /// One Slurm job array per batch (`batches.slurm`), results through a shared directory.
    Slurm,
}

impl Backend {
    /// Every backend.
    pub const ALL: [Backend; 2] = [Self::Local, Self::Slurm];

    /// The name in configs, specs and SQLite (`local`, `slurm`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Local => "local",
            Self::Slurm => "slurm",
        }
    }

    /// Parses a stored name.
    pub fn parse(s: &str) -> Result<Self, ServerError> {
        Self::ALL
            .into_iter()
            .find(|b| b.as_str() == s)
            .ok_or_else(|| {
                ServerError::Store(format!(
                    "batch backend {s:?} in the database is not one this server knows"
                ))
            })
    }
}

/// One row of `batches`.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchRecord {
    /// `batch-...`.
    pub id: String,
    /// The spec's name.
    pub name: String,
    /// Where its runs execute.
    pub backend: Backend,
    /// The spec as submitted.
    pub spec_json: String,
    /// CancelBatch was called.
    pub cancel_requested: bool,
    /// Creation time, ms since the epoch.
    pub created_ms: i64,
    /// Last change, ms since the epoch.
    pub updated_ms: i64,
    /// Notable events, oldest first.
    pub notes: Vec<String>,
}

/// One row of `batch_runs`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    /// The batch.
    pub batch_id: String,
    /// Position in the expanded batch.
    pub index: u32,
    /// Task name (`free_space`, ...).
    pub task: String,
    /// The run's seed.
    pub seed: u64,
    /// The run's `TaskSpec` as JSON (task, seed, overrides).
    pub spec_json: String,
    /// The library it runs with.
    pub library_id: String,
    /// Its state.
    pub state: RunState,
    /// How many times a worker claimed it.
    pub attempts: u32,
    /// What went wrong (FAILED, CANCELLED).
    pub error: Option<String>,
    /// The `TaskResult` as JSON (SUCCEEDED only; `None` when not asked for).
    pub result_json: Option<String>,
    /// Environment steps of the finished run.
    pub env_steps: u64,
    /// Wall-clock seconds of the finished run.
    pub wall_secs: f64,
    /// When the last attempt started, ms since the epoch.
    pub started_ms: Option<i64>,
    /// When it finished, ms since the epoch.
    pub finished_ms: Option<i64>,
    /// Its job on the backend's engine (the Slurm array job id), once submitted there.
    pub backend_job: Option<String>,
    /// The array task of `backend_job` that runs it (None: the task id is the run's index).
    pub backend_task: Option<u32>,
}

impl RunRecord {
    /// The id of the array task that runs it: `backend_task`, else its index.
    pub fn task_id(&self) -> u32 {
        self.backend_task.unwrap_or(self.index)
    }
}

/// Runs per state (every state present, 0 when none).
pub type RunCounts = BTreeMap<RunState, u64>;

/// What the start-up recovery did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    /// (batch, run) left RUNNING by a crash or a stop, now QUEUED again.
    pub requeued: Vec<(String, u32)>,
    /// (batch, run) left RUNNING, now FAILED (`batches.on_restart = "fail"`).
    pub failed: Vec<(String, u32)>,
    /// Unfinished runs of cancelled batches, now CANCELLED.
    pub cancelled: usize,
}

fn empty_counts() -> RunCounts {
    RunState::ALL.into_iter().map(|s| (s, 0)).collect()
}

const BATCH_COLUMNS: &str =
    "id, name, spec_json, cancel_requested, created_ms, updated_ms, notes_json, backend";

struct BatchRow {
    id: String,
    name: String,
    spec_json: String,
    cancel_requested: bool,
    created_ms: i64,
    updated_ms: i64,
    notes_json: String,
    backend: String,
}

impl BatchRow {
    fn read(r: &Row<'_>) -> rusqlite::Result<Self> {
        Ok(Self {
            id: r.get(0)?,
            name: r.get(1)?,
            spec_json: r.get(2)?,
            cancel_requested: r.get(3)?,
            created_ms: r.get(4)?,
            updated_ms: r.get(5)?,
            notes_json: r.get(6)?,
            backend: r.get(7)?,
        })
    }

    fn decode(self) -> Result<BatchRecord, ServerError> {
        Ok(BatchRecord {
            notes: parse_json(&self.notes_json, "batches.notes_json")?,
            backend: Backend::parse(&self.backend)?,
            id: self.id,
            name: self.name,
            spec_json: self.spec_json,
            cancel_requested: self.cancel_requested,
            created_ms: self.created_ms,
            updated_ms: self.updated_ms,
        })
    }
}

/// Columns of a run without its result (`NULL` in the result's place).
const RUN_COLUMNS: &str = "batch_id, run_index, task, seed, spec_json, library_id, state, \
                           attempts, error, NULL, env_steps, wall_secs, started_ms, finished_ms, \
                           backend_job, backend_task";
/// The same with the result.
const RUN_COLUMNS_WITH_RESULT: &str = "batch_id, run_index, task, seed, spec_json, library_id, \
                                       state, attempts, error, result_json, env_steps, \
                                       wall_secs, started_ms, finished_ms, backend_job, \
                                       backend_task";

struct RunRow {
    batch_id: String,
    index: i64,
    task: String,
    seed: i64,
    spec_json: String,
    library_id: String,
    state: String,
    attempts: i64,
    error: Option<String>,
    result_json: Option<String>,
    env_steps: i64,
    wall_secs: f64,
    started_ms: Option<i64>,
    finished_ms: Option<i64>,
    backend_job: Option<String>,
    backend_task: Option<i64>,
}

impl RunRow {
    fn read(r: &Row<'_>) -> rusqlite::Result<Self> {
        Ok(Self {
            batch_id: r.get(0)?,
            index: r.get(1)?,
            task: r.get(2)?,
            seed: r.get(3)?,
            spec_json: r.get(4)?,
            library_id: r.get(5)?,
            state: r.get(6)?,
            attempts: r.get(7)?,
            error: r.get(8)?,
            result_json: r.get(9)?,
            env_steps: r.get(10)?,
            wall_secs: r.get(11)?,
            started_ms: r.get(12)?,
            finished_ms: r.get(13)?,
            backend_job: r.get(14)?,
            backend_task: r.get(15)?,
        })
    }

    fn decode(self) -> Result<RunRecord, ServerError> {
        Ok(RunRecord {
            state: RunState::parse(&self.state)?,
            index: u32::try_from(self.index).map_err(|_| {
                ServerError::Store(format!("run index {} is not valid", self.index))
            })?,
            // Seeds are stored as the i64 with the same bits (SQLite has no u64).
            seed: self.seed as u64,
            attempts: u32::try_from(self.attempts).unwrap_or(u32::MAX),
            env_steps: u64::try_from(self.env_steps).unwrap_or(0),
            batch_id: self.batch_id,
            task: self.task,
            spec_json: self.spec_json,
            library_id: self.library_id,
            error: self.error,
            result_json: self.result_json,
            wall_secs: self.wall_secs,
            started_ms: self.started_ms,
            finished_ms: self.finished_ms,
            backend_job: self.backend_job,
            backend_task: self.backend_task.and_then(|t| u32::try_from(t).ok()),
        })
    }
}

fn db(context: impl Into<String>) -> impl FnOnce(rusqlite::Error) -> ServerError {
    let context = context.into();
    move |e| ServerError::db(context, e)
}

fn batch_exists(conn: &rusqlite::Connection, id: &str) -> Result<bool, ServerError> {
    conn.query_row("SELECT 1 FROM batches WHERE id = ?1", [id], |_| Ok(()))
        .optional()
        .map(|row| row.is_some())
        .map_err(db(format!("reading batch {id}")))
}

fn push_note(
    conn: &rusqlite::Connection,
    batch: &str,
    note: &str,
    now_ms: i64,
) -> Result<(), ServerError> {
    conn.execute(
        "UPDATE batches SET notes_json = json_insert(notes_json, '$[#]', ?2), updated_ms = ?3 \
         WHERE id = ?1",
        params![batch, note, now_ms],
    )
    .map_err(db(format!("noting on batch {batch}")))?;
    Ok(())
}

/// SQL condition: the `batch_runs` row belongs to a `local` batch.
const LOCAL_RUN: &str = "batch_id IN (SELECT id FROM batches WHERE backend = 'local')";

impl Store {
    /// Records a new batch and all its runs (QUEUED) in one transaction.
    pub fn insert_batch(&self, batch: &BatchRecord, runs: &[RunRecord]) -> Result<(), ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        tx.execute(
            "INSERT INTO batches (id, name, spec_json, cancel_requested, created_ms, updated_ms, \
             notes_json, backend) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![
                batch.id,
                batch.name,
                batch.spec_json,
                batch.cancel_requested,
                batch.created_ms,
                batch.updated_ms,
                super::json(&batch.notes, "notes")?,
                batch.backend.as_str(),
            ],
        )
        .map_err(db(format!("writing batch {}", batch.id)))?;
        {
            let mut stmt = tx
                .prepare(
                    "INSERT INTO batch_runs (batch_id, run_index, task, seed, spec_json, \
                     library_id, state) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                )
                .map_err(db("writing batch runs"))?;
            for r in runs {
                stmt.execute(params![
                    r.batch_id,
                    r.index,
                    r.task,
                    r.seed as i64,
                    r.spec_json,
                    r.library_id,
                    r.state.as_str(),
                ])
                .map_err(db(format!(
                    "writing run {} of batch {}",
                    r.index, r.batch_id
                )))?;
            }
        }
        tx.commit()
            .map_err(db(format!("recording batch {}", batch.id)))
    }

    /// One batch.
    pub fn get_batch(&self, id: &str) -> Result<Option<BatchRecord>, ServerError> {
        let row = self
            .conn()
            .query_row(
                &format!("SELECT {BATCH_COLUMNS} FROM batches WHERE id = ?1"),
                [id],
                BatchRow::read,
            )
            .optional()
            .map_err(db(format!("reading batch {id}")))?;
        row.map(BatchRow::decode).transpose()
    }

    /// Deletes a batch whose runs are all finished, with its runs, in one transaction:
    /// `Some(true)` when deleted, `Some(false)` when some run is QUEUED or RUNNING, `None`
    /// when there is no such batch.
    pub fn delete_finished_batch(&self, id: &str) -> Result<Option<bool>, ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        if !batch_exists(&tx, id)? {
            return Ok(None);
        }
        let unfinished: i64 = tx
            .query_row(
                "SELECT COUNT(*) FROM batch_runs WHERE batch_id = ?1 AND state IN ('QUEUED', \
                 'RUNNING')",
                [id],
                |r| r.get(0),
            )
            .map_err(db(format!("counting the unfinished runs of batch {id}")))?;
        if unfinished > 0 {
            return Ok(Some(false));
        }
        tx.execute("DELETE FROM batch_runs WHERE batch_id = ?1", [id])
            .map_err(db(format!("deleting the runs of batch {id}")))?;
        tx.execute("DELETE FROM batches WHERE id = ?1", [id])
            .map_err(db(format!("deleting batch {id}")))?;
        tx.commit().map_err(db(format!("deleting batch {id}")))?;
        Ok(Some(true))
    }

    /// Every batch, oldest first.
    pub fn list_batches(&self) -> Result<Vec<BatchRecord>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(&format!(
                "SELECT {BATCH_COLUMNS} FROM batches ORDER BY created_ms, id"
            ))
            .map_err(db("listing batches"))?;
        let rows = stmt
            .query_map([], BatchRow::read)
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(db("listing batches"))?;
        rows.into_iter().map(BatchRow::decode).collect()
    }

    /// The runs of a batch in index order, with their results when `with_results`.
    pub fn batch_runs(&self, id: &str, with_results: bool) -> Result<Vec<RunRecord>, ServerError> {
        let columns = if with_results {
            RUN_COLUMNS_WITH_RESULT
        } else {
            RUN_COLUMNS
        };
        let conn = self.conn();
        let mut stmt = conn
            .prepare(&format!(
                "SELECT {columns} FROM batch_runs WHERE batch_id = ?1 ORDER BY run_index"
            ))
            .map_err(db(format!("reading the runs of batch {id}")))?;
        let rows = stmt
            .query_map([id], RunRow::read)
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(db(format!("reading the runs of batch {id}")))?;
        rows.into_iter().map(RunRow::decode).collect()
    }

    /// One run, without its result.
    pub fn batch_run(&self, id: &str, index: u32) -> Result<Option<RunRecord>, ServerError> {
        let row = self
            .conn()
            .query_row(
                &format!(
                    "SELECT {RUN_COLUMNS} FROM batch_runs WHERE batch_id = ?1 AND run_index = ?2"
                ),
                params![id, index],
                RunRow::read,
            )
            .optional()
            .map_err(db(format!("reading run {index} of batch {id}")))?;
        row.map(RunRow::decode).transpose()
    }

    /// Runs per state for every batch (one grouped count query, no rows read).
    pub fn run_counts_by_batch(&self) -> Result<BTreeMap<String, RunCounts>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare("SELECT batch_id, state, COUNT(*) FROM batch_runs GROUP BY batch_id, state")
            .map_err(db("counting batch runs"))?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, i64>(2)?,
                ))
            })
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(db("counting batch runs"))?;
        let mut out: BTreeMap<String, RunCounts> = BTreeMap::new();
        for (batch, state, n) in rows {
            let state = RunState::parse(&state)?;
            *out.entry(batch)
                .or_insert_with(empty_counts)
                .entry(state)
                .or_default() += u64::try_from(n).unwrap_or(0);
        }
        Ok(out)
    }

    /// Runs per state over all batches (for the metrics endpoint: one count query).
    pub fn run_state_counts(&self) -> Result<RunCounts, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare("SELECT state, COUNT(*) FROM batch_runs GROUP BY state")
            .map_err(db("counting batch runs"))?;
        let rows = stmt
            .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(db("counting batch runs"))?;
        let mut out = empty_counts();
        for (state, n) in rows {
            *out.entry(RunState::parse(&state)?).or_default() += u64::try_from(n).unwrap_or(0);
        }
        Ok(out)
    }

    /// Every QUEUED run of a `local` batch as (batch, index), oldest batch first, in index
    /// order (what the worker threads run).
    pub fn queued_runs(&self) -> Result<Vec<(String, u32)>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(
                "SELECT r.batch_id, r.run_index FROM batch_runs r JOIN batches b \
                 ON b.id = r.batch_id WHERE r.state = 'QUEUED' AND b.backend = 'local' \
                 ORDER BY b.created_ms, b.id, r.run_index",
            )
            .map_err(db("listing queued runs"))?;
        let rows = stmt
            .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, u32>(1)?)))
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(db("listing queued runs"))?;
        Ok(rows)
    }

    /// Claims a QUEUED run for a worker: RUNNING, one more attempt. `None` when it is no
    /// longer QUEUED (cancelled meanwhile, or claimed already).
    pub fn claim_run(
        &self,
        id: &str,
        index: u32,
        now_ms: i64,
    ) -> Result<Option<RunRecord>, ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        let n = tx
            .execute(
                "UPDATE batch_runs SET state = 'RUNNING', attempts = attempts + 1, \
                 started_ms = ?3, error = NULL WHERE batch_id = ?1 AND run_index = ?2 \
                 AND state = 'QUEUED'",
                params![id, index, now_ms],
            )
            .map_err(db(format!("claiming run {index} of batch {id}")))?;
        if n == 0 {
            return Ok(None);
        }
        tx.execute(
            "UPDATE batches SET updated_ms = ?2 WHERE id = ?1",
            params![id, now_ms],
        )
        .map_err(db(format!("touching batch {id}")))?;
        let row = tx
            .query_row(
                &format!(
                    "SELECT {RUN_COLUMNS} FROM batch_runs WHERE batch_id = ?1 AND run_index = ?2"
                ),
                params![id, index],
                RunRow::read,
            )
            .map_err(db(format!("reading run {index} of batch {id}")))?;
        tx.commit()
            .map_err(db(format!("claiming run {index} of batch {id}")))?;
        row.decode().map(Some)
    }

    /// Ends a RUNNING run: its final state, error, and (SUCCEEDED) result, in one statement.
    /// Returns `false` when the run was not RUNNING (nothing is written then).
    #[allow(clippy::too_many_arguments)]
    pub fn finish_run(
        &self,
        id: &str,
        index: u32,
        state: RunState,
        error: Option<&str>,
        result_json: Option<&str>,
        env_steps: u64,
        wall_secs: f64,
        now_ms: i64,
    ) -> Result<bool, ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        let n = tx
            .execute(
                "UPDATE batch_runs SET state = ?3, error = ?4, result_json = ?5, env_steps = ?6, \
                 wall_secs = ?7, finished_ms = ?8 WHERE batch_id = ?1 AND run_index = ?2 \
                 AND state = 'RUNNING'",
                params![
                    id,
                    index,
                    state.as_str(),
                    error,
                    result_json,
                    to_i64(env_steps, "env_steps")?,
                    wall_secs,
                    now_ms
                ],
            )
            .map_err(db(format!("finishing run {index} of batch {id}")))?;
        tx.execute(
            "UPDATE batches SET updated_ms = ?2 WHERE id = ?1",
            params![id, now_ms],
        )
        .map_err(db(format!("touching batch {id}")))?;
        tx.commit()
            .map_err(db(format!("finishing run {index} of batch {id}")))?;
        Ok(n > 0)
    }

    /// Puts a RUNNING run back in the queue (the server is stopping); `false` if it was not
    /// RUNNING.
    pub fn requeue_run(
        &self,
        id: &str,
        index: u32,
        note: &str,
        now_ms: i64,
    ) -> Result<bool, ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        let n = tx
            .execute(
                "UPDATE batch_runs SET state = 'QUEUED' WHERE batch_id = ?1 AND run_index = ?2 \
                 AND state = 'RUNNING'",
                params![id, index],
            )
            .map_err(db(format!("requeueing run {index} of batch {id}")))?;
        if n > 0 {
            push_note(&tx, id, note, now_ms)?;
        }
        tx.commit()
            .map_err(db(format!("requeueing run {index} of batch {id}")))?;
        Ok(n > 0)
    }

    /// Marks a batch cancelled and its QUEUED runs CANCELLED, in one transaction; returns how
    /// many queued runs it cancelled (`None`: no such batch). RUNNING runs are left to their
    /// workers, which stop them.
    pub fn cancel_batch(&self, id: &str, now_ms: i64) -> Result<Option<u64>, ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        let was: Option<bool> = tx
            .query_row(
                "SELECT cancel_requested FROM batches WHERE id = ?1",
                [id],
                |r| r.get(0),
            )
            .optional()
            .map_err(db(format!("reading batch {id}")))?;
        let Some(was) = was else {
            return Ok(None);
        };
        let n = tx
            .execute(
                "UPDATE batch_runs SET state = 'CANCELLED', error = 'cancelled before it \
                 started', finished_ms = ?2 WHERE batch_id = ?1 AND state = 'QUEUED'",
                params![id, now_ms],
            )
            .map_err(db(format!("cancelling batch {id}")))?;
        if !was {
            tx.execute(
                "UPDATE batches SET cancel_requested = 1 WHERE id = ?1",
                [id],
            )
            .map_err(db(format!("cancelling batch {id}")))?;
            push_note(
                &tx,
                id,
                &format!("cancelled by request ({n} queued runs cancelled)"),
                now_ms,
            )?;
        }
        tx.commit().map_err(db(format!("cancelling batch {id}")))?;
        Ok(Some(n as u64))
    }

    /// Start-up recovery, in one transaction: unfinished runs of cancelled batches become
    /// CANCELLED; runs left RUNNING (a crash, a `kill -9`, a stop) become QUEUED again when
    /// `requeue`, else FAILED; each batch gets a note. Finished runs are left alone.
    ///
    /// A run left RUNNING was interrupted by a server that died (a stop requeues its runs), so
    /// its crash count goes up; at `max_crashes` it is FAILED even when `requeue`, so that a
    /// run which brings the server down cannot do it again at every start.
    pub fn recover_batch_runs(
        &self,
        requeue: bool,
        max_crashes: u32,
        now_ms: i64,
    ) -> Result<Recovery, ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        let cancelled = tx
            .execute(
                "UPDATE batch_runs SET state = 'CANCELLED', error = 'cancelled (the server \
                 restarted after the cancel)', finished_ms = ?1 WHERE state IN ('QUEUED', \
                 'RUNNING') AND batch_id IN (SELECT id FROM batches WHERE cancel_requested = 1)",
                [now_ms],
            )
            .map_err(db("recovering cancelled batches"))?;
        // Runs on another engine were not interrupted: they go on there, and the backend
        // re-attaches to them by their job id.
        tx.execute(
            &format!("UPDATE batch_runs SET crashes = crashes + 1 WHERE state = 'RUNNING' AND {LOCAL_RUN}"),
            [],
        )
        .map_err(db("counting interrupted runs"))?;
        let interrupted: Vec<(String, u32, i64, i64)> = {
            let mut stmt = tx
                .prepare(&format!(
                    "SELECT batch_id, run_index, attempts, crashes FROM batch_runs WHERE state = \
                     'RUNNING' AND {LOCAL_RUN} ORDER BY batch_id, run_index"
                ))
                .map_err(db("listing interrupted runs"))?;
            stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
                .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
                .map_err(db("listing interrupted runs"))?
        };
        let mut recovery = Recovery {
            cancelled,
            ..Recovery::default()
        };
        for (batch, index, attempts, crashes) in interrupted {
            if crashes >= i64::from(max_crashes) {
                let reason = format!(
                    "the server died {crashes} times while this run ran (batches.max_crashes = \
                     {max_crashes}); failed rather than run again in case it is what brings the \
                     server down: check its overrides (sizes, budgets) before retrying it"
                );
                tx.execute(
                    "UPDATE batch_runs SET state = 'FAILED', error = ?3, finished_ms = ?4 \
                     WHERE batch_id = ?1 AND run_index = ?2",
                    params![batch, index, reason, now_ms],
                )
                .map_err(db(format!("failing run {index} of batch {batch}")))?;
                push_note(&tx, &batch, &format!("run {index}: {reason}"), now_ms)?;
                recovery.failed.push((batch, index));
            } else if requeue {
                tx.execute(
                    "UPDATE batch_runs SET state = 'QUEUED' WHERE batch_id = ?1 AND run_index = ?2",
                    params![batch, index],
                )
                .map_err(db(format!("requeueing run {index} of batch {batch}")))?;
                push_note(
                    &tx,
                    &batch,
                    &format!(
                        "run {index} was interrupted (attempt {attempts}) by a server restart; \
                         requeued to run again from the start"
                    ),
                    now_ms,
                )?;
                recovery.requeued.push((batch, index));
            } else {
                tx.execute(
                    "UPDATE batch_runs SET state = 'FAILED', error = 'interrupted by a server \
                     restart (batches.on_restart = \"fail\")', finished_ms = ?3 \
                     WHERE batch_id = ?1 AND run_index = ?2",
                    params![batch, index, now_ms],
                )
                .map_err(db(format!("failing run {index} of batch {batch}")))?;
                push_note(
                    &tx,
                    &batch,
                    &format!("run {index} was interrupted by a server restart; marked FAILED"),
                    now_ms,
                )?;
                recovery.failed.push((batch, index));
            }
        }
        tx.commit().map_err(db("recovering batch runs"))?;
        Ok(recovery)
    }

    /// The QUEUED and RUNNING runs of every batch on `backend`, oldest batch first, in index
    /// order, with the cancel flag of their batch.
    pub fn active_runs_on(&self, backend: Backend) -> Result<Vec<(RunRecord, bool)>, ServerError> {
        let conn = self.conn();
        let columns = RUN_COLUMNS
            .split(", ")
            .map(|c| {
                if c == "NULL" {
                    c.to_owned()
                } else {
                    format!("r.{c}")
                }
            })
            .collect::<Vec<_>>()
            .join(", ");
        let mut stmt = conn
            .prepare(&format!(
                "SELECT {columns}, b.cancel_requested FROM batch_runs r JOIN batches b \
                 ON b.id = r.batch_id WHERE r.state IN ('QUEUED', 'RUNNING') AND b.backend = ?1 \
                 ORDER BY b.created_ms, b.id, r.run_index"
            ))
            .map_err(db("listing active runs"))?;
        let rows = stmt
            .query_map([backend.as_str()], |r| {
                // The cancel flag follows the run's columns.
                Ok((
                    RunRow::read(r)?,
                    r.get::<_, bool>(RUN_COLUMNS.split(", ").count())?,
                ))
            })
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(db("listing active runs"))?;
        rows.into_iter()
            .map(|(row, cancel)| Ok((row.decode()?, cancel)))
            .collect()
    }

    /// Records `job` as the backend job of the QUEUED runs of batch `id` in `runs`, each
    /// `(run index, array task id)` (those no longer QUEUED, cancelled meanwhile, are left
    /// alone). One transaction.
    pub fn set_backend_job(
        &self,
        id: &str,
        runs: &[(u32, u32)],
        job: &str,
    ) -> Result<(), ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        {
            let mut stmt = tx
                .prepare(
                    "UPDATE batch_runs SET backend_job = ?3, backend_task = ?4 WHERE batch_id = ?1 \
                     AND run_index = ?2 AND state = 'QUEUED'",
                )
                .map_err(db("recording a backend job"))?;
            for &(i, task) in runs {
                stmt.execute(params![id, i, job, task])
                    .map_err(db(format!("recording job {job} for run {i} of batch {id}")))?;
            }
        }
        tx.commit()
            .map_err(db(format!("recording job {job} for batch {id}")))
    }

    /// Every job id recorded for a run of batch `id` (any state).
    pub fn backend_jobs(&self, id: &str) -> Result<Vec<String>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(
                "SELECT DISTINCT backend_job FROM batch_runs WHERE batch_id = ?1 \
                 AND backend_job IS NOT NULL ORDER BY backend_job",
            )
            .map_err(db(format!("reading the jobs of batch {id}")))?;
        let rows = stmt
            .query_map([id], |r| r.get(0))
            .and_then(Iterator::collect::<rusqlite::Result<Vec<String>>>)
            .map_err(db(format!("reading the jobs of batch {id}")))?;
        Ok(rows)
    }

    /// Queues the FAILED runs of batch `id` again (no result, no error, no job, crash count
    /// reset; the attempt count goes on), clears the batch's cancel flag and notes the retry, in
    /// one transaction. Returns the indices queued (`None`: no such batch).
    pub fn retry_failed_runs(
        &self,
        id: &str,
        now_ms: i64,
    ) -> Result<Option<Vec<u32>>, ServerError> {
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(db("starting a transaction"))?;
        if !batch_exists(&tx, id)? {
            return Ok(None);
        }
        let indices: Vec<u32> = {
            let mut stmt = tx
                .prepare(
                    "SELECT run_index FROM batch_runs WHERE batch_id = ?1 AND state = 'FAILED' \
                     ORDER BY run_index",
                )
                .map_err(db(format!("reading the failed runs of batch {id}")))?;
            stmt.query_map([id], |r| r.get(0))
                .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
                .map_err(db(format!("reading the failed runs of batch {id}")))?
        };
        if !indices.is_empty() {
            tx.execute(
                "UPDATE batch_runs SET state = 'QUEUED', error = NULL, result_json = NULL, \
                 env_steps = 0, wall_secs = 0, finished_ms = NULL, backend_job = NULL, \
                 backend_task = NULL, crashes = 0 WHERE batch_id = ?1 AND state = 'FAILED'",
                [id],
            )
            .map_err(db(format!("requeueing the failed runs of batch {id}")))?;
            tx.execute(
                "UPDATE batches SET cancel_requested = 0 WHERE id = ?1",
                [id],
            )
            .map_err(db(format!("retrying batch {id}")))?;
            let list: Vec<String> = indices.iter().map(u32::to_string).collect();
            push_note(
                &tx,
                id,
                &format!("retry: the failed runs {} queued again", list.join(", ")),
                now_ms,
            )?;
        }
        tx.commit().map_err(db(format!("retrying batch {id}")))?;
        Ok(Some(indices))
    }

    /// Runs queued or running over all batches (the queue limit).
    pub fn unfinished_run_count(&self) -> Result<u64, ServerError> {
        let n: i64 = self
            .conn()
            .query_row(
                "SELECT COUNT(*) FROM batch_runs WHERE state IN ('QUEUED', 'RUNNING')",
                [],
                |r| r.get(0),
            )
            .map_err(db("counting unfinished runs"))?;
        Ok(u64::try_from(n).unwrap_or(0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::DATABASE_FILE;

    fn store() -> (tempfile::TempDir, Store) {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let s = Store::open(&dir.path().join(DATABASE_FILE)).unwrap_or_else(|e| panic!("{e}"));
        (dir, s)
    }

    fn batch(id: &str, n: u32) -> (BatchRecord, Vec<RunRecord>) {
        batch_on(id, n, Backend::Local)
    }

    fn batch_on(id: &str, n: u32, backend: Backend) -> (BatchRecord, Vec<RunRecord>) {
        let b = BatchRecord {
            id: id.into(),
            name: "t".into(),
            backend,
            spec_json: "{}".into(),
            cancel_requested: false,
            created_ms: 1,
            updated_ms: 1,
            notes: vec![],
        };
        let runs = (0..n)
            .map(|i| RunRecord {
                batch_id: id.into(),
                index: i,
                task: "free_space".into(),
                seed: u64::MAX - u64::from(i),
                spec_json: "{}".into(),
                library_id: "lib-x".into(),
                state: RunState::Queued,
                attempts: 0,
                error: None,
                result_json: None,
                env_steps: 0,
                wall_secs: 0.0,
                started_ms: None,
                finished_ms: None,
                backend_job: None,
                backend_task: None,
            })
            .collect();
        (b, runs)
    }

    fn ok<T>(r: Result<T, ServerError>) -> T {
        r.unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn lifecycle_claims_once_and_finishes_once() {
        let (_d, s) = store();
        let (b, runs) = batch("batch-1", 3);
        ok(s.insert_batch(&b, &runs));
        assert_eq!(ok(s.queued_runs()).len(), 3);
        let r = ok(s.claim_run("batch-1", 0, 5)).unwrap_or_else(|| panic!("claim"));
        assert_eq!(
            (r.state, r.attempts, r.seed),
            (RunState::Running, 1, u64::MAX)
        );
        assert!(ok(s.claim_run("batch-1", 0, 5)).is_none(), "claimed twice");
        assert!(ok(s.finish_run(
            "batch-1",
            0,
            RunState::Succeeded,
            None,
            Some("{\"x\":1}"),
            7,
            0.5,
            6
        )));
        assert!(
            !ok(s.finish_run("batch-1", 0, RunState::Failed, Some("x"), None, 0, 0.0, 7)),
            "a finished run stays finished"
        );
        let all = ok(s.batch_runs("batch-1", true));
        assert_eq!(all[0].result_json.as_deref(), Some("{\"x\":1}"));
        assert_eq!(all[0].state, RunState::Succeeded);
        assert!(ok(s.batch_runs("batch-1", false))[0].result_json.is_none());
        // Cancel: queued runs at once; a running one is left to its worker.
        ok(s.claim_run("batch-1", 1, 8));
        assert_eq!(ok(s.cancel_batch("batch-1", 9)), Some(1));
        assert_eq!(ok(s.cancel_batch("nope", 9)), None);
        let counts = &ok(s.run_counts_by_batch())["batch-1"];
        assert_eq!(counts[&RunState::Succeeded], 1);
        assert_eq!(counts[&RunState::Running], 1);
        assert_eq!(counts[&RunState::Cancelled], 1);
        assert_eq!(ok(s.run_state_counts())[&RunState::Queued], 0);
        let b = ok(s.get_batch("batch-1")).unwrap_or_else(|| panic!("batch"));
        assert!(b.cancel_requested);
        assert_eq!(b.notes.len(), 1, "{:?}", b.notes);
    }

    #[test]
    fn recovery_requeues_running_and_keeps_results() {
        let (_d, s) = store();
        let (b, runs) = batch("batch-2", 3);
        ok(s.insert_batch(&b, &runs));
        ok(s.claim_run("batch-2", 0, 1));
        ok(s.finish_run(
            "batch-2",
            0,
            RunState::Succeeded,
            None,
            Some("{}"),
            1,
            1.0,
            2,
        ));
        ok(s.claim_run("batch-2", 1, 3));
        let rec = ok(s.recover_batch_runs(true, 3, 4));
        assert_eq!(rec.requeued, vec![("batch-2".to_owned(), 1)]);
        assert_eq!(
            ok(s.queued_runs()),
            vec![("batch-2".into(), 1), ("batch-2".into(), 2)]
        );
        let r = ok(s.claim_run("batch-2", 1, 5)).unwrap_or_else(|| panic!("claim"));
        assert_eq!(r.attempts, 2);
        let rec = ok(s.recover_batch_runs(false, 3, 6));
        assert_eq!(rec.failed.len(), 1);
        let runs = ok(s.batch_runs("batch-2", true));
        assert_eq!(runs[0].state, RunState::Succeeded);
        assert_eq!(runs[1].state, RunState::Failed);
        assert_eq!(runs[2].state, RunState::Queued);
        assert_eq!(ok(s.unfinished_run_count()), 1);
    }

    #[test]
    fn a_run_the_server_dies_under_is_failed_at_max_crashes() {
        let (_d, s) = store();
        let (b, runs) = batch("batch-3", 2);
        ok(s.insert_batch(&b, &runs));
        // A stop requeues without counting; two deaths requeue, the third fails.
        ok(s.claim_run("batch-3", 0, 1));
        assert!(ok(s.requeue_run("batch-3", 0, "stopped", 2)));
        for t in 0..2 {
            ok(s.claim_run("batch-3", 0, 3 + 2 * t));
            let rec = ok(s.recover_batch_runs(true, 3, 4 + 2 * t));
            assert_eq!(rec.requeued, vec![("batch-3".to_owned(), 0)]);
        }
        ok(s.claim_run("batch-3", 0, 9));
        let rec = ok(s.recover_batch_runs(true, 3, 10));
        assert_eq!(rec.failed, vec![("batch-3".to_owned(), 0)]);
        assert!(rec.requeued.is_empty());
        let run = &ok(s.batch_runs("batch-3", false))[0];
        assert_eq!(run.state, RunState::Failed);
        assert_eq!(run.attempts, 4, "every start is an attempt");
        let error = run.error.as_deref().unwrap_or_default();
        assert!(
            error.contains("died 3 times") && error.contains("batches.max_crashes"),
            "{error}"
        );
        assert_eq!(ok(s.queued_runs()), vec![("batch-3".into(), 1)]);
    }

    #[test]
    fn slurm_runs_stay_off_the_local_queue_and_survive_recovery() {
        let (_d, s) = store();
        let (b, runs) = batch_on("batch-s", 3, Backend::Slurm);
        ok(s.insert_batch(&b, &runs));
        let (b, runs) = batch("batch-l", 1);
        ok(s.insert_batch(&b, &runs));
        assert_eq!(ok(s.queued_runs()), vec![("batch-l".to_owned(), 0)]);
        ok(s.set_backend_job("batch-s", &[(0, 0), (1, 0), (2, 2)], "42"));
        assert!(ok(s.claim_run("batch-s", 1, 2)).is_some());
        assert!(ok(s.claim_run("batch-l", 0, 2)).is_some());
        let recovery = ok(s.recover_batch_runs(true, 3, 3));
        // The local run was interrupted; the Slurm one goes on in Slurm.
        assert_eq!(recovery.requeued, vec![("batch-l".to_owned(), 0)]);
        let active = ok(s.active_runs_on(Backend::Slurm));
        let states: Vec<_> = active
            .iter()
            .map(|(r, cancel)| {
                (
                    r.index,
                    r.state,
                    r.backend_job.as_deref(),
                    r.backend_task,
                    *cancel,
                )
            })
            .collect();
        assert_eq!(
            states,
            vec![
                (0, RunState::Queued, Some("42"), Some(0), false),
                (1, RunState::Running, Some("42"), Some(0), false),
                (2, RunState::Queued, Some("42"), Some(2), false),
            ]
        );
        assert_eq!(
            ok(s.get_batch("batch-s")).map(|b| b.backend),
            Some(Backend::Slurm)
        );
    }

    #[test]
    fn retry_requeues_only_failed_runs_without_their_job() {
        let (_d, s) = store();
        let (b, runs) = batch_on("batch-r", 3, Backend::Slurm);
        ok(s.insert_batch(&b, &runs));
        ok(s.set_backend_job("batch-r", &[(0, 0), (1, 1), (2, 2)], "7"));
        for i in 0..3 {
            assert!(ok(s.claim_run("batch-r", i, 1)).is_some());
        }
        assert!(ok(s.finish_run(
            "batch-r",
            0,
            RunState::Succeeded,
            None,
            Some("{}"),
            5,
            1.0,
            2
        )));
        assert!(ok(s.finish_run(
            "batch-r",
            1,
            RunState::Failed,
            Some("OOM"),
            None,
            0,
            1.0,
            2
        )));
        assert!(ok(s.finish_run(
            "batch-r",
            2,
            RunState::Cancelled,
            Some("x"),
            None,
            0,
            1.0,
            2
        )));
        assert_eq!(ok(s.retry_failed_runs("batch-r", 3)), Some(vec![1]));
        let runs = ok(s.batch_runs("batch-r", true));
        assert_eq!(runs[0].state, RunState::Succeeded);
        assert_eq!(runs[0].result_json.as_deref(), Some("{}"));
        assert_eq!(runs[1].state, RunState::Queued);
        assert_eq!(
            (
                runs[1].error.as_deref(),
                runs[1].backend_job.as_deref(),
                runs[1].backend_task
            ),
            (None, None, None)
        );
        assert_eq!(runs[1].attempts, 1);
        assert_eq!(runs[2].state, RunState::Cancelled);
        assert_eq!(ok(s.backend_jobs("batch-r")), vec!["7".to_owned()]);
        // Nothing failed any more: a second retry queues nothing.
        assert_eq!(ok(s.retry_failed_runs("batch-r", 4)), Some(vec![]));
        assert_eq!(ok(s.retry_failed_runs("batch-nope", 4)), None);
    }
}
