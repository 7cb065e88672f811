//! The camera source against what a real LUCID PHX050S-P does and aravis's fake cameras do
//! not: LUCID's own pixel format names and vendor PFNC codes, a frame rate ignored unless
//! enabled first, its own auto-exposure on out of the box, an inter-packet delay, the device
//! temperature, and a stream packet larger than the path MTU. The simulated PHX050S-P is
//! given each of these quirks; the daemon runs as its own process and talks to it over real
//! GVCP/GVSP on loopback (for the MTU, in a network namespace of the test's own).
#![cfg(feature = "camera")]

mod camera_support;
mod common;
mod daemon_support;

use camera_support::*;
use daemon_support::*;
use skycompass::daemon_config::ExposureMode;
use skycompass::pixel::PixelFormat;
use skycompass::source::camera::fake::{FakeOptions, FakePhx050s, FormatNaming};
use std::process::Command;
use std::time::{Duration, Instant};

/// Reads 20 ATT lines: at least 15 valid, each within 0.3° of `truth`; returns the worst error.
fn solves(json_tcp: std::net::SocketAddr, truth: f64) -> f64 {
    let att = att_lines(json_tcp, 20, 40);
    let headings = valid_headings(&att);
    assert!(
        headings.len() >= 15,
        "{} valid: {:?}",
        headings.len(),
        att.last()
    );
    let worst = worst_error(&headings, truth);
    assert!(worst < 0.3, "worst error {worst}° in {headings:?}");
    worst
}

#[test]
fn a_camera_that_offers_only_lucid_names_and_sends_vendor_codes_is_acquired_and_solved() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let truth = 131.0;
    // Packed 12-bit: LUCID's PolarizeMono12p, code 0x810C0047 in every GVSP leader.
    let frame = sky_frame(sun, truth, PixelFormat::Mono12p);
    let options = FakeOptions {
        naming: FormatNaming::Lucid,
        ..FakeOptions::default()
    };
    let fake =
        FakePhx050s::start_with("127.0.0.1", "LUC0001", vec![frame], &options).expect("fake");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("LUC0001", pos);
    cfg.source.camera.pixel_format = PixelFormat::Mono12p.into();
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let connected = d.wait_log("camera connected", Duration::from_secs(20));
    assert_eq!(field(&connected, "pixel_format"), "Mono12p", "{connected}");
    assert_eq!(field(&connected, "camera_pixel_format"), "PolarizeMono12p");
    let worst = solves(json_tcp, truth);
    println!("LUCID names and codes: worst error {worst:.3}°");
    let body = metrics_of(http);
    assert_eq!(
        metric(&body, "skycompass_frames_incomplete_total"),
        Some(0.0)
    );
    assert!(fake.frames_served() >= 20);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
}

#[test]
fn a_processed_polarization_format_is_refused_before_the_camera_is_opened() {
    let dir = tempfile::tempdir().unwrap();
    let (pos, _) = sunny_place();
    let cfg = camera_config("LUC0002", pos);
    let path = write_config(dir.path(), &cfg);
    // Not a format the configuration types can hold: written into the file's text.
    let text = std::fs::read_to_string(&path).unwrap();
    let at = text.find("[source.camera]").expect("the camera section");
    let (head, camera) = text.split_at(at);
    let line = "pixel_format = \"Mono8\"";
    assert!(camera.contains(line), "{camera}");
    let camera = camera.replacen(line, "pixel_format = \"PolarizedDolpAolp_Mono8\"", 1);
    std::fs::write(&path, format!("{head}{camera}")).unwrap();
    let r = common::skycompass(["run", "--config", &common::s(&path)]);
    assert!(matches!(r.code, Some(c) if c != 0), "{}", r.stderr);
    assert!(
        r.stderr.contains("source.camera.pixel_format")
            && r.stderr.contains("PolarizedDolpAolp_Mono8")
            && r.stderr.contains("not the raw mosaic"),
        "{}",
        r.stderr
    );
}

#[test]
fn lucid_settings_are_applied_in_order_read_back_and_reported() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    let frame = sky_frame(sun, 10.0, PixelFormat::Mono8);
    // Out of the box: AcquisitionFrameRateEnable off (a rate written then is ignored), its
    // own ExposureAuto and GainAuto on, 41.5 °C.
    let fake = FakePhx050s::start("127.0.0.1", "LUC0003", vec![frame]).expect("fake");
    assert_eq!(fake.camera_auto(), (2, 2));
    {
        // The quirk itself, through GenICam: a rate written while the enable is off does
        // not take; written after it, it does.
        use aravis::prelude::*;
        let cam = aravis::Camera::new(Some("127.0.0.1")).expect("open the fake camera");
        let period = fake.frame_period_us();
        cam.set_boolean("AcquisitionFrameRateEnable", false)
            .unwrap();
        cam.set_float("AcquisitionFrameRate", 5.0).unwrap();
        assert_eq!(
            fake.frame_period_us(),
            period,
            "a rate written while disabled took"
        );
        cam.set_boolean("AcquisitionFrameRateEnable", true).unwrap();
        cam.set_float("AcquisitionFrameRate", 5.0).unwrap();
        assert_eq!(fake.frame_period_us(), 200_000);
        cam.set_boolean("AcquisitionFrameRateEnable", false)
            .unwrap();
        cam.set_float("AcquisitionFrameRate", 1e6 / f64::from(period))
            .unwrap();
        cam.set_boolean("AcquisitionFrameRateEnable", true).unwrap();
        cam.set_float("AcquisitionFrameRate", 1e6 / f64::from(period))
            .unwrap();
        cam.set_boolean("AcquisitionFrameRateEnable", false)
            .unwrap();
        assert_eq!(fake.frame_period_us(), period);
    }
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("LUC0003", pos);
    cfg.source.camera.frame_rate_hz = 10.0;
    cfg.source.camera.packet_delay_ns = 20_000;
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, http) = d.addrs();
    let connected = d.wait_log("camera connected", Duration::from_secs(20));
    // The rate took: enabled before it was written.
    assert_eq!(fake.frame_period_us(), 100_000, "{connected}");
    assert_eq!(field(&connected, "frame_rate_hz"), "10");
    // The camera's own automatic control is off, as read back.
    assert_eq!(fake.camera_auto(), (0, 1));
    assert!(
        !d.log_text().contains("automatic control stays on"),
        "{}",
        d.log_text()
    );
    // The inter-packet delay, in the device's 1 GHz timestamp ticks.
    assert_eq!(fake.packet_delay_ticks(), 20_000);
    assert_eq!(field(&connected, "packet_delay_ns"), "20000");
    // The temperature, at connect and in metrics, and followed while streaming.
    assert_eq!(field(&connected, "device_temperature_c"), "41.5");
    let _ = att_lines(json_tcp, 3, 20);
    let t = metric(&metrics_of(http), "skycompass_camera_temperature_celsius");
    assert_eq!(t, Some(41.5));
    fake.set_temperature(47.25);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut last = None;
    while Instant::now() < deadline {
        last = metric(&metrics_of(http), "skycompass_camera_temperature_celsius");
        if last.is_some_and(|t| (t - 47.2).abs() < 0.06) {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    // Tenths of a degree on the device.
    assert!(
        last.is_some_and(|t| (t - 47.2).abs() < 0.06 || (t - 47.3).abs() < 0.06),
        "temperature gauge {last:?}"
    );
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
}

#[test]
fn a_camera_whose_own_auto_exposure_stays_on_is_reported_and_not_fought() {
    let _g = gige_lock();
    let (pos, sun) = sunny_place();
    // Overexposed four times, as in the auto-exposure test: the daemon's own loop would
    // shorten the exposure within a few frames.
    let frame = sky_frame(sun, 80.0, PixelFormat::Mono8);
    let options = FakeOptions {
        camera_auto_stuck: true,
        ..FakeOptions::default()
    };
    let fake =
        FakePhx050s::start_with("127.0.0.1", "LUC0004", vec![frame], &options).expect("fake");
    fake.set_reference_exposure(Some(2000.0));
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("LUC0004", pos);
    cfg.source.camera.exposure_mode = ExposureMode::Auto;
    cfg.source.camera.exposure_us = 8000.0;
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json_tcp, _) = d.addrs();
    let warning = d.wait_log("automatic control stays on", Duration::from_secs(20));
    let text = message(&warning);
    assert!(
        text.contains("ExposureAuto = Continuous, GainAuto = Continuous")
            && text.contains("auto-exposure is suspended"),
        "{warning}"
    );
    let _ = att_lines(json_tcp, 30, 30);
    assert_eq!(fake.exposure_us(), 8000, "the daemon fought the camera");
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
}

const NETNS_TEST: &str =
    "in_a_namespace_whose_mtu_is_below_the_cameras_packet_the_stream_fits_and_nothing_fragments";
/// Loopback MTU in the namespace: below the camera's 9000, and not 576 + 4k.
const NETNS_MTU: u32 = 1450;

/// The namespace's count of IP fragments created (`/proc/net/snmp`, `Ip: FragCreates`).
fn fragments_created() -> u64 {
    let snmp = std::fs::read_to_string("/proc/net/snmp").expect("/proc/net/snmp");
    let mut ip = snmp.lines().filter(|l| l.starts_with("Ip:"));
    let (names, values) = (ip.next().expect("Ip header"), ip.next().expect("Ip values"));
    let i = names
        .split_whitespace()
        .position(|n| n == "FragCreates")
        .expect("FragCreates");
    values.split_whitespace().nth(i).unwrap().parse().unwrap()
}

/// Runs the daemon on `config` through `check` (given the daemon and its JSON and HTTP
/// addresses), stops it, and returns the IP fragments created meanwhile.
fn fragments_while(
    config: &std::path::Path,
    check: impl FnOnce(&mut Daemon, std::net::SocketAddr, std::net::SocketAddr),
) -> u64 {
    let before = fragments_created();
    let mut d = Daemon::start(config, &[]);
    let (_, json_tcp, http) = d.addrs();
    check(&mut d, json_tcp, http);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
    fragments_created() - before
}

#[test]
fn in_a_namespace_whose_mtu_is_below_the_cameras_packet_the_stream_fits_and_nothing_fragments() {
    // This test again, alone, in a new user and network namespace (bounded in time).
    if !common::in_own_network_namespace(NETNS_TEST, 180) {
        return;
    }
    let ip = Command::new("ip")
        .args(["link", "set", "lo", "mtu", &NETNS_MTU.to_string(), "up"])
        .status()
        .expect("ip");
    assert!(ip.success(), "ip link set lo");
    let (pos, sun) = sunny_place();
    let truth = 300.0;
    let frame = sky_frame(sun, truth, PixelFormat::Mono8);
    // The camera prefers 9000-byte packets (jumbo frames), which the path cannot carry.
    let options = FakeOptions {
        packet_size: Some(9000),
        ..FakeOptions::default()
    };
    let fake =
        FakePhx050s::start_with("127.0.0.1", "MTU0001", vec![frame], &options).expect("fake");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = camera_config("MTU0001", pos);

    // Negotiated (packet_size = 0): clamped to the largest size the camera takes below the
    // MTU, 576 + 4k = 1448.
    let fragments = fragments_while(&write_config(dir.path(), &cfg), |d, json_tcp, http| {
        let connected = d.wait_log("camera connected", Duration::from_secs(20));
        assert_eq!(field(&connected, "interface"), "lo", "{connected}");
        assert_eq!(field(&connected, "path_mtu"), NETNS_MTU.to_string());
        assert_eq!(field(&connected, "packet_size"), "1448");
        let clamped = d.wait_log("clamped", Duration::from_secs(5));
        assert_eq!(field(&clamped, "negotiated"), "9000", "{clamped}");
        assert_eq!(fake.packet_size(), 1448);
        solves(json_tcp, truth);
        let body = metrics_of(http);
        assert_eq!(
            metric(&body, "skycompass_frames_incomplete_total"),
            Some(0.0)
        );
    });
    println!("clamped to 1448: {fragments} fragments");
    assert_eq!(fragments, 0, "the stream was fragmented");

    // The same camera with packet_size = 9000 configured: kept as asked, with a warning,
    // and every packet fragments. (The count above would have seen it.)
    cfg.source.camera.packet_size = 9000;
    let fragments = fragments_while(&write_config(dir.path(), &cfg), |d, json_tcp, _| {
        let warned = d.wait_log("larger than the path MTU", Duration::from_secs(20));
        assert_eq!(field(&warned, "packet_size"), "9000", "{warned}");
        let _ = att_lines(json_tcp, 5, 30);
    });
    println!("configured 9000: {fragments} fragments");
    assert!(
        fragments > 1000,
        "{fragments} fragments at 9000 bytes over MTU {NETNS_MTU}"
    );
}
