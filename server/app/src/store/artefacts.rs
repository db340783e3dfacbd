//! Artefact files (behaviour libraries; later graphs and results) behind one small storage
//! interface, [`ArtefactStorage`] — the seam of DESIGN §7: a local directory today
//! ([`LocalDirStorage`]), an S3-compatible object store when runs fan out over many machines.
//!
//! An artefact is addressed by a key, a relative path such as `libraries/lib-1a2b`. It is a
//! file or a directory tree; its [`Digest`] is the SHA-256 of every file plus one digest over
//! them all, recorded in SQLite when the artefact is written and checked before it is used.
//! Writes are atomic: a complete, fsynced file or directory is renamed into place, so a reader
//! (or a restart after a crash) sees the old state or the new one, never half a file.

use std::fs;
use std::io::Read as _;
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};

use crate::error::ServerError;

/// Directory (under the data dir) where artefacts that fail verification are moved.
pub const QUARANTINE_DIR: &str = "quarantine";
/// Directory (under the data dir) for artefacts being built; emptied at start-up.
pub const STAGING_DIR: &str = "tmp";

/// One file of an artefact.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileDigest {
    /// Path relative to the artefact's root, `/`-separated ("" when the artefact is one file).
    pub path: String,
    /// Bytes.
    pub size: u64,
    /// SHA-256, lowercase hex.
    pub sha256: String,
}

/// What an artefact's files are, to compare later.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Digest {
    /// SHA-256 over the sorted lines `path NUL size NUL sha256 LF` of every file, hex.
    pub sha256: String,
    /// Total bytes of all files.
    pub size: u64,
    /// Every file, sorted by path.
    pub files: Vec<FileDigest>,
}

impl Digest {
    /// The digest of these files (sorted here).
    pub fn from_files(mut files: Vec<FileDigest>) -> Self {
        files.sort_by(|a, b| a.path.cmp(&b.path));
        let mut h = Sha256::new();
        for f in &files {
            h.update(f.path.as_bytes());
            h.update([0]);
            h.update(f.size.to_string().as_bytes());
            h.update([0]);
            h.update(f.sha256.as_bytes());
            h.update([b'\n']);
        }
        Self {
            sha256: hex(&h.finalize()),
            size: files.iter().map(|f| f.size).sum(),
            files,
        }
    }

    /// How `self` (what is on disk now) differs from `expected` (what was recorded), one
    /// phrase per file; empty when they match.
    pub fn differences(&self, expected: &Digest) -> Vec<String> {
        let mut out = Vec::new();
        for e in &expected.files {
            match self.files.iter().find(|f| f.path == e.path) {
                None => out.push(format!("{} is missing", shown(&e.path))),
                Some(f) if f.size != e.size => out.push(format!(
                    "{} has {} bytes, {} were written",
                    shown(&e.path),
                    f.size,
                    e.size
                )),
                Some(f) if f.sha256 != e.sha256 => {
                    out.push(format!("{}: SHA-256 differs", shown(&e.path)));
                }
                Some(_) => {}
            }
        }
        for f in &self.files {
            if !expected.files.iter().any(|e| e.path == f.path) {
                out.push(format!("{} was not written by the server", shown(&f.path)));
            }
        }
        if out.is_empty() && self.sha256 != expected.sha256 {
            out.push("the combined SHA-256 differs".to_owned());
        }
        out
    }
}

/// The most files a digest read from outside the server (an object store) may list.
pub const MAX_UNTRUSTED_FILES: usize = 4096;
/// The most bytes a digest read from outside the server may add up to (64 GiB: far above any
/// library, far below what fills a disk by surprise).
pub const MAX_UNTRUSTED_BYTES: u64 = 64 << 30;
/// The longest file path a digest read from outside the server may name.
const MAX_UNTRUSTED_PATH: usize = 1024;

impl Digest {
    /// Checks a digest that came from outside the server (anyone with write access to a bucket
    /// can forge one) before any of its paths or hashes is used: at most
    /// [`MAX_UNTRUSTED_FILES`] files and [`MAX_UNTRUSTED_BYTES`] bytes; every path relative,
    /// `/`-separated plain components (no `..`, `.`, empty or absolute component, no backslash or
    /// control character), each listed once; hashes 64 lowercase hex digits; and its combined
    /// sha256 and size the ones its own file list gives, so that a claimed hash cannot hide
    /// a changed file entry. The message says what is wrong.
    pub fn check_untrusted(&self) -> Result<(), String> {
        if self.files.len() > MAX_UNTRUSTED_FILES {
            return Err(format!(
                "it lists {} files, more than the {MAX_UNTRUSTED_FILES} allowed",
                self.files.len()
            ));
        }
        let is_hash =
            |s: &str| s.len() == 64 && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'));
        let mut total = 0u64;
        for f in &self.files {
            check_relative_path(&f.path, self.files.len())
                .map_err(|why| format!("file path {:?} {why}", f.path))?;
            if !is_hash(&f.sha256) {
                return Err(format!("file {:?} has no sha256 (64 hex digits)", f.path));
            }
            total = total
                .checked_add(f.size)
                .filter(|t| *t <= MAX_UNTRUSTED_BYTES)
                .ok_or_else(|| {
                    format!("its files add up to more than {MAX_UNTRUSTED_BYTES} bytes")
                })?;
        }
        if self.files.windows(2).any(|w| w[0].path >= w[1].path) {
            return Err("its files are not sorted by path, each listed once".into());
        }
        let recomputed = Digest::from_files(self.files.clone());
        if recomputed.sha256 != self.sha256 || recomputed.size != self.size {
            return Err(format!(
                "it claims sha256 {} ({} bytes), but its files give {} ({} bytes)",
                self.sha256, self.size, recomputed.sha256, recomputed.size
            ));
        }
        Ok(())
    }
}

/// Checks one path of a digest from outside: `""` only for a single-file artefact, otherwise
/// plain `/`-separated components that stay inside the artefact's directory.
fn check_relative_path(path: &str, files: usize) -> Result<(), &'static str> {
    if path.is_empty() {
        return if files == 1 {
            Ok(())
        } else {
            Err("is empty in a directory of several files")
        };
    }
    if path.len() > MAX_UNTRUSTED_PATH {
        return Err("is too long");
    }
    if path.chars().any(|c| c == '\\' || c.is_control()) {
        return Err("holds a backslash or a control character");
    }
    if path
        .split('/')
        .any(|c| c.is_empty() || c == "." || c == "..")
    {
        return Err("must be relative, without empty, `.` or `..` components");
    }
    Ok(())
}

fn shown(path: &str) -> &str {
    if path.is_empty() { "the file" } else { path }
}

/// The sha256 of `bytes`, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    bytes.iter().fold(String::with_capacity(64), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// Where artefacts live. Implementations must make `put_*` atomic (all or nothing, durable
/// once they return) and never hand out a half-written artefact.
pub trait ArtefactStorage: Send + Sync + std::fmt::Debug {
    /// A fresh, empty local directory to build artefact `key` in before [`Self::put_dir`].
    fn staging_dir(&self, key: &str) -> Result<PathBuf, ServerError>;
    /// Makes the complete local directory `staged` the artefact `key` (replacing one with that
    /// key) and returns its digest. `staged` is consumed.
    fn put_dir(&self, key: &str, staged: &Path) -> Result<Digest, ServerError>;
    /// Writes `bytes` as the single-file artefact `key` (temp file, fsync, rename).
    fn put_file(&self, key: &str, bytes: &[u8]) -> Result<Digest, ServerError>;
    /// A local path to read artefact `key` from (for a remote store: a verified local copy).
    fn local_path(&self, key: &str) -> Result<PathBuf, ServerError>;
    /// The digest of what is stored under `key` now; `None` when nothing is.
    fn digest(&self, key: &str) -> Result<Option<Digest>, ServerError>;
    /// Moves artefact `key` out of the way (never to be loaded) with a note saying `reason`;
    /// returns where it went, `None` when there was nothing to move.
    fn quarantine(&self, key: &str, reason: &str) -> Result<Option<String>, ServerError>;
    /// Removes artefact `key`; `false` when there was nothing.
    fn delete(&self, key: &str) -> Result<bool, ServerError>;
    /// Keys stored directly under `prefix` (e.g. `libraries` → `libraries/lib-...`).
    fn list(&self, prefix: &str) -> Result<Vec<String>, ServerError>;
    /// Removes whatever interrupted writes left in the staging area.
    fn clean_staging(&self) -> Result<(), ServerError>;
}

/// Checks that `key` is a relative path of plain components (letters, digits, `.`, `_`, `-`).
pub fn check_key(key: &str) -> Result<(), ServerError> {
    let bad = |why: &str| ServerError::Store(format!("artefact key {key:?} {why}"));
    if key.is_empty() {
        return Err(bad("is empty"));
    }
    for c in Path::new(key).components() {
        match c {
            Component::Normal(s) => {
                let s = s.to_str().ok_or_else(|| bad("is not UTF-8"))?;
                if s.starts_with('.')
                    || !s
                        .chars()
                        .all(|ch| ch.is_ascii_alphanumeric() || matches!(ch, '.' | '_' | '-'))
                {
                    return Err(bad("has a component that is not [A-Za-z0-9._-]+"));
                }
            }
            _ => return Err(bad("must be a relative path without `..`")),
        }
    }
    Ok(())
}

/// Artefacts as files under one local directory (the data dir).
#[derive(Debug, Clone)]
pub struct LocalDirStorage {
    root: PathBuf,
}

fn io(context: String) -> impl FnOnce(std::io::Error) -> ServerError {
    move |e| ServerError::io(context, e)
}

fn random_suffix() -> String {
    uuid::Uuid::new_v4().simple().to_string()[..12].to_owned()
}

/// fsyncs a directory so that renames and new entries in it survive a power cut.
fn sync_dir(dir: &Path) -> Result<(), ServerError> {
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io(format!("syncing directory {}", dir.display())))
}

/// SHA-256 and size of one file, streamed.
pub fn file_digest(path: &Path, rel: String) -> Result<FileDigest, ServerError> {
    let mut f = fs::File::open(path).map_err(io(format!("opening {}", path.display())))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut size = 0u64;
    loop {
        let n = f
            .read(&mut buf)
            .map_err(io(format!("reading {}", path.display())))?;
        if n == 0 {
            break;
        }
        size += n as u64;
        h.update(&buf[..n]);
    }
    Ok(FileDigest {
        path: rel,
        size,
        sha256: hex(&h.finalize()),
    })
}

/// Digests every entry under `dir`; anything but a regular file or directory is recorded
/// with an impossible hash so that verification reports it.
fn walk(dir: &Path, rel: &str, out: &mut Vec<FileDigest>) -> Result<(), ServerError> {
    let mut entries: Vec<_> = fs::read_dir(dir)
        .map_err(io(format!("listing {}", dir.display())))?
        .collect::<Result<_, _>>()
        .map_err(io(format!("listing {}", dir.display())))?;
    entries.sort_by_key(fs::DirEntry::file_name);
    for e in entries {
        let name = e.file_name().to_string_lossy().into_owned();
        let rel = if rel.is_empty() {
            name
        } else {
            format!("{rel}/{name}")
        };
        let kind = e
            .file_type()
            .map_err(io(format!("reading {}", e.path().display())))?;
        if kind.is_dir() {
            walk(&e.path(), &rel, out)?;
        } else if kind.is_file() {
            out.push(file_digest(&e.path(), rel)?);
        } else {
            out.push(FileDigest {
                path: rel,
                size: 0,
                sha256: "not-a-regular-file".to_owned(),
            });
        }
    }
    Ok(())
}

/// The digest of a local file or directory tree; `None` when `path` does not exist.
pub fn digest_path(path: &Path) -> Result<Option<Digest>, ServerError> {
    let meta = match fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(ServerError::io(format!("reading {}", path.display()), e)),
    };
    let mut files = Vec::new();
    if meta.is_dir() {
        walk(path, "", &mut files)?;
    } else if meta.is_file() {
        files.push(file_digest(path, String::new())?);
    } else {
        files.push(FileDigest {
            path: String::new(),
            size: 0,
            sha256: "not-a-regular-file".to_owned(),
        });
    }
    Ok(Some(Digest::from_files(files)))
}

/// fsyncs every file and directory under `path` (the staged artefact), so that the rename
/// that publishes it cannot outrun its contents.
fn sync_tree(path: &Path) -> Result<(), ServerError> {
    let meta = fs::symlink_metadata(path).map_err(io(format!("reading {}", path.display())))?;
    if meta.is_dir() {
        for e in fs::read_dir(path).map_err(io(format!("listing {}", path.display())))? {
            let e = e.map_err(io(format!("listing {}", path.display())))?;
            sync_tree(&e.path())?;
        }
        sync_dir(path)
    } else if meta.is_file() {
        fs::File::open(path)
            .and_then(|f| f.sync_all())
            .map_err(io(format!("syncing {}", path.display())))
    } else {
        Ok(())
    }
}

impl LocalDirStorage {
    /// Artefacts under `root` (created if missing).
    pub fn new(root: &Path) -> Result<Self, ServerError> {
        fs::create_dir_all(root).map_err(io(format!("creating {}", root.display())))?;
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    /// The root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn path_of(&self, key: &str) -> Result<PathBuf, ServerError> {
        check_key(key)?;
        Ok(self.root.join(key))
    }

    /// Renames `path` into the staging area (same filesystem, so atomic) and removes it.
    fn remove_via_staging(&self, path: &Path, what: &str) -> Result<(), ServerError> {
        let staging = self.root.join(STAGING_DIR);
        fs::create_dir_all(&staging).map_err(io(format!("creating {}", staging.display())))?;
        let trash = staging.join(format!("deleted-{what}-{}", random_suffix()));
        fs::rename(path, &trash).map_err(io(format!(
            "moving {} to {}",
            path.display(),
            trash.display()
        )))?;
        if let Some(parent) = path.parent() {
            sync_dir(parent)?;
        }
        let removed = if trash.is_dir() {
            fs::remove_dir_all(&trash)
        } else {
            fs::remove_file(&trash)
        };
        // The artefact is already gone from its place; a leftover in tmp/ is removed at the
        // next start, so a failure here is only logged.
        if let Err(e) = removed {
            tracing::warn!(path = %trash.display(), error = %e, "cannot remove a deleted artefact's files");
        }
        Ok(())
    }
}

fn flat(key: &str) -> String {
    key.replace('/', "_")
}

impl ArtefactStorage for LocalDirStorage {
    fn staging_dir(&self, key: &str) -> Result<PathBuf, ServerError> {
        check_key(key)?;
        let dir = self
            .root
            .join(STAGING_DIR)
            .join(format!("{}-{}", flat(key), random_suffix()));
        fs::create_dir_all(&dir).map_err(io(format!("creating {}", dir.display())))?;
        Ok(dir)
    }

    fn put_dir(&self, key: &str, staged: &Path) -> Result<Digest, ServerError> {
        let target = self.path_of(key)?;
        sync_tree(staged)?;
        let digest = digest_path(staged)?.ok_or_else(|| {
            ServerError::Store(format!("staged artefact {} vanished", staged.display()))
        })?;
        let parent = target
            .parent()
            .ok_or_else(|| ServerError::Store(format!("artefact key {key:?} has no parent")))?;
        fs::create_dir_all(parent).map_err(io(format!("creating {}", parent.display())))?;
        if fs::symlink_metadata(&target).is_ok() {
            // Only a job re-saving after a crash gets here (its first save had no record).
            tracing::warn!(
                artefact = key,
                "replacing an unrecorded artefact of the same key"
            );
            self.remove_via_staging(&target, &flat(key))?;
        }
        fs::rename(staged, &target).map_err(io(format!(
            "moving {} to {}",
            staged.display(),
            target.display()
        )))?;
        sync_dir(parent)?;
        Ok(digest)
    }

    fn put_file(&self, key: &str, bytes: &[u8]) -> Result<Digest, ServerError> {
        let target = self.path_of(key)?;
        let parent = target
            .parent()
            .ok_or_else(|| ServerError::Store(format!("artefact key {key:?} has no parent")))?;
        fs::create_dir_all(parent).map_err(io(format!("creating {}", parent.display())))?;
        hrl_agent::write_atomic(&target, bytes)
            .map_err(io(format!("writing {}", target.display())))?;
        digest_path(&target)?
            .ok_or_else(|| ServerError::Store(format!("{} vanished", target.display())))
    }

    fn local_path(&self, key: &str) -> Result<PathBuf, ServerError> {
        self.path_of(key)
    }

    fn digest(&self, key: &str) -> Result<Option<Digest>, ServerError> {
        digest_path(&self.path_of(key)?)
    }

    fn quarantine(&self, key: &str, reason: &str) -> Result<Option<String>, ServerError> {
        let path = self.path_of(key)?;
        if fs::symlink_metadata(&path).is_err() {
            return Ok(None);
        }
        let dir = self.root.join(QUARANTINE_DIR);
        fs::create_dir_all(&dir).map_err(io(format!("creating {}", dir.display())))?;
        let name = format!("{}-{}", crate::operation::now_ms(), flat(key));
        let dest = dir.join(&name);
        fs::rename(&path, &dest).map_err(io(format!(
            "moving {} to {}",
            path.display(),
            dest.display()
        )))?;
        let note = dir.join(format!("{name}.reason.txt"));
        let text = format!("artefact {key}\n{reason}\n");
        if let Err(e) = hrl_agent::write_atomic(&note, text.as_bytes()) {
            tracing::warn!(path = %note.display(), error = %e, "cannot write the quarantine note");
        }
        if let Some(parent) = path.parent() {
            sync_dir(parent)?;
        }
        sync_dir(&dir)?;
        Ok(Some(format!("{QUARANTINE_DIR}/{name}")))
    }

    fn delete(&self, key: &str) -> Result<bool, ServerError> {
        let path = self.path_of(key)?;
        if fs::symlink_metadata(&path).is_err() {
            return Ok(false);
        }
        self.remove_via_staging(&path, &flat(key))?;
        Ok(true)
    }

    fn list(&self, prefix: &str) -> Result<Vec<String>, ServerError> {
        let dir = self.path_of(prefix)?;
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(ServerError::io(format!("listing {}", dir.display()), e)),
        };
        let mut out = Vec::new();
        for e in entries {
            let e = e.map_err(io(format!("listing {}", dir.display())))?;
            let name = e.file_name().to_string_lossy().into_owned();
            // Dot files are temp files of a write in progress (or interrupted), not artefacts.
            if !name.starts_with('.') {
                out.push(format!("{prefix}/{name}"));
            }
        }
        out.sort();
        Ok(out)
    }

    fn clean_staging(&self) -> Result<(), ServerError> {
        let dir = self.root.join(STAGING_DIR);
        match fs::remove_dir_all(&dir) {
            Ok(()) => tracing::debug!(dir = %dir.display(), "staging area emptied"),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(ServerError::io(format!("emptying {}", dir.display()), e)),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn storage() -> (tempfile::TempDir, LocalDirStorage) {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let s = LocalDirStorage::new(dir.path()).unwrap_or_else(|e| panic!("{e}"));
        (dir, s)
    }

    #[test]
    fn keys_must_stay_inside() {
        assert!(check_key("libraries/lib-1").is_ok());
        for bad in ["", "../x", "/etc", "libraries/../x", "a/.hidden", "a b"] {
            assert!(check_key(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn put_dir_digest_and_differences() -> Result<(), ServerError> {
        let (_d, s) = storage();
        let staged = s.staging_dir("libraries/lib-1")?;
        fs::write(staged.join("a.json"), b"{}").map_err(io("w".into()))?;
        fs::create_dir(staged.join("sub")).map_err(io("w".into()))?;
        fs::write(staged.join("sub/b.bin"), [1u8, 2, 3]).map_err(io("w".into()))?;
        let d = s.put_dir("libraries/lib-1", &staged)?;
        assert!(!staged.exists(), "staged dir is moved, not copied");
        assert_eq!(d.size, 5);
        assert_eq!(
            d.files.iter().map(|f| f.path.as_str()).collect::<Vec<_>>(),
            ["a.json", "sub/b.bin"]
        );
        let again = s.digest("libraries/lib-1")?;
        assert_eq!(again.as_ref(), Some(&d));
        assert_eq!(s.list("libraries")?, ["libraries/lib-1"]);

        // Same size, one byte flipped: caught by the per-file hash.
        let path = s.local_path("libraries/lib-1")?;
        fs::write(path.join("sub/b.bin"), [1u8, 2, 4]).map_err(io("w".into()))?;
        fs::write(path.join("extra"), b"x").map_err(io("w".into()))?;
        fs::remove_file(path.join("a.json")).map_err(io("w".into()))?;
        let now = s.digest("libraries/lib-1")?.unwrap_or_else(|| d.clone());
        let diffs = now.differences(&d);
        assert_eq!(
            diffs,
            [
                "a.json is missing",
                "sub/b.bin: SHA-256 differs",
                "extra was not written by the server"
            ]
        );
        Ok(())
    }

    fn file(path: &str, size: u64, byte: u8) -> FileDigest {
        FileDigest {
            path: path.into(),
            size,
            sha256: sha256_hex(&vec![byte; usize::try_from(size).unwrap_or(0)]),
        }
    }

    #[test]
    fn untrusted_digests_are_checked_before_use() {
        let good = Digest::from_files(vec![
            file("manifest.json", 3, 1),
            file("dynamics/m.bin", 4, 2),
        ]);
        assert_eq!(good.check_untrusted(), Ok(()));
        assert_eq!(
            Digest::from_files(vec![file("", 2, 3)]).check_untrusted(),
            Ok(())
        );

        // Paths that leave the directory, or could, are refused whatever the hashes say.
        for bad in [
            "../escape.txt",
            "a/../../b",
            "/etc/passwd",
            "a//b",
            "./a",
            "a/.",
            "a\\..\\b",
            "a\nb",
            "",
        ] {
            let d = Digest::from_files(vec![file("manifest.json", 1, 1), file(bad, 1, 1)]);
            let e = d.check_untrusted().err().unwrap_or_default();
            assert!(e.contains("file path"), "{bad:?}: {e}");
        }
        assert!(check_relative_path(&"a".repeat(2000), 1).is_err());

        // A changed file entry under the old combined hash: the combined hash is recomputed.
        let mut forged = good.clone();
        forged.files[1] = file("manifest.json", 3, 9);
        let e = forged.check_untrusted().err().unwrap_or_default();
        assert!(e.contains("its files give"), "{e}");
        let mut forged = good.clone();
        forged.size += 1;
        assert!(forged.check_untrusted().is_err());

        // Duplicates, bad hashes, too many files, too many bytes.
        let dup = Digest::from_files(vec![file("a", 1, 1), file("a", 1, 1)]);
        assert!(
            dup.check_untrusted()
                .err()
                .unwrap_or_default()
                .contains("once")
        );
        let mut not_hex = Digest::from_files(vec![file("a", 1, 1)]);
        not_hex.files[0].sha256 = "../../x".into();
        let not_hex = Digest::from_files(not_hex.files);
        assert!(
            not_hex
                .check_untrusted()
                .err()
                .unwrap_or_default()
                .contains("64 hex")
        );
        let many = Digest::from_files(
            (0..=MAX_UNTRUSTED_FILES)
                .map(|i| file(&format!("f{i}"), 0, 0))
                .collect(),
        );
        assert!(
            many.check_untrusted()
                .err()
                .unwrap_or_default()
                .contains("files")
        );
        let mut huge = file("a", 0, 0);
        huge.size = MAX_UNTRUSTED_BYTES + 1;
        let huge = Digest::from_files(vec![huge]);
        assert!(
            huge.check_untrusted()
                .err()
                .unwrap_or_default()
                .contains("bytes")
        );
    }

    #[test]
    fn put_file_is_atomic_and_quarantine_moves_it() -> Result<(), ServerError> {
        let (dir, s) = storage();
        let d = s.put_file("results/r1.json", b"[1,2]")?;
        assert_eq!(d.files.len(), 1);
        assert_eq!(d.size, 5);
        // No temp file left beside it.
        assert_eq!(s.list("results")?, ["results/r1.json"]);
        let q = s.quarantine("results/r1.json", "test")?;
        let q = q.unwrap_or_default();
        assert!(
            q.starts_with("quarantine/") && q.ends_with("results_r1.json"),
            "{q}"
        );
        assert!(dir.path().join(&q).is_file());
        assert!(s.digest("results/r1.json")?.is_none());
        assert!(s.quarantine("results/r1.json", "again")?.is_none());
        assert!(!s.delete("results/r1.json")?);
        Ok(())
    }

    #[test]
    fn delete_and_clean_staging() -> Result<(), ServerError> {
        let (dir, s) = storage();
        let staged = s.staging_dir("libraries/lib-2")?;
        fs::write(staged.join("m"), b"m").map_err(io("w".into()))?;
        s.put_dir("libraries/lib-2", &staged)?;
        let leftover = s.staging_dir("libraries/lib-3")?;
        assert!(leftover.exists());
        assert!(s.delete("libraries/lib-2")?);
        assert!(s.list("libraries")?.is_empty());
        s.clean_staging()?;
        assert!(!dir.path().join(STAGING_DIR).exists());
        Ok(())
    }
}
