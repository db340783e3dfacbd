//! Who owns what. Every environment, agent, operation, batch and library belongs to the user
//! that made it ([`Caller`], from `auth.tokens_file`); a call on another user's resource is
//! PERMISSION_DENIED, and listings show a user only its own. Admins may use everything, and
//! every user may use a library its owner shared (but not delete or unshare it).
//!
//! Libraries imported at start-up, and resources made before owners existed, have no owner:
//! they are everybody's, which is how the pretrained libraries are shared. A library trained
//! through the API belongs to the owner of the operation that trained it, and the environment
//! the server makes for a resumed agent to the agent's owner. Without auth every call is the
//! one anonymous admin, and nothing is recorded.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use crate::auth::Caller;
use crate::env_pool::EnvPool;
use crate::error::ServerError;
use crate::store::Store;

/// The kinds of owned resource recorded in the store (environments carry their owner
/// themselves: they live only in memory).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resource {
    /// An agent (`ag-…`).
    Agent,
    /// A long-running operation (`op-…`).
    Operation,
    /// An experiment batch.
    Batch,
    /// A behaviour library.
    Library,
}

impl Resource {
    fn as_str(self) -> &'static str {
        match self {
            Resource::Agent => "agent",
            Resource::Operation => "operation",
            Resource::Batch => "batch",
            Resource::Library => "library",
        }
    }
}

/// Whether `caller` may use a resource owned by `owner` (None: everybody's).
pub fn may_use(caller: &Caller, owner: Option<&str>) -> bool {
    caller.admin || owner.is_none_or(|o| o == caller.name)
}

/// PERMISSION_DENIED unless `caller` may use `what` (`environment 'env-…'`), owned by `owner`.
pub fn check_owner(caller: &Caller, owner: Option<&str>, what: &str) -> Result<(), ServerError> {
    if may_use(caller, owner) {
        return Ok(());
    }
    Err(ServerError::PermissionDenied {
        message: format!(
            "{what} belongs to user '{}', not to '{}'; only its owner and admins may use it",
            owner.unwrap_or_default(),
            caller.name
        ),
    })
}

/// PERMISSION_DENIED unless `caller` may use environment `id` of `pool` (NOT_FOUND if none).
pub fn check_environment(pool: &EnvPool, caller: &Caller, id: &str) -> Result<(), ServerError> {
    if caller.admin {
        return Ok(());
    }
    let info = pool.info(id)?;
    check_owner(
        caller,
        info.owner.as_deref(),
        &format!("environment '{id}'"),
    )
}

/// The owners of stored resources.
#[derive(Debug, Clone)]
pub struct Owners {
    store: Arc<Store>,
}

impl Owners {
    /// Owners recorded in `store`.
    pub fn new(store: Arc<Store>) -> Self {
        Self { store }
    }

    /// Records `caller` as the owner of the new `kind` resource `id` (nothing for the
    /// anonymous caller of a server without auth).
    pub fn record(&self, caller: &Caller, kind: Resource, id: &str) -> Result<(), ServerError> {
        if caller.name.is_empty() {
            return Ok(());
        }
        self.store.put_owner(kind.as_str(), id, &caller.name)
    }

    /// The owner of `kind` `id`, if it has one. A library without its own record belongs to
    /// the owner of the operation that trained it.
    pub fn owner(&self, kind: Resource, id: &str) -> Result<Option<String>, ServerError> {
        if let Some(owner) = self.store.get_owner(kind.as_str(), id)? {
            return Ok(Some(owner));
        }
        if kind != Resource::Library {
            return Ok(None);
        }
        match self.store.get_artefact(id)?.and_then(|a| a.operation_id) {
            Some(op) => self.store.get_owner(Resource::Operation.as_str(), &op),
            None => Ok(None),
        }
    }

    /// PERMISSION_DENIED unless `caller` may use `kind` `id` (a shared library: everybody
    /// may).
    pub fn check(&self, caller: &Caller, kind: Resource, id: &str) -> Result<(), ServerError> {
        if caller.admin || (kind == Resource::Library && self.store.is_library_shared(id)?) {
            return Ok(());
        }
        let owner = self.owner(kind, id)?;
        check_owner(
            caller,
            owner.as_deref(),
            &format!("{} '{id}'", kind.as_str()),
        )
    }

    /// PERMISSION_DENIED unless `caller` owns `kind` `id` or is an admin: what deletes or
    /// changes a resource, for which sharing is not enough. What has no owner (the imported
    /// libraries) only admins may change.
    pub fn check_own(&self, caller: &Caller, kind: Resource, id: &str) -> Result<(), ServerError> {
        if caller.admin {
            return Ok(());
        }
        let what = format!("{} '{id}'", kind.as_str());
        match self.owner(kind, id)? {
            Some(owner) => check_owner(caller, Some(&owner), &what),
            None => Err(ServerError::PermissionDenied {
                message: format!(
                    "{what} has no owner: it is everybody's to use, and only admins may change \
                     or delete it"
                ),
            }),
        }
    }

    /// Shares library `id` with every user (or stops): its owner or an admin may.
    /// FAILED_PRECONDITION for a library without an owner, which is everybody's already.
    pub fn share_library(
        &self,
        caller: &Caller,
        id: &str,
        shared: bool,
    ) -> Result<(), ServerError> {
        if self.owner(Resource::Library, id)?.is_none() {
            return Err(ServerError::precondition(format!(
                "library '{id}' has no owner: it is everybody's already, and cannot be unshared"
            )));
        }
        self.check_own(caller, Resource::Library, id)?;
        self.store.set_library_shared(id, shared)
    }

    /// The libraries their owners shared.
    pub fn shared_libraries(&self) -> Result<HashSet<String>, ServerError> {
        self.store.shared_libraries()
    }

    /// Whether library `id`'s owner shared it.
    pub fn is_library_shared(&self, id: &str) -> Result<bool, ServerError> {
        self.store.is_library_shared(id)
    }

    /// Every recorded owner of `kind` resources, by id, for listings (libraries: also through
    /// the operations that trained them, given as `(library id, operation id)`).
    pub fn all(
        &self,
        kind: Resource,
        trained_by: &[(String, String)],
    ) -> Result<HashMap<String, String>, ServerError> {
        let mut owners = self.store.owners_of(kind.as_str())?;
        if kind == Resource::Library && !trained_by.is_empty() {
            let ops = self.store.owners_of(Resource::Operation.as_str())?;
            for (library, op) in trained_by {
                if let Some(o) = ops.get(op) {
                    owners.entry(library.clone()).or_insert_with(|| o.clone());
                }
            }
        }
        Ok(owners)
    }

    /// Forgets the owner of the deleted `kind` `id`.
    pub fn forget(&self, kind: Resource, id: &str) -> Result<(), ServerError> {
        self.store.delete_owner(kind.as_str(), id)
    }
}
