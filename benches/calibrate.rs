//! Field calibration: one unit's 20-parameter fit over 360 frames, and the whole solve of a
//! binned sensor (PHX050S-P binned by 4: 7,876 units in the 88° FOV, 360 frames, two passes).
//! The full-resolution figure (126,000 units × 360 frames) is timed by the ignored test
//! `full_resolution_timing` in tests/calibrate.rs.

use criterion::{criterion_group, criterion_main, Criterion};
use skycompass::calibrate::unit_fit::{fit_unit, UnitFitConfig, UnitObservation};
use skycompass::calibrate::{CalibrateConfig, Calibrator, Control, FrameReference};
use skycompass::calibration::ErrorBounds;
use skycompass::engine::EngineConfig;
use skycompass::frames::Tilt;
use skycompass::sim::{random_unit_errors, render, Camera, Scene, SensorErrors};
use skycompass::sky::ModelKind;
use std::hint::black_box;

fn unit_observations(unit: u32) -> Vec<UnitObservation> {
    let truth = random_unit_errors(3, unit, unit, &ErrorBounds::PAPER);
    (0..360)
        .map(|m| {
            let psi = m as f64 * 0.37;
            let i = 0.2 + 0.3 * ((m as f64) * 0.11).sin().abs();
            let d = 0.2 + 0.4 * ((m as f64) * 0.07).cos().abs();
            let mut r = truth.response(i, d, psi);
            // A little noise, as from an 8-bit sensor.
            for (k, v) in r.iter_mut().enumerate() {
                *v += 0.002 * (((m * 7 + k * 13) % 17) as f64 / 8.0 - 1.0);
            }
            UnitObservation {
                i: r,
                c: (2.0 * psi).cos(),
                s: (2.0 * psi).sin(),
                w: 1.0,
            }
        })
        .collect()
}

fn unit_fit(c: &mut Criterion) {
    let obs: Vec<Vec<UnitObservation>> = (0..64).map(unit_observations).collect();
    let cfg = UnitFitConfig::default();
    let mut k = 0;
    c.bench_function("unit_fit/360_frames", |b| {
        b.iter(|| {
            k = (k + 1) % obs.len();
            black_box(fit_unit(black_box(&obs[k]), &cfg))
        })
    });
}

fn solve(c: &mut Criterion) {
    let mut cam = Camera::phx050s(4);
    cam.render_limit_deg = 46.0;
    cam.errors = SensorErrors::Random {
        seed: 2023,
        bounds: ErrorBounds::PAPER,
    };
    let engine = EngineConfig {
        sensor: cam.sensor,
        fov_deg: 88.0,
        ..EngineConfig::default()
    };
    let cfg = CalibrateConfig::from_engine(&engine, ModelKind::ImprovedBerry);
    let mut cal = Calibrator::new(cfg, 360).expect("calibrator");
    let sun = Scene::default().sun;
    for h in 0..36 {
        for f in 0..10 {
            let scene = Scene {
                heading_deg: 10.0 * h as f64,
                ..Scene::default()
            };
            let img = render(&scene, &cam, (h * 10 + f) as u64).expect("render");
            let r = FrameReference {
                sun,
                heading_deg: scene.heading_deg,
                tilt: Tilt::default(),
            };
            cal.add_frame(&img.as_frame().expect("frame"), &r)
                .expect("frame");
        }
    }
    let mut g = c.benchmark_group("calibrate");
    g.sample_size(10);
    g.bench_function("solve_7876_units_360_frames_2_passes", |b| {
        b.iter(|| black_box(cal.solve(&Control::default()).expect("solve")))
    });
    g.finish();
}

criterion_group!(benches, unit_fit, solve);
criterion_main!(benches);
