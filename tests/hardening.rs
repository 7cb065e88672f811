//! Regression tests of the reported defects (`fixtures/repro/`): one bad message costs only
//! itself, a frame's bad readout only that frame, every wait yields to SIGTERM, a SIGHUP is
//! harmless from the first milliseconds after exec on, and a killed `record` leaves a file
//! the stock Python reader reads.

mod daemon_support;

use daemon_support::*;
use skycompass::daemon_config::ReplaySpeed;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repro(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/repro")
        .join(name)
}

fn stopped_counts(d: &mut Daemon) -> (u64, u64) {
    let v = d.wait_log("daemon stopped", Duration::from_secs(2));
    (
        field(&v, "frames").parse().unwrap(),
        field(&v, "solved").parse().unwrap(),
    )
}

#[test]
fn a_broken_frame_is_skipped_counted_and_the_replay_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    // Frame 5 claims 612×512 but carries 1,000 bytes.
    let mut cfg = fixture_config(None, 50.0);
    cfg.source.replay.path = Some(repro("img_claims_more.mcap"));
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, _, http) = d.addrs();
    // Two passes through the looping recording: the broken frame is counted each time, and
    // the frames after it are solved (on a loaded machine some are dropped as the oldest
    // waiting, so this may take more than two passes).
    let started = Instant::now();
    let deadline = started + Duration::from_secs(30);
    let (skipped, solved) = loop {
        let (_, text) = http_get(http, "/metrics");
        let skipped = metric(
            &text,
            "skycompass_input_errors_total{source=\"replay\",reason=\"message\"}",
        )
        .unwrap_or(0.0);
        let solved = metric(&text, "skycompass_frames_solved_total").unwrap_or(0.0);
        if (skipped >= 2.0 && solved >= 19.0) || Instant::now() > deadline {
            break (skipped, solved);
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(skipped >= 2.0, "{skipped}");
    assert!(solved >= 19.0, "{solved}");
    let warn = d.wait_log("skipped", Duration::from_secs(1));
    assert!(message(&warn).contains("needs 313344 bytes"), "{warn}");
    d.signal("TERM");
    let ran = started.elapsed();
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
    // The warning is rate-limited: one per reason in ten seconds.
    let warnings = d
        .seen
        .iter()
        .filter(|v| message(v).contains("skipped"))
        .count();
    let allowed = 1 + (ran.as_secs() / 10) as usize;
    assert!(
        (1..=allowed).contains(&warnings),
        "{warnings} warnings in {ran:?}: {}",
        d.log_text()
    );

    // Played once: 19 frames, all solved, exit 0.
    cfg.source.replay.looping = false;
    cfg.source.replay.speed = ReplaySpeed::Fast;
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    assert_eq!(d.wait_exit(Duration::from_secs(30)), 0, "{}", d.log_text());
    assert_eq!(stopped_counts(&mut d), (19, 19));
}

#[test]
fn a_frame_whose_readout_is_off_the_sensor_fails_alone() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 50.0);
    cfg.source.replay.path = Some(repro("meta_roi_offsensor.mcap"));
    cfg.source.replay.looping = false;
    cfg.source.replay.speed = ReplaySpeed::Fast;
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    assert_eq!(d.wait_exit(Duration::from_secs(30)), 0, "{}", d.log_text());
    assert_eq!(stopped_counts(&mut d), (20, 19));
    let v = d.wait_log("frames of this readout are refused", Duration::from_secs(1));
    assert!(
        message(&v).contains("does not lie on the 612×512 sensor"),
        "{v}"
    );
}

#[test]
fn frames_that_alternate_their_readout_mirroring_all_solve() {
    use skycompass::formats::recording::{FrameMeta, RecordedMessage, Recording, RecordingWriter};
    // The fixture with its readout mirrored on alternate frames, as a camera whose ReverseX
    // (and, every fourth frame, ReverseY) is toggled mid-stream: the pixels mirrored and the
    // metadata saying so. Each readout gets an engine of its own, and every frame solves to
    // the fixture's heading.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mirrored.mcap");
    let reader = Recording::open(fixture_dir().join("turning.mcap")).unwrap();
    let mut w = RecordingWriter::create(&path).unwrap();
    let mut n = 0usize;
    for m in reader.messages() {
        match m.unwrap() {
            RecordedMessage::Frame(f) => {
                let (x, y) = (n % 2 == 1, n % 4 == 3);
                n += 1;
                let mut img = f.image;
                let bpp = img.data.len() / (img.width as usize * img.height as usize);
                assert!(bpp == 1 || bpp == 2, "{bpp} bytes a pixel");
                let row = img.width as usize * bpp;
                let mut rows: Vec<Vec<u8>> = img.data.chunks(row).map(<[u8]>::to_vec).collect();
                if x {
                    for r in &mut rows {
                        let mut px: Vec<&[u8]> = r.chunks(bpp).collect();
                        px.reverse();
                        *r = px.concat();
                    }
                }
                if y {
                    rows.reverse();
                }
                img.data = rows.concat();
                let meta = FrameMeta {
                    reverse_x: x,
                    reverse_y: y,
                    ..f.meta.unwrap_or_default()
                };
                w.write_frame(f.time, &img, &meta).unwrap();
            }
            RecordedMessage::Imu(i) => w
                .write_imu(i.time, i.heading_deg, i.pitch_deg, i.roll_deg)
                .unwrap(),
            _ => {}
        }
    }
    w.finish().unwrap();
    assert_eq!(n, 20);
    let out = Command::new(env!("CARGO_BIN_EXE_skycompass"))
        .args([
            "run",
            "--config",
            &s(&fixture_dir().join("skycompass.toml")),
        ])
        .args(["--replay", &s(&path), "--fast", "--stdout"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let att: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .filter(|v: &serde_json::Value| v["class"] == "ATT")
        .collect();
    assert_eq!(att.len(), 20);
    for (k, (v, t)) in att.iter().zip(fixture_truth()).enumerate() {
        assert_eq!(v["status"], "valid", "frame {k}: {v}");
        let e = (v["heading"].as_f64().unwrap() - t.heading_deg + 540.0).rem_euclid(360.0) - 180.0;
        assert!(e.abs() < 0.3, "frame {k}: {e}°");
    }
}

#[test]
fn an_engine_that_can_solve_nothing_is_refused_at_start_and_at_a_reload() {
    let dir = tempfile::tempdir().unwrap();
    let good = fixture_config(None, 20.0);
    let mut blind = good.clone();
    // A mask over the whole 612×512 frame: no unit is left.
    blind.mask.polygons = vec![vec![
        [-0.5, -0.5],
        [611.5, -0.5],
        [611.5, 511.5],
        [-0.5, 511.5],
    ]];
    let want = "leave 0 units in the field of view, fewer than quality.min_units = 200";
    let path = write_config(dir.path(), &blind);
    let mut d = Daemon::start(&path, &[]);
    assert_ne!(d.wait_exit(Duration::from_secs(10)), 0);
    assert!(d.log_text().contains(want), "{}", d.log_text());
    // Running: the reload is refused and the running engines keep solving.
    write_config(dir.path(), &good);
    let mut d = Daemon::start(&path, &[]);
    let (_, json, _) = d.addrs();
    d.wait_log("replay streaming", Duration::from_secs(20));
    write_config(dir.path(), &blind);
    d.signal("HUP");
    let v = d.wait_log("reload refused", Duration::from_secs(10));
    assert!(message(&v).contains(want), "{v}");
    let att = read_json_lines(
        std::net::TcpStream::connect(json).unwrap(),
        "ATT",
        3,
        Duration::from_secs(5),
    );
    assert_eq!(att.len(), 3);
    assert!(att.iter().all(|v| v["status"] == "valid"), "{att:?}");
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

#[test]
fn sigterm_stops_a_replay_that_waits_for_its_next_frame() {
    let dir = tempfile::tempdir().unwrap();
    // A one-hour gap at the recorded pace, and one frame in 1000 s.
    for (recording, speed, rate_hz) in [
        ("time_gap_1h.mcap", ReplaySpeed::Recorded, 22.0),
        ("img_claims_more.mcap", ReplaySpeed::Rate, 0.001),
    ] {
        let mut cfg = fixture_config(None, rate_hz);
        cfg.source.replay.path = Some(repro(recording));
        cfg.source.replay.speed = speed;
        cfg.source.replay.looping = false;
        let path = write_config(dir.path(), &cfg);
        terminates_while_waiting(&path, "replay streaming", recording);
    }
    // The simulator at its slowest rate: one frame in 1000 s.
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.kind = skycompass::daemon_config::SourceKind::Simulator;
    cfg.source.simulator.rate_hz = skycompass::daemon_config::MIN_RATE_HZ;
    cfg.source.simulator.scale = 4;
    let path = write_config(dir.path(), &cfg);
    terminates_while_waiting(&path, "publishing", "simulator");
}

/// Starts the daemon on `config`, lets it wait for its next frame 1.5 s after the log line
/// `ready`, and requires SIGTERM to end it, exit 0, within 3 s.
fn terminates_while_waiting(config: &Path, ready: &str, label: &str) {
    let mut d = Daemon::start(config, &[]);
    d.wait_log(ready, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1500));
    let t0 = Instant::now();
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(5)), 0, "{label}");
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(3), "{label}: {took:?}");
}

#[test]
fn sighup_while_the_configuration_is_read_is_harmless() {
    let dir = tempfile::tempdir().unwrap();
    // A FIFO as the configuration: opening it blocks until a writer comes, which holds the
    // process exactly where it reads its configuration.
    let fifo = dir.path().join("config.toml");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let mut d = Daemon::start(&fifo, &[]);
    let pid = d.child.id();
    let deadline = Instant::now() + Duration::from_secs(10);
    while !mask_has(pid, "SigCgt", libc::SIGHUP) {
        assert!(Instant::now() < deadline, "SIGHUP never caught");
        std::thread::sleep(Duration::from_millis(5));
    }
    d.signal("HUP");
    std::thread::sleep(Duration::from_millis(100));
    assert!(d.child.try_wait().unwrap().is_none(), "died of SIGHUP");
    // Let it read: a FIFO is refused by name, with the configuration error's exit code.
    let writer = std::fs::OpenOptions::new().write(true).open(&fifo).unwrap();
    let code = d.wait_exit(Duration::from_secs(10));
    drop(writer);
    assert_eq!(code, 2, "{}", d.log_text());
    assert!(
        d.log_text().contains("a FIFO, not a regular file"),
        "{}",
        d.log_text()
    );
}

/// Whether the `field` mask (SigCgt, SigIgn) of /proc/PID/status holds `signal`.
fn mask_has(pid: u32, field: &str, signal: i32) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
        .is_some_and(|mask| mask & (1 << (signal - 1)) != 0)
}

fn send(pid: u32, signal: i32) {
    // SAFETY: kill(2) on our own child.
    assert_eq!(
        unsafe { libc::kill(pid as libc::pid_t, signal) },
        0,
        "kill {signal}"
    );
}

/// Waits until `pid` is stopped (state T in /proc/PID/stat).
fn wait_stopped(pid: u32) {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        if stat
            .rsplit(')')
            .next()
            .map(str::trim_start)
            .is_some_and(|s| s.starts_with('T'))
        {
            return;
        }
        assert!(Instant::now() < deadline, "{pid} never stopped: {stat}");
        std::thread::yield_now();
    }
}

#[test]
fn sighup_in_the_first_milliseconds_after_exec_is_harmless() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 50.0);
    cfg.source.replay.looping = false;
    let path = write_config(dir.path(), &cfg);
    // Each daemon is frozen with SIGSTOP at a time after exec. Once the Rust runtime has begun
    // (SIGPIPE ignored, which std does before main), SIGHUP must already be caught: it is,
    // from the executable's pre-initialisation array on, before any library constructor.
    // A frozen daemon that catches it is sent SIGHUP and resumed: it must not die of it, and
    // SIGTERM still ends it with exit 0. Earlier than that is the dynamic loader's time. The
    // last daemon is stopped the moment its runtime is seen up, when a handler installed by
    // main would not be in place yet.
    let mut hups = 0;
    for delay_us in (0..=12_000).step_by(1500).chain([u64::MAX]) {
        let when = match delay_us {
            u64::MAX => "as the runtime came up".to_string(),
            us => format!("{us} µs after spawn"),
        };
        let mut d = Daemon::start(&path, &[]);
        let pid = d.child.id();
        if delay_us == u64::MAX {
            // The moment the runtime is seen up (before main parses the arguments).
            let deadline = Instant::now() + Duration::from_secs(10);
            while !mask_has(pid, "SigIgn", libc::SIGPIPE) {
                assert!(Instant::now() < deadline, "the runtime never came up");
            }
        } else {
            std::thread::sleep(Duration::from_micros(delay_us));
        }
        send(pid, libc::SIGSTOP);
        wait_stopped(pid);
        // Ignored is harmless too: the daemon was started with SIGHUP ignored (`nohup`, or a
        // CI runner that does), which it keeps until `run` installs its handlers.
        let caught = mask_has(pid, "SigCgt", libc::SIGHUP) || mask_has(pid, "SigIgn", libc::SIGHUP);
        let runtime = mask_has(pid, "SigIgn", libc::SIGPIPE);
        assert!(
            caught || !runtime,
            "stopped {when}: the runtime is up and SIGHUP is neither caught nor ignored"
        );
        if caught {
            send(pid, libc::SIGHUP);
            hups += 1;
        }
        send(pid, libc::SIGCONT);
        d.wait_log("service ready", Duration::from_secs(20));
        assert!(
            d.child.try_wait().unwrap().is_none(),
            "stopped {when}: died: {}",
            d.log_text()
        );
        d.signal("TERM");
        assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "stopped {when}");
    }
    assert!(hups >= 1);
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn evaluate_uses_every_good_frame_unless_strict() {
    let dir = tempfile::tempdir().unwrap();
    let config = fixture_dir().join("skycompass.toml");
    let run = |recording: &Path, strict: bool| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_skycompass"));
        cmd.args([
            "evaluate",
            "--recording",
            &s(recording),
            "--config",
            &s(&config),
        ])
        .args(["--out", &s(&dir.path().join("out")), "--fovs", "88"])
        .args(["--figure-frames", "0"]);
        if strict {
            cmd.arg("--strict");
        }
        cmd.output().unwrap()
    };
    let frames_evaluated = || {
        let text = std::fs::read_to_string(dir.path().join("out/evaluation.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["frames"].as_u64().unwrap_or(0)
    };

    let broken = repro("img_claims_more.mcap");
    let out = run(&broken, false);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("skipped 1 unreadable messages") && stderr.contains("313344"),
        "{stderr}"
    );
    assert_eq!(frames_evaluated(), 19);
    let out = run(&broken, true);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--strict"));

    // Footerless: the fixture cut just after its last chunk, every frame intact.
    let full = std::fs::read(fixture_dir().join("turning.mcap")).unwrap();
    let end = last_chunk_end(&full);
    let cut = dir.path().join("footerless.mcap");
    std::fs::write(&cut, &full[..end]).unwrap();
    let out = run(&cut, false);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("truncated"), "{stderr}");
    assert_eq!(frames_evaluated(), 20);

    // Cut inside its first chunk: no frame at all, and the message says why.
    let cut = dir.path().join("early.mcap");
    std::fs::write(&cut, &full[..2000]).unwrap();
    let out = run(&cut, false);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("no frame can be read") && stderr.contains("truncated"),
        "{stderr}"
    );
}

#[test]
fn many_bad_messages_are_all_counted_and_the_first_ten_logged() {
    // The fixture with 15 of its 20 images cut to their first 1,000 bytes, written by the
    // mcap crate's own writer.
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture_dir().join("turning.mcap")).unwrap();
    let path = dir.path().join("many_bad.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&path).unwrap(),
    ))
    .unwrap();
    let mut cut = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == "/camera/image_raw" && cut < 15 {
            cut += 1;
            m.data = std::borrow::Cow::Owned(m.data[..1000].to_vec());
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    assert_eq!(cut, 15);
    let o = Command::new(env!("CARGO_BIN_EXE_skycompass"))
        .args(["evaluate", "--recording", &s(&path)])
        .args(["--config", &s(&fixture_dir().join("skycompass.toml"))])
        .args(["--out", &s(&dir.path().join("ev")), "--fovs", "88"])
        .args(["--figure-frames", "0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let logged = err
        .lines()
        .filter(|l| l.contains("WARN") && l.contains("skipped: "))
        .count();
    assert_eq!(logged, 10, "{err}");
    assert!(
        err.contains(
            "skipped more than 10 unreadable parts of the recording: the rest are counted"
        ),
        "{err}"
    );
    assert!(err.contains("skipped 15 unreadable messages"), "{err}");
}

#[test]
fn calibrate_uses_every_good_frame_unless_strict() {
    let dir = tempfile::tempdir().unwrap();
    let config = fixture_dir().join("skycompass.toml");
    let out = dir.path().join("cal.npy");
    let run = |recording: &Path, strict: bool| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_skycompass"));
        cmd.args(["calibrate", "--recording", &s(recording)]).args([
            "--config",
            &s(&config),
            "--out",
            &s(&out),
        ]);
        if strict {
            cmd.arg("--strict");
        }
        let o = cmd.output().unwrap();
        // The summary is on stdout, warnings and errors on stderr.
        let text = [o.stdout, o.stderr].concat();
        (o.status.code(), String::from_utf8_lossy(&text).into_owned())
    };
    // One broken frame of 20: the other 19 are used (and are one too few for a per-unit fit,
    // which says so with their count); --strict refuses the file at the broken message.
    let broken = repro("img_claims_more.mcap");
    let (code, err) = run(&broken, false);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("skipped 1 unreadable messages") && err.contains("313344"),
        "{err}"
    );
    assert!(
        err.contains("19 frames with 19 distinct sky states"),
        "{err}"
    );
    let (code, err) = run(&broken, true);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("313344") && err.contains("(--strict: the recording is refused)"),
        "{err}"
    );
    assert!(!out.exists());
    // Footerless, every frame intact: calibrated from all 20, the missing footer reported;
    // --strict refuses it.
    let full = std::fs::read(fixture_dir().join("turning.mcap")).unwrap();
    let cut = dir.path().join("footerless.mcap");
    std::fs::write(&cut, &full[..last_chunk_end(&full)]).unwrap();
    let (code, err) = run(&cut, true);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--strict"), "{err}");
    let (code, err) = run(&cut, false);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        err.contains("20 frames used") && err.contains("skipped 1 truncated ends (no footer)"),
        "{err}"
    );
    assert!(out.exists());
}

#[test]
fn damaged_chunks_are_counted_by_run_and_reported_by_evaluate() {
    let dir = tempfile::tempdir().unwrap();
    let full = std::fs::read(fixture_dir().join("turning.mcap")).unwrap();
    let chunks = chunk_starts(&full);
    assert!(chunks.len() >= 4, "{chunks:?}");
    // Chunk 2 of the fixture's 6 (4 frames) lost two ways: its opcode flipped (the reader
    // sees no chunk there and the summary's counts show what is missing), and one bit of
    // its compressed data flipped (its CRC fails, then the same counts).
    let mut opcode = full.clone();
    opcode[chunks[1]] = 0x7f;
    let mut bit = full.clone();
    bit[chunks[2] + 5000] ^= 0x10;
    let cases = [
        (
            "opcode",
            opcode,
            &["missing"][..],
            "skipped 16 messages missing from the data",
        ),
        (
            "bit",
            bit,
            &["chunk", "missing"][..],
            "skipped 1 damaged parts of the file",
        ),
    ];
    for (name, bytes, reasons, reported) in cases {
        let path = dir.path().join(format!("{name}.mcap"));
        std::fs::write(&path, bytes).unwrap();
        // The daemon: counted under each reason, the other frames solved, exit 0.
        let mut cfg = fixture_config(None, 50.0);
        cfg.source.replay.path = Some(path.clone());
        let config = write_config(dir.path(), &cfg);
        let mut d = Daemon::start(&config, &[]);
        let (_, _, http) = d.addrs();
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let (_, text) = http_get(http, "/metrics");
            let count = |reason: &str| {
                metric(
                    &text,
                    &format!(
                        "skycompass_input_errors_total{{source=\"replay\",reason=\"{reason}\"}}"
                    ),
                )
                .unwrap_or(0.0)
            };
            let solved = metric(&text, "skycompass_frames_solved_total").unwrap_or(0.0);
            if reasons.iter().all(|r| count(r) >= 1.0) && solved >= 16.0 {
                break;
            }
            assert!(Instant::now() < deadline, "{name}: {text}");
            std::thread::sleep(Duration::from_millis(100));
        }
        d.signal("TERM");
        assert_eq!(d.wait_exit(Duration::from_secs(10)), 0, "{name}");
        // evaluate: the 16 good frames, and what was lost, said.
        let out = dir.path().join(format!("ev-{name}"));
        let o = Command::new(env!("CARGO_BIN_EXE_skycompass"))
            .args(["evaluate", "--recording", &s(&path)])
            .args(["--config", &s(&fixture_dir().join("skycompass.toml"))])
            .args(["--out", &s(&out), "--fovs", "88", "--figure-frames", "0"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&[o.stdout, o.stderr].concat()).into_owned();
        assert_eq!(o.status.code(), Some(0), "{name}: {text}");
        assert!(text.contains(reported), "{name}: {text}");
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("evaluation.json")).unwrap())
                .unwrap();
        assert_eq!(v["frames"], 16, "{name}");
    }
}

/// The offsets of the chunk records of an MCAP file (walking the top-level records).
fn chunk_starts(bytes: &[u8]) -> Vec<usize> {
    let mut pos = 8;
    let mut out = Vec::new();
    while pos + 9 <= bytes.len() && bytes[pos] != 0x0F {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if bytes[pos] == 0x06 {
            out.push(pos);
        }
        pos += 9 + len;
    }
    out
}

/// The end of the last chunk record of an MCAP file (walking the top-level records).
fn last_chunk_end(bytes: &[u8]) -> usize {
    let mut pos = 8;
    let mut end = 0;
    while pos + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if bytes[pos] == 0x06 {
            end = pos + 9 + len;
        }
        if bytes[pos] == 0x0F {
            break;
        }
        pos += 9 + len;
    }
    end
}

#[test]
fn a_killed_record_reads_with_the_python_mcap_reader() {
    let Some(python) = std::env::var("SKYCOMPASS_PYTHON")
        .ok()
        .filter(|p| !p.is_empty())
    else {
        assert!(
            std::env::var_os("CI").is_none(),
            "SKYCOMPASS_PYTHON is not set: run the tests through scripts/test.sh"
        );
        eprintln!("skipped: SKYCOMPASS_PYTHON not set (scripts/test.sh sets it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // The simulator, which streams until stopped (`record` refuses a looping replay).
    let mut cfg = fixture_config(None, 50.0);
    cfg.source.kind = skycompass::daemon_config::SourceKind::Simulator;
    cfg.source.simulator.rate_hz = 50.0;
    cfg.source.simulator.scale = 4;
    let path = write_config(dir.path(), &cfg);
    let out = dir.path().join("killed.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_skycompass"))
        .args(["record", "--config", &s(&path), "--out", &s(&out)])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Frames of 612×512 in 1 MiB chunks: about three frames a chunk; wait for several.
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::fs::metadata(&out).map_or(0, |m| m.len()) < 3 << 20 {
        assert!(Instant::now() < deadline, "record wrote too little");
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    // The stock reader's default path, exactly: make_reader(f).iter_messages().
    let script = r#"
import sys
from mcap.reader import make_reader
n = 0
try:
    with open(sys.argv[1], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic == "/camera/image_raw":
                n += 1
except Exception as e:
    print("ended with", type(e).__name__, file=sys.stderr)
print(n)
"#;
    let res = Command::new(&python)
        .args(["-c", script, &s(&out)])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&res.stdout);
    let frames: u64 = stdout
        .trim()
        .parse()
        .unwrap_or_else(|_| panic!("{stdout} {}", String::from_utf8_lossy(&res.stderr)));
    // Our reader agrees on the frames of the complete chunks.
    let ours = skycompass::recording::Recording::open(&out)
        .unwrap()
        .messages()
        .filter(|m| matches!(m, Ok(skycompass::recording::RecordedMessage::Frame(_))))
        .count() as u64;
    assert!(frames >= 3, "the Python reader read {frames} frames");
    assert_eq!(frames, ours);
}

fn nmea(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{sum:02X}\r\n")
}

#[test]
fn a_live_position_jump_or_an_upside_down_attitude_gives_status_v() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    let gnss = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let free = |s: std::net::UdpSocket| s.local_addr().unwrap();
    let position_addr = free(std::net::UdpSocket::bind("127.0.0.1:0").unwrap());
    let attitude_addr = free(std::net::UdpSocket::bind("127.0.0.1:0").unwrap());
    cfg.inputs.position_udp = Some(position_addr);
    cfg.inputs.attitude_udp = Some(attitude_addr);
    // The live attitude levels the frames.
    cfg.source.replay.use_recorded_attitude = false;
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, _, http) = d.addrs();
    d.wait_log("replay streaming", Duration::from_secs(20));
    let failed = |reason: &str| {
        let (_, text) = http_get(http, "/metrics");
        metric(
            &text,
            &format!("skycompass_frames_failed_total{{reason=\"{reason}\"}}"),
        )
        .unwrap_or(0.0)
    };
    let wait_for = |what: &dyn Fn() -> bool| {
        let deadline = Instant::now() + Duration::from_secs(10);
        while !what() {
            assert!(Instant::now() < deadline, "timed out");
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    // The recording's place, then its antipode: the jump is refused, frames fail.
    let home = nmea("GPGGA,073000.00,4808.220,N,01134.500,E,1,10,0.8,520.0,M,47.0,M,,");
    let antipode = nmea("GPGGA,073001.00,4808.220,S,16825.500,W,1,10,0.8,0.0,M,47.0,M,,");
    gnss.send_to(home.as_bytes(), position_addr).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(failed("position"), 0.0);
    gnss.send_to(antipode.as_bytes(), position_addr).unwrap();
    wait_for(&|| failed("position") >= 3.0);
    // Home again: solved again.
    gnss.send_to(home.as_bytes(), position_addr).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let before = failed("position");
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(failed("position"), before);
    // Upside down.
    let flipped = nmea("PASHR,073002.000,90.00,T,180.00,0.00,0.0,0.1,0.1,0.2,1,1");
    gnss.send_to(flipped.as_bytes(), attitude_addr).unwrap();
    wait_for(&|| failed("attitude") >= 3.0);
    let (_, text) = http_get(http, "/metrics");
    assert!(metric(&text, "skycompass_input_errors_total{source=\"position\"}").unwrap() >= 1.0);
    assert!(metric(&text, "skycompass_input_errors_total{source=\"attitude\"}").unwrap() >= 1.0);
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

#[test]
fn a_first_live_fix_the_sky_refutes_gives_status_v_for_the_position() {
    // No earlier fix to jump from, and in range: only the sky can tell. At the recording's
    // time the sun stands about 30° high at the recording's place and below the horizon at
    // its antipode.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = fixture_config(None, 20.0);
    let gnss = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let position_addr = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    cfg.inputs.position_udp = Some(position_addr);
    let path = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&path, &[]);
    let (_, json, http) = d.addrs();
    d.wait_log("replay streaming", Duration::from_secs(20));
    let count = |name: &str| {
        let (_, text) = http_get(http, "/metrics");
        metric(&text, name).unwrap_or(0.0)
    };
    let failed = |reason: &str| {
        count(&format!(
            "skycompass_frames_failed_total{{reason=\"{reason}\"}}"
        ))
    };
    let antipode = nmea("GPGGA,073000.00,4808.220,S,16825.500,W,1,10,0.8,0.0,M,47.0,M,,");
    gnss.send_to(antipode.as_bytes(), position_addr).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while failed("position") < 3.0 {
        assert!(
            Instant::now() < deadline,
            "no frame failed for the position"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Every frame from now on: invalid, the position named with what the sky says.
    let att = read_json_lines(
        std::net::TcpStream::connect(json).unwrap(),
        "ATT",
        3,
        Duration::from_secs(10),
    );
    assert_eq!(att.len(), 3);
    for v in &att {
        let error = v["error"].as_str().unwrap_or_default();
        assert_eq!(v["status"], "invalid", "{v}");
        assert!(
            error.starts_with("live position refused: the sky puts the sun ")
                && error.contains("the live fix (-48.1370, -168.4250) ")
                && error.ends_with("the fix cannot be where the camera is"),
            "{v}"
        );
    }
    // Named as the position, not as the fit's elevation; the fix itself was taken.
    let (_, text) = http_get(http, "/metrics");
    for zero in [
        "skycompass_frames_failed_total{reason=\"sun_elevation\"}",
        "skycompass_input_errors_total{source=\"position\"}",
    ] {
        assert_eq!(metric(&text, zero), Some(0.0), "{zero}: {text}");
    }
    d.signal("TERM");
    assert_eq!(d.wait_exit(Duration::from_secs(10)), 0);
}

#[test]
fn wrong_inputs_get_messages_that_say_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_skycompass"))
            .args(args)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let config = s(&fixture_dir().join("skycompass.toml"));
    // An altitude no place has.
    let (code, err) = run(&[
        "calibrate",
        "--recording",
        "x.mcap",
        "--out",
        "y.npy",
        "--alt",
        "-1e300",
    ]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("altitude -1e300 must be in [-1000, 100000] metres"),
        "{err}"
    );
    // Figures of frames that do not exist.
    let out = s(&dir.path().join("ev"));
    let recording = s(&repro("img_claims_more.mcap"));
    let (code, err) = run(&[
        "evaluate",
        "--recording",
        &recording,
        "--config",
        &config,
        "--out",
        &out,
        "--figure-frames",
        "999999",
        "--fovs",
        "88",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--figure-frames: 999999 is not a frame index of the 19 frames"),
        "{err}"
    );
    // A device as a recording, and as a frame.
    let mut cfg = fixture_config(None, 20.0);
    cfg.source.replay.path = Some("/dev/zero".into());
    let p = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&p, &[]);
    assert_ne!(d.wait_exit(Duration::from_secs(10)), 0);
    assert!(
        d.log_text()
            .contains("a character device, not a regular file"),
        "{}",
        d.log_text()
    );
    // A device as the attitude of a recording, of a frame folder and of a turntable set:
    // refused at once, never read.
    let recording_dir = fixture_dir();
    let turning = s(&recording_dir.join("turning.mcap"));
    let frames = s(&recording_dir.join("../../frames"));
    let y = s(&dir.path().join("y.npy"));
    for (args, want) in [
        (
            vec!["--recording", &turning, "--lat", "48", "--lon", "11"],
            "reading the attitude file /dev/zero: a character device, not a regular file",
        ),
        (
            vec!["--frames", &frames, "--lat", "48", "--lon", "11"],
            "reading /dev/zero: a character device, not a regular file",
        ),
        (
            vec!["--frames", &frames, "--relative"],
            "reading /dev/zero: a character device, not a regular file",
        ),
    ] {
        let mut all = vec!["calibrate", "--attitude", "/dev/zero", "--out", &y];
        all.extend(args);
        let started = Instant::now();
        let (code, err) = run(&all);
        assert_ne!(code, Some(0), "{all:?}: {err}");
        assert!(err.contains(want), "{all:?}: {err}");
        assert!(started.elapsed() < Duration::from_secs(10), "{all:?}");
    }
    let (code, err) = run(&["solve", "/dev/zero"]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("/dev/zero: cannot read file: a character device"),
        "{err}"
    );
    // The 200000² headers, against the configured sensor.
    for name in ["png_200k.png", "tif_200k.tif"] {
        let (code, err) = run(&["solve", "--config", &config, &s(&repro(name))]);
        assert_eq!(code, Some(1), "{err}");
        assert!(
            err.contains(name) && !err.contains("memory allocation"),
            "{err}"
        );
    }
    // A calibration with no unit on the sensor.
    let cal = dir.path().join("off.npy");
    let mut c = skycompass::calibration::Calibration::default();
    c.units
        .insert((9000, 9000), skycompass::calibration::UnitErrors::NOMINAL);
    c.save(&cal).unwrap();
    let mut cfg = fixture_config(None, 20.0);
    cfg.calibration.file = Some(cal);
    let p = write_config(dir.path(), &cfg);
    let mut d = Daemon::start(&p, &[]);
    assert_ne!(d.wait_exit(Duration::from_secs(10)), 0);
    assert!(
        d.log_text()
            .contains("none of its 1 units lies on the 612×512 sensor"),
        "{}",
        d.log_text()
    );
}
