//! The whole daemon on a full-resolution recording (2448×2048 Mono8, 88° FOV, a vehicle turning
//! right and back left, so that the looping replay is one continuous drive): replayed as fast
//! as possible (frames/s and CPU per frame) and at its recorded 22 fps (CPU use of the process,
//! and frame-to-publish latency p50/p99 from the published JSON). Not a timed test: run with
//! `cargo bench --bench daemon`; the numbers are printed.

use skycompass::config::Config;
use skycompass::daemon::{run, Control};
use skycompass::daemon_config::ReplaySpeed;
use std::io::BufRead;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;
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

fn main() {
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
    // Returns the summary, the wall and CPU seconds of the whole run, and the CPU share of one
    // core in steady state (from 2 s after the start, once the unit table is built and the
    // first cold solve done, to the stop request).
    let timed = |cfg: Config, secs: f64| {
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
    };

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
}
