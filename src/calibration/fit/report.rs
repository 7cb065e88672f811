//! What a calibration reports: per frame, per parameter, the sun of a relative sequence, and
//! the outcome; and the solve's cancellation and progress.

use super::unit_fit::{AopCombinations, UnitFit};
use super::Scope;
use crate::calibration::Calibration;
use crate::sky::ModelKind;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// What was learnt from one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameReport {
    /// Index of the frame in the sequence.
    pub index: usize,
    /// Reference heading, degrees.
    pub heading_deg: f64,
    /// Sun azimuth, degrees.
    pub sun_azimuth_deg: f64,
    /// Sun elevation, degrees.
    pub sun_elevation_deg: f64,
    /// Usable units.
    pub valid_units: usize,
    /// Fitted A.
    #[serde(rename = "A")]
    pub a: f64,
    /// Fitted k1.
    pub k1: f64,
    /// Fitted k2.
    pub k2: f64,
    /// RMS AOP residual of the uncorrected units against the model, degrees.
    pub residual_rms_deg: f64,
    /// Similarity coefficient of the uncorrected units (eq. 28).
    pub similarity: f64,
}

/// Cancellation and progress of [`Calibrator::solve`].
#[derive(Debug, Default, Clone, Copy)]
pub struct Control<'a> {
    /// Set to stop; the solve returns [`CalibrateError::Interrupted`].
    pub cancel: Option<&'a AtomicBool>,
    /// Incremented once per solved unit.
    pub progress: Option<&'a AtomicUsize>,
}

impl Control<'_> {
    pub(super) fn cancelled(&self) -> bool {
        self.cancel.is_some_and(|c| c.load(Ordering::Relaxed))
    }
}

/// Statistics of one parameter over the calibrated units.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamStats {
    /// The parameter, e.g. `lambda_45` or `alpha_135` (degrees).
    pub name: String,
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

/// The report of a calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibrationReport {
    /// Model of the theoretical AOP.
    pub model: ModelKind,
    /// What one fit covered.
    pub scope: Scope,
    /// Passes made.
    pub passes: usize,
    /// Spread of the reference headings (rotations), degrees.
    pub rotation_spread_deg: f64,
    /// For rotations relative to the first frame: the fitted sun.
    pub relative_sun: Option<RelativeSunReport>,
    /// For rotations relative to the first frame: the joint fit of the sensor-wide errors and
    /// the sky.
    pub joint: Option<JointReport>,
    /// FOV, degrees.
    pub fov_deg: f64,
    /// Frames used.
    pub frames: usize,
    /// Distinct sky states among them.
    pub sky_states: usize,
    /// Units in the FOV.
    pub units_in_fov: usize,
    /// Units calibrated.
    pub units_calibrated: usize,
    /// Units left nominal for lack of usable observations.
    pub units_skipped: usize,
    /// Median over units of the weighted RMS AOP residual before calibration, degrees.
    pub aop_rms_before_deg: f64,
    /// Median over units of it after calibration, degrees.
    pub aop_rms_after_deg: f64,
    /// Mean fit iterations (Levenberg–Marquardt and Newton, over every start) per unit.
    pub mean_iterations: f64,
    /// Mean number of parameters per unit on a bound.
    pub mean_params_at_bound: f64,
    /// Statistics of each of the 20 parameters (order of eq. 29; angles in degrees).
    pub parameters: Vec<ParamStats>,
    /// Per frame.
    pub frames_detail: Vec<FrameReport>,
}

/// The sun fitted to a relative sequence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RelativeSunReport {
    /// The sun's azimuth in the reference (first) frame's heading frame, degrees clockwise
    /// from forward (without a time), or the offset added to every SPA azimuth (with one).
    pub bearing_offset_deg: f64,
    /// The fitted elevation, degrees (None: SPA's per frame).
    pub elevation_deg: Option<f64>,
    /// With SPA's elevation per frame: the offset fitted to all of them, degrees.
    pub elevation_offset_deg: f64,
}

/// The joint fit of a relative sequence (see [`super::joint`]): its convergence and what the
/// data determine.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointReport {
    /// Accepted Levenberg–Marquardt steps.
    pub iterations: usize,
    /// RMS residual at the start (the sky fitted to the uncorrected AOP, the sensor nominal),
    /// as the AOP error of the same weight, degrees (the fit's residuals are in Stokes space:
    /// see [`super::joint`]).
    pub rms_start_deg: f64,
    /// At the solution, degrees.
    pub rms_deg: f64,
    /// The raw channels' noise as the residuals show it: the variance of a channel (full
    /// scale) per unit of its value (shot noise) and its floor (read noise, quantisation). The
    /// fit's residuals are normalised by the noise this gives them.
    pub noise: [f64; 2],
    /// Standard errors from the information matrix at the solution (the residual's scatter
    /// taken as the noise), in the order of [`JointReport::NAMES`]; NaN for what the model
    /// does not fit.
    pub standard_errors: Vec<f64>,
    /// The covariance of the same quantities (rows and columns NaN for what is not fitted):
    /// with the sensitivity of a heading to each, the calibration's share of its error.
    pub covariance: Vec<Vec<f64>>,
    /// The eigenvalues, ascending, of the information matrix over the free parameters of
    /// [`JointReport::PARAMETERS`] scaled to unit diagonal (priors included): 1 for a
    /// parameter independent of the rest, near 0 for a combination the data cannot tell from
    /// the others.
    pub scaled_eigenvalues: Vec<f64>,
    /// The eigenvectors of the two smallest, over [`JointReport::PARAMETERS`] (0 where fixed).
    pub weakest: Vec<Vec<f64>>,
}

impl JointReport {
    /// The parameters of [`JointReport::standard_errors`]: the pooled sensor's seven
    /// AOP-visible combinations (as [`super::unit_fit::AopCombinations`]: degrees, gain
    /// ratios as logarithms, balance, offsets full scale) and the sky's bearing offset and
    /// elevation (with times: its offset from the ephemeris; degrees), A, k1, k2.
    pub const NAMES: [&'static str; 12] = {
        const SKY: [&str; 5] = ["bearing_offset_deg", "elevation_deg", "A", "k1", "k2"];
        let mut out = [""; 12];
        let mut i = 0;
        while i < 7 {
            out[i] = AopCombinations::NAMES[i];
            i += 1;
        }
        while i < 12 {
            out[i] = SKY[i - 7];
            i += 1;
        }
        out
    };

    /// The fitted parameters (those of [`JointReport::weakest`]): the reduced family's channel
    /// gains, offset differences and pair angles (see [`super::unit_fit`]), then the sky's.
    pub const PARAMETERS: [&'static str; 13] = [
        "gain_0",
        "gain_45",
        "gain_90",
        "gain_135",
        "offset_0_90",
        "offset_45_135",
        "angle_0_90",
        "angle_45_135",
        "bearing_offset",
        "elevation",
        "A",
        "k1",
        "k2",
    ];
}

/// The result of a calibration.
#[derive(Debug, Clone)]
pub struct CalibrationOutcome {
    /// The per-unit calibration (calibrated units only; the rest is nominal).
    pub calibration: Calibration,
    /// Per unit in the FOV (table order): the fit, or None when skipped.
    pub fits: Vec<Option<UnitFit>>,
    /// Unit (row, col) in table order.
    pub units: Vec<(u32, u32)>,
    /// The report.
    pub report: CalibrationReport,
}
