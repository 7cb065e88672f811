//! The camera source against real GigE Vision peers on loopback: the in-process simulated
//! PHX050S-P (aravis's fake camera with the project's GenICam description, serving simulator
//! frames over GVCP/GVSP) and the stock `arv-fake-gv-camera-0.8` process. The daemon runs as
//! its own process, so every frame crosses a real UDP socket.
//!
//! GigE Vision devices answer on the GVCP port of their address, so these tests share
//! 127.0.0.1 and run one at a time (a lock below).
#![cfg(feature = "camera")]

mod camera_support;
mod common;
mod daemon_support;

use camera_support::*;
use common::{s, skycompass};
use daemon_support::*;
use skycompass::daemon_config::ExposureMode;
use skycompass::pixel::PixelFormat;
use skycompass::source::camera::fake::FakePhx050s;
use std::net::TcpStream;
use std::time::{Duration, Instant};

#[test]
fn the_daemon_acquires_full_frames_over_gige_and_publishes_the_right_heading() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 57.0;
    // The device mirrors its readout (ReverseX): a daemon that did not read that from the
    // camera and undo it would publish a mirrored heading.
    let frame = sky_frame(sun, truth, PixelFormat::Mono8);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0001", vec![frame]).expect("fake camera");
    fake.set_reverse(true, false);

    let dir = tempfile::tempdir().unwrap();
    let cfg = camera_config("SKY0001", pos);
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let connected = d.wait_log("camera connected", Duration::from_secs(20));
    assert_eq!(field(&connected, "model"), "PHX050S-P", "{connected}");
    assert_eq!(field(&connected, "serial"), "SKY0001");
    assert_eq!(field(&connected, "roi"), "2448x2048+0+0");
    assert_eq!(field(&connected, "reverse_x"), "true");
    assert_eq!(field(&connected, "pixel_format"), "Mono8");

    let json = TcpStream::connect(json_tcp).unwrap();
    let att = read_json_lines(json, "ATT", 40, Duration::from_secs(30));
    let headings = valid_headings(&att);
    assert!(
        headings.len() >= 30,
        "{} valid of {:?}",
        headings.len(),
        att.last()
    );
    let worst = worst_error(&headings, truth);
    println!(
        "GigE: {} headings, worst error {worst:.3}° (truth {truth}°)",
        headings.len()
    );
    assert!(worst < 0.3, "worst heading error {worst}°");

    let body = metrics_of(http);
    let frames_in = metric(&body, "skycompass_frames_in_total").unwrap();
    let incomplete = metric(&body, "skycompass_frames_incomplete_total").unwrap();
    assert!(frames_in >= 40.0, "{body}");
    assert_eq!(incomplete, 0.0, "clean loopback lost packets: {body}");
    assert_eq!(
        metric(&body, "skycompass_source_state{state=\"streaming\"}"),
        Some(1.0)
    );
    assert!(fake.frames_served() >= 40);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
}

#[test]
fn an_roi_in_12_bit_packed_offsets_the_lens_and_solves() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 301.0;
    let frame = sky_frame(sun, truth, PixelFormat::Mono12p);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0002", vec![frame]).expect("fake camera");
    // Named by its user-defined name (DeviceUserID) this time.
    fake.set_user_id("roof-cam");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("roof-cam", pos);
    cfg.source.camera.pixel_format = PixelFormat::Mono12p.into();
    // A centred 1600×1600 window: 88° of sky still fits inside it.
    cfg.source.camera.roi = vec![424, 224, 1600, 1600];
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let connected = d.wait_log("camera connected", Duration::from_secs(20));
    assert_eq!(field(&connected, "roi"), "1600x1600+424+224", "{connected}");
    assert_eq!(field(&connected, "serial"), "SKY0002", "{connected}");
    let rebuilt = d.wait_log("engine rebuilt", Duration::from_secs(20));
    println!("{rebuilt}");
    let att = att_lines(json_tcp, 20, 30);
    let headings = valid_headings(&att);
    assert!(headings.len() >= 15, "{:?}", att.last());
    let worst = worst_error(&headings, truth);
    println!(
        "ROI Mono12p: {} headings, worst {worst:.3}°",
        headings.len()
    );
    assert!(worst < 0.3, "worst heading error {worst}°");
    assert_eq!(
        metric(&metrics_of(http), "skycompass_frames_incomplete_total"),
        Some(0.0)
    );
    drop(fake);
}

#[test]
fn lost_packets_drop_incomplete_frames_and_headings_continue() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 190.0;
    let frame = sky_frame(sun, truth, PixelFormat::Mono8);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0003", vec![frame]).expect("fake camera");
    // About 3,600 packets a frame: one in 2,000 lost leaves most frames incomplete without
    // resend, and some complete.
    fake.set_lost_packet_ratio(0.0005);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("SKY0003", pos);
    cfg.source.camera.packet_resend = false;
    cfg.source.camera.frame_timeout_s = 5.0;
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let att = att_lines(json_tcp, 200, 12);
    let headings = valid_headings(&att);
    let body = metrics_of(http);
    let incomplete = metric(&body, "skycompass_frames_incomplete_total").unwrap();
    let frames_in = metric(&body, "skycompass_frames_in_total").unwrap();
    println!(
        "lost packets: {incomplete} incomplete frames dropped, {frames_in} complete in, {} headings",
        headings.len()
    );
    assert!(incomplete >= 5.0, "{body}");
    assert!(headings.len() >= 3, "{:?}", att.last());
    assert!(worst_error(&headings, truth) < 0.3);
    // Incomplete frames never reach the engine: every solved frame was complete.
    assert_eq!(
        metric(&body, "skycompass_frames_failed_total{reason=\"decode\"}"),
        Some(0.0)
    );
    drop(fake);
}

#[test]
fn the_daemon_recovers_by_itself_when_the_camera_disappears_and_returns() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 123.0;
    let frame = sky_frame(sun, truth, PixelFormat::Mono8);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0004", vec![frame.clone()]).expect("fake");
    let dir = tempfile::tempdir().unwrap();
    let (udp, udp_addr) = udp_receiver();
    let mut cfg = camera_config("SKY0004", pos);
    cfg.publish.nmea_udp = vec![udp_addr];
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let mut json = att_lines(json_tcp, 5, 20);
    assert_eq!(valid_headings(&json).len(), 5, "{json:?}");
    // A camera is a live source: its THS sentences carry mode A (autonomous), where those of
    // replays and the simulator carry S (tests/daemon.rs).
    let ths: Vec<Vec<String>> = recv_nmea(&udp, 8, Duration::from_secs(5))
        .iter()
        .map(|s| nmea_fields(s))
        .filter(|f| f[0] == "INTHS")
        .collect();
    let live: Vec<f64> = ths
        .iter()
        .filter(|f| f[2] == "A")
        .map(|f| f[1].parse().unwrap())
        .collect();
    assert!(!live.is_empty(), "no valid $INTHS with mode A: {ths:?}");
    assert!(worst_error(&live, truth) < 0.3, "{ths:?}");
    for f in &ths {
        // V only without a heading.
        assert!(f[2] == "A" || (f[2] == "V" && f[1].is_empty()), "{f:?}");
    }

    // Power cut: the device vanishes.
    drop(fake);
    let lost_at = Instant::now();
    d.wait_log("camera lost", Duration::from_secs(10));
    println!(
        "loss detected after {:.2} s",
        lost_at.elapsed().as_secs_f64()
    );
    // While it is gone, listeners hear status V and the metrics say lost.
    let stream = TcpStream::connect(json_tcp).unwrap();
    json = read_json_lines(stream, "ATT", 2, Duration::from_secs(5));
    assert!(
        json.iter().any(|a| a["status"] != "valid"),
        "no invalid status while the camera is gone: {json:?}"
    );
    // NMEA listeners get $INTHS with status V.
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut invalid_ths = None;
    while invalid_ths.is_none() && Instant::now() < deadline {
        invalid_ths = recv_nmea(&udp, 4, Duration::from_secs(2))
            .into_iter()
            .map(|s| nmea_fields(&s))
            .find(|f| f[0] == "INTHS" && f[2] == "V");
    }
    assert!(
        invalid_ths.is_some(),
        "no $INTHS with status V while the camera is gone"
    );
    let body = metrics_of(http);
    assert_eq!(
        metric(&body, "skycompass_source_state{state=\"lost\"}"),
        Some(1.0),
        "{body}"
    );

    // It comes back at the same address with the same serial.
    std::thread::sleep(Duration::from_secs(2));
    let fake = FakePhx050s::start("127.0.0.1", "SKY0004", vec![frame]).expect("fake again");
    let back_at = Instant::now();
    d.wait_log("acquisition resumed", Duration::from_secs(15));
    let recovery = back_at.elapsed().as_secs_f64();
    println!("recovered {recovery:.2} s after the camera returned");
    let json = att_lines(json_tcp, 30, 20);
    let after: Vec<f64> = valid_headings(&json);
    assert!(after.len() >= 5, "{json:?}");
    assert!(worst_error(&after, truth) < 0.3);
    let body = metrics_of(http);
    assert!(
        metric(&body, "skycompass_source_restarts_total").unwrap() >= 1.0,
        "{body}"
    );
    assert_eq!(
        metric(&body, "skycompass_source_state{state=\"streaming\"}"),
        Some(1.0)
    );
    // Bounded recovery: the backoff tops out at 1 s, discovery and connect take about 1 s.
    assert!(recovery < 10.0, "recovery took {recovery} s");
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
    drop(fake);
}

/// The stock aravis fake camera, as its own process.
struct StockFake(std::process::Child);

impl Drop for StockFake {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn the_stock_aravis_fake_camera_is_configured_as_far_as_it_goes_and_streams() {
    let _g = gige_lock();
    let Ok(child) = std::process::Command::new("arv-fake-gv-camera-0.8")
        .args(["-i", "127.0.0.1", "-s", "STOCK01"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
    else {
        panic!("arv-fake-gv-camera-0.8 is not installed (Debian package aravis-tools)");
    };
    let _stock = StockFake(child);
    std::thread::sleep(Duration::from_millis(500));
    let (pos, _) = sunny_place();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("STOCK01", pos);
    // Its sensor is 2048×2048 and it has no polarizer: the frames arrive, and the engine
    // says what is wrong with them.
    cfg.source.camera.roi = vec![0, 0, 2048, 2048];
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let connected = d.wait_log("camera connected", Duration::from_secs(20));
    assert_eq!(field(&connected, "model"), "Fake", "{connected}");
    let unsupported = d.wait_log("does not support", Duration::from_secs(5));
    println!("{}", message(&unsupported));
    assert!(message(&unsupported).contains("ReverseX"), "{unsupported}");
    let att = att_lines(json_tcp, 10, 20);
    assert!(att.len() >= 10, "{att:?}");
    let body = metrics_of(http);
    assert!(metric(&body, "skycompass_frames_in_total").unwrap() >= 10.0);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);

    // A pixel format it does not offer is refused with what it does offer.
    let mut bad = camera_config("STOCK01", pos);
    bad.source.camera.pixel_format = PixelFormat::Mono12p.into();
    let path = write_config(dir.path(), &bad);
    let mut d = Daemon::start(&path, &[]);
    let code = d.wait_exit(Duration::from_secs(20));
    let text = d.log_text();
    assert_ne!(code, 0, "{text}");
    assert!(
        text.contains("does not offer pixel format Mono12p") && text.contains("Mono8"),
        "{text}"
    );
}

#[test]
fn record_from_the_camera_keeps_frames_headings_and_the_camera_description() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 222.0;
    let frame = sky_frame(sun, truth, PixelFormat::Mono8);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0005", vec![frame]).expect("fake camera");
    // A mirrored window of the sensor: the replay must read it back the same way.
    fake.set_reverse(true, false);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("SKY0005", pos);
    cfg.source.camera.roi = vec![424, 224, 1600, 1600];
    let path = write_config(dir.path(), &cfg);
    let out = dir.path().join("camera.mcap");
    let r = skycompass([
        "record",
        "--frames",
        "12",
        "--config",
        &s(&path),
        "--out",
        &s(&out),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    drop(fake);
    let reader = skycompass::recording::Recording::open(&out).unwrap();
    let (mut frames, mut headings) = (0, Vec::new());
    for m in reader.messages() {
        match m.unwrap() {
            skycompass::recording::RecordedMessage::Frame(f) => {
                assert_eq!((f.image.width, f.image.height), (1600, 1600));
                let meta = f.meta.clone().unwrap_or_default();
                assert!(meta.reverse_x && !meta.reverse_y, "{meta:?}");
                assert_eq!((meta.offset_x, meta.sensor_width), (Some(424), Some(2448)));
                assert_eq!(meta.camera_serial.as_deref(), Some("SKY0005"));
                // The simulated camera reports 41.5 °C (DeviceTemperature).
                assert_eq!(meta.device_temperature_c, Some(41.5), "{meta:?}");
                frames += 1;
            }
            skycompass::recording::RecordedMessage::Heading { value, .. } => {
                let got = value["heading_deg"].as_f64().unwrap();
                headings.push(skycompass::angles::heading_diff_deg(got, truth));
            }
            _ => {}
        }
    }
    assert_eq!((frames, headings.len()), (12, 12));
    assert!(headings.iter().all(|e| e.abs() < 0.3), "{headings:?}");
    // The camera's description is a metadata record that MCAP tools list.
    let bytes = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "skycompass.camera")
        .expect("skycompass.camera metadata");
    let meta = mcap::read::metadata(&bytes, index).unwrap();
    assert_eq!(meta.metadata["model"], "PHX050S-P");
    assert_eq!(meta.metadata["serial"], "SKY0005");
    assert_eq!(
        meta.metadata["firmware"],
        skycompass::source::camera::fake::FIRMWARE
    );
    assert_eq!(meta.metadata["exposure_mode"], "fixed");
    assert_eq!(meta.metadata["roi"], "1600x1600+424+224");
    assert_eq!(meta.metadata["reverse_x"], "true");
    assert_eq!(meta.metadata["camera_pixel_format"], "Mono8");
    assert_eq!(meta.metadata["device_temperature_c"], "41.5");
    assert_eq!(meta.metadata["interface"], "lo");

    // Replayed, the mirrored window is read back through the recorded readout.
    let replay = skycompass([
        "run",
        "--fast",
        "--stdout",
        "--replay",
        &s(&out),
        "--config",
        &s(&path),
    ]);
    assert_eq!(replay.code, Some(0), "{}", replay.stderr);
    let lines: Vec<serde_json::Value> = replay
        .stdout
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let replayed = valid_headings(&lines);
    assert_eq!(replayed.len(), 12, "{lines:?}");
    assert!(worst_error(&replayed, truth) < 0.3, "{replayed:?}");
}

#[test]
fn auto_exposure_brings_an_overexposed_sky_below_saturation() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 80.0;
    // Rendered at 2000 µs; the camera starts at 8000 µs, four times too bright: the sky
    // clips. Auto-exposure must bring the brightest sky to its target and the heading back.
    let frame = sky_frame(sun, truth, PixelFormat::Mono8);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0006", vec![frame]).expect("fake camera");
    fake.set_reference_exposure(Some(2000.0));
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("SKY0006", pos);
    cfg.source.camera.exposure_mode = ExposureMode::Auto;
    cfg.source.camera.exposure_us = 8000.0;
    cfg.source.camera.auto_exposure_target = 0.8;
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, _) = d.addrs();
    let att = att_lines(json_tcp, 80, 30);
    let exposure = f64::from(fake.exposure_us());
    println!("auto-exposure settled at {exposure} µs");
    // The rendered sky's brightest part (99.5th percentile) is about 0.5 of full scale at
    // 2000 µs, so the target of 0.8 lies near 3200 µs; well below the start either way.
    assert!(
        (1500.0..5000.0).contains(&exposure),
        "exposure {exposure} µs"
    );
    let last: Vec<f64> = valid_headings(&att[att.len().saturating_sub(10)..]);
    assert!(last.len() >= 8, "{:?}", att.last());
    assert!(worst_error(&last, truth) < 0.3);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

/// systemd's start timeout, as the test plays it: a service that is not ready by then is
/// killed. The daemon must be ready well before, with no camera at all, and stay up for
/// longer than that waiting for it. (PID 1 here is not systemd, so the test is the other side
/// of the sd_notify protocol itself: a datagram socket in NOTIFY_SOCKET.)
const START_TIMEOUT: Duration = Duration::from_secs(5);

#[test]
fn ready_without_a_camera_waits_for_it_beyond_the_start_timeout_and_picks_it_up() {
    use std::os::unix::net::UnixDatagram;
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 77.0;
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let (notes_tx, notes) = std::sync::mpsc::channel::<(Instant, String)>();
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let done2 = done.clone();
    let reader = std::thread::spawn(move || {
        let mut buf = [0u8; 512];
        let until = Instant::now() + Duration::from_secs(90);
        while Instant::now() < until && !done2.load(std::sync::atomic::Ordering::SeqCst) {
            if let Ok(n) = sock.recv(&mut buf) {
                let msg = String::from_utf8_lossy(&buf[..n]).to_string();
                if notes_tx.send((Instant::now(), msg)).is_err() {
                    return;
                }
            }
        }
    });
    let cfg = camera_config("SKY0009", pos);
    let path = write_config(dir.path(), &cfg);
    let t0 = Instant::now();
    let mut d = Daemon::start_env(
        &["--config".into(), path.into_os_string()],
        &[
            ("NOTIFY_SOCKET", sock_path.as_os_str()),
            ("WATCHDOG_USEC", std::ffi::OsStr::new("1000000")),
        ],
    );
    let (_, json_tcp, http) = d.addrs();
    let mut seen: Vec<(Instant, String)> = Vec::new();
    let collect = |seen: &mut Vec<(Instant, String)>| {
        while let Ok(n) = notes.try_recv() {
            seen.push(n);
        }
    };
    // Wait out twice the start timeout with no camera anywhere.
    std::thread::sleep(START_TIMEOUT * 2);
    collect(&mut seen);
    let ready_at = seen
        .iter()
        .find(|(_, m)| m.contains("READY=1"))
        .map(|(t, _)| t.duration_since(t0))
        .unwrap_or_else(|| panic!("no READY=1 without a camera: {seen:?}"));
    println!(
        "READY=1 {:.2} s after start, no camera",
        ready_at.as_secs_f64()
    );
    assert!(ready_at < START_TIMEOUT, "READY=1 only after {ready_at:?}");
    assert!(
        seen.iter()
            .any(|(_, m)| m.contains("STATUS=waiting for camera")),
        "{seen:?}"
    );
    let late_pings = seen
        .iter()
        .filter(|(t, m)| m.contains("WATCHDOG=1") && t.duration_since(t0) > START_TIMEOUT)
        .count();
    assert!(
        late_pings >= 5,
        "{late_pings} watchdog pings while waiting: {seen:?}"
    );
    assert!(d.child.try_wait().unwrap().is_none(), "the daemon exited");
    d.wait_log("waiting for camera", Duration::from_secs(1));
    let (code, health) = http_get(http, "/health");
    assert_eq!(code, 503, "{health}");

    // The camera appears; it is picked up and the service publishes its heading.
    let frame = sky_frame(sun, truth, PixelFormat::Mono8);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0009", vec![frame]).expect("fake");
    let appeared = Instant::now();
    d.wait_log("camera streaming", Duration::from_secs(20));
    println!(
        "camera picked up {:.2} s after it appeared",
        appeared.elapsed().as_secs_f64()
    );
    let att = att_lines(json_tcp, 5, 20);
    let headings = valid_headings(&att);
    assert_eq!(headings.len(), 5, "{att:?}");
    assert!(worst_error(&headings, truth) < 0.3, "{headings:?}");
    collect(&mut seen);
    assert!(
        seen.iter()
            .any(|(_, m)| m.contains("STATUS=camera streaming")),
        "{seen:?}"
    );
    assert_eq!(
        seen.iter().filter(|(_, m)| m.contains("READY=1")).count(),
        1,
        "{seen:?}"
    );
    let (code, health) = http_get(http, "/health");
    assert_eq!(code, 200, "{health}");
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
    drop(fake);
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    let _ = reader.join();
    drop(notes);
}

/// `record` with a live `$PASHR` at 100 Hz during a 40°/s turn: each frame's `/ins/imu`
/// sample is the attitude at the frame's capture time (interpolated between the sentences
/// either side of it, by their own UTC times), not the latest sentence received.
#[test]
fn record_stamps_the_live_attitude_at_each_frames_capture_time() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let frame = sky_frame(sun, 10.0, PixelFormat::Mono8);
    let fake = FakePhx050s::start("127.0.0.1", "SKY0007", vec![frame]).expect("fake camera");
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("SKY0007", pos);
    cfg.inputs.attitude_udp = Some(([127, 0, 0, 1], port).into());
    let path = write_config(dir.path(), &cfg);
    // The INS: heading 100° + 40°/s from t0, pitch 2°, at every 10 ms of its UTC clock.
    let t0 = chrono::Utc::now();
    let truth = move |t: chrono::DateTime<chrono::Utc>| {
        100.0 + 40.0 * (t - t0).num_microseconds().unwrap() as f64 * 1e-6
    };
    let stop = Arc::new(AtomicBool::new(false));
    let sender = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let mut sent = 0u64;
            let start = chrono::DateTime::from_timestamp_millis(t0.timestamp_millis()).unwrap();
            while !stop.load(Ordering::Relaxed) {
                // The INS's own clock ticks evenly; the datagram leaves when the host gets to it.
                let ms = start + chrono::Duration::milliseconds(10 * sent as i64);
                if let Ok(wait) = (ms - chrono::Utc::now()).to_std() {
                    std::thread::sleep(wait);
                }
                let body = format!(
                    "PASHR,{},{:.2},T,0.00,2.00,0.0,0.1,0.1,0.2,1,1",
                    ms.format("%H%M%S%.3f"),
                    truth(ms).rem_euclid(360.0)
                );
                let line = format!("${body}*{:02X}\r\n", skycompass::nmea::checksum(&body));
                let _ = sock.send_to(line.as_bytes(), ("127.0.0.1", port));
                sent += 1;
            }
            sent
        })
    };
    let out = dir.path().join("live.mcap");
    let r = skycompass([
        "record",
        "--config",
        &s(&path),
        "--out",
        &s(&out),
        "--frames",
        "12",
        "--no-solve",
    ]);
    stop.store(true, Ordering::Relaxed);
    let sent = sender.join().unwrap();
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(fake.frames_served() >= 12);
    let reader = skycompass::recording::Recording::open(&out).unwrap();
    let (mut frames, mut worst) = (Vec::new(), 0.0f64);
    let mut imus = Vec::new();
    for m in reader.messages() {
        match m.unwrap() {
            skycompass::recording::RecordedMessage::Frame(f) => frames.push(f.time),
            skycompass::recording::RecordedMessage::Imu(i) => {
                // Sentences carry 0.01° and 1 ms; interpolation adds nothing on a steady turn.
                let want = truth(i.time).rem_euclid(360.0);
                worst = worst.max(skycompass::angles::heading_diff_deg(i.heading_deg, want).abs());
                assert!((i.pitch_deg - 2.0).abs() < 1e-6, "{i:?}");
                imus.push(i.time);
            }
            _ => {}
        }
    }
    println!(
        "record with live $PASHR ({sent} sentences): {} frames, {} attitude samples, worst \
         error at the frame times {worst:.4}°",
        frames.len(),
        imus.len()
    );
    assert_eq!(frames.len(), 12);
    // Every frame has its sample, stamped with the frame's capture time.
    assert_eq!(imus, frames);
    assert!(worst < 0.02, "{worst}°");
}
