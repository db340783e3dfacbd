//! Test-time TLS certificates, bearer tokens and the metrics endpoint, for
//! [`crate::TestServer`].

use std::io::{Read as _, Write as _};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context as _, bail};

/// A self-signed certificate for `localhost` and `127.0.0.1`, generated at test time (rcgen),
/// with its files in a temporary directory that lives as long as this value.
#[derive(Debug)]
pub struct TestTls {
    dir: tempfile::TempDir,
    cert_pem: String,
}

impl TestTls {
    /// Generates a fresh key pair and certificate.
    pub fn generate() -> anyhow::Result<Self> {
        let names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
        let certified =
            rcgen::generate_simple_self_signed(names).context("cannot generate a certificate")?;
        let dir = tempfile::Builder::new()
            .prefix("hrl-e2e-tls-")
            .tempdir()
            .context("cannot create a temp dir for the certificate")?;
        let cert_pem = certified.cert.pem();
        std::fs::write(dir.path().join("cert.pem"), &cert_pem)?;
        std::fs::write(
            dir.path().join("key.pem"),
            certified.signing_key.serialize_pem(),
        )?;
        Ok(Self { dir, cert_pem })
    }

    /// The certificate (PEM); self-signed, so it is also the CA clients trust.
    pub fn cert_pem(&self) -> &str {
        &self.cert_pem
    }

    /// Path of the certificate, for `tls.cert_file` and `--ca-file` / `grpcurl -cacert`.
    pub fn cert_file(&self) -> PathBuf {
        self.dir.path().join("cert.pem")
    }

    /// Path of the private key, for `tls.key_file`.
    pub fn key_file(&self) -> PathBuf {
        self.dir.path().join("key.pem")
    }

    /// The directory holding both files.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

/// What the server logs once its metrics endpoint is bound.
pub const METRICS_MARKER: &str = "hrl-server metrics listening on ";

/// The port after `marker` in `line` (`...marker HOST:PORT...`, possibly decorated).
pub fn parse_port_after(line: &str, marker: &str) -> Option<u16> {
    let rest = &line[line.find(marker)? + marker.len()..];
    let addr: String = rest
        .chars()
        .take_while(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | ':' | '[' | ']' | '-'))
        .collect();
    let (_, port) = addr.rsplit_once(':')?;
    port.parse().ok()
}

/// `GET path` over plain HTTP/1.1 on `127.0.0.1:port`; returns (status code, body).
pub fn http_get(port: u16, path: &str) -> anyhow::Result<(u16, String)> {
    let mut stream = TcpStream::connect(("127.0.0.1", port))
        .with_context(|| format!("cannot connect to the metrics endpoint on port {port}"))?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
    )?;
    let mut raw = String::new();
    stream
        .read_to_string(&mut raw)
        .context("reading the metrics response")?;
    let Some((head, body)) = raw.split_once("\r\n\r\n") else {
        bail!("not an HTTP response: {raw:?}");
    };
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no status code in {head:?}"))?;
    // hyper sends small bodies with a content-length; chunked bodies would need decoding.
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        bail!("chunked metrics response; the scraper here expects content-length");
    }
    Ok((status, body.to_owned()))
}

/// The value of the first sample in Prometheus text `text` whose name and labels equal
/// `series` (e.g. `hrl_env_steps_total{source="rpc"}`); the order of the labels does not
/// matter, as in Prometheus.
pub fn sample(text: &str, series: &str) -> Option<f64> {
    let wanted = series_key(series)?;
    text.lines().filter(|l| !l.starts_with('#')).find_map(|l| {
        let (name, value) = l.rsplit_once(' ')?;
        (series_key(name)? == wanted).then(|| value.parse().ok())?
    })
}

/// `name{a="x",b="y"}` as the name and its `a="x"` pairs, sorted.
fn series_key(series: &str) -> Option<(String, Vec<String>)> {
    let Some((name, labels)) = series.split_once('{') else {
        return Some((series.to_owned(), Vec::new()));
    };
    let labels = labels.strip_suffix('}')?;
    let mut pairs = Vec::new();
    let (mut pair, mut quoted, mut escaped) = (String::new(), false, false);
    for c in labels.chars() {
        match c {
            ',' if !quoted => pairs.push(std::mem::take(&mut pair)),
            _ => {
                pair.push(c);
                if escaped {
                    escaped = false;
                } else if c == '\\' {
                    escaped = true;
                } else if c == '"' {
                    quoted = !quoted;
                }
            }
        }
    }
    if !pair.is_empty() {
        pairs.push(pair);
    }
    pairs.sort();
    Some((name.to_owned(), pairs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_and_ports() {
        let text = "# HELP x y\nhrl_a{s=\"1\"} 3\nhrl_b 2.5\n";
        assert_eq!(sample(text, "hrl_a{s=\"1\"}"), Some(3.0));
        assert_eq!(sample(text, "hrl_b"), Some(2.5));
        assert_eq!(sample(text, "hrl_c"), None);
        let two = "m{code=\"OK\",method=\"a,b\"} 7\n";
        assert_eq!(sample(two, "m{method=\"a,b\",code=\"OK\"}"), Some(7.0));
        assert_eq!(sample(two, "m{method=\"a\",code=\"OK\"}"), None);
        assert_eq!(
            parse_port_after(
                "INFO x: hrl-server metrics listening on 127.0.0.1:9464",
                METRICS_MARKER
            ),
            Some(9464)
        );
    }

    #[test]
    fn certificate_files_exist() -> anyhow::Result<()> {
        let tls = TestTls::generate()?;
        assert!(tls.cert_file().is_file() && tls.key_file().is_file());
        assert!(tls.cert_pem().contains("BEGIN CERTIFICATE"));
        Ok(())
    }
}
