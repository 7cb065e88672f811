//! What `calibrate` and `evaluate` share for rotations relative to the first frame
//! (`--relative`): the choice of the calibration's scope, the relative-rotation error of a
//! folder's frames with and without calibrations, its text, and the cross-validation of a
//! calibration (calibrated on every other frame, checked on the rest).

use super::dataset::{check_stop, Dataset};
use super::usage;
use skycompass::calibration::fit::scope::rotation_spread_deg;
use skycompass::calibration::fit::{
    check_references, CalibrateConfig, CalibrateError, CalibrationOutcome, Calibrator, Control,
    FrameReference, Scope,
};
use skycompass::calibration::Calibration;
use skycompass::engine::EngineConfig;
use skycompass::evaluate::{RelativeEvaluator, RelativeSeries};
use std::sync::atomic::AtomicBool;

/// The scope of a calibration and why: the one given, or for a relative sequence the one
/// [`Scope::default_for`] picks from its frames and rotations (an absolute one defaults to
/// `unit`, the paper's fit).
pub fn choose_scope(
    given: Option<Scope>,
    refs: &[FrameReference],
    mount_yaw_offset_deg: f64,
    relative: bool,
) -> (Scope, String) {
    let spread = rotation_spread_deg(&refs.iter().map(|r| r.heading_deg).collect::<Vec<_>>());
    match given {
        Some(s) => (s, format!("{} (--scope)", s.name())),
        None if relative => {
            let states = check_references(refs, mount_yaw_offset_deg, 0).unwrap_or(refs.len());
            let s = Scope::default_for(refs.len(), states, spread);
            (
                s,
                format!(
                    "{} (the default for {} frames over {spread:.1}° of rotation; --scope sets another)",
                    s.name(),
                    refs.len()
                ),
            )
        }
        None => (
            Scope::Unit,
            "unit (the default for absolute headings; --scope sets another)".into(),
        ),
    }
}

/// A calibration error about the sequence, naming the CSV it came from.
pub fn sequence_error(data: &Dataset, e: &CalibrateError) -> anyhow::Error {
    match &data.csv {
        Some(csv) => usage(format!("{}: {e}", csv.display())),
        None => usage(e.to_string()),
    }
}

/// Solves the frames `keep` selects (by index) without time or place, uncalibrated and with
/// each of `calibrations`, and returns every series' relative-rotation error.
pub fn evaluate_frames(
    data: &Dataset,
    engine: &EngineConfig,
    calibrations: &[(String, Calibration)],
    keep: impl Fn(usize) -> bool,
    stop: &AtomicBool,
) -> anyhow::Result<Vec<RelativeSeries>> {
    let mut ev = RelativeEvaluator::new(engine, calibrations).map_err(|e| usage(e.to_string()))?;
    data.for_each(|index, img, r| {
        check_stop(stop)?;
        if keep(index) {
            let frame = img.as_frame().map_err(|e| usage(e.to_string()))?;
            ev.add_frame(&frame, r.heading_deg, r.tilt, r.sun.azimuth_deg);
        }
        Ok(())
    })?;
    Ok(ev.finish())
}

/// One line per series: solved frames, RMSE and max with the mean removed, the harmonics,
/// half-turn flips and the reasons of frames without a solution.
pub fn series_lines(series: &[RelativeSeries]) -> Vec<String> {
    series
        .iter()
        .map(|s| {
            let label = match &s.calibration {
                Some(c) => format!("calibration {c}"),
                None => "uncalibrated".to_string(),
            };
            let failed = if s.failed.is_empty() {
                String::new()
            } else {
                let parts: Vec<String> =
                    s.failed.iter().map(|(r, n)| format!("{r}: {n}")).collect();
                format!("; without a solution: {}", parts.join(", "))
            };
            match &s.error {
                Some(e) => {
                    let h: Vec<String> = e
                        .harmonics
                        .iter()
                        .map(|h| format!("{}: {:.4}°", ordinal(h.order), h.amplitude_deg))
                        .collect();
                    format!(
                        "{label}: {} of {} frames solved, relative RMSE {:.4}° (mean removed), max {:.4}°; harmonics in the rotation angle {}; {} half-turn flips{failed}",
                        e.solved,
                        e.frames,
                        e.rmse_deg,
                        e.max_deg,
                        h.join(", "),
                        e.half_turns
                    )
                }
                None => format!("{label}: fewer than two frames solved{failed}"),
            }
        })
        .collect()
}

fn ordinal(k: u32) -> String {
    match k {
        1 => "1st".into(),
        2 => "2nd".into(),
        3 => "3rd".into(),
        k => format!("{k}th"),
    }
}

/// The cross-validation of a relative calibration: calibrated on the even frames, checked on
/// the odd ones.
pub struct CrossValidation {
    /// The calibrator of the even frames.
    pub calibrator: Calibrator,
    /// The scope used, and why.
    pub scope: (Scope, String),
}

impl CrossValidation {
    /// Checks that the even frames support a calibration: the scope of the full calibration
    /// when they do, else their own default.
    pub fn new(data: &Dataset, full: &CalibrateConfig) -> anyhow::Result<Self> {
        let yaw = full.sensor.mount_yaw_offset_deg;
        let even: Vec<FrameReference> = data.references.iter().step_by(2).copied().collect();
        let scope = if skycompass::calibration::fit::check_sequence(&even, yaw, full.scope).is_ok()
        {
            (
                full.scope,
                format!("{} (as the full calibration)", full.scope.name()),
            )
        } else {
            choose_scope(None, &even, yaw, true)
        };
        skycompass::calibration::fit::check_sequence(&even, yaw, scope.0).map_err(|e| {
            let csv = data
                .csv
                .as_ref()
                .map_or(String::new(), |c| format!("{}: ", c.display()));
            usage(format!(
                "{csv}--cross-validate calibrates on every other frame ({} of {}): {e}",
                even.len(),
                data.len()
            ))
        })?;
        let mut cfg = full.clone();
        cfg.scope = scope.0;
        let calibrator = Calibrator::new(cfg, even.len()).map_err(|e| usage(e.to_string()))?;
        Ok(Self { calibrator, scope })
    }

    /// Solves the even frames' calibration and checks it on the odd frames: the uncalibrated
    /// series first, then the calibrated one.
    pub fn finish(
        &self,
        data: &Dataset,
        engine: &EngineConfig,
        stop: &AtomicBool,
    ) -> anyhow::Result<(CalibrationOutcome, Vec<RelativeSeries>)> {
        let control = Control {
            cancel: Some(stop),
            progress: None,
        };
        let outcome = match self.calibrator.solve(&control) {
            Ok(o) => o,
            Err(CalibrateError::Interrupted) => {
                return Err(anyhow::Error::new(super::dataset::Interrupted))
            }
            Err(e) => return Err(usage(format!("--cross-validate: {e}"))),
        };
        let cals = [("cross-validated".to_string(), outcome.calibration.clone())];
        let series = evaluate_frames(data, engine, &cals, |i| i % 2 == 1, stop)?;
        Ok((outcome, series))
    }
}
