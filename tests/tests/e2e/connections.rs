//! The accept loop: `server.max_connections` closes one connection too many at once,
//! `server.idle_timeout_secs` closes connections that send nothing, and a live client (which
//! answers the server's keep-alive pings) keeps its connection through a long pause.

use std::io::Read as _;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use hrl_client::Client;
use hrl_tests::TestServer;

/// Reads until EOF or an error; returns how long that took (None: still open at `within`).
fn closed_within(stream: &mut TcpStream, within: Duration) -> anyhow::Result<Option<Duration>> {
    let start = Instant::now();
    stream.set_read_timeout(Some(within))?;
    let mut buf = [0u8; 256];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return Ok(Some(start.elapsed())),
            // The server's HTTP/2 preface or a ping: the connection is still open.
            Ok(_) if start.elapsed() < within => {}
            Ok(_) => return Ok(None),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(None);
            }
            Err(_) => return Ok(Some(start.elapsed())),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connection_limit_and_idle_timeout() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .config(serde_json::json!({ "server": { "max_connections": 3, "idle_timeout_secs": 1 } }))
        .start()?;
    let addr = server.addr();
    // A live client: its runtime answers the keep-alive pings, so a pause longer than the
    // idle timeout does not cost it its connection.
    let client = Client::connect(&server.url()).await?;
    client.list_environments().await?;
    let result = tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
        // Two idle raw connections fill the limit beside the client's.
        let mut idle: Vec<TcpStream> = (0..2)
            .map(|_| TcpStream::connect(&addr))
            .collect::<Result<_, _>>()?;
        std::thread::sleep(Duration::from_millis(200));
        let mut extra = TcpStream::connect(&addr)?;
        let closed = closed_within(&mut extra, Duration::from_millis(800))?;
        anyhow::ensure!(closed.is_some(), "a connection above the limit stayed open");
        for (i, s) in idle.iter_mut().enumerate() {
            let closed = closed_within(s, Duration::from_secs(3))?;
            anyhow::ensure!(
                closed.is_some(),
                "idle connection {i} was still open 3 s after a 1 s idle timeout"
            );
        }
        Ok(())
    })
    .await?;
    result?;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    client.list_environments().await?;
    server.assert_serving()
}
