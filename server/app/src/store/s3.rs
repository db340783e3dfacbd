//! An S3-compatible object store (AWS S3, MinIO, Ceph, ...) for what runs outside the server
//! needs: `s3://bucket/prefix` locations, through the `object_store` crate. Credentials and the
//! endpoint come from the usual AWS variables (`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
//! `AWS_REGION`, `AWS_ENDPOINT_URL` or `AWS_ENDPOINT`, `AWS_ALLOW_HTTP=true` for a plain-http
//! endpoint), as every S3 tool reads them.
//!
//! The same rules as the local artefact store:
//! - a PUT is all or nothing (S3 never shows half an object), so single documents (a run's
//!   outcome) are written in one PUT, the object-store form of temp-file-then-rename;
//! - a directory (a library) is uploaded file by file under `<key>/`, then its [`Digest`] as
//!   `<key>/DIGEST.json`, last: the commit. A reader that finds no digest sees no artefact, and
//!   every file it downloads is checked against the digest's sha256 before it is used.
//!
//! Blocking: each call drives its own single-threaded runtime (call it from worker threads,
//! `spawn_blocking` or plain `main`, never on the RPC runtime's async tasks).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::artefacts::{Digest, digest_path, sha256_hex};
use crate::error::ServerError;
use object_store::ObjectStore;
use object_store::aws::AmazonS3Builder;
use object_store::path::Path as ObjectPath;

/// The object, last in a directory's upload, that commits it.
pub const DIGEST_OBJECT: &str = "DIGEST.json";

/// The object holding a single-file artefact (its digest's one file has the empty path).
const FILE_OBJECT: &str = "FILE";

/// The object of file `path` (relative, `""` for a single-file artefact) of upload `key`.
fn object_of(key: &str, path: &str) -> String {
    if path.is_empty() {
        format!("{key}/{FILE_OBJECT}")
    } else {
        format!("{key}/{path}")
    }
}

/// The local file of `path` in the artefact at `root`.
fn local_of(root: &Path, path: &str) -> PathBuf {
    if path.is_empty() {
        root.to_path_buf()
    } else {
        root.join(path)
    }
}

/// The largest `DIGEST.json` read (a digest of
/// [`MAX_UNTRUSTED_FILES`](super::artefacts::MAX_UNTRUSTED_FILES) files is far smaller).
const MAX_DIGEST_OBJECT_BYTES: u64 = 4 << 20;

/// Creates the file `path` with `bytes`; an existing file or link there is an error, never
/// followed or overwritten.
fn write_new(path: &Path, bytes: &[u8]) -> Result<(), ServerError> {
    use std::io::Write as _;
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .and_then(|mut f| f.write_all(bytes))
        .map_err(|e| ServerError::io(format!("writing {}", path.display()), e))
}

/// Removes a partial download, file or directory, if any.
fn remove_any(path: &Path) {
    let _ = std::fs::remove_dir_all(path);
    let _ = std::fs::remove_file(path);
}

/// An `s3://bucket/key` location.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct S3Url {
    /// The bucket.
    pub bucket: String,
    /// The key (no leading or trailing `/`; empty for the bucket's root).
    pub key: String,
}

impl S3Url {
    /// Parses `s3://bucket[/key]`; `None` for anything that is not an `s3://` URL.
    pub fn parse(url: &str) -> Option<Result<Self, ServerError>> {
        let rest = url.strip_prefix("s3://")?;
        let (bucket, key) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Some(Err(ServerError::invalid(
                "url",
                format!("{url:?} has no bucket: write s3://BUCKET/PREFIX"),
            )));
        }
        let key = key.trim_matches('/');
        if key.split('/').any(|p| p == "." || p == "..") {
            return Some(Err(ServerError::invalid(
                "url",
                format!("{url:?}: a key may not contain . or .. components"),
            )));
        }
        Some(Ok(Self {
            bucket: bucket.to_owned(),
            key: key.to_owned(),
        }))
    }

    /// This location with `/rest` appended.
    pub fn join(&self, rest: &str) -> Self {
        let rest = rest.trim_matches('/');
        let key = match (self.key.is_empty(), rest.is_empty()) {
            (_, true) => self.key.clone(),
            (true, false) => rest.to_owned(),
            (false, false) => format!("{}/{rest}", self.key),
        };
        Self {
            bucket: self.bucket.clone(),
            key,
        }
    }
}

impl std::fmt::Display for S3Url {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "s3://{}/{}", self.bucket, self.key)
    }
}

fn s3_error(what: String) -> impl FnOnce(object_store::Error) -> ServerError {
    move |e| ServerError::Cluster {
        engine: "s3".into(),
        message: format!("{what}: {e}"),
    }
}

/// One bucket of an S3-compatible store.
#[derive(Debug)]
pub struct S3Bucket {
    store: Arc<dyn ObjectStore>,
    bucket: String,
    /// Always `Some` until dropped (dropping a runtime on an async task would panic, so
    /// [`Drop`] shuts it down in the background instead).
    runtime: Option<tokio::runtime::Runtime>,
}

impl Drop for S3Bucket {
    fn drop(&mut self) {
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_background();
        }
    }
}

impl S3Bucket {
    /// The bucket, with credentials and endpoint from the AWS environment variables.
    pub fn from_env(bucket: &str) -> Result<Self, ServerError> {
        let store = AmazonS3Builder::from_env()
            .with_bucket_name(bucket)
            .build()
            .map_err(s3_error(format!(
                "configuring the S3 client for bucket {bucket}"
            )))?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| ServerError::io("starting the S3 client's runtime", e))?;
        Ok(Self {
            store: Arc::new(store),
            bucket: bucket.to_owned(),
            runtime: Some(runtime),
        })
    }

    fn block_on<F: std::future::Future>(&self, future: F) -> Result<F::Output, ServerError> {
        let rt = self
            .runtime
            .as_ref()
            .ok_or_else(|| ServerError::Store("the S3 client was shut down".into()))?;
        Ok(rt.block_on(future))
    }

    fn url(&self, key: &str) -> String {
        format!("s3://{}/{key}", self.bucket)
    }

    /// Writes one object (all or nothing).
    pub fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), ServerError> {
        let path = ObjectPath::from(key);
        self.block_on(self.store.put(&path, bytes.into()))?
            .map(drop)
            .map_err(s3_error(format!("writing {}", self.url(key))))
    }

    /// Reads one object; `None` when there is none.
    pub fn get(&self, key: &str) -> Result<Option<Vec<u8>>, ServerError> {
        self.get_at_most(key, u64::MAX)
    }

    /// Reads one object of at most `max` bytes; `None` when there is none. A larger object is
    /// refused (DATA_LOSS) from its metadata, before its body is read into memory.
    fn get_at_most(&self, key: &str, max: u64) -> Result<Option<Vec<u8>>, ServerError> {
        let path = ObjectPath::from(key);
        let what = format!("reading {}", self.url(key));
        self.block_on(async {
            match self.store.get(&path).await {
                Ok(r) if r.meta.size > max => Err(ServerError::DataLoss {
                    message: format!(
                        "{} has {} bytes, more than the {max} expected",
                        self.url(key),
                        r.meta.size
                    ),
                }),
                Ok(r) => r
                    .bytes()
                    .await
                    .map(|b| Some(b.to_vec()))
                    .map_err(s3_error(what)),
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(e) => Err(s3_error(what)(e)),
            }
        })?
    }

    /// Uploads the directory `dir` under `key/`, its digest last; returns the digest. An
    /// upload that already has a digest with the same sha256 is left as it is.
    pub fn upload_dir(&self, key: &str, dir: &Path) -> Result<Digest, ServerError> {
        let digest = digest_path(dir)?.ok_or_else(|| {
            ServerError::Store(format!("{} vanished before its upload", dir.display()))
        })?;
        if let Some(existing) = self.digest(key)?
            && existing.sha256 == digest.sha256
        {
            return Ok(digest);
        }
        for f in &digest.files {
            let path = local_of(dir, &f.path);
            let bytes = std::fs::read(&path)
                .map_err(|e| ServerError::io(format!("reading {}", path.display()), e))?;
            self.put(&object_of(key, &f.path), bytes)?;
        }
        let json = serde_json::to_vec(&digest)
            .map_err(|e| ServerError::Store(format!("serialising a digest: {e}")))?;
        self.put(&format!("{key}/{DIGEST_OBJECT}"), json)?;
        Ok(digest)
    }

    /// The digest of the directory uploaded under `key/`; `None` when there is none (or its
    /// upload never finished). It is checked as anything from outside the server is
    /// ([`Digest::check_untrusted`]: paths that stay inside, bounded sizes, a combined sha256
    /// that its file list gives), so a forged one is DATA_LOSS before any path in it is used.
    pub fn digest(&self, key: &str) -> Result<Option<Digest>, ServerError> {
        let object = format!("{key}/{DIGEST_OBJECT}");
        let Some(bytes) = self.get_at_most(&object, MAX_DIGEST_OBJECT_BYTES)? else {
            return Ok(None);
        };
        let bad = |why: String| ServerError::DataLoss {
            message: format!("{} is not a valid digest: {why}", self.url(&object)),
        };
        let digest: Digest = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
        digest.check_untrusted().map_err(bad)?;
        Ok(Some(digest))
    }

    /// Downloads the directory uploaded under `key/` into the new directory `into` (its parent
    /// must exist), and checks it against `expect` (a sha256) when given.
    ///
    /// Nothing from the store is trusted: the digest is checked before its paths are used,
    /// every object is refused when larger than its entry, and the files are written into a
    /// new partial directory beside `into` (created here, so that nothing planted there can
    /// redirect a write), whose digest is then recomputed from the bytes on disk and must be
    /// the expected one. Only then is it renamed into place; on any mismatch it is removed and
    /// the answer is DATA_LOSS.
    pub fn download_dir(
        &self,
        key: &str,
        into: &Path,
        expect: Option<&str>,
    ) -> Result<Digest, ServerError> {
        let digest = self.digest(key)?.ok_or_else(|| {
            ServerError::precondition(format!(
                "{} holds no complete upload (no {DIGEST_OBJECT}): upload it first",
                self.url(key)
            ))
        })?;
        if let Some(want) = expect
            && digest.sha256 != want
        {
            return Err(ServerError::DataLoss {
                message: format!(
                    "{} has sha256 {}, not the {want} its name promises",
                    self.url(key),
                    digest.sha256
                ),
            });
        }
        // One partial copy per download: two downloads of the same library may race.
        let partial = PathBuf::from(format!(
            "{}.partial-{}",
            into.display(),
            uuid::Uuid::new_v4().simple()
        ));
        let fetched = self
            .fetch_into(key, &digest, &partial)
            .and_then(|()| self.verify_local(key, &digest, &partial));
        if let Err(e) = fetched {
            remove_any(&partial);
            return Err(e);
        }
        if let Err(e) = std::fs::rename(&partial, into) {
            remove_any(&partial);
            // Another download of the same content won the race: its copy is as good.
            if digest_path(into)?.is_none_or(|d| d.sha256 != digest.sha256) {
                return Err(ServerError::io(
                    format!("moving {} to {}", partial.display(), into.display()),
                    e,
                ));
            }
        }
        Ok(digest)
    }

    /// Writes every file of `digest` (already checked) under the new path `partial`, each
    /// object checked against its entry.
    fn fetch_into(&self, key: &str, digest: &Digest, partial: &Path) -> Result<(), ServerError> {
        let single = digest.files.len() == 1 && digest.files[0].path.is_empty();
        if !single {
            std::fs::create_dir(partial)
                .map_err(|e| ServerError::io(format!("creating {}", partial.display()), e))?;
        }
        for f in &digest.files {
            let url = format!("{}/{}", self.url(key), f.path);
            let bytes = self
                .get_at_most(&object_of(key, &f.path), f.size)?
                .ok_or_else(|| ServerError::DataLoss {
                    message: format!("{url} is missing"),
                })?;
            let sha = sha256_hex(&bytes);
            if sha != f.sha256 || bytes.len() as u64 != f.size {
                return Err(ServerError::DataLoss {
                    message: format!(
                        "{url}: sha256 {sha} ({} bytes), the digest says {} ({} bytes)",
                        bytes.len(),
                        f.sha256,
                        f.size
                    ),
                });
            }
            let path = local_of(partial, &f.path);
            if !single && let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| ServerError::io(format!("creating {}", parent.display()), e))?;
            }
            write_new(&path, &bytes)?;
        }
        Ok(())
    }

    /// Recomputes the digest of what was written to `partial`: it must be `digest`, file for
    /// file, before the copy is used.
    fn verify_local(&self, key: &str, digest: &Digest, partial: &Path) -> Result<(), ServerError> {
        let on_disk = digest_path(partial)?.ok_or_else(|| {
            ServerError::Store(format!(
                "{} vanished while it was written",
                partial.display()
            ))
        })?;
        let differences = on_disk.differences(digest);
        if differences.is_empty() {
            return Ok(());
        }
        Err(ServerError::DataLoss {
            message: format!(
                "{} as downloaded does not match its digest: {}",
                self.url(key),
                differences.join("; ")
            ),
        })
    }

    /// Deletes one object (a missing one is no error).
    pub fn delete(&self, key: &str) -> Result<(), ServerError> {
        let path = ObjectPath::from(key);
        match self.block_on(self.store.delete(&path))? {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(s3_error(format!("deleting {}", self.url(key)))(e)),
        }
    }

    /// The "directories" directly under `prefix/` (their full keys).
    pub fn list_dirs(&self, prefix: &str) -> Result<Vec<String>, ServerError> {
        let path = ObjectPath::from(prefix);
        let listed = self
            .block_on(self.store.list_with_delimiter(Some(&path)))?
            .map_err(s3_error(format!("listing {}", self.url(prefix))))?;
        let mut out: Vec<String> = listed
            .common_prefixes
            .into_iter()
            .map(|p| p.to_string())
            .collect();
        out.sort();
        Ok(out)
    }
}

/// [`ArtefactStorage`](super::ArtefactStorage) in an S3-compatible store
/// (`server.artefact_store = "s3://bucket/prefix"`): artefact `key` is the upload
/// `<prefix>/<key>/`, committed by its `DIGEST.json`. Reads go through a local copy in the
/// cache (the data directory), downloaded and checked file by file when it does not match the
/// store's digest; writes are staged in the cache, uploaded, then kept as the cached copy.
#[derive(Debug)]
pub struct S3Storage {
    bucket: S3Bucket,
    root: S3Url,
    cache: super::LocalDirStorage,
}

impl S3Storage {
    /// The store at `url`, with its local copies under `cache`.
    pub fn new(url: &S3Url, cache: &Path) -> Result<Self, ServerError> {
        Ok(Self {
            bucket: S3Bucket::from_env(&url.bucket)?,
            root: url.clone(),
            cache: super::LocalDirStorage::new(cache)?,
        })
    }

    fn key(&self, key: &str) -> Result<String, ServerError> {
        super::artefacts::check_key(key)?;
        Ok(self.root.join(key).key)
    }
}

impl super::ArtefactStorage for S3Storage {
    fn staging_dir(&self, key: &str) -> Result<PathBuf, ServerError> {
        self.cache.staging_dir(key)
    }

    fn put_dir(&self, key: &str, staged: &Path) -> Result<Digest, ServerError> {
        let uploaded = self.bucket.upload_dir(&self.key(key)?, staged)?;
        let cached = self.cache.put_dir(key, staged)?;
        if cached.sha256 != uploaded.sha256 {
            return Err(ServerError::Store(format!(
                "artefact {key} changed while it was uploaded"
            )));
        }
        Ok(uploaded)
    }

    fn put_file(&self, key: &str, bytes: &[u8]) -> Result<Digest, ServerError> {
        self.cache.put_file(key, bytes)?;
        self.bucket
            .upload_dir(&self.key(key)?, &self.cache.local_path(key)?)
    }

    fn local_path(&self, key: &str) -> Result<PathBuf, ServerError> {
        let local = self.cache.local_path(key)?;
        let Some(remote) = self.digest(key)? else {
            return Ok(local);
        };
        if self
            .cache
            .digest(key)?
            .is_some_and(|d| d.sha256 == remote.sha256)
        {
            return Ok(local);
        }
        let staged = self.cache.staging_dir(key)?;
        std::fs::remove_dir(&staged)
            .map_err(|e| ServerError::io(format!("preparing {}", staged.display()), e))?;
        self.bucket
            .download_dir(&self.key(key)?, &staged, Some(&remote.sha256))?;
        self.cache.put_dir(key, &staged)?;
        tracing::info!(artefact = key, store = %self.root, "artefact downloaded into the cache");
        Ok(local)
    }

    fn digest(&self, key: &str) -> Result<Option<Digest>, ServerError> {
        self.bucket.digest(&self.key(key)?)
    }

    fn quarantine(&self, key: &str, reason: &str) -> Result<Option<String>, ServerError> {
        let k = self.key(key)?;
        self.cache.quarantine(key, reason)?;
        match self.bucket.digest(&k) {
            Ok(None) => return Ok(None),
            Ok(Some(_)) | Err(ServerError::DataLoss { .. }) => {}
            Err(e) => return Err(e),
        }
        // Uncommitted (its digest gone), it is never loaded again; the files stay to look at.
        self.bucket
            .put(&format!("{k}/QUARANTINED.txt"), reason.as_bytes().to_vec())?;
        self.bucket.delete(&format!("{k}/{DIGEST_OBJECT}"))?;
        Ok(Some(format!("{} (uncommitted)", self.root.join(key))))
    }

    fn delete(&self, key: &str) -> Result<bool, ServerError> {
        let k = self.key(key)?;
        let digest = match self.bucket.digest(&k) {
            Ok(Some(digest)) => digest,
            Ok(None) => return self.cache.delete(key),
            // A forged digest names no file to trust: uncommit the upload and leave its
            // objects to whoever can list the bucket.
            Err(ServerError::DataLoss { message }) => {
                tracing::warn!(artefact = key, %message, "deleting an upload whose digest is not valid");
                self.bucket.delete(&format!("{k}/{DIGEST_OBJECT}"))?;
                self.cache.delete(key)?;
                return Ok(true);
            }
            Err(e) => return Err(e),
        };
        // The commit first, so that a delete cut short leaves an uncommitted upload.
        self.bucket.delete(&format!("{k}/{DIGEST_OBJECT}"))?;
        for f in &digest.files {
            self.bucket.delete(&object_of(&k, &f.path))?;
        }
        self.cache.delete(key)?;
        Ok(true)
    }

    fn list(&self, prefix: &str) -> Result<Vec<String>, ServerError> {
        let root = self.key(prefix)?;
        Ok(self
            .bucket
            .list_dirs(&root)?
            .into_iter()
            .filter_map(|k| k.rsplit('/').next().map(|name| format!("{prefix}/{name}")))
            .collect())
    }

    fn clean_staging(&self) -> Result<(), ServerError> {
        self.cache.clean_staging()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn s3_urls() {
        let u = S3Url::parse("s3://bkt/a/b/").and_then(Result::ok);
        assert_eq!(
            u,
            Some(S3Url {
                bucket: "bkt".into(),
                key: "a/b".into()
            })
        );
        let u = u.unwrap_or_else(|| panic!("parsed"));
        assert_eq!(u.join("c/d.json").to_string(), "s3://bkt/a/b/c/d.json");
        assert_eq!(
            S3Url::parse("s3://bkt").and_then(Result::ok).map(|u| u.key),
            Some(String::new())
        );
        assert!(S3Url::parse("/local/dir").is_none());
        assert!(matches!(S3Url::parse("s3:///x"), Some(Err(_))));
        assert!(matches!(S3Url::parse("s3://b/../x"), Some(Err(_))));
    }
}
