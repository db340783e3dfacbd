//! Agent records: the `agents` table (see [`super::migrations`]). The keys are columns; the
//! rest of an [`AgentRecord`] is one JSON document, so adding a field needs no migration.

use rusqlite::{OptionalExtension as _, params};
use serde::{Deserialize, Serialize};

use super::{Store, json, parse_json};
use crate::error::ServerError;

/// Key prefix (directory under the data dir) of agents' files.
pub const AGENTS: &str = "agents";

/// The artefact key of agent `id`'s graph.
pub fn graph_key(id: &str) -> String {
    format!("{AGENTS}/{id}/graph.json")
}

/// Everything recorded about one agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentRecord {
    /// `ag-...`.
    pub id: String,
    /// The library whose behaviours and dynamics it uses.
    pub library_id: String,
    /// The environment it drives (may be gone after a restart).
    pub env_id: String,
    /// The environment's arena, as hrl-sim serialises it (walls for pictures, bounds).
    pub arena: hrl_sim::Arena,
    /// The arena's display name.
    pub arena_name: String,
    /// Motor gear of the environment (and the library).
    pub gear: u32,
    /// The graph config in use.
    pub graph_config: hrl_agent::GraphConfig,
    /// Storage key of the graph JSON.
    pub graph_key: String,
    /// SHA-256 of the graph file as last written (checked before it is loaded).
    pub graph_sha256: String,
    /// Node and edge totals of the saved graph.
    pub counts: hrl_agent::GraphCounts,
    /// Last known ant position (x, y).
    pub position: [f64; 2],
    /// Environment steps spent exploring.
    pub explore_steps: u64,
    /// Environment steps spent navigating.
    pub navigate_steps: u64,
    /// Falls over both.
    pub falls: u64,
    /// Creation time, ms since the epoch.
    pub created_ms: i64,
    /// Last change, ms since the epoch.
    pub updated_ms: i64,
    /// Where the ant was at the last checkpoint of an exploration, to go on from after a
    /// restart (the environment itself does not survive one).
    #[serde(default)]
    pub explore_pose: Option<SavedPose>,
}

/// An environment's config and the ant's state in it, enough to rebuild both.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedPose {
    /// The environment's simulation config (arena, gear, contact forces, ...).
    pub env: hrl_sim::EnvConfig,
    /// MuJoCo's generalised positions.
    pub qpos: Vec<f64>,
    /// MuJoCo's generalised velocities.
    pub qvel: Vec<f64>,
    /// The exploration's environment steps when this pose was saved, written with the graph
    /// (the operation's own counters may be older after a crash); absent in older records.
    #[serde(default)]
    pub op_steps: Option<u64>,
}

impl Store {
    /// Inserts or replaces an agent.
    pub fn put_agent(&self, a: &AgentRecord) -> Result<(), ServerError> {
        self.conn()
            .execute(
                "INSERT OR REPLACE INTO agents (id, library_id, env_id, record_json, created_ms, \
                 updated_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![
                    a.id,
                    a.library_id,
                    a.env_id,
                    json(a, "agent")?,
                    a.created_ms,
                    a.updated_ms
                ],
            )
            .map_err(|e| ServerError::db(format!("writing agent {}", a.id), e))?;
        Ok(())
    }

    /// One agent.
    pub fn get_agent(&self, id: &str) -> Result<Option<AgentRecord>, ServerError> {
        let text: Option<String> = self
            .conn()
            .query_row("SELECT record_json FROM agents WHERE id = ?1", [id], |r| {
                r.get(0)
            })
            .optional()
            .map_err(|e| ServerError::db(format!("reading agent {id}"), e))?;
        text.map(|t| parse_json(&t, "agents.record_json"))
            .transpose()
    }

    /// Every agent, oldest first.
    pub fn list_agents(&self) -> Result<Vec<AgentRecord>, ServerError> {
        let conn = self.conn();
        let mut stmt = conn
            .prepare("SELECT record_json FROM agents ORDER BY created_ms, id")
            .map_err(|e| ServerError::db("listing agents", e))?;
        let rows = stmt
            .query_map([], |r| r.get::<_, String>(0))
            .and_then(Iterator::collect::<rusqlite::Result<Vec<_>>>)
            .map_err(|e| ServerError::db("listing agents", e))?;
        rows.iter()
            .map(|t| parse_json(t, "agents.record_json"))
            .collect()
    }

    /// Removes an agent's record; `false` when there was none.
    pub fn delete_agent(&self, id: &str) -> Result<bool, ServerError> {
        let n = self
            .conn()
            .execute("DELETE FROM agents WHERE id = ?1", [id])
            .map_err(|e| ServerError::db(format!("deleting agent {id}"), e))?;
        Ok(n > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::DATABASE_FILE;

    #[test]
    fn agents_round_trip() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let store = Store::open(&dir.path().join(DATABASE_FILE))?;
        let a = AgentRecord {
            id: "ag-1".into(),
            library_id: "lib-1".into(),
            env_id: "env-1".into(),
            arena: hrl_sim::Arena::Free,
            arena_name: "free".into(),
            gear: 150,
            graph_config: hrl_agent::GraphConfig::default(),
            graph_key: graph_key("ag-1"),
            graph_sha256: "ab".into(),
            counts: hrl_agent::GraphCounts::default(),
            position: [1.0, -2.0],
            explore_steps: 3,
            navigate_steps: 4,
            falls: 1,
            created_ms: 1,
            updated_ms: 2,
            explore_pose: None,
        };
        store.put_agent(&a)?;
        assert_eq!(store.get_agent("ag-1")?, Some(a.clone()));
        assert_eq!(store.list_agents()?.len(), 1);
        assert!(store.delete_agent("ag-1")?);
        assert!(store.get_agent("ag-1")?.is_none());
        Ok(())
    }
}
