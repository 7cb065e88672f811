//! Real skies at reduced size (frames binned 4 × 4, 88° FOV, 8-bit noise, a few frames per
//! row): clear, the sun hidden by an obstruction, broken cloud, overcast, an urban canyon, a
//! leaf canopy and civil twilight. Every row checks its heading RMS and availability against
//! issue 12's targets (scaled for the reduced size as each row says) and the integrity of
//! every valid frame: no valid heading more than 3σ off.
//!
//! `cargo test --release --test real_skies -- --nocapture` prints the table the README's "Real
//! skies" section shows.

mod common;
mod skies;

use common::*;
use skies::{broken_cloud, canopy, canyon, twilight, Row, Sky};
use skycompass::angles::heading_diff_deg;
use skycompass::engine::FrameContext;
use skycompass::sim::{render, Camera, Scene};

/// Binning of the test frames.
const BIN: u32 = 4;
/// Frames per row.
const FRAMES: usize = 8;

fn camera() -> Camera {
    Camera::phx050s(BIN)
}

/// Runs `FRAMES` frames of a vehicle turning 37° a frame under `sky`, tracking, and prints the
/// row.
fn run(sky: Sky) -> Row {
    let cam = camera();
    let images: Vec<_> = (0..FRAMES).map(|i| skies::frame(&sky, &cam, i)).collect();
    let verbose = std::env::var_os("REAL_SKIES_VERBOSE").is_some();
    let row = skies::run(&sky, &cam, &images, verbose);
    println!("{}", row.line());
    row
}

fn header() {
    println!("{}", skies::header(&[]));
}

#[test]
fn clear_and_sun_hidden() {
    header();
    let clear = run(skies::clear());
    let hidden = run(skies::sun_hidden());
    for r in [&clear, &hidden] {
        r.assert_integrity();
        assert_eq!(r.valid, r.frames, "{r:?}");
    }
    // Full-resolution targets 0.03° / 0.08°; binned 4 × 4 the fit has 1/16 of the units, so
    // 4× the noise: 0.12° and 0.32°.
    assert!(clear.rms_deg <= 0.12, "{clear:?}");
    assert!(hidden.rms_deg <= 0.32, "{hidden:?}");
    assert!(clear.usable > 0.95, "{clear:?}");
}

#[test]
fn broken_cloud_and_overcast() {
    header();
    let c25 = run(broken_cloud("25 % broken cloud", 0.25));
    let c50 = run(broken_cloud("50 % broken cloud", 0.5));
    let c75 = run(broken_cloud("75 % broken cloud", 0.75));
    let overcast = run(skies::overcast());
    for r in [&c25, &c50, &c75, &overcast] {
        r.assert_integrity();
    }
    // Targets 0.12° / 0.25° at full resolution, 4× at the reduced size; availability as the
    // issue's (≥ 98 % of 8 frames is all of them; ≥ 90 % is 7 of 8).
    assert_eq!(c25.valid, c25.frames, "{c25:?}");
    assert!(c25.rms_deg <= 0.48, "{c25:?}");
    assert!(c50.valid >= 7, "{c50:?}");
    assert!(c50.rms_deg <= 1.0, "{c50:?}");
    // 75 %: reported; within the 0.6° × 4 where it gives a heading.
    assert!(c75.valid == 0 || c75.rms_deg <= 2.4, "{c75:?}");
    // The usable sky shrinks with the cover (at 75 % most frames have no fit, and a frame
    // without one reports its sky before the model's DOP test, which would take thick cloud
    // out: more than the 50 % frames' after it).
    assert!(
        c25.usable > c50.usable && c25.usable > c75.usable,
        "{c25:?} {c50:?} {c75:?}"
    );
    assert_eq!(overcast.valid, 0, "{overcast:?}");
    assert_eq!(overcast.reasons, ["clouds"], "{overcast:?}");
}

#[test]
fn canyon_canopy_and_twilight() {
    header();
    // 40 % of the hemisphere's solid angle: walls up to 40° or so, all below the 88° FOV.
    let canyon40 = run(canyon("urban canyon, 40 % of the hemisphere blocked", 0.4));
    // A deep canyon that blocks 40 % of the FOV itself (80 % of the hemisphere).
    let deep = run(canyon("deep canyon, 80 % of the hemisphere blocked", 0.8));
    let open20 = run(canopy("canopy with 20 % open sky", 0.2));
    let closed = run(canopy("canopy with 2 % open sky", 0.02));
    let t3 = run(twilight("civil twilight, sun at −3°", -3.0));
    let t6 = run(twilight("civil twilight, sun at −6°", -6.0));
    for r in [&canyon40, &deep, &open20, &closed, &t3, &t6] {
        r.assert_integrity();
    }
    // Targets 0.15° (canyon, twilight) at full resolution: 0.6° at the reduced size.
    assert_eq!(canyon40.valid, canyon40.frames, "{canyon40:?}");
    assert!(canyon40.rms_deg <= 0.6, "{canyon40:?}");
    for t in [&t3, &t6] {
        assert!(t.valid >= 7, "{t:?}");
        assert!(t.rms_deg <= 0.6, "{t:?}");
    }
    assert_eq!(closed.valid, 0, "{closed:?}");
    assert_eq!(closed.reasons, ["obstructed"], "{closed:?}");
}

#[test]
fn the_static_mask_takes_the_vehicle_parts_out_and_a_full_one_leaves_no_sky() {
    use skycompass::engine::EngineConfig;
    use skycompass::measure::SensorMask;
    use skycompass::sim::Occluder;
    use std::sync::Arc;
    // A lit, unpolarized antenna 25° from the zenith, straight down the image.
    let mut cam = camera();
    cam.occluders.push(Occluder {
        zenith_deg: 25.0,
        azimuth_deg: 90.0,
        radius_deg: 8.0,
    });
    cam.occluder_radiance = 0.8;
    let frame_size = (cam.sensor.width, cam.sensor.height);
    let (cx, cy) = cam.sensor.lens.principal_point();
    let r = 521.74 / f64::from(BIN) * 25f64.to_radians();
    let (u, v, half) = (cx, cy + r, 25.0);
    let bar = vec![
        [u - half, v - half],
        [u + half, v - half],
        [u + half, v + half],
        [u - half, v + half],
    ];
    let mask = SensorMask::from_polygons(&[bar], frame_size).unwrap();
    let scene = Scene::default();
    let ctx = FrameContext {
        sun: Some(scene.sun),
        ..FrameContext::default()
    };
    let img = render(&scene, &cam, 3).unwrap();
    let frame = img.as_frame().unwrap();
    let cfg = EngineConfig {
        static_mask: Some(Arc::new(mask)),
        ..EngineConfig::default()
    };
    let mut eng = engine_for(&cam, 88.0, Some(cfg));
    let sol = eng.process(&frame, &ctx);
    assert!(sol.is_valid(), "{:?}", sol.error);
    // The box covers about 50 × 50 raw pixels: some 600 units of the FOV.
    assert!(
        (500..800).contains(&sol.rejected.masked),
        "{:?}",
        sol.rejected
    );
    let in_fov = (sol.units_used + sol.units_rejected) as f64;
    assert!((sol.usable_sky_fraction - sol.units_used as f64 / in_fov).abs() < 1e-12);
    assert!(
        sol.usable_sky_fraction < 0.93,
        "{}",
        sol.usable_sky_fraction
    );
    assert!(heading_diff_deg(sol.heading_deg.unwrap(), scene.heading_deg).abs() < 0.2);

    // Every pixel masked: no sky at all, and the reason says what hides it.
    let w = f64::from(frame_size.0) - 0.5;
    let h = f64::from(frame_size.1) - 0.5;
    let all = SensorMask::from_polygons(
        &[vec![[-0.5, -0.5], [w, -0.5], [w, h], [-0.5, h]]],
        frame_size,
    )
    .unwrap();
    let cfg = EngineConfig {
        static_mask: Some(Arc::new(all)),
        ..EngineConfig::default()
    };
    let mut eng = engine_for(&cam, 88.0, Some(cfg));
    let sol = eng.process(&frame, &ctx);
    assert!(!sol.is_valid());
    let v = serde_json::to_value(sol.error.as_ref().unwrap()).unwrap();
    assert_eq!(v["reason"], "obstructed", "{:?}", sol.error);
    assert_eq!(sol.usable_sky_fraction, 0.0);
}

/// One frame of `scripts/interop/render_sky.py` (binned `bin` × `bin`, 8-bit, improved Berry)
/// under its own cloud layer (`clouds` null: a clear sky).
fn independent_cloudy_frame(
    name: &str,
    k: usize,
    bin: u32,
    clouds: serde_json::Value,
) -> serde_json::Value {
    let elevation = [30.0, 42.0, 36.0, 48.0, 26.0, 38.0][k % 6];
    serde_json::json!({
        "name": name,
        "model": "improved-berry",
        "sun_azimuth_deg": 120.0 + 47.0 * k as f64,
        "sun_elevation_deg": elevation,
        "heading_deg": (15.0 + 83.0 * k as f64) % 360.0,
        "A": 0.2, "k1": 1.2, "k2": 0.9, "dop_max": 0.7,
        "binning": bin, "exposure": 0.4, "bits": 8,
        "seed": 100 + k,
        "crb": false,
        "clouds": clouds,
    })
}

/// One row of [`independent_cloud_rows`]: its label, the row as the simulator's rows give it,
/// the RMS of error/σ over its valid frames and the mean share of the FOV behind cloud.
struct IndependentRow {
    label: &'static str,
    row: Row,
    z_rms: f64,
    cover: f64,
}

/// Renders `n` frames of each row (`label`, cover; cover 0: no cloud layer) with
/// `scripts/interop/render_sky.py` binned `bin` × `bin`, in `dir`, and solves each with the real
/// `solve` binary, one process a frame (every frame cold, its own sky); prints the table.
fn independent_cloud_rows(
    py: &str,
    dir: &std::path::Path,
    bin: u32,
    rows: &[(&'static str, f64)],
    n: usize,
) -> Vec<IndependentRow> {
    let key = |label: &str| label.replace(' ', "").replace('%', "pc");
    let cfg = dir.join("sensor.toml");
    std::fs::write(&cfg, common::binned_sensor_config(bin, "")).unwrap();
    println!("| independent renderer, binned ×{bin}, {n} frames | heading RMS | availability | usable sky | cloud in the FOV | worst \\|error\\|/σ | RMS(error/σ) | invalid reasons |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let mut out = Vec::new();
    for &(label, cover) in rows {
        // One row rendered at a time: a full-resolution frame is 5 MB on disc.
        let frames: Vec<serde_json::Value> = (0..n)
            .map(|k| {
                let clouds = if cover > 0.0 {
                    serde_json::json!({"cover": cover, "scale_deg": 12.0, "tau": 5.0, "seed": 7 + k})
                } else {
                    serde_json::Value::Null
                };
                independent_cloudy_frame(&format!("{}-{k}", key(label)), k, bin, clouds)
            })
            .collect();
        render_sky(py, dir, "clouds.json", &frames);
        let truth: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap())
                .unwrap();
        let (mut errors, mut z, mut worst, mut reasons, mut usable, mut cloud) =
            (Vec::new(), Vec::new(), 0.0f64, Vec::new(), 0.0, 0.0);
        for f in &frames {
            let name = f["name"].as_str().unwrap();
            let pgm = dir.join(format!("{name}.pgm"));
            let run = skycompass(["solve".to_string(), "--config".into(), s(&cfg), s(&pgm)]);
            std::fs::remove_file(&pgm).unwrap();
            let lines = run.lines();
            assert_eq!(lines.len(), 1, "{}", run.stderr);
            let line = &lines[0];
            let t = &truth[name];
            usable += line["usable_sky_fraction"].as_f64().unwrap() / n as f64;
            cloud += t["cloud_fov_fraction"].as_f64().unwrap_or(0.0) / n as f64;
            if line["error"].is_null() {
                let err = heading_diff_deg(
                    line["sun_bearing_deg"].as_f64().unwrap(),
                    t["sun_bearing_deg"].as_f64().unwrap(),
                );
                let sigma = line["heading_std_deg"].as_f64().unwrap();
                worst = worst.max(err.abs() / sigma);
                errors.push(err);
                z.push(err / sigma);
            } else {
                let reason = line["failure"]["reason"]
                    .as_str()
                    .unwrap_or("?")
                    .to_string();
                if !reasons.contains(&reason) {
                    reasons.push(reason);
                }
            }
        }
        let row = Row {
            name: label,
            frames: n,
            valid: errors.len(),
            rms_deg: rms(&errors),
            worst_sigmas: worst,
            usable,
            reasons,
            times: Vec::new(),
            cold: 0,
            sun_disc: Vec::new(),
        };
        let z_rms = rms(&z);
        println!(
            "| {label} | {} | {:.0} % | {:.0} % | {:.0} % | {:.1} | {} | {} |",
            if row.valid > 0 {
                format!("{:.3}°", row.rms_deg)
            } else {
                "none".into()
            },
            100.0 * row.availability(),
            100.0 * row.usable,
            100.0 * cloud,
            row.worst_sigmas,
            if row.valid > 0 {
                format!("{z_rms:.2}")
            } else {
                String::new()
            },
            row.reasons.join(", ")
        );
        out.push(IndependentRow {
            label,
            row,
            z_rms,
            cover: cloud,
        });
    }
    out
}

/// Broken cloud and overcast from a renderer the project did not build into the engine: its
/// own cloud field (a thresholded random field of a cloud-like spectrum on a layer fixed in the
/// world), its own radiative mix (the sky behind seen through e^(−τ/cos θ), the cloud's own
/// unpolarized light added) and its own noise, solved by the real `solve` binary, each frame
/// cold. Targets as the simulator's rows (4× issue 12's for the reduced size), and integrity:
/// no valid heading more than 3σ off, overcast invalid with `clouds` on every frame.
#[test]
fn cloud_from_the_independent_renderer() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rows = [("25 %", 0.25), ("50 %", 0.5), ("overcast", 1.0)];
    for r in independent_cloud_rows(&py, dir.path(), BIN, &rows, 6) {
        let (label, row) = (r.label, &r.row);
        assert!(
            row.worst_sigmas <= 3.0,
            "{label}: a valid heading {:.1}σ off: {row:?}",
            row.worst_sigmas
        );
        match label {
            "25 %" => {
                assert_eq!(row.valid, row.frames, "{label}: {row:?}");
                assert!(row.rms_deg <= 0.48, "{label}: {row:?}");
                assert!(r.cover > 0.15, "{label}: {:.2} of the FOV clouded", r.cover);
            }
            "50 %" => {
                assert!(row.valid + 1 >= row.frames, "{label}: {row:?}");
                assert!(row.rms_deg <= 1.0, "{label}: {row:?}");
            }
            _ => {
                assert_eq!(row.valid, 0, "{label}: {row:?}");
                assert_eq!(row.reasons, ["clouds"], "{label}: {row:?}");
            }
        }
    }
}

/// The same renderer at full resolution (2448×2048, 88° FOV, 8-bit), against issue 12's own
/// targets: clear ≤ 0.03°, 25 % broken cloud ≤ 0.12° on ≥ 98 % of the frames, 50 % ≤ 0.25° on
/// ≥ 90 %, 75 % reported (≤ 0.6° where it gives a heading), overcast never valid; on every row
/// RMS(error/σ) at most 1.5 and no valid heading beyond 4σ (over 40 frames or more a normal
/// error passes 3σ about once in ten runs). About 6 s a frame to render (1 GB of memory), so
/// not in CI: `REAL_SKIES_INDEPENDENT_FRAMES` frames a row (default 8),
/// `cargo test --release --test real_skies -- --ignored --nocapture`.
#[test]
#[ignore = "full resolution: minutes; run with --ignored"]
fn cloud_from_the_independent_renderer_at_full_resolution() {
    let py = python().expect("the test's Python (SKYCOMPASS_PYTHON) with numpy");
    let n = std::env::var("REAL_SKIES_INDEPENDENT_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8);
    let dir = tempfile::tempdir().unwrap();
    let rows = [
        ("clear", 0.0),
        ("25 %", 0.25),
        ("50 %", 0.5),
        ("75 %", 0.75),
        ("overcast", 1.0),
    ];
    let table = independent_cloud_rows(&py, dir.path(), 1, &rows, n);
    for r in &table {
        let (label, row) = (r.label, &r.row);
        assert!(row.worst_sigmas <= 4.0, "{label}: {row:?}");
        assert!(row.valid == 0 || r.z_rms <= 1.5, "{label}: z {}", r.z_rms);
        let (rms_max, availability) = match label {
            "clear" => (0.03, 1.0),
            "25 %" => (0.12, 0.98),
            "50 %" => (0.25, 0.9),
            "75 %" => (0.6, 0.0),
            _ => {
                assert_eq!(row.valid, 0, "{label}: {row:?}");
                assert_eq!(row.reasons, ["clouds"], "{label}: {row:?}");
                continue;
            }
        };
        assert!(row.availability() >= availability, "{label}: {row:?}");
        assert!(row.valid == 0 || row.rms_deg <= rms_max, "{label}: {row:?}");
    }
}
