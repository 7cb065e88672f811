//! GigE Vision acquisition at 2448×2048 Mono8 over loopback: the simulated PHX050S-P streams
//! simulator frames at 22 fps to the camera source behind the real pipeline, whose consumer
//! releases every frame at once (the engine is benchmarked on its own). Reports sustained
//! frames/s, frames lost by the daemon (queue drops, incomplete frames, gaps in the camera's
//! frame ids) and the CPU of the acquisition thread per frame and as a share of one core, with
//! aravis's own stream receive thread beside it (its user-space packet handling; the kernel's
//! network receive is in neither). Not a timed test: `cargo bench --bench camera`.

use skycompass::daemon_config::{CameraSection, ExposureMode};
use skycompass::metrics::Metrics;
use skycompass::pipeline::{start_acquisition, Message};
use skycompass::sim::{render, Camera, Scene};
use skycompass::source::camera::fake::FakePhx050s;
use skycompass::source::camera::gige::CameraSource;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// CPU time of this process's threads named `name` (as in /proc/self/task/*/comm), seconds,
/// from the scheduler's nanosecond accounting.
fn thread_cpu(name: &str) -> f64 {
    let mut total = 0.0;
    if let Ok(tasks) = std::fs::read_dir("/proc/self/task") {
        for t in tasks.flatten() {
            let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
            if comm.trim() != name {
                continue;
            }
            let sched = std::fs::read_to_string(t.path().join("schedstat")).unwrap_or_default();
            if let Some(ns) = sched
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<f64>().ok())
            {
                total += ns * 1e-9;
            }
        }
    }
    total
}

fn run(seconds: f64, fps: f64, frames: Vec<skycompass::pixel::RawImage>) {
    let fake = FakePhx050s::start("127.0.0.1", "BENCH01", frames).expect("simulated camera");
    let cfg = CameraSection {
        device: "BENCH01".into(),
        // The default: the daemon's auto-exposure runs on every frame (the simulated camera
        // ignores the exposure it is given, so it never settles and always measures).
        exposure_mode: ExposureMode::Auto,
        frame_rate_hz: fps,
        ..CameraSection::default()
    };
    let metrics = Arc::new(Metrics::new());
    let acq = start_acquisition(Box::new(CameraSource::new(cfg)), 4, 0, metrics.clone())
        .expect("acquisition");
    // Warm up: the first frames include connection and stream start.
    let warm = Instant::now() + Duration::from_secs(2);
    let mut ids: Vec<u64> = Vec::new();
    let (mut a0, mut s0, mut t0) = (0.0, 0.0, Instant::now());
    let mut measuring = false;
    let end = Instant::now() + Duration::from_secs_f64(2.0 + seconds);
    while Instant::now() < end {
        match acq.frames.recv_timeout(Duration::from_millis(200)) {
            Ok(Message::Frame(f)) => {
                if !measuring && Instant::now() >= warm {
                    measuring = true;
                    a0 = thread_cpu("acquisition");
                    s0 = thread_cpu("arv_gv_stream");
                    t0 = Instant::now();
                }
                if measuring {
                    ids.push(f.device_frame_id.unwrap_or(0));
                }
                acq.returns.give_back(f);
            }
            Ok(Message::End(r)) => panic!("stream ended: {r:?}"),
            Err(_) => {}
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let acq_cpu = thread_cpu("acquisition") - a0;
    let stream_cpu = thread_cpu("arv_gv_stream") - s0;
    let n = ids.len() as f64;
    // Frames the device sent in the window, from its frame counter: the 16-bit GVSP block id,
    // which skips 0 when it wraps.
    let gaps: u64 = ids
        .windows(2)
        .map(|w| {
            let d = w[1].wrapping_sub(w[0]) & 0xffff;
            if w[1] < w[0] {
                d.saturating_sub(1)
            } else {
                d
            }
        })
        .map(|d| d.saturating_sub(1))
        .sum();
    let expected = n + gaps as f64;
    let body = metrics.render();
    let value = |name: &str| {
        body.lines()
            .find_map(|l| l.strip_prefix(name).and_then(|r| r.strip_prefix(' ')))
            .and_then(|v| v.trim().parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    println!(
        "camera {fps:.0} fps requested, {seconds:.0} s: {:.2} frames/s received ({n} frames of {} the device counted, {} served in all)",
        n / wall,
        expected,
        fake.frames_served()
    );
    println!(
        "  lost by the daemon: dropped {} · incomplete {}",
        value("skycompass_frames_dropped_total"),
        value("skycompass_frames_incomplete_total")
    );
    println!(
        "  acquisition thread: {:.3} ms CPU/frame, {:.2} % of one core",
        acq_cpu / n * 1e3,
        acq_cpu / wall * 100.0
    );
    println!(
        "  aravis stream thread (packet reassembly): {:.3} ms CPU/frame, {:.2} % of one core",
        stream_cpu / n * 1e3,
        stream_cpu / wall * 100.0
    );
    acq.join();
    drop(fake);
}

fn main() {
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 46.0;
    let frames: Vec<_> = (0..4)
        .map(|i| {
            let scene = Scene {
                heading_deg: 10.0 * f64::from(i),
                ..Scene::default()
            };
            render(&scene, &cam, u64::from(i as u32)).expect("render")
        })
        .collect();
    let seconds = std::env::var("SKYCOMPASS_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    run(seconds, 22.0, frames);
}
