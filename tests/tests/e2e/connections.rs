//! Resource discipline at the edge: `server.max_connections` and `max_connections_per_peer`
//! make room for a new connection by closing the idlest, `server.idle_timeout_secs` closes
//! connections without calls however faithfully they answer pings, streams per connection are
//! capped, and EnvironmentService requests are capped at what they can legitimately need.

use std::io::{Read as _, Write as _};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use hrl_client::Client;
use hrl_tests::TestServer;

/// Whether a read failed only because its timeout passed.
fn read_timed_out(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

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
            Err(e) if read_timed_out(&e) => return Ok(None),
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
    let len = usize::from(header[0]) << 16 | usize::from(header[1]) << 8 | usize::from(header[2]);
    s.read_exact(&mut vec![0_u8; len])?;
    s.set_read_timeout(None)?;
    Ok(())
}

/// One HTTP/2 frame header: `len` bytes of payload, `kind`, `flags`, `stream`.
fn frame_header(len: usize, kind: u8, flags: u8, stream: u32) -> Vec<u8> {
    let len = u32::try_from(len).unwrap_or(u32::MAX).to_be_bytes();
    let mut h = vec![len[1], len[2], len[3], kind, flags];
    h.extend_from_slice(&stream.to_be_bytes());
    h
}

/// A HEADERS frame (END_HEADERS, no END_STREAM: the call stays open) that starts a gRPC call
/// of `path` on `stream`, its fields HPACK literals without indexing.
fn open_call(path: &str, stream: u32) -> Vec<u8> {
    let mut block = Vec::new();
    for (name, value) in [
        (":method", "POST"),
        (":scheme", "http"),
        (":path", path),
        (":authority", "localhost"),
        ("content-type", "application/grpc"),
        ("te", "trailers"),
    ] {
        block.push(0);
        for text in [name, value] {
            block.push(u8::try_from(text.len()).unwrap_or(127));
            block.extend_from_slice(text.as_bytes());
        }
    }
    let mut frame = frame_header(block.len(), 1, 0x4, stream);
    frame.extend(block);
    frame
}

const STEP_STREAM: &str = "/hrl.v1.EnvironmentService/StepStream";
const REFLECTION: &str = "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo";

/// Reads frames, acking the server's keep-alive pings as a live client does, until the
/// server closes the connection (returns how long that took) or `within` passes (None).
fn pinged_until_closed(s: &mut TcpStream, within: Duration) -> anyhow::Result<Option<Duration>> {
    let start = Instant::now();
    let mut pings = 0;
    loop {
        let left = within.saturating_sub(start.elapsed());
        if left.is_zero() {
            return Ok(None);
        }
        s.set_read_timeout(Some(left))?;
        let mut header = [0_u8; 9];
        match s.read_exact(&mut header) {
            Ok(()) => {}
            Err(e) if read_timed_out(&e) => return Ok(None),
            Err(_) => {
                anyhow::ensure!(pings > 0, "closed before the server sent a single ping");
                return Ok(Some(start.elapsed()));
            }
        }
        let len =
            usize::from(header[0]) << 16 | usize::from(header[1]) << 8 | usize::from(header[2]);
        let mut payload = vec![0_u8; len];
        if s.read_exact(&mut payload).is_err() {
            return Ok(Some(start.elapsed()));
        }
        // A PING without ACK: answer it.
        if header[3] == 6 && header[4] & 1 == 0 {
            pings += 1;
            let mut ack = frame_header(8, 6, 1, 0);
            ack.extend_from_slice(&payload);
            if s.write_all(&ack).is_err() {
                return Ok(Some(start.elapsed()));
            }
        }
    }
}

/// `server.idle_timeout_secs` counts calls, not bytes: a connection that answers every
/// keep-alive ping but makes no call is closed after the timeout (before, the pings kept it
/// open for ever, and 512 such clients locked every new one out); one with a call in flight
/// stays open; and a client that paused past the timeout reconnects for its next call.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_timeout_counts_calls_not_pings() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .config(serde_json::json!({ "server": { "idle_timeout_secs": 1 } }))
        .start()?;
    let addr = server.addr();
    let client = Client::connect(&server.url()).await?;
    client.list_environments().await?;
    tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
        let mut idle = TcpStream::connect(&addr)?;
        served(&mut idle)?;
        let mut busy = TcpStream::connect(&addr)?;
        served(&mut busy)?;
        busy.write_all(&open_call(STEP_STREAM, 1))?;
        let closed = pinged_until_closed(&mut idle, Duration::from_secs(4))?;
        anyhow::ensure!(
            closed.is_some(),
            "a connection that only answered pings was open 4 s after a 1 s idle timeout"
        );
        let closed = pinged_until_closed(&mut busy, Duration::from_secs(3))?;
        anyhow::ensure!(
            closed.is_none(),
            "a connection with a call in flight was closed after {closed:?}"
        );
        Ok(())
    })
    .await??;
    client.list_environments().await?;
    server.assert_serving()
}

/// At `server.max_connections`, a new connection takes the place of the one idle longest;
/// only when every connection has a call in flight is it refused. The same holds per IP
/// address at `server.max_connections_per_peer`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connection_limits_evict_the_idlest() -> anyhow::Result<()> {
    for (limits, key) in [
        (
            serde_json::json!({ "max_connections": 3 }),
            "max_connections",
        ),
        (
            serde_json::json!({ "max_connections_per_peer": 3 }),
            "max_connections_per_peer",
        ),
    ] {
        let server = TestServer::builder()
            .config(serde_json::json!({ "server": limits }))
            .start()?;
        let addr = server.addr();
        tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
            let mut open: Vec<TcpStream> = (0..3)
                .map(|_| TcpStream::connect(&addr))
                .collect::<Result<_, _>>()?;
            for s in &mut open {
                served(s)?;
            }
            // One more: the first (idle longest) makes room, the others stay.
            let mut fourth = TcpStream::connect(&addr)?;
            served(&mut fourth)?;
            anyhow::ensure!(
                closed_within(&mut open[0], Duration::from_secs(3))?.is_some(),
                "{key}: the idlest connection was not closed for a new one"
            );
            for s in &mut open[1..] {
                anyhow::ensure!(
                    closed_within(s, Duration::from_millis(300))?.is_none(),
                    "{key}: a newer idle connection was closed too"
                );
            }
            // Every connection busy: a new one is closed at once.
            open[0] = fourth;
            for s in &mut open {
                s.write_all(&open_call(STEP_STREAM, 1))?;
            }
            std::thread::sleep(Duration::from_millis(300));
            let mut extra = TcpStream::connect(&addr)?;
            anyhow::ensure!(
                closed_within(&mut extra, Duration::from_secs(3))?.is_some(),
                "{key}: a connection above the limit stayed open while every other was busy"
            );
            Ok(())
        })
        .await??;
        // The busy connections are gone with the closure; the server sees them close.
        hrl_tests::wait_until(Duration::from_secs(10), "the server to serve again", || {
            Ok(server.assert_serving().is_ok())
        })?;
    }
    Ok(())
}

/// 100,000 header-only streams on one connection (to reflection, which needs no token) used
/// to take the server from 38 MB to 2.4 GB, kept after the connection closed. With
/// `server.max_streams_per_connection` the server refuses the streams above it: its memory
/// stays within 100 MB of the baseline and comes back after the flood.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_flood_on_one_connection_is_bounded() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let pid = server
        .pid()
        .ok_or_else(|| anyhow::anyhow!("no server pid"))?;
    let addr = server.addr();
    let baseline = rss_kib(pid)?;
    let (peak, after) = tokio::task::spawn_blocking(move || -> anyhow::Result<(u64, u64)> {
        let mut s = TcpStream::connect(&addr)?;
        served(&mut s)?;
        // Drain what the server answers (SETTINGS, RST_STREAM, GOAWAY) so it never blocks.
        let mut reader = s.try_clone()?;
        let drain = std::thread::spawn(move || {
            let mut buf = vec![0_u8; 1 << 16];
            while matches!(reader.read(&mut buf), Ok(n) if n > 0) {}
        });
        let mut peak = 0;
        let mut batch = Vec::new();
        for i in 0..100_000_u32 {
            batch.extend(open_call(REFLECTION, 2 * i + 1));
            if i % 5_000 == 4_999 {
                if s.write_all(&batch).is_err() {
                    break; // the server ended the connection: that bounds it too
                }
                batch.clear();
                peak = peak.max(rss_kib(pid)?);
            }
        }
        std::thread::sleep(Duration::from_millis(500));
        peak = peak.max(rss_kib(pid)?);
        s.shutdown(std::net::Shutdown::Both)?;
        let _ = drain.join();
        std::thread::sleep(Duration::from_secs(1));
        Ok((peak, rss_kib(pid)?))
    })
    .await??;
    eprintln!("stream flood: RSS baseline {baseline} KiB, peak {peak} KiB, after {after} KiB");
    assert!(
        peak < baseline + 100 * 1024,
        "100k streams on one connection took RSS from {baseline} KiB to {peak} KiB"
    );
    assert!(
        after < baseline + 20 * 1024,
        "RSS did not come back after the flood: {baseline} KiB before, {after} KiB after"
    );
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

/// 512 idle clients (the default `server.max_connections`, 128 from each of four loopback
/// addresses: every peer at `max_connections_per_peer` too) cannot lock out a new one: it is
/// served, and a real gRPC call on it answers, because the idlest connection makes room.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_clients_at_every_limit_cannot_lock_out_a_new_one() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let addr: std::net::SocketAddr = server.addr().parse()?;
    let mut idle = Vec::with_capacity(512);
    for peer in 2..6u8 {
        for _ in 0..128 {
            let socket = tokio::net::TcpSocket::new_v4()?;
            socket.bind(std::net::SocketAddr::from(([127, 0, 0, peer], 0)))?;
            let stream = socket.connect(addr).await?.into_std()?;
            stream.set_nonblocking(false)?;
            idle.push(stream);
        }
    }
    let idle = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<TcpStream>> {
        for s in &mut idle {
            served(s)?;
        }
        Ok(idle)
    })
    .await??;
    let started = Instant::now();
    let client = Client::connect(&server.url()).await?;
    let envs = client.list_environments().await?;
    let took = started.elapsed();
    assert!(envs.is_empty());
    assert!(
        took < Duration::from_secs(5),
        "the new client waited {took:?}"
    );
    drop(idle);
    server.assert_serving()
}
