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

/// One frame of `scripts/interop/render_sky.py` (binned ×4, 8-bit, improved Berry) under its
/// own cloud layer.
fn independent_cloudy_frame(name: &str, k: usize, clouds: serde_json::Value) -> serde_json::Value {
    let elevation = [30.0, 42.0, 36.0, 48.0, 26.0, 38.0][k % 6];
    serde_json::json!({
        "name": name,
        "model": "improved-berry",
        "sun_azimuth_deg": 120.0 + 47.0 * k as f64,
        "sun_elevation_deg": elevation,
        "heading_deg": (15.0 + 83.0 * k as f64) % 360.0,
        "A": 0.2, "k1": 1.2, "k2": 0.9, "dop_max": 0.7,
        "binning": BIN, "exposure": 0.4, "bits": 8,
        "seed": 100 + k,
        "clouds": clouds,
    })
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
    let mut frames = Vec::new();
    let rows: [(&str, f64, usize); 3] = [("25 %", 0.25, 6), ("50 %", 0.5, 6), ("overcast", 1.0, 3)];
    for (label, cover, n) in rows {
        for k in 0..n {
            frames.push(independent_cloudy_frame(
                &format!("{}-{k}", label.replace(' ', "").replace('%', "pc")),
                k,
                serde_json::json!({"cover": cover, "scale_deg": 12.0, "tau": 5.0, "seed": 7 + k}),
            ));
        }
    }
    render_sky(&py, dir.path(), "clouds.json", &frames);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("truth.json")).unwrap())
            .unwrap();
    let cfg = dir.path().join("binned.toml");
    std::fs::write(&cfg, common::binned_sensor_config(BIN, "")).unwrap();
    let names: Vec<String> = frames
        .iter()
        .map(|f| f["name"].as_str().unwrap().to_string())
        .collect();
    println!("| independent renderer, binned ×4 | heading RMS | availability | usable sky | cloud in the FOV | worst \\|error\\|/σ | invalid reasons |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    for (label, _, n) in rows {
        let mine: Vec<&String> = names
            .iter()
            .filter(|n| n.starts_with(&label.replace(' ', "").replace('%', "pc")))
            .collect();
        assert_eq!(mine.len(), n);
        // One `solve` per frame: every frame cold, its own sky.
        let (mut errors, mut worst, mut reasons, mut usable, mut cover) =
            (Vec::new(), 0.0f64, Vec::new(), 0.0, 0.0);
        for name in &mine {
            let run = skycompass([
                "solve".to_string(),
                "--config".into(),
                s(&cfg),
                s(&dir.path().join(format!("{name}.pgm"))),
            ]);
            let lines = run.lines();
            assert_eq!(lines.len(), 1, "{}", run.stderr);
            let line = &lines[0];
            let t = &truth[name.as_str()];
            usable += line["usable_sky_fraction"].as_f64().unwrap() / n as f64;
            cover += t["cloud_fov_fraction"].as_f64().unwrap() / n as f64;
            if line["error"].is_null() {
                let err = heading_diff_deg(
                    line["sun_bearing_deg"].as_f64().unwrap(),
                    t["sun_bearing_deg"].as_f64().unwrap(),
                );
                worst = worst.max(err.abs() / line["heading_std_deg"].as_f64().unwrap());
                errors.push(err);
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
            name: "",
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
        println!(
            "| {label} | {} | {:.0} % | {:.0} % | {:.0} % | {:.1} | {} |",
            if row.valid > 0 {
                format!("{:.3}°", row.rms_deg)
            } else {
                "none".into()
            },
            100.0 * row.availability(),
            100.0 * row.usable,
            100.0 * cover,
            row.worst_sigmas,
            row.reasons.join(", ")
        );
        assert!(
            row.worst_sigmas <= 3.0,
            "{label}: a valid heading {:.1}σ off: {row:?}",
            row.worst_sigmas
        );
        match label {
            "25 %" => {
                assert_eq!(row.valid, n, "{label}: {row:?}");
                assert!(row.rms_deg <= 0.48, "{label}: {row:?}");
            }
            "50 %" => {
                assert!(row.valid + 1 >= n, "{label}: {row:?}");
                assert!(row.rms_deg <= 1.0, "{label}: {row:?}");
            }
            _ => {
                assert_eq!(row.valid, 0, "{label}: {row:?}");
                assert_eq!(row.reasons, ["clouds"], "{label}: {row:?}");
            }
        }
    }
}
