//! Resource discipline at the edge: `server.max_connections` closes one connection too many
//! at once, `server.idle_timeout_secs` closes connections that send nothing while a live client
//! (which answers the server's keep-alive pings) keeps its connection through a long pause, and
//! EnvironmentService requests are capped at what they can legitimately need.

use std::io::{Read as _, Write as _};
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

/// Waits until the server serves `s`: sends the HTTP/2 client preface and reads the server's
/// SETTINGS frame, which only a connection the accept loop took gets.
fn served(s: &mut TcpStream) -> anyhow::Result<()> {
    // The preface, then an empty SETTINGS frame (length 0, type 4, no flags, stream 0).
    s.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0")?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut header = [0_u8; 9];
    s.read_exact(&mut header)?;
    anyhow::ensure!(
        header[3] == 4,
        "the server's first frame is of type {}, not SETTINGS",
        header[3]
    );
    s.set_read_timeout(None)?;
    Ok(())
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
        for s in &mut idle {
            served(s)?;
        }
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

/// Resident memory of a process in KiB (Linux `/proc`).
fn rss_kib(pid: u32) -> anyhow::Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no VmRSS in /proc/{pid}/status"))
}

/// A 16 MiB CreateEnvironment of empty wall boxes used to cost 700 MB of memory before
/// `limits.max_walls` refused it. EnvironmentService requests are capped at what a
/// StepEnvironment can need, so such a request is refused before it is decoded.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn environment_requests_are_capped_before_they_are_decoded() -> anyhow::Result<()> {
    use hrl_client::proto;
    let server = TestServer::start()?;
    let pid = server
        .pid()
        .ok_or_else(|| anyhow::anyhow!("no server pid"))?;
    let mut stub =
        proto::environment_service_client::EnvironmentServiceClient::connect(server.url())
            .await?
            .max_encoding_message_size(64 << 20);
    let before = rss_kib(pid)?;
    for _ in 0..5 {
        let request = proto::CreateEnvironmentRequest {
            arena: Some(proto::ArenaSpec {
                kind: Some(proto::arena_spec::Kind::Walls(proto::WallList {
                    // Two bytes each: just under server.max_message_bytes (16 MiB).
                    walls: vec![proto::WallBox::default(); (8 << 20) - 64],
                    ..proto::WallList::default()
                })),
            }),
            gear: 150,
            seed: 0,
            contact_forces: false,
            ..Default::default()
        };
        let status = stub
            .create_environment(request)
            .await
            .err()
            .ok_or_else(|| anyhow::anyhow!("a 16 MiB request was accepted"))?;
        assert_eq!(status.code(), tonic::Code::ResourceExhausted, "{status:?}");
        assert!(
            status.message().contains("limits.max_actions_per_step"),
            "{status:?}"
        );
    }
    let after = rss_kib(pid)?;
    assert!(
        after < before + 100 * 1024,
        "RSS grew from {before} KiB to {after} KiB over five refused requests"
    );
    server.assert_serving()
}

/// CPU time a process has used, in clock ticks (utime + stime of `/proc/PID/stat`).
fn cpu_ticks(pid: u32) -> anyhow::Result<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, r)| r)
        .ok_or_else(|| anyhow::anyhow!("bad /proc/{pid}/stat"))?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat, 12 and 13 after the name.
    let tick = |i: usize| -> anyhow::Result<u64> {
        Ok(fields
            .get(i)
            .ok_or_else(|| anyhow::anyhow!("short /proc/{pid}/stat"))?
            .parse()?)
    };
    Ok(tick(11)? + tick(12)?)
}

/// Sets the soft limit of open files of `pid` (util-linux's prlimit).
fn set_nofile(pid: u32, soft: u64) -> anyhow::Result<()> {
    let status = std::process::Command::new("prlimit")
        .arg(format!("--pid={pid}"))
        .arg(format!("--nofile={soft}:"))
        .status()?;
    anyhow::ensure!(status.success(), "prlimit failed: {status}");
    Ok(())
}

/// With its file descriptors used up, the server's accepts fail (EMFILE): it waits between
/// them instead of spinning a core, and serves again once descriptors are free.
#[test]
fn failed_accepts_back_off_instead_of_spinning() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let pid = server
        .pid()
        .ok_or_else(|| anyhow::anyhow!("no server pid"))?;
    let limits = std::fs::read_to_string(format!("/proc/{pid}/limits"))?;
    let soft: u64 = limits
        .lines()
        .find_map(|l| l.strip_prefix("Max open files"))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no open-files limit in {limits}"))?;
    let open = std::fs::read_dir(format!("/proc/{pid}/fd"))?.count() as u64;
    set_nofile(pid, open + 4)?;
    let addr = server.addr();
    // The kernel completes these handshakes; the server can take only a few of them.
    let streams: Vec<TcpStream> = (0..32)
        .map(|_| TcpStream::connect(&addr))
        .collect::<Result<_, _>>()?;
    // Measure from the first failed accept on (the log is the only place that says so).
    let deadline = Instant::now() + Duration::from_secs(10);
    while !server
        .log()
        .contains("accept failed; waiting before the next")
    {
        anyhow::ensure!(
            Instant::now() < deadline,
            "the accepts never failed, so nothing would be tested; log:\n{}",
            server.log()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let before = cpu_ticks(pid)?;
    std::thread::sleep(Duration::from_secs(2));
    let spent = cpu_ticks(pid)? - before;
    // A spinning accept loop burns the whole 2 s (about 200 ticks at 100 Hz).
    assert!(
        spent < 40,
        "the server used {spent} ticks of CPU in 2 s while out of file descriptors; log:\n{}",
        server.log()
    );
    drop(streams);
    set_nofile(pid, soft)?;
    server.assert_serving()
}
