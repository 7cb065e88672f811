//! The whole daemon on a full-resolution recording (2448×2048 Mono8, 88° FOV, a vehicle turning
//! right and back left, so that the looping replay is one continuous drive): replayed as fast
//! as possible (frames/s and CPU per frame) and at its recorded 22 fps (CPU use of the process,
//! and frame-to-publish latency p50/p99 from the published JSON).
//!
//! With the `ros2` feature, part 3: the CPU at 22 fps of the daemon without and with ROS 2
//! publishing and the live view watched, in a network namespace of the benchmark's own (DDS
//! discovery stays on its `lo`). Five variants (no HTTP listener and no ROS 2; the live view
//! on, unwatched; and ROS 2 publishing; and a Cyclone DDS subscriber; and the status page
//! watched) alternate, in a rotating order, for `SKYCOMPASS_BENCH_REPS` rounds (default 5) of
//! `SKYCOMPASS_BENCH_WINDOW_S` seconds of steady state each (default 3, after
//! `SKYCOMPASS_BENCH_WARMUP_S`, default 3, of start-up and DDS discovery). The CPU time is the
//! process's own (user + system from `getrusage`, all threads); the Cyclone DDS subscriber
//! (`SKYCOMPASS_PYTHON`, as in the tests), the status-page viewer and a gpsd JSON client (in
//! every variant: its ATT objects say which frames got an Imu) each run in a process of their
//! own and do not enter it. Every figure is a median over the rounds with its range, and every
//! rise the median of the rounds' own differences (the variants of one round run seconds
//! apart, under the same load). The subscriber's deliveries are counted against the Imu sent
//! in steady state. `SKYCOMPASS_BENCH_ONLY=ros2` runs part 3 alone (about 3 minutes).
//!
//! Not a timed test: run with `cargo bench --bench daemon`; the numbers are printed.

use skycompass::config::Config;
use skycompass::daemon::{run, Control};
use skycompass::daemon_config::ReplaySpeed;
use std::io::BufRead;
use std::net::TcpStream;
use std::sync::atomic::{AtomicU64, Ordering::SeqCst};
use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;
#[cfg(feature = "ros2")]
use common::full_resolution_position;
use common::{free_port, full_resolution_recording, replay_config, FPS, FRAMES};

/// User + system CPU seconds of this process, all threads (microsecond resolution).
fn cpu_seconds() -> f64 {
    // SAFETY: an all-zero `rusage` is a valid value of the plain C struct getrusage fills.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage writes only the struct it is given a pointer to.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Set, with the recording's path, in the copy of the benchmark that runs in the namespace.
#[cfg(feature = "ros2")]
const ROS2_CHILD: &str = "SKYCOMPASS_BENCH_ROS2_RECORDING";
/// Set, with the HTTP port, in the copy of the benchmark that watches the status page.
#[cfg(feature = "ros2")]
const VIEWER_CHILD: &str = "SKYCOMPASS_BENCH_VIEWER";
/// Set, with the gpsd JSON port, in the copy of the benchmark that reads which frames were
/// sent as Imu.
#[cfg(feature = "ros2")]
const JSON_CHILD: &str = "SKYCOMPASS_BENCH_JSON";

/// Start-up left out of the steady state: the unit table and the first cold solve.
const WARMUP: Duration = Duration::from_secs(2);

/// One run of the daemon.
struct Run {
    summary: skycompass::daemon::RunSummary,
    /// Wall and CPU seconds of the whole run.
    wall: f64,
    cpu: f64,
    /// Wall and CPU seconds, and frames processed, in steady state (from [`WARMUP`] after the
    /// start to the stop request).
    steady_wall: f64,
    steady_cpu: f64,
    steady_frames: u64,
    /// When the run started, and its steady state's start and end (part 3's).
    #[cfg_attr(not(feature = "ros2"), allow(dead_code))]
    started: Instant,
    #[cfg_attr(not(feature = "ros2"), allow(dead_code))]
    steady: (Instant, Instant),
}

impl Run {
    /// CPU share of one core in steady state, percent.
    fn cpu_percent(&self) -> f64 {
        100.0 * self.steady_cpu / self.steady_wall
    }

    /// CPU milliseconds per frame in steady state.
    fn ms_per_frame(&self) -> f64 {
        1e3 * self.steady_cpu / self.steady_frames.max(1) as f64
    }
}

/// Runs the daemon for `warmup` + `window`.
fn timed(cfg: Config, warmup: Duration, window: Duration) -> Run {
    let control = Arc::new(Control::default());
    // Once a frame (and at least every 250 ms without one): counts the frames.
    let loops = Arc::new(AtomicU64::new(0));
    let stopper = {
        let (c, loops) = (control.clone(), loops.clone());
        std::thread::spawn(move || {
            std::thread::sleep(warmup);
            let (c1, w1, f1) = (cpu_seconds(), Instant::now(), loops.load(SeqCst));
            std::thread::sleep(window);
            let steady = (
                w1.elapsed().as_secs_f64(),
                cpu_seconds() - c1,
                loops.load(SeqCst) - f1,
                (w1, Instant::now()),
            );
            c.stop.store(true, SeqCst);
            steady
        })
    };
    let (c0, w0) = (cpu_seconds(), Instant::now());
    let alive = {
        let loops = loops.clone();
        move || {
            loops.fetch_add(1, SeqCst);
        }
    };
    let hooks = skycompass::daemon::Hooks {
        ready: &|| {},
        alive: &alive,
        status: &|_| {},
    };
    let summary = run(cfg, None, &Default::default(), control, &hooks).expect("run");
    let (wall, cpu) = (w0.elapsed().as_secs_f64(), cpu_seconds() - c0);
    let (steady_wall, steady_cpu, steady_frames, steady) = stopper.join().expect("stopper");
    Run {
        summary,
        wall,
        cpu,
        steady_wall,
        steady_cpu,
        steady_frames,
        started: w0,
        steady,
    }
}

/// What part 3 compares.
#[cfg(feature = "ros2")]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Variant {
    /// No HTTP listener, no ROS 2.
    Bare,
    /// The HTTP listener (the live view) on, nobody watching; no ROS 2.
    Unwatched,
    /// And ROS 2 publishing, no DDS reader in the domain.
    Ros2Alone,
    /// And a Cyclone DDS subscriber taking every Imu.
    Ros2Heard,
    /// And the status page watched.
    Ros2Watched,
}

#[cfg(feature = "ros2")]
impl Variant {
    const ALL: [Variant; 5] = [
        Variant::Bare,
        Variant::Unwatched,
        Variant::Ros2Alone,
        Variant::Ros2Heard,
        Variant::Ros2Watched,
    ];

    fn label(self) -> &'static str {
        match self {
            Variant::Bare => "neither (no HTTP listener, no ROS 2)",
            Variant::Unwatched => "live view on, nobody watching",
            Variant::Ros2Alone => "+ ROS 2 publishing, no subscriber",
            Variant::Ros2Heard => "+ a Cyclone DDS subscriber",
            Variant::Ros2Watched => "+ the status page watched",
        }
    }
}

/// A Cyclone DDS subscriber in a process of its own, whose Imu stamps a thread collects as
/// they arrive (the pipe is read all along: a full pipe would stall the subscriber).
#[cfg(feature = "ros2")]
struct Subscriber {
    child: std::process::Child,
    stamps: std::thread::JoinHandle<Vec<(Instant, i64)>>,
}

#[cfg(feature = "ros2")]
impl Subscriber {
    /// Started, with its readers created, or None without `SKYCOMPASS_PYTHON`.
    fn start(seconds: f64) -> Option<Self> {
        let py = std::env::var("SKYCOMPASS_PYTHON").ok()?;
        let script =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/interop/ros2_listen.py");
        let mut child = std::process::Command::new(py)
            .arg(script)
            .args(["0", "/skycompass/imu", "/diagnostics"])
            .arg(format!("{seconds}"))
            .arg("1000000000")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("Cyclone DDS subscriber");
        let mut err = std::io::BufReader::new(child.stderr.take().expect("stderr"));
        let mut line = String::new();
        err.read_line(&mut line).expect("subscriber stderr");
        assert!(line.contains("ready"), "subscriber: {line}");
        std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
        let out = child.stdout.take().expect("stdout");
        let stamps = std::thread::spawn(move || {
            let mut seen = Vec::new();
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                    if v["topic"] == "imu" {
                        seen.extend(v["stamp_ns"].as_i64().map(|s| (Instant::now(), s)));
                    }
                }
            }
            seen
        });
        Some(Self { child, stamps })
    }

    /// The Imu received, with their arrival times.
    fn stop(mut self) -> Vec<(Instant, i64)> {
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.stamps.join().unwrap_or_default()
    }
}

/// A gpsd JSON client in a process of its own (this benchmark again, [`JSON_CHILD`]): the
/// capture times (milliseconds) of the frames the ATT objects say got an Imu (a valid heading
/// whose half-turn choice is safe), with their arrival times, collected as they arrive.
#[cfg(feature = "ros2")]
struct JsonClient {
    child: std::process::Child,
    sent: std::thread::JoinHandle<Vec<(Instant, i64)>>,
}

#[cfg(feature = "ros2")]
impl JsonClient {
    fn start(port: u16) -> Self {
        let exe = std::env::current_exe().expect("benchmark executable");
        let mut child = std::process::Command::new(exe)
            .arg("--bench")
            .env(JSON_CHILD, port.to_string())
            .env_remove(ROS2_CHILD)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("JSON client");
        let out = child.stdout.take().expect("stdout");
        let sent = std::thread::spawn(move || {
            std::io::BufReader::new(out)
                .lines()
                .map_while(Result::ok)
                .filter_map(|l| l.trim().parse().ok().map(|ms| (Instant::now(), ms)))
                .collect()
        });
        Self { child, sent }
    }

    /// Once the daemon has stopped (the client ends with the connection).
    fn stop(mut self) -> Vec<(Instant, i64)> {
        let _ = self.child.wait();
        self.sent.join().unwrap_or_default()
    }
}

/// The JSON client's process: prints the capture time (ms) of every ATT object that had an
/// Imu sent, until the daemon closes the connection.
#[cfg(feature = "ros2")]
fn read_json_output(port: u16) {
    use std::io::Write;
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut stream = loop {
        if let Ok(s) = TcpStream::connect(("127.0.0.1", port)) {
            break s;
        }
        if Instant::now() > deadline {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let _ = stream.write_all(b"?WATCH={\"enable\":true,\"json\":true};\n");
    let mut out = std::io::stdout().lock();
    for line in std::io::BufReader::new(stream)
        .lines()
        .map_while(Result::ok)
    {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
            continue;
        };
        if v["class"] == "ATT" && v["status"] == "valid" && v["ambiguity_resolved"] == true {
            let t = v["time"]
                .as_str()
                .and_then(|t| t.parse::<chrono::DateTime<chrono::Utc>>().ok());
            if let Some(t) = t {
                let _ = writeln!(out, "{}", t.timestamp_millis());
                let _ = out.flush();
            }
        }
    }
}

/// A status page watched from a process of its own (this benchmark again, [`VIEWER_CHILD`]),
/// until its standard input closes.
#[cfg(feature = "ros2")]
struct Viewer(std::process::Child);

#[cfg(feature = "ros2")]
impl Viewer {
    fn start(port: u16) -> Self {
        let exe = std::env::current_exe().expect("benchmark executable");
        Self(
            std::process::Command::new(exe)
                .arg("--bench")
                .env(VIEWER_CHILD, port.to_string())
                .env_remove(ROS2_CHILD)
                .stdin(std::process::Stdio::piped())
                .stdout(std::process::Stdio::piped())
                .spawn()
                .expect("viewer"),
        )
    }

    /// Images the viewer fetched.
    fn stop(mut self) -> usize {
        drop(self.0.stdin.take());
        let out = self.0.wait_with_output().expect("viewer");
        String::from_utf8_lossy(&out.stdout)
            .trim()
            .parse()
            .unwrap_or(0)
    }
}

/// The value of a numeric environment variable, or `default`.
#[cfg(feature = "ros2")]
fn env_or(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|v: &f64| v.is_finite() && *v > 0.0)
        .unwrap_or(default)
}

/// Median and range of `v`, rounded to `digits`.
#[cfg(feature = "ros2")]
fn spread(v: &[f64], digits: usize) -> String {
    let mut s = v.to_vec();
    let median = percentile(&mut s, 0.5);
    format!(
        "{median:.digits$} ({:.digits$} … {:.digits$})",
        s[0],
        s[s.len() - 1]
    )
}

/// Part 3, run inside the namespace.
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
    let reps = env_or("SKYCOMPASS_BENCH_REPS", 5.0).round() as usize;
    let window = Duration::from_secs_f64(env_or("SKYCOMPASS_BENCH_WINDOW_S", 3.0));
    // Start-up, and DDS discovery: Cyclone and RustDDS take a few seconds to match the Imu
    // writer and reader (what the subscriber receives before is not counted).
    let warmup = Duration::from_secs_f64(env_or("SKYCOMPASS_BENCH_WARMUP_S", 3.0));
    let pos = full_resolution_position();
    let mut base = replay_config(rec, pos);
    base.source.replay.looping = true;
    base.source.replay.speed = ReplaySpeed::Recorded;
    let (port, json_port) = (free_port(), free_port());
    // In every variant: a gpsd JSON client, whose ATT objects say which frames got an Imu.
    base.publish.json_tcp = Some(([127, 0, 0, 1], json_port).into());
    let n = Variant::ALL.len();
    let (mut cpu, mut ms) = (vec![Vec::new(); n], vec![Vec::new(); n]);
    let (mut rise_cpu, mut rise_ms) = (vec![Vec::new(); n], vec![Vec::new(); n]);
    // Frames of the steady states with a subscriber, the Imu it received of them, and the
    // seconds from a run's start to its first Imu.
    let (mut sent, mut heard, mut first, mut images) = (0, None::<usize>, Vec::new(), 0);
    let started = Instant::now();
    for round in 0..reps {
        let mut this = vec![None; n];
        // A rotating order: no variant always runs first or after the same one.
        for k in 0..n {
            let i = (round + k) % n;
            let v = Variant::ALL[i];
            let mut cfg = base.clone();
            if v != Variant::Bare {
                cfg.publish.http = Some(([127, 0, 0, 1], port).into());
            }
            cfg.publish.ros2.enabled = matches!(
                v,
                Variant::Ros2Alone | Variant::Ros2Heard | Variant::Ros2Watched
            );
            let run_s = (warmup + window).as_secs_f64();
            let subscriber = matches!(v, Variant::Ros2Heard | Variant::Ros2Watched)
                .then(|| Subscriber::start(run_s + 30.0))
                .flatten();
            let viewer = (v == Variant::Ros2Watched).then(|| Viewer::start(port));
            let json = JsonClient::start(json_port);
            let r = timed(cfg, warmup, window);
            let json = json.stop();
            if let Some(viewer) = viewer {
                let got = viewer.stop();
                assert!(got > 0, "the status page got no image");
                images += got;
            }
            if let Some(s) = subscriber {
                let got = s.stop();
                let (from, to) = r.steady;
                // The Imu sent in steady state, and which of them arrived (at any time).
                let expected: std::collections::BTreeSet<i64> = json
                    .iter()
                    .filter(|(at, _)| (from..to).contains(at))
                    .map(|(_, ms)| *ms)
                    .collect();
                let received: std::collections::BTreeSet<i64> =
                    got.iter().map(|(_, ns)| ns.div_euclid(1_000_000)).collect();
                sent += expected.len();
                *heard.get_or_insert(0) += expected.intersection(&received).count();
                first.extend(
                    got.first()
                        .map(|(at, _)| at.duration_since(r.started).as_secs_f64()),
                );
            }
            cpu[i].push(r.cpu_percent());
            ms[i].push(r.ms_per_frame());
            this[i] = Some((r.cpu_percent(), r.ms_per_frame()));
        }
        let Some((c0, m0)) = this[0] else { continue };
        for (i, t) in this.iter().enumerate().skip(1) {
            if let Some((c, m)) = t {
                rise_cpu[i].push(c - c0);
                rise_ms[i].push(m - m0);
            }
        }
    }
    println!(
        "replay at {FPS} fps, {reps} rounds of {} variants, {:.1} s steady state each, alternating ({:.0} s in all); medians over the rounds (range); rises against the first, the median of each round's own difference:",
        n,
        window.as_secs_f64(),
        started.elapsed().as_secs_f64()
    );
    for (i, v) in Variant::ALL.iter().enumerate() {
        let rise = if i == 0 {
            String::new()
        } else {
            format!(
                "; rise {} points, {} ms/frame",
                spread(&rise_cpu[i], 2),
                spread(&rise_ms[i], 3)
            )
        };
        println!(
            "  {:<40} CPU {} % of one core, {} ms/frame{rise}",
            v.label(),
            spread(&cpu[i], 1),
            spread(&ms[i], 2),
        );
    }
    println!(
        "  the Cyclone DDS subscriber received {} of the {sent} Imu sent in the steady states of its runs (its first Imu {} s after a run's start); the viewer fetched {images} images",
        heard.map_or("no (SKYCOMPASS_PYTHON not set)".to_string(), |n| n.to_string()),
        if first.is_empty() { "-".to_string() } else { spread(&first, 1) },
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
    while !stop.load(SeqCst) {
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
    if let Some(port) = std::env::var(VIEWER_CHILD)
        .ok()
        .and_then(|p| p.parse().ok())
    {
        // The viewer: until standard input closes.
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let _ = std::io::copy(&mut std::io::stdin(), &mut std::io::sink());
                stop.store(true, SeqCst);
            });
        }
        println!("{}", watch_status_page(port, &stop));
        return;
    }
    #[cfg(feature = "ros2")]
    if let Some(port) = std::env::var(JSON_CHILD).ok().and_then(|p| p.parse().ok()) {
        read_json_output(port);
        return;
    }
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
    let only_ros2 = std::env::var("SKYCOMPASS_BENCH_ONLY").is_ok_and(|v| v == "ros2");

    let mut cfg = replay_config(&rec, pos);

    // Steady state: the recording loops and the run is stopped after a fixed time, so that
    // start-up (unit table, first cold solve) is spread over hundreds of frames.
    cfg.source.replay.looping = true;

    if !only_ros2 {
        // 1. As fast as possible.
        cfg.source.replay.speed = ReplaySpeed::Fast;
        cfg.publish.json_tcp = None;
        let (mut rates, mut cpus) = (Vec::new(), Vec::new());
        for _ in 0..3 {
            let r = timed(cfg.clone(), WARMUP, Duration::from_secs(2));
            assert_eq!(r.summary.frames, r.summary.solved);
            rates.push(r.summary.frames as f64 / r.wall);
            cpus.push(r.cpu / r.summary.frames as f64 * 1e3);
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
        let r = timed(cfg, WARMUP, Duration::from_secs(10));
        let mut lat = client.join().expect("client");
        println!(
            "replay at {FPS} fps: {} frames in {:.2} s, CPU {:.1} % of one core in steady state, {:.2} ms per frame ({:.1} % over the whole run, start-up included), latency p50 {:.2} ms, p99 {:.2} ms ({} frames measured, the first a cold solve)",
            r.summary.frames,
            r.wall,
            r.cpu_percent(),
            r.ms_per_frame(),
            100.0 * r.cpu / r.wall,
            percentile(&mut lat, 0.5),
            percentile(&mut lat, 0.99),
            lat.len()
        );
    }

    // 3. Without and with ROS 2 and the live view, in a network namespace of its own (bounded
    // in time).
    #[cfg(feature = "ros2")]
    {
        let exe = std::env::current_exe().expect("benchmark executable");
        let status = std::process::Command::new("timeout")
            .args(["600", "unshare", "-rn", "--"])
            .arg(exe)
            .arg("--bench")
            .env(ROS2_CHILD, &rec)
            .status()
            .expect("timeout/unshare");
        assert!(status.success(), "the ROS 2 comparison failed: {status}");
    }
    #[cfg(not(feature = "ros2"))]
    if only_ros2 {
        println!("part 3 needs the ros2 feature");
    }
}
