//! The engine's accuracy on simulated skies: heading round trip over sun elevations, headings
//! and FOVs at full resolution, the half-turn choice, tilt, occluders, calibration, and the
//! model ordering of the paper.

mod common;

use common::*;
use skycompass::angles::heading_diff_deg;
use skycompass::calibration::ErrorBounds;
use skycompass::engine::{Engine, EngineConfig, FrameContext};
use skycompass::frames::Tilt;
use skycompass::sim::{render, true_calibration, Camera, Occluder, Scene, SensorErrors};
use skycompass::sky::{AtmosParams, ModelKind};
use skycompass::sun::SunAngles;

const FOVS: [f64; 3] = [51.8, 69.1, 88.0];

fn scene(el: f64, heading: f64, k: usize) -> Scene {
    // Improved-Berry truth with A and k inside the default bounds, varied over the grid.
    let atmos = AtmosParams {
        a: 0.1 + 0.05 * (k % 5) as f64,
        k1: 0.8 + 0.1 * (k % 7) as f64,
        k2: 0.7 + 0.1 * (k % 6) as f64,
    };
    Scene {
        sun: SunAngles {
            azimuth_deg: 20.0 + 37.0 * k as f64 % 360.0,
            elevation_deg: el,
        },
        heading_deg: heading,
        model: ModelKind::ImprovedBerry,
        atmos,
        ..Scene::default()
    }
}

#[test]
fn full_resolution_round_trip_grid() {
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 45.0;
    let mut engines: Vec<Engine> = FOVS.iter().map(|f| engine_for(&cam, *f, None)).collect();
    let mut errors: Vec<Vec<f64>> = vec![Vec::new(); FOVS.len()];
    let mut k = 0;
    for el in [5.0, 20.0, 35.0, 50.0, 65.0, 75.0] {
        for h in (0..12).map(|i| i as f64 * 30.0 + 7.0) {
            let sc = scene(el, h, k);
            k += 1;
            let img = render(&sc, &cam, k as u64).unwrap();
            let frame = img.as_frame().unwrap();
            let ctx = FrameContext {
                sun: Some(sc.sun),
                ..FrameContext::default()
            };
            for (i, eng) in engines.iter_mut().enumerate() {
                eng.reset_tracking();
                let sol = eng.process(&frame, &ctx);
                let heading = sol.heading_deg.unwrap_or_else(|| {
                    panic!(
                        "no heading at el {el} h {h} fov {}: {:?}",
                        FOVS[i], sol.error
                    )
                });
                let err = heading_diff_deg(heading, h);
                // The half-turn choice: always right here (the sun is at most 75° high, and the
                // sky's brighter half is always in view).
                assert!(
                    err.abs() < 1.0,
                    "el {el} h {h} fov {}: heading {heading} is off by {err}° (alt {:?}, margin {})",
                    FOVS[i],
                    sol.heading_alt_deg,
                    sol.ambiguity_margin
                );
                if el <= 70.0 {
                    assert!(
                        sol.ambiguity_resolved,
                        "el {el} h {h} fov {}: margin {}",
                        FOVS[i], sol.ambiguity_margin
                    );
                }
                let alt = heading_diff_deg(sol.heading_alt_deg.unwrap(), h + 180.0);
                assert!(
                    alt.abs() < 20.0,
                    "alternative heading {alt}° from the half turn"
                );
                errors[i].push(err);
            }
        }
    }
    for (i, e) in errors.iter().enumerate() {
        let worst = e.iter().fold(0f64, |a, b| a.max(b.abs()));
        let r = rms(e);
        println!(
            "FOV {:5.1}°: heading error RMS {r:.4}°, max {worst:.4}° over {} frames",
            FOVS[i],
            e.len()
        );
        assert!(r <= 0.1, "FOV {}: RMS {r}", FOVS[i]);
        assert!(worst <= 0.3, "FOV {}: max {worst}", FOVS[i]);
    }
}

#[test]
fn tracking_follows_a_turning_vehicle_and_tilt_is_compensated() {
    let mut cam = Camera::phx050s(2);
    cam.render_limit_deg = 45.0;
    cam.sensor.mount_yaw_offset_deg = 12.0;
    let mut eng = engine_for(&cam, 88.0, None);
    let mut errors = Vec::new();
    for i in 0..20 {
        let h = 300.0 + 2.5 * i as f64;
        let mut sc = scene(40.0, h, 3);
        sc.tilt = Tilt {
            roll_deg: 6.0 * (i as f64 * 0.4).sin(),
            pitch_deg: -4.0 + 0.3 * i as f64,
        };
        let (sol, err) = solve_scene(&mut eng, &cam, &sc, i);
        if i > 0 {
            assert_eq!(
                sol.mode,
                Some(skycompass::engine::SolveMode::Tracking),
                "frame {i}: {sol:?}"
            );
        }
        errors.push(err);
    }
    let r = rms(&errors);
    println!(
        "tilted, turning, yaw offset 12°: heading RMS {r:.4}° over {} frames",
        errors.len()
    );
    assert!(r < 0.1, "{errors:?}");

    // Ignoring the tilt costs degrees: the same scene solved as if level.
    // The sun to starboard (bearing 90°): a pitch moves it in azimuth by about
    // pitch·tan(elevation) in the camera's frame.
    let mut sc = scene(40.0, 0.0, 3);
    sc.heading_deg = sc.sun.azimuth_deg - 90.0;
    sc.tilt = Tilt {
        roll_deg: 0.0,
        pitch_deg: 8.0,
    };
    let img = render(&sc, &cam, 99).unwrap();
    eng.reset_tracking();
    let level = eng.process(
        &img.as_frame().unwrap(),
        &FrameContext {
            sun: Some(sc.sun),
            ..FrameContext::default()
        },
    );
    let err = heading_diff_deg(level.heading_deg.unwrap(), sc.heading_deg);
    println!("sun to starboard, 8° pitch, solved as level: error {err:.3}°");
    assert!(err.abs() > 3.0);
}

#[test]
fn occluders_and_an_overcast_sky() {
    let mut cam = Camera::phx050s(2);
    cam.render_limit_deg = 45.0;
    cam.occluders = vec![
        Occluder {
            zenith_deg: 30.0,
            azimuth_deg: 60.0,
            radius_deg: 12.0,
        },
        Occluder {
            zenith_deg: 40.0,
            azimuth_deg: -120.0,
            radius_deg: 8.0,
        },
    ];
    let mut eng = engine_for(&cam, 88.0, None);
    let (sol, err) = solve_scene(&mut eng, &cam, &scene(30.0, 77.0, 4), 1);
    println!(
        "two occluders: {} units rejected, heading error {err:.4}°",
        sol.units_rejected
    );
    assert!(sol.rejected.dark + sol.rejected.low_dop > 2000);
    assert!(err.abs() < 0.2);

    // No polarization at all (thick overcast): no heading, and the reason says so.
    let mut sc = scene(30.0, 77.0, 4);
    sc.dop_max = 0.0;
    cam.occluders.clear();
    eng.reset_tracking();
    let (sol, _) = solve_scene(&mut eng, &cam, &sc, 2);
    assert!(sol.heading_deg.is_none());
    let msg = sol.error.unwrap().to_string();
    assert!(msg.starts_with("clouds: only 0.0 % of the FOV"), "{msg}");

    // Night: too dark.
    let mut dark_cam = cam.clone();
    dark_cam.exposure = 0.0;
    let (sol, _) = solve_scene(&mut eng, &dark_cam, &scene(30.0, 77.0, 4), 3);
    assert!(sol.heading_deg.is_none());
    assert!(sol.error.unwrap().to_string().contains("too dark"));
}

#[test]
fn sensor_errors_need_the_calibration() {
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 45.0;
    cam.errors = SensorErrors::Random {
        seed: 42,
        bounds: ErrorBounds::PAPER,
    };
    let cal = true_calibration(&cam, 88.0).unwrap();
    let cfg = |cam: &Camera| EngineConfig {
        sensor: cam.sensor,
        fov_deg: 88.0,
        ..EngineConfig::default()
    };
    let mut calibrated = Engine::new(cfg(&cam), Some(&cal)).unwrap();
    // Without the calibration the fit leaves large residuals and the sky mask takes the
    // distorted DOP for cloud; let it report a heading anyway.
    let mut raw = Engine::new(
        EngineConfig {
            max_residual_deg: 60.0,
            sky_mask: skycompass::measure::SkyMask {
                coherence_min: 0.0,
                dim_fraction: 0.0,
                cloud_dop_fraction: 0.0,
            },
            ..cfg(&cam)
        },
        None,
    )
    .unwrap();
    let (mut with, mut without) = (Vec::new(), Vec::new());
    for (i, h) in [15.0, 95.0, 170.0, 240.0, 330.0].iter().enumerate() {
        let sc = scene(25.0 + 10.0 * i as f64, *h, i);
        calibrated.reset_tracking();
        raw.reset_tracking();
        with.push(solve_scene(&mut calibrated, &cam, &sc, i as u64).1);
        without.push(solve_scene(&mut raw, &cam, &sc, i as u64).1);
    }
    let (rw, ro) = (rms(&with), rms(&without));
    println!("sensor errors within the paper's bounds: heading RMS {rw:.4}° with the true calibration, {ro:.4}° without");
    assert!(rw <= 0.1, "{with:?}");
    assert!(ro > 3.0 * rw, "{without:?}");
}

#[test]
fn the_improved_model_beats_berry_and_rayleigh_on_an_improved_berry_sky() {
    let mut cam = Camera::phx050s(2);
    cam.render_limit_deg = 45.0;
    let mut stats = Vec::new();
    for model in ModelKind::ALL {
        let mut cfg = EngineConfig::default();
        cfg.solver.model = model;
        cfg.max_residual_deg = 45.0;
        let mut eng = engine_for(&cam, 88.0, Some(cfg));
        let (mut errs, mut sim, mut res) = (Vec::new(), Vec::new(), Vec::new());
        for (i, h) in (0..8).map(|i| (i, i as f64 * 45.0 + 3.0)) {
            let mut sc = scene(30.0 + 5.0 * (i % 3) as f64, h, i);
            sc.atmos = AtmosParams {
                a: 0.3,
                k1: 1.6,
                k2: 0.6,
            };
            eng.reset_tracking();
            let (sol, err) = solve_scene(&mut eng, &cam, &sc, i as u64);
            errs.push(err);
            sim.push(sol.similarity.unwrap_or(0.0));
            res.push(sol.residual_rms_deg.unwrap_or(90.0));
        }
        let mean_sim = sim.iter().sum::<f64>() / sim.len() as f64;
        let r = rms(&errs);
        let mean_res = res.iter().sum::<f64>() / res.len() as f64;
        println!(
            "{:>15}: heading RMS {r:.3}°, similarity {:.1} %, AOP residual {mean_res:.3}° RMS",
            model.name(),
            100.0 * mean_sim
        );
        stats.push((r, mean_sim, mean_res));
    }
    let (ray, berry, improved) = (stats[0], stats[1], stats[2]);
    // Rayleigh has no neutral points: clearly worse in heading and in similarity.
    assert!(improved.0 < 0.8 * ray.0, "{stats:?}");
    assert!(improved.1 > ray.1 + 0.05, "{stats:?}");
    // Berry's fixed anti-sun points barely show inside an 88° FOV: it fits the AOP no better.
    assert!(improved.2 <= berry.2 + 1e-6, "{stats:?}");
}

#[test]
fn a_jump_in_heading_is_searched_cold_at_once_and_tracking_resumes() {
    let mut cam = Camera::phx050s(4);
    cam.render_limit_deg = 45.0;
    let mut eng = engine_for(&cam, 88.0, None);
    // Tracking a slow turn, then the heading jumps back by 21.5° (a replay that loops), then
    // the turn goes on.
    let headings = [20.0, 20.5, 21.0, 21.5, 0.0, 0.5, 1.0];
    for (i, h) in headings.iter().enumerate() {
        let sc = scene(40.0, *h, 5);
        let (sol, err) = solve_scene(&mut eng, &cam, &sc, i as u64);
        assert!(err.abs() < 0.15, "frame {i}: heading error {err}°");
        let want = match i {
            0 | 4 => skycompass::engine::SolveMode::Cold,
            _ => skycompass::engine::SolveMode::Tracking,
        };
        assert_eq!(sol.mode, Some(want), "frame {i}: {sol:?}");
    }
}

#[test]
fn a_mirrored_cropped_readout_is_read_back_in_sensor_geometry() {
    use skycompass::measure::Readout;
    use skycompass::sensor::SensorGeometry;
    use skycompass::stokes::MosaicLayout;
    let cam = {
        let mut c = Camera::phx050s(2);
        c.render_limit_deg = 45.0;
        c
    };
    let truth = 33.0;
    let sc = scene(40.0, truth, 2);
    let sensor = skycompass::sim::render(&sc, &cam, 4).expect("render");
    let ctx = skycompass::engine::FrameContext {
        sun: Some(sc.sun),
        ..Default::default()
    };
    // A centred ROI, so that 88° of sky stays inside it whichever way the image is mirrored.
    let (w, h) = (900u32, 860u32);
    for (rx, ry) in [(true, false), (false, true), (true, true)] {
        let readout = Readout {
            offset_x: (cam.sensor.width - w) / 2 + 2,
            offset_y: (cam.sensor.height - h) / 2,
            reverse_x: rx,
            reverse_y: ry,
            ..Readout::full(cam.sensor.width, cam.sensor.height)
        };
        let img = skycompass::sim::read_out(&sensor, &readout, w, h).expect("readout");
        let frame = img.as_frame().unwrap();
        let mut cfg = EngineConfig {
            sensor: SensorGeometry::read_out(
                cam.sensor.lens,
                Default::default(),
                (w, h),
                Some(readout),
            ),
            fov_deg: 88.0,
            ..EngineConfig::default()
        };
        let sol = Engine::new(cfg.clone(), None)
            .unwrap()
            .process(&frame, &ctx);
        let err = heading_diff_deg(sol.heading_deg.expect("heading"), truth);
        println!("ReverseX {rx}, ReverseY {ry}: heading error {err:.4}°");
        assert!(err.abs() < 0.1, "{rx} {ry}: {sol:?}");
        // Taken as delivered (the mirrored image's own axes, the ROI's own principal point),
        // the sky is a mirror image and the heading comes out wrong.
        cfg.sensor.readout = None;
        cfg.sensor.layout = MosaicLayout::new(Default::default(), rx, ry);
        cfg.sensor.lens = cam
            .sensor
            .lens
            .for_roi(f64::from(readout.offset_x), f64::from(readout.offset_y));
        let naive = Engine::new(cfg, None).unwrap().process(&frame, &ctx);
        if let Some(hd) = naive.heading_deg {
            let e = heading_diff_deg(hd, truth);
            assert!(e.abs() > 5.0, "{rx} {ry}: naive heading error only {e}°");
        }
    }
}
