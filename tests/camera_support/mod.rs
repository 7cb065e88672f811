//! What the camera tests share: a sunny place now, full-resolution sky frames, a daemon
//! configuration for a camera on loopback, and readers of its output.
#![allow(dead_code)]

use crate::daemon_support::*;
use skycompass::config::{Config, LocationSection};
use skycompass::daemon_config::{ExposureMode, LogFormat, SourceKind};
use skycompass::pixel::{PixelFormat, RawImage};
use skycompass::sim::{render, Camera, Scene};
use skycompass::sun::{sun_position, Position};
use std::net::TcpStream;
use std::sync::Mutex;
use std::time::Duration;

pub static GIGE: Mutex<()> = Mutex::new(());

pub fn gige_lock() -> std::sync::MutexGuard<'static, ()> {
    GIGE.lock().unwrap_or_else(|p| p.into_inner())
}

/// A place where the sun stands 30°–50° high now (the daemon takes the sun from the host
/// clock, as on a vehicle), and the sun there in a minute.
pub fn sunny_place() -> (Position, skycompass::sun::SunAngles) {
    let t = chrono::Utc::now() + chrono::Duration::seconds(30);
    for lat in [30.0, 0.0, -30.0, 50.0, -50.0] {
        for i in 0..72 {
            let pos = Position {
                lat,
                lon: -180.0 + 5.0 * f64::from(i),
                alt: 0.0,
            };
            let sun = sun_position(&t, &pos, Some(Default::default())).expect("sun");
            let az_off_meridian = (sun.azimuth_deg - 180.0).abs().min(sun.azimuth_deg.abs());
            if (30.0..50.0).contains(&sun.elevation_deg) && az_off_meridian > 20.0 {
                return (pos, sun);
            }
        }
    }
    panic!("no place with the sun 30°–50° high");
}

/// A full-resolution PHX050S-P frame of a sky with the vehicle at `heading_deg`.
pub fn sky_frame(
    sun: skycompass::sun::SunAngles,
    heading_deg: f64,
    format: PixelFormat,
) -> RawImage {
    let mut cam = Camera::phx050s(1);
    cam.format = format;
    cam.render_limit_deg = 46.0;
    let scene = Scene {
        sun,
        heading_deg,
        ..Scene::default()
    };
    render(&scene, &cam, 7).expect("render")
}

pub fn camera_config(serial: &str, pos: Position) -> Config {
    let mut cfg = Config::default();
    cfg.source.kind = SourceKind::Camera;
    cfg.source.camera.device = serial.into();
    cfg.source.camera.exposure_mode = ExposureMode::Fixed;
    cfg.source.camera.frame_timeout_s = 1.0;
    cfg.source.camera.reconnect_backoff_s = [0.2, 1.0];
    cfg.location = Some(LocationSection {
        lat: pos.lat,
        lon: pos.lon,
        alt: 0.0,
    });
    cfg.publish.nmea_udp = Vec::new();
    let any = Some(([127, 0, 0, 1], 0).into());
    (cfg.publish.nmea_tcp, cfg.publish.json_tcp, cfg.publish.http) = (any, any, any);
    cfg.logging.format = LogFormat::Json;
    cfg
}

pub fn metrics_of(http: std::net::SocketAddr) -> String {
    let (code, body) = http_get(http, "/metrics");
    assert_eq!(code, 200);
    body
}

/// ATT lines from the daemon's JSON listener: `n` of them, or what came within `secs`.
pub fn att_lines(json_tcp: std::net::SocketAddr, n: usize, secs: u64) -> Vec<serde_json::Value> {
    read_json_lines(
        TcpStream::connect(json_tcp).unwrap(),
        "ATT",
        n,
        Duration::from_secs(secs),
    )
}

pub fn valid_headings(att: &[serde_json::Value]) -> Vec<f64> {
    att.iter()
        .filter(|a| a["status"] == "valid")
        .filter_map(|a| a["heading"].as_f64())
        .collect()
}

pub fn worst_error(headings: &[f64], truth: f64) -> f64 {
    headings
        .iter()
        .map(|h| skycompass::angles::heading_diff_deg(*h, truth).abs())
        .fold(0.0, f64::max)
}
