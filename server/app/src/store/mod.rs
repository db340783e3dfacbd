//! The durable store: job and artefact records in SQLite (`<data_dir>/hrl.sqlite`), artefact
//! files through [`ArtefactStorage`] (a local directory by default).
//!
//! - [`Store`] — the database: versioned migrations ([`migrations`]), operations, artefacts.
//!   Blocking: call it from worker threads or `spawn_blocking`, never on the RPC runtime.
//! - [`artefacts`] — the storage interface, its local implementation, checksums.
//! - [`verify_artefacts`] — the start-up check: every recorded artefact is hashed; a missing,
//!   half-written or corrupt one is logged, marked and moved to `<data_dir>/quarantine/`, and
//!   an unrecorded one (a crash between writing and recording it) is quarantined too.

pub mod agents;
pub mod artefacts;
pub mod batches;
pub mod migrations;
pub mod owners;
pub mod s3;

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, PoisonError};

use rusqlite::{Connection, OptionalExtension as _, Row, params};
use serde::{Deserialize, Serialize};

pub use artefacts::{ArtefactStorage, Digest, FileDigest, LocalDirStorage};

use crate::error::ServerError;
use crate::operation::{OpState, OperationKind, OperationRecord, TrainingProgress};

/// File name of the database inside the data dir.
pub const DATABASE_FILE: &str = "hrl.sqlite";

/// Key prefix (directory under the data dir) of behaviour libraries.
pub const LIBRARIES: &str = "libraries";

/// The artefact key of library `id`.
pub fn library_key(id: &str) -> String {
    format!("{LIBRARIES}/{id}")
}

/// Key prefix (directory under the data dir) of recorded videos.
pub const VIDEOS: &str = "videos";

/// The artefact key of video `id` (one MP4 file).
pub fn video_key(id: &str) -> String {
    format!("{VIDEOS}/{id}.mp4")
}

/// What kind of artefact a record is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArtefactKind {
    /// A behaviour library directory.
    Library,
    /// A video (MP4) of an exploration or a navigation.
    Video,
}

impl ArtefactKind {
    fn as_str(self) -> &'static str {
        match self {
            Self::Library => "library",
            Self::Video => "video",
        }
    }

    fn parse(s: &str) -> Result<Self, ServerError> {
        match s {
            "library" => Ok(Self::Library),
            "video" => Ok(Self::Video),
            other => Err(ServerError::Store(format!(
                "artefact kind {other:?} in the database is not one this server knows"
            ))),
        }
    }
}

/// Whether an artefact can be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ArtefactState {
    /// Present, checksums matched at the last check.
    Ok,
    /// Failed verification; moved to the quarantine directory.
    Quarantined,
    /// Its files are gone.
    Missing,
}

impl ArtefactState {
    /// The name stored in SQLite.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "OK",
            Self::Quarantined => "QUARANTINED",
            Self::Missing => "MISSING",
        }
    }

    fn parse(s: &str) -> Result<Self, ServerError> {
        match s {
            "OK" => Ok(Self::Ok),
            "QUARANTINED" => Ok(Self::Quarantined),
            "MISSING" => Ok(Self::Missing),
            other => Err(ServerError::Store(format!(
                "artefact state {other:?} in the database is not one this server knows"
            ))),
        }
    }
}

/// Key facts of a library, recorded with it so that listing reads no files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct LibraryMeta {
    /// The spec's name.
    pub name: String,
    /// Motor gear.
    pub gear: u32,
    /// Width of s^l.
    pub obs_dim: usize,
    /// Per behaviour: name, v, steps, episodes, falls, updates.
    pub behaviours: Vec<LibraryBehaviourMeta>,
}

impl From<&hrl_agent::LibraryManifest> for LibraryMeta {
    fn from(m: &hrl_agent::LibraryManifest) -> Self {
        Self {
            name: m.name().to_owned(),
            gear: m.gear(),
            obs_dim: m.obs_dim,
            behaviours: m
                .behaviours
                .iter()
                .map(|b| LibraryBehaviourMeta {
                    name: b.name.clone(),
                    v: b.v.clone(),
                    env_steps: b.env_steps,
                    episodes: b.episodes,
                    falls: b.falls,
                    updates: b.updates,
                })
                .collect(),
        }
    }
}

/// One behaviour in [`LibraryMeta`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct LibraryBehaviourMeta {
    /// Name.
    pub name: String,
    /// Desired per-step change of s^m.
    pub v: Vec<f64>,
    /// Environment steps trained.
    pub env_steps: u64,
    /// Episodes.
    pub episodes: u64,
    /// Falls.
    pub falls: u64,
    /// TD3 updates.
    pub updates: u64,
}

/// One row of the `artefacts` table.
#[derive(Debug, Clone, PartialEq)]
pub struct ArtefactRecord {
    /// `lib-...`.
    pub id: String,
    /// What it is.
    pub kind: ArtefactKind,
    /// Storage key = path relative to the data dir (`libraries/lib-...`).
    pub path: String,
    /// Checksums recorded when it was written.
    pub digest: Digest,
    /// Key facts (kind-specific JSON; libraries: [`LibraryMeta`]).
    pub meta: serde_json::Value,
    /// Usable or not.
    pub state: ArtefactState,
    /// Why it is not usable ("" when OK).
    pub state_reason: String,
    /// Creation time, ms since the epoch.
    pub created_ms: i64,
    /// The operation that made it.
    pub operation_id: Option<String>,
}

/// The SQLite database. One connection behind a mutex: writes are few and small (progress
/// every few seconds per job), so one writer at a time costs nothing measurable.
#[derive(Debug)]
pub struct Store {
    conn: Mutex<Connection>,
    path: PathBuf,
    /// [`crate::config::ServerSection::min_free_disk_bytes`]: new work is refused below it.
    min_free_disk_bytes: u64,
}

fn to_i64(v: u64, what: &str) -> Result<i64, ServerError> {
    i64::try_from(v).map_err(|_| ServerError::Store(format!("{what} {v} does not fit SQLite")))
}

fn json<T: Serialize>(v: &T, what: &str) -> Result<String, ServerError> {
    serde_json::to_string(v).map_err(|e| ServerError::Store(format!("serialising {what}: {e}")))
}

fn parse_json<T: for<'de> Deserialize<'de>>(s: &str, what: &str) -> Result<T, ServerError> {
    serde_json::from_str(s).map_err(|e| ServerError::Store(format!("{what} in the database: {e}")))
}

/// The raw columns of an operation row, decoded after the query.
struct OpRow {
    id: String,
    kind: String,
    state: String,
    spec_json: String,
    progress_json: String,
    error_code: Option<i32>,
    error_message: Option<String>,
    result: Option<String>,
    created_ms: i64,
    updated_ms: i64,
    resume_count: i64,
    notes_json: String,
    crash_count: i64,
    cancel_requested: bool,
}

const OP_COLUMNS: &str = "id, kind, state, spec_json, progress_json, error_code, error_message, \
                          result, created_ms, updated_ms, resume_count, notes_json, \
                          crash_count, cancel_requested";

impl OpRow {
    fn read(r: &Row<'_>) -> rusqlite::Result<Self> {
        Ok(Self {
            id: r.get(0)?,
            kind: r.get(1)?,
            state: r.get(2)?,
            spec_json: r.get(3)?,
            progress_json: r.get(4)?,
            error_code: r.get(5)?,
            error_message: r.get(6)?,
            result: r.get(7)?,
            created_ms: r.get(8)?,
            updated_ms: r.get(9)?,
            resume_count: r.get(10)?,
            notes_json: r.get(11)?,
            crash_count: r.get(12)?,
            cancel_requested: r.get(13)?,
        })
    }

    fn decode(self) -> Result<OperationRecord, ServerError> {
        let error = match (self.error_code, self.error_message) {
            (Some(c), Some(m)) => Some((c, m)),
            (None, Some(m)) => Some((13, m)),
            _ => None,
        };
        Ok(OperationRecord {
            kind: OperationKind::parse(&self.kind)?,
            state: OpState::parse(&self.state)?,
            progress: parse_json::<TrainingProgress>(&self.progress_json, "progress_json")?,
            notes: parse_json(&self.notes_json, "notes_json")?,
            resume_count: u32::try_from(self.resume_count).unwrap_or(u32::MAX),
            crash_count: u32::try_from(self.crash_count).unwrap_or(u32::MAX),
            cancel_requested: self.cancel_requested,
            id: self.id,
            spec_json: self.spec_json,
            error,
            result: self.result,
            created_ms: self.created_ms,
            updated_ms: self.updated_ms,
        })
    }
}

struct ArtRow {
    id: String,
    kind: String,
    path: String,
    sha256: String,
    size: i64,
    files_json: String,
    meta_json: String,
    state: String,
    state_reason: String,
    created_ms: i64,
    operation_id: Option<String>,
}

const ART_COLUMNS: &str = "id, kind, path, sha256, size, files_json, meta_json, state, \
                           state_reason, created_ms, operation_id";

impl ArtRow {
    fn read(r: &Row<'_>) -> rusqlite::Result<Self> {
        Ok(Self {
            id: r.get(0)?,
            kind: r.get(1)?,
            path: r.get(2)?,
            sha256: r.get(3)?,
            size: r.get(4)?,
            files_json: r.get(5)?,
            meta_json: r.get(6)?,
            state: r.get(7)?,
            state_reason: r.get(8)?,
            created_ms: r.get(9)?,
            operation_id: r.get(10)?,
        })
    }

    fn decode(self) -> Result<ArtefactRecord, ServerError> {
        Ok(ArtefactRecord {
            kind: ArtefactKind::parse(&self.kind)?,
            state: ArtefactState::parse(&self.state)?,
            digest: Digest {
                sha256: self.sha256,
                size: u64::try_from(self.size).unwrap_or(0),
                files: parse_json(&self.files_json, "files_json")?,
            },
            meta: parse_json(&self.meta_json, "meta_json")?,
            id: self.id,
            path: self.path,
            state_reason: self.state_reason,
            created_ms: self.created_ms,
            operation_id: self.operation_id,
        })
    }
}

fn write_operation(conn: &Connection, op: &OperationRecord) -> Result<(), ServerError> {
    conn.execute(
        "INSERT INTO operations (id, kind, state, spec_json, progress_json, error_code, \
         error_message, result, created_ms, updated_ms, resume_count, notes_json, crash_count, \
         cancel_requested) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14) \
         ON CONFLICT(id) DO UPDATE SET state = excluded.state, \
         progress_json = excluded.progress_json, error_code = excluded.error_code, \
         error_message = excluded.error_message, result = excluded.result, \
         updated_ms = excluded.updated_ms, resume_count = excluded.resume_count, \
         notes_json = excluded.notes_json, crash_count = excluded.crash_count, \
         cancel_requested = excluded.cancel_requested",
        params![
            op.id,
            op.kind.as_str(),
            op.state.as_str(),
            op.spec_json,
            json(&op.progress, "progress")?,
            op.error.as_ref().map(|e| e.0),
            op.error.as_ref().map(|e| e.1.as_str()),
            op.result,
            op.created_ms,
            op.updated_ms,
            i64::from(op.resume_count),
            json(&op.notes, "notes")?,
            i64::from(op.crash_count),
            op.cancel_requested,
        ],
    )
    .map_err(|e| ServerError::db(format!("writing operation {}", op.id), e))?;
    Ok(())
}

fn write_artefact(conn: &Connection, a: &ArtefactRecord) -> Result<(), ServerError> {
    conn.execute(
        "INSERT OR REPLACE INTO artefacts (id, kind, path, sha256, size, files_json, meta_json, \
         state, state_reason, created_ms, operation_id) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
        params![
            a.id,
            a.kind.as_str(),
            a.path,
            a.digest.sha256,
            to_i64(a.digest.size, "artefact size")?,
            json(&a.digest.files, "files")?,
            json(&a.meta, "meta")?,
            a.state.as_str(),
            a.state_reason,
            a.created_ms,
            a.operation_id,
        ],
    )
    .map_err(|e| ServerError::db(format!("writing artefact {}", a.id), e))?;
    Ok(())
}

impl Store {
    /// Opens (creating if needed) the database at `path` and migrates it to the current schema.
    pub fn open(path: &Path) -> Result<Self, ServerError> {
        let mut conn = Connection::open(path)
            .map_err(|e| ServerError::db(format!("opening {}", path.display()), e))?;
        // WAL: readers never wait for the writer; synchronous=FULL: a committed record survives
        // a power cut, not only a crash (records are few, so the fsyncs are cheap).
        conn.pragma_update(None, "journal_mode", "WAL")
            .and_then(|()| conn.pragma_update(None, "synchronous", "FULL"))
            .and_then(|()| conn.pragma_update(None, "foreign_keys", "ON"))
            .and_then(|()| conn.busy_timeout(std::time::Duration::from_secs(10)))
            .map_err(|e| ServerError::db(format!("configuring {}", path.display()), e))?;
        let (from, to) = migrations::migrate(&mut conn, path)?;
        if from != to {
            tracing::info!(db = %path.display(), from, to, "database schema migrated");
        }
        Ok(Self {
            conn: Mutex::new(conn),
            path: path.to_path_buf(),
            min_free_disk_bytes: 0,
        })
    }

    /// The store, refusing new work while its file system has fewer than `bytes` free.
    pub fn with_min_free_disk_bytes(mut self, bytes: u64) -> Self {
        self.min_free_disk_bytes = bytes;
        self
    }

    /// Refuses new work (`what`: "a batch", ...) as a full disk (RESOURCE_EXHAUSTED) while the
    /// database's file system has less free space than `server.min_free_disk_bytes`. SQLite
    /// alone cannot tell: an insert may still fit into pages or WAL space it allocated before.
    pub fn check_room_for_new_work(&self, what: &str) -> Result<(), ServerError> {
        if self.min_free_disk_bytes == 0 {
            return Ok(());
        }
        let dir = self.path.parent().unwrap_or(Path::new("."));
        let fs = rustix::fs::statvfs(dir).map_err(|e| {
            ServerError::io(
                format!("reading the free space of {}", dir.display()),
                e.into(),
            )
        })?;
        let free = fs.f_bavail.saturating_mul(fs.f_frsize);
        if free >= self.min_free_disk_bytes {
            return Ok(());
        }
        Err(ServerError::io(
            format!("not starting {what}"),
            std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                format!(
                    "the data directory's file system ({}) has {} MiB free, below \
                     server.min_free_disk_bytes ({} MiB); free some space (delete finished \
                     batches, operations or libraries) and try again",
                    dir.display(),
                    free >> 20,
                    self.min_free_disk_bytes >> 20
                ),
            ),
        ))
    }

    /// Where the database file is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn conn(&self) -> MutexGuard<'_, Connection> {
        self.conn.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The schema version (`PRAGMA user_version`).
    pub fn schema_version(&self) -> Result<u32, ServerError> {
        migrations::version(&self.conn())
    }

    /// Inserts or updates an operation (id, kind, spec and creation time never change).
    pub fn put_operation(&self, op: &OperationRecord) -> Result<(), ServerError> {
        write_operation(&self.conn(), op)
    }

    /// One operation.
    pub fn get_operation(&self, id: &str) -> Result<Option<OperationRecord>, ServerError> {
        let row = self
            .conn()
            .query_row(
                &format!("SELECT {OP_COLUMNS} FROM operations WHERE id = ?1"),
                [id],
                OpRow::read,
            )
            .optional()
            .map_err(|e| ServerError::db(format!("reading operation {id}"), e))?;
        row.map(OpRow::decode).transpose()
    }

    /// Deletes a finished operation's record: `Ok(true)` when deleted, `Ok(false)` when it
    /// exists but is unfinished (the check and the delete are one statement).
    pub fn delete_finished_operation(&self, id: &str) -> Result<Option<bool>, ServerError> {
        let conn = self.conn();
        let n = conn
            .execute(
                "DELETE FROM operations WHERE id = ?1 AND state IN ('SUCCEEDED', 'FAILED', \
                 'CANCELLED')",
                [id],
            )
            .map_err(|e| ServerError::db(format!("deleting operation {id}"), e))?;
        if n > 0 {
            return Ok(Some(true));
        }
        let exists = conn
            .query_row("SELECT 1 FROM operations WHERE id = ?1", [id], |_| Ok(()))
            .optional()
            .map_err(|e| ServerError::db(format!("reading operation {id}"), e))?;
        Ok(exists.map(|()| false))
    }

    fn query_operations(&self, filter: &str) -> Result<Vec<OperationRecord>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(&format!(
                "SELECT {OP_COLUMNS} FROM operations {filter} ORDER BY created_ms, id"
            ))
            .map_err(|e| ServerError::db("listing operations", e))?;
        let rows = stmt
            .query_map([], OpRow::read)
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(|e| ServerError::db("listing operations", e))?;
        rows.into_iter().map(OpRow::decode).collect()
    }

    /// Every operation, oldest first.
    pub fn list_operations(&self) -> Result<Vec<OperationRecord>, ServerError> {
        self.query_operations("")
    }

    /// Operations left QUEUED or RUNNING (by a crash or a stop), oldest first.
    pub fn unfinished_operations(&self) -> Result<Vec<OperationRecord>, ServerError> {
        self.query_operations("WHERE state IN ('QUEUED', 'RUNNING')")
    }

    /// Records a new artefact (or replaces the record with its id).
    pub fn put_artefact(&self, a: &ArtefactRecord) -> Result<(), ServerError> {
        write_artefact(&self.conn(), a)
    }

    /// Records `artefact` and the operation that made it in one transaction: after a crash
    /// either both are recorded or neither.
    pub fn put_operation_with_artefact(
        &self,
        op: &OperationRecord,
        artefact: &ArtefactRecord,
    ) -> Result<(), ServerError> {
        let mut conn = self.conn();
        let tx = conn
            .transaction()
            .map_err(|e| ServerError::db("starting a transaction", e))?;
        write_artefact(&tx, artefact)?;
        write_operation(&tx, op)?;
        tx.commit()
            .map_err(|e| ServerError::db(format!("recording operation {}", op.id), e))
    }

    /// One artefact.
    pub fn get_artefact(&self, id: &str) -> Result<Option<ArtefactRecord>, ServerError> {
        let row = self
            .conn()
            .query_row(
                &format!("SELECT {ART_COLUMNS} FROM artefacts WHERE id = ?1"),
                [id],
                ArtRow::read,
            )
            .optional()
            .map_err(|e| ServerError::db(format!("reading artefact {id}"), e))?;
        row.map(ArtRow::decode).transpose()
    }

    /// Every artefact (of `kind`, if given), oldest first.
    pub fn list_artefacts(
        &self,
        kind: Option<ArtefactKind>,
    ) -> Result<Vec<ArtefactRecord>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare(&format!(
                "SELECT {ART_COLUMNS} FROM artefacts WHERE ?1 IS NULL OR kind = ?1 \
                 ORDER BY created_ms, id"
            ))
            .map_err(|e| ServerError::db("listing artefacts", e))?;
        let rows = stmt
            .query_map([kind.map(ArtefactKind::as_str)], ArtRow::read)
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(|e| ServerError::db("listing artefacts", e))?;
        rows.into_iter().map(ArtRow::decode).collect()
    }

    /// Marks an artefact unusable (or usable again) with a reason.
    pub fn set_artefact_state(
        &self,
        id: &str,
        state: ArtefactState,
        reason: &str,
    ) -> Result<(), ServerError> {
        self.conn()
            .execute(
                "UPDATE artefacts SET state = ?2, state_reason = ?3 WHERE id = ?1",
                params![id, state.as_str(), reason],
            )
            .map_err(|e| ServerError::db(format!("marking artefact {id}"), e))?;
        Ok(())
    }

    /// Removes an artefact's record; `false` when there was none.
    pub fn delete_artefact(&self, id: &str) -> Result<bool, ServerError> {
        let n = self
            .conn()
            .execute("DELETE FROM artefacts WHERE id = ?1", [id])
            .map_err(|e| ServerError::db(format!("deleting artefact {id}"), e))?;
        Ok(n > 0)
    }
}

/// What [`verify_artefacts`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct VerifyReport {
    /// Artefacts whose checksums matched.
    pub ok: usize,
    /// Ids of recorded artefacts that failed verification and were quarantined.
    pub quarantined: Vec<String>,
    /// Ids of recorded artefacts whose files are gone.
    pub missing: Vec<String>,
    /// Keys found in storage with no record (quarantined too).
    pub unrecorded: Vec<String>,
}

/// Hashes every usable artefact and compares it with its record; quarantines and marks what
/// does not match, marks what is gone, and quarantines files under `libraries/` and `videos/`
/// that no record names. Also empties the staging area. Run at start-up, before anything is loaded.
pub fn verify_artefacts(
    store: &Store,
    storage: &dyn ArtefactStorage,
) -> Result<VerifyReport, ServerError> {
    storage.clean_staging()?;
    let mut report = VerifyReport::default();
    let records = store.list_artefacts(None)?;
    for a in &records {
        if a.state != ArtefactState::Ok {
            continue;
        }
        match storage.digest(&a.path)? {
            None => {
                let reason = format!("{} is gone from the data dir", a.path);
                tracing::warn!(artefact = %a.id, path = %a.path, "artefact missing: {reason}");
                store.set_artefact_state(&a.id, ArtefactState::Missing, &reason)?;
                report.missing.push(a.id.clone());
            }
            Some(now) => {
                let diffs = now.differences(&a.digest);
                if diffs.is_empty() {
                    report.ok += 1;
                    continue;
                }
                let why = diffs.join("; ");
                let moved = storage.quarantine(&a.path, &why)?;
                let reason = match &moved {
                    Some(to) => format!("checksum verification failed ({why}); moved to {to}"),
                    None => format!("checksum verification failed ({why})"),
                };
                tracing::warn!(artefact = %a.id, path = %a.path, "artefact quarantined: {reason}");
                store.set_artefact_state(&a.id, ArtefactState::Quarantined, &reason)?;
                report.quarantined.push(a.id.clone());
            }
        }
    }
    let mut keys = storage.list(LIBRARIES)?;
    keys.extend(storage.list(VIDEOS)?);
    for key in keys {
        if records.iter().any(|a| a.path == key) {
            continue;
        }
        let reason = "no record in the database names it (a save interrupted before it was \
                      recorded, or files copied in by hand)";
        let moved = storage.quarantine(&key, reason)?;
        tracing::warn!(path = %key, moved_to = ?moved, "unrecorded artefact quarantined: {reason}");
        report.unrecorded.push(key);
    }
    tracing::info!(
        ok = report.ok,
        quarantined = report.quarantined.len(),
        missing = report.missing.len(),
        unrecorded = report.unrecorded.len(),
        "artefacts verified"
    );
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::operation::{BehaviourProgress, new_operation_id};

    fn open(dir: &tempfile::TempDir) -> Store {
        Store::open(&dir.path().join(DATABASE_FILE)).unwrap_or_else(|e| panic!("{e}"))
    }

    fn tempdir() -> tempfile::TempDir {
        tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"))
    }

    fn op() -> OperationRecord {
        OperationRecord::new(
            new_operation_id(),
            OperationKind::TrainLibrary,
            r#"{"name":"t"}"#.into(),
            TrainingProgress {
                behaviours: vec![BehaviourProgress {
                    name: "+x".into(),
                    total_steps: 400,
                    ..BehaviourProgress::default()
                }],
                ..TrainingProgress::default()
            },
        )
    }

    #[test]
    fn new_work_is_refused_below_the_free_space_floor() {
        let dir = tempdir();
        assert!(
            open(&dir).check_room_for_new_work("a batch").is_ok(),
            "0: never"
        );
        let roomy = open(&dir).with_min_free_disk_bytes(1);
        assert!(roomy.check_room_for_new_work("a batch").is_ok());
        let e = open(&dir)
            .with_min_free_disk_bytes(u64::MAX)
            .check_room_for_new_work("a batch")
            .err()
            .unwrap_or_else(|| panic!("no disk has u64::MAX bytes free"));
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        let m = e.to_string();
        assert!(
            m.starts_with("not starting a batch: ") && m.contains("server.min_free_disk_bytes"),
            "{m}"
        );
    }

    #[test]
    fn operations_round_trip_and_survive_reopening() -> Result<(), ServerError> {
        let dir = tempdir();
        let mut a = op();
        {
            let store = open(&dir);
            store.put_operation(&a)?;
            a.state = OpState::Running;
            a.progress.behaviours[0].env_steps = 200;
            a.progress.behaviours[0].critic_loss = Some(0.25);
            a.notes.push("resumed".into());
            a.resume_count = 1;
            store.put_operation(&a)?;
            let mut b = op();
            b.created_ms = a.created_ms + 1;
            b.state = OpState::Failed;
            b.error = Some((13, "boom".into()));
            store.put_operation(&b)?;
        }
        let store = open(&dir);
        assert_eq!(store.get_operation(&a.id)?.as_ref(), Some(&a));
        assert!(store.get_operation("op-nope")?.is_none());
        let all = store.list_operations()?;
        assert_eq!(all.len(), 2);
        assert_eq!(all[1].error, Some((13, "boom".into())));
        let open_ops = store.unfinished_operations()?;
        assert_eq!(open_ops.len(), 1);
        assert_eq!(open_ops[0].id, a.id);
        Ok(())
    }

    fn library_artefact(id: &str, digest: Digest) -> ArtefactRecord {
        ArtefactRecord {
            id: id.into(),
            kind: ArtefactKind::Library,
            path: library_key(id),
            digest,
            meta: serde_json::json!({"name": "t"}),
            state: ArtefactState::Ok,
            state_reason: String::new(),
            created_ms: 1,
            operation_id: Some("op-1".into()),
        }
    }

    fn put_library(storage: &LocalDirStorage, id: &str) -> Result<Digest, ServerError> {
        let key = library_key(id);
        let staged = storage.staging_dir(&key)?;
        for (name, bytes) in [
            ("manifest.json", &b"{}"[..]),
            ("library.safetensors", b"abcd"),
        ] {
            std::fs::write(staged.join(name), bytes)
                .map_err(|e| ServerError::io("writing a test file", e))?;
        }
        storage.put_dir(&key, &staged)
    }

    #[test]
    fn verification_quarantines_corrupt_missing_and_unrecorded() -> Result<(), ServerError> {
        let dir = tempdir();
        let store = open(&dir);
        let storage = LocalDirStorage::new(dir.path())?;
        for id in ["lib-good", "lib-bad", "lib-gone"] {
            let d = put_library(&storage, id)?;
            store.put_artefact(&library_artefact(id, d))?;
        }
        put_library(&storage, "lib-stray")?;
        // Corrupt one byte of lib-bad (same size), delete lib-gone.
        let bad = storage.local_path(&library_key("lib-bad"))?;
        std::fs::write(bad.join("library.safetensors"), b"abcX")
            .map_err(|e| ServerError::io("corrupting", e))?;
        storage.delete(&library_key("lib-gone"))?;
        // An interrupted write's leftover in the staging area.
        let leftover = storage.staging_dir("libraries/lib-x")?;

        let report = verify_artefacts(&store, &storage)?;
        assert_eq!(report.ok, 1);
        assert_eq!(report.quarantined, ["lib-bad"]);
        assert_eq!(report.missing, ["lib-gone"]);
        assert_eq!(report.unrecorded, ["libraries/lib-stray"]);
        assert!(!leftover.exists(), "staging area emptied");

        let bad = store
            .get_artefact("lib-bad")?
            .map(|a| (a.state, a.state_reason));
        let (state, reason) = bad.unwrap_or((ArtefactState::Ok, String::new()));
        assert_eq!(state, ArtefactState::Quarantined);
        assert!(
            reason.contains("library.safetensors: SHA-256 differs")
                && reason.contains("quarantine/"),
            "{reason}"
        );
        assert_eq!(
            store.get_artefact("lib-gone")?.map(|a| a.state),
            Some(ArtefactState::Missing)
        );
        // Quarantined files are out of libraries/ and kept for inspection.
        assert_eq!(storage.list(LIBRARIES)?, ["libraries/lib-good"]);
        let q: Vec<String> = std::fs::read_dir(dir.path().join(artefacts::QUARANTINE_DIR))
            .map_err(|e| ServerError::io("listing", e))?
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .collect();
        assert_eq!(q.len(), 4, "two directories and their notes: {q:?}");
        // A second pass finds nothing new.
        let again = verify_artefacts(&store, &storage)?;
        assert_eq!(
            again,
            VerifyReport {
                ok: 1,
                ..VerifyReport::default()
            }
        );
        Ok(())
    }

    #[test]
    fn operation_and_artefact_commit_together() -> Result<(), ServerError> {
        let dir = tempdir();
        let store = open(&dir);
        let mut o = op();
        o.state = OpState::Succeeded;
        o.result = Some("lib-1".into());
        let d = Digest::from_files(vec![]);
        store.put_operation_with_artefact(&o, &library_artefact("lib-1", d))?;
        assert_eq!(
            store.get_operation(&o.id)?.map(|o| o.state),
            Some(OpState::Succeeded)
        );
        assert_eq!(store.list_artefacts(Some(ArtefactKind::Library))?.len(), 1);
        assert!(store.delete_artefact("lib-1")?);
        assert!(!store.delete_artefact("lib-1")?);
        Ok(())
    }
}
