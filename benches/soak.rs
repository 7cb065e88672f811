//! Soak: the whole daemon replays a full-resolution recording (2448×2048 Mono8, 44 frames of a
//! vehicle turning right and back, looping) as fast as it can for SOAK_FRAMES frames (default
//! 1,000,000; about 1.5 h on a 2-core machine). Prints resident memory, open descriptors and
//! threads after the first 1,000 frames and at the end (they must not grow), with the heap the
//! program holds beside what the allocator keeps (so that a step in RSS can be told from a
//! leak), frames dropped and the wall time, with a progress line every 100,000 frames. Not in CI:
//! `SOAK_FRAMES=N cargo bench --bench soak`. `SOAK_FOV_DEG` sets `[optics] fov_deg` (default the
//! configuration's 88°): a narrower cone fits fewer units a frame, so more frames go through the
//! same daemon, frame buffers and publishers in an hour.

use skycompass::daemon::{run, Control};
use skycompass::daemon_config::ReplaySpeed;
use std::io::{BufRead, Read, Write};
use std::net::TcpStream;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;
use common::{free_port, full_resolution_recording, replay_config};

const WARM_UP: u64 = 1000;
/// A progress line every this many frames.
const PROGRESS: u64 = 100_000;

/// The allocator's view, in bytes: what the program holds (`in_use`: allocated chunks, mmapped
/// ones included) and what the allocator keeps from the system for it (`held`: its arenas and
/// mmapped chunks). A leak grows `in_use`; fragmentation or an arena's high-water mark grows
/// `held` and RSS alone.
fn heap() -> (u64, u64) {
    // SAFETY: mallinfo2 only reads glibc's allocator statistics.
    let m = unsafe { libc::mallinfo2() };
    ((m.uordblks + m.hblkhd) as u64, (m.arena + m.hblkhd) as u64)
}

/// A footprint line's heap part.
fn show_heap((in_use, held): (u64, u64)) -> String {
    format!(
        "heap in use {:.1} MB of {:.1} MB held",
        in_use as f64 / 1e6,
        held as f64 / 1e6
    )
}

/// Resident memory (kB), open descriptors and threads of this process.
fn footprint() -> (u64, usize, usize) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap_or(0)
    };
    let fds = std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count());
    (field("VmRSS:"), fds, field("Threads:") as usize)
}

/// A value of the daemon's /metrics.
fn metric(port: u16, name: &str) -> Option<f64> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.trim().parse().ok())
}

fn main() {
    let target: u64 = std::env::var("SOAK_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let dir = tempfile::tempdir().expect("temp dir");
    let rec = dir.path().join("full.mcap");
    let pos = full_resolution_recording(&rec);

    let mut cfg = replay_config(&rec, pos);
    if let Some(fov) = std::env::var("SOAK_FOV_DEG")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        cfg.optics.fov_deg = fov;
    }
    let fov = cfg.optics.fov_deg;
    cfg.source.replay.looping = true;
    cfg.source.replay.speed = ReplaySpeed::Fast;
    let (json_port, http_port) = (free_port(), free_port());
    cfg.publish.json_tcp = Some(([127, 0, 0, 1], json_port).into());
    cfg.publish.http = Some(([127, 0, 0, 1], http_port).into());

    let control = Arc::new(Control::default());
    let w0 = Instant::now();
    // A JSON client counts the published frames and stops the daemon at the target.
    let watcher = {
        let control = control.clone();
        std::thread::spawn(move || {
            let deadline = Instant::now() + Duration::from_secs(30);
            let stream = loop {
                if let Ok(mut s) = TcpStream::connect(("127.0.0.1", json_port)) {
                    // The gpsd protocol: nothing but VERSION until the client asks to watch.
                    if s.write_all(b"?WATCH={\"enable\":true,\"json\":true};\n")
                        .is_ok()
                    {
                        break s;
                    }
                }
                assert!(Instant::now() < deadline, "no JSON listener");
                std::thread::sleep(Duration::from_millis(5));
            };
            let (mut n, mut start) = (0u64, None);
            let mut last_rss = footprint().0;
            for line in std::io::BufReader::new(stream)
                .lines()
                .map_while(Result::ok)
            {
                if !line.contains("\"class\":\"ATT\"") {
                    continue;
                }
                n += 1;
                if n == WARM_UP {
                    start = Some((footprint(), heap()));
                }
                // A line every PROGRESS frames, and one as soon as RSS has moved by more than
                // 1 MB since the last line, to place a step.
                let moved = n % 1000 == 0 && footprint().0.abs_diff(last_rss) > 1000;
                if n % PROGRESS == 0 || moved {
                    let (rss, fds, threads) = footprint();
                    last_rss = rss;
                    eprintln!(
                        "soak: {n} frames after {:.0} s: RSS {:.1} MB, {fds} descriptors, \
                         {threads} threads, {}",
                        w0.elapsed().as_secs_f64(),
                        rss as f64 / 1e3,
                        show_heap(heap())
                    );
                }
                if n >= target {
                    break;
                }
            }
            let end = (footprint(), heap());
            let dropped = metric(http_port, "skycompass_frames_dropped_total");
            control.stop.store(true, Ordering::SeqCst);
            (n, start, end, dropped)
        })
    };
    let hooks = skycompass::daemon::Hooks {
        ready: &|| {},
        alive: &|| {},
        status: &|_| {},
    };
    let summary = run(cfg, None, &Default::default(), control, &hooks).expect("run");
    let wall = w0.elapsed().as_secs_f64();
    let (n, start, end, dropped) = watcher.join().expect("watcher");
    type Footprint = ((u64, usize, usize), (u64, u64));
    let show = |f: Option<Footprint>| {
        f.map_or("(not reached)".to_string(), |((rss, fds, threads), h)| {
            format!(
                "RSS {:.1} MB, {fds} descriptors, {threads} threads, {}",
                rss as f64 / 1e3,
                show_heap(h)
            )
        })
    };
    println!(
        "soak: {n} frames published ({} processed, {} solved) in {wall:.0} s ({:.0} frames/s, \
         FOV {fov}°); after {WARM_UP} frames {}; at the end {}; frames dropped {}",
        summary.frames,
        summary.solved,
        n as f64 / wall,
        show(start),
        show(Some(end)),
        dropped.map_or("?".into(), |d| d.to_string())
    );
}
