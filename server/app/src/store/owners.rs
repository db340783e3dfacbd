//! Owner records: the `owners` table (see [`super::migrations`]), one row per owned resource,
//! and the `shared_libraries` table, one row per library its owner shared.

use std::collections::{HashMap, HashSet};

use rusqlite::{OptionalExtension as _, params};

use super::Store;
use crate::error::ServerError;

impl Store {
    /// Records `owner` as the owner of the `kind` resource `id`.
    pub fn put_owner(&self, kind: &str, id: &str, owner: &str) -> Result<(), ServerError> {
        self.conn()
            .execute(
                "INSERT OR REPLACE INTO owners (kind, id, owner) VALUES (?1, ?2, ?3)",
                params![kind, id, owner],
            )
            .map_err(|e| ServerError::db(format!("recording the owner of {kind} {id}"), e))?;
        Ok(())
    }

    /// The owner of the `kind` resource `id`, if one is recorded.
    pub fn get_owner(&self, kind: &str, id: &str) -> Result<Option<String>, ServerError> {
        self.conn()
            .query_row(
                "SELECT owner FROM owners WHERE kind = ?1 AND id = ?2",
                params![kind, id],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| ServerError::db(format!("reading the owner of {kind} {id}"), e))
    }

    /// Every recorded owner of `kind` resources, by id.
    pub fn owners_of(&self, kind: &str) -> Result<HashMap<String, String>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare("SELECT id, owner FROM owners WHERE kind = ?1")
            .map_err(|e| ServerError::db(format!("listing the owners of {kind}s"), e))?;
        stmt.query_map([kind], |r| Ok((r.get(0)?, r.get(1)?)))
            .and_then(Iterator::collect)
            .map_err(|e| ServerError::db(format!("listing the owners of {kind}s"), e))
    }

    /// Shares library `id` with every user, or stops sharing it.
    pub fn set_library_shared(&self, id: &str, shared: bool) -> Result<(), ServerError> {
        let sql = if shared {
            "INSERT OR IGNORE INTO shared_libraries (id) VALUES (?1)"
        } else {
            "DELETE FROM shared_libraries WHERE id = ?1"
        };
        self.conn()
            .execute(sql, [id])
            .map_err(|e| ServerError::db(format!("sharing library {id}"), e))?;
        Ok(())
    }

    /// Whether library `id`'s owner shared it.
    pub fn is_library_shared(&self, id: &str) -> Result<bool, ServerError> {
        self.conn()
            .query_row("SELECT 1 FROM shared_libraries WHERE id = ?1", [id], |_| {
                Ok(())
            })
            .optional()
            .map(|row| row.is_some())
            .map_err(|e| ServerError::db(format!("reading whether library {id} is shared"), e))
    }

    /// The ids of the libraries their owners shared.
    pub fn shared_libraries(&self) -> Result<HashSet<String>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare("SELECT id FROM shared_libraries")
            .map_err(|e| ServerError::db("listing the shared libraries", e))?;
        stmt.query_map([], |r| r.get(0))
            .and_then(Iterator::collect)
            .map_err(|e| ServerError::db("listing the shared libraries", e))
    }

    /// Forgets the owner of the `kind` resource `id` (it was deleted).
    pub fn delete_owner(&self, kind: &str, id: &str) -> Result<(), ServerError> {
        self.conn()
            .execute(
                "DELETE FROM owners WHERE kind = ?1 AND id = ?2",
                params![kind, id],
            )
            .map_err(|e| ServerError::db(format!("forgetting the owner of {kind} {id}"), e))?;
        if kind == "library" {
            self.set_library_shared(id, false)?;
        }
        Ok(())
    }
}
