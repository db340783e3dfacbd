//! How a [`crate::Client`] reaches its server: TLS, the bearer token and per-call deadlines.
//!
//! - `https://` URLs use TLS (rustls on ring). The server's certificate is checked against
//!   [`ConnectOptions::ca_pem`] when given (e.g. a self-signed deployment), else against the
//!   system's root certificates.
//! - [`ConnectOptions::token`] is sent as `authorization: Bearer <token>` on every call, by the
//!   [`CallMetadata`] interceptor wrapped around the channel.
//! - [`ConnectOptions::timeout`] becomes each call's `grpc-timeout`: the server stops the call's
//!   work at that deadline, and the client reports DEADLINE_EXCEEDED.

use std::time::Duration;

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::error::{ClientError, error_chain};

/// The transport every stub of [`crate::Client`] uses: the channel plus [`CallMetadata`].
pub type Transport = InterceptedService<Channel, CallMetadata>;

/// Environment variable the `hrl` CLI reads the token from (the flag `--token-file` wins).
pub const TOKEN_ENV: &str = "HRL_TOKEN";

/// Connection settings beyond the URL. `Default` is plain: no TLS roots, token or deadline.
#[derive(Clone, Default)]
pub struct ConnectOptions {
    /// Bearer token sent as `authorization: Bearer <token>` on every call.
    pub token: Option<String>,
    /// PEM CA certificate(s) that sign the server's certificate (`https://` URLs only);
    /// `None` trusts the system roots.
    pub ca_pem: Option<Vec<u8>>,
    /// Name to check the server's certificate against, when it differs from the URL's host
    /// (e.g. connecting by IP to a certificate issued for a host name).
    pub tls_domain: Option<String>,
    /// Deadline of every call (sent as `grpc-timeout`); `None` waits as long as it takes.
    pub timeout: Option<Duration>,
    /// How long to wait for the connection itself (default 10 s).
    pub connect_timeout: Option<Duration>,
}

impl std::fmt::Debug for ConnectOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConnectOptions")
            .field("token", &self.token.as_ref().map(|_| "<redacted>"))
            .field("ca_pem", &self.ca_pem.as_ref().map(Vec::len))
            .field("tls_domain", &self.tls_domain)
            .field("timeout", &self.timeout)
            .field("connect_timeout", &self.connect_timeout)
            .finish()
    }
}

impl ConnectOptions {
    /// Reads a token file: its content with surrounding whitespace trimmed, never empty.
    pub fn read_token_file(path: &std::path::Path) -> Result<String, ClientError> {
        let bad = |message: String| ClientError::InvalidOption {
            option: "token file",
            message,
        };
        let text = std::fs::read_to_string(path)
            .map_err(|e| bad(format!("{}: cannot read: {e}", path.display())))?;
        let token = text.trim();
        if token.is_empty() {
            return Err(bad(format!("{}: the file is empty", path.display())));
        }
        Ok(token.to_owned())
    }

    /// The metadata interceptor for these options (validates the token).
    pub fn call_metadata(&self) -> Result<CallMetadata, ClientError> {
        let authorization = match &self.token {
            None => None,
            Some(t) => {
                let t = t.trim();
                if t.is_empty() {
                    return Err(ClientError::InvalidOption {
                        option: "token",
                        message: "is empty".to_owned(),
                    });
                }
                Some(MetadataValue::try_from(format!("Bearer {t}")).map_err(|_| {
                    ClientError::InvalidOption {
                        option: "token",
                        message: "must be visible ASCII (it travels in an HTTP header)".to_owned(),
                    }
                })?)
            }
        };
        Ok(CallMetadata {
            authorization,
            timeout: self.timeout,
        })
    }

    /// The tonic endpoint for `url` (already normalised) with TLS set up for `https://`.
    pub(crate) fn endpoint(&self, url: &str) -> Result<Endpoint, ClientError> {
        let invalid = |message: String| ClientError::InvalidUrl {
            url: url.to_owned(),
            message,
        };
        let mut endpoint =
            Endpoint::from_shared(url.to_owned()).map_err(|e| invalid(error_chain(&e)))?;
        endpoint =
            endpoint.connect_timeout(self.connect_timeout.unwrap_or(Duration::from_secs(10)));
        let https = url.starts_with("https://");
        if !https && (self.ca_pem.is_some() || self.tls_domain.is_some()) {
            return Err(invalid(
                "a CA file or TLS domain was given, so use an https:// URL".to_owned(),
            ));
        }
        if https {
            let mut tls = ClientTlsConfig::new();
            tls = match &self.ca_pem {
                Some(pem) => tls.ca_certificate(Certificate::from_pem(pem)),
                None => tls.with_native_roots(),
            };
            if let Some(domain) = &self.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            endpoint = endpoint
                .tls_config(tls)
                .map_err(|e| invalid(format!("TLS setup: {}", error_chain(&e))))?;
        }
        Ok(endpoint)
    }
}

/// Adds the bearer token and the deadline to every outgoing call.
#[derive(Clone, Default)]
pub struct CallMetadata {
    authorization: Option<MetadataValue<Ascii>>,
    timeout: Option<Duration>,
}

impl std::fmt::Debug for CallMetadata {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CallMetadata")
            .field(
                "authorization",
                &self.authorization.as_ref().map(|_| "<redacted>"),
            )
            .field("timeout", &self.timeout)
            .finish()
    }
}

impl Interceptor for CallMetadata {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.authorization {
            request.metadata_mut().insert("authorization", v.clone());
        }
        // A deadline the caller set on this request itself wins.
        if let Some(t) = self.timeout
            && !request.metadata().contains_key("grpc-timeout")
        {
            request.set_timeout(t);
        }
        Ok(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_is_added_and_redacted() {
        let opts = ConnectOptions {
            token: Some("abc".into()),
            timeout: Some(Duration::from_millis(250)),
            ..ConnectOptions::default()
        };
        assert!(!format!("{opts:?}").contains("abc"));
        let mut m = opts.call_metadata().unwrap_or_default();
        assert!(!format!("{m:?}").contains("abc"));
        let r = m.call(tonic::Request::new(())).ok();
        let md = r.map(|r| r.metadata().clone()).unwrap_or_default();
        assert_eq!(
            md.get("authorization").and_then(|v| v.to_str().ok()),
            Some("Bearer abc")
        );
        assert!(md.get("grpc-timeout").is_some());
        let empty = ConnectOptions {
            token: Some(" ".into()),
            ..ConnectOptions::default()
        };
        assert!(empty.call_metadata().is_err());
    }

    #[test]
    fn client_side_timeout_reads_as_deadline_exceeded() {
        let status = tonic::Status::from_error(Box::new(tonic::TimeoutExpired(())));
        assert_eq!(status.code(), tonic::Code::Cancelled, "tonic's own mapping");
        let e = ClientError::from(status);
        assert_eq!(e.code(), Some(tonic::Code::DeadlineExceeded));
        // A real cancellation stays CANCELLED.
        let e = ClientError::from(tonic::Status::cancelled("the server stopped it"));
        assert_eq!(e.code(), Some(tonic::Code::Cancelled));
    }

    #[test]
    fn ca_needs_https() {
        let opts = ConnectOptions {
            ca_pem: Some(b"x".to_vec()),
            ..ConnectOptions::default()
        };
        assert!(matches!(
            opts.endpoint("http://127.0.0.1:1"),
            Err(ClientError::InvalidUrl { .. })
        ));
    }
}
