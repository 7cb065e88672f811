//! Trust in a heading and its 1-σ, on skies the project did not make. Frames come from an
//! independent renderer (`scripts/interop/render_sky.py`: every raw pixel at its own view
//! direction, Poisson shot noise, read noise and quantisation, the Berry family written from the
//! physics, and pyskylumos's Pan and QuEEN models) and are solved by the real binary:
//!
//! - the fit's heading error against the Cramér–Rao bound the renderer computes from its own
//!   per-pixel noise model, and against the paper's L1 method (scipy Powell) on the same frames;
//! - the reported `heading_std_deg` against the real error, on matched and mismatched skies;
//! - a table of set-up mistakes, each solved within 3σ, flagged invalid or refused, with a
//!   reason.
//!
//! `scripts/test.sh` provides the Python environment (SKYCOMPASS_PYTHON, with numpy, scipy,
//! astropy and pyskylumos).

mod common;

use common::{python, rms, s, skycompass};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// Renders `frames` (render_sky.py specs) into `dir`; returns the truth per frame name.
fn render(py: &str, dir: &Path, frames: &[Value]) -> BTreeMap<String, Value> {
    common::render_sky(py, dir, "spec.json", frames);
    let truth: BTreeMap<String, Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    truth
}

/// Solves frames `names` of `dir` in one `solve` run with `config` and extra arguments. Frames
/// of one sky track each other; a frame of another sky is searched cold (its start explains
/// the sky far worse than the last fit).
fn solve(dir: &Path, config: &str, names: &[String], extra: &[String]) -> Vec<Value> {
    let cfg = dir.join(format!("cfg-{}.toml", names.len()));
    std::fs::write(&cfg, config).unwrap();
    let mut args = vec!["solve".to_string(), "--config".into(), s(&cfg)];
    args.extend(extra.iter().cloned());
    args.extend(names.iter().map(|n| s(&dir.join(format!("{n}.pgm")))));
    let run = skycompass(&args);
    let lines = run.lines();
    assert_eq!(lines.len(), names.len(), "{}", run.stderr);
    lines
}

/// Signed difference a − b of two angles, degrees in (−180, 180].
fn diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

fn num(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64)
}

/// An improved-Berry sky of the renderer.
fn berry_frame(name: &str, geometry: usize, seed: u64, extra: Value) -> Value {
    let g = geometry % 6;
    let el = [22.0, 34.0, 46.0, 28.0, 40.0, 52.0][g];
    let a = [0.15, 0.2, 0.25, 0.3, 0.18, 0.22][g];
    let k1 = [1.4, 1.2, 0.9, 1.6, 1.1, 1.3][g];
    let k2 = [0.8, 0.9, 1.2, 0.7, 1.0, 1.1][g];
    let mut v = json!({
        "name": name,
        "model": "improved-berry",
        "sun_azimuth_deg": 140.0 + 23.0 * geometry as f64,
        "sun_elevation_deg": el,
        "heading_deg": (37.0 + 71.0 * geometry as f64) % 360.0,
        "A": a,
        "k1": k1,
        "k2": k2,
        "dop_max": 0.7,
        "seed": seed,
    });
    if let (Some(o), Some(e)) = (v.as_object_mut(), extra.as_object()) {
        for (k, x) in e {
            o.insert(k.clone(), x.clone());
        }
    }
    v
}

/// One configuration of the efficiency test.
struct Case {
    label: &'static str,
    binning: u32,
    exposure: f64,
    bits: u32,
    geometries: usize,
    seeds: u64,
}

struct Solved {
    label: &'static str,
    err: f64,
    std: f64,
    crb: f64,
}

fn efficiency_frames(py: &str, root: &Path) -> Vec<Solved> {
    let cases = [
        Case {
            label: "binned ×4, 8-bit",
            binning: 4,
            exposure: 0.4,
            bits: 8,
            geometries: 6,
            seeds: 6,
        },
        Case {
            label: "binned ×4, 8-bit low light",
            binning: 4,
            exposure: 0.05,
            bits: 8,
            geometries: 6,
            seeds: 5,
        },
        Case {
            label: "binned ×4, 12-bit",
            binning: 4,
            exposure: 0.4,
            bits: 12,
            geometries: 6,
            seeds: 4,
        },
        Case {
            label: "full resolution, 8-bit",
            binning: 1,
            exposure: 0.4,
            bits: 8,
            geometries: 2,
            seeds: 4,
        },
        Case {
            label: "full resolution, 8-bit low light",
            binning: 1,
            exposure: 0.05,
            bits: 8,
            geometries: 1,
            seeds: 4,
        },
        Case {
            label: "full resolution, 12-bit",
            binning: 1,
            exposure: 0.4,
            bits: 12,
            geometries: 1,
            seeds: 4,
        },
    ];
    let mut out = Vec::new();
    for (ci, case) in cases.iter().enumerate() {
        let dir = root.join(format!("case{ci}"));
        let mut frames = Vec::new();
        for g in 0..case.geometries {
            for k in 0..case.seeds {
                let name = format!("g{g}s{k}");
                frames.push(berry_frame(
                    &name,
                    g + ci,
                    1000 * ci as u64 + 10 * g as u64 + k,
                    json!({"binning": case.binning, "exposure": case.exposure, "bits": case.bits}),
                ));
            }
        }
        let truth = render(py, &dir, &frames);
        let names: Vec<String> = truth.keys().cloned().collect();
        let lines = solve(
            &dir,
            &common::binned_sensor_config(case.binning, ""),
            &names,
            &[],
        );
        for (name, line) in names.iter().zip(&lines) {
            let t = &truth[name];
            let bearing = num(line, "sun_bearing_deg")
                .unwrap_or_else(|| panic!("{}: {name}: no solution: {line}", case.label));
            out.push(Solved {
                label: case.label,
                err: diff(bearing, num(t, "sun_bearing_deg").unwrap()),
                std: num(line, "heading_std_deg").unwrap(),
                crb: num(t, "crb_bearing_deg").unwrap(),
            });
        }
        if ci == 0 {
            // The paper's L1 method on the first 12 frames of the first case.
            let l1 = Command::new(py)
                .arg(common::interop_script("l1_fit.py"))
                .arg(&dir)
                .arg("4")
                .arg("88")
                .args(&names[..12])
                .output()
                .expect("run l1_fit.py");
            assert!(
                l1.status.success(),
                "{}",
                String::from_utf8_lossy(&l1.stderr)
            );
            let l1_err: Vec<f64> = String::from_utf8_lossy(&l1.stdout)
                .lines()
                .map(|l| {
                    let v: Value = serde_json::from_str(l).unwrap();
                    let n = v["name"].as_str().unwrap();
                    diff(
                        v["sun_bearing_deg"].as_f64().unwrap(),
                        num(&truth[n], "sun_bearing_deg").unwrap(),
                    )
                })
                .collect();
            let ours: Vec<f64> = out[..12].iter().map(|x| x.err).collect();
            eprintln!(
                "L1 (Powell, from the truth) on 12 frames: RMS {:.4}°; this fit: {:.4}°",
                rms(&l1_err),
                rms(&ours)
            );
            assert!(
                rms(&ours) <= rms(&l1_err),
                "the fit ({:.4}°) is worse than the paper's L1 method ({:.4}°)",
                rms(&ours),
                rms(&l1_err)
            );
        }
    }
    out
}

#[test]
fn the_fit_reaches_the_cramer_rao_bound_and_its_sigma_is_honest() {
    let Some(py) = python() else { return };
    let root = tempfile::tempdir().unwrap();
    let solved = efficiency_frames(&py, root.path());
    assert!(solved.len() >= 100, "{} frames", solved.len());
    eprintln!("| frames | heading error RMS | Cramér–Rao bound (RMS) | ratio | RMS(error/σ) |");
    let mut labels: Vec<&str> = solved.iter().map(|x| x.label).collect();
    labels.dedup();
    for label in &labels {
        let group: Vec<&Solved> = solved.iter().filter(|x| x.label == *label).collect();
        let e = rms(&group.iter().map(|x| x.err).collect::<Vec<_>>());
        let c = rms(&group.iter().map(|x| x.crb).collect::<Vec<_>>());
        let z = rms(&group.iter().map(|x| x.err / x.std).collect::<Vec<_>>());
        eprintln!(
            "| {label} ({}) | {e:.4}° | {c:.4}° | {:.2} | {z:.2} |",
            group.len(),
            e / c
        );
    }
    // Pooled over every frame, each error in units of its own bound.
    let efficiency = rms(&solved.iter().map(|x| x.err / x.crb).collect::<Vec<_>>());
    let z = rms(&solved.iter().map(|x| x.err / x.std).collect::<Vec<_>>());
    eprintln!(
        "all {} frames: RMS(error/bound) {efficiency:.3}, RMS(error/σ) {z:.3}",
        solved.len()
    );
    assert!(
        efficiency <= 1.15,
        "heading error RMS is {efficiency:.3}× the Cramér–Rao bound"
    );
    assert!((0.8..=1.25).contains(&z), "RMS(error/σ) = {z:.3}");
}

#[test]
fn sigma_covers_the_error_on_skies_the_fit_does_not_contain() {
    let Some(py) = python() else { return };
    let root = tempfile::tempdir().unwrap();
    let mut frames = Vec::new();
    let models = [
        ("pan", json!({})),
        ("queen", json!({})),
        // The Brewster point at its own distance below the sun: Berry's one A cannot.
        (
            "two-scale-berry",
            json!({"A": 0.3, "A_below": 0.15, "k1": 1.3, "k2": 0.8}),
        ),
    ];
    for (mi, (model, extra)) in models.iter().enumerate() {
        for (k, el) in [18.0, 27.0, 36.0, 45.0, 54.0, 63.0, 31.0, 49.0]
            .into_iter()
            .enumerate()
        {
            let mut f = json!({
                "name": format!("{model}{k}"),
                "model": model,
                "binning": 4,
                "sun_azimuth_deg": 100.0 + 41.0 * k as f64,
                "sun_elevation_deg": el,
                "heading_deg": (13.0 + 97.0 * k as f64 + 31.0 * mi as f64) % 360.0,
                "dop_max": 0.7,
                "seed": 100 * mi as u64 + k as u64,
            });
            for (key, v) in extra.as_object().unwrap() {
                f[key] = v.clone();
            }
            frames.push(f);
        }
    }
    let truth = render(&py, root.path(), &frames);
    let names: Vec<String> = truth.keys().cloned().collect();
    let lines = solve(
        root.path(),
        &common::binned_sensor_config(4, ""),
        &names,
        &[],
    );
    let mut errs = Vec::new();
    let mut stds = Vec::new();
    let mut covered = 0;
    eprintln!("| frame | error | σ | fitted / true elevation |");
    for (name, line) in names.iter().zip(&lines) {
        let t = &truth[name];
        let Some(bearing) = num(line, "sun_bearing_deg") else {
            eprintln!("| {name} | invalid: {} | | |", line["error"]);
            continue;
        };
        let err = diff(bearing, num(t, "sun_bearing_deg").unwrap());
        let std = num(line, "heading_std_deg").unwrap();
        eprintln!(
            "| {name} | {err:.3}° | {std:.3}° | {:.1}° / {:.1}° |",
            num(line, "sun_elevation_deg").unwrap_or(f64::NAN),
            num(t, "sun_elevation_deg").unwrap()
        );
        if err.abs() <= 2.0 * std {
            covered += 1;
        }
        errs.push(err);
        stds.push(std);
    }
    assert!(errs.len() >= 22, "only {} of 24 frames solved", errs.len());
    let coverage = covered as f64 / errs.len() as f64;
    stds.sort_by(f64::total_cmp);
    let median_std = stds[stds.len() / 2];
    eprintln!(
        "{} frames: |error| ≤ 2σ on {:.0} %, RMS error {:.3}°, median σ {median_std:.3}°",
        errs.len(),
        100.0 * coverage,
        rms(&errs)
    );
    assert!(
        coverage >= 0.9,
        "|error| ≤ 2σ on only {:.0} %",
        100.0 * coverage
    );
    assert!(
        median_std <= 2.0 * rms(&errs),
        "σ is inflated: median {median_std:.3}° against an RMS error of {:.3}°",
        rms(&errs)
    );
}

/// An uncalibrated sensor, pixel by pixel as the paper bounds it (every pixel's own gain ±10 %,
/// dark offset ±0.1 of full scale and polarizer angle ±5°, drawn by the renderer): its units'
/// AOP errors are tens of times their noise, so most lie beyond the Huber threshold. Three
/// sensors, eight headings each, the sun at 35°, 50° and 62°, solved with the quality limits
/// that would refuse such a sensor opened up. The σ must cover the error, pooled over every
/// frame (the sandwich's bread once took the units beyond the threshold at their IRLS weight
/// and gave about half the σ here: RMS(error/σ) 2.09), and the sky mask must not take the sensor's fixed
/// pattern for cloud (its DOP test once took up to two thirds of a clear sky out, and the
/// error doubled).
#[test]
fn sigma_covers_the_error_of_an_uncalibrated_sensor() {
    let Some(py) = python() else { return };
    let root = tempfile::tempdir().unwrap();
    let mut frames = Vec::new();
    for (sensor, el) in [35.0, 50.0, 62.0].into_iter().enumerate() {
        for k in 0..8 {
            frames.push(json!({
                "name": format!("s{sensor}f{k}"),
                "model": "improved-berry",
                "binning": 4,
                "sun_azimuth_deg": 230.0,
                "sun_elevation_deg": el,
                "heading_deg": (7.0 + 31.0 * k as f64 + 11.0 * sensor as f64) % 360.0,
                "A": 0.3,
                "k1": 1.4,
                "k2": 0.8,
                "dop_max": 0.7,
                "seed": 1000 + 100 * sensor + k,
                "crb": false,
                "pixel_errors": {"seed": 50 + sensor, "gain": 0.1, "offset": 0.1, "angle_deg": 5.0},
            }));
        }
    }
    let truth = render(&py, root.path(), &frames);
    let open =
        "[quality]\nmax_residual_deg = 60.0\nmin_similarity = 0.0\nmax_residual_chi2 = 1e9\n";
    let config = format!("{}{open}", common::binned_sensor_config(4, ""));
    let (mut errs, mut zs, mut clear) = (Vec::new(), Vec::new(), Vec::new());
    eprintln!("| frame | error | σ | error/σ | units used | taken as cloud |");
    // One `solve` run per sensor: its frames track each other.
    for sensor in 0..3 {
        let names: Vec<String> = (0..8).map(|k| format!("s{sensor}f{k}")).collect();
        let lines = solve(root.path(), &config, &names, &[]);
        for (name, line) in names.iter().zip(&lines) {
            let t = &truth[name];
            let bearing = num(line, "sun_bearing_deg");
            let std = num(line, "heading_std_deg");
            let (Some(bearing), Some(std)) = (bearing, std) else {
                panic!("{name}: no heading or σ: {}", line["error"]);
            };
            let err = diff(bearing, num(t, "sun_bearing_deg").unwrap());
            let used = num(line, "units_used").unwrap();
            let cloud = line["rejected"]["cloud"].as_f64().unwrap();
            eprintln!(
                "| {name} | {err:+.3}° | {std:.3}° | {:+.2} | {used} | {cloud} |",
                err / std
            );
            errs.push(err);
            zs.push(err / std);
            clear.push(used / (used + cloud));
        }
    }
    let z = rms(&zs);
    clear.sort_by(f64::total_cmp);
    eprintln!(
        "{} frames: RMS error {:.3}°, RMS(error/σ) {z:.2}, least share of the fit's units kept \
         by the sky mask {:.2}",
        zs.len(),
        rms(&errs),
        clear[0]
    );
    assert!((0.5..=1.5).contains(&z), "RMS(error/σ) = {z:.2}");
    assert!(rms(&errs) <= 0.8, "RMS error {:.3}°", rms(&errs));
    assert!(
        clear[0] >= 0.7,
        "the sky mask kept only {:.2} of a clear sky",
        clear[0]
    );
}

/// One row of the mistakes table: the mistake, the frame, the configuration, the extra
/// arguments, the expected outcome and what catches it when one frame cannot.
type Mistake<'a> = (&'a str, &'a str, String, Vec<String>, Outcome, &'a str);

/// What became of one set-up mistake.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Outcome {
    /// Published valid, within 3σ of the truth.
    Solved,
    /// Published invalid with a reason.
    Flagged,
    /// Refused before solving (a configuration or frame error).
    Refused,
    /// Published valid although off by more than 3σ: a mistake one frame cannot show.
    Unseen,
}

#[test]
fn set_up_mistakes_are_solved_within_3_sigma_flagged_or_refused() {
    let Some(py) = python() else { return };
    let root = tempfile::tempdir().unwrap();
    let dir = root.path();
    let (time, lat, lon, heading) = ("2026-06-21T07:00:00Z", 48.1, 11.6, 40.0);
    let base = json!({
        "model": "improved-berry", "binning": 4, "time": time, "lat": lat, "lon": lon,
        "heading_deg": heading, "A": 0.2, "k1": 1.2, "k2": 0.9, "seed": 7, "crb": false,
    });
    let frame = |name: &str, extra: Value| {
        let mut f = base.clone();
        f["name"] = json!(name);
        for (k, v) in extra.as_object().unwrap() {
            f[k] = v.clone();
        }
        f
    };
    let frames = vec![
        frame("good", json!({})),
        frame("mirrored", json!({"mirror_x": true})),
        frame("pitched", json!({"pitch_deg": 10.0})),
        frame("rolled", json!({"roll_deg": 10.0})),
        frame("half", json!({"binning": 2})),
    ];
    let truth = render(&py, dir, &frames);
    let sun_el = num(&truth["good"], "sun_elevation_deg").unwrap();
    let (w, hgt) = (612, 512);
    let good_cfg = common::binned_sensor_config(4, "");
    let f = 1.8e-3 / 3.45e-6 / 4.0;
    let (cx, cy) = (305.75, 255.75);
    let lens = |f: f64, cx: f64, cy: f64| {
        format!(
            "[sensor]\nwidth = {w}\nheight = {hgt}\n[lens]\nmodel = \"equidistant\"\nf = {f}\ncx = {cx}\ncy = {cy}\n"
        )
    };
    let shifted = |hours: i64| {
        (chrono::DateTime::parse_from_rfc3339(time).unwrap() + chrono::Duration::hours(hours))
            .to_rfc3339()
    };
    let place = |lat: f64| {
        vec![
            "--lat".to_string(),
            lat.to_string(),
            "--lon".into(),
            lon.to_string(),
        ]
    };
    let at = |t: String, lat: f64| {
        let mut v = vec!["--time".to_string(), t];
        v.extend(place(lat));
        v
    };
    // (mistake, frame, configuration, arguments, expected outcome, what catches it).
    let rows: Vec<Mistake> =
        vec![
        ("none", "good", good_cfg.clone(), at(time.into(), lat), Outcome::Solved, ""),
        (
            "lens centre off by 10 % of the image",
            "good",
            lens(f, cx + 0.1 * f64::from(w), cy),
            at(time.into(), lat),
            Outcome::Flagged,
            "",
        ),
        (
            "focal length off by 10 %",
            "good",
            lens(1.1 * f, cx, cy),
            at(time.into(), lat),
            Outcome::Solved,
            "",
        ),
        (
            "sensor size wrong (only [sensor] set: the default lens)",
            "good",
            format!("[sensor]\nwidth = {w}\nheight = {hgt}\n"),
            at(time.into(), lat),
            Outcome::Refused,
            "",
        ),
        (
            "sensor size wrong: a 1224×1024 frame, only [sensor] set (the default lens)",
            "half",
            "[sensor]\nwidth = 1224\nheight = 1024\n".to_string(),
            at(time.into(), lat),
            Outcome::Flagged,
            "",
        ),
        (
            "sensor size wrong (the full sensor configured)",
            "good",
            String::new(),
            at(time.into(), lat),
            Outcome::Refused,
            "",
        ),
        (
            "frames mirrored without reverse_x",
            "mirrored",
            good_cfg.clone(),
            at(time.into(), lat),
            Outcome::Flagged,
            "",
        ),
        (
            "polarizer sense flipped",
            "good",
            format!("{good_cfg}[polarizer]\nangle_direction = \"clockwise\"\n"),
            at(time.into(), lat),
            Outcome::Flagged,
            "",
        ),
        (
            "time off by 1 h",
            "good",
            good_cfg.clone(),
            at(shifted(1), lat),
            Outcome::Unseen,
            "a heading that turns against the IMU's yaw rate, or a second time source (GNSS, NTP)",
        ),
        (
            "time off by 6 h",
            "good",
            good_cfg.clone(),
            at(shifted(6), lat),
            Outcome::Flagged,
            "",
        ),
        (
            "latitude of the wrong sign",
            "good",
            good_cfg.clone(),
            at(time.into(), -lat),
            Outcome::Flagged,
            "",
        ),
        (
            "tilt ignored: 10° of pitch",
            "pitched",
            good_cfg.clone(),
            at(time.into(), lat),
            Outcome::Unseen,
            "an attitude source (/ins/imu or $PASHR) and tilt compensation",
        ),
        (
            "tilt ignored: 10° of roll",
            "rolled",
            good_cfg.clone(),
            at(time.into(), lat),
            Outcome::Unseen,
            "an attitude source (/ins/imu or $PASHR) and tilt compensation",
        ),
    ];
    eprintln!("sun at {sun_el:.1}° elevation, heading {heading}°");
    eprintln!("| mistake | outcome | heading error | σ | reason |");
    let mut failures = Vec::new();
    for (i, (mistake, frame, cfg, args, expected, catches)) in rows.iter().enumerate() {
        let cfg_path = dir.join(format!("mistake{i}.toml"));
        std::fs::write(&cfg_path, cfg).unwrap();
        let mut a = vec!["solve".to_string(), "--config".into(), s(&cfg_path)];
        a.extend(args.iter().cloned());
        a.push(s(&dir.join(format!("{frame}.pgm"))));
        let run = skycompass(&a);
        let line: Option<Value> = run
            .stdout
            .lines()
            .next()
            .and_then(|l| serde_json::from_str(l).ok());
        let (outcome, err, std, reason) = match &line {
            None => (
                Outcome::Refused,
                f64::NAN,
                f64::NAN,
                run.stderr.trim().to_string(),
            ),
            Some(l)
                if l["failure"]["reason"] == "frame_size"
                    || l["failure"]["reason"] == "unreadable_frame" =>
            {
                (
                    Outcome::Refused,
                    f64::NAN,
                    f64::NAN,
                    l["error"].as_str().unwrap_or("").to_string(),
                )
            }
            Some(l) => {
                let err = num(l, "heading_deg").map_or(f64::NAN, |h| diff(h, heading));
                let std = num(l, "heading_std_deg").unwrap_or(f64::NAN);
                match l["error"].as_str() {
                    Some(e) => (Outcome::Flagged, err, std, e.to_string()),
                    None if err.abs() <= 3.0 * std => (Outcome::Solved, err, std, String::new()),
                    None => (Outcome::Unseen, err, std, format!("caught by {catches}")),
                }
            }
        };
        eprintln!("| {mistake} | {outcome:?} | {err:.3}° | {std:.3}° | {reason} |");
        if outcome != *expected {
            failures.push(format!(
                "{mistake}: {outcome:?}, expected {expected:?} ({reason})"
            ));
        }
        if outcome == Outcome::Refused || outcome == Outcome::Flagged {
            assert!(!reason.is_empty(), "{mistake}: no reason given");
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
