//! Publisher tests on real sockets, 127.0.0.1 with ephemeral ports, bounded in time.

use super::testutil::{local_config, report};
use super::*;
use crate::service::metrics::{Sink, SourceState};
use std::future::Future;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpStream, UdpSocket};

const LIMIT: Duration = Duration::from_secs(10);

/// Runs a test body with a hard time limit.
async fn bounded<F: Future<Output = ()>>(f: F) {
    tokio::time::timeout(LIMIT, f)
        .await
        .expect("test exceeded its time limit");
}

/// Waits until `cond` holds (at most 5 s).
async fn until(what: &str, cond: impl Fn() -> bool) {
    let t0 = tokio::time::Instant::now();
    while !cond() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "timed out waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

async fn start_with(cfg: PublishConfig) -> (Publisher, Arc<Metrics>, Arc<Health>) {
    let metrics = Arc::new(Metrics::new());
    let health = Arc::new(Health::new());
    let p = start(cfg, metrics.clone(), health.clone()).await.unwrap();
    (p, metrics, health)
}

/// `$body*hh\r\n` with an independently computed checksum.
fn sentence(body: &str) -> String {
    let c = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{c:02X}\r\n")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_sentences() {
    bounded(async {
        let rx = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let mut cfg = local_config();
        cfg.nmea_udp = vec![rx.local_addr().unwrap()];
        cfg.nmea_tcp = None;
        cfg.json_tcp = None;
        cfg.http = None;
        let (p, metrics, _) = start_with(cfg).await;
        let from_addr = p.local_addrs().nmea_udp_v4.unwrap();
        p.publish(report(0, Some(123.456)));
        p.publish(report(1, None));
        p.publish(report(2, Some(359.999)));
        let expected = [
            "$INTHS,123.46,A*15\r\n".to_string(),
            "$INHDT,123.46,T*17\r\n".to_string(),
            "$INTHS,,V*1E\r\n".to_string(),
            sentence("INTHS,0.00,A"),
            sentence("INHDT,0.00,T"),
        ];
        let mut buf = [0u8; 1500];
        for want in &expected {
            let (n, from) = rx.recv_from(&mut buf).await.unwrap();
            assert_eq!(from, from_addr);
            let got = std::str::from_utf8(&buf[..n]).unwrap();
            assert_eq!(got, want);
            assert_eq!(got, sentence(&got[1..got.len() - 5]));
            if let Ok(crate::formats::nmea::Sentence::Hdt { heading_deg }) =
                crate::formats::nmea::parse(got)
            {
                assert!(heading_deg == 123.46 || heading_deg == 0.0);
            }
        }
        // Nothing more: exactly one datagram per sentence.
        let more = tokio::time::timeout(Duration::from_millis(100), rx.recv_from(&mut buf)).await;
        assert!(more.is_err(), "unexpected extra datagram");
        assert_eq!(metrics.publish_errors(Sink::Udp), 0);
        p.shutdown().await;
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bind_errors_name_address_and_reason() {
    bounded(async {
        let taken = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = taken.local_addr().unwrap();
        let mut cfg = local_config();
        cfg.nmea_tcp = Some(addr);
        let e = start(cfg, Arc::new(Metrics::new()), Arc::new(Health::new()))
            .await
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("NMEA TCP listener {addr}: address in use")
        );
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nmea_tcp_clients() {
    bounded(async {
        let mut cfg = local_config();
        cfg.nmea = nmea_out::NmeaStyle {
            talker: "HC".parse().unwrap(),
            mode: crate::formats::nmea::ThsMode::Simulator,
        };
        let (p, metrics, _) = start_with(cfg).await;
        let addr = p.local_addrs().nmea_tcp.unwrap();
        let mut a = BufReader::new(TcpStream::connect(addr).await.unwrap());
        let mut b = BufReader::new(TcpStream::connect(addr).await.unwrap());
        until("2 clients", || metrics.tcp_clients() == 2).await;
        p.publish(report(0, Some(10.0)));
        p.publish(report(1, None));
        for c in [&mut a, &mut b] {
            let mut lines = Vec::new();
            for _ in 0..3 {
                let mut l = String::new();
                c.read_line(&mut l).await.unwrap();
                lines.push(l);
            }
            assert_eq!(
                lines,
                [
                    sentence("HCTHS,10.00,S"),
                    sentence("HCHDT,10.00,T"),
                    sentence("HCTHS,,V")
                ]
            );
        }
        // A client that goes away is noticed at the next writes.
        drop(b);
        for i in 2..200 {
            if metrics.tcp_clients() == 1 {
                break;
            }
            p.publish(report(i, Some(20.0)));
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert_eq!(metrics.tcp_clients(), 1);
        p.shutdown().await;
        // Shutdown closes the remaining client gracefully (EOF after what it was sent).
        let mut rest = Vec::new();
        tokio::time::timeout(Duration::from_secs(2), a.read_to_end(&mut rest))
            .await
            .unwrap()
            .unwrap();
        until("no clients", || metrics.tcp_clients() == 0).await;
    })
    .await;
}

async fn read_json(c: &mut BufReader<TcpStream>) -> serde_json::Value {
    let mut l = String::new();
    c.read_line(&mut l).await.unwrap();
    assert!(l.ends_with("}\r\n"), "{l:?}");
    serde_json::from_str(&l).unwrap()
}

/// Nothing arrives on `c` for a while.
async fn silent(c: &mut BufReader<TcpStream>) {
    let mut l = String::new();
    let r = tokio::time::timeout(Duration::from_millis(200), c.read_line(&mut l)).await;
    assert!(r.is_err(), "unexpected {l:?}");
}

async fn send(c: &mut BufReader<TcpStream>, text: &str) {
    c.get_mut().write_all(text.as_bytes()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_tcp_speaks_the_gpsd_protocol() {
    bounded(async {
        let (p, metrics, _) = start_with(local_config()).await;
        let addr = p.local_addrs().json_tcp.unwrap();
        let mut a = BufReader::new(TcpStream::connect(addr).await.unwrap());
        let mut b = BufReader::new(TcpStream::connect(addr).await.unwrap());
        for c in [&mut a, &mut b] {
            let v = read_json(c).await;
            assert_eq!(v["class"], "VERSION");
            assert_eq!(v["release"], env!("CARGO_PKG_VERSION"));
            assert_eq!(v["proto_major"], 3);
            assert_eq!(v["proto_minor"], 14);
        }
        until("2 clients", || metrics.tcp_clients() == 2).await;
        // Before ?WATCH nobody is sent reports.
        p.publish(report(4, Some(1.0)));
        silent(&mut a).await;
        // ?WATCH enables: DEVICES, then WATCH, then ATT. A command may end at ';' alone.
        send(&mut a, "?WATCH={\"enable\":true,\"json\":true};").await;
        let v = read_json(&mut a).await;
        assert_eq!(v["class"], "DEVICES");
        assert_eq!(v["devices"][0]["class"], "DEVICE");
        assert_eq!(v["devices"][0]["path"], "skycompass");
        let v = read_json(&mut a).await;
        assert_eq!(
            (v["class"].as_str(), v["enable"].as_bool()),
            (Some("WATCH"), Some(true))
        );
        assert_eq!(v["json"], true);
        p.publish(report(5, Some(271.25)));
        p.publish(report(6, None));
        let v = read_json(&mut a).await;
        assert_eq!(v["class"], "ATT");
        assert_eq!(v["device"], "skycompass");
        assert_eq!(v["heading"], 271.25);
        assert_eq!(v["status"], "valid");
        assert_eq!(v["frame"], 5);
        assert_eq!(v["time"], "2026-06-21T00:00:00.500Z");
        let v = read_json(&mut a).await;
        assert_eq!(v["status"], "invalid");
        assert!(v.get("heading").is_none());
        assert!(v["error"].is_string());
        // The other client did not watch: nothing but what it asks for.
        silent(&mut b).await;
        send(&mut b, "?POLL;\n").await;
        let v = read_json(&mut b).await;
        assert_eq!(v["class"], "POLL");
        assert_eq!(v["active"], 1);
        assert_eq!(v["att"][0]["frame"], 6);
        assert_eq!(v["tpv"], serde_json::json!([]));
        send(&mut b, "?DEVICES;\r\n?VERSION;\n?NOPE;\n").await;
        assert_eq!(read_json(&mut b).await["class"], "DEVICES");
        assert_eq!(read_json(&mut b).await["class"], "VERSION");
        let v = read_json(&mut b).await;
        assert_eq!(v["class"], "ERROR");
        assert!(v["message"].as_str().unwrap().contains("?NOPE"), "{v}");
        send(&mut b, "?WATCH=[1,2];\n?WATCH;\n").await;
        assert_eq!(read_json(&mut b).await["class"], "ERROR");
        let v = read_json(&mut b).await;
        assert_eq!(
            (v["class"].as_str(), v["enable"].as_bool()),
            (Some("WATCH"), Some(false))
        );
        // Disabling stops the stream.
        send(&mut a, "?WATCH={\"enable\":false}\n").await;
        let v = read_json(&mut a).await;
        assert_eq!(
            (v["class"].as_str(), v["enable"].as_bool()),
            (Some("WATCH"), Some(false))
        );
        p.publish(report(7, Some(2.0)));
        silent(&mut a).await;
        // A command longer than the cap closes that client.
        a.get_mut()
            .write_all(&[b'x'; MAX_CLIENT_LINE + 10])
            .await
            .unwrap();
        let mut rest = Vec::new();
        let _ = a.read_to_end(&mut rest).await;
        until("1 client", || metrics.tcp_clients() == 1).await;
        p.shutdown().await;
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gpsd_client_that_leaves_without_watching_is_closed_and_one_that_watches_is_not() {
    bounded(async {
        let (p, metrics, _) = start_with(local_config()).await;
        let addr = p.local_addrs().json_tcp.unwrap();
        // Leaves after one answer, never having watched: its socket and slot are freed.
        // (Closed only on its side, it was held in CLOSE-WAIT for as long as the daemon ran:
        // nothing is written to a client that does not watch, so nothing noticed.)
        let mut gone = BufReader::new(TcpStream::connect(addr).await.unwrap());
        assert_eq!(read_json(&mut gone).await["class"], "VERSION");
        until("1 client", || metrics.tcp_clients() == 1).await;
        send(&mut gone, "?POLL;\n").await;
        gone.get_mut().shutdown().await.unwrap();
        // What it asked for is still sent, then the daemon closes.
        assert_eq!(read_json(&mut gone).await["class"], "POLL");
        let mut rest = Vec::new();
        gone.read_to_end(&mut rest).await.unwrap();
        assert!(rest.is_empty(), "{}", String::from_utf8_lossy(&rest));
        until("no client", || metrics.tcp_clients() == 0).await;
        // Watches, then closes its sending side: it still gets every report.
        let mut w = BufReader::new(TcpStream::connect(addr).await.unwrap());
        assert_eq!(read_json(&mut w).await["class"], "VERSION");
        send(&mut w, "?WATCH={\"enable\":true,\"json\":true};").await;
        assert_eq!(read_json(&mut w).await["class"], "DEVICES");
        assert_eq!(read_json(&mut w).await["class"], "WATCH");
        w.get_mut().shutdown().await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        p.publish(report(8, Some(12.5)));
        let v = read_json(&mut w).await;
        assert_eq!(
            (v["class"].as_str(), v["heading"].as_f64()),
            (Some("ATT"), Some(12.5))
        );
        assert_eq!(metrics.tcp_clients(), 1);
        p.shutdown().await;
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stuck_client_does_not_block_others() {
    bounded(async {
        let mut cfg = local_config();
        cfg.tcp_send_buffer = Some(4096);
        cfg.client_write_timeout_s = 0.5;
        let (p, metrics, _) = start_with(cfg).await;
        let addr = p.local_addrs().json_tcp.unwrap();

        // A client that watches, sends garbage and never reads, with a small receive window.
        let s = tokio::net::TcpSocket::new_v4().unwrap();
        s.set_recv_buffer_size(4096).unwrap();
        let mut bad = s.connect(addr).await.unwrap();
        bad.write_all(b"?WATCH={\"enable\":true,\"json\":true}\n")
            .await
            .unwrap();
        let mut x = 12345u32;
        let garbage: Vec<u8> = (0..3000)
            .map(|i| {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                if i % 100 == 99 {
                    b'\n'
                } else {
                    (x >> 16) as u8
                }
            })
            .collect();
        bad.write_all(&garbage).await.unwrap();

        let mut good = BufReader::new(TcpStream::connect(addr).await.unwrap());
        assert_eq!(read_json(&mut good).await["class"], "VERSION");
        send(&mut good, "?WATCH={\"enable\":true,\"json\":true};").await;
        assert_eq!(read_json(&mut good).await["class"], "DEVICES");
        assert_eq!(read_json(&mut good).await["class"], "WATCH");
        until("2 clients", || metrics.tcp_clients() == 2).await;

        let reader = tokio::spawn(async move {
            let mut seen = 0u64;
            loop {
                let v = read_json(&mut good).await;
                if v["class"] != "ATT" {
                    continue;
                }
                seen += 1;
                if v["frame"] == 1999 {
                    assert_eq!(v["heading"], 1999.0 % 360.0);
                    return (seen, good);
                }
            }
        });
        // Published from a plain thread, as the pipeline does, until the stuck client is gone.
        let p = Arc::new(p);
        let p2 = p.clone();
        let m2 = metrics.clone();
        tokio::task::spawn_blocking(move || {
            let mut i = 0u64;
            while i < 2000 || m2.tcp_clients_dropped(Sink::TcpJson) == 0 {
                p2.publish(report(i.min(1999), Some((i.min(1999) % 360) as f64)));
                i += 1;
                if i >= 2000 {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
        })
        .await
        .unwrap();
        let (seen, _good) = reader.await.unwrap();
        assert!(seen >= 1);
        until("1 client", || metrics.tcp_clients() == 1).await;
        assert!(metrics.publish_errors(Sink::TcpJson) >= 1);
        assert_eq!(metrics.tcp_clients_dropped(Sink::TcpJson), 1);
        let Ok(p) = Arc::try_unwrap(p) else {
            panic!("publisher still shared")
        };
        p.shutdown().await;
        drop(bad);
    })
    .await;
}

/// Clients that connect and never read hold every slot; with the bounded queues they are
/// dropped within seconds of their queues filling, and a reader gets in and is served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_that_never_read_are_dropped_and_counted() {
    bounded(async {
        let mut cfg = local_config();
        cfg.max_clients = 8;
        cfg.client_queue = 16;
        cfg.client_write_timeout_s = 1.0;
        let (p, metrics, _) = start_with(cfg).await;
        let addr = p.local_addrs().nmea_tcp.unwrap();
        let mut idle = Vec::new();
        for _ in 0..8 {
            let s = tokio::net::TcpSocket::new_v4().unwrap();
            s.set_recv_buffer_size(4096).unwrap();
            idle.push(s.connect(addr).await.unwrap());
        }
        until("8 clients", || metrics.tcp_clients() == 8).await;
        // A ninth is refused while they hold the slots, and counted.
        let mut extra = TcpStream::connect(addr).await.unwrap();
        let mut buf = [0u8; 16];
        let n = tokio::time::timeout(Duration::from_secs(2), extra.read(&mut buf))
            .await
            .unwrap()
            .unwrap_or(0);
        assert_eq!(n, 0, "a refused client is closed");
        until("refusal counted", || {
            metrics.tcp_clients_refused(Sink::TcpNmea) == 1
        })
        .await;

        let p = Arc::new(p);
        let p2 = p.clone();
        let m2 = metrics.clone();
        let t0 = std::time::Instant::now();
        let feeder = tokio::task::spawn_blocking(move || {
            let mut i = 0;
            while m2.tcp_clients() > 0 && t0.elapsed() < Duration::from_secs(8) {
                p2.publish(report(i, Some(12.0)));
                i += 1;
                std::thread::sleep(Duration::from_micros(200));
            }
        });
        feeder.await.unwrap();
        let took = t0.elapsed();
        assert_eq!(
            metrics.tcp_clients(),
            0,
            "idle clients still connected after {took:?}"
        );
        assert_eq!(metrics.tcp_clients_dropped(Sink::TcpNmea), 8);
        println!(
            "8 idle clients dropped {:.2} s after reports began",
            took.as_secs_f64()
        );
        // Now a reader gets in and is served.
        let mut r = BufReader::new(TcpStream::connect(addr).await.unwrap());
        until("reader connected", || metrics.tcp_clients() == 1).await;
        p.publish(report(1, Some(33.0)));
        let mut l = String::new();
        r.read_line(&mut l).await.unwrap();
        assert_eq!(l, sentence("INTHS,33.00,A"));
        drop(idle);
        let Ok(p) = Arc::try_unwrap(p) else {
            panic!("publisher still shared")
        };
        p.shutdown().await;
    })
    .await;
}

/// The state a listener shares, with `max_clients` and refusal warnings every `refusal_log_every`.
fn test_shared(
    max_clients: usize,
    refusal_log_every: Duration,
) -> (Shared, watch::Sender<bool>, Arc<Metrics>) {
    let (stop, rx) = watch::channel(false);
    let metrics = Arc::new(Metrics::new());
    let shared = Shared {
        metrics: metrics.clone(),
        health: Arc::new(Health::new()),
        shutdown: rx,
        write_timeout: Duration::from_secs(1),
        max_clients,
        client_queue: 4,
        latest: Default::default(),
        started: chrono::Utc::now(),
        refusal_log_every,
        live: None,
    };
    (shared, stop, metrics)
}

/// One logged event: when it was written, and its JSON line.
type LoggedLine = (std::time::Instant, Vec<u8>);

/// The events one task logs, in the daemon's JSON log format.
#[derive(Debug, Clone, Default)]
struct Logs(Arc<std::sync::Mutex<Vec<LoggedLine>>>);

/// Writes one event into [`Logs`] when dropped.
struct LogEvent(Logs, Vec<u8>);

impl std::io::Write for LogEvent {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.1.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for LogEvent {
    fn drop(&mut self) {
        let line = std::mem::take(&mut self.1);
        if !line.is_empty() {
            let mut v = self.0 .0.lock().unwrap_or_else(|e| e.into_inner());
            v.push((std::time::Instant::now(), line));
        }
    }
}

impl Logs {
    /// A subscriber that writes here.
    fn dispatch(&self) -> tracing::Dispatch {
        let logs = self.clone();
        tracing_subscriber::fmt()
            .json()
            .with_max_level(tracing::Level::DEBUG)
            .with_writer(move || LogEvent(logs.clone(), Vec::new()))
            .finish()
            .into()
    }

    /// The events with `message`: when each was written, and its fields.
    fn events(&self, message: &str) -> Vec<(std::time::Instant, serde_json::Value)> {
        let v = self.0.lock().unwrap_or_else(|e| e.into_inner());
        v.iter()
            .map(|(t, line)| {
                let e: serde_json::Value = serde_json::from_slice(line)
                    .unwrap_or_else(|e| panic!("log line {line:?} is not JSON: {e}"));
                (*t, e["fields"].clone())
            })
            .filter(|(_, f)| f["message"] == message)
            .collect()
    }
}

/// Refusals in a burst: `burst` connections from `from` to a listener that refuses them
/// (`refused` counts them), then one more a warning window after the last warning. Every
/// refusal is counted; the warnings (`message`) come at most once per `window`, and with the
/// numbers they say they held back they account for every refusal. Returns the warnings.
async fn check_refusal_warnings(
    addr: SocketAddr,
    from: [u8; 4],
    window: Duration,
    logs: &Logs,
    message: &str,
    refused: impl Fn() -> u64,
) -> Vec<serde_json::Value> {
    let burst = 16;
    let mut conns = Vec::new();
    for _ in 0..burst {
        conns.push(connect_from(from, addr).await);
    }
    until("the burst counted", || refused() == burst).await;
    until("a warning", || !logs.events(message).is_empty()).await;
    let last = logs.events(message).last().map(|(t, _)| *t).unwrap();
    tokio::time::sleep((last + window).saturating_duration_since(std::time::Instant::now())).await;
    let before = logs.events(message).len();
    conns.push(connect_from(from, addr).await);
    until("the last refusal counted", || refused() == burst + 1).await;
    until("its warning", || logs.events(message).len() > before).await;
    let warnings = logs.events(message);
    println!(
        "{} refusals, {} warnings: {:?}",
        refused(),
        warnings.len(),
        warnings
            .iter()
            .map(|(_, f)| &f["suppressed"])
            .collect::<Vec<_>>()
    );
    for pair in warnings.windows(2) {
        let gap = pair[1].0 - pair[0].0;
        assert!(
            gap >= window.mul_f64(0.9),
            "two warnings {gap:?} apart, within the window of {window:?}"
        );
    }
    assert_eq!(warnings[0].1["suppressed"], 0, "{:?}", warnings[0].1);
    let accounted: u64 = warnings
        .iter()
        .map(|(_, f)| 1 + f["suppressed"].as_u64().expect("suppressed"))
        .sum();
    assert_eq!(accounted, burst + 1, "warnings {warnings:?}");
    drop(conns);
    warnings.into_iter().map(|(_, f)| f).collect()
}

/// The metrics text has this line.
fn assert_metric_line(metrics: &Metrics, line: &str) {
    let text = metrics.render();
    assert!(text.lines().any(|l| l == line), "no {line:?} in {text}");
}

/// The same for a TCP listener with its most clients: `skycompass_tcp_clients_refused_total`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_refusals_are_all_counted_and_warned_about_once_per_window() {
    use tracing::instrument::WithSubscriber;
    bounded(async {
        let window = Duration::from_millis(500);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (shared, stop, metrics) = test_shared(1, window);
        let (tx, _) = broadcast::channel(4);
        let logs = Logs::default();
        tokio::spawn(
            nmea_out::serve_tcp(listener, tx, shared, nmea_out::NmeaStyle::default())
                .with_subscriber(logs.dispatch()),
        );
        let _held = TcpStream::connect(addr).await.unwrap();
        until("the client served", || metrics.tcp_clients() == 1).await;
        let m = metrics.clone();
        let warnings = check_refusal_warnings(
            addr,
            [127, 0, 0, 1],
            window,
            &logs,
            "refusing TCP client: too many clients",
            move || m.tcp_clients_refused(Sink::TcpNmea),
        )
        .await;
        assert_eq!(warnings[0]["sink"], "tcp_nmea");
        assert_eq!(warnings[0]["max"], 1);
        assert_metric_line(
            &metrics,
            "skycompass_tcp_clients_refused_total{sink=\"tcp_nmea\"} 17",
        );
        stop.send(true).unwrap();
    })
    .await;
}

/// The limiter on explicit instants: the first event passes, the rest of its window is held
/// back and counted, and the first event of the next window says how many were.
#[test]
fn rate_limit_passes_one_per_window_and_counts_the_rest() {
    let t0 = std::time::Instant::now();
    let at = |ms: u64| t0 + Duration::from_millis(ms);
    let mut r = nmea_out::RateLimit::new(Duration::from_secs(10));
    assert_eq!(r.check_at(at(0)), Some(0));
    for ms in [0, 1, 5_000, 9_999] {
        assert_eq!(r.check_at(at(ms)), None, "at {ms} ms");
    }
    assert_eq!(r.check_at(at(10_000)), Some(4));
    assert_eq!(r.check_at(at(10_001)), None);
    assert_eq!(r.check_at(at(19_999)), None);
    // The window runs from the last event that passed, not from a fixed grid.
    assert_eq!(r.check_at(at(25_000)), Some(2));
    assert_eq!(r.check_at(at(34_999)), None);
    assert_eq!(r.check_at(at(35_000)), Some(1));
    assert_eq!(r.check_at(at(60_000)), Some(0));
}

/// A connection to `to` from the loopback address `from` (any 127.0.0.0/8 address is local).
async fn connect_from(from: [u8; 4], to: SocketAddr) -> TcpStream {
    let s = tokio::net::TcpSocket::new_v4().unwrap();
    s.bind(SocketAddr::from((from, 0))).unwrap();
    s.connect(to).await.unwrap()
}

#[test]
fn health_states() {
    let h = Health::new();
    let stale = Duration::from_millis(50);
    assert_eq!(h.report(stale).status, HealthStatus::Down);
    h.note_report(&report(0, None));
    assert_eq!(h.report(stale).status, HealthStatus::Degraded);
    h.note_report(&report(1, Some(1.0)));
    // A valid heading without a streaming source is only degraded.
    assert_eq!(h.report(stale).status, HealthStatus::Degraded);
    h.set_source_state(SourceState::Streaming);
    assert_eq!(h.report(stale).status, HealthStatus::Ok);
    std::thread::sleep(Duration::from_millis(80));
    let r = h.report(stale);
    assert_eq!(r.status, HealthStatus::Down);
    assert!(r.last_valid_heading_age_s.unwrap() >= 0.05);
}

#[test]
fn report_validity() {
    assert!(report(0, Some(1.0)).is_valid());
    assert!(!report(0, None).is_valid());
    let mut r = report(0, Some(1.0));
    let Outcome::Frame(s) = &mut r.outcome else {
        unreachable!("a frame's report")
    };
    s.error = Some(crate::engine::SolveFailure::SunPosition {
        message: "x".into(),
    });
    assert!(!r.is_valid());
    assert_eq!(r.valid_heading(), None);
    assert_eq!(
        nmea_out::sentences(&r, Default::default()),
        vec![sentence("INTHS,,V")]
    );
}

#[test]
fn a_report_without_a_frame_is_invalid_names_the_source_state_and_is_no_frame_for_health() {
    let r = HeadingReport {
        frame_index: 7,
        capture_time: chrono::DateTime::from_timestamp_millis(1_782_000_000_000).unwrap(),
        outcome: Outcome::NoFrame {
            seconds: 2.34,
            source_state: SourceState::Stalled,
        },
        latency_s: 0.0,
        tilt: None,
    };
    assert!(!r.is_valid());
    assert_eq!(r.valid_heading(), None);
    assert_eq!(
        nmea_out::sentences(&r, Default::default()),
        vec![sentence("INTHS,,V")]
    );
    let v: serde_json::Value = serde_json::from_str(&json_out::att_line(&r)).unwrap();
    assert_eq!(v["status"], "invalid");
    assert_eq!(v["error"], "no frame for 2.3 s (source stalled)");
    assert_eq!(v["frame"], 7);
    assert_eq!(v["units_used"], 0);
    assert_eq!(v["ambiguity_resolved"], false);
    assert!(v.get("heading").is_none(), "{v}");
    for key in [
        "heading_std",
        "heading_alt",
        "mode",
        "sun_bearing",
        "residual_rms",
    ] {
        assert!(v[key].is_null(), "{key}: {v}");
    }
    // Status reports while the source is stalled do not pass for frames: /health goes down.
    let h = Health::new();
    h.note_report(&r);
    let health = h.report(Duration::from_secs(60));
    assert_eq!(health.status, HealthStatus::Down);
    assert_eq!(health.last_frame_age_s, None);
}

/// The socket-free gpsd conversation the fuzz target drives: commands split across pieces,
/// answered as a TCP client is, and a client dropped for an over-long line.
#[test]
fn gpsd_conversation_splits_answers_and_drops() {
    let (mut c, greeting) =
        json_out::Conversation::new(Arc::new(Metrics::new()), Arc::new(Health::new()));
    assert!(greeting.unwrap().starts_with("{\"class\":\"VERSION\""));
    assert!(c.input(b"?WATCH={\"enable\":tr").unwrap().is_empty());
    let answers = c.input(b"ue,\"json\":true};?POLL;\n?DEVICES").unwrap();
    let classes: Vec<String> = answers
        .iter()
        .map(|a| {
            assert!(a.ends_with("\r\n"), "{a:?}");
            let v: serde_json::Value = serde_json::from_str(a).unwrap();
            v["class"].as_str().unwrap().to_string()
        })
        .collect();
    assert_eq!(classes, ["DEVICES", "WATCH", "POLL"]);
    assert!(c.report(&report(3, Some(1.0))).unwrap().contains("\"ATT\""));
    assert_eq!(c.input(b";").unwrap().len(), 1);
    let why = c.input(&[b'x'; MAX_CLIENT_LINE + 1]).unwrap_err();
    assert!(why.contains("4096"), "{why}");
}

/// The HTTP server's tests: its endpoints, caps and timeouts on TCP and in memory.
mod http_tests;
