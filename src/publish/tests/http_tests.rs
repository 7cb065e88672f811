//! The HTTP server: endpoints, head timeouts, per-peer caps, refusals and half-closed
//! clients, on loopback TCP and on in-memory connections.

use super::*;

/// Sends a raw request, returns (status, head, body).
async fn http(addr: SocketAddr, raw: &[u8]) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(raw).await.unwrap();
    let mut out = Vec::new();
    s.read_to_end(&mut out).await.unwrap();
    let text = String::from_utf8(out).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let status = head[9..12].parse().unwrap();
    (status, head.to_string(), body.to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_endpoints() {
    bounded(async {
        let (p, metrics, health) = start_with(local_config()).await;
        let addr = p.local_addrs().http.unwrap();
        for _ in 0..3 {
            metrics.inc_frames_in();
        }
        metrics.inc_input_errors(crate::service::metrics::InputSource::Position);
        let (st, head, body) = http(addr, b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n").await;
        assert_eq!(st, 200);
        assert!(
            head.contains("Content-Type: text/plain; version=0.0.4"),
            "{head}"
        );
        assert!(head.contains("Connection: close"), "{head}");
        assert!(head.contains(&format!("Content-Length: {}", body.len())));
        assert!(body.contains("\nskycompass_frames_in_total 3\n"));
        assert!(body.contains("skycompass_input_errors_total{source=\"position\"} 1\n"));

        let (st, _, body) = http(addr, b"GET /health HTTP/1.1\r\n\r\n").await;
        assert_eq!(st, 503);
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["status"], "down");

        // Frames but no valid heading: degraded, and a probe must fail.
        p.publish(report(0, None));
        let (st, _, body) = http(addr, b"GET /health HTTP/1.1\r\n\r\n").await;
        assert_eq!(st, 503, "{body}");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["status"], "degraded");

        health.set_source_state(SourceState::Streaming);
        p.publish(report(1, Some(42.0)));
        let (st, head, body) = http(addr, b"GET /health?x=1 HTTP/1.0\r\n\r\n").await;
        assert_eq!(st, 200);
        assert!(head.contains("application/json"));
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["status"], "ok");
        assert_eq!(v["source_state"], "streaming");
        assert_eq!(v["last_valid_heading_deg"], 42.0);

        // The source lost: 503 at once, though the heading is still fresh.
        health.set_source_state(SourceState::Lost);
        let (st, _, body) = http(addr, b"GET /health HTTP/1.1\r\n\r\n").await;
        assert_eq!(st, 503, "{body}");
        assert!(body.contains("\"source_state\":\"lost\""), "{body}");

        let (st, _, _) = http(addr, b"GET /nope HTTP/1.1\r\n\r\n").await;
        assert_eq!(st, 404);
        let (st, head, body) = http(addr, b"HEAD /metrics HTTP/1.1\r\n\r\n").await;
        assert_eq!((st, body.as_str()), (200, ""));
        assert!(!head.contains("Content-Length: 0"), "{head}");
        let (st, head, _) =
            http(addr, b"POST /metrics HTTP/1.1\r\nContent-Length: 0\r\n\r\n").await;
        assert_eq!(st, 405);
        assert!(head.contains("Allow: GET, HEAD"), "{head}");
        for bad in [
            &b"garbage\r\n\r\n"[..],
            b"GET /metrics HTTP/1.1\r\nno colon here\r\n\r\n",
            b"GET /\xff\xfe HTTP/1.1\r\n\r\n",
            b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03\r\n\r\n",
        ] {
            let mut s = TcpStream::connect(addr).await.unwrap();
            s.write_all(bad).await.unwrap();
            s.shutdown().await.unwrap();
            let mut out = Vec::new();
            let _ = s.read_to_end(&mut out).await;
            assert!(
                out.starts_with(b"HTTP/1.1 400 "),
                "{:?} -> {:?}",
                String::from_utf8_lossy(bad),
                String::from_utf8_lossy(&out)
            );
        }
        p.shutdown().await;
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_never_ending_header_is_cut_off() {
    bounded(async {
        let (p, _, _) = start_with(local_config()).await;
        let addr = p.local_addrs().http.unwrap();
        let s = TcpStream::connect(addr).await.unwrap();
        let (mut rd, mut wr) = s.into_split();
        let writer = tokio::spawn(async move {
            wr.write_all(b"GET /metrics HTTP/1.1\r\nX-Endless: ")
                .await?;
            let chunk = [b'a'; 1024];
            // Keeps sending until the server cuts the connection (bounded by the test limit).
            loop {
                wr.write_all(&chunk).await?;
            }
            #[allow(unreachable_code)]
            Ok::<(), std::io::Error>(())
        });
        let mut out = Vec::new();
        let _ = rd.read_to_end(&mut out).await;
        if !out.is_empty() {
            assert!(
                out.starts_with(b"HTTP/1.1 431 "),
                "{:?}",
                String::from_utf8_lossy(&out)
            );
        }
        let w = tokio::time::timeout(Duration::from_secs(5), writer)
            .await
            .expect("writer was never cut off")
            .unwrap();
        assert!(w.is_err());
        p.shutdown().await;
    })
    .await;
}

/// A server with `limits` on 127.0.0.1; returns its address and its stop switch.
async fn http_server(limits: http::Limits) -> (SocketAddr, watch::Sender<bool>, Arc<Metrics>) {
    let (addr, stop, metrics, _) = http_server_logged(limits, REFUSAL_LOG_EVERY).await;
    (addr, stop, metrics)
}

/// [`http_server`] with refusal warnings every `refusal_log_every`, and what it logs.
async fn http_server_logged(
    limits: http::Limits,
    refusal_log_every: Duration,
) -> (SocketAddr, watch::Sender<bool>, Arc<Metrics>, Logs) {
    use tracing::instrument::WithSubscriber;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (shared, stop, metrics) = test_shared(4, refusal_log_every);
    let logs = Logs::default();
    tokio::spawn(
        http::serve_with(listener, shared, Duration::from_secs(2), limits)
            .with_subscriber(logs.dispatch()),
    );
    (addr, stop, metrics, logs)
}

/// The HTTP listener refuses connections beyond the per-address limit: all are counted in
/// `skycompass_http_refused_total`, the warning comes once per window with the number held
/// back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_refusals_are_all_counted_and_warned_about_once_per_window() {
    bounded(async {
        let window = Duration::from_millis(500);
        let limits = http::Limits {
            head_timeout: LIMIT,
            connection_timeout: LIMIT,
            max_connections: 32,
            max_per_peer: 1,
        };
        let (addr, stop, metrics, logs) = http_server_logged(limits, window).await;
        // It holds the one slot of its address, sending nothing.
        let _held = connect_from([127, 0, 0, 3], addr).await;
        let m = metrics.clone();
        let warnings = check_refusal_warnings(
            addr,
            [127, 0, 0, 3],
            window,
            &logs,
            "refusing HTTP connection",
            move || m.http_refused(),
        )
        .await;
        assert_eq!(
            warnings[0]["reason"],
            "too many connections from this address"
        );
        assert!(
            warnings[0]["peer"]
                .as_str()
                .unwrap()
                .starts_with("127.0.0.3:"),
            "{}",
            warnings[0]
        );
        assert_metric_line(&metrics, "skycompass_http_refused_total 17");
        stop.send(true).unwrap();
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_slow_request_is_cut_off_at_the_head_timeout() {
    bounded(async {
        let limits = http::Limits {
            head_timeout: Duration::from_millis(300),
            ..Default::default()
        };
        let (addr, stop, _) = http_server(limits).await;
        let t0 = std::time::Instant::now();
        let mut s = TcpStream::connect(addr).await.unwrap();
        s.write_all(b"GET /metr").await.unwrap();
        let mut out = Vec::new();
        let _ = s.read_to_end(&mut out).await;
        let took = t0.elapsed();
        assert!(
            took >= Duration::from_millis(250) && took < Duration::from_secs(2),
            "closed after {took:?}"
        );
        assert!(
            out.is_empty() || out.starts_with(b"HTTP/1.1 408 "),
            "{:?}",
            String::from_utf8_lossy(&out)
        );
        stop.send(true).unwrap();
    })
    .await;
}

/// Slowloris: 40 connections from one address sending a byte a second. With the default
/// limits (8 per address, 32 in all, a 2 s head timeout), every probe from another address
/// gets its metrics, and the extra connections are refused and counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slowloris_from_one_peer_does_not_starve_the_probe() {
    bounded(async {
        let (addr, stop, metrics) = http_server(http::Limits::default()).await;
        let mut attackers = Vec::new();
        for _ in 0..40 {
            let s = connect_from([127, 0, 0, 2], addr).await;
            attackers.push(tokio::spawn(async move {
                let mut s = s;
                for b in b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n" {
                    if s.write_all(&[*b]).await.is_err() {
                        return;
                    }
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            }));
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        let (mut ok, mut probes) = (0, 0);
        let t0 = std::time::Instant::now();
        while t0.elapsed() < Duration::from_secs(4) {
            probes += 1;
            let probe = async {
                let mut s = connect_from([127, 0, 0, 1], addr).await;
                s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
                    .await
                    .ok()?;
                let mut out = Vec::new();
                s.read_to_end(&mut out).await.ok()?;
                Some(out.starts_with(b"HTTP/1.1 200 "))
            };
            if let Ok(Some(true)) = tokio::time::timeout(Duration::from_secs(1), probe).await {
                ok += 1;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        println!("{ok} of {probes} probes answered during the slowloris");
        assert_eq!(ok, probes);
        assert!(
            metrics.http_refused() >= 32,
            "{} refused",
            metrics.http_refused()
        );
        for a in attackers {
            a.abort();
        }
        stop.send(true).unwrap();
    })
    .await;
}

/// The in-memory server the fuzz target drives is the real one: a peer over its cap is
/// refused, a slow head is cut off, other peers are answered, and slots come back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memory_server_caps_peers_cuts_slow_heads_and_answers() {
    bounded(async {
        let limits = http::Limits {
            head_timeout: Duration::from_millis(300),
            max_per_peer: 2,
            ..Default::default()
        };
        let metrics = Arc::new(Metrics::new());
        let server = http::MemoryServer::start(metrics.clone(), Arc::new(Health::new()), limits);
        let (a, b) = ([127, 0, 0, 1].into(), [127, 0, 0, 2].into());
        let get = |path: &str| format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n");
        async fn answer(mut s: tokio::io::DuplexStream) -> String {
            let mut out = Vec::new();
            let _ = s.read_to_end(&mut out).await;
            String::from_utf8_lossy(&out).into_owned()
        }
        let mut slow = Vec::new();
        for _ in 0..2 {
            let mut s = server.connect(a).await;
            s.write_all(b"GET /metr").await.unwrap();
            slow.push(s);
        }
        // The third from the same peer is refused at once.
        let third = server.connect(a).await;
        assert_eq!(answer(third).await, "");
        until("the refusal counted", || metrics.http_refused() == 1).await;
        // Another peer is answered meanwhile.
        let mut s = server.connect(b).await;
        s.write_all(get("/metrics").as_bytes()).await.unwrap();
        let text = answer(s).await;
        assert!(text.starts_with("HTTP/1.1 200 OK\r\n"), "{text}");
        assert!(text.contains("\r\nConnection: close\r\n"), "{text}");
        assert!(text.contains("skycompass_http_refused_total 1"), "{text}");
        // The slow heads are cut off; then the peer is served again, twice.
        for s in slow {
            let text = answer(s).await;
            assert!(
                text.is_empty() || text.starts_with("HTTP/1.1 408 "),
                "{text}"
            );
        }
        for path in ["/health", "/nope"] {
            let mut s = server.connect(a).await;
            s.write_all(get(path).as_bytes()).await.unwrap();
            let text = answer(s).await;
            let want = if path == "/health" { "503" } else { "404" };
            assert!(
                text.starts_with(&format!("HTTP/1.1 {want} ")),
                "{path}: {text}"
            );
        }
        server.shutdown().await;
    })
    .await;
}

/// A client that shuts its sending side once the request is out (`nc -N`, scripts probing
/// `/health`) still gets its answer, on a socket as on an in-memory connection.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_answers_a_client_that_half_closes() {
    async fn ask<S: AsyncReadExt + AsyncWriteExt + Unpin>(mut s: S, path: &str) -> String {
        let request = format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n");
        s.write_all(request.as_bytes()).await.unwrap();
        s.shutdown().await.unwrap();
        let mut out = Vec::new();
        s.read_to_end(&mut out).await.unwrap();
        String::from_utf8_lossy(&out).into_owned()
    }
    bounded(async {
        let (addr, stop, _) = http_server(http::Limits::default()).await;
        let text = ask(TcpStream::connect(addr).await.unwrap(), "/health").await;
        assert!(text.starts_with("HTTP/1.1 503 "), "{text:?}");
        stop.send(true).unwrap();

        let server = http::MemoryServer::start(
            Arc::new(Metrics::new()),
            Arc::new(Health::new()),
            http::Limits::default(),
        );
        let text = ask(server.connect([127, 0, 0, 1].into()).await, "/metrics").await;
        assert!(text.starts_with("HTTP/1.1 200 "), "{text:?}");
        server.shutdown().await;
    })
    .await;
}
