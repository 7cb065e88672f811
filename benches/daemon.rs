//! The whole daemon on a full-resolution recording (2448×2048 Mono8, 88° FOV, a vehicle turning
//! right and back left, so that the looping replay is one continuous drive): replayed as fast
//! as possible (frames/s and CPU per frame) and at its recorded 22 fps (CPU use of the process,
//! and frame-to-publish latency p50/p99 from the published JSON). With the `ros2` feature, then
//! the CPU at 22 fps without ROS 2, with ROS 2 publishing and with ROS 2 and the status page
//! watched, alternating in one session, in a network
//! namespace of the benchmark's own (DDS discovery stays on its `lo`) with a Cyclone DDS
//! subscriber (`SKYCOMPASS_PYTHON`, as in the tests) taking every Imu in a process of its own.
//! Not a timed test: run with `cargo bench --bench daemon`; the numbers are printed.

use skycompass::config::Config;
use skycompass::daemon::{run, Control};
use skycompass::daemon_config::ReplaySpeed;
use std::io::BufRead;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;
#[cfg(feature = "ros2")]
use common::full_resolution_position;
use common::{free_port, full_resolution_recording, replay_config, FPS, FRAMES};

/// User + system CPU seconds of this process (USER_HZ is 100 in /proc on Linux).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Set, with the recording's path, in the copy of the benchmark that runs in the namespace.
#[cfg(feature = "ros2")]
const ROS2_CHILD: &str = "SKYCOMPASS_BENCH_ROS2_RECORDING";

/// Returns the summary, the wall and CPU seconds of the whole run, and the CPU share of one
/// core in steady state (from 2 s after the start, once the unit table is built and the first
/// cold solve done, to the stop request).
fn timed(cfg: Config, secs: f64) -> (skycompass::daemon::RunSummary, f64, f64, f64) {
    let control = Arc::new(Control::default());
    let stopper = {
        let c = control.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(2));
            let (c1, w1) = (cpu_seconds(), Instant::now());
            std::thread::sleep(Duration::from_secs_f64(secs - 2.0));
            let steady = (cpu_seconds() - c1) / w1.elapsed().as_secs_f64();
            c.stop.store(true, std::sync::atomic::Ordering::SeqCst);
            steady
        })
    };
    let (c0, w0) = (cpu_seconds(), Instant::now());
    let hooks = skycompass::daemon::Hooks {
        ready: &|| {},
        alive: &|| {},
        status: &|_| {},
    };
    let s = run(cfg, None, &Default::default(), control, &hooks).expect("run");
    let (wall, cpu) = (w0.elapsed().as_secs_f64(), cpu_seconds() - c0);
    let steady = stopper.join().expect("stopper");
    (s, wall, cpu, steady)
}

/// CPU at 22 fps without and with ROS 2 publishing, three runs each, alternating; run inside
/// the namespace.
#[cfg(feature = "ros2")]
fn ros2_cpu(rec: &std::path::Path) {
    for args in [
        &["link", "set", "lo", "up"][..],
        &["link", "set", "lo", "multicast", "on"],
        &["route", "add", "224.0.0.0/4", "dev", "lo"],
    ] {
        let ok = std::process::Command::new("ip").args(args).status();
        assert!(ok.is_ok_and(|s| s.success()), "ip {args:?}");
    }
    let pos = full_resolution_position();
    let mut cfg = replay_config(rec, pos);
    cfg.source.replay.looping = true;
    cfg.source.replay.speed = ReplaySpeed::Recorded;
    cfg.publish.json_tcp = None;
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/interop/ros2_listen.py");
    let listener = std::env::var("SKYCOMPASS_PYTHON").ok().map(|py| {
        std::process::Command::new("timeout")
            .args(["200", &py])
            .arg(script)
            .args(["0", "/skycompass/imu", "/diagnostics", "150", "1000000"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("Cyclone DDS listener")
    });
    let (mut without, mut with, mut watched, mut published) =
        (Vec::new(), Vec::new(), Vec::new(), 0);
    let port = free_port();
    cfg.publish.http = Some(([127, 0, 0, 1], port).into());
    for _ in 0..3 {
        cfg.publish.ros2.enabled = false;
        without.push(100.0 * timed(cfg.clone(), 12.0).3);
        cfg.publish.ros2.enabled = true;
        let (s, _, _, steady) = timed(cfg.clone(), 12.0);
        with.push(100.0 * steady);
        published += s.solved;
        // ROS 2 publishing and a status page open: what the page asks for, at its pace.
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let viewer = {
            let stop = stop.clone();
            std::thread::spawn(move || watch_status_page(port, &stop))
        };
        watched.push(100.0 * timed(cfg.clone(), 12.0).3);
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
        let images = viewer.join().expect("viewer");
        assert!(images > 0, "the status page got no image");
    }
    let received = listener.map(|l| {
        // `timeout` passes the TERM on to the listener, whose lines are already written.
        let _ = std::process::Command::new("kill")
            .arg(l.id().to_string())
            .status();
        let out = l.wait_with_output().expect("listener");
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter(|l| l.contains("\"imu\""))
            .count()
    });
    let runs = |v: &[f64]| {
        v.iter()
            .map(|v| (v * 10.0).round() / 10.0)
            .collect::<Vec<_>>()
    };
    println!(
        "replay at {FPS} fps, CPU in steady state: without ROS 2 median {:.1} % (runs {:?}), with ROS 2 publishing median {:.1} % (runs {:?}), with ROS 2 and the status page watched median {:.1} % (runs {:?}); the Cyclone DDS subscriber took {} of the {published} Imu",
        percentile(&mut without.clone(), 0.5),
        runs(&without),
        percentile(&mut with.clone(), 0.5),
        runs(&with),
        percentile(&mut watched.clone(), 0.5),
        runs(&watched),
        received.map_or("no (SKYCOMPASS_PYTHON not set)".to_string(), |n| n.to_string()),
    );
}

/// A status page held open on `port` until `stop`: `/live.json` every 400 ms and the three
/// images whenever it names new ones, as the page does; returns the images fetched.
#[cfg(feature = "ros2")]
fn watch_status_page(port: u16, stop: &std::sync::atomic::AtomicBool) -> usize {
    use std::io::{Read, Write};
    let get = |path: &str| -> Option<Vec<u8>> {
        let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
        )
        .ok()?;
        let mut body = Vec::new();
        s.read_to_end(&mut body).ok()?;
        Some(body)
    };
    let (mut images, mut last) = (0, String::new());
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        if let Some(reply) = get("/live.json") {
            let text = String::from_utf8_lossy(&reply);
            let seq = text
                .split_once("\"images\"")
                .map(|(_, rest)| rest.chars().take(40).collect::<String>())
                .unwrap_or_default();
            if !seq.is_empty() && seq != last {
                last = seq;
                for image in ["/live/aop.png", "/live/dop.png", "/live/residual.png"] {
                    if get(image).is_some_and(|r| r.starts_with(b"HTTP/1.1 200")) {
                        images += 1;
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(400));
    }
    images
}

fn main() {
    #[cfg(feature = "ros2")]
    if let Some(rec) = std::env::var_os(ROS2_CHILD) {
        ros2_cpu(std::path::Path::new(&rec));
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let rec = dir.path().join("full.mcap");
    let pos = full_resolution_recording(&rec);
    let size = std::fs::metadata(&rec).map(|m| m.len()).unwrap_or(0);
    println!(
        "recording: {FRAMES} frames 2448×2048 Mono8 at {FPS} fps, {:.1} MB",
        size as f64 / 1e6
    );

    let mut cfg = replay_config(&rec, pos);

    // Steady state: the recording loops and the run is stopped after a fixed time, so that
    // start-up (unit table, first cold solve) is spread over hundreds of frames.
    cfg.source.replay.looping = true;

    // 1. As fast as possible.
    cfg.source.replay.speed = ReplaySpeed::Fast;
    cfg.publish.json_tcp = None;
    let (mut rates, mut cpus) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        let (s, wall, cpu, _) = timed(cfg.clone(), 4.0);
        assert_eq!(s.frames, s.solved);
        rates.push(s.frames as f64 / wall);
        cpus.push(cpu / s.frames as f64 * 1e3);
    }
    println!(
        "replay as fast as possible: median {:.0} frames/s (runs {:?}), CPU {:.2} ms per frame (both threads and the recording's decompression)",
        percentile(&mut rates.clone(), 0.5),
        rates.iter().map(|r| r.round()).collect::<Vec<_>>(),
        percentile(&mut cpus, 0.5)
    );

    // 2. At the recorded 22 fps, with a JSON client reading the latency of every frame.
    cfg.source.replay.speed = ReplaySpeed::Recorded;
    let port = free_port();
    cfg.publish.json_tcp = Some(([127, 0, 0, 1], port).into());
    let client = std::thread::spawn(move || {
        let deadline = Instant::now() + Duration::from_secs(10);
        let stream = loop {
            if let Ok(mut s) = TcpStream::connect(("127.0.0.1", port)) {
                // The gpsd protocol: nothing but VERSION until the client watches.
                use std::io::Write;
                let _ = s.write_all(b"?WATCH={\"enable\":true,\"json\":true};\n");
                break s;
            }
            assert!(Instant::now() < deadline, "no JSON listener");
            std::thread::sleep(Duration::from_millis(5));
        };
        let mut lat = Vec::new();
        for line in std::io::BufReader::new(stream)
            .lines()
            .map_while(Result::ok)
        {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                if let Some(l) = v["latency"].as_f64() {
                    lat.push(l * 1e3);
                }
            }
        }
        lat
    });
    let (s, wall, cpu, steady) = timed(cfg, 12.0);
    let mut lat = client.join().expect("client");
    println!(
        "replay at {FPS} fps: {} frames in {wall:.2} s, CPU {:.1} % of one core in steady state ({:.1} % over the whole run, start-up included), latency p50 {:.2} ms, p99 {:.2} ms ({} frames measured, the first a cold solve)",
        s.frames,
        100.0 * steady,
        100.0 * cpu / wall,
        percentile(&mut lat, 0.5),
        percentile(&mut lat, 0.99),
        lat.len()
    );

    // 3. The same without and with ROS 2, in a network namespace of its own (bounded in time).
    #[cfg(feature = "ros2")]
    {
        let exe = std::env::current_exe().expect("benchmark executable");
        let status = std::process::Command::new("timeout")
            .args(["300", "unshare", "-rn", "--"])
            .arg(exe)
            .arg("--bench")
            .env(ROS2_CHILD, &rec)
            .status()
            .expect("timeout/unshare");
        assert!(status.success(), "the ROS 2 comparison failed: {status}");
    }
}
