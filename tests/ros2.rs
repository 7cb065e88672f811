//! The heading on ROS 2 topics, received by an independent DDS implementation: Eclipse
//! Cyclone DDS (the `cyclonedds` PyPI package, `scripts/interop/ros2_listen.py`) subscribes to
//! `rt/…` with the ROS 2 IDL types while the real daemon replays the bundled recording.
//!
//! DDS discovers over multicast, so the test runs itself again inside a network namespace of
//! its own (`unshare -rn`, bounded by `timeout`) whose only interface, `lo`, is up with
//! multicast on: nothing leaves the namespace, and nothing of the host's DDS traffic enters.

mod common;
mod daemon_support;

use daemon_support::*;
use skycompass::config::{Config, Ros2Reliability};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A domain other than the default, so that the configured one is the one used.
const DOMAIN: u16 = 7;
const FRAME_ID: &str = "sky_camera";
const IMU_TOPIC: &str = "/skycompass/imu";
const DIAGNOSTICS_TOPIC: &str = "/diagnostics";
const ATTITUDE_STD_DEG: f64 = 0.5;

/// Runs `test` alone in a new network namespace with `lo` up and multicast on, or, when
/// already there, brings `lo` up and returns true.
fn in_own_namespace(test: &str) -> bool {
    if !common::in_own_network_namespace(test, 240) {
        return false;
    }
    for args in [
        &["link", "set", "lo", "up"][..],
        &["link", "set", "lo", "multicast", "on"],
        &["route", "add", "224.0.0.0/4", "dev", "lo"],
    ] {
        let ok = Command::new("ip").args(args).status().expect("ip");
        assert!(ok.success(), "ip {args:?}");
    }
    true
}

/// The listener, started before the daemon: it stops after `stamps` distinct Imu stamps and a
/// diagnostics array, or after `seconds`.
fn listen(py: &str, seconds: f64, stamps: usize, imu_reader: Ros2Reliability) -> Child {
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/interop/ros2_listen.py");
    let mut child = Command::new("timeout")
        .arg(format!("{}", seconds + 20.0))
        .arg(py)
        .arg(script)
        .args([
            DOMAIN.to_string(),
            IMU_TOPIC.into(),
            DIAGNOSTICS_TOPIC.into(),
            seconds.to_string(),
            stamps.to_string(),
            match imu_reader {
                Ros2Reliability::BestEffort => "best_effort".into(),
                Ros2Reliability::Reliable => "reliable".into(),
            },
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the Cyclone DDS listener");
    // Its readers exist before the daemon starts.
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    err.read_line(&mut line).expect("listener stderr");
    assert!(line.contains("ready"), "listener: {line}");
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::stderr()));
    child
}

/// What the listener received, once it has finished.
struct Samples {
    imu: Vec<serde_json::Value>,
    diagnostics: Vec<serde_json::Value>,
    /// The nodes announced on `ros_discovery_info`.
    nodes: Vec<serde_json::Value>,
}

fn samples(child: Child) -> Samples {
    let out = child.wait_with_output().expect("listener");
    assert!(out.status.success(), "listener failed: {:?}", out.status);
    let all: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("listener JSON"))
        .collect();
    let of = |topic: &str| -> Vec<serde_json::Value> {
        all.iter()
            .filter(|v| v["topic"] == topic)
            .cloned()
            .collect()
    };
    Samples {
        imu: of("imu"),
        diagnostics: of("diagnostics"),
        nodes: of("ros_discovery_info")
            .iter()
            .flat_map(|v| v["nodes"].as_array().cloned().unwrap_or_default())
            .collect(),
    }
}

fn config(max_residual_deg: Option<f64>) -> Config {
    let mut cfg = fixture_config(None, 10.0);
    let r = &mut cfg.publish.ros2;
    r.enabled = true;
    r.domain_id = DOMAIN;
    r.frame_id = FRAME_ID.into();
    r.attitude_std_deg = ATTITUDE_STD_DEG;
    r.diagnostics_period_s = 0.0;
    if let Some(m) = max_residual_deg {
        cfg.quality.max_residual_deg = m;
    }
    cfg
}

fn stamp_of(time: &str) -> i64 {
    let t: chrono::DateTime<chrono::Utc> = time.parse().expect("time");
    t.timestamp_nanos_opt().unwrap()
}

fn value<'a>(d: &'a serde_json::Value, key: &str) -> &'a str {
    d["values"][key].as_str().unwrap_or("")
}

#[test]
fn cyclone_dds_receives_the_headings_of_the_recording_as_ros_2_imu_and_diagnostics() {
    if !in_own_namespace(
        "cyclone_dds_receives_the_headings_of_the_recording_as_ros_2_imu_and_diagnostics",
    ) {
        return;
    }
    let Some(py) = common::python() else { return };
    let truth = fixture_truth();
    let dir = tempfile::tempdir().unwrap();

    // Valid headings: every frame of the recording arrives as an Imu.
    let listener = listen(&py, 60.0, truth.len(), Ros2Reliability::BestEffort);
    let started = Instant::now();
    let mut d = Daemon::start(&write_config(dir.path(), &config(None)), &[]);
    let ros2 = d.wait_log("ROS 2 node started", Duration::from_secs(20));
    assert_eq!(field(&ros2, "imu"), IMU_TOPIC, "{ros2}");
    let (_, json_tcp, _) = d.addrs();
    // The daemon's own σ of each frame, from its gpsd JSON output.
    let att = read_json_lines(
        TcpStream::connect(json_tcp).unwrap(),
        "ATT",
        2 * truth.len(),
        Duration::from_secs(30),
    );
    let Samples {
        imu,
        diagnostics: diag,
        nodes,
    } = samples(listener);
    println!(
        "{} Imu and {} diagnostics in {:.1} s",
        imu.len(),
        diag.len(),
        started.elapsed().as_secs_f64()
    );
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());

    // The node announces itself as ROS 2 nodes do, with its writers.
    assert!(
        nodes.iter().any(|n| n["namespace"] == "/skycompass"
            && n["name"] == "skycompass"
            && n["writers"].as_u64() >= Some(2)),
        "ros_discovery_info: {nodes:?}"
    );
    let std_at = |stamp: i64| {
        att.iter()
            .find(|a| stamp_of(a["time"].as_str().unwrap()) == stamp)
            .and_then(|a| a["heading_std"].as_f64())
    };
    for row in &truth {
        let stamp = stamp_of(&row.time);
        let m = imu
            .iter()
            .find(|m| m["stamp_ns"].as_i64() == Some(stamp))
            .unwrap_or_else(|| panic!("no Imu stamped {}", row.time));
        assert_eq!(m["frame_id"], FRAME_ID);
        let q: Vec<f64> = serde_json::from_value(m["q"].clone()).unwrap();
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-9, "{q:?}");
        // ENU yaw from the quaternion, back to a true heading (clockwise from north).
        let yaw = (2.0 * (q[3] * q[2] + q[0] * q[1]))
            .atan2(1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))
            .to_degrees();
        let heading = (90.0 - yaw).rem_euclid(360.0);
        let err = skycompass::angles::heading_diff_deg(heading, row.heading_deg);
        assert!(
            err.abs() < 0.3,
            "{}: {heading}° against {}°",
            row.time,
            row.heading_deg
        );
        // Level vehicle: no roll or pitch in the orientation.
        assert!(q[0].abs() < 1e-6 && q[1].abs() < 1e-6, "{q:?}");
        let cov: Vec<f64> = serde_json::from_value(m["orientation_covariance"].clone()).unwrap();
        let sigma = std_at(stamp).unwrap_or_else(|| panic!("no ATT at {}", row.time));
        let yaw_std = cov[8].sqrt().to_degrees();
        assert!(
            (yaw_std - sigma).abs() <= 1e-4 + 1e-3 * sigma,
            "{}: yaw σ {yaw_std}° against the fit's {sigma}°",
            row.time
        );
        // The recording's attitude levels the frames: roll and pitch carry its σ.
        let tilt_var = ATTITUDE_STD_DEG.to_radians().powi(2);
        assert!((cov[0] - tilt_var).abs() < 1e-12 && (cov[4] - tilt_var).abs() < 1e-12);
        for i in [1, 2, 3, 5, 6, 7] {
            assert_eq!(cov[i], 0.0, "{cov:?}");
        }
        assert_eq!(m["angular_velocity_covariance"][0], -1.0);
        assert_eq!(m["linear_acceleration_covariance"][0], -1.0);
    }
    let ok: Vec<_> = diag.iter().filter(|d| d["level"] == 0).collect();
    assert!(ok.len() >= truth.len(), "{} OK diagnostics", ok.len());
    for d in &ok {
        assert_eq!(d["message"], "heading valid");
        assert_eq!(d["name"], "skycompass: heading");
        assert_eq!(value(d, "status"), "valid");
        assert_eq!(value(d, "source_state"), "streaming");
        let units: usize = value(d, "units_used").parse().unwrap();
        assert!(units >= 200, "{d}");
        let sigma: f64 = value(d, "heading_std_deg").parse().unwrap();
        assert!(sigma > 0.0 && sigma < 1.0, "{d}");
    }
    // The replay runs at 10 frames/s: the last diagnostics say so.
    let rate: f64 = value(ok.last().unwrap(), "frame_rate_hz").parse().unwrap();
    assert!((rate - 10.0).abs() < 2.0, "frame rate {rate}");

    // Status V (every fit refused by an impossible residual limit): no Imu at all, and the
    // diagnostics say why.
    let listener = listen(&py, 8.0, 1, Ros2Reliability::BestEffort);
    let mut d = Daemon::start(&write_config(dir.path(), &config(Some(0.01))), &[]);
    d.wait_log("ROS 2 node started", Duration::from_secs(20));
    let Samples {
        imu,
        diagnostics: diag,
        ..
    } = samples(listener);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
    assert!(imu.is_empty(), "{} Imu published with status V", imu.len());
    assert!(diag.len() >= 10, "{} diagnostics", diag.len());
    for d in &diag {
        assert_eq!(d["level"], 2, "{d}");
        let message = d["message"].as_str().unwrap();
        assert!(
            // Refused by the fit, or waiting for the next cold search after one that found
            // no fit.
            message.starts_with("no valid heading:")
                && (message.contains("residual") || message.contains("lost:")),
            "{message}"
        );
        assert_eq!(value(d, "status"), "invalid");
        assert_eq!(value(d, "heading_deg"), "");
    }

    // reliability = "reliable": a reliable reader, which a best-effort writer would not
    // match, receives every frame.
    let listener = listen(&py, 40.0, truth.len(), Ros2Reliability::Reliable);
    let mut cfg = config(None);
    cfg.publish.ros2.reliability = Ros2Reliability::Reliable;
    let mut d = Daemon::start(&write_config(dir.path(), &cfg), &[]);
    d.wait_log("ROS 2 node started", Duration::from_secs(20));
    let Samples { imu, .. } = samples(listener);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{}", d.log_text());
    for row in &truth {
        let stamp = stamp_of(&row.time);
        assert!(
            imu.iter().any(|m| m["stamp_ns"].as_i64() == Some(stamp)),
            "reliable: no Imu stamped {}",
            row.time
        );
    }
}
