//! The sun disc as a measurement: accuracy of the heading with the disc in view, the half-turn
//! settled by the disc where the intensity cannot, the integrity failure of a disc that
//! disagrees, the σ's coverage, and frames from the independent renderer.

mod common;

use common::*;
use skycompass::angles::heading_diff_deg;
use skycompass::engine::{Engine, EngineConfig, FrameContext, SolveFailure, SunDiscStatus};
use skycompass::pixel::RawImage;
use skycompass::sim::{render, Camera, FlareGhost, Scene, SunDisc};
use skycompass::sky::{AtmosParams, ModelKind};
use skycompass::sun::SunAngles;

/// Binning of the CI frames: ×4, 612×512 raw pixels.
const BIN: u32 = 4;

fn camera() -> Camera {
    let mut cam = Camera::phx050s(BIN);
    cam.sun_disc = Some(SunDisc::default());
    cam
}

fn scene(el: f64, az: f64, heading: f64, k: usize) -> Scene {
    Scene {
        sun: SunAngles {
            azimuth_deg: az,
            elevation_deg: el,
        },
        heading_deg: heading,
        model: ModelKind::ImprovedBerry,
        atmos: AtmosParams {
            a: 0.12 + 0.04 * (k % 4) as f64,
            k1: 0.9 + 0.1 * (k % 5) as f64,
            k2: 0.8 + 0.1 * (k % 3) as f64,
        },
        ..Scene::default()
    }
}

fn ctx(sc: &Scene) -> FrameContext {
    FrameContext {
        sun: Some(sc.sun),
        ..FrameContext::default()
    }
}

fn engine(cam: &Camera, cfg: EngineConfig) -> Engine {
    engine_for(cam, 88.0, Some(cfg))
}

#[test]
fn the_disc_is_used_and_its_heading_is_honest() {
    let cam = camera();
    let mut with = engine(&cam, EngineConfig::default());
    let mut without = engine(
        &cam,
        EngineConfig {
            sun_disc: skycompass::engine::SunDiscConfig {
                enabled: false,
                ..Default::default()
            },
            ..EngineConfig::default()
        },
    );
    let (mut err, mut err_off, mut z, mut disc_err) = (vec![], vec![], vec![], vec![]);
    let mut k = 0;
    // Elevations 5° and 15° put the sun outside the 88° FOV: the disc is found anyway.
    for el in [5.0, 15.0, 30.0, 45.0, 60.0, 70.0] {
        for h in [13.0, 131.0, 247.0] {
            let sc = scene(el, 40.0 + 53.0 * k as f64, h, k);
            k += 1;
            let img = render(&sc, &cam, 100 + k as u64).unwrap();
            let frame = img.as_frame().unwrap();
            with.reset_tracking();
            without.reset_tracking();
            let s = with.process(&frame, &ctx(&sc));
            let o = without.process(&frame, &ctx(&sc));
            assert!(
                s.is_valid(),
                "el {el} h {h}: {:?} {:?}",
                s.error,
                s.sun_disc
            );
            assert_eq!(
                s.sun_disc.status,
                SunDiscStatus::Used,
                "el {el} h {h}: {:?}",
                s.sun_disc
            );
            assert_eq!(o.sun_disc.status, SunDiscStatus::Disabled);
            assert!(s.ambiguity_resolved);
            let e = heading_diff_deg(s.heading_deg.unwrap(), h);
            let sd = s.sun_disc.bearing_std_deg.unwrap();
            let db = heading_diff_deg(s.sun_disc.bearing_deg.unwrap(), sc.sun.azimuth_deg - h);
            // The disc's bearing sits within its σ (1 pixel of lens error) of the truth: the
            // simulated lens is exact, so the centroid's own error is all there is.
            assert!(db.abs() < sd, "el {el} h {h}: disc off by {db}° (σ {sd}°)");
            // The sensitivity: degrees of heading per pixel across the sun's azimuth, which for
            // the equidistant lens is 1/(f·θ) radians.
            let f = 1.8e-3 / 3.45e-6 / f64::from(BIN);
            let theta = (90.0 - el).to_radians();
            let per_px = s.sun_disc.heading_deg_per_px.unwrap();
            assert!(
                (per_px - (1.0 / (f * theta)).to_degrees()).abs() < 0.01 * per_px,
                "el {el}: {per_px}°/px"
            );
            err.push(e);
            err_off.push(heading_diff_deg(o.heading_deg.unwrap(), h));
            z.push(e / s.heading_std_deg.unwrap());
            disc_err.push(db / (sd / skycompass::engine::SunDiscConfig::default().sigma_px));
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let max = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    eprintln!(
        "heading RMS {:.4}° (polarization alone {:.4}°), max {:.4}°, RMS(error/σ) {:.2}, max |error/σ| {:.2}, disc centroid RMS {:.3} px",
        rms(&err),
        rms(&err_off),
        max(&err),
        rms(&z),
        max(&z),
        rms(&disc_err)
    );
    // The target at full resolution is 0.03° RMS; binned ×4, the polarization's
    // noise-limited error grows by about 4 (a sixteenth of the units): 0.12°.
    assert!(rms(&err) <= 0.12, "heading RMS {}", rms(&err));
    // σ coverage: no valid frame beyond 3σ.
    assert!(max(&z) <= 3.0, "max |error/σ| {}", max(&z));
}

#[test]
fn the_disc_settles_the_half_turn_the_intensity_cannot() {
    let cam = camera();
    // No intensity contrast is ever safe: the half-turn is the disc's alone.
    let cfg = EngineConfig {
        ambiguity_min_contrast: 10.0,
        ..EngineConfig::default()
    };
    let off = EngineConfig {
        sun_disc: skycompass::engine::SunDiscConfig {
            enabled: false,
            ..Default::default()
        },
        ..cfg.clone()
    };
    // A Berry sky (k1 = k2 = 1): its polarization is the same under a half turn.
    let berry = |h: f64| Scene {
        atmos: AtmosParams {
            a: 0.2,
            k1: 1.0,
            k2: 1.0,
        },
        ..scene(40.0, 100.0, h, 1)
    };
    let mut wrong_without = 0;
    for disc in [true, false] {
        let mut eng = engine(&cam, if disc { cfg.clone() } else { off.clone() });
        for k in 0u32..8 {
            let h = 20.0 + 45.0 * f64::from(k);
            let sc = berry(h);
            let img = render(&sc, &cam, 30 + u64::from(k)).unwrap();
            eng.reset_tracking();
            let s = eng.process(&img.as_frame().unwrap(), &ctx(&sc));
            let e = heading_diff_deg(s.heading_deg.unwrap(), h);
            if disc {
                assert_eq!(s.sun_disc.status, SunDiscStatus::Used, "{:?}", s.sun_disc);
                assert!(s.ambiguity_resolved);
                assert!(e.abs() < 0.5, "h {h}: heading off by {e}°");
            } else {
                assert!(!s.ambiguity_resolved);
                if e.abs() > 90.0 {
                    wrong_without += 1;
                }
            }
        }
        // The vehicle turns half a turn between two frames: tracking starts on the wrong
        // half, which fits the polarization exactly as well; the disc turns it round.
        if disc {
            eng.reset_tracking();
            let a = berry(20.0);
            let img = render(&a, &cam, 50).unwrap();
            let s1 = eng.process(&img.as_frame().unwrap(), &ctx(&a));
            assert!(heading_diff_deg(s1.heading_deg.unwrap(), 20.0).abs() < 0.5);
            for seed in [51, 52] {
                let b = berry(200.0);
                let img = render(&b, &cam, seed).unwrap();
                let s = eng.process(&img.as_frame().unwrap(), &ctx(&b));
                let e = heading_diff_deg(s.heading_deg.unwrap(), 200.0);
                assert!(e.abs() < 0.5, "after the half turn: off by {e}°");
                assert!(s.ambiguity_resolved);
            }
        }
    }
    // Without the disc no choice is safe (here the fit's cost happened to pick the right
    // half in every frame).
    eprintln!("half-turn wrong without the disc: {wrong_without} of 8");
}

#[test]
fn a_disc_that_disagrees_is_an_integrity_failure() {
    let cam = camera();
    let mut eng = engine(&cam, EngineConfig::default());
    let sc = scene(35.0, 150.0, 40.0, 2);
    let img = render(&sc, &cam, 11).unwrap();
    let frame = img.as_frame().unwrap();
    // A clock an hour off moves the sun by about 12° of azimuth and 3° of elevation: the
    // polarization alone cannot see it in one frame (the heading is simply 12° off), the disc's
    // elevation can.
    let wrong = FrameContext {
        sun: Some(SunAngles {
            azimuth_deg: 162.0,
            elevation_deg: 38.0,
        }),
        ..FrameContext::default()
    };
    let s = eng.process(&frame, &wrong);
    assert!(!s.is_valid());
    assert!(
        matches!(&s.error, Some(SolveFailure::SunDisc { detail }) if detail.contains("elevation")),
        "{:?}",
        s.error
    );
    assert_eq!(s.sun_disc.status, SunDiscStatus::Rejected);
    let mut off = engine(
        &cam,
        EngineConfig {
            sun_disc: skycompass::engine::SunDiscConfig {
                enabled: false,
                ..Default::default()
            },
            ..EngineConfig::default()
        },
    );
    let o = off.process(&frame, &wrong);
    assert!(o.is_valid(), "{:?}", o.error);
    assert!(heading_diff_deg(o.heading_deg.unwrap(), 40.0).abs() > 10.0);

    // A disc whose bearing agrees with neither half-turn candidate: the square around the sun
    // moved 6 pixels across the sun's azimuth (2.8° of bearing).
    eng.reset_tracking();
    let moved = shift_sun_patch(&img, &cam, &sc, 6.0);
    let s = eng.process(&moved.as_frame().unwrap(), &ctx(&sc));
    assert!(
        matches!(&s.error, Some(SolveFailure::SunDisc { detail }) if detail.contains("bearing")),
        "{:?} {:?}",
        s.error,
        s.sun_disc
    );
    assert!(!s.is_valid());
    assert_eq!(s.sun_disc.status, SunDiscStatus::Rejected);
}

/// The image with the square of 40 pixels around the sun moved by `shift` pixels (rounded
/// to whole mosaic units) across the sun's azimuth.
fn shift_sun_patch(img: &RawImage, cam: &Camera, sc: &Scene, shift: f64) -> RawImage {
    let lens = &cam.sensor.lens;
    let bearing = (sc.sun.azimuth_deg - sc.heading_deg).to_radians();
    let el = sc.sun.elevation_deg.to_radians();
    let (u, v) = lens
        .project(&skycompass::frames::sun_direction(bearing, el))
        .unwrap();
    let (cx, cy) = lens.principal_point();
    let (ru, rv) = (u - cx, v - cy);
    let n = ru.hypot(rv);
    let even = |x: f64| (x / 2.0).round() as i64 * 2;
    let (du, dv) = (even(-rv / n * shift), even(ru / n * shift));
    let old = img.as_frame().unwrap().to_u16();
    let mut px = old.clone();
    let w = img.width as usize;
    let (su, sv) = (u.round() as i64, v.round() as i64);
    for y in sv - 20..sv + 20 {
        for x in su - 20..su + 20 {
            let from = ((y - dv) as usize) * w + (x - du) as usize;
            px[(y as usize) * w + x as usize] = old[from];
        }
    }
    RawImage::from_u16(img.width, img.height, img.format, &px).unwrap()
}

#[test]
fn the_older_saturated_sun_and_a_hidden_sun_are_reported() {
    // The simulator without the disc saturates tens of degrees around the sun: rejected.
    let mut cam = Camera::phx050s(BIN);
    let mut eng = engine(&cam, EngineConfig::default());
    let sc = scene(35.0, 150.0, 40.0, 3);
    let s = eng.process(
        &render(&sc, &cam, 3).unwrap().as_frame().unwrap(),
        &ctx(&sc),
    );
    assert!(s.is_valid());
    assert_eq!(s.sun_disc.status, SunDiscStatus::Rejected);
    assert!(s.sun_disc.reason.unwrap().to_string().contains("wider"));
    // The sun outside what is rendered: not visible, and the frame is valid.
    cam = camera();
    cam.render_limit_deg = 45.0;
    eng.reset_tracking();
    let s = eng.process(
        &render(&sc, &cam, 4).unwrap().as_frame().unwrap(),
        &ctx(&sc),
    );
    assert!(s.is_valid());
    assert_eq!(s.sun_disc.status, SunDiscStatus::NotVisible);
    // With a flare ghost mirrored through the centre (where the other half-turn candidate
    // puts the sun), the disc is still the one used.
    cam = camera();
    if let Some(d) = cam.sun_disc.as_mut() {
        d.ghost = Some(FlareGhost {
            radius_deg: 1.5,
            intensity: 2.5,
        });
    }
    let mut eng = engine(&cam, EngineConfig::default());
    let s = eng.process(
        &render(&sc, &cam, 5).unwrap().as_frame().unwrap(),
        &ctx(&sc),
    );
    assert!(s.is_valid(), "{:?}", s.error);
    assert_eq!(s.sun_disc.status, SunDiscStatus::Used, "{:?}", s.sun_disc);
    assert!(
        heading_diff_deg(s.heading_deg.unwrap(), 40.0).abs() < 0.5,
        "{:?} {:?}",
        s.heading_deg,
        s.sun_disc
    );
}

#[test]
fn frames_of_the_independent_renderer_with_the_disc() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    const ELEVATIONS: [f64; 4] = [12.0, 28.0, 44.0, 60.0];
    let frames: Vec<serde_json::Value> = (0u32..4)
        .map(|k| {
            serde_json::json!({
                "name": format!("disc{k}"),
                "model": "improved-berry",
                "binning": BIN,
                "sun_azimuth_deg": 120.0 + 61.0 * f64::from(k),
                "sun_elevation_deg": ELEVATIONS[k as usize],
                "heading_deg": (23.0 + 97.0 * f64::from(k)) % 360.0,
                "A": 0.2,
                "k1": 1.2,
                "k2": 0.9,
                "seed": 40 + k,
                "crb": false,
                "sun_disc": {},
            })
        })
        .collect();
    common::render_sky(&py, dir.path(), "spec.json", &frames);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("truth.json")).unwrap())
            .unwrap();
    let cam = Camera::phx050s(BIN);
    let mut eng = engine(&cam, EngineConfig::default());
    for k in 0..4 {
        let name = format!("disc{k}");
        let t = &truth[&name];
        let img =
            skycompass::frame_file::load_frame(&dir.path().join(format!("{name}.pgm")), Some(8))
                .unwrap();
        let sun = SunAngles {
            azimuth_deg: t["sun_azimuth_deg"].as_f64().unwrap(),
            elevation_deg: t["sun_elevation_deg"].as_f64().unwrap(),
        };
        eng.reset_tracking();
        let s = eng.process(
            &img.as_frame().unwrap(),
            &FrameContext {
                sun: Some(sun),
                ..FrameContext::default()
            },
        );
        assert!(s.is_valid(), "{name}: {:?} {:?}", s.error, s.sun_disc);
        assert_eq!(
            s.sun_disc.status,
            SunDiscStatus::Used,
            "{name}: {:?}",
            s.sun_disc
        );
        let bearing = t["sun_bearing_deg"].as_f64().unwrap();
        let db = heading_diff_deg(s.sun_disc.bearing_deg.unwrap(), bearing);
        let de = s.sun_disc.elevation_deg.unwrap() - sun.elevation_deg;
        // Within the disc's own σ (1 pixel): a fifth of it here.
        assert!(
            db.abs() < 0.2 * s.sun_disc.bearing_std_deg.unwrap(),
            "{name}: disc bearing off by {db}°"
        );
        assert!(
            de.abs() < 0.2 * s.sun_disc.elevation_std_deg.unwrap(),
            "{name}: disc elevation off by {de}°"
        );
        let e = heading_diff_deg(s.heading_deg.unwrap(), t["heading_deg"].as_f64().unwrap());
        assert!(e.abs() < 3.0 * s.heading_std_deg.unwrap(), "{name}: {e}°");
        eprintln!("{name}: disc bearing {db:+.4}°, elevation {de:+.4}°, heading {e:+.4}°");
    }
}
