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
    runtime: tokio::runtime::Runtime,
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
            runtime,
        })
    }

    fn url(&self, key: &str) -> String {
        format!("s3://{}/{key}", self.bucket)
    }

    /// Writes one object (all or nothing).
    pub fn put(&self, key: &str, bytes: Vec<u8>) -> Result<(), ServerError> {
        let path = ObjectPath::from(key);
        self.runtime
            .block_on(self.store.put(&path, bytes.into()))
            .map(drop)
            .map_err(s3_error(format!("writing {}", self.url(key))))
    }

    /// Reads one object; `None` when there is none.
    pub fn get(&self, key: &str) -> Result<Option<Vec<u8>>, ServerError> {
        let path = ObjectPath::from(key);
        let what = format!("reading {}", self.url(key));
        self.runtime.block_on(async {
            match self.store.get(&path).await {
                Ok(r) => r
                    .bytes()
                    .await
                    .map(|b| Some(b.to_vec()))
                    .map_err(s3_error(what)),
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(e) => Err(s3_error(what)(e)),
            }
        })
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
            let path = dir.join(&f.path);
            let bytes = std::fs::read(&path)
                .map_err(|e| ServerError::io(format!("reading {}", path.display()), e))?;
            self.put(&format!("{key}/{}", f.path), bytes)?;
        }
        let json = serde_json::to_vec(&digest)
            .map_err(|e| ServerError::Store(format!("serialising a digest: {e}")))?;
        self.put(&format!("{key}/{DIGEST_OBJECT}"), json)?;
        Ok(digest)
    }

    /// The digest of the directory uploaded under `key/`; `None` when there is none (or its
    /// upload never finished).
    pub fn digest(&self, key: &str) -> Result<Option<Digest>, ServerError> {
        let Some(bytes) = self.get(&format!("{key}/{DIGEST_OBJECT}"))? else {
            return Ok(None);
        };
        serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| ServerError::DataLoss {
                message: format!("{}/{DIGEST_OBJECT} is not a digest: {e}", self.url(key)),
            })
    }

    /// Downloads the directory uploaded under `key/` into the new directory `into` (its parent
    /// must exist), every file checked against the digest, and the whole against `expect`
    /// (a sha256) when given. Files are written to a partial directory beside it and renamed at the end.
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
        // One partial directory per process: two downloads of the same library may race.
        let partial = PathBuf::from(format!("{}.partial-{}", into.display(), std::process::id()));
        let _ = std::fs::remove_dir_all(&partial);
        for f in &digest.files {
            let bytes =
                self.get(&format!("{key}/{}", f.path))?
                    .ok_or_else(|| ServerError::DataLoss {
                        message: format!("{}/{} is missing", self.url(key), f.path),
                    })?;
            let sha = sha256_hex(&bytes);
            if sha != f.sha256 || bytes.len() as u64 != f.size {
                return Err(ServerError::DataLoss {
                    message: format!(
                        "{}/{}: sha256 {sha} ({} bytes), the digest says {} ({} bytes)",
                        self.url(key),
                        f.path,
                        bytes.len(),
                        f.sha256,
                        f.size
                    ),
                });
            }
            let path = partial.join(&f.path);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| ServerError::io(format!("creating {}", parent.display()), e))?;
            }
            std::fs::write(&path, &bytes)
                .map_err(|e| ServerError::io(format!("writing {}", path.display()), e))?;
        }
        if let Err(e) = std::fs::rename(&partial, into) {
            let _ = std::fs::remove_dir_all(&partial);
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
