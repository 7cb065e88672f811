//! The daemon against gpsd and its clients, as Debian ships them (packages `gpsd`,
//! `gpsd-clients`, `python3-gps`, `libgps-dev`; scripts/install-deps.sh installs them): real
//! gpsd reads our NMEA datagrams; `gpspipe -w`, python3-gps and a libgps C client compiled here
//! read our gpsd-protocol port. The daemon replays the bundled recording; every heading must
//! match the recording's truth.

mod daemon_support;

use daemon_support::*;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A child process killed when the test ends.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port()
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free port")
        .port()
}

/// Runs `cmd` with a hard time limit; its output.
fn run_bounded(cmd: &mut Command, limit: Duration) -> Output {
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!("{cmd:?}: {e} (scripts/install-deps.sh installs gpsd, gpsd-clients, python3-gps, libgps-dev)")
        });
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(limit) {
        Ok(out) => out.expect("wait"),
        Err(_) => {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
            panic!("{cmd:?} did not finish within {limit:?}");
        }
    }
}

/// Whether `heading` is within 0.3° of a true heading of the recording.
fn matches_truth(heading: f64) -> bool {
    fixture_truth()
        .iter()
        .any(|t| skycompass::angles::heading_diff_deg(heading, t.heading_deg).abs() < 0.3)
}

/// The replay daemon with its JSON listener; NMEA datagrams to `udp_target`.
fn daemon(dir: &Path, udp_target: Option<SocketAddr>) -> (Daemon, SocketAddr) {
    let cfg = fixture_config(udp_target, 20.0);
    let path = write_config(dir, &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, _) = d.addrs();
    (d, json_tcp)
}

/// The JSON objects among the lines of `text`.
fn json_objects(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The `heading` of every ATT object (each must have one).
fn att_headings(att: &[serde_json::Value]) -> Vec<f64> {
    att.iter()
        .map(|a| {
            a["heading"]
                .as_f64()
                .unwrap_or_else(|| panic!("no heading in {a}"))
        })
        .collect()
}

/// SIGTERM; the daemon exits 0.
fn stop(mut d: Daemon) {
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts/interop")
        .join(name)
}

#[test]
fn gpsd_decodes_our_nmea_into_att_headings() {
    let udp_port = free_udp_port();
    let gpsd_port = free_tcp_port();
    let gpsd = Command::new("gpsd")
        .args(["-N", "-n", "-S", &gpsd_port.to_string()])
        .arg(format!("udp://127.0.0.1:{udp_port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("gpsd (Debian package gpsd)");
    let _gpsd = Killed(gpsd);
    let dir = tempfile::tempdir().unwrap();
    let (d, _) = daemon(
        dir.path(),
        Some(SocketAddr::from(([127, 0, 0, 1], udp_port))),
    );
    // gpsd's port may take a moment to come up.
    let deadline = Instant::now() + Duration::from_secs(10);
    while std::net::TcpStream::connect(("127.0.0.1", gpsd_port)).is_err() {
        assert!(Instant::now() < deadline, "gpsd did not listen");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = run_bounded(
        Command::new("gpspipe")
            .args(["-w", "-x", "6"])
            .arg(format!("127.0.0.1:{gpsd_port}")),
        Duration::from_secs(20),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let att: Vec<serde_json::Value> = json_objects(&text)
        .into_iter()
        .filter(|v| v["class"] == "ATT")
        .collect();
    println!(
        "gpsd reported {} ATT objects, e.g. {:?}",
        att.len(),
        att.first()
    );
    assert!(att.len() >= 20, "gpsd reported {} ATT: {text}", att.len());
    let headings = att_headings(&att);
    assert!(headings.iter().all(|h| matches_truth(*h)), "{headings:?}");
    for a in &att {
        assert_eq!(a["device"], format!("udp://127.0.0.1:{udp_port}"));
    }
    stop(d);
}

#[test]
fn gpspipe_reads_our_gpsd_port() {
    let dir = tempfile::tempdir().unwrap();
    let (d, json_tcp) = daemon(dir.path(), None);
    let out = run_bounded(
        Command::new("gpspipe")
            .args(["-w", "-n", "12"])
            .arg(json_tcp.to_string()),
        Duration::from_secs(20),
    );
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    let objects = json_objects(&text);
    assert_eq!(
        objects.len(),
        text.lines().count(),
        "a line is not JSON: {text}"
    );
    let classes: Vec<&str> = objects.iter().filter_map(|v| v["class"].as_str()).collect();
    assert_eq!(&classes[..3], ["VERSION", "DEVICES", "WATCH"], "{text}");
    let att: Vec<serde_json::Value> = objects
        .into_iter()
        .filter(|v| v["class"] == "ATT")
        .collect();
    let att = att_headings(&att);
    assert_eq!(att.len(), 9, "{text}");
    assert!(att.iter().all(|h| matches_truth(*h)), "{att:?}");
    stop(d);
}

#[test]
fn python3_gps_reads_our_gpsd_port() {
    let dir = tempfile::tempdir().unwrap();
    let (d, json_tcp) = daemon(dir.path(), None);
    // Debian's python3-gps lives in the system interpreter.
    let out = run_bounded(
        Command::new("/usr/bin/python3")
            .arg(script("gpsd_client.py"))
            .args([json_tcp.ip().to_string(), json_tcp.port().to_string()])
            .arg("10"),
        Duration::from_secs(40),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON"))
        .collect();
    let att: Vec<&serde_json::Value> = lines.iter().filter(|v| v["kind"] == "att").collect();
    assert_eq!(att.len(), 10, "{text}");
    for a in att {
        assert!(matches_truth(a["heading"].as_f64().unwrap()), "{a}");
        assert_eq!(a["device"], "skycompass");
        assert_eq!(a["status"], "valid");
    }
    let poll = lines.iter().find(|v| v["kind"] == "poll").expect("POLL");
    assert_eq!(
        (poll["active"].as_u64(), poll["att"].as_u64()),
        (Some(1), Some(1))
    );
    let devices = lines
        .iter()
        .find(|v| v["kind"] == "devices")
        .expect("DEVICES");
    assert_eq!(devices["paths"], serde_json::json!(["skycompass"]));
    stop(d);
}

#[test]
fn a_libgps_c_client_reads_our_gpsd_port() {
    let build = tempfile::tempdir().unwrap();
    let exe = build.path().join("att_client");
    let out = run_bounded(
        Command::new("cc")
            .arg("-Wall")
            .arg("-o")
            .arg(&exe)
            .arg(script("att_client.c"))
            .arg("-lgps"),
        Duration::from_secs(60),
    );
    assert!(
        out.status.success(),
        "cc (libgps-dev): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = tempfile::tempdir().unwrap();
    let (d, json_tcp) = daemon(dir.path(), None);
    let out = run_bounded(
        Command::new(&exe)
            .arg(json_tcp.ip().to_string())
            .arg(json_tcp.port().to_string())
            .arg("10"),
        Duration::from_secs(40),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.lines().next().is_some_and(
            |l| l.starts_with(&format!("version {} proto 3.14", env!("CARGO_PKG_VERSION")))
        ),
        "{text}"
    );
    let headings: Vec<f64> = text
        .lines()
        .filter_map(|l| l.strip_prefix("heading "))
        .map(|l| {
            assert!(l.ends_with(" device skycompass"), "{l}");
            l.split(' ').next().unwrap().parse().unwrap()
        })
        .collect();
    assert_eq!(headings.len(), 10, "{text}");
    assert!(headings.iter().all(|h| matches_truth(*h)), "{headings:?}");
    stop(d);
}
