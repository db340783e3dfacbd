//! Optional TLS (rustls on ring, through tonic's `tls-ring` feature).
//!
//! Off unless both `tls.cert_file` and `tls.key_file` are set; then the gRPC port speaks only
//! TLS (HTTP/2 over TLS, ALPN h2) and clients connect with `https://`. The metrics endpoint
//! stays plain HTTP.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tonic::transport::{Identity, ServerTlsConfig};

use crate::error::ServerError;

/// TLS settings.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// PEM certificate chain (leaf first) for the gRPC port; with `key_file`, turns TLS on.
    pub cert_file: Option<PathBuf>,
    /// PEM private key (PKCS#8, PKCS#1 or SEC1) of the certificate.
    pub key_file: Option<PathBuf>,
}

impl TlsConfig {
    /// Whether TLS is configured.
    pub fn enabled(&self) -> bool {
        self.cert_file.is_some() || self.key_file.is_some()
    }

    /// Checks that the two keys come together (files are read at start-up).
    pub fn validate(&self) -> Result<(), ServerError> {
        match (&self.cert_file, &self.key_file) {
            (Some(_), Some(_)) | (None, None) => Ok(()),
            (Some(_), None) => Err(ServerError::Config(
                "tls.cert_file is set but tls.key_file is not: set both (PEM certificate and \
                 its private key) or neither"
                    .to_owned(),
            )),
            (None, Some(_)) => Err(ServerError::Config(
                "tls.key_file is set but tls.cert_file is not: set both (PEM certificate and \
                 its private key) or neither"
                    .to_owned(),
            )),
        }
    }
}

fn read_pem(key: &str, path: &Path, what: &str) -> Result<Vec<u8>, ServerError> {
    let bytes = std::fs::read(path)
        .map_err(|e| ServerError::Config(format!("{key} {}: cannot read: {e}", path.display())))?;
    if !bytes.windows(11).any(|w| w == b"-----BEGIN ") {
        return Err(ServerError::Config(format!(
            "{key} {}: not a PEM file (expected a `-----BEGIN {what}-----` block)",
            path.display()
        )));
    }
    Ok(bytes)
}

/// The tonic TLS settings, or `None` when TLS is off. Errors name the config key and file.
pub fn server_tls(config: &TlsConfig) -> Result<Option<ServerTlsConfig>, ServerError> {
    config.validate()?;
    let (Some(cert), Some(key)) = (&config.cert_file, &config.key_file) else {
        return Ok(None);
    };
    let cert_pem = read_pem("tls.cert_file", cert, "CERTIFICATE")?;
    let key_pem = read_pem("tls.key_file", key, "PRIVATE KEY")?;
    tracing::info!(cert = %cert.display(), "TLS on");
    Ok(Some(
        ServerTlsConfig::new().identity(Identity::from_pem(cert_pem, key_pem)),
    ))
}

/// Applies `tls` to a server builder, mapping rustls' complaints (a key that does not match,
/// a malformed certificate) to a configuration error naming both keys.
pub fn apply<L>(
    builder: tonic::transport::Server<L>,
    tls: Option<ServerTlsConfig>,
) -> Result<tonic::transport::Server<L>, ServerError> {
    match tls {
        None => Ok(builder),
        Some(tls) => builder.tls_config(tls).map_err(|e| {
            let mut msg = e.to_string();
            let mut src = std::error::Error::source(&e);
            while let Some(s) = src {
                msg.push_str(": ");
                msg.push_str(&s.to_string());
                src = s.source();
            }
            ServerError::Config(format!(
                "tls.cert_file / tls.key_file: cannot set up TLS: {msg}"
            ))
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_go_together_and_files_are_checked() {
        assert!(TlsConfig::default().validate().is_ok());
        assert!(!TlsConfig::default().enabled());
        let half = TlsConfig {
            cert_file: Some("c.pem".into()),
            key_file: None,
        };
        let Err(e) = half.validate() else {
            panic!("a certificate without a key was accepted");
        };
        assert!(e.to_string().contains("tls.key_file"), "{e}");
        let missing = TlsConfig {
            cert_file: Some("/nonexistent/c.pem".into()),
            key_file: Some("/nonexistent/k.pem".into()),
        };
        let Err(e) = server_tls(&missing) else {
            panic!("missing certificate files were accepted");
        };
        assert!(
            e.to_string().contains("tls.cert_file /nonexistent/c.pem"),
            "{e}"
        );
    }

    #[test]
    fn loads_a_generated_certificate() -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()])?;
        let (c, k) = (dir.path().join("c.pem"), dir.path().join("k.pem"));
        std::fs::write(&c, cert.cert.pem())?;
        std::fs::write(&k, cert.signing_key.serialize_pem())?;
        let cfg = TlsConfig {
            cert_file: Some(c.clone()),
            key_file: Some(k),
        };
        let tls = server_tls(&cfg)?;
        assert!(apply(tonic::transport::Server::builder(), tls).is_ok());
        // A certificate given as the key is refused with both keys named.
        let swapped = TlsConfig {
            cert_file: Some(c.clone()),
            key_file: Some(c),
        };
        let Err(e) =
            server_tls(&swapped).and_then(|t| apply(tonic::transport::Server::builder(), t))
        else {
            panic!("a certificate given as the key was accepted");
        };
        assert!(e.to_string().contains("tls.key_file"), "{e}");
        Ok(())
    }
}
