//! Pretrained libraries copied into the data dir at start-up.

use super::*;

/// Copies every library directory under `dirs` that the store lacks into the data dir and
/// records it under its directory name; returns the ids imported. A directory that does not
/// exist is skipped; a library that does not load is logged and skipped (start-up goes on).
/// Blocking; run at start-up after [`crate::store::verify_artefacts`].
pub fn import_libraries(
    store: &Store,
    storage: &dyn ArtefactStorage,
    dirs: &[PathBuf],
) -> Result<Vec<String>, ServerError> {
    let mut imported = Vec::new();
    for dir in dirs {
        let entries = match std::fs::read_dir(dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                tracing::debug!(dir = %dir.display(), "no library import directory");
                continue;
            }
            Err(e) => {
                return Err(ServerError::io(
                    format!("listing {} (libraries.import_dirs)", dir.display()),
                    e,
                ));
            }
        };
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(MANIFEST_FILE).is_file())
            .collect();
        paths.sort();
        for src in paths {
            let Some(id) = src.file_name().and_then(|n| n.to_str()).map(str::to_owned) else {
                continue;
            };
            if store.get_artefact(&id)?.is_some() {
                continue;
            }
            match import_one(store, storage, &src, &id) {
                Ok(()) => {
                    tracing::info!(library = %id, from = %src.display(), "library imported");
                    imported.push(id);
                }
                Err(e) => {
                    tracing::warn!(library = %id, from = %src.display(), error = %e, "library not imported");
                }
            }
        }
    }
    Ok(imported)
}

fn copy_tree(from: &Path, to: &Path) -> Result<(), ServerError> {
    let io = |what: String| move |e: std::io::Error| ServerError::io(what, e);
    std::fs::create_dir_all(to).map_err(io(format!("creating {}", to.display())))?;
    for e in std::fs::read_dir(from).map_err(io(format!("listing {}", from.display())))? {
        let e = e.map_err(io(format!("listing {}", from.display())))?;
        let kind = e
            .file_type()
            .map_err(io(format!("reading {}", e.path().display())))?;
        let name = e.file_name();
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let dest = to.join(&name);
        if kind.is_dir() {
            copy_tree(&e.path(), &dest)?;
        } else if kind.is_file() {
            std::fs::copy(e.path(), &dest)
                .map_err(io(format!("copying {}", e.path().display())))?;
        }
    }
    Ok(())
}

fn import_one(
    store: &Store,
    storage: &dyn ArtefactStorage,
    src: &Path,
    id: &str,
) -> Result<(), ServerError> {
    let key = library_key(id);
    let staged = storage.staging_dir(&key)?;
    copy_tree(src, &staged)?;
    // Verified like any artefact: it must load (its own format checks), dynamics too.
    let library = BehaviourLibrary::load(&staged)?;
    let dyn_dir = staged.join(DYNAMICS_DIR);
    if dyn_dir.exists() {
        let d = DynamicsSet::load(&dyn_dir)?;
        if d.len() != library.len() {
            return Err(ServerError::precondition(format!(
                "{}: {} behaviours but {} dynamics models",
                src.display(),
                library.len(),
                d.len()
            )));
        }
    }
    let digest = storage.put_dir(&key, &staged)?;
    let mut meta = serde_json::to_value(LibraryMeta::from(library.manifest()))
        .map_err(|e| ServerError::Store(format!("serialising library meta: {e}")))?;
    if let Some(obj) = meta.as_object_mut() {
        obj.insert(
            "imported_from".to_owned(),
            json!(src.to_string_lossy().into_owned()),
        );
    }
    store.put_artefact(&ArtefactRecord {
        id: id.to_owned(),
        kind: ArtefactKind::Library,
        path: key,
        digest,
        meta,
        state: ArtefactState::Ok,
        state_reason: String::new(),
        created_ms: now_ms(),
        operation_id: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn import_skips_missing_dirs_and_bad_libraries() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let store = Store::open(&dir.path().join(crate::store::DATABASE_FILE))?;
        let storage = crate::store::LocalDirStorage::new(&dir.path().join("data"))?;
        let src = dir.path().join("import");
        let bad = src.join("broken");
        std::fs::create_dir_all(&bad).map_err(|e| ServerError::io("mkdir", e))?;
        std::fs::write(bad.join(MANIFEST_FILE), b"{}").map_err(|e| ServerError::io("write", e))?;
        let got = import_libraries(&store, &storage, &[dir.path().join("does-not-exist"), src])?;
        assert!(got.is_empty());
        assert!(store.get_artefact("broken")?.is_none());
        Ok(())
    }
}
