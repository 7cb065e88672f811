//! The full-resolution recording the daemon benchmarks replay, and a free loopback port.

use skycompass::recording::{FrameMeta, RecordingWriter};
use skycompass::sim::{render, Camera, Scene};
use skycompass::sun::Position;
use std::net::TcpListener;
use std::path::Path;

/// Frames of the recording.
pub const FRAMES: usize = 44;
/// Its frame rate.
pub const FPS: f64 = 22.0;

/// Where the recording is taken.
pub fn full_resolution_position() -> Position {
    Position {
        lat: 48.137,
        lon: 11.575,
        alt: 520.0,
    }
}

/// Writes `FRAMES` frames of 2448×2048 Mono8 at `FPS` to `path` (88° of sky rendered, a
/// vehicle turning right by 0.5° a frame and back, with the attitude on `/ins/imu`) and
/// returns where they were taken.
pub fn full_resolution_recording(path: &Path) -> Position {
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 46.0;
    let t0: chrono::DateTime<chrono::Utc> = "2026-06-21T07:30:00Z".parse().unwrap();
    let pos = full_resolution_position();
    let sun = skycompass::sun::sun_position(&t0, &pos, Some(Default::default())).unwrap();
    let mut w = RecordingWriter::create(path).expect("recording");
    for i in 0..FRAMES {
        let t = t0 + chrono::Duration::microseconds((i as f64 / FPS * 1e6) as i64);
        let scene = Scene {
            sun,
            // Right, then back left: the loop closes within half a degree, so a looping replay
            // is one continuous drive, tracked throughout (a jump would cost a cold solve).
            heading_deg: 20.0 + 0.5 * i.min(FRAMES - i) as f64,
            ..Scene::default()
        };
        let img = render(&scene, &cam, i as u64).expect("render");
        w.write_imu(t, scene.heading_deg, 0.0, 0.0).expect("imu");
        w.write_frame(t, &img, &FrameMeta::default())
            .expect("frame");
    }
    w.finish().expect("finish");
    pos
}

/// A loopback port nobody listens on.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// The default configuration replaying `recording` taken at `pos`, with no NMEA outputs and no
/// HTTP listener.
pub fn replay_config(recording: &Path, pos: Position) -> skycompass::config::Config {
    let mut cfg = skycompass::config::Config {
        location: Some(skycompass::config::LocationSection {
            lat: pos.lat,
            lon: pos.lon,
            alt: pos.alt,
        }),
        ..skycompass::config::Config::default()
    };
    // The documented default source is the camera.
    cfg.source.kind = skycompass::daemon_config::SourceKind::Replay;
    cfg.source.replay.path = Some(recording.to_owned());
    cfg.publish.nmea_udp.clear();
    cfg.publish.nmea_tcp = None;
    cfg.publish.http = None;
    cfg
}
