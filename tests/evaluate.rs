//! `skycompass calibrate` and `skycompass evaluate` end to end on simulated recordings and
//! frame folders: the files they write, the numbers in them, and the refusals of bad input
//! before any long computation.

mod common;

use common::{s, skycompass};
use serde_json::Value;
use skycompass::measure::Readout;
use skycompass::recording::{FrameMeta, RecordingWriter};
use skycompass::sim::{render, Camera, Scene};
use std::path::Path;
use std::process::Command;

const TIME: &str = "2026-06-21T09:00:00Z";
const LAT: &str = "45.7261";
const LON: &str = "126.6236";

/// A simulated recording of a level camera turned by `step`° per frame, random sensor errors.
fn simulate(dir: &Path, scale: u32, count: u32, step: f64, extra: &[&str]) {
    let mut args: Vec<String> = [
        "simulate",
        "--out",
        &s(dir),
        "--scale",
        &scale.to_string(),
        "--count",
        &count.to_string(),
        "--heading-step",
        &step.to_string(),
        "--time",
        TIME,
        "--lat",
        LAT,
        "--lon",
        LON,
        "--sensor-errors",
        "7",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    args.extend(extra.iter().map(|a| a.to_string()));
    let r = skycompass(&args);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
}

fn std_of(ev: &Value, model: &str, fov: f64, cal: Option<&str>) -> f64 {
    ev["series"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| {
            s["model"] == model
                && (s["fov_deg"].as_f64().unwrap() - fov).abs() < 1e-9
                && s["calibration"].as_str() == cal
        })
        .and_then(|s| s["std_deg"].as_f64())
        .unwrap_or_else(|| panic!("no series {model} {fov} {cal:?}"))
}

/// `calibrate` of the recording `simulate` wrote into `sim`, to `out`.
fn calibrate_simulated(sim: &Path, out: &Path, extra: &[&str]) -> common::Run {
    let mut args = vec![
        "calibrate".to_string(),
        "--recording".into(),
        s(&sim.join("rec.mcap")),
        "--config".into(),
        s(&sim.join("skycompass.toml")),
        "--out".into(),
        s(out),
    ];
    args.extend(extra.iter().map(|a| a.to_string()));
    skycompass(&args)
}

#[test]
fn calibrate_then_evaluate_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("sim");
    simulate(&sim, 8, 72, 5.0, &["--recording", "rec.mcap"]);
    let cal = dir.path().join("cal.npy");
    let report = dir.path().join("report.json");
    let maps = dir.path().join("maps");
    let r = calibrate_simulated(
        &sim,
        &cal,
        &["--report", &s(&report), "--report-dir", &s(&maps)],
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    // numpy loads what `calibrate` and `simulate` wrote: (N, 22) float64, C order, the values
    // skycompass reads back.
    if let Some(py) = common::python() {
        let truth = sim.join("calibration_true.npy");
        let views = common::numpy_reads(&py, &[&cal, &truth]);
        for (path, view) in [&cal, &truth].into_iter().zip(&views) {
            let (shape, values) = skycompass::npy::read_f64_file(path).unwrap();
            assert_eq!(shape.len(), 2);
            assert!(shape[0] > 0 && shape[1] == 22, "{shape:?}");
            common::assert_numpy_read(view, &shape, &values);
        }
    }
    // The calibration maps: the stated sizes, every map's title and colour bar, the bounds.
    use skycompass::figures::calibration_maps::{
        BOUND_LABEL, HIST_SIZE, MAPS_SIZE, RESIDUAL_LEGEND, RESIDUAL_TITLES, TITLES,
    };
    let png = image::open(maps.join("calibration_maps.png")).unwrap();
    assert_eq!((png.width(), png.height()), MAPS_SIZE);
    let png = image::open(maps.join("calibration_histograms.png")).unwrap();
    assert_eq!((png.width(), png.height()), HIST_SIZE);
    let texts = svg_texts(&maps.join("calibration_maps.svg"));
    for t in TITLES.iter().chain(&RESIDUAL_TITLES) {
        let at = texts
            .iter()
            .position(|x| x == t)
            .unwrap_or_else(|| panic!("{t}"));
        // Five colour-bar labels, rising, after each title.
        let bar: Vec<f64> = texts[at + 1..at + 6]
            .iter()
            .map(|v| v.parse().unwrap())
            .collect();
        assert!(bar.windows(2).all(|w| w[1] > w[0]), "{t}: {bar:?}");
    }
    let texts = svg_texts(&maps.join("calibration_histograms.svg"));
    assert_eq!(
        texts.iter().filter(|t| t.starts_with(BOUND_LABEL)).count(),
        7
    );
    for t in RESIDUAL_LEGEND {
        assert!(texts.iter().any(|x| x == t), "{t}");
    }
    assert!(
        r.stdout.contains("calibrated") && r.stdout.contains("72 frames"),
        "{}",
        r.stdout
    );
    // A clean calibration leans on no bound.
    assert!(!r.stdout.contains("warning"), "{}", r.stdout);
    let rep: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(rep["frames"], 72);
    assert!(
        rep["aop_rms_after_deg"].as_f64().unwrap()
            < 0.3 * rep["aop_rms_before_deg"].as_f64().unwrap()
    );
    let cal_loaded = skycompass::calibration::Calibration::load(&cal).unwrap();
    assert_eq!(
        cal_loaded.units.len() as u64,
        rep["units_calibrated"].as_u64().unwrap()
    );

    let out = dir.path().join("ev");
    let r = skycompass([
        "evaluate",
        "--recording",
        &s(&sim.join("rec.mcap")),
        "--config",
        &s(&sim.join("skycompass.toml")),
        "--out",
        &s(&out),
        "--calibration",
        &format!("field={}", s(&cal)),
        "--calibration",
        &format!("truth={}", s(&sim.join("calibration_true.npy"))),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    for t in [
        "Table II",
        "Table III",
        "Table IV",
        "improved-berry",
        "FOV 51.8°",
    ] {
        assert!(r.stdout.contains(t), "{t}: {}", r.stdout);
    }
    let ev: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("evaluation.json")).unwrap())
            .unwrap();
    assert_eq!(ev["frames"], 72);
    let before = std_of(&ev, "improved-berry", 88.0, None);
    let field = std_of(&ev, "improved-berry", 88.0, Some("field"));
    let truth = std_of(&ev, "improved-berry", 88.0, Some("truth"));
    println!("heading STD at 88°: uncalibrated {before:.3}°, field calibration {field:.3}°, true calibration {truth:.3}°");
    assert!(field < 1.3 * truth.max(0.03), "{field} vs {truth}");
    assert!(before > 3.0 * field, "{before} vs {field}");
    assert_eq!(ev["similarity"].as_array().unwrap().len(), 3);
    // The heading error figure: its axes, and a legend entry for exactly the series at the
    // configured FOV, with their statistics from evaluation.json.
    let img = image::open(out.join("heading_error.png")).unwrap();
    let texts = svg_texts(&out.join("heading_error.svg"));
    use skycompass::figures::heading::{BEARING_AXIS, ERROR_AXIS, FRAME_AXIS};
    for (axis, n) in [(FRAME_AXIS, 1), (BEARING_AXIS, 1), (ERROR_AXIS, 2)] {
        assert_eq!(texts.iter().filter(|t| *t == axis).count(), n, "{axis}");
    }
    let legend: Vec<&String> = texts.iter().filter(|t| t.contains(": mean ")).collect();
    let expected: Vec<String> = ev["series"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["fov_deg"] == 88.0)
        .map(|s| {
            let label = match s["calibration"].as_str() {
                Some(c) => format!("{}, calibration {c}", s["model"].as_str().unwrap()),
                None => format!("{}, uncalibrated", s["model"].as_str().unwrap()),
            };
            let f = |k: &str| format!("{:.3}°", s[k].as_f64().unwrap());
            format!(
                "{label}: mean {}, STD {}, RMS {}",
                f("mean_deg"),
                f("std_deg"),
                f("rms_deg")
            )
        })
        .collect();
    assert_eq!(expected.len(), 9);
    assert_eq!(legend, expected.iter().collect::<Vec<_>>());
    assert_eq!((img.width(), img.height()), (1600, 60 + 960 + 30 + 9 * 30));
    // Fig. 6 of frame 0: wide, with its caption naming the frame, model and calibration.
    let img = image::open(out.join("aop_frame_0.png")).unwrap();
    assert_eq!((img.width(), img.height()), (1976, 760));
    let texts = svg_texts(&out.join("aop_frame_0.svg"));
    assert!(
        texts[0].starts_with(
            "Frame 0, 2026-06-21 09:00:00.000 UTC: improved-berry model, calibration “field”"
        ),
        "{}",
        texts[0]
    );
    assert!(
        texts[1].starts_with("reference heading 0.00°, measured heading "),
        "{}",
        texts[1]
    );
    assert!(texts
        .iter()
        .any(|t| t == skycompass::figures::aop::RESIDUAL_BAR));
}

/// The text elements of an SVG file, unescaped.
fn svg_texts(path: &Path) -> Vec<String> {
    let svg = std::fs::read_to_string(path).unwrap();
    svg.split("<text")
        .skip(1)
        .map(|t| {
            let body = &t[t.find('>').unwrap() + 1..t.find("</text>").unwrap()];
            body.trim()
                .replace("&lt;", "<")
                .replace("&gt;", ">")
                .replace("&apos;", "'")
                .replace("&quot;", "\"")
                .replace("&amp;", "&")
        })
        .collect()
}

/// A folder of `count` simulated frames (binned by 8) in `dir`/sim and its truth.json.
fn simulated_folder(dir: &Path, count: u32, step: f64) -> (std::path::PathBuf, Vec<Value>) {
    let sim = dir.join("sim");
    simulate(&sim, 8, count, step, &[]);
    let truth = std::fs::read_to_string(sim.join("truth.json")).unwrap();
    (sim, serde_json::from_str(&truth).unwrap())
}

#[test]
fn evaluate_a_folder_of_frames_with_a_csv() {
    let dir = tempfile::tempdir().unwrap();
    let (sim, truth) = simulated_folder(dir.path(), 8, 45.0);
    let mut csv = String::from("file,time,heading,pitch,roll\n");
    for t in &truth {
        csv += &format!(
            "{},{},{},0,0\n",
            t["file"].as_str().unwrap(),
            t["time"].as_str().unwrap(),
            t["heading_deg"]
        );
    }
    std::fs::write(dir.path().join("refs.csv"), csv).unwrap();
    let out = dir.path().join("ev");
    let r = skycompass([
        "evaluate",
        "--frames",
        &s(&sim),
        "--attitude",
        &s(&dir.path().join("refs.csv")),
        "--config",
        &s(&sim.join("skycompass.toml")),
        "--out",
        &s(&out),
        "--fovs",
        "69.1,88",
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let ev: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("evaluation.json")).unwrap())
            .unwrap();
    assert_eq!(ev["frames"], 8);
    assert!(std_of(&ev, "improved-berry", 69.1, None) < 2.0);
}

#[test]
fn bad_input_is_refused_before_the_work() {
    let dir = tempfile::tempdir().unwrap();
    let cal = dir.path().join("cal.npy");
    std::fs::write(&cal, b"previous calibration").unwrap();
    let run_calibrate = |rec: &Path, cfg: &Path| {
        skycompass([
            "calibrate",
            "--recording",
            &s(rec),
            "--config",
            &s(cfg),
            "--out",
            &s(&cal),
        ])
    };

    // Too few headings: 30 frames, all at the same heading.
    let same = dir.path().join("same");
    simulate(&same, 8, 30, 0.0, &["--recording", "rec.mcap"]);
    let r = run_calibrate(&same.join("rec.mcap"), &same.join("skycompass.toml"));
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("too few frames or headings") && r.stderr.contains("1 distinct"),
        "{}",
        r.stderr
    );

    // Too few frames.
    let few = dir.path().join("few");
    simulate(&few, 8, 12, 30.0, &["--recording", "rec.mcap"]);
    let r = run_calibrate(&few.join("rec.mcap"), &few.join("skycompass.toml"));
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("12 frames"), "{}", r.stderr);

    // Frames that do not match the lens and sensor of the configuration.
    let other = dir.path().join("other");
    simulate(&other, 16, 1, 0.0, &[]);
    let r = run_calibrate(&few.join("rec.mcap"), &other.join("skycompass.toml"));
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("306×256") && r.stderr.contains("152×128"),
        "{}",
        r.stderr
    );

    // A recording without attitude.
    let rec = dir.path().join("noatt.mcap");
    let mut w = RecordingWriter::create(&rec).unwrap();
    let cam = Camera::phx050s(8);
    let img = render(&Scene::default(), &cam, 1).unwrap();
    let t0: chrono::DateTime<chrono::Utc> = TIME.parse().unwrap();
    for i in 0..3 {
        w.write_frame(
            t0 + chrono::Duration::milliseconds(100 * i),
            &img,
            &FrameMeta::default(),
        )
        .unwrap();
    }
    w.finish().unwrap();
    let r = run_calibrate(&rec, &few.join("skycompass.toml"));
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("no attitude reference on /ins/imu") && r.stderr.contains("--attitude"),
        "{}",
        r.stderr
    );

    // Nothing was written over the existing file.
    assert_eq!(std::fs::read(&cal).unwrap(), b"previous calibration");
}

#[test]
fn a_signal_stops_the_calibration_without_writing() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("sim");
    simulate(&sim, 2, 72, 5.0, &["--recording", "rec.mcap"]);
    let cal = dir.path().join("cal.npy");
    std::fs::write(&cal, b"previous calibration").unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_skycompass"))
        .args([
            "calibrate",
            "--recording",
            &s(&sim.join("rec.mcap")),
            "--config",
            &s(&sim.join("skycompass.toml")),
            "--out",
            &s(&cal),
        ])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(700));
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_eq!(std::fs::read(&cal).unwrap(), b"previous calibration");
}

/// A recording of the binned camera with these sensor errors, turned 15° per frame, and its
/// attitude as a CSV: (recording, CSV, configuration).
fn recording_with_a_csv(
    dir: &Path,
    errors: skycompass::sim::SensorErrors,
) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    use skycompass::sun::{sun_position, Atmosphere, Position};
    // The configuration (sensor, lens, location) of the binned camera.
    let cfgdir = dir.join("cfg");
    simulate(&cfgdir, 8, 1, 0.0, &[]);
    let mut cam = Camera::phx050s(8);
    cam.errors = errors;
    let pos = Position {
        lat: LAT.parse().unwrap(),
        lon: LON.parse().unwrap(),
        alt: 0.0,
    };
    let rec = dir.join("rec.mcap");
    let mut w = RecordingWriter::create(&rec).unwrap();
    let t0: chrono::DateTime<chrono::Utc> = TIME.parse().unwrap();
    let mut csv = String::from("time,heading,pitch,roll\n");
    for i in 0..24 {
        let t = t0 + chrono::Duration::milliseconds(500 * i);
        let heading = 15.0 * i as f64;
        let sun = sun_position(&t, &pos, Some(Atmosphere::default())).unwrap();
        let img = render(
            &Scene {
                sun,
                heading_deg: heading,
                ..Scene::default()
            },
            &cam,
            i as u64,
        )
        .unwrap();
        w.write_frame(t, &img, &FrameMeta::default()).unwrap();
        csv += &format!("{},{heading},0,0\n", t.to_rfc3339());
    }
    w.finish().unwrap();
    let att = dir.join("att.csv");
    std::fs::write(&att, csv).unwrap();
    (rec, att, cfgdir.join("skycompass.toml"))
}

/// `calibrate` of a recording with its attitude in a CSV.
fn calibrate_with_a_csv(rec: &Path, att: &Path, cfg: &Path, out: &Path) -> common::Run {
    skycompass([
        "calibrate",
        "--recording",
        &s(rec),
        "--attitude",
        &s(att),
        "--config",
        &s(cfg),
        "--out",
        &s(out),
        "--threads",
        "1",
    ])
}

#[test]
fn calibrate_a_recording_with_an_attitude_csv() {
    use skycompass::calibration::ErrorBounds;
    use skycompass::sim::SensorErrors;
    let dir = tempfile::tempdir().unwrap();
    let errors = SensorErrors::Random {
        seed: 7,
        bounds: ErrorBounds::PAPER,
    };
    let (rec, att, cfg) = recording_with_a_csv(dir.path(), errors);
    let cal = dir.path().join("cal.npy");
    let r = calibrate_with_a_csv(&rec, &att, &cfg, &cal);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("24 frames (24 distinct"), "{}", r.stdout);
    // Errors within the bounds of Sec. IV-C: no warning about bounds.
    assert!(!r.stdout.contains("warning"), "{}", r.stdout);
    let c = skycompass::calibration::Calibration::load(&cal).unwrap();
    assert!(c.units.len() > 1500);
}

/// Sensor errors three times the bounds of Sec. IV-C: the unit fits end on the bounds, and
/// the summary says how many parameters do, with a hint.
#[test]
fn calibrate_warns_when_the_sensor_errors_exceed_the_bounds() {
    use skycompass::calibration::ErrorBounds;
    use skycompass::sim::SensorErrors;
    let dir = tempfile::tempdir().unwrap();
    let p = ErrorBounds::PAPER;
    let wide = |(lo, hi): (f64, f64)| {
        let (mid, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0);
        (mid - 3.0 * half, mid + 3.0 * half)
    };
    let errors = SensorErrors::Random {
        seed: 7,
        bounds: ErrorBounds {
            lambda: wide(p.lambda),
            delta: wide(p.delta),
            beta: wide(p.beta),
            eta: wide(p.eta),
            alpha_dev: 3.0 * p.alpha_dev,
        },
    };
    let (rec, att, cfg) = recording_with_a_csv(dir.path(), errors);
    let r = calibrate_with_a_csv(&rec, &att, &cfg, &dir.path().join("cal.npy"));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    println!("{}", r.stdout);
    let line = r
        .stdout
        .lines()
        .find(|l| l.contains("of the fitted unit parameters sit on a bound"))
        .unwrap_or_else(|| panic!("no warning about the unit bounds: {}", r.stdout));
    let share: f64 = line
        .strip_prefix("warning: ")
        .and_then(|l| l.split(" % ").next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!(share > 5.0 && share <= 100.0, "{line}");
    assert!(
        line.ends_with(
            "sit on a bound of Sec. IV-C; the sensor's errors may exceed them, or the model or \
             the reference attitude may not fit the data"
        ),
        "{line}"
    );
}

/// A sky beyond the atmosphere's bounds (k2 = 4 where `solver.bounds.k2` ends at 2): the
/// summary names the parameter, the bound and its key.
#[test]
fn calibrate_warns_when_the_atmosphere_sits_on_its_bound() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("sim");
    simulate(&sim, 8, 24, 15.0, &["--recording", "rec.mcap", "--k2", "4"]);
    let r = calibrate_simulated(&sim, &dir.path().join("cal.npy"), &[]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let warnings: Vec<&str> = r
        .stdout
        .lines()
        .filter(|l| l.starts_with("warning:"))
        .collect();
    assert_eq!(
        warnings,
        [
            "warning: the fitted atmosphere's k2 = 2 sits on its upper bound in 24 of 24 frames \
             (solver.bounds.k2 = [0.5, 2]); widen the bound or check the attitude reference and \
             the model"
        ],
        "{}",
        r.stdout
    );
}

/// Frames without a heading are counted with their reasons: here the residual limit, set
/// below what any fit reaches.
#[test]
fn evaluate_names_why_frames_have_no_heading() {
    let dir = tempfile::tempdir().unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning");
    let mut cfg = skycompass::config::Config::load(&fixture.join("skycompass.toml")).unwrap();
    cfg.quality.max_residual_deg = 0.001;
    let cfg_path = dir.path().join("skycompass.toml");
    std::fs::write(&cfg_path, cfg.to_toml_string().unwrap()).unwrap();
    let out = dir.path().join("ev");
    let r = skycompass([
        "evaluate",
        "--recording",
        &s(&fixture.join("turning.mcap")),
        "--config",
        &s(&cfg_path),
        "--out",
        &s(&out),
        "--fovs",
        "88",
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let line = r
        .stdout
        .lines()
        .find(|l| l.contains("without a heading are left out"))
        .unwrap_or_else(|| panic!("{}", r.stdout));
    // Three models at one FOV, 20 frames each.
    assert!(
        line.contains("(60 frame solutions") && line.contains("residual_too_large: 60"),
        "{line}"
    );
    assert!(
        r.stdout.contains("quality.max_residual_deg"),
        "{}",
        r.stdout
    );
    let ev: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("evaluation.json")).unwrap())
            .unwrap();
    assert_eq!(ev["series"][0]["failed_reasons"]["residual_too_large"], 20);
}

/// The recording `simulate` wrote into `sim` as a camera reading out through `readout` into
/// frames of `size` delivers it, with that readout in each frame's metadata when `recorded`
/// (else the frames say nothing of it, as a camera mirrored by `[sensor]` records them); the
/// attitude samples copied.
fn read_out_copy(sim: &Path, out: &Path, readout: Readout, size: (u32, u32), recorded: bool) {
    use skycompass::recording::{RecordedMessage, Recording};
    let reader = Recording::open(sim.join("rec.mcap")).unwrap();
    let mut w = RecordingWriter::create(out).unwrap();
    let (mut frames, mut samples) = (0, 0);
    for msg in reader.messages() {
        match msg.unwrap() {
            RecordedMessage::Frame(f) => {
                let img = skycompass::sim::read_out(&f.image, &readout, size.0, size.1).unwrap();
                let meta = f.meta.clone().unwrap_or_default();
                let meta = if recorded {
                    FrameMeta {
                        reverse_x: readout.reverse_x,
                        reverse_y: readout.reverse_y,
                        sensor_width: Some(readout.sensor_width),
                        sensor_height: Some(readout.sensor_height),
                        offset_x: Some(readout.offset_x),
                        offset_y: Some(readout.offset_y),
                        ..meta
                    }
                } else {
                    meta
                };
                w.write_frame(f.time, &img, &meta).unwrap();
                frames += 1;
            }
            RecordedMessage::Imu(i) => {
                w.write_imu(i.time, i.heading_deg, i.pitch_deg, i.roll_deg)
                    .unwrap();
                samples += 1;
            }
            _ => {}
        }
    }
    w.finish().unwrap();
    assert_eq!((frames, samples), (36, 36));
}

/// Per-frame heading errors of the improved-Berry series at 88° with `calibration`.
fn frame_errors(ev: &Value, calibration: &str) -> Vec<f64> {
    ev["series"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| {
            s["model"] == "improved-berry"
                && (s["fov_deg"].as_f64().unwrap() - 88.0).abs() < 1e-9
                && s["calibration"] == calibration
        })
        .unwrap_or_else(|| panic!("no series {calibration}"))["errors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_f64().expect("a heading"))
        .collect()
}

#[test]
fn mirrored_and_cropped_frames_are_calibrated_and_evaluated_in_sensor_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("sim");
    simulate(&sim, 8, 36, 10.0, &["--recording", "rec.mcap"]);
    let full = Readout::full(306, 256);
    let roi = dir.path().join("roi.mcap");
    let cropped = Readout {
        offset_x: 50,
        offset_y: 40,
        reverse_x: true,
        reverse_y: true,
        ..full
    };
    read_out_copy(&sim, &roi, cropped, (200, 180), true);
    // A camera mirrored by the configuration's [sensor] reverse_x, reverse_y: its frames say
    // nothing of the readout.
    let mirrored = dir.path().join("mirrored.mcap");
    let both = Readout {
        reverse_x: true,
        reverse_y: true,
        ..full
    };
    read_out_copy(&sim, &mirrored, both, (306, 256), false);
    let cfg = sim.join("skycompass.toml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let mirrored_cfg = dir.path().join("mirrored.toml");
    assert!(
        text.contains("reverse_x = false\nreverse_y = false\n"),
        "{text}"
    );
    std::fs::write(
        &mirrored_cfg,
        text.replace(
            "reverse_x = false\nreverse_y = false\n",
            "reverse_x = true\nreverse_y = true\n",
        ),
    )
    .unwrap();
    let truth = format!("truth={}", s(&sim.join("calibration_true.npy")));
    let mut results = Vec::new();
    for (name, rec, cfg) in [
        ("full", sim.join("rec.mcap"), cfg.clone()),
        ("roi", roi.clone(), cfg.clone()),
        ("mirrored", mirrored, mirrored_cfg),
    ] {
        let cal = dir.path().join(format!("{name}.npy"));
        let r = skycompass([
            "calibrate",
            "--recording",
            &s(&rec),
            "--config",
            &s(&cfg),
            "--out",
            &s(&cal),
            "--threads",
            "1",
        ]);
        assert_eq!(r.code, Some(0), "{name}: {}", r.stderr);
        let out = dir.path().join(format!("ev_{name}"));
        let r = skycompass([
            "evaluate",
            "--recording",
            &s(&rec),
            "--config",
            &s(&cfg),
            "--out",
            &s(&out),
            "--calibration",
            &truth,
            "--calibration",
            &format!("field={}", s(&cal)),
        ]);
        assert_eq!(r.code, Some(0), "{name}: {}", r.stderr);
        let ev: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("evaluation.json")).unwrap())
                .unwrap();
        assert_eq!(ev["frames"], 36, "{name}");
        results.push((
            std::fs::read(&cal).unwrap(),
            frame_errors(&ev, "truth"),
            frame_errors(&ev, "field"),
        ));
    }
    // The region of interest holds the whole 88° field of view: read back through the
    // recorded readout, every unit the tools use sees the same pixels, so the results are the
    // full sensor's, to rounding: the dark margin outside the region changes the order of a
    // few sums, and the per-unit fits, which stop at their Newton tolerance, carry that
    // last-bit difference to about 2e-8 of a parameter and 1e-8° of a heading.
    // The configuration's mirrored readout is read back the same way, into the same pixels.
    let full = &results[0];
    let close = |a: &[f64], b: &[f64], tol: f64| {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    };
    assert!(
        full.1.iter().any(|e| e.abs() > 1e-3),
        "a heading error to compare"
    );
    for (name, other) in [("roi", &results[1]), ("mirrored", &results[2])] {
        assert!(
            close(&full.1, &other.1, 1e-9),
            "{name}: true calibration: {:?} against {:?}",
            full.1,
            other.1
        );
        assert!(
            close(&full.2, &other.2, 1e-7),
            "{name}: fitted calibration: {:?} against {:?}",
            full.2,
            other.2
        );
    }
    let values = |bytes: &[u8]| -> Vec<f64> {
        let path = std::env::temp_dir().join(format!("cal-{}.npy", std::process::id()));
        std::fs::write(&path, bytes).unwrap();
        let (_, data) = skycompass::npy::read_f64_file(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        data
    };
    // The same pixels, the same calibration, to the per-unit fits' tolerance.
    let a = values(&full.0);
    for (name, other) in [("roi", &results[1]), ("mirrored", &results[2])] {
        let b = values(&other.0);
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        println!("{name}: fitted calibrations: largest parameter difference {worst:e}");
        assert!(a.len() == b.len() && worst < 1e-6, "{name}: {worst}");
    }
}

/// A folder of 24 good frames and three that cannot be used: a truncated PNG, a directory and
/// a dangling symlink named like frames. `evaluate` and `calibrate` skip the three with a
/// warning naming each and count them in their summaries; `--strict` refuses the folder at
/// the first, named; a folder of nothing usable is refused.
#[test]
fn unreadable_files_of_a_frame_folder_are_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let (sim, truth) = simulated_folder(dir.path(), 24, 15.0);
    let png = std::fs::read(sim.join(truth[0]["file"].as_str().unwrap())).unwrap();
    std::fs::write(sim.join("truncated.png"), &png[..png.len() / 2]).unwrap();
    std::fs::create_dir(sim.join("directory.png")).unwrap();
    std::os::unix::fs::symlink(sim.join("gone.png"), sim.join("dangling.png")).unwrap();
    let bad = ["truncated.png", "directory.png", "dangling.png"];
    let row = |file: &str, t: &Value| {
        format!(
            "{file},{},{},0,0\n",
            t["time"].as_str().unwrap(),
            t["heading_deg"]
        )
    };
    let mut csv = String::from("file,time,heading,pitch,roll\n");
    for (i, t) in truth.iter().enumerate() {
        if let Some(b) = bad.get(i) {
            csv += &row(b, t);
        }
        csv += &row(t["file"].as_str().unwrap(), t);
    }
    let refs = dir.path().join("refs.csv");
    std::fs::write(&refs, csv).unwrap();
    let cfg = sim.join("skycompass.toml");
    let input = |extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = ["--frames", &s(&sim), "--attitude", &s(&refs)]
            .iter()
            .map(|x| x.to_string())
            .collect();
        a.extend(["--config".to_string(), s(&cfg)]);
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    let warned = |stderr: &str| {
        for (file, why) in [
            ("truncated.png", "corrupt or truncated"),
            ("directory.png", "cannot read file"),
            ("dangling.png", "cannot read file"),
        ] {
            let line = stderr
                .lines()
                .find(|l| l.contains(file))
                .unwrap_or_else(|| panic!("no warning for {file}: {stderr}"));
            assert!(line.contains(why) && line.contains("skipped"), "{line}");
        }
    };
    let summary = "3 frame files skipped as unreadable (first: ";

    let out = dir.path().join("ev");
    let mut args = vec!["evaluate".to_string()];
    args.extend(input(&["--out", &s(&out), "--fovs", "88"]));
    let r = skycompass(&args);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    warned(&r.stderr);
    assert!(
        r.stdout.contains(&format!("24 frames used; {summary}")),
        "{}",
        r.stdout
    );
    assert!(r.stdout.contains("truncated.png"), "{}", r.stdout);
    let ev: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("evaluation.json")).unwrap())
            .unwrap();
    assert_eq!(ev["frames"], 24);
    assert_eq!(ev["input"]["frames"], 24);
    assert_eq!(ev["input"]["frames_skipped_unreadable"], 3);
    let first = ev["input"]["first_unreadable"].as_str().unwrap();
    assert!(
        first.contains("truncated.png") && first.contains("truncated"),
        "{first}"
    );
    assert!(std_of(&ev, "improved-berry", 88.0, None) < 2.0);

    let cal = dir.path().join("cal.npy");
    let report = dir.path().join("cal.json");
    let mut args = vec!["calibrate".to_string()];
    args.extend(input(&[
        "--out",
        &s(&cal),
        "--report",
        &s(&report),
        "--threads",
        "2",
    ]));
    let r = skycompass(&args);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    warned(&r.stderr);
    assert!(r.stdout.contains("24 frames (24 distinct"), "{}", r.stdout);
    assert!(r.stdout.contains(summary), "{}", r.stdout);
    let rep: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(rep["input"]["frames_skipped_unreadable"], 3);
    assert_eq!(rep["frames"], 24);

    // --strict: refused at the first, by name, before any work; nothing written.
    std::fs::remove_file(&cal).unwrap();
    for command in ["evaluate", "calibrate"] {
        let out = dir.path().join("strict");
        let mut args = vec![command.to_string()];
        args.extend(input(&["--out", &s(&out), "--strict"]));
        let r = skycompass(&args);
        assert_eq!(r.code, Some(2), "{command}: {}", r.stderr);
        let err = r.stderr.lines().last().unwrap_or("");
        assert!(
            err.contains("truncated.png")
                && err.contains("corrupt or truncated")
                && err.contains("--strict"),
            "{command}: {}",
            r.stderr
        );
        assert!(!out.exists(), "{command}");
    }

    // Nothing usable.
    let csv: String = std::fs::read_to_string(&refs)
        .unwrap()
        .lines()
        .filter(|l| l.starts_with("file") || bad.iter().any(|b| l.starts_with(b)))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&refs, csv).unwrap();
    let mut args = vec!["evaluate".to_string()];
    args.extend(input(&["--out", &s(&out)]));
    let r = skycompass(&args);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr
            .contains("none of the 3 frame files listed can be read"),
        "{}",
        r.stderr
    );
}

/// A configuration for another sensor size is refused naming both sizes, also when its
/// [sensor] mirrors the readout: the mirroring is of the whole configured sensor, and frames
/// of another size are not padded into it.
#[test]
fn frames_of_another_size_are_refused_also_under_a_mirroring_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("sim");
    simulate(&sim, 8, 2, 20.0, &["--recording", "rec.mcap"]);
    let text = std::fs::read_to_string(sim.join("skycompass.toml")).unwrap();
    assert!(text.contains("width = 306\nheight = 256\n"), "{text}");
    for reverse in ["false", "true"] {
        let cfg = dir.path().join(format!("reverse_{reverse}.toml"));
        std::fs::write(
            &cfg,
            text.replace("width = 306\nheight = 256\n", "width = 612\nheight = 512\n")
                .replace("reverse_x = false", &format!("reverse_x = {reverse}")),
        )
        .unwrap();
        for command in ["evaluate", "calibrate"] {
            let out = dir.path().join(format!("{command}_{reverse}"));
            let r = skycompass([
                command,
                "--recording",
                &s(&sim.join("rec.mcap")),
                "--config",
                &s(&cfg),
                "--out",
                &s(&out),
            ]);
            assert_eq!(
                r.code,
                Some(2),
                "{command}, reverse_x = {reverse}: {}",
                r.stderr
            );
            assert!(
                r.stderr.contains("306×256") && r.stderr.contains("612×512"),
                "{command}, reverse_x = {reverse}: {}",
                r.stderr
            );
        }
    }
}
