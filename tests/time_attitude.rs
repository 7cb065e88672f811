//! Frame times and attitude pairing against recordings rewritten by rosbags.
//!
//! `skycompass simulate` records a vehicle turning at 40°/s (24 binned frames at 10 Hz, pitch
//! 3°, roll −2°, per-unit sensor errors); `scripts/interop/rewrite_recording.py` writes the same
//! images again with rosbags' rosbag2 MCAP writer, with a 100 Hz attitude reference that never
//! falls on a frame's time, in the orders and with the log times of
//! `rewrite_recording.py` (IMU logged before or after its stamp, interleaved after the images,
//! images logged late, a sample without orientation, everything logged an hour later). Each
//! must give the headings of `run`, the evaluation and the calibration of the recording
//! skycompass wrote, to within 0.02°. `scripts/test.sh` provides the Python environment
//! (SKYCOMPASS_PYTHON); without it, outside CI, the tests are skipped with a note.

mod common;

use common::{python, s, skycompass};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The rewritten cases (see `rewrite_recording.py`).
const CASES: [&str; 7] = [
    "ordered",
    "imu_before",
    "imu_after",
    "interleaved",
    "image_late",
    "no_orientation",
    "relogged",
];
/// Heading of the first frame, turn rate (°/s), pitch and roll of the simulated drive.
const DRIVE: [&str; 4] = ["10", "40", "3", "-2"];
const TOLERANCE_DEG: f64 = 0.02;

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    config: PathBuf,
    base: PathBuf,
}

impl Fixture {
    fn case(&self, name: &str) -> PathBuf {
        self.root.join(name).join(format!("{name}.mcap"))
    }
}

fn rewrite(py: &str, base: &Path, root: &Path, case: &str) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/interop/rewrite_recording.py");
    let out = Command::new(py)
        .arg(&script)
        .arg(base)
        .arg(root.join(case))
        .arg(case)
        .args(DRIVE)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{case}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn fixture() -> Option<&'static Fixture> {
    static FIXTURE: OnceLock<Option<Fixture>> = OnceLock::new();
    FIXTURE
        .get_or_init(|| {
            let py = python()?;
            let dir = tempfile::tempdir().unwrap();
            let root = dir.path().to_path_buf();
            let sim = root.join("sim");
            let r = skycompass([
                "simulate",
                "--out",
                &s(&sim),
                "--count",
                "24",
                "--heading",
                DRIVE[0],
                "--heading-step",
                "4",
                "--rate",
                "10",
                "--pitch",
                DRIVE[2],
                "--roll",
                DRIVE[3],
                "--time",
                "2026-06-21T09:00:00Z",
                "--lat",
                "48.1",
                "--lon",
                "11.6",
                "--scale",
                "8",
                "--sensor-errors",
                "7",
                "--recording",
                "base.mcap",
            ]);
            assert_eq!(r.code, Some(0), "{}", r.stderr);
            let base = sim.join("base.mcap");
            for case in CASES.iter().chain(&["short_imu"]) {
                rewrite(&py, &base, &root, case);
            }
            // The simulator's configuration with its true calibration and no listeners.
            let text = std::fs::read_to_string(sim.join("skycompass.toml")).unwrap();
            let mut cfg: toml::Table = text.parse().unwrap();
            cfg.insert(
                "calibration".into(),
                toml::Value::Table(toml::Table::from_iter([(
                    "file".to_string(),
                    toml::Value::String(s(&sim.join("calibration_true.npy"))),
                )])),
            );
            let publish = toml::Table::from_iter([
                ("nmea_udp".to_string(), toml::Value::Array(vec![])),
                ("nmea_tcp".to_string(), toml::Value::String(String::new())),
                ("json_tcp".to_string(), toml::Value::String(String::new())),
                ("http".to_string(), toml::Value::String(String::new())),
            ]);
            cfg.insert("publish".into(), toml::Value::Table(publish));
            let config = root.join("skycompass.toml");
            std::fs::write(&config, toml::to_string(&cfg).unwrap()).unwrap();
            Some(Fixture {
                _dir: dir,
                root,
                config,
                base,
            })
        })
        .as_ref()
}

fn diff(a: f64, b: f64) -> f64 {
    ((a - b + 180.0).rem_euclid(360.0) - 180.0).abs()
}

/// `run` on a recording: every frame's (status, heading, error).
fn run(f: &Fixture, rec: &Path) -> Vec<(String, Option<f64>, Option<String>)> {
    let r = skycompass([
        "run",
        "--config",
        &s(&f.config),
        "--replay",
        &s(rec),
        "--fast",
        "--stdout",
    ]);
    assert_eq!(r.code, Some(0), "{}: {}", rec.display(), r.stderr);
    r.lines()
        .iter()
        .map(|v| {
            // The heading is published only when valid; a degraded frame keeps it in the error.
            (
                v["status"].as_str().unwrap_or_default().to_string(),
                v["heading"].as_f64(),
                v["error"].as_str().map(str::to_string),
            )
        })
        .collect()
}

#[test]
fn run_publishes_the_same_headings_whatever_the_times_and_order() {
    let Some(f) = fixture() else { return };
    let base = run(f, &f.base);
    assert_eq!(base.len(), 24);
    assert!(base.iter().all(|(st, h, _)| st == "valid" && h.is_some()));
    for case in CASES {
        let got = run(f, &f.case(case));
        assert_eq!(got.len(), base.len(), "{case}");
        let worst = got
            .iter()
            .zip(&base)
            .map(|(g, b)| {
                assert_eq!(g.0, "valid", "{case}: {g:?}");
                diff(g.1.unwrap(), b.1.unwrap())
            })
            .fold(0.0, f64::max);
        eprintln!("run {case}: largest heading difference {worst:.6}°");
        assert!(worst <= TOLERANCE_DEG, "{case}: {worst}°");
    }
}

#[test]
fn frames_without_attitude_are_published_degraded() {
    let Some(f) = fixture() else { return };
    let got = run(f, &f.case("short_imu"));
    assert_eq!(got.len(), 24);
    // The IMU ends 0.25 s before the last frame: the last three frames have no sample after
    // them and are published with status invalid and the reason.
    for (i, (status, heading, error)) in got.iter().enumerate() {
        if i < 21 {
            assert_eq!(status, "valid", "frame {i}: {error:?}");
        } else {
            assert_eq!(status, "invalid", "frame {i}");
            assert!(heading.is_none());
            let e = error.as_deref().unwrap_or_default();
            assert!(
                e.starts_with("attitude: recorded /ins/imu: no attitude at")
                    && e.contains("no sample after"),
                "frame {i}: {e}"
            );
        }
    }
    // --strict: the run stops at the first of them, names it, and exits 2.
    let r = skycompass([
        "run",
        "--config",
        &s(&f.config),
        "--replay",
        &s(&f.case("short_imu")),
        "--fast",
        "--stdout",
        "--strict",
    ]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert_eq!(r.lines().len(), 21, "{}", r.stdout);
    assert!(
        r.stderr
            .contains("frame 21: recorded /ins/imu: no attitude at")
            && r.stderr.contains("--strict"),
        "{}",
        r.stderr
    );
}

/// The improved-Berry series at 88° with the true calibration: per-frame errors, mean, STD.
fn evaluate(f: &Fixture, rec: &Path, out: &Path, extra: &[&str]) -> (serde_json::Value, String) {
    let mut args = vec![
        "evaluate".to_string(),
        "--recording".into(),
        s(rec),
        "--config".into(),
        s(&f.config),
        "--out".into(),
        s(out),
        "--fovs".into(),
        "88".into(),
    ];
    args.extend(extra.iter().map(|a| a.to_string()));
    let r = skycompass(&args);
    assert_eq!(r.code, Some(0), "{}: {}", rec.display(), r.stderr);
    let text = std::fs::read_to_string(out.join("evaluation.json")).unwrap();
    (serde_json::from_str(&text).unwrap(), r.stdout)
}

fn series<'a>(v: &'a serde_json::Value, calibration: &str) -> &'a serde_json::Value {
    v["series"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["model"] == "improved-berry" && s["calibration"] == calibration)
        .unwrap_or_else(|| panic!("no series {calibration}"))
}

fn errors(s: &serde_json::Value) -> Vec<f64> {
    s["errors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_f64().expect("a heading"))
        .collect()
}

fn calibrate(f: &Fixture, rec: &Path, out: &Path) -> String {
    let r = skycompass([
        "calibrate",
        "--recording",
        &s(rec),
        "--config",
        &s(&f.config),
        "--out",
        &s(out),
        "--threads",
        "1",
    ]);
    assert_eq!(r.code, Some(0), "{}: {}", rec.display(), r.stderr);
    r.stdout
}

/// The per-unit errors of a calibration file, in file order.
fn units(path: &Path) -> Vec<skycompass::calibration::UnitErrors> {
    let (shape, data) = skycompass::npy::read_f64_file(path).expect("calibration file");
    assert_eq!(shape[1], 22);
    data.chunks(22)
        .map(|row| {
            let p: [f64; 20] = row[2..].try_into().unwrap();
            skycompass::calibration::UnitErrors::from_array(&p)
        })
        .collect()
}

/// Per unit, how far the AOP corrected by one calibration is from the AOP corrected by the
/// other (either way round), degrees, sorted.
fn aop_disagreement(a: &Path, b: &Path) -> Vec<f64> {
    use skycompass::calibrate::unit_fit::aop_error_deg;
    let (ua, ub) = (units(a), units(b));
    assert_eq!(ua.len(), ub.len());
    let mut d: Vec<f64> = ua
        .iter()
        .zip(&ub)
        .map(|(x, y)| {
            let e = aop_error_deg(x, y).zip(aop_error_deg(y, x));
            e.map_or(90.0, |(p, q)| p.max(q))
        })
        .collect();
    d.sort_by(f64::total_cmp);
    d
}

#[test]
fn evaluate_and_calibrate_give_the_same_results_whatever_the_times_and_order() {
    let Some(f) = fixture() else { return };
    let true_cal = format!("true={}", s(&f.base.with_file_name("calibration_true.npy")));
    let work = f.root.join("eval");
    let (base, text) = evaluate(
        f,
        &f.base,
        &work.join("base"),
        &["--calibration", &true_cal],
    );
    assert!(text.contains("24 frames used"), "{text}");
    assert!(text.contains("Heading error mean, RMS and STD"), "{text}");
    let base_series = series(&base, "true");
    let base_errors = errors(base_series);
    let base_cal = work.join("base.npy");
    calibrate(f, &f.base, &base_cal);
    for case in CASES {
        let rec = f.case(case);
        // Evaluation: the same reference for every frame.
        let (v, text) = evaluate(f, &rec, &work.join(case), &["--calibration", &true_cal]);
        assert!(
            text.contains("24 frames used; frame times: 24 from header.stamp"),
            "{case}: {text}"
        );
        assert_eq!(v["input"]["frames_skipped_no_attitude"], 0, "{case}");
        let s = series(&v, "true");
        let worst = errors(s)
            .iter()
            .zip(&base_errors)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let mean = s["mean_deg"].as_f64().unwrap();
        let std = s["std_deg"].as_f64().unwrap();
        let (base_mean, base_std) = (
            base_series["mean_deg"].as_f64().unwrap(),
            base_series["std_deg"].as_f64().unwrap(),
        );
        eprintln!(
            "evaluate {case}: largest per-frame difference {worst:.6}°, mean {mean:.4}° \
             (ordered {base_mean:.4}°), STD {std:.4}° (ordered {base_std:.4}°)"
        );
        assert!(worst <= TOLERANCE_DEG, "{case}: {worst}°");
        assert!((mean - base_mean).abs() <= TOLERANCE_DEG, "{case}");
        assert!((std - base_std).abs() <= TOLERANCE_DEG, "{case}");

        // Calibration: the fitted angles, and the headings it gives.
        let cal = work.join(format!("{case}.npy"));
        calibrate(f, &rec, &cal);
        let d = aop_disagreement(&cal, &base_cal);
        let (p50, p99, max) = (d[d.len() / 2], d[d.len() * 99 / 100], d[d.len() - 1]);
        let label = format!("case={}", common::s(&cal));
        let base_label = format!("ordered={}", common::s(&base_cal));
        let (v, _) = evaluate(
            f,
            &f.base,
            &work.join(format!("{case}_cal")),
            &["--calibration", &label, "--calibration", &base_label],
        );
        let worst_cal = errors(series(&v, "case"))
            .iter()
            .zip(&errors(series(&v, "ordered")))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "calibrate {case}: per-unit AOP disagreement median {p50:.5}°, 99th percentile \
             {p99:.5}°, largest {max:.4}°; largest difference of the calibrated headings \
             {worst_cal:.5}°"
        );
        // Each unit's fit is a continuous function of its data: the AOP its calibration gives
        // moves with the references' interpolation, not by a jump to another stopping point.
        assert!(p99 <= TOLERANCE_DEG, "{case}: {p99}°");
        assert!(worst_cal <= TOLERANCE_DEG, "{case}: {worst_cal}°");
    }
}

#[test]
fn frames_without_attitude_are_skipped_and_counted_or_refused() {
    let Some(f) = fixture() else { return };
    let rec = f.case("short_imu");
    let out = f.root.join("eval_short");
    let true_cal = format!("true={}", s(&f.base.with_file_name("calibration_true.npy")));
    let (v, text) = evaluate(f, &rec, &out, &["--calibration", &true_cal]);
    assert_eq!(v["frames"], 21);
    assert_eq!(v["input"]["frames_skipped_no_attitude"], 3);
    assert!(
        text.contains("3 frames skipped without attitude (first: frame 21: no attitude at"),
        "{text}"
    );
    let r = skycompass([
        "evaluate",
        "--recording",
        &s(&rec),
        "--config",
        &s(&f.config),
        "--out",
        &s(&out),
        "--strict",
    ]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("frame 21: no attitude at") && r.stderr.contains("--strict"),
        "{}",
        r.stderr
    );
}
