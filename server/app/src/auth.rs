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
//!
//! **Users.** `auth.tokens_file` names a JSON file of users, each with the SHA-256 digest of
//! its token (`{"users": [{"name": "alice", "token_sha256": "<64 hex>", "admin": false}]}`,
//! made with `printf %s "$TOKEN" | sha256sum`). A call's [`Caller`] is the user whose token it
//! sent; the single token above, when also set, is the user `admin`, an admin. Resources
//! belong to the user that made them ([`crate::owners`]); without auth everybody is the one
//! anonymous admin.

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
    /// `HRL_AUTH_TOKEN`, when set, wins over this file. Its caller is the admin `admin`.
    pub token_file: Option<PathBuf>,
    /// JSON file of users and their tokens' SHA-256 digests (see the module docs); each
    /// user's resources are its own.
    pub tokens_file: Option<PathBuf>,
}

/// Who a call comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The user's name (`auth.tokens_file`); empty without auth.
    pub name: String,
    /// Admins may use every user's resources.
    pub admin: bool,
}

impl Caller {
    /// The caller of a server without auth: one user, who may do everything.
    pub fn anonymous() -> Self {
        Self {
            name: String::new(),
            admin: true,
        }
    }

    /// The caller the middleware did not name (never on a served call): allowed nothing.
    pub fn nobody() -> Self {
        Self {
            name: String::new(),
            admin: false,
        }
    }
}

/// Name of the user the single token (`HRL_AUTH_TOKEN`, `auth.token_file`) stands for.
pub const SINGLE_TOKEN_USER: &str = "admin";

/// One user's token, kept only as its SHA-256 digest.
#[derive(Clone)]
pub struct BearerToken {
    digest: [u8; 32],
    user: Caller,
}

/// Every token the server accepts, and whose each is.
#[derive(Debug, Clone)]
pub struct Credentials {
    tokens: Vec<BearerToken>,
}

impl Credentials {
    /// Just `token`.
    pub fn single(token: BearerToken) -> Self {
        Self {
            tokens: vec![token],
        }
    }

    /// The caller whose token the `authorization` header of a request carries.
    pub fn check(&self, headers: &http::HeaderMap) -> Result<Caller, tonic::Status> {
        let given = presented(headers)?;
        // Every digest is compared, so the time taken does not say which user matched.
        let mut found = None;
        for t in &self.tokens {
            if bool::from(given.ct_eq(&t.digest)) {
                found = Some(t.user.clone());
            }
        }
        found.ok_or_else(|| {
            tonic::Status::unauthenticated("invalid bearer token in the `authorization` metadata")
        })
    }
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

/// The digest of the token the `authorization` header presents.
fn presented(headers: &http::HeaderMap) -> Result<[u8; 32], tonic::Status> {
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
    Ok(digest(token.trim().as_bytes()))
}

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
            user: Caller {
                name: SINGLE_TOKEN_USER.to_owned(),
                admin: true,
            },
        })
    }

    /// Checks the `authorization` header of a request against this one token.
    pub fn check(&self, headers: &http::HeaderMap) -> Result<(), tonic::Status> {
        Credentials::single(self.clone()).check(headers).map(|_| ())
    }
}

/// Whether `path` (`/package.Service/Method`) may be called without a token.
pub fn exempt(path: &str) -> bool {
    EXEMPT_PREFIXES.iter().any(|p| path.starts_with(p))
}

/// The configured tokens (the single one and `auth.tokens_file`'s users), reading
/// `HRL_AUTH_TOKEN` from the process environment; None: auth is off.
pub fn resolve(config: &AuthConfig) -> Result<Option<Credentials>, ServerError> {
    let mut tokens: Vec<BearerToken> = resolve_from(config, std::env::var_os(TOKEN_ENV))?
        .into_iter()
        .collect();
    if let Some(file) = &config.tokens_file {
        tokens.extend(read_tokens_file(file)?);
        tracing::info!(file = %file.display(), users = tokens.len(), "bearer-token auth on (users from auth.tokens_file)");
    }
    Ok((!tokens.is_empty()).then_some(Credentials { tokens }))
}

/// `auth.tokens_file`'s form.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TokensFile {
    users: Vec<UserEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct UserEntry {
    name: String,
    token_sha256: String,
    #[serde(default)]
    admin: bool,
}

/// Longest user name.
pub const MAX_USER_NAME: usize = 64;

fn read_tokens_file(path: &Path) -> Result<Vec<BearerToken>, ServerError> {
    let source = format!("auth.tokens_file {}", path.display());
    let text = std::fs::read_to_string(path)
        .map_err(|e| ServerError::Config(format!("{source}: cannot read: {e}")))?;
    warn_if_readable_by_others(path);
    let file: TokensFile = serde_json::from_str(&text).map_err(|e| {
        ServerError::Config(format!(
            "{source}: {e}; expected {{\"users\": [{{\"name\": \"alice\", \"token_sha256\": \"<64 hex>\", \"admin\": false}}]}}"
        ))
    })?;
    let mut tokens: Vec<BearerToken> = Vec::with_capacity(file.users.len());
    for (i, u) in file.users.into_iter().enumerate() {
        let at = format!("{source}: users[{i}]");
        let fine = |c: char| c.is_ascii_alphanumeric() || "._-".contains(c);
        if u.name.is_empty() || u.name.len() > MAX_USER_NAME || !u.name.chars().all(fine) {
            return Err(ServerError::Config(format!(
                "{at}.name {:?}: use 1 to {MAX_USER_NAME} of A-Z a-z 0-9 . _ -",
                u.name
            )));
        }
        let mut d = [0u8; 32];
        hex::decode_to_slice(u.token_sha256.trim(), &mut d).map_err(|_| {
            ServerError::Config(format!(
                "{at}.token_sha256 must be 64 hex digits (printf %s \"$TOKEN\" | sha256sum)"
            ))
        })?;
        if let Some(other) = tokens
            .iter()
            .find(|t| t.user.name == u.name || t.digest == d)
        {
            return Err(ServerError::Config(format!(
                "{at}: the name or the token of '{}' again; every user needs its own",
                other.user.name
            )));
        }
        tokens.push(BearerToken {
            digest: d,
            user: Caller {
                name: u.name,
                admin: u.admin,
            },
        });
    }
    Ok(tokens)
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
            ..AuthConfig::default()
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
            ..AuthConfig::default()
        };
        assert!(resolve_from(&missing, None).is_err());
        assert!(BearerToken::new("has space", "t").is_err());
        Ok(())
    }
}
