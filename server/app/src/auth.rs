//! Optional bearer-token authentication for every RPC but health and reflection.
//!
//! The token comes from the environment variable `HRL_AUTH_TOKEN` or from the file named by
//! `auth.token_file` (its content, surrounding whitespace trimmed). When both are set,
//! **`HRL_AUTH_TOKEN` wins** (as environment variables beat files in the config layers) and a
//! warning is logged. When neither is set, authentication is off. A set but empty
//! `HRL_AUTH_TOKEN` or an empty file is an error, never "auth off".
//!
//! With a token, every call must carry the metadata `authorization: Bearer <token>`, else it
//! is answered UNAUTHENTICATED with a message saying which header to send. Exempt, so that
//! probes and tooling work without secrets: `grpc.health.v1.Health` (load balancers, the
//! Docker health check) and server reflection (`grpcurl list/describe`: it reveals only the
//! schema, which is public in `proto/`).
//!
//! Tokens are compared as SHA-256 digests in constant time, so neither the token's content
//! nor its length leaks through timing. The server keeps only the digest.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};
use subtle::ConstantTimeEq as _;

use crate::error::ServerError;

/// Environment variable holding the token itself (wins over `auth.token_file`).
pub const TOKEN_ENV: &str = "HRL_AUTH_TOKEN";

/// Longest accepted token, in bytes.
pub const MAX_TOKEN_BYTES: usize = 4096;

/// gRPC path prefixes callable without a token.
pub const EXEMPT_PREFIXES: [&str; 3] = [
    "/grpc.health.v1.Health/",
    "/grpc.reflection.v1.ServerReflection/",
    "/grpc.reflection.v1alpha.ServerReflection/",
];

/// Authentication settings.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// File holding the bearer token that every RPC except health and reflection must send
    /// (`authorization: Bearer <token>`); `null` with `HRL_AUTH_TOKEN` unset means no auth.
    /// `HRL_AUTH_TOKEN`, when set, wins over this file.
    pub token_file: Option<PathBuf>,
}

/// The token the server expects, kept only as its SHA-256 digest.
#[derive(Clone)]
pub struct BearerToken {
    digest: [u8; 32],
}

impl std::fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BearerToken(<redacted>)")
    }
}

fn digest(bytes: &[u8]) -> [u8; 32] {
    Sha256::digest(bytes).into()
}

/// What a client must send, for error messages.
const HOW: &str = "send the metadata header `authorization: Bearer <token>` (hrl: --token-file \
                   FILE or HRL_TOKEN; grpcurl: -H 'authorization: Bearer <token>')";

fn unauthenticated(why: &str) -> tonic::Status {
    tonic::Status::unauthenticated(format!("{why}: this server requires a bearer token; {HOW}"))
}

impl BearerToken {
    /// A token from its text; `source` names where it came from, for errors.
    pub fn new(token: &str, source: &str) -> Result<Self, ServerError> {
        if token.is_empty() {
            return Err(ServerError::Config(format!(
                "{source}: the token is empty; set a token, or unset it to turn auth off"
            )));
        }
        if token.len() > MAX_TOKEN_BYTES {
            return Err(ServerError::Config(format!(
                "{source}: the token is {} bytes, above the limit of {MAX_TOKEN_BYTES}",
                token.len()
            )));
        }
        if let Some(c) = token.chars().find(|c| !c.is_ascii_graphic()) {
            return Err(ServerError::Config(format!(
                "{source}: the token contains {c:?}; use visible ASCII characters only \
                 (it travels in an HTTP header), e.g. `openssl rand -hex 32`"
            )));
        }
        Ok(Self {
            digest: digest(token.as_bytes()),
        })
    }

    /// Checks the `authorization` header of a request.
    pub fn check(&self, headers: &http::HeaderMap) -> Result<(), tonic::Status> {
        let Some(value) = headers.get(http::header::AUTHORIZATION) else {
            return Err(unauthenticated("missing `authorization` metadata"));
        };
        let Ok(value) = value.to_str() else {
            return Err(unauthenticated("the `authorization` metadata is not ASCII"));
        };
        let (scheme, token) = value.trim().split_once(' ').unwrap_or((value, ""));
        if !scheme.eq_ignore_ascii_case("bearer") {
            return Err(unauthenticated(
                "the `authorization` metadata must use the Bearer scheme",
            ));
        }
        let given = digest(token.trim().as_bytes());
        if bool::from(given.ct_eq(&self.digest)) {
            Ok(())
        } else {
            Err(tonic::Status::unauthenticated(
                "invalid bearer token in the `authorization` metadata",
            ))
        }
    }
}

/// Whether `path` (`/package.Service/Method`) may be called without a token.
pub fn exempt(path: &str) -> bool {
    EXEMPT_PREFIXES.iter().any(|p| path.starts_with(p))
}

/// The configured token, reading `HRL_AUTH_TOKEN` from the process environment.
pub fn resolve(config: &AuthConfig) -> Result<Option<BearerToken>, ServerError> {
    resolve_from(config, std::env::var_os(TOKEN_ENV))
}

/// The configured token, given the value of `HRL_AUTH_TOKEN` (see the module docs for which
/// source wins).
pub fn resolve_from(
    config: &AuthConfig,
    env: Option<OsString>,
) -> Result<Option<BearerToken>, ServerError> {
    if let Some(value) = env {
        let Some(value) = value.to_str() else {
            return Err(ServerError::Config(format!(
                "{TOKEN_ENV} is not valid UTF-8"
            )));
        };
        if let Some(file) = &config.token_file {
            tracing::warn!(
                ignored = %file.display(),
                "both {TOKEN_ENV} and auth.token_file are set; using {TOKEN_ENV}"
            );
        }
        let token = BearerToken::new(value.trim(), TOKEN_ENV)?;
        tracing::info!("bearer-token auth on (token from {TOKEN_ENV})");
        return Ok(Some(token));
    }
    let Some(file) = &config.token_file else {
        return Ok(None);
    };
    let token = read_token_file(file)?;
    tracing::info!(file = %file.display(), "bearer-token auth on (token from auth.token_file)");
    Ok(Some(token))
}

fn read_token_file(path: &Path) -> Result<BearerToken, ServerError> {
    let source = format!("auth.token_file {}", path.display());
    let text = std::fs::read_to_string(path)
        .map_err(|e| ServerError::Config(format!("{source}: cannot read: {e}")))?;
    warn_if_readable_by_others(path);
    BearerToken::new(text.trim(), &source)
}

#[cfg(unix)]
fn warn_if_readable_by_others(path: &Path) {
    use std::os::unix::fs::PermissionsExt as _;
    if let Ok(meta) = std::fs::metadata(path)
        && meta.permissions().mode() & 0o077 != 0
    {
        tracing::warn!(
            file = %path.display(),
            mode = format!("{:o}", meta.permissions().mode() & 0o777),
            "auth.token_file is readable by other users; chmod 600 it"
        );
    }
}

#[cfg(not(unix))]
fn warn_if_readable_by_others(_path: &Path) {}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(auth: Option<&str>) -> http::HeaderMap {
        let mut h = http::HeaderMap::new();
        if let Some(v) = auth
            && let Ok(v) = http::HeaderValue::from_str(v)
        {
            h.insert(http::header::AUTHORIZATION, v);
        }
        h
    }

    #[test]
    fn checks_the_bearer_header() {
        let t = BearerToken::new("s3cret-token", "test").unwrap_or_else(|e| panic!("{e}"));
        assert!(t.check(&headers(Some("Bearer s3cret-token"))).is_ok());
        assert!(t.check(&headers(Some("bearer s3cret-token"))).is_ok());
        for bad in [
            None,
            Some("Bearer wrong"),
            Some("Basic s3cret-token"),
            Some("s3cret-token"),
            Some("Bearer "),
        ] {
            let s = t.check(&headers(bad)).err();
            assert_eq!(
                s.as_ref().map(tonic::Status::code),
                Some(tonic::Code::Unauthenticated),
                "{bad:?}"
            );
        }
        let missing = t
            .check(&headers(None))
            .err()
            .map(|s| s.message().to_owned());
        assert!(
            missing.is_some_and(|m| m.contains("authorization: Bearer <token>")),
            "the message says what to send"
        );
        assert!(format!("{t:?}").contains("redacted"));
    }

    #[test]
    fn exempt_paths() {
        assert!(exempt("/grpc.health.v1.Health/Check"));
        assert!(exempt(
            "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"
        ));
        assert!(!exempt("/hrl.v1.EnvironmentService/ListEnvironments"));
        assert!(!exempt("/grpc.health.v1.HealthX/Check"));
    }

    #[test]
    fn sources_and_precedence() -> Result<(), ServerError> {
        let dir = tempfile::tempdir().map_err(|e| ServerError::io("tempdir", e))?;
        let file = dir.path().join("token");
        std::fs::write(&file, "from-file\n").map_err(|e| ServerError::io("write", e))?;
        let cfg = AuthConfig {
            token_file: Some(file.clone()),
        };
        let ok = |t: &Option<BearerToken>, s: &str| {
            t.as_ref()
                .is_some_and(|t| t.check(&headers(Some(&format!("Bearer {s}")))).is_ok())
        };
        assert!(
            ok(&resolve_from(&cfg, None)?, "from-file"),
            "file, newline trimmed"
        );
        let both = resolve_from(&cfg, Some("from-env".into()))?;
        assert!(
            ok(&both, "from-env") && !ok(&both, "from-file"),
            "the env var wins"
        );
        assert!(
            resolve_from(&AuthConfig::default(), None)?.is_none(),
            "off by default"
        );
        // Empty sources are errors, not "auth off".
        assert!(resolve_from(&AuthConfig::default(), Some("".into())).is_err());
        std::fs::write(&file, "  \n").map_err(|e| ServerError::io("write", e))?;
        let e = resolve_from(&cfg, None).err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("auth.token_file") && e.contains("empty")));
        let missing = AuthConfig {
            token_file: Some(dir.path().join("nope")),
        };
        assert!(resolve_from(&missing, None).is_err());
        assert!(BearerToken::new("has space", "t").is_err());
        Ok(())
    }
}
