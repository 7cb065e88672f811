//! `skycompass calibrate`: the field calibration of Sec. III-C from a recording with an attitude
//! reference; writes the per-unit calibration file the engine loads and a report.

use super::dataset::{
    check_stop, progress_bar, stop_flag, write_atomically, Dataset, DatasetArgs, Interrupted,
};
use super::relative::{choose_scope, sequence_error, series_lines, CrossValidation};
use super::{parse_model, usage};
use anyhow::Context;
use clap::Args;
use skycompass::calibration::fit::{
    check_sequence, AtmosphereFit, CalibrateConfig, CalibrateError, Calibrator, Control, Scope,
};
use skycompass::figures::calibration_maps::CalibrationMaps;
use skycompass::sky::ModelKind;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Options of `skycompass calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// The input.
    #[command(flatten)]
    data: DatasetArgs,
    /// Calibration file to write (.npy, N × 22; see calibration.file). An existing file is
    /// replaced only when the calibration completes.
    #[arg(long, value_name = "FILE.npy")]
    out: PathBuf,
    /// Report to write as JSON (per-frame atmosphere, residuals, parameter statistics).
    #[arg(long, value_name = "FILE.json")]
    report: Option<PathBuf>,
    /// Directory for the calibration maps: calibration_maps.png/.svg (the AOP-relevant
    /// parameter combinations and the residual before and after, across the sensor) and
    /// calibration_histograms.png/.svg (created if missing).
    #[arg(long, value_name = "DIR")]
    report_dir: Option<PathBuf>,
    /// Model of the theoretical AOP: improved-berry, berry or rayleigh.
    #[arg(long, default_value = "improved-berry", value_parser = parse_model)]
    model: ModelKind,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=256))]
    threads: Option<u32>,
    /// Calibration passes (the atmosphere is refitted to the corrected AOP between passes).
    /// Not with --relative, which makes two: the sky fitted to the uncorrected AOP, then the
    /// sky and the sensor-wide errors fitted jointly.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=5))]
    passes: u32,
    /// The atmosphere of the theoretical AOP: one for the whole sequence, or one per frame (the
    /// paper's Step 2; the uncorrected sensor errors then bias it).
    #[arg(long, value_enum, default_value_t = Atmosphere::Sequence)]
    atmosphere: Atmosphere,
    /// What one fit covers: sensor (one set of the AOP-visible combinations for every unit;
    /// from 8 frames over 90° of rotation), smooth (low-order maps over the sensor; 12 frames
    /// over 90°) or unit (each unit on its own; 20 sky states). Default: unit for absolute
    /// headings; with --relative, chosen from the frames and their rotations (printed).
    #[arg(long, value_parser = parse_scope)]
    scope: Option<Scope>,
    /// With --relative: also calibrate on every other frame and solve the rest with and
    /// without that calibration, printing both relative-rotation errors.
    #[arg(long, requires = "relative")]
    cross_validate: bool,
}

fn parse_scope(s: &str) -> Result<Scope, String> {
    s.parse()
}

/// `--atmosphere`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Atmosphere {
    /// One [A, k1, k2] fitted to all frames jointly.
    Sequence,
    /// [A, k1, k2] per frame.
    PerFrame,
}

/// Runs `skycompass calibrate`.
pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    // The outputs must be writable before the long part.
    super::dataset::check_writable("--out", &args.out)?;
    if let Some(report) = &args.report {
        super::dataset::check_writable("--report", report)?;
    }
    if let Some(dir) = &args.report_dir {
        std::fs::create_dir_all(dir).map_err(|e| {
            usage(format!(
                "--report-dir: cannot create {}: {e}",
                dir.display()
            ))
        })?;
        super::dataset::check_writable("--report-dir", &dir.join("calibration_maps.png"))?;
    }
    let stop = stop_flag()?;
    let t0 = Instant::now();
    let data = Dataset::open(&args.data)?;
    let engine_cfg = data.engine_config()?;
    let mut cfg = CalibrateConfig::from_engine(&engine_cfg, args.model);
    cfg.passes = args.passes as usize;
    cfg.atmosphere = match args.atmosphere {
        Atmosphere::Sequence => AtmosphereFit::Sequence,
        Atmosphere::PerFrame => AtmosphereFit::PerFrame,
    };
    let yaw = cfg.sensor.mount_yaw_offset_deg;
    let (scope, scope_why) =
        choose_scope(args.scope, &data.references, yaw, data.relative.is_some());
    cfg.scope = scope;
    cfg.relative = data.relative;
    // Every check before the long part: enough frames, headings and rotation for the scope.
    let (states, _) =
        check_sequence(&data.references, yaw, scope).map_err(|e| sequence_error(&data, &e))?;
    let mut cv = if args.cross_validate {
        Some(CrossValidation::new(&data, &cfg)?)
    } else {
        None
    };
    let bounds = cfg.unit.bounds;
    let mut cal = Calibrator::new(cfg, data.len()).map_err(|e| usage(e.to_string()))?;
    tracing::info!(
        frames = data.len(),
        states,
        units = cal.units(),
        model = args.model.name(),
        "calibrating"
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.map_or(0, |t| t as usize))
        .build()
        .context("starting the worker threads")?;

    let pb = progress_bar(data.len() as u64, "frames");
    data.for_each(|index, img, r| {
        check_stop(&stop)?;
        let frame = img.as_frame().map_err(|e| usage(e.to_string()))?;
        cal.add_frame(&frame, r).map_err(|e| usage(e.to_string()))?;
        if let Some(cv) = cv.as_mut().filter(|_| index % 2 == 0) {
            cv.calibrator
                .add_frame(&frame, r)
                .map_err(|e| usage(e.to_string()))?;
        }
        pb.inc(1);
        Ok(())
    })?;
    pb.finish_and_clear();
    let t_frames = t0.elapsed();

    let done = AtomicUsize::new(0);
    let total = cal.progress_total() as u64;
    let pb = progress_bar(total, "units");
    let outcome = std::thread::scope(|s| {
        let ticker = s.spawn(|| {
            while done.load(Ordering::Relaxed) < total as usize && !stop.load(Ordering::Relaxed) {
                pb.set_position(done.load(Ordering::Relaxed) as u64);
                std::thread::sleep(std::time::Duration::from_millis(100));
                if pb.is_finished() {
                    break;
                }
            }
        });
        let control = Control {
            cancel: Some(&stop),
            progress: Some(&done),
        };
        let out = pool.install(|| cal.solve(&control));
        pb.finish_and_clear();
        // The ticker ends once the count is reached or the run stops.
        done.store(total as usize, Ordering::Relaxed);
        let _ = ticker.join();
        out
    });
    let outcome = match outcome {
        Ok(o) => o,
        Err(CalibrateError::Interrupted) => return Err(anyhow::Error::new(Interrupted)),
        Err(e) => return Err(usage(e.to_string())),
    };
    check_stop(&stop)?;
    let cross = match &cv {
        Some(cv) => Some(pool.install(|| cv.finish(&data, &engine_cfg, &stop))?),
        None => None,
    };
    let elapsed = t0.elapsed();

    write_atomically(&args.out, |tmp| {
        outcome.calibration.save(tmp).map_err(anyhow::Error::new)
    })?;
    let r = &outcome.report;
    if let Some(path) = &args.report {
        let mut json = serde_json::to_value(r).context("serializing the report")?;
        if let Some(m) = json.as_object_mut() {
            m.insert("seconds_total".into(), elapsed.as_secs_f64().into());
            m.insert("seconds_frames".into(), t_frames.as_secs_f64().into());
            m.insert("threads".into(), pool.current_num_threads().into());
            m.insert("input".into(), data.summary_json());
            if let (Some((o, series)), Some(cv)) = (&cross, &cv) {
                m.insert(
                    "cross_validation".into(),
                    serde_json::json!({
                        "scope": cv.scope.0,
                        "calibrated_frames": o.report.frames,
                        "relative_sun": o.report.relative_sun,
                        "series": series,
                    }),
                );
            }
        }
        let text = serde_json::to_string_pretty(&json).context("serializing the report")?;
        write_atomically(path, |tmp| {
            std::fs::write(tmp, text + "\n").with_context(|| format!("writing {}", tmp.display()))
        })?;
    }
    if let Some(dir) = &args.report_dir {
        let maps = CalibrationMaps::new(&outcome.units, &outcome.fits, &bounds)
            .context("the calibration maps")?;
        let out = super::figures::FigureWriter::new(dir);
        out.write("calibration_maps", &maps.maps()?)?;
        out.write("calibration_histograms", &maps.histograms()?)?;
    }
    println!(
        "calibrated {} of {} units in the {}° FOV from {} frames ({} distinct headings/sky states) with the {} model",
        r.units_calibrated,
        r.units_in_fov,
        r.fov_deg,
        r.frames,
        r.sky_states,
        r.model.name()
    );
    println!("scope: {scope_why}; {} passes", r.passes);
    if let Some(sun) = &r.relative_sun {
        match sun.elevation_deg {
            Some(e) => println!(
                "sun fitted in the frame of rotation 0: bearing {:.2}° clockwise from forward, elevation {e:.2}° (rotation spread {:.1}°)",
                sun.bearing_offset_deg, r.rotation_spread_deg
            ),
            None => println!(
                "sun from the frame times: the heading at rotation 0 is {:.2}° (rotation spread {:.1}°); the sky model's sun {:+.2}° off the ephemeris elevation",
                skycompass::angles::wrap_360(-sun.bearing_offset_deg),
                r.rotation_spread_deg,
                sun.elevation_offset_deg
            ),
        }
    }
    if let Some(j) = &r.joint {
        println!(
            "sensor-wide errors and sky fitted jointly: {} iterations, AOP residual {:.3}° → {:.3}°; channel noise {:.3e} per unit of full scale, floor {:.2e}",
            j.iterations, j.rms_start_deg, j.rms_deg, j.noise[0], j.noise[1]
        );
    }
    println!(
        "per-unit AOP residual (median): {:.2}° before, {:.2}° after; {:.1} fit iterations per unit; {} units left nominal",
        r.aop_rms_before_deg, r.aop_rms_after_deg, r.mean_iterations, r.units_skipped
    );
    if let (Some((o, series)), Some(cv)) = (&cross, &cv) {
        println!(
            "cross-validation: calibrated on the {} even frames (scope {}), solved the {} odd frames:",
            o.report.frames,
            cv.scope.1,
            data.len() - o.report.frames
        );
        for line in series_lines(series) {
            println!("  {line}");
        }
    }
    println!(
        "time: {:.1} s ({:.1} s reading and modelling frames, {:.1} s fitting units on {} threads)",
        elapsed.as_secs_f64(),
        t_frames.as_secs_f64(),
        (elapsed - t_frames).as_secs_f64(),
        pool.current_num_threads()
    );
    println!("{}", data.describe());
    for line in bound_warnings(r, &engine_cfg.solver.bounds) {
        println!("{line}");
    }
    match &args.report_dir {
        Some(dir) => println!(
            "wrote {} and calibration_maps.png/.svg, calibration_histograms.png/.svg in {}",
            args.out.display(),
            dir.display()
        ),
        None => println!("wrote {}", args.out.display()),
    }
    Ok(())
}

/// Warnings for a fit that leans on its bounds: the atmosphere at a bound of
/// `[solver.bounds]`, many unit parameters at the bounds of Sec. IV-C.
fn bound_warnings(
    r: &skycompass::calibration::fit::CalibrationReport,
    bounds: &skycompass::solver::Bounds,
) -> Vec<String> {
    let mut out = Vec::new();
    let at = |v: f64, (lo, hi): (f64, f64)| {
        let tol = 1e-6 * (hi - lo).abs().max(1e-9);
        if (v - lo).abs() <= tol {
            Some("lower")
        } else if (v - hi).abs() <= tol {
            Some("upper")
        } else {
            None
        }
    };
    for (name, key, range, pick) in [
        ("A", "a", bounds.a, 0usize),
        ("k1", "k1", bounds.k1, 1),
        ("k2", "k2", bounds.k2, 2),
    ] {
        let values: Vec<f64> = r
            .frames_detail
            .iter()
            .map(|f| [f.a, f.k1, f.k2][pick])
            .filter(|v| v.is_finite())
            .collect();
        let on: Vec<(f64, &str)> = values
            .iter()
            .filter_map(|&v| at(v, range).map(|side| (v, side)))
            .collect();
        if let Some((v, side)) = on.first() {
            out.push(format!(
                "warning: the fitted atmosphere's {name} = {v} sits on its {side} bound in {} of {} frames \
                 (solver.bounds.{key} = [{}, {}]); widen the bound or check the attitude reference and the model",
                on.len(),
                values.len(),
                range.0,
                range.1
            ));
        }
    }
    let share = r.mean_params_at_bound / skycompass::calibration::fit::unit_fit::NFIT as f64;
    if share > 0.05 {
        out.push(format!(
            "warning: {:.1} % of the fitted unit parameters sit on a bound of Sec. IV-C; the sensor's \
             errors may exceed them, or the model or the reference attitude may not fit the data",
            100.0 * share
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::bound_warnings;
    use skycompass::calibration::fit::{CalibrationReport, FrameReport};
    use skycompass::sky::ModelKind;
    use skycompass::solver::Bounds;

    /// A report of frames with these (A, k1, k2) and `at_bound` unit parameters on a bound
    /// (of 8) on average.
    fn report(atmospheres: &[(f64, f64, f64)], at_bound: f64) -> CalibrationReport {
        CalibrationReport {
            model: ModelKind::ImprovedBerry,
            scope: skycompass::calibration::fit::Scope::Unit,
            passes: 2,
            rotation_spread_deg: 10.0,
            relative_sun: None,
            joint: None,
            fov_deg: 88.0,
            frames: atmospheres.len(),
            sky_states: atmospheres.len(),
            units_in_fov: 1000,
            units_calibrated: 1000,
            units_skipped: 0,
            aop_rms_before_deg: 3.0,
            aop_rms_after_deg: 0.5,
            mean_iterations: 6.0,
            mean_params_at_bound: at_bound,
            parameters: Vec::new(),
            frames_detail: atmospheres
                .iter()
                .enumerate()
                .map(|(index, &(a, k1, k2))| FrameReport {
                    index,
                    heading_deg: 10.0 * index as f64,
                    sun_azimuth_deg: 120.0,
                    sun_elevation_deg: 40.0,
                    valid_units: 1000,
                    a,
                    k1,
                    k2,
                    residual_rms_deg: 1.0,
                    similarity: 0.99,
                })
                .collect(),
        }
    }

    #[test]
    fn a_fit_inside_its_bounds_gets_no_warning() {
        let b = Bounds::default();
        // Within the bounds (k2 1e-5 below the upper one, beyond the tolerance of 1.5e-6),
        // and exactly 5 % of the unit parameters on a bound: no warning.
        let r = report(&[(0.2, 1.0, 1.1), (0.3, 0.9, 2.0 - 1e-5)], 0.4);
        assert_eq!(bound_warnings(&r, &b), Vec::<String>::new());
        assert!(bound_warnings(&report(&[], 0.0), &b).is_empty());
    }

    #[test]
    fn an_atmosphere_on_its_bound_is_named_with_its_key_and_a_hint() {
        let b = Bounds::default();
        // k2 on its upper bound in two frames (once within the tolerance), k1 on its lower
        // bound in one; a frame without a fit is not counted.
        let r = report(
            &[
                (0.2, 1.0, 2.0),
                (0.2, 0.5 + 1e-7, 2.0 - 1e-6),
                (0.2, 1.1, 1.2),
                (f64::NAN, f64::NAN, f64::NAN),
            ],
            0.0,
        );
        assert_eq!(
            bound_warnings(&r, &b),
            [
                "warning: the fitted atmosphere's k1 = 0.5000001 sits on its lower bound in 1 of 3 \
                 frames (solver.bounds.k1 = [0.5, 2]); widen the bound or check the attitude \
                 reference and the model",
                "warning: the fitted atmosphere's k2 = 2 sits on its upper bound in 2 of 3 frames \
                 (solver.bounds.k2 = [0.5, 2]); widen the bound or check the attitude reference \
                 and the model",
            ]
        );
        // The configured bounds decide, not the defaults.
        let narrow = Bounds {
            a: (0.2, 0.4),
            ..Bounds::default()
        };
        let w = bound_warnings(&report(&[(0.2, 1.0, 1.0), (0.25, 1.0, 1.0)], 0.0), &narrow);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with(
                "warning: the fitted atmosphere's A = 0.2 sits on its lower bound in 1 of 2 \
                 frames (solver.bounds.a = [0.2, 0.4])"
            ),
            "{w:?}"
        );
    }

    #[test]
    fn many_unit_parameters_on_a_bound_are_reported_as_a_share() {
        let b = Bounds::default();
        let line = |share: &str| {
            format!(
                "warning: {share} % of the fitted unit parameters sit on a bound of Sec. IV-C; \
                 the sensor's errors may exceed them, or the model or the reference attitude \
                 may not fit the data"
            )
        };
        let ok = [(0.2, 1.0, 1.0)];
        // 0.928 of 8 parameters per unit: 11.6 %.
        assert_eq!(bound_warnings(&report(&ok, 0.928), &b), [line("11.6")]);
        // The threshold is 5 %.
        assert_eq!(bound_warnings(&report(&ok, 0.41), &b), [line("5.1")]);
        assert!(bound_warnings(&report(&ok, 0.4), &b).is_empty());
        // Both kinds at once, the atmosphere first.
        let w = bound_warnings(&report(&[(0.2, 1.0, 2.0)], 2.0), &b);
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w[0].contains("k2 = 2 sits on its upper bound"), "{w:?}");
        assert_eq!(w[1], line("25.0"));
    }
}
