//! Versioned schema migrations. `PRAGMA user_version` holds how many of [`MIGRATIONS`] have
//! been applied; each runs in its own transaction together with the version bump, so a crash
//! mid-migration leaves the previous version intact. Append new migrations; never edit one
//! that has shipped.

use std::path::Path;

use rusqlite::Connection;

use crate::error::ServerError;

/// The migrations in order: entry `i` takes the schema from version `i` to `i + 1`.
pub const MIGRATIONS: &[&str] = &[
    // 1: long-running operations.
    "CREATE TABLE operations (
        id            TEXT PRIMARY KEY NOT NULL,
        kind          TEXT NOT NULL,
        state         TEXT NOT NULL,
        spec_json     TEXT NOT NULL,
        progress_json TEXT NOT NULL,
        error_code    INTEGER,
        error_message TEXT,
        result        TEXT,
        created_ms    INTEGER NOT NULL,
        updated_ms    INTEGER NOT NULL,
        resume_count  INTEGER NOT NULL DEFAULT 0,
        notes_json    TEXT NOT NULL DEFAULT '[]'
    );
    CREATE INDEX operations_by_state ON operations (state);",
    // 2: artefacts (files under the data dir) with their checksums.
    "CREATE TABLE artefacts (
        id            TEXT PRIMARY KEY NOT NULL,
        kind          TEXT NOT NULL,
        path          TEXT NOT NULL UNIQUE,
        sha256        TEXT NOT NULL,
        size          INTEGER NOT NULL,
        files_json    TEXT NOT NULL,
        meta_json     TEXT NOT NULL,
        state         TEXT NOT NULL DEFAULT 'OK',
        state_reason  TEXT NOT NULL DEFAULT '',
        created_ms    INTEGER NOT NULL,
        operation_id  TEXT
    );
    CREATE INDEX artefacts_by_kind ON artefacts (kind);",
    // 3: experiment batches and their runs (server/app/src/store/batches.rs). A run's result is
    // written with its SUCCEEDED state in one statement; `attempts` counts restarts.
    "CREATE TABLE batches (
        id               TEXT PRIMARY KEY NOT NULL,
        name             TEXT NOT NULL,
        spec_json        TEXT NOT NULL,
        cancel_requested INTEGER NOT NULL DEFAULT 0,
        created_ms       INTEGER NOT NULL,
        updated_ms       INTEGER NOT NULL,
        notes_json       TEXT NOT NULL DEFAULT '[]'
    );
    CREATE TABLE batch_runs (
        batch_id     TEXT NOT NULL REFERENCES batches (id) ON DELETE CASCADE,
        run_index    INTEGER NOT NULL,
        task         TEXT NOT NULL,
        seed         INTEGER NOT NULL,
        spec_json    TEXT NOT NULL,
        library_id   TEXT NOT NULL,
        state        TEXT NOT NULL,
        attempts     INTEGER NOT NULL DEFAULT 0,
        error        TEXT,
        result_json  TEXT,
        env_steps    INTEGER NOT NULL DEFAULT 0,
        wall_secs    REAL NOT NULL DEFAULT 0,
        started_ms   INTEGER,
        finished_ms  INTEGER,
        PRIMARY KEY (batch_id, run_index)
    );
    CREATE INDEX batch_runs_by_state ON batch_runs (state);",
    // 4: agents (library + environment + graph); everything but the keys is one JSON document
    // (server/app/src/store/agents.rs).
    "CREATE TABLE agents (
        id            TEXT PRIMARY KEY NOT NULL,
        library_id    TEXT NOT NULL,
        env_id        TEXT NOT NULL,
        record_json   TEXT NOT NULL,
        created_ms    INTEGER NOT NULL,
        updated_ms    INTEGER NOT NULL
    );",
    // 5: crash counts, so that work that takes the server down is failed instead of resumed
    // for ever: an operation's resumes after an unclean stop, a run's starts that a dying
    // server interrupted.
    "ALTER TABLE operations ADD COLUMN crash_count INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE batch_runs ADD COLUMN crashes INTEGER NOT NULL DEFAULT 0;",
    // 6: where a batch's runs execute (`local` threads or a `slurm` job array), and each run's
    // job on that engine (the Slurm array job id), kept so that a restarted server re-attaches
    // to the job instead of running the run again.
    "ALTER TABLE batches ADD COLUMN backend TEXT NOT NULL DEFAULT 'local';
    ALTER TABLE batch_runs ADD COLUMN backend_job TEXT;",
    // 7: the array task a run is in (`batches.slurm.runs_per_task` packs several runs into one
    // task, so a run's task id is no longer its index); NULL: the task is the run's index.
    "ALTER TABLE batch_runs ADD COLUMN backend_task INTEGER;",
    // 8: a cancel asked for while an operation ran, recorded at once, so that a restart
    // before its workers stopped ends it CANCELLED instead of resuming it.
    "ALTER TABLE operations ADD COLUMN cancel_requested INTEGER NOT NULL DEFAULT 0;",
    // 9: who owns each agent, operation, batch and library (server/app/src/owners.rs). A
    // resource without a row (made before owners, or by the server itself) is everybody's.
    "CREATE TABLE owners (
        kind   TEXT NOT NULL,
        id     TEXT NOT NULL,
        owner  TEXT NOT NULL,
        PRIMARY KEY (kind, id)
    );",
    // 10: the libraries their owners shared with every user (ShareLibrary).
    "CREATE TABLE shared_libraries (id TEXT PRIMARY KEY);",
];

/// The schema version this build writes.
pub fn latest() -> u32 {
    MIGRATIONS.len() as u32
}

/// The database's schema version.
pub fn version(conn: &Connection) -> Result<u32, ServerError> {
    let v: i64 = conn
        .pragma_query_value(None, "user_version", |r| r.get(0))
        .map_err(|e| ServerError::db("reading the schema version", e))?;
    u32::try_from(v).map_err(|_| ServerError::Store(format!("schema version {v} is not valid")))
}

/// Applies the migrations the database lacks; returns (version before, version after).
/// A database newer than this build is refused rather than risked.
pub fn migrate(conn: &mut Connection, path: &Path) -> Result<(u32, u32), ServerError> {
    migrate_to(conn, path, latest())
}

/// [`migrate`], stopping at version `target` (tests use it to build an older database).
pub fn migrate_to(
    conn: &mut Connection,
    path: &Path,
    target: u32,
) -> Result<(u32, u32), ServerError> {
    let from = version(conn)?;
    if from > latest() {
        return Err(ServerError::Store(format!(
            "{} has schema version {from}, this hrl-server knows versions up to {}: run a newer \
             hrl-server or point server.data_dir elsewhere",
            path.display(),
            latest()
        )));
    }
    for v in from..target.min(latest()) {
        let tx = conn
            .transaction()
            .map_err(|e| ServerError::db("starting a migration", e))?;
        tx.execute_batch(MIGRATIONS[v as usize])
            .and_then(|()| tx.pragma_update(None, "user_version", v + 1))
            .and_then(|()| tx.commit())
            .map_err(|e| {
                ServerError::db(format!("migrating the schema to version {}", v + 1), e)
            })?;
    }
    Ok((from, version(conn)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tables(conn: &Connection) -> Vec<String> {
        let mut stmt = conn
            .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
            .unwrap_or_else(|e| panic!("{e}"));
        stmt.query_map([], |r| r.get(0))
            .and_then(Iterator::collect)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn from_empty_to_latest_and_idempotent() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let path = dir.path().join("db.sqlite");
        let mut conn = Connection::open(&path).map_err(|e| ServerError::db("open", e))?;
        assert_eq!(version(&conn)?, 0);
        assert_eq!(migrate(&mut conn, &path)?, (0, latest()));
        let all = tables(&conn);
        for t in ["artefacts", "batch_runs", "batches", "operations"] {
            assert!(all.iter().any(|x| x == t), "{t} missing from {all:?}");
        }
        // Running again applies nothing.
        assert_eq!(migrate(&mut conn, &path)?, (latest(), latest()));
        Ok(())
    }

    #[test]
    fn older_database_is_upgraded_keeping_its_rows() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let path = dir.path().join("db.sqlite");
        let mut conn = Connection::open(&path).map_err(|e| ServerError::db("open", e))?;
        assert_eq!(migrate_to(&mut conn, &path, 1)?, (0, 1));
        assert_eq!(tables(&conn), ["operations"]);
        conn.execute(
            "INSERT INTO operations (id, kind, state, spec_json, progress_json, created_ms, \
             updated_ms) VALUES ('op-1', 'train_library', 'RUNNING', '{}', '{}', 1, 1)",
            [],
        )
        .map_err(|e| ServerError::db("insert", e))?;
        assert_eq!(migrate(&mut conn, &path)?, (1, latest()));
        let n: i64 = conn
            .query_row("SELECT COUNT(*) FROM operations", [], |r| r.get(0))
            .map_err(|e| ServerError::db("count", e))?;
        assert_eq!(n, 1);
        assert!(tables(&conn).iter().any(|t| t == "artefacts"));
        Ok(())
    }

    #[test]
    fn newer_database_is_refused() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let path = dir.path().join("db.sqlite");
        let mut conn = Connection::open(&path).map_err(|e| ServerError::db("open", e))?;
        conn.pragma_update(None, "user_version", latest() + 1)
            .map_err(|e| ServerError::db("pragma", e))?;
        let err = migrate(&mut conn, &path).err().map(|e| e.to_string());
        assert!(
            err.as_deref()
                .is_some_and(|m| m.contains("newer hrl-server")),
            "{err:?}"
        );
        Ok(())
    }
}
