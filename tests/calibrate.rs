//! Field calibration on simulated data made the paper's way: a level camera turned every 10°,
//! 36 headings × 10 frames, random sensor errors inside the paper's bounds, shot and read noise,
//! an improved-Berry sky. Reduced resolution (the PHX050S-P binned by 4: about 7,800 units in
//! the 88° FOV).

mod common;

use skycompass::angles::heading_diff_deg;
use skycompass::calibrate::unit_fit::{aop_error_deg, AopCombinations};
use skycompass::calibrate::{
    check_references, AtmosphereFit, CalibrateConfig, CalibrateError, CalibrationOutcome,
    Calibrator, Control, FrameReference,
};
use skycompass::calibration::{Calibration, ErrorBounds};
use skycompass::engine::{Engine, EngineConfig, FrameContext};
use skycompass::evaluate::heading_error_std;
use skycompass::frames::Tilt;
use skycompass::pixel::RawImage;
use skycompass::sim::{render, true_calibration, Camera, Scene, SensorErrors};
use skycompass::sky::{AtmosParams, ModelKind};
use skycompass::sun::SunAngles;
use std::sync::OnceLock;

const SUN: SunAngles = SunAngles {
    azimuth_deg: 135.0,
    elevation_deg: 35.0,
};

fn camera() -> Camera {
    let mut cam = Camera::phx050s(4);
    cam.render_limit_deg = 46.0;
    cam.errors = SensorErrors::Random {
        seed: 2023,
        bounds: ErrorBounds::PAPER,
    };
    cam
}

const ATMOS: AtmosParams = AtmosParams {
    a: 0.2,
    k1: 1.2,
    k2: 0.9,
};

/// The sky of the test frames: another day, with the sun elsewhere and a hazier atmosphere.
const TEST_SUN: SunAngles = SunAngles {
    azimuth_deg: 230.0,
    elevation_deg: 50.0,
};
const TEST_ATMOS: AtmosParams = AtmosParams {
    a: 0.3,
    k1: 1.4,
    k2: 0.8,
};

fn scene(heading: f64, model: ModelKind) -> Scene {
    Scene {
        sun: SUN,
        heading_deg: heading,
        tilt: Tilt::default(),
        model,
        atmos: ATMOS,
        dop_max: 0.7,
        ..Scene::default()
    }
}

/// 36 headings 10° apart, 10 frames each (frame noise differs).
fn sequence(model: ModelKind) -> Vec<(RawImage, FrameReference)> {
    let cam = camera();
    let mut out = Vec::with_capacity(360);
    for h in 0..36 {
        for f in 0..10 {
            let heading = 10.0 * h as f64;
            let img = render(&scene(heading, model), &cam, (h * 10 + f) as u64).unwrap();
            out.push((
                img,
                FrameReference {
                    sun: SUN,
                    heading_deg: heading,
                    tilt: Tilt::default(),
                },
            ));
        }
    }
    out
}

fn config(model: ModelKind) -> CalibrateConfig {
    let cam = camera();
    let mut cfg = CalibrateConfig::from_engine(&engine_config(&cam), model);
    cfg.fov_deg = 88.0;
    cfg
}

fn engine_config(cam: &Camera) -> EngineConfig {
    EngineConfig {
        sensor: cam.sensor,
        fov_deg: 88.0,
        // Uncorrected sensor errors leave large residuals; keep the heading anyway.
        max_residual_deg: 60.0,
        ..EngineConfig::default()
    }
}

fn calibrate(model: ModelKind, frames: &[(RawImage, FrameReference)]) -> CalibrationOutcome {
    let mut cal = Calibrator::new(config(model), frames.len()).unwrap();
    for (img, r) in frames {
        cal.add_frame(&img.as_frame().unwrap(), r).unwrap();
    }
    cal.solve(&Control::default()).unwrap()
}

fn improved_sky() -> &'static Vec<(RawImage, FrameReference)> {
    static SEQ: OnceLock<Vec<(RawImage, FrameReference)>> = OnceLock::new();
    SEQ.get_or_init(|| sequence(ModelKind::ImprovedBerry))
}

fn improved_outcome() -> &'static CalibrationOutcome {
    static OUT: OnceLock<CalibrationOutcome> = OnceLock::new();
    OUT.get_or_init(|| calibrate(ModelKind::ImprovedBerry, improved_sky()))
}

/// Heading error STD (eq. 27) over a test sequence of fresh frames: other headings, other noise,
/// another sky.
fn heading_std(calibration: Option<&Calibration>) -> (f64, usize) {
    let cam = camera();
    let mut eng = Engine::new(engine_config(&cam), calibration).unwrap();
    let mut errors = Vec::new();
    let mut failed = 0;
    for i in 0..72 {
        let heading = 5.0 * i as f64 + 2.5;
        let sc = Scene {
            sun: TEST_SUN,
            atmos: TEST_ATMOS,
            ..scene(heading, ModelKind::ImprovedBerry)
        };
        let img = render(&sc, &cam, 10_000 + i as u64).unwrap();
        let ctx = FrameContext {
            sun: Some(TEST_SUN),
            ..FrameContext::default()
        };
        let sol = eng.process(&img.as_frame().unwrap(), &ctx);
        match sol.heading_deg {
            Some(h) => errors.push(Some(heading_diff_deg(h, heading))),
            None => {
                failed += 1;
                errors.push(None);
            }
        }
    }
    (heading_error_std(&errors).unwrap_or(f64::NAN), failed)
}

/// Per-unit recovery of the AOP-relevant part: the largest AOP error the fitted calibration
/// leaves (degrees) and the errors of the seven combinations, as medians and 95th percentiles.
fn recovery(out: &CalibrationOutcome) -> (Vec<f64>, [Vec<f64>; 7], [Vec<f64>; 7]) {
    let cam = camera();
    let mut aop = Vec::new();
    let mut comb: [Vec<f64>; 7] = Default::default();
    let mut spread: [Vec<f64>; 7] = Default::default();
    for ((row, col), fit) in out.units.iter().zip(&out.fits) {
        let Some(fit) = fit else { continue };
        let truth = cam.errors.unit(*row, *col);
        aop.push(aop_error_deg(&fit.errors, &truth).unwrap());
        let a = AopCombinations::of(&fit.errors).to_array();
        let b = AopCombinations::of(&truth).to_array();
        let n = AopCombinations::of(&skycompass::calibration::UnitErrors::NOMINAL).to_array();
        for j in 0..7 {
            comb[j].push((a[j] - b[j]).abs());
            spread[j].push((n[j] - b[j]).abs());
        }
    }
    (aop, comb, spread)
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn the_aop_relevant_parameters_come_back() {
    let out = improved_outcome();
    let r = &out.report;
    println!(
        "{} frames, {} states, {} of {} units calibrated; AOP RMS per unit {:.2}° → {:.2}° (median), {:.1} iterations",
        r.frames, r.sky_states, r.units_calibrated, r.units_in_fov, r.aop_rms_before_deg, r.aop_rms_after_deg, r.mean_iterations
    );
    let n = r.frames_detail.len() as f64;
    let mean = |f: fn(&skycompass::calibrate::FrameReport) -> f64| {
        r.frames_detail.iter().map(f).sum::<f64>() / n
    };
    println!(
        "fitted atmosphere, mean over frames: A {:.4}, k1 {:.4}, k2 {:.4} (truth {}, {}, {})",
        mean(|f| f.a),
        mean(|f| f.k1),
        mean(|f| f.k2),
        ATMOS.a,
        ATMOS.k1,
        ATMOS.k2
    );
    assert_eq!(r.frames, 360);
    assert_eq!(r.sky_states, 36);
    assert!(r.units_calibrated as f64 > 0.97 * r.units_in_fov as f64);
    let (aop, comb, spread) = recovery(out);
    let (aop50, aop95) = (quantile(&aop, 0.5), quantile(&aop, 0.95));
    println!("largest AOP error left per unit: median {aop50:.3}°, 95 % {aop95:.3}°");
    let mut med = [0.0; 7];
    for j in 0..7 {
        med[j] = quantile(&comb[j], 0.5);
        println!(
            "{:>24}: error median {:.4}, 95 % {:.4}; spread of the truth (median |truth − nominal|) {:.4}",
            AopCombinations::NAMES[j],
            med[j],
            quantile(&comb[j], 0.95),
            quantile(&spread[j], 0.5)
        );
        // Every combination comes back far better than the nominal guess.
        assert!(
            med[j] < 0.25 * quantile(&spread[j], 0.5),
            "{}",
            AopCombinations::NAMES[j]
        );
    }
    // The tolerances reached (median over units; the 95th percentiles are printed above).
    let tol = [0.15, 0.2, 0.02, 0.02, 0.015, 0.007, 0.007];
    for j in 0..7 {
        assert!(
            med[j] < tol[j],
            "{} {} ≥ {}",
            AopCombinations::NAMES[j],
            med[j],
            tol[j]
        );
    }
    // 3.5° measured: every pixel is rendered at its own direction, and the channels are
    // brought to the unit's centre with a brightness gradient that carries the neighbours'
    // gain errors before they are calibrated.
    assert!(aop50 < 4.5, "AOP error {aop50}°");
    // Invisible directions stay at nominal: the common gain (mean λ = 1 unless that would push
    // a gain out of its bounds), the pairs' common offsets, η, and the split of each gain
    // between λ and β.
    let mut off_nominal = 0;
    let mut calibrated = 0;
    for fit in out.fits.iter().flatten() {
        let e = fit.errors;
        calibrated += 1;
        let mean_l = e.lambda.iter().sum::<f64>() / 4.0;
        assert!((mean_l - 1.0).abs() < 0.05, "{mean_l}");
        if (mean_l - 1.0).abs() > 1e-9 {
            off_nominal += 1;
        }
        assert!((e.delta[0] + e.delta[2]).abs() < 1e-12 && (e.delta[1] + e.delta[3]).abs() < 1e-12);
        assert!(e.eta.iter().all(|v| *v == 1.0));
        assert!((0..4).all(|k| (e.beta[k] - 0.5 * e.lambda[k]).abs() < 1e-12));
        e.check(&ErrorBounds::PAPER).unwrap();
    }
    println!("common gain off nominal in {off_nominal} of {calibrated} units");
    assert!(off_nominal * 20 < calibrated);
}

#[test]
fn heading_after_calibration_matches_the_true_calibration() {
    let out = improved_outcome();
    let cam = camera();
    let truth = true_calibration(&cam, 88.0).unwrap();
    let (raw, raw_failed) = heading_std(None);
    let (with_truth, f1) = heading_std(Some(&truth));
    let (fitted, f2) = heading_std(Some(&out.calibration));
    println!(
        "heading error STD (eq. 27) over 72 test frames: uncalibrated {raw:.3}° ({raw_failed} failed), true calibration {with_truth:.3}° ({f1} failed), field calibration {fitted:.3}° ({f2} failed)"
    );
    assert_eq!(f1 + f2, 0);
    assert!(fitted <= 1.2 * with_truth, "{fitted} vs {with_truth}");
    assert!(raw_failed > 0 || raw > 3.0 * fitted, "{raw} vs {fitted}");
}

#[test]
fn rayleigh_calibration_on_a_berry_sky_is_worse() {
    let improved = improved_outcome();
    let rayleigh = calibrate(ModelKind::Rayleigh, improved_sky());
    let (a_imp, _, _) = recovery(improved);
    let (a_ray, _, _) = recovery(&rayleigh);
    let (m_imp, m_ray) = (quantile(&a_imp, 0.5), quantile(&a_ray, 0.5));
    let (h_imp, _) = heading_std(Some(&improved.calibration));
    let (h_ray, _) = heading_std(Some(&rayleigh.calibration));
    println!(
        "improved-Berry sky calibrated with improved Berry: AOP error median {m_imp:.3}°, heading STD {h_imp:.3}°; with Rayleigh: {m_ray:.3}°, {h_ray:.3}°"
    );
    assert!(m_ray > 3.0 * m_imp, "{m_ray} vs {m_imp}");
    assert!(h_ray > 1.3 * h_imp, "{h_ray} vs {h_imp}");
}

#[test]
fn a_per_frame_atmosphere_inherits_the_sensor_errors() {
    // The paper's Step 2 fits [A, k1, k2] per frame; with the uncorrected sensor errors in the
    // data a single frame's k1, k2 wander (the FOV hardly constrains them), and the units
    // absorb the resulting model errors. One atmosphere for the sequence does not.
    let mut cfg = config(ModelKind::ImprovedBerry);
    cfg.atmosphere = AtmosphereFit::PerFrame;
    let frames = improved_sky();
    let mut cal = Calibrator::new(cfg, frames.len()).unwrap();
    for (img, r) in frames {
        cal.add_frame(&img.as_frame().unwrap(), r).unwrap();
    }
    let per_frame = cal.solve(&Control::default()).unwrap();
    let k1: Vec<f64> = per_frame
        .report
        .frames_detail
        .iter()
        .map(|f| f.k1)
        .collect();
    let spread = quantile(&k1, 0.9) - quantile(&k1, 0.1);
    let (h_seq, _) = heading_std(Some(&improved_outcome().calibration));
    let (h_frame, _) = heading_std(Some(&per_frame.calibration));
    println!(
        "per-frame atmosphere: k1 from {:.2} to {:.2} (10–90 %), heading STD {h_frame:.3}°; one atmosphere for the sequence: {h_seq:.3}°",
        quantile(&k1, 0.1),
        quantile(&k1, 0.9)
    );
    // The k's wander, and the heading with them.
    assert!(spread > 0.05, "{spread}");
    assert!(h_frame > 1.2 * h_seq, "{h_frame} vs {h_seq}");
}

#[test]
fn deterministic_across_thread_counts() {
    // A shorter run (the first 2 frames of each heading) suffices to compare bit for bit.
    let frames: Vec<_> = improved_sky()
        .chunks(10)
        .flat_map(|c| c[..2].iter().cloned())
        .collect();
    let mut cal = Calibrator::new(config(ModelKind::ImprovedBerry), frames.len()).unwrap();
    for (img, r) in &frames {
        cal.add_frame(&img.as_frame().unwrap(), r).unwrap();
    }
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| cal.solve(&Control::default()).unwrap())
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.calibration, b.calibration);
    assert!(!a.calibration.units.is_empty());
}

#[test]
fn interrupted_solve_reports_it() {
    let frames: Vec<_> = improved_sky().iter().step_by(9).cloned().collect();
    let mut cal = Calibrator::new(config(ModelKind::ImprovedBerry), frames.len()).unwrap();
    for (img, r) in &frames {
        cal.add_frame(&img.as_frame().unwrap(), r).unwrap();
    }
    let stop = std::sync::atomic::AtomicBool::new(true);
    let err = cal
        .solve(&Control {
            cancel: Some(&stop),
            progress: None,
        })
        .unwrap_err();
    assert!(matches!(err, CalibrateError::Interrupted));
}

#[test]
fn bad_input_is_refused_before_the_work() {
    // Too few headings: 10 headings × 36 frames.
    let refs: Vec<FrameReference> = (0..360)
        .map(|i| FrameReference {
            sun: SUN,
            heading_deg: 36.0 * (i / 36) as f64,
            tilt: Tilt::default(),
        })
        .collect();
    let msg = check_references(&refs, 0.0, 20).unwrap_err().to_string();
    assert!(
        msg.contains("too few frames or headings") && msg.contains("10 distinct"),
        "{msg}"
    );
    // Too few frames.
    let msg = check_references(&refs[..12], 0.0, 20)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("12 frames"), "{msg}");
    // 36 headings suffice.
    let refs36: Vec<FrameReference> = (0..360)
        .map(|i| FrameReference {
            sun: SUN,
            heading_deg: 10.0 * (i / 10) as f64,
            tilt: Tilt::default(),
        })
        .collect();
    assert_eq!(check_references(&refs36, 0.0, 20).unwrap(), 36);
    // A sun below the horizon.
    let mut bad = refs36.clone();
    bad[5].sun.elevation_deg = -3.0;
    let msg = check_references(&bad, 0.0, 20).unwrap_err().to_string();
    assert!(
        msg.contains("frame 5") && msg.contains("below the horizon"),
        "{msg}"
    );
    // A frame that does not match the lens and sensor.
    let mut cal = Calibrator::new(config(ModelKind::ImprovedBerry), 10).unwrap();
    let small = render(
        &scene(0.0, ModelKind::ImprovedBerry),
        &Camera::phx050s(8),
        1,
    )
    .unwrap();
    let msg = cal
        .add_frame(&small.as_frame().unwrap(), &refs36[0])
        .unwrap_err()
        .to_string();
    assert!(msg.contains("306×256") && msg.contains("612×512"), "{msg}");
    // Solving a calibrator with too few frames.
    let img = &improved_sky()[0].0;
    for r in &refs36[..5] {
        cal.add_frame(&img.as_frame().unwrap(), r).unwrap();
    }
    let msg = cal.solve(&Control::default()).unwrap_err().to_string();
    assert!(msg.contains("too few frames"), "{msg}");
}

/// The full-resolution case of the issue: 360 frames at 2448×2048, 88° FOV (about 126,000
/// units), two passes. Not a CI test (it renders 360 full frames); run with
/// `cargo test --release --test calibrate full_resolution_timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn full_resolution_timing() {
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 45.0;
    cam.errors = SensorErrors::Random {
        seed: 2023,
        bounds: ErrorBounds::PAPER,
    };
    let mut cfg = CalibrateConfig::from_engine(&engine_config(&cam), ModelKind::ImprovedBerry);
    cfg.fov_deg = 88.0;
    let mut cal = Calibrator::new(cfg, 360).unwrap();
    let mut frames_time = std::time::Duration::ZERO;
    for h in 0..36 {
        for f in 0..10 {
            let heading = 10.0 * h as f64;
            let img = render(
                &scene(heading, ModelKind::ImprovedBerry),
                &cam,
                (h * 10 + f) as u64,
            )
            .unwrap();
            let r = FrameReference {
                sun: SUN,
                heading_deg: heading,
                tilt: Tilt::default(),
            };
            let t = std::time::Instant::now();
            cal.add_frame(&img.as_frame().unwrap(), &r).unwrap();
            frames_time += t.elapsed();
        }
    }
    let t = std::time::Instant::now();
    let out = cal.solve(&Control::default()).unwrap();
    let solve_time = t.elapsed();
    println!(
        "full resolution: {} units × 360 frames on {} threads: adding frames {:.1} s, solving (2 passes) {:.1} s, total {:.1} s; {:.1} iterations per unit, AOP RMS {:.2}° → {:.2}°",
        out.report.units_in_fov,
        rayon::current_num_threads(),
        frames_time.as_secs_f64(),
        solve_time.as_secs_f64(),
        (frames_time + solve_time).as_secs_f64(),
        out.report.mean_iterations,
        out.report.aop_rms_before_deg,
        out.report.aop_rms_after_deg
    );
}
