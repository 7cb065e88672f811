//! The `skycompass` binary end to end: simulate frames, solve them, and refuse bad input with
//! clear messages and the documented exit codes.

mod common;

use common::{s, skycompass};
use serde_json::Value;
use skycompass::angles::heading_diff_deg;
use std::path::{Path, PathBuf};

const TIME: &str = "2026-06-21T09:00:00Z";
const LAT: &str = "48.1";
const LON: &str = "11.6";

/// Simulates `count` frames at scale 4 with the test's time and place; returns the frames.
fn simulate(dir: &Path, count: u32, extra: &[&str]) -> Vec<PathBuf> {
    let mut args = vec![
        "simulate".to_string(),
        "--out".into(),
        s(dir),
        "--scale".into(),
        "4".into(),
        "--count".into(),
        count.to_string(),
        "--time".into(),
        TIME.into(),
        "--lat".into(),
        LAT.into(),
        "--lon".into(),
        LON.into(),
        "--seed".into(),
        "7".into(),
    ];
    args.extend(extra.iter().map(|a| a.to_string()));
    let r = skycompass(&args);
    assert_eq!(r.code, Some(0), "simulate failed: {}", r.stderr);
    let truth = truth(dir);
    assert_eq!(truth.len(), count as usize);
    truth
        .iter()
        .map(|t| dir.join(t["file"].as_str().expect("file")))
        .collect()
}

fn truth(dir: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(dir.join("truth.json")).expect("truth.json");
    match serde_json::from_str(&text).expect("truth JSON") {
        Value::Array(v) => v,
        other => panic!("truth.json is not an array: {other}"),
    }
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

#[test]
fn simulated_sequence_solves_to_the_true_headings() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(dir.path(), 4, &["--heading", "-30", "--heading-step", "95"]);
    let cfg = s(&dir.path().join("skycompass.toml"));
    let mut args = vec![
        "solve", "--config", &cfg, "--time", TIME, "--lat", LAT, "--lon", LON,
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    args.extend(frames.iter().map(|f| s(f)));
    let r = skycompass(&args);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let lines = r.lines();
    let truth = truth(dir.path());
    assert_eq!(lines.len(), truth.len());
    for (line, t) in lines.iter().zip(&truth) {
        assert!(line["file"]
            .as_str()
            .unwrap()
            .ends_with(t["file"].as_str().unwrap()));
        assert!(line["error"].is_null(), "{line}");
        let err = heading_diff_deg(num(line, "heading_deg"), num(t, "heading_deg"));
        assert!(err.abs() < 0.5, "heading error {err}° in {line}");
        let berr = heading_diff_deg(num(line, "sun_bearing_deg"), num(t, "sun_bearing_deg"));
        assert!(berr.abs() < 0.5, "bearing error {berr}° in {line}");
        assert!(num(line, "heading_alt_deg").is_finite());
        assert!(line["ambiguity_resolved"].as_bool().unwrap());
        for key in [
            "heading_std_deg",
            "sun_elevation_deg",
            "A",
            "k1",
            "k2",
            "residual_rms_deg",
            "similarity",
        ] {
            assert!(num(line, key).is_finite(), "{key} in {line}");
        }
        assert!(line["units_used"].as_u64().unwrap() >= 200);
        assert!(line["units_rejected"].as_u64().is_some());
        assert_eq!(line["time"], TIME);
    }
    // The truth of the sun matches SPA for the time and place.
    assert!((num(&truth[0], "sun_elevation_deg") - 53.6).abs() < 0.5);
    assert_eq!(num(&truth[0], "lat"), 48.1);
    assert_eq!(truth[0]["time"], TIME);

    // The written configuration holds the location: --time alone suffices.
    let r = skycompass(["solve", "--config", &cfg, "--time", TIME, &s(&frames[1])]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let err = heading_diff_deg(
        num(&r.lines()[0], "heading_deg"),
        num(&truth[1], "heading_deg"),
    );
    assert!(err.abs() < 0.5, "{err}");

    // A leap second and a longitude written east past 180°: the same sun, the same heading.
    let leap = skycompass([
        "solve",
        "--config",
        &cfg,
        "--time",
        "2026-06-21T08:59:60Z",
        "--lat",
        LAT,
        "--lon",
        "371.6",
        &s(&frames[1]),
    ]);
    assert_eq!(leap.code, Some(2), "371.6° is refused: {}", leap.stderr);
    let leap = skycompass([
        "solve",
        "--config",
        &cfg,
        "--time",
        "2026-06-21T08:59:60Z",
        "--lat",
        LAT,
        "--lon",
        "-348.4",
        &s(&frames[1]),
    ]);
    assert_eq!(leap.code, Some(2), "{}", leap.stderr);
    let leap = skycompass([
        "solve",
        "--time",
        "2026-06-21T08:59:60Z",
        "--lat",
        "-33.9",
        "--lon",
        "208.8",
        "--config",
        &cfg,
        &s(&frames[1]),
    ]);
    assert_eq!(leap.code, Some(0), "{}", leap.stderr);
    let west = skycompass([
        "solve",
        "--time",
        "2026-06-21T08:59:59.999999999Z",
        "--lat",
        "-33.9",
        "--lon",
        "-151.2",
        "--config",
        &cfg,
        &s(&frames[1]),
    ]);
    let (a, b) = (&leap.lines()[0], &west.lines()[0]);
    assert!(a["heading_deg"].as_f64().is_some(), "{a}");
    assert!(
        (num(a, "heading_deg") - num(b, "heading_deg")).abs() < 1e-9,
        "{a} {b}"
    );
}

#[test]
fn without_time_the_heading_is_null_but_the_sun_bearing_is_given() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(
        dir.path(),
        2,
        &["--heading", "200", "--heading-step", "-15"],
    );
    let cfg = s(&dir.path().join("skycompass.toml"));
    let r = skycompass(["solve", "--config", &cfg, &s(&frames[0]), &s(&frames[1])]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    for (line, t) in r.lines().iter().zip(&truth(dir.path())) {
        assert!(line["heading_deg"].is_null(), "{line}");
        assert!(line["error"].is_null(), "{line}");
        let berr = heading_diff_deg(num(line, "sun_bearing_deg"), num(t, "sun_bearing_deg"));
        assert!(berr.abs() < 0.5, "bearing error {berr}° in {line}");
    }
}

#[test]
fn twelve_bit_tiff_with_sensor_errors_and_their_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(
        dir.path(),
        1,
        &[
            "--bits",
            "12",
            "--format",
            "tiff",
            "--sensor-errors",
            "3",
            "--heading",
            "77",
        ],
    );
    assert!(frames[0].extension().is_some_and(|e| e == "tiff"));
    let cal = dir.path().join("calibration_true.npy");
    assert!(cal.exists());
    let cfg = s(&dir.path().join("skycompass.toml"));
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains("pixel_format = \"Mono12\""), "{text}");
    let r = skycompass([
        "solve",
        "--config",
        &cfg,
        "--time",
        TIME,
        "--calibration",
        &s(&cal),
        &s(&frames[0]),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let err = heading_diff_deg(num(&r.lines()[0], "heading_deg"), 77.0);
    assert!(err.abs() < 0.5, "{err}: {}", r.stdout);
    // --bit-depth 8 contradicts the 16-bit file: a per-frame error naming the file.
    let r = skycompass([
        "solve",
        "--config",
        &cfg,
        "--bit-depth",
        "8",
        &s(&frames[0]),
    ]);
    assert_eq!(r.code, Some(1));
    let line = &r.lines()[0];
    assert!(
        line["error"].as_str().unwrap().contains("frame_0000.tiff"),
        "{line}"
    );
}

#[test]
fn simulation_is_deterministic_for_a_seed() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let opts = [
        "--heading",
        "12",
        "--occluder",
        "30,45,10",
        "--format",
        "pgm",
    ];
    let fa = simulate(a.path(), 1, &opts);
    let fb = simulate(b.path(), 1, &opts);
    assert_eq!(
        std::fs::read(&fa[0]).unwrap(),
        std::fs::read(&fb[0]).unwrap()
    );
    assert_eq!(
        std::fs::read(a.path().join("truth.json")).unwrap(),
        std::fs::read(b.path().join("truth.json")).unwrap()
    );
}

#[test]
fn unreadable_frames_are_reported_per_frame_and_the_others_solved() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(dir.path(), 1, &["--heading", "40"]);
    let cfg = s(&dir.path().join("skycompass.toml"));
    let missing = dir.path().join("no_such_frame.png");
    let garbage = dir.path().join("garbage.png");
    std::fs::write(&garbage, b"this is not an image\n").unwrap();
    let colour = dir.path().join("colour.png");
    image::RgbImage::new(612, 512).save(&colour).unwrap();

    let r = skycompass([
        "solve",
        "--config",
        &cfg,
        "--time",
        TIME,
        &s(&missing),
        &s(&garbage),
        &s(&colour),
        &s(&frames[0]),
    ]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    let lines = r.lines();
    assert_eq!(lines.len(), 4, "{}", r.stdout);
    let error = |i: usize| lines[i]["error"].as_str().unwrap_or_default().to_string();
    assert!(
        error(0).contains("no_such_frame.png") && error(0).contains("cannot read"),
        "{}",
        error(0)
    );
    assert!(
        error(1).contains("garbage.png") && error(1).contains("not a binary PGM"),
        "{}",
        error(1)
    );
    assert!(
        error(2).contains("colour.png") && error(2).contains("colour image"),
        "{}",
        error(2)
    );
    for line in &lines[..3] {
        assert!(line["heading_deg"].is_null());
    }
    assert!(lines[3]["error"].is_null(), "{}", lines[3]);
    assert!(heading_diff_deg(num(&lines[3], "heading_deg"), 40.0).abs() < 0.5);
    assert!(r.stderr.contains("3 of 4 frames"), "{}", r.stderr);
}

#[test]
fn a_frame_of_the_wrong_size_is_inconsistent_with_the_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(dir.path(), 1, &[]);
    // The bundled defaults describe the full 2448×2048 sensor.
    let r = skycompass(["solve", &s(&frames[0])]);
    assert_eq!(r.code, Some(1));
    let line = &r.lines()[0];
    let msg = line["error"].as_str().unwrap();
    assert!(
        msg.contains("inconsistent") && msg.contains("612×512") && msg.contains("2448×2048"),
        "{msg}"
    );
    assert_eq!(line["failure"]["reason"], "frame_size");
    assert_eq!(line["failure"]["expected_width"], 2448);
}

#[test]
fn time_without_a_location_is_a_usage_error() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(dir.path(), 1, &[]);
    let r = skycompass(["solve", "--time", TIME, &s(&frames[0])]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("--time needs a location") && r.stderr.contains("--lat"),
        "{}",
        r.stderr
    );
    assert!(r.stdout.is_empty());
    // --lat alone is refused by the argument parser.
    let r = skycompass(["solve", "--lat", "48", &s(&frames[0])]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("--lon"), "{}", r.stderr);
}

#[test]
fn configuration_errors_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let frame = dir.path().join("f.png");
    let cfg = dir.path().join("bad.toml");
    std::fs::write(
        &cfg,
        "[optics]\nfov_deg = 60.0\n\n[solver]\nmodell = \"berry\"\n",
    )
    .unwrap();
    let r = skycompass(["solve", "--config", &s(&cfg), &s(&frame)]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("unknown field `modell`") && r.stderr.contains("bad.toml"),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("line 5"), "{}", r.stderr);

    std::fs::write(&cfg, "[solver.bounds]\na = [0.5, 0.3]\n").unwrap();
    let r = skycompass(["solve", "--config", &s(&cfg), &s(&frame)]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr
            .contains("solver.bounds.a: min 0.5 is above max 0.3"),
        "{}",
        r.stderr
    );

    let r = skycompass(["solve", "--fov", "200", &s(&frame)]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr
            .contains("optics.fov_deg = 200: must be in (0, 180]"),
        "{}",
        r.stderr
    );

    let missing = dir.path().join("missing.toml");
    let r = skycompass(["solve", "--config", &s(&missing), &s(&frame)]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("missing.toml"), "{}", r.stderr);

    let r = skycompass(["solve", "--fisheye", "500,500,1223.5", &s(&frame)]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("--fisheye: expected 8 values"),
        "{}",
        r.stderr
    );
}

#[test]
fn lens_and_model_overrides_reach_the_solve() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(
        dir.path(),
        1,
        &["--heading", "150", "--roll", "4", "--pitch", "-3"],
    );
    let cfg = s(&dir.path().join("skycompass.toml"));
    // The scaled default lens written out explicitly, as a Kannala–Brandt fisheye with k = 0.
    let f = 1.8e-3 / 3.45e-6 / 4.0;
    let fisheye = format!("{f},{f},305.5,255.5,0,0,0,0");
    let r = skycompass([
        "solve",
        "--config",
        &cfg,
        "--time",
        TIME,
        "--fisheye",
        &fisheye,
        "--fov",
        "69.1",
        "--roll",
        "4",
        "--pitch",
        "-3",
        &s(&frames[0]),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let line = &r.lines()[0];
    let err = heading_diff_deg(num(line, "heading_deg"), 150.0);
    assert!(err.abs() < 0.5, "{err}: {line}");
    let r = skycompass([
        "solve",
        "--config",
        &cfg,
        "--model",
        "rayleigh",
        &s(&frames[0]),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert_eq!(num(&r.lines()[0], "A"), 0.0);
}

#[test]
fn a_lens_without_a_sensor_size_takes_the_frames_size() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(dir.path(), 1, &[]);
    let truth = truth(dir.path());
    let want = num(&truth[0], "heading_deg");
    // The binned camera's lens; the bundled defaults describe the 2448×2048 sensor.
    let lens = "130.43478260869566,305.5,255.5";
    let place = ["--time", TIME, "--lat", LAT, "--lon", LON];
    for extra in [&[][..], &["--sensor", "612x512"][..]] {
        let mut args = vec!["solve", "--equidistant", lens];
        args.extend(place);
        args.extend(extra);
        let f = s(&frames[0]);
        args.push(&f);
        let r = skycompass(&args);
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        let got = num(&r.lines()[0], "heading_deg");
        assert!(heading_diff_deg(got, want).abs() < 0.5, "{got} vs {want}");
        if extra.is_empty() {
            assert!(
                r.stderr.contains("sensor 612x512 taken from"),
                "{}",
                r.stderr
            );
        }
    }
    let r = skycompass(["solve", "--sensor", "612 by 512", &s(&frames[0])]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("WxH"), "{}", r.stderr);
}

#[test]
fn time_hints_name_the_zone_and_what_heading_needs() {
    let dir = tempfile::tempdir().unwrap();
    let frames = simulate(dir.path(), 1, &[]);
    let r = skycompass(["solve", "--time", "2026-06-21T09:00:00", &s(&frames[0])]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("add Z or an offset"), "{}", r.stderr);
    // Without --time: one line on stderr says what heading_deg needs.
    let r = skycompass([
        "solve",
        "--sensor",
        "612x512",
        "--equidistant",
        "130.43478260869566,305.5,255.5",
        &s(&frames[0]),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let hints: Vec<&str> = r
        .stderr
        .lines()
        .filter(|l| l.contains("heading_deg needs"))
        .collect();
    assert_eq!(hints.len(), 1, "{}", r.stderr);
    assert!(r.lines()[0]["heading_deg"].is_null());
}

#[test]
fn simulate_says_what_it_wrote() {
    let dir = tempfile::tempdir().unwrap();
    let r = skycompass([
        "simulate",
        "--out",
        &s(dir.path()),
        "--scale",
        "8",
        "--count",
        "2",
        "--time",
        TIME,
        "--lat",
        LAT,
        "--lon",
        LON,
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    for want in ["wrote 2 frames", "truth.json", "skycompass.toml"] {
        assert!(r.stdout.contains(want), "{want}: {}", r.stdout);
    }
}

#[test]
fn calibrate_refuses_an_unwritable_output_before_the_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("no/such/dir/cal.npy");
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning");
    let t0 = std::time::Instant::now();
    let r = skycompass([
        "calibrate",
        "--recording",
        &s(&fixture.join("turning.mcap")),
        "--config",
        &s(&fixture.join("skycompass.toml")),
        "--out",
        &s(&out),
    ]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(t0.elapsed() < std::time::Duration::from_secs(5));
    assert_eq!(
        r.stderr.matches("cannot write in").count(),
        1,
        "{}",
        r.stderr
    );
    assert_eq!(
        r.stderr.matches("No such file or directory").count(),
        1,
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("--out"), "{}", r.stderr);
}

#[test]
fn calibrate_refuses_a_report_dir_it_cannot_create_before_the_work() {
    let dir = tempfile::tempdir().unwrap();
    // A regular file where the directory should be.
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning");
    let t0 = std::time::Instant::now();
    let r = skycompass([
        "calibrate",
        "--recording",
        &s(&fixture.join("turning.mcap")),
        "--config",
        &s(&fixture.join("skycompass.toml")),
        "--out",
        &s(&dir.path().join("cal.npy")),
        "--report-dir",
        &s(&blocker.join("maps")),
    ]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(t0.elapsed() < std::time::Duration::from_secs(5));
    assert!(
        r.stderr.contains("--report-dir: cannot create") && r.stderr.contains("file/maps"),
        "{}",
        r.stderr
    );
    assert!(!dir.path().join("cal.npy").exists());
}
