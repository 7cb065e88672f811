//! The daemon end to end: the real binary replays the bundled recording and publishes over
//! real loopback sockets; floods, reloads, bad input and signals.

mod common;
mod daemon_support;

use common::{s, skycompass};
use daemon_support::*;
use std::net::{TcpStream, UdpSocket};
use std::time::Duration;

fn truth_at(truth: &[TruthRow], time: &str) -> Option<f64> {
    let t: chrono::DateTime<chrono::Utc> = time.parse().ok()?;
    truth
        .iter()
        .find(|r| {
            let rt: chrono::DateTime<chrono::Utc> = r.time.parse().expect("truth time");
            (rt - t).num_milliseconds().abs() < 2
        })
        .map(|r| r.heading_deg)
}

#[test]
fn replay_publishes_nmea_json_and_metrics_matching_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (udp, udp_addr) = udp_receiver();
    let cfg = fixture_config(Some(udp_addr), 20.0);
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (nmea_tcp, json_tcp, http) = d.addrs();
    let json = TcpStream::connect(json_tcp).unwrap();
    let tcp_nmea = TcpStream::connect(nmea_tcp).unwrap();

    // JSON over TCP: VERSION, then ATT lines; every heading matches the truth of its frame.
    let truth = fixture_truth();
    let att = read_json_lines(json, "ATT", 30, Duration::from_secs(15));
    assert!(att.len() >= 30, "only {} ATT lines", att.len());
    let mut worst = 0f64;
    for a in &att {
        assert_eq!(a["status"], "valid", "{a}");
        let time = a["time"].as_str().unwrap();
        let want = truth_at(&truth, time).unwrap_or_else(|| panic!("no truth at {time}"));
        let got = a["heading"].as_f64().unwrap();
        let err = skycompass::angles::heading_diff_deg(got, want);
        worst = worst.max(err.abs());
        assert!(a["heading_std"].as_f64().unwrap() < 0.5);
    }
    println!("JSON: {} headings, worst error {worst:.3}°", att.len());
    assert!(worst < 0.3, "worst heading error {worst}°");

    // NMEA over UDP: $INTHS (mode S: replayed data) and $INHDT with valid checksums and CRLF.
    let sentences = recv_nmea(&udp, 20, Duration::from_secs(10));
    assert!(sentences.len() >= 20, "{sentences:?}");
    let (mut ths, mut hdt) = (0, 0);
    for s in &sentences {
        let f = nmea_fields(s);
        let heading: f64 = f[1].parse().unwrap();
        assert!(
            truth
                .iter()
                .any(|t| skycompass::angles::heading_diff_deg(heading, t.heading_deg).abs() < 0.3),
            "{s:?} matches no true heading"
        );
        match f[0].as_str() {
            "INTHS" => {
                assert_eq!(f[2], "S");
                ths += 1;
            }
            "INHDT" => {
                assert_eq!(f[2], "T");
                hdt += 1;
            }
            other => panic!("unexpected sentence {other}"),
        }
    }
    assert!(ths > 5 && hdt > 5);

    // NMEA over TCP carries the same sentences.
    tcp_nmea
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut r = std::io::BufReader::new(tcp_nmea);
    let mut line = String::new();
    std::io::BufRead::read_line(&mut r, &mut line).unwrap();
    let f = nmea_fields(&line);
    assert!(f[0] == "INTHS" || f[0] == "INHDT", "{line:?}");

    // Metrics count every frame; health is ok.
    let (code, body) = http_get(http, "/metrics");
    assert_eq!(code, 200);
    let frames_in = metric(&body, "skycompass_frames_in_total").unwrap();
    let solved = metric(&body, "skycompass_frames_solved_total").unwrap();
    let dropped = metric(&body, "skycompass_frames_dropped_total").unwrap();
    assert!(frames_in >= 30.0, "{body}");
    // Frames are counted in when acquired; the ones still queued are not solved yet.
    assert!(
        frames_in - solved - dropped <= 6.0,
        "in {frames_in}, solved {solved}, dropped {dropped}"
    );
    assert_eq!(dropped, 0.0);
    // Prometheus's own checker (Debian package prometheus) finds no problem and no lint.
    let mut promtool = std::process::Command::new("promtool")
        .args(["check", "metrics"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("promtool (Debian package prometheus; scripts/install-deps.sh installs it)");
    std::io::Write::write_all(&mut promtool.stdin.take().unwrap(), body.as_bytes()).unwrap();
    let out = promtool.wait_with_output().unwrap();
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success() && said.trim().is_empty(),
        "promtool: {said}"
    );
    let (code, health) = http_get(http, "/health");
    assert_eq!(code, 200, "{health}");
    assert!(health.contains("\"ok\""), "{health}");

    // SIGTERM: stop acquisition, exit 0.
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
    // JSON logs carry plain values, never Rust Debug output.
    for v in &d.seen {
        let fields = v["fields"]
            .as_object()
            .unwrap_or_else(|| panic!("not JSON: {v}"));
        for (k, f) in fields {
            let text = f.to_string();
            for debug in [
                "Some(",
                "None",
                " { ",
                "BoundAddrs",
                "[\\\"",
                "Finished",
                "Stopped",
            ] {
                assert!(!text.contains(debug), "log field {k} = {text} in {v}");
            }
        }
    }
}

#[test]
fn a_position_fix_far_away_moves_the_heading_by_the_sun_azimuth_change() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    let gnss = UdpSocket::bind("127.0.0.1:0").unwrap();
    let input = UdpSocket::bind("127.0.0.1:0").unwrap();
    let input_addr = input.local_addr().unwrap();
    drop(input);
    cfg.inputs.position_udp = Some(input_addr);
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    d.wait_log("listening for NMEA input", Duration::from_secs(10));

    // Garbage first: counted, nothing breaks.
    for junk in [&b"\xff\xfe garbage"[..], b"$GPGGA,1,2,3*00\r\n", b""] {
        gnss.send_to(junk, input_addr).unwrap();
    }
    // 100 km east of the recording's position (48.137 N, 11.575 E), sent repeatedly.
    let lon = 11.575 + 100.0 / (111.32 * 48.137f64.to_radians().cos());
    let (deg, min) = (lon.trunc(), lon.fract() * 60.0);
    let body = format!(
        "GPGGA,073000.00,4808.220,N,{:03}{:07.4},E,1,10,0.8,520.0,M,47.0,M,,",
        deg as u32, min
    );
    let sum = body.bytes().fold(0u8, |a, b| a ^ b);
    let gga = format!("${body}*{sum:02X}\r\n");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sender = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                let _ = gnss.send_to(gga.as_bytes(), input_addr);
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    std::thread::sleep(Duration::from_millis(600));
    // Connected after the fix arrived: every frame seen here was solved for the new place.
    let json = TcpStream::connect(json_tcp).unwrap();
    let att = read_json_lines(json, "ATT", 20, Duration::from_secs(10));
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    sender.join().unwrap();

    // The sun's azimuth 100 km east is larger by Δ; the published heading must follow it.
    let truth = fixture_truth();
    let t0: chrono::DateTime<chrono::Utc> = truth[0].time.parse().unwrap();
    let here = skycompass::sun::Position {
        lat: 48.137,
        lon: 11.575,
        alt: 520.0,
    };
    let east = skycompass::sun::Position { lon, ..here };
    let az = |p| {
        skycompass::sun::sun_position(&t0, &p, Some(Default::default()))
            .unwrap()
            .azimuth_deg
    };
    let delta = az(east) - az(here);
    assert!(delta > 0.5, "azimuth change {delta}");
    let shifts: Vec<f64> = att
        .iter()
        .filter_map(|a| {
            let want = truth_at(&truth, a["time"].as_str()?)?;
            Some(skycompass::angles::heading_diff_deg(
                a["heading"].as_f64()?,
                want,
            ))
        })
        .collect();
    assert!(shifts.len() >= 10);
    for s in &shifts {
        assert!(
            (s - delta).abs() < 0.3,
            "heading shifted by {s}°, the sun's azimuth by {delta}°"
        );
    }
    let (_, metrics) = http_get(http, "/metrics");
    let errors = metric(
        &metrics,
        "skycompass_input_errors_total{source=\"position\"}",
    )
    .unwrap();
    assert!(errors >= 2.0, "{metrics}");
    assert!(metric(&metrics, "skycompass_position_updates_total").unwrap() >= 3.0);
    println!(
        "100 km east: sun azimuth +{delta:.3}°, headings shifted by {:.3}°..{:.3}°",
        shifts.iter().cloned().fold(f64::INFINITY, f64::min),
        shifts.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
    );
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

#[test]
fn flooding_drops_the_oldest_frames_keeps_memory_bounded_and_still_publishes() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    // A full-resolution simulated camera delivering as fast as it can: faster than processing.
    cfg.source.kind = skycompass::daemon_config::SourceKind::Simulator;
    cfg.source.simulator.rate_hz = 0.0;
    cfg.source.simulator.frames = 4;
    cfg.source.simulator.scale = 1;
    cfg.sensor.width = 2448;
    cfg.sensor.height = 2048;
    cfg.lens = skycompass::config::LensSection::from_lens(
        &skycompass::optics::Lens::default_phx050s_fe185(),
    );
    cfg.pipeline.queue_depth = 2;
    let (udp, udp_addr) = udp_receiver();
    cfg.publish.nmea_udp = vec![udp_addr];
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, _, http) = d.addrs();
    d.wait_log("simulator streaming", Duration::from_secs(60));
    let rss = |pid: u32| -> f64 {
        let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
        s.lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
            .unwrap()
            / 1024.0
    };
    std::thread::sleep(Duration::from_secs(1));
    let before = rss(d.child.id());
    std::thread::sleep(Duration::from_secs(4));
    let after = rss(d.child.id());
    let (_, m) = http_get(http, "/metrics");
    let frames_in = metric(&m, "skycompass_frames_in_total").unwrap();
    let dropped = metric(&m, "skycompass_frames_dropped_total").unwrap();
    let solved = metric(&m, "skycompass_frames_solved_total").unwrap();
    println!("flood: {frames_in} frames in, {dropped} dropped, {solved} solved; RSS {before:.1} → {after:.1} MiB");
    assert!(dropped > 0.0 && solved > 10.0, "{m}");
    assert!(
        after - before < 16.0,
        "memory grew from {before:.1} to {after:.1} MiB"
    );
    // Simulated data: the THS mode of a valid heading is S, never A (that of the camera).
    let ths: Vec<Vec<String>> = recv_nmea(&udp, 8, Duration::from_secs(5))
        .iter()
        .map(|s| nmea_fields(s))
        .filter(|f| f[0] == "INTHS")
        .collect();
    assert!(ths.iter().any(|f| f[2] == "S"), "no valid $INTHS: {ths:?}");
    for f in &ths {
        assert!(f[2] == "S" || (f[2] == "V" && f[1].is_empty()), "{f:?}");
    }
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

#[test]
fn sighup_reloads_tuning_and_refuses_a_bad_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    let path = write_config(dir.path(), &cfg);
    // --stdout overrides the file; a reload keeps it and does not report it as a change.
    let mut d = Daemon::start(&path, &["--stdout"]);
    let (_, json_tcp, _) = d.addrs();
    d.wait_log("replay streaming", Duration::from_secs(20));
    cfg.optics.fov_deg = 60.0;
    write_config(dir.path(), &cfg);
    d.signal("HUP");
    let v = d.wait_log("configuration reloaded", Duration::from_secs(10));
    let units: usize = field(&v, "units").parse().unwrap();
    assert!(units > 1000 && units < 7000, "{v}");
    assert!(message(&v).contains("changed optics.fov_deg"), "{v}");
    assert!(!d.log_text().contains("next restart"), "{}", d.log_text());
    // A key that needs a restart is named as such.
    cfg.publish.stale_after_s = 3.0;
    write_config(dir.path(), &cfg);
    d.signal("HUP");
    let v = d.wait_log("next restart", Duration::from_secs(10));
    assert!(message(&v).contains("publish.stale_after_s"), "{v}");
    std::fs::write(&path, "[optics]\nfov_deg = 400\n").unwrap();
    d.signal("HUP");
    let v = d.wait_log("reload refused", Duration::from_secs(10));
    assert!(message(&v).contains("optics.fov_deg"), "{v}");
    // Still publishing.
    let att = read_json_lines(
        TcpStream::connect(json_tcp).unwrap(),
        "ATT",
        3,
        Duration::from_secs(5),
    );
    assert_eq!(att.len(), 3);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

#[test]
fn bad_configurations_and_recordings_get_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Unknown key: exit 2 naming it.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[pipeline]\nqueue_depht = 3\n").unwrap();
    let mut d = Daemon::start(&bad, &[]);
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 2);
    assert!(d.log_text().contains("queue_depht"), "{}", d.log_text());

    // Missing recording: the error names the file.
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.replay.path = Some(dir.path().join("nowhere.mcap"));
    let p = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&p, &[]);
    let code = d.wait_exit(Duration::from_secs(10));
    assert_ne!(code, 0);
    assert!(d.log_text().contains("nowhere.mcap"), "{}", d.log_text());

    // A recording cut off mid-write: every complete chunk is replayed, the cut is reported,
    // and the replay ends as a finished one.
    let full = std::fs::read(fixture_dir().join("turning.mcap")).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &full[..full.len() * 6 / 10]).unwrap();
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.replay.path = Some(cut);
    cfg.source.replay.looping = false;
    cfg.source.replay.speed = skycompass::daemon_config::ReplaySpeed::Fast;
    let p = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&p, &[]);
    let code = d.wait_exit(Duration::from_secs(20));
    let v = d.wait_log("daemon stopped", Duration::from_secs(1));
    let frames: u64 = field(&v, "frames").parse().unwrap();
    assert_eq!(code, 0, "{}", d.log_text());
    assert!(
        frames > 0 && frames < 20,
        "{frames} frames from a cut recording"
    );
    assert!(d.log_text().contains("truncated"), "{}", d.log_text());

    // Frames of the wrong size: reported invalid, no panic, the run completes.
    let mut cfg = fixture_config(None, 20.0);
    cfg.sensor.width = 1224;
    cfg.sensor.height = 1024;
    cfg.lens = skycompass::config::LensSection::from_lens(&skycompass::sim::scale_lens(
        &skycompass::optics::Lens::default_phx050s_fe185(),
        2,
    ));
    cfg.source.replay.looping = false;
    cfg.source.replay.speed = skycompass::daemon_config::ReplaySpeed::Fast;
    let (udp, udp_addr) = udp_receiver();
    cfg.publish.nmea_udp = vec![udp_addr];
    let p = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&p, &[]);
    let sentences = recv_nmea(&udp, 5, Duration::from_secs(10));
    assert_eq!(d.wait_exit(Duration::from_secs(20)), 0);
    assert!(!sentences.is_empty());
    for s in &sentences {
        assert_eq!(nmea_fields(s), ["INTHS", "", "V"], "{s:?}");
    }
    let v = d.wait_log("daemon stopped", Duration::from_secs(1));
    assert_eq!(field(&v, "solved"), "0");
    assert_eq!(field(&v, "frames"), "20");
}

#[test]
fn record_writes_frames_attitude_and_headings_that_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.replay.looping = false;
    cfg.source.replay.speed = skycompass::daemon_config::ReplaySpeed::Fast;
    let p = write_config(dir.path(), &cfg);
    let out = dir.path().join("copy.mcap");
    let r = skycompass(["record", "--config", &s(&p), "--out", &s(&out)]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let truth = fixture_truth();
    let reader = skycompass::recording::Recording::open(&out).unwrap();
    let (mut frames, mut imus, mut headings) = (0, 0, Vec::new());
    for m in reader.messages() {
        match m.unwrap() {
            skycompass::recording::RecordedMessage::Frame(f) => {
                assert_eq!((f.image.width, f.image.height), (612, 512));
                frames += 1;
            }
            skycompass::recording::RecordedMessage::Imu(i) => {
                let t = i.time.to_rfc3339_opts(chrono::SecondsFormat::AutoSi, true);
                let want = truth_at(&truth, &t).unwrap();
                assert!((i.heading_deg - want).abs() < 1e-6);
                imus += 1;
            }
            skycompass::recording::RecordedMessage::Heading { time, value } => {
                let t = time.to_rfc3339_opts(chrono::SecondsFormat::AutoSi, true);
                let want = truth_at(&truth, &t).unwrap();
                let got = value["heading_deg"].as_f64().unwrap();
                headings.push(skycompass::angles::heading_diff_deg(got, want));
            }
            _ => {}
        }
    }
    assert_eq!((frames, imus, headings.len()), (20, 20, 20));
    assert!(headings.iter().all(|e| e.abs() < 0.3), "{headings:?}");
}

#[test]
fn systemd_gets_ready_and_watchdog_notifications() {
    use std::os::unix::net::UnixDatagram;
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let cfg = fixture_config(None, 20.0);
    let p = write_config(dir.path(), &cfg);
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_skycompass"))
        .args(["run", "--config"])
        .arg(&p)
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "400000")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(15);
    let (mut ready, mut watchdogs) = (false, 0);
    let mut buf = [0u8; 256];
    while std::time::Instant::now() < deadline && !(ready && watchdogs >= 3) {
        if let Ok(n) = sock.recv(&mut buf) {
            let msg = String::from_utf8_lossy(&buf[..n]).to_string();
            ready |= msg.contains("READY=1");
            if msg.contains("WATCHDOG=1") {
                watchdogs += 1;
            }
        }
    }
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let mut stopping = false;
    while std::time::Instant::now() < deadline + Duration::from_secs(5) {
        match sock.recv(&mut buf) {
            Ok(n) => stopping |= String::from_utf8_lossy(&buf[..n]).contains("STOPPING=1"),
            Err(_) => {
                if child.try_wait().unwrap().is_some() {
                    break;
                }
            }
        }
    }
    let status = child.wait().unwrap();
    assert!(ready, "no READY=1");
    assert!(watchdogs >= 3, "{watchdogs} WATCHDOG=1 in the window");
    assert!(stopping, "no STOPPING=1");
    assert_eq!(status.code(), Some(0));
}

#[test]
fn replay_without_a_configuration_file_uses_the_one_beside_the_recording_or_the_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("turning.mcap");
    std::fs::copy(fixture_dir().join("turning.mcap"), &rec).unwrap();
    // Beside the recording: its camera's configuration (with ephemeral ports here).
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.replay.looping = false;
    cfg.source.replay.path = None;
    write_config(dir.path(), &cfg);
    let args = [
        "--replay".into(),
        rec.clone().into_os_string(),
        "--fast".into(),
    ];
    let mut d = Daemon::start_args(&args);
    assert_eq!(d.wait_exit(Duration::from_secs(30)), 0, "{}", d.log_text());
    let v = d.wait_log("daemon stopped", Duration::from_secs(1));
    assert_eq!(
        (field(&v, "frames"), field(&v, "solved")),
        ("20".into(), "20".into()),
        "{v}"
    );

    // No file at all: the documented defaults (a 2448×2048 camera), so these 612×512 frames
    // give no heading, and the log says why, with the count.
    std::fs::remove_file(dir.path().join("skycompass.toml")).unwrap();
    let mut d = Daemon::start_args(&args);
    assert_eq!(d.wait_exit(Duration::from_secs(30)), 0, "{}", d.log_text());
    let text = d.log_text();
    assert!(text.contains("the documented defaults"), "{text}");
    // The first failure is logged at once, the streak again at the end of the stream.
    assert!(
        text.contains("no heading from the last 1 frames ("),
        "{text}"
    );
    assert!(
        text.contains("no heading from the last 20 frames (frame_size: 20)"),
        "{text}"
    );
    // The documented defaults log text, not JSON.
    let v = d.wait_log("daemon stopped", Duration::from_secs(1));
    assert!(message(&v).contains("frames=20 solved=0"), "{v}");
}

#[test]
fn the_shipped_configuration_is_the_camera_and_bad_ones_fail_before_binding() {
    let shipped = skycompass::config::Config::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/skycompass.toml"
    )))
    .unwrap();
    assert_eq!(
        shipped.source.kind,
        skycompass::daemon_config::SourceKind::Camera
    );
    // A replay without its recording fails with the reason, and nothing was bound: a
    // listener on the configured port would have logged "publishing" first.
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.replay.path = None;
    // An address that is in use would fail the bind; the config error must come first.
    cfg.publish.http = Some(taken.local_addr().unwrap());
    let p = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&p, &[]);
    assert_ne!(d.wait_exit(Duration::from_secs(20)), 0);
    let text = d.log_text();
    assert!(text.contains("source.replay.path"), "{text}");
    assert!(
        !text.contains("publishing") && !text.contains("address in use"),
        "{text}"
    );
}

/// Live tilt configured but no `$PASHR` covering the frames: every frame is published with
/// status invalid and the reason, not as a level solution that looks valid.
#[test]
fn frames_without_the_configured_live_attitude_are_published_degraded() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.replay.looping = false;
    cfg.source.replay.speed = skycompass::daemon_config::ReplaySpeed::Fast;
    cfg.source.replay.use_recorded_attitude = false;
    cfg.inputs.attitude_udp = Some(([127, 0, 0, 1], 0).into());
    cfg.inputs.use_attitude_for_tilt = true;
    let p = write_config(dir.path(), &cfg);
    let r = skycompass(["run", "--config", &s(&p), "--stdout"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let lines = r.lines();
    assert_eq!(lines.len(), 20);
    for v in &lines {
        assert_eq!(v["status"], "invalid", "{v}");
        assert!(v["heading"].is_null(), "{v}");
        let e = v["error"].as_str().unwrap_or_default();
        assert!(
            e.starts_with("attitude: live $PASHR: no attitude at")
                && e.contains("no attitude samples"),
            "{e}"
        );
        // The sky itself was solved.
        assert!(v["residual_rms"].as_f64().is_some_and(|r| r < 5.0), "{v}");
    }
}

#[test]
fn record_solves_its_headings_as_run_does_on_the_same_frames() {
    use skycompass::recording::{RecordedMessage, Recording};
    // No fixed place in the configuration: the position comes from a live GGA, sent every
    // 20 ms throughout, 100 km east of the recording's. `run` publishes headings for it, and
    // `record` must write the same ones.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    cfg.location = None;
    cfg.source.replay.looping = false;
    cfg.source.replay.speed = skycompass::daemon_config::ReplaySpeed::Fast;
    let input = UdpSocket::bind("127.0.0.1:0").unwrap();
    let input_addr = input.local_addr().unwrap();
    drop(input);
    cfg.inputs.position_udp = Some(input_addr);
    let p = write_config(dir.path(), &cfg);
    let lon = 11.575 + 100.0 / (111.32 * 48.137f64.to_radians().cos());
    let body = format!(
        "GPGGA,073000.00,4808.220,N,{:03}{:07.4},E,1,10,0.8,520.0,M,47.0,M,,",
        lon.trunc() as u32,
        lon.fract() * 60.0
    );
    let sum = body.bytes().fold(0u8, |a, b| a ^ b);
    let gga = format!("${body}*{sum:02X}\r\n");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sender = {
        let stop = stop.clone();
        let gnss = UdpSocket::bind("127.0.0.1:0").unwrap();
        std::thread::spawn(move || {
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                let _ = gnss.send_to(gga.as_bytes(), input_addr);
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let run = skycompass(["run", "--stdout", "--config", &s(&p)]);
    let out = dir.path().join("copy.mcap");
    let rec = skycompass(["record", "--config", &s(&p), "--out", &s(&out)]);
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    sender.join().unwrap();
    assert_eq!(run.code, Some(0), "{}", run.stderr);
    assert_eq!(rec.code, Some(0), "{}", rec.stderr);
    // Headings by frame time, None where not valid.
    let published: std::collections::BTreeMap<String, Option<f64>> = run
        .stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| {
            let valid = v["status"] == "valid";
            Some((
                v["time"].as_str()?.to_string(),
                v["heading"].as_f64().filter(|_| valid),
            ))
        })
        .collect();
    let mut recorded = std::collections::BTreeMap::new();
    for m in Recording::open(&out).unwrap().messages() {
        if let RecordedMessage::Heading { time, value } = m.unwrap() {
            let t = time.to_rfc3339_opts(chrono::SecondsFormat::AutoSi, true);
            let valid = value["error"].is_null();
            recorded.insert(t, value["heading_deg"].as_f64().filter(|_| valid));
        }
    }
    assert_eq!(
        (published.len(), recorded.len()),
        (20, 20),
        "{}",
        run.stderr
    );
    let valid = |v: &std::collections::BTreeMap<String, Option<f64>>| v.values().flatten().count();
    // Frames solved before the first fix reached the process have no place, in either.
    assert!(valid(&published) >= 10, "{published:?}");
    assert!(valid(&recorded) >= 10, "record solved {recorded:?}");
    let mut compared = 0;
    for (time, p) in &published {
        if let (Some(p), Some(Some(r))) = (p, recorded.get(time)) {
            assert!((p - r).abs() < 1e-6, "{time}: run {p}°, record {r}°");
            compared += 1;
        }
    }
    assert!(compared >= 5, "{compared} frames with a heading from both");
}
