//! Running the real `skycompass run` binary in tests: a configuration in a temp dir, JSON
//! logs read from stderr, loopback sockets with ephemeral ports, and a guard that kills the
//! process when a test ends early.
#![allow(dead_code)]

use skycompass::config::Config;
use skycompass::daemon_config::{LogFormat, ReplaySpeed};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

/// The bundled recording of a turning vehicle.
pub fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning")
}

/// One frame's ground truth.
#[derive(Debug, Clone, serde::Deserialize)]
pub struct TruthRow {
    pub time: String,
    pub heading_deg: f64,
    pub sun_azimuth_deg: f64,
}

/// The fixture's truth.json.
pub fn fixture_truth() -> Vec<TruthRow> {
    let text = std::fs::read_to_string(fixture_dir().join("truth.json")).expect("truth.json");
    serde_json::from_str(&text).expect("truth.json parses")
}

/// The fixture's configuration with every listener on an ephemeral loopback port, NMEA UDP to
/// `udp_target`, JSON logs, and the replay at `rate_hz`, looping.
pub fn fixture_config(udp_target: Option<SocketAddr>, rate_hz: f64) -> Config {
    let mut cfg = Config::load(&fixture_dir().join("skycompass.toml")).expect("fixture config");
    cfg.publish.nmea_udp = udp_target.into_iter().collect();
    let any = Some(([127, 0, 0, 1], 0).into());
    (cfg.publish.nmea_tcp, cfg.publish.json_tcp, cfg.publish.http) = (any, any, any);
    cfg.logging.format = LogFormat::Json;
    cfg.source.replay.speed = ReplaySpeed::Rate;
    cfg.source.replay.rate_hz = rate_hz;
    cfg.source.replay.looping = true;
    cfg
}

/// Writes `cfg` into `dir` and returns the file.
pub fn write_config(dir: &Path, cfg: &Config) -> PathBuf {
    let p = dir.join("skycompass.toml");
    std::fs::write(&p, cfg.to_toml_string().expect("serialize")).expect("write config");
    p
}

/// A daemon process; killed on drop.
pub struct Daemon {
    pub child: Child,
    logs: Receiver<serde_json::Value>,
    pub seen: Vec<serde_json::Value>,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Daemon {
    /// Starts `skycompass run --config <cfg>`; stderr lines are parsed as JSON logs.
    pub fn start(config: &Path, extra: &[&str]) -> Daemon {
        let mut args = vec![std::ffi::OsString::from("--config"), config.into()];
        args.extend(extra.iter().map(std::ffi::OsString::from));
        Self::start_args(&args)
    }

    /// Starts `skycompass run ARGS`; stderr lines are parsed as JSON logs (others kept raw).
    pub fn start_args(args: &[std::ffi::OsString]) -> Daemon {
        Self::start_env(args, &[])
    }

    /// [`Daemon::start_args`] with extra environment variables.
    pub fn start_env(args: &[std::ffi::OsString], env: &[(&str, &std::ffi::OsStr)]) -> Daemon {
        let mut child = Command::new(env!("CARGO_BIN_EXE_skycompass"))
            .arg("run")
            .args(args)
            .envs(env.iter().copied())
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn skycompass run");
        let stderr = child.stderr.take().expect("stderr");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let v = serde_json::from_str(&line)
                    .unwrap_or_else(|_| serde_json::json!({ "raw": line }));
                if tx.send(v).is_err() {
                    break;
                }
            }
        });
        Daemon {
            child,
            logs: rx,
            seen: Vec::new(),
        }
    }

    fn pump(&mut self) {
        while let Ok(v) = self.logs.try_recv() {
            self.seen.push(v);
        }
    }

    /// Waits for a log line whose message contains `needle`; returns it.
    pub fn wait_log(&mut self, needle: &str, timeout: Duration) -> serde_json::Value {
        let deadline = Instant::now() + timeout;
        loop {
            self.pump();
            if let Some(v) = self.seen.iter().find(|v| message(v).contains(needle)) {
                return v.clone();
            }
            assert!(
                Instant::now() < deadline,
                "no log line containing {needle:?} within {timeout:?}; saw {:#?}",
                self.seen
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The bound addresses from the "publishing" log line: (nmea_tcp, json_tcp, http).
    pub fn addrs(&mut self) -> (SocketAddr, SocketAddr, SocketAddr) {
        let v = self.wait_log("publishing", Duration::from_secs(20));
        let a = |k: &str| {
            field(&v, k)
                .parse()
                .unwrap_or_else(|_| panic!("{k} in {v}"))
        };
        (a("nmea_tcp"), a("json_tcp"), a("http"))
    }

    /// Waits for the process to exit (bounded); returns its exit code.
    pub fn wait_exit(&mut self, timeout: Duration) -> i32 {
        let deadline = Instant::now() + timeout;
        loop {
            self.pump();
            if let Some(status) = self.child.try_wait().expect("wait") {
                std::thread::sleep(Duration::from_millis(100));
                self.pump();
                return status.code().unwrap_or(-1);
            }
            assert!(
                Instant::now() < deadline,
                "daemon still running after {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends a signal (TERM, HUP, …).
    pub fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([format!("-{sig}"), self.child.id().to_string()])
            .status()
            .expect("kill")
            .success();
        assert!(ok, "kill -{sig} failed");
    }

    /// Every log line so far as text.
    pub fn log_text(&mut self) -> String {
        self.pump();
        self.seen
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// The `message` of a JSON log line (or the raw line).
pub fn message(v: &serde_json::Value) -> String {
    v.pointer("/fields/message")
        .and_then(|m| m.as_str())
        .or_else(|| v.get("raw").and_then(|r| r.as_str()))
        .unwrap_or("")
        .to_string()
}

/// A field of a JSON log line, as text.
pub fn field(v: &serde_json::Value, name: &str) -> String {
    match v.pointer(&format!("/fields/{name}")) {
        Some(serde_json::Value::String(s)) => s.clone(),
        Some(other) => other.to_string(),
        None => String::new(),
    }
}

/// A UDP socket on 127.0.0.1 with an ephemeral port.
pub fn udp_receiver() -> (UdpSocket, SocketAddr) {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind udp");
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let a = s.local_addr().expect("addr");
    (s, a)
}

/// NMEA sentences received on `sock` until `n` arrived or `timeout` passed.
pub fn recv_nmea(sock: &UdpSocket, n: usize, timeout: Duration) -> Vec<String> {
    let deadline = Instant::now() + timeout;
    let mut out = Vec::new();
    let mut buf = [0u8; 2048];
    while out.len() < n && Instant::now() < deadline {
        if let Ok(len) = sock.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..len]).to_string();
            out.extend(text.split_inclusive("\r\n").map(str::to_string));
        }
    }
    out
}

/// Checks an NMEA sentence's checksum and CRLF; returns its fields (without `$` and `*hh`).
pub fn nmea_fields(s: &str) -> Vec<String> {
    assert!(s.ends_with("\r\n"), "{s:?} does not end with CRLF");
    let body = s.trim_end();
    assert!(body.starts_with('$'), "{s:?}");
    let (payload, sum) = body[1..].split_once('*').expect("checksum");
    let x = payload.bytes().fold(0u8, |a, b| a ^ b);
    assert_eq!(format!("{x:02X}"), sum, "checksum of {s:?}");
    payload.split(',').map(str::to_string).collect()
}

/// GET `path`; returns (status, body).
pub fn http_get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).expect("connect http");
    s.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    )
    .expect("write");
    let mut text = String::new();
    let _ = s.read_to_string(&mut text);
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|x| x.1.to_string())
        .unwrap_or_default();
    (status, body)
}

/// The value of the Prometheus sample `name` (labels included, as rendered).
pub fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix(' ')))
        .and_then(|v| v.trim().parse().ok())
}

/// JSON objects read from the gpsd-protocol listener on `s` (after `?WATCH` enabled the
/// stream) until `n` objects of class `class` arrived or `timeout`. Every line must end in
/// CRLF.
pub fn read_json_lines(
    mut s: TcpStream,
    class: &str,
    n: usize,
    timeout: Duration,
) -> Vec<serde_json::Value> {
    s.write_all(b"?WATCH={\"enable\":true,\"json\":true};\n")
        .expect("send ?WATCH");
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let deadline = Instant::now() + timeout;
    let mut r = BufReader::new(s);
    let mut out = Vec::new();
    let mut line = String::new();
    while out.len() < n && Instant::now() < deadline {
        line.clear();
        match r.read_line(&mut line) {
            Ok(0) => break,
            Ok(_) => {
                assert!(line.ends_with("\r\n"), "{line:?} does not end in CRLF");
                let v: serde_json::Value = serde_json::from_str(line.trim()).expect("JSON line");
                if v["class"] == class {
                    out.push(v);
                }
            }
            Err(_) => continue,
        }
    }
    out
}
