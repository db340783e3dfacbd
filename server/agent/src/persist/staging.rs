//! Directories replaced whole.
//!
//! A checkpoint or a library is a directory of several files that must stay consistent with one
//! another, so they are written into a staging directory next to the target and swapped in with
//! one `renameat2(RENAME_EXCHANGE)`: a reader sees the old directory or the new one, never a mix.
//! Where the filesystem refuses the exchange (or off Linux), the old directory is first renamed
//! aside; [`settle`] undoes an interruption between those two renames.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::io_err;
use crate::error::Result;

static STAGING_COUNTER: AtomicU64 = AtomicU64::new(0);

fn split_target(target: &Path) -> Result<(PathBuf, String)> {
    let name = target
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| {
            io_err(
                target,
                std::io::Error::other("path has no (UTF-8) final component"),
            )
        })?
        .to_string();
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

fn sync_dir(dir: &Path) -> Result<()> {
    // Persists the directory entries (new files, renames); on Linux a directory opens read-only.
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| io_err(dir, e))
}

/// Siblings of `target` left by an interrupted writer: `(.name.tmp-*, .name.old-*)`.
fn leftovers(parent: &Path, name: &str) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let (tmp, old) = (format!(".{name}.tmp-"), format!(".{name}.old-"));
    let mut out = (Vec::new(), Vec::new());
    if let Ok(entries) = fs::read_dir(parent) {
        for e in entries.flatten() {
            let n = e.file_name();
            let Some(n) = n.to_str() else { continue };
            if n.starts_with(&tmp) {
                out.0.push(e.path());
            } else if n.starts_with(&old) {
                out.1.push(e.path());
            }
        }
    }
    out
}

/// Repairs what an interrupted [`Staging::commit`] may have left: if `target` is missing but the
/// old directory was renamed aside, it is put back. Readers call this before looking.
pub(crate) fn settle(target: &Path) -> Result<()> {
    let (parent, name) = split_target(target)?;
    if fs::symlink_metadata(target).is_err() {
        let (_, old) = leftovers(&parent, &name);
        if let Some(old) = old.into_iter().max() {
            tracing::warn!(target = %target.display(), from = %old.display(), "restoring directory after an interrupted replace");
            fs::rename(&old, target).map_err(|e| io_err(target, e))?;
        }
    }
    Ok(())
}

/// A staging directory beside `target`; [`Staging::commit`] swaps it into place atomically.
/// Dropped without a commit, it is removed. One writer per target at a time.
pub(crate) struct Staging {
    tmp: PathBuf,
    target: PathBuf,
    parent: PathBuf,
    name: String,
    committed: bool,
}

impl Staging {
    pub(crate) fn new(target: &Path) -> Result<Self> {
        let (parent, name) = split_target(target)?;
        fs::create_dir_all(&parent).map_err(|e| io_err(&parent, e))?;
        settle(target)?;
        // Staging directories of a writer that crashed are garbage: remove them.
        for stale in leftovers(&parent, &name).0 {
            let _ = fs::remove_dir_all(&stale);
        }
        let n = STAGING_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = parent.join(format!(".{name}.tmp-{}-{n}", std::process::id()));
        fs::create_dir(&tmp).map_err(|e| io_err(&tmp, e))?;
        Ok(Self {
            tmp,
            target: target.to_path_buf(),
            parent,
            name,
            committed: false,
        })
    }

    /// Where to write the files.
    pub(crate) fn path(&self) -> &Path {
        &self.tmp
    }

    /// Makes the staged directory the target: fsync, then an atomic exchange (or the two-rename
    /// fallback), then the old contents are deleted.
    pub(crate) fn commit(mut self) -> Result<()> {
        sync_dir(&self.tmp)?;
        match fs::symlink_metadata(&self.target) {
            Err(_) => fs::rename(&self.tmp, &self.target).map_err(|e| io_err(&self.target, e))?,
            Ok(meta) if !meta.is_dir() => {
                return Err(io_err(
                    &self.target,
                    std::io::Error::other("exists and is not a directory"),
                ));
            }
            Ok(_) => {
                if exchange(&self.tmp, &self.target) {
                    // The staging path now holds the previous contents.
                    fs::remove_dir_all(&self.tmp).map_err(|e| io_err(&self.tmp, e))?;
                } else {
                    let n = STAGING_COUNTER.fetch_add(1, Ordering::Relaxed);
                    let old =
                        self.parent
                            .join(format!(".{}.old-{}-{n}", self.name, std::process::id()));
                    fs::rename(&self.target, &old).map_err(|e| io_err(&self.target, e))?;
                    fs::rename(&self.tmp, &self.target).map_err(|e| io_err(&self.target, e))?;
                    fs::remove_dir_all(&old).map_err(|e| io_err(&old, e))?;
                }
            }
        }
        self.committed = true;
        sync_dir(&self.parent)
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Atomically exchanges two existing paths; false where the platform or filesystem cannot.
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> bool {
    use rustix::fs::{CWD, RenameFlags, renameat_with};
    match renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE) {
        Ok(()) => true,
        Err(e) => {
            tracing::debug!(error = %e, "RENAME_EXCHANGE unavailable; replacing with two renames");
            false
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_: &Path, _: &Path) -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::persist::write_synced;

    #[test]
    fn staging_replaces_a_directory_whole_and_cleans_up() {
        let root = tempfile::tempdir().expect("tempdir");
        let target = root.path().join("ck");
        for (round, file) in ["a", "b"].iter().enumerate() {
            let s = Staging::new(&target).expect("staging");
            write_synced(&s.path().join(file), format!("{round}").as_bytes()).expect("write");
            s.commit().expect("commit");
        }
        let names: Vec<_> = fs::read_dir(&target)
            .expect("dir")
            .map(|e| e.expect("entry").file_name().into_string().expect("utf8"))
            .collect();
        assert_eq!(names, vec!["b".to_string()], "old contents must be gone");
        // An uncommitted staging directory disappears; only the target stays in the parent.
        let s = Staging::new(&target).expect("staging");
        write_synced(&s.path().join("c"), b"x").expect("write");
        drop(s);
        assert_eq!(fs::read_dir(root.path()).expect("root").count(), 1);
        // A replace interrupted between the fallback's two renames is repaired by `settle`.
        let old = root.path().join(".ck.old-1-1");
        fs::rename(&target, &old).expect("rename aside");
        settle(&target).expect("settle");
        assert!(target.join("b").exists());
        assert!(!old.exists());
    }
}
