//! Checking a sequence against rotations known relative to its first frame (a turntable): each
//! frame is solved without time or place, its heading is then known up to the sun's azimuth,
//! which is the same for the whole sequence, so the error is the solved heading against the
//! reference rotation with the mean removed. A polarizer error common to the sensor leaves an
//! error periodic in the rotation angle; [`RelativeError::harmonics`] measures it.

use crate::calibration::Calibration;
use crate::engine::{Engine, EngineConfig, EngineError, FrameContext};
use crate::geometry::angles::{wrap_180, wrap_axial_deg as wrap_90};
use crate::geometry::coordinates::Tilt;
use crate::pixel::RawFrame;
use serde::Serialize;
use std::collections::BTreeMap;

/// Harmonic orders of the rotation angle reported.
pub const HARMONICS: [u32; 3] = [1, 2, 4];

/// One harmonic of the residual in the rotation angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Harmonic {
    /// Order k: the residual's part a·cos(k·r) + b·sin(k·r).
    pub order: u32,
    /// Amplitude √(a² + b²), degrees.
    pub amplitude_deg: f64,
}

/// The relative-rotation error of one series of solutions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelativeError {
    /// Frames given.
    pub frames: usize,
    /// Frames with a solution.
    pub solved: usize,
    /// RMS of the error with its mean removed, degrees.
    pub rmse_deg: f64,
    /// Largest |error| with the mean removed, degrees.
    pub max_deg: f64,
    /// The mean removed (the sun's azimuth in the reference frame is unknown, so it carries no
    /// information), degrees.
    pub mean_deg: f64,
    /// Harmonics of the residual in the rotation angle, each fitted with a constant on its own
    /// (least squares; with few frames over a small arc they are not independent).
    pub harmonics: Vec<Harmonic>,
    /// Frames whose half-turn choice disagrees with the rest (their error is taken modulo
    /// 180°, the AOP's own period).
    pub half_turns: usize,
    /// Per frame the error with the mean removed (None: no solution), degrees.
    pub errors: Vec<Option<f64>>,
}

/// The relative-rotation error of frames with reference rotations `rotations_deg` (relative to
/// any fixed frame) and solved sun bearings `bearings_deg` (δ = α☉ − H, clockwise from forward;
/// None: no solution). The heading of frame f is −δ_f up to the sun's unknown azimuth. None
/// when fewer than two frames are solved.
pub fn relative_error(
    rotations_deg: &[f64],
    bearings_deg: &[Option<f64>],
) -> Option<RelativeError> {
    let raw: Vec<Option<f64>> = rotations_deg
        .iter()
        .zip(bearings_deg)
        .map(|(r, b)| b.map(|b| wrap_180(-b - r)))
        .collect();
    let solved: Vec<(f64, f64)> = rotations_deg
        .iter()
        .zip(&raw)
        .filter_map(|(r, e)| e.map(|e| (*r, e)))
        .collect();
    if solved.len() < 2 {
        return None;
    }
    // The mean modulo 180° (doubled angles), so that a flipped half-turn choice does not drag it.
    let (s, c) = solved.iter().fold((0.0, 0.0), |(s, c), (_, e)| {
        let (a, b) = (2.0 * e.to_radians()).sin_cos();
        (s + a, c + b)
    });
    let mean = 0.5 * s.atan2(c).to_degrees();
    let mut half_turns = 0;
    let errors: Vec<Option<f64>> = raw
        .iter()
        .map(|e| {
            e.map(|e| {
                if wrap_180(e - mean).abs() > 90.0 {
                    half_turns += 1;
                }
                wrap_90(e - mean)
            })
        })
        .collect();
    // The majority's side decides which of mean and mean + 180° is reported.
    let flipped = 2 * half_turns > solved.len();
    if flipped {
        half_turns = solved.len() - half_turns;
    }
    let mean = if flipped {
        wrap_180(mean + 180.0)
    } else {
        mean
    };
    let pairs: Vec<(f64, f64)> = rotations_deg
        .iter()
        .zip(&errors)
        .filter_map(|(r, e)| e.map(|e| (*r, e)))
        .collect();
    let n = pairs.len() as f64;
    // The mean modulo 180° is not quite the arithmetic mean of the wrapped errors.
    let m = pairs.iter().map(|p| p.1).sum::<f64>() / n;
    let errors: Vec<Option<f64>> = errors.iter().map(|e| e.map(|e| e - m)).collect();
    let pairs: Vec<(f64, f64)> = pairs.iter().map(|(r, e)| (*r, e - m)).collect();
    let rmse = (pairs.iter().map(|p| p.1 * p.1).sum::<f64>() / n).sqrt();
    let max = pairs.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
    let harmonics = HARMONICS
        .iter()
        .map(|&k| Harmonic {
            order: k,
            amplitude_deg: harmonic_amplitude(&pairs, k),
        })
        .collect();
    Some(RelativeError {
        frames: rotations_deg.len(),
        solved: pairs.len(),
        rmse_deg: rmse,
        max_deg: max,
        mean_deg: wrap_180(mean + m),
        harmonics,
        half_turns,
        errors,
    })
}

/// Amplitude of the least-squares fit c + a·cos(k·r) + b·sin(k·r) to (r, e) (degrees); 0 when
/// the three are not determined (fewer than three frames, or a degenerate spread).
fn harmonic_amplitude(pairs: &[(f64, f64)], k: u32) -> f64 {
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for (r, e) in pairs {
        let (s, c) = (f64::from(k) * r.to_radians()).sin_cos();
        let row = nalgebra::Vector3::new(1.0, c, s);
        ata += row * row.transpose();
        atb += row * *e;
    }
    if pairs.len() < 3 {
        return 0.0;
    }
    match ata.try_inverse() {
        Some(inv) if inv.iter().all(|v| v.is_finite() && v.abs() < 1e9) => {
            let x = inv * atb;
            x[1].hypot(x[2])
        }
        _ => 0.0,
    }
}

/// Solves frames without time or place for the sun bearing, with no calibration and with each
/// calibration given, and gathers each series' relative-rotation error.
#[derive(Debug)]
pub struct RelativeEvaluator {
    engines: Vec<(Option<String>, Engine)>,
    rotations: Vec<f64>,
    bearings: Vec<Vec<Option<f64>>>,
    failures: Vec<BTreeMap<String, usize>>,
}

/// One series of a [`RelativeEvaluator`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelativeSeries {
    /// The calibration's label (None: uncalibrated).
    pub calibration: Option<String>,
    /// The error (None: fewer than two frames solved).
    pub error: Option<RelativeError>,
    /// Frames without a solution, by reason.
    pub failed: BTreeMap<String, usize>,
}

impl RelativeEvaluator {
    /// Engines of `engine` without calibration and with each of `calibrations`.
    pub fn new(
        engine: &EngineConfig,
        calibrations: &[(String, Calibration)],
    ) -> Result<Self, EngineError> {
        let mut engines = vec![(None, Engine::new(engine.clone(), None)?)];
        for (label, cal) in calibrations {
            engines.push((Some(label.clone()), Engine::new(engine.clone(), Some(cal))?));
        }
        let k = engines.len();
        Ok(Self {
            engines,
            rotations: Vec::new(),
            bearings: vec![Vec::new(); k],
            failures: vec![BTreeMap::new(); k],
        })
    }

    /// Solves one frame (cold, each on its own) with its reference rotation and tilt, and the
    /// sun's azimuth at the frame's time (SPA; 0 for a sequence without times, whose sun stands
    /// still): the frame's heading is that azimuth less the solved bearing, up to a constant.
    pub fn add_frame(
        &mut self,
        frame: &RawFrame<'_>,
        rotation_deg: f64,
        tilt: Tilt,
        sun_azimuth_deg: f64,
    ) {
        let ctx = FrameContext {
            time: None,
            position: None,
            tilt: Some(tilt),
            sun: None,
        };
        for (k, (_, engine)) in self.engines.iter_mut().enumerate() {
            engine.reset_tracking();
            let sol = engine.process(frame, &ctx);
            let bearing = match (&sol.error, sol.sun_bearing_deg) {
                // δ − α☉: the heading, negated, up to the constant the error removes.
                (None, Some(b)) => Some(b - sun_azimuth_deg),
                (Some(e), _) => {
                    let reason = crate::service::metrics::FailReason::of(e).label();
                    *self.failures[k].entry(reason.to_string()).or_insert(0) += 1;
                    None
                }
                (None, None) => {
                    *self.failures[k].entry("no_bearing".into()).or_insert(0) += 1;
                    None
                }
            };
            self.bearings[k].push(bearing);
        }
        self.rotations.push(rotation_deg);
    }

    /// Every series, the uncalibrated one first.
    pub fn finish(self) -> Vec<RelativeSeries> {
        self.engines
            .iter()
            .zip(self.bearings)
            .zip(self.failures)
            .map(|(((label, _), b), failed)| RelativeSeries {
                calibration: label.clone(),
                error: relative_error(&self.rotations, &b),
                failed,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_goes_and_a_periodic_residual_shows_in_its_harmonic() {
        // Sun at azimuth 100° in the reference frame: δ = 100° − r; a 0.3° second harmonic
        // and a half-turn flip on one frame.
        let rot: Vec<f64> = (0..19).map(|k| 10.0 * f64::from(k)).collect();
        let mut b: Vec<Option<f64>> = rot
            .iter()
            .map(|r| {
                let e = 0.3 * (2.0 * r.to_radians() + 0.4).sin();
                Some(wrap_180(100.0 - r - e))
            })
            .collect();
        b[5] = b[5].map(|v| wrap_180(v + 180.0));
        b[7] = None;
        let e = relative_error(&rot, &b).expect("solved");
        assert_eq!((e.frames, e.solved, e.half_turns), (19, 18, 1));
        assert!((e.mean_deg + 100.0).abs() < 0.05, "{}", e.mean_deg);
        let h2 = e.harmonics[1];
        assert_eq!(h2.order, 2);
        assert!((h2.amplitude_deg - 0.3).abs() < 0.02, "{h2:?}");
        assert!(e.rmse_deg > 0.15 && e.rmse_deg < 0.3, "{}", e.rmse_deg);
        assert!(e.max_deg <= 0.32, "{}", e.max_deg);
        assert!(e.harmonics[2].amplitude_deg < 0.1, "{:?}", e.harmonics);
        assert_eq!(e.errors[7], None);
        // A constant error is no error.
        let c: Vec<Option<f64>> = rot.iter().map(|r| Some(wrap_180(40.0 - r))).collect();
        let e = relative_error(&rot, &c).expect("solved");
        assert!(e.rmse_deg < 1e-9 && e.max_deg < 1e-9, "{e:?}");
        assert!(relative_error(&rot[..1], &c[..1]).is_none());
    }
}
