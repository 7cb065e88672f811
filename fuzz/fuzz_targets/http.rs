//! The HTTP server (`/metrics`, `/health`) with the daemon's request handling: hyper's
//! parsing under the project's head limit, routing, per-peer caps and timeouts, on in-memory
//! connections in a current-thread runtime with paused time (timeouts pass at once).
//!
//! The input is one or more connections separated by `\xff\xfe`; a connection that starts
//! with a byte of 0x80 or more takes it as its control byte: bits 0–1 the peer (one of four
//! addresses), bit 2 set keeps the client's sending side open (the server must cut it off),
//! bits 3–6 a chunk size in which the bytes trickle in, 0.5 s apart. Other connections are
//! sent whole from the first peer and closed. Every answer must be a well-formed HTTP/1.x
//! response, a refusal or a cut-off must leave nothing behind, and afterwards every peer is
//! still served.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::metrics::Metrics;
use skycompass::publish::http::{Limits, MemoryServer};
use skycompass::publish::Health;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

const PEERS: [IpAddr; 4] = [
    IpAddr::V4(Ipv4Addr::LOCALHOST),
    IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2)),
    IpAddr::V6(Ipv6Addr::LOCALHOST),
    IpAddr::V4(Ipv4Addr::new(10, 0, 0, 1)),
];
/// Most connections of one input.
const MAX_CONNECTIONS: usize = 12;

struct Client {
    peer: IpAddr,
    keep_open: bool,
    chunk: usize,
    bytes: Vec<u8>,
}

fn clients(data: &[u8]) -> Vec<Client> {
    let mut out = Vec::new();
    let mut rest = data;
    while out.len() < MAX_CONNECTIONS {
        let (part, next) = match rest.windows(2).position(|w| w == b"\xff\xfe") {
            Some(i) => (&rest[..i], Some(&rest[i + 2..])),
            None => (rest, None),
        };
        let client = match part.first() {
            Some(&c) if c >= 0x80 => Client {
                peer: PEERS[usize::from(c & 3)],
                keep_open: c & 4 != 0,
                chunk: usize::from((c >> 3) & 0xf),
                bytes: part[1..].to_vec(),
            },
            _ => Client {
                peer: PEERS[0],
                keep_open: false,
                chunk: 0,
                bytes: part.to_vec(),
            },
        };
        out.push(client);
        match next {
            Some(n) => rest = n,
            None => break,
        }
    }
    out
}

/// Sends the client's bytes and reads everything the server writes until it closes.
async fn exchange(server: &MemoryServer, c: &Client) -> Vec<u8> {
    let stream = server.connect(c.peer).await;
    let (mut rd, mut wr) = tokio::io::split(stream);
    let send = async {
        let pieces: Vec<&[u8]> = if c.chunk == 0 {
            vec![&c.bytes[..]]
        } else {
            c.bytes.chunks(c.chunk).collect()
        };
        for (i, piece) in pieces.iter().enumerate() {
            if i > 0 {
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
            if wr.write_all(piece).await.is_err() {
                return;
            }
        }
        if c.keep_open {
            // Held open until the server closes the connection.
            std::future::pending::<()>().await;
        }
        let _ = wr.shutdown().await;
    };
    let receive = async {
        let mut got = Vec::new();
        let _ = rd.read_to_end(&mut got).await;
        got
    };
    tokio::select! {
        got = receive => got,
        _ = async { send.await; std::future::pending::<()>().await } => unreachable!(),
    }
}

/// Checks that `response` is empty or a well-formed HTTP/1.x response; returns its status.
fn status(response: &[u8]) -> Option<u16> {
    if response.is_empty() {
        return None;
    }
    let head_end = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no end of head: {:?}", String::from_utf8_lossy(response)));
    let head = std::str::from_utf8(&response[..head_end]).expect("ASCII head");
    let line = head.lines().next().unwrap_or("");
    // HTTP/1.0 requests are answered in HTTP/1.0, which closes by default.
    let (version, rest) = line.split_at(line.len().min(9));
    let code: u16 = rest
        .get(..3)
        .and_then(|c| c.parse().ok())
        .filter(|_| matches!(version, "HTTP/1.1 " | "HTTP/1.0 "))
        .unwrap_or_else(|| panic!("status line {line:?}"));
    // One request per connection.
    if version == "HTTP/1.1 " {
        assert!(head.contains("\r\nConnection: close"), "{head}");
    }
    if matches!(code, 200 | 404 | 405 | 503) {
        assert!(head.contains("\r\nCache-Control: no-store"), "{head}");
    }
    if code == 405 {
        assert!(head.contains("\r\nAllow: GET, HEAD"), "{head}");
    }
    Some(code)
}

fuzz_target!(|data: &[u8]| {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("runtime");
    rt.block_on(async {
        let limits = Limits {
            max_connections: 6,
            max_per_peer: 3,
            ..Limits::default()
        };
        let metrics = Arc::new(Metrics::new());
        let server = Arc::new(MemoryServer::start(
            metrics,
            Arc::new(Health::new()),
            limits,
        ));
        // Every client at once, connecting in order.
        let mut running = tokio::task::JoinSet::new();
        for c in clients(data) {
            let server = server.clone();
            running.spawn(async move { exchange(&server, &c).await });
        }
        while let Some(answer) = running.join_next().await {
            status(&answer.expect("client task"));
        }
        // Past the longest a connection may stay open: every slot must have been given back,
        // and each peer is served.
        tokio::time::sleep(limits.connection_timeout + Duration::from_secs(1)).await;
        for peer in PEERS {
            let probe = Client {
                peer,
                keep_open: false,
                chunk: 0,
                bytes: b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n".to_vec(),
            };
            let got = exchange(&server, &probe).await;
            assert_eq!(
                status(&got),
                Some(503),
                "{peer}: {:?}",
                String::from_utf8_lossy(&got)
            );
        }
        if let Ok(server) = Arc::try_unwrap(server) {
            server.shutdown().await;
        }
    });
});
