//! What the engine gives for a frame: a heading with its σ and the frame's figures, or the
//! reason it has none.

use super::SunDiscReport;
use crate::measure::Rejections;
use serde::Serialize;

/// A heading σ from which on (or an infinite one) the heading is [`SolveFailure::Undetermined`]:
/// it would not even tell the quadrant.
pub const UNDETERMINED_STD_DEG: f64 = 45.0;

/// Why a frame has no heading.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum SolveFailure {
    /// The frame does not match the configured sensor.
    FrameSize {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Configured width.
        expected_width: u32,
        /// Configured height.
        expected_height: u32,
    },
    /// Too few units passed the tests.
    TooFewUnits {
        /// Usable units.
        used: usize,
        /// Required.
        required: usize,
        /// The dominant cause.
        cause: String,
    },
    /// The best fit does not explain the sky.
    ResidualTooLarge {
        /// RMS residual, degrees.
        residual_rms_deg: f64,
        /// Allowed.
        limit_deg: f64,
    },
    /// The fitted sun elevation disagrees with the computed one.
    SunElevation {
        /// Fitted, degrees.
        fitted_deg: f64,
        /// Computed (SPA, in the levelled frame), degrees.
        expected_deg: f64,
        /// Largest allowed disagreement, degrees.
        tolerance_deg: f64,
    },
    /// Most of the FOV is dark: the lens or sensor configuration does not match the frames.
    Geometry {
        /// Share of the FOV's units above the dark floor.
        lit_fraction: f64,
        /// Required.
        required: f64,
    },
    /// The model explains too little of the FOV.
    Similarity {
        /// Share of the FOV's units within 10° of the model.
        similarity: f64,
        /// Required.
        required: f64,
    },
    /// The residual holds far more structure than the sensor's noise explains.
    ResidualStructure {
        /// Reduced χ² of the noise-weighted residual.
        chi2: f64,
        /// Allowed.
        limit: f64,
    },
    /// The sun position could not be computed.
    SunPosition {
        /// Why.
        message: String,
    },
    /// The frame's bytes do not form a mosaic of its stated size and format.
    Decode {
        /// Why.
        message: String,
    },
    /// Tilt compensation is configured but no attitude covers the frame's capture time: the
    /// frame was solved as level and its heading is not trusted.
    Attitude {
        /// Why there is none.
        message: String,
    },
    /// The live position cannot be true (out of range, or a jump no vehicle makes): no
    /// heading is built on it.
    Position {
        /// Why it was refused.
        detail: String,
    },
    /// Too little usable sky is left, mostly because cloud covers it (bright, weakly or
    /// incoherently polarized units).
    Clouds {
        /// Usable share of the FOV's units.
        usable_sky_fraction: f64,
        /// Required.
        required: f64,
    },
    /// Too little usable sky is left, mostly because something stands in front of it (units
    /// far dimmer than the open sky, or the static mask).
    Obstructed {
        /// Usable share of the FOV's units.
        usable_sky_fraction: f64,
        /// Required.
        required: f64,
    },
    /// The sun disc disagrees with the solution: its bearing with both half-turn candidates
    /// beyond 3 combined σ, or its elevation with the computed one.
    SunDisc {
        /// The disagreement in words, with the figures.
        detail: String,
    },
    /// The track is lost (no fit from the last good one) and the last cold search, a few
    /// frames ago, found none: the frame waits for the next
    /// ([`TrackingConfig::cold_search_interval_frames`]).
    Lost {
        /// Frames since the cold search that found nothing.
        frames_since_search: usize,
        /// Frames between cold searches while lost.
        interval_frames: usize,
    },
    /// The heading rests on one patch of sky: without one cluster of units (a sensor tile)
    /// the fit could not place the sun at all, so its uncertainty is unknown, or beyond
    /// [`UNDETERMINED_STD_DEG`] (an integrity failure).
    Undetermined,
}

impl std::fmt::Display for SolveFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SolveFailure::FrameSize {
                width,
                height,
                expected_width,
                expected_height,
            } => write!(
                f,
                "frame is {width}×{height} pixels, inconsistent with the configured sensor and lens ({expected_width}×{expected_height})"
            ),
            SolveFailure::TooFewUnits {
                used,
                required,
                cause,
            } => write!(f, "no usable sky: {used} usable units, {required} needed ({cause})"),
            SolveFailure::ResidualTooLarge {
                residual_rms_deg,
                limit_deg,
            } => write!(
                f,
                "no usable sky: the best fit leaves {residual_rms_deg:.1}° RMS AOP residual (limit {limit_deg}°)"
            ),
            SolveFailure::SunElevation {
                fitted_deg,
                expected_deg,
                tolerance_deg,
            } => write!(
                f,
                "integrity: the fitted sun elevation {fitted_deg:.1}° disagrees with the computed {expected_deg:.1}° by more than {tolerance_deg:.1}° (wrong time, position or tilt, or optics that do not match the frames)"
            ),
            SolveFailure::Geometry {
                lit_fraction,
                required,
            } => write!(
                f,
                "integrity: only {:.0} % of the FOV is lit ({:.0} % needed): the lens or sensor size does not match the frames",
                100.0 * lit_fraction,
                100.0 * required
            ),
            SolveFailure::Similarity {
                similarity,
                required,
            } => write!(
                f,
                "integrity: the sky model explains only {:.0} % of the FOV within 10° ({:.0} % needed): polarizer sense, mirroring or a heavily clouded sky",
                100.0 * similarity,
                100.0 * required
            ),
            SolveFailure::ResidualStructure { chi2, limit } => write!(
                f,
                "integrity: the fit leaves {chi2:.1}× the residual the sensor's noise explains (limit {limit}): optics that do not match the frames, or a sky unlike the model"
            ),
            SolveFailure::SunPosition { message } => write!(f, "sun position: {message}"),
            SolveFailure::Decode { message } => write!(f, "undecodable frame: {message}"),
            SolveFailure::Attitude { message } => write!(f, "attitude: {message}"),
            SolveFailure::Position { detail } => write!(f, "live position refused: {detail}"),
            SolveFailure::Clouds {
                usable_sky_fraction,
                required,
            } => write!(
                f,
                "clouds: only {:.1} % of the FOV shows usable sky ({:.1} % needed); cloud covers most of the rest",
                100.0 * usable_sky_fraction,
                100.0 * required
            ),
            SolveFailure::Obstructed {
                usable_sky_fraction,
                required,
            } => write!(
                f,
                "obstructed: only {:.1} % of the FOV shows usable sky ({:.1} % needed); obstructions hide most of the rest",
                100.0 * usable_sky_fraction,
                100.0 * required
            ),
            SolveFailure::SunDisc { detail } => write!(f, "integrity: {detail}"),
            SolveFailure::Lost {
                frames_since_search,
                interval_frames,
            } => write!(
                f,
                "lost: no track to follow, and the cold search {frames_since_search} frame(s) ago found no fit; the next in {} frame(s) (tracking.cold_search_interval_frames = {interval_frames})",
                interval_frames.saturating_sub(*frames_since_search)
            ),
            SolveFailure::Undetermined => write!(
                f,
                "integrity: the heading rests on one patch of sky (without one of its tiles of units the sun is not determined), so its uncertainty is unknown"
            ),
        }
    }
}

/// How a solution was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveMode {
    /// Global search without a prior.
    Cold,
    /// Refinement from the previous frame.
    Tracking,
}

/// The engine's answer for one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeadingSolution {
    /// True heading of the vehicle's forward axis, degrees in [0, 360); None without a sun
    /// position or without a solution.
    pub heading_deg: Option<f64>,
    /// The half-turn alternative.
    pub heading_alt_deg: Option<f64>,
    /// Whether the half-turn choice was made from the intensity image with a safe margin.
    pub ambiguity_resolved: bool,
    /// Relative brightness contrast between the chosen sun half of the sky and the other.
    pub ambiguity_margin: f64,
    /// 1-σ heading uncertainty from the fit, degrees.
    pub heading_std_deg: Option<f64>,
    /// Where the sun stands, clockwise from forward (δ = α☉ − H), degrees in [0, 360).
    pub sun_bearing_deg: Option<f64>,
    /// The half-turn alternative of the bearing.
    pub sun_bearing_alt_deg: Option<f64>,
    /// Fitted sun elevation, degrees.
    pub sun_elevation_deg: Option<f64>,
    /// 1-σ of the fitted sun elevation, degrees.
    pub sun_elevation_std_deg: Option<f64>,
    /// Sun azimuth used for the heading (SPA or given), degrees.
    pub sun_azimuth_deg: Option<f64>,
    /// Sun elevation from SPA (or given), degrees.
    pub sun_elevation_expected_deg: Option<f64>,
    /// Fitted turbidity A.
    #[serde(rename = "A")]
    pub a: Option<f64>,
    /// Fitted k1.
    pub k1: Option<f64>,
    /// Fitted k2.
    pub k2: Option<f64>,
    /// RMS AOP residual (as the angle whose sine is the RMS of sin Δ), degrees.
    pub residual_rms_deg: Option<f64>,
    /// Reduced χ² of the noise-weighted AOP residual: about 1 where the sky model explains
    /// the sky to the sensor's noise, larger by the structure it leaves.
    pub residual_chi2: Option<f64>,
    /// Fraction of the FOV's units within 10° of the model (eq. 28; a unit that could not be
    /// used counts as not similar).
    pub similarity: Option<f64>,
    /// Units that entered the fit.
    pub units_used: usize,
    /// Units in the FOV that did not.
    pub units_rejected: usize,
    /// Why they did not.
    pub rejected: Rejections,
    /// Share of the FOV's units (the static mask's included) that entered the fit: the sky
    /// that clouds, obstructions and the vehicle left usable.
    pub usable_sky_fraction: f64,
    /// Cold search or tracking: how the solution, or the fit a refused frame was refused for,
    /// was found (None: no fit was tried).
    pub mode: Option<SolveMode>,
    /// LM iterations of the final refinement.
    pub iterations: usize,
    /// Why there is no heading, if there is none.
    pub error: Option<SolveFailure>,
    /// The sun disc: used, not visible or rejected, and what it measured.
    pub sun_disc: SunDiscReport,
}

impl HeadingSolution {
    /// A heading and no error: what the publishers send as valid (status `valid`, THS mode
    /// not `V`, an HDT sentence), what `/health` counts as a valid heading and the metrics as
    /// solved. A solution can have a heading and an error (an integrity check or a refused
    /// input failed after the heading was computed), or neither (no time or place for the
    /// sun); both are invalid.
    pub fn is_valid(&self) -> bool {
        self.heading_deg.is_some() && self.error.is_none()
    }

    /// A solution that failed before any unit was measured.
    pub fn failed_with(error: SolveFailure) -> Self {
        Self::failed(error, 0, Rejections::default())
    }

    pub(super) fn failed(error: SolveFailure, used: usize, rejected: Rejections) -> Self {
        Self {
            heading_deg: None,
            heading_alt_deg: None,
            ambiguity_resolved: false,
            ambiguity_margin: 0.0,
            heading_std_deg: None,
            sun_bearing_deg: None,
            sun_bearing_alt_deg: None,
            sun_elevation_deg: None,
            sun_elevation_std_deg: None,
            sun_azimuth_deg: None,
            sun_elevation_expected_deg: None,
            a: None,
            k1: None,
            k2: None,
            residual_rms_deg: None,
            residual_chi2: None,
            similarity: None,
            units_used: used,
            units_rejected: rejected.total(),
            usable_sky_fraction: usable_fraction(used, &rejected),
            rejected,
            mode: None,
            iterations: 0,
            error: Some(error),
            sun_disc: SunDiscReport::not_looked_for(),
        }
    }
}

/// Share of the units of the FOV that were used, from the used and the rejected ones.
pub(super) fn usable_fraction(used: usize, rejected: &Rejections) -> f64 {
    let all = used + rejected.total();
    if all == 0 {
        0.0
    } else {
        used as f64 / all as f64
    }
}
