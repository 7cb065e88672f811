//! The heading engine: one raw frame in, one heading solution out.
//!
//! `Engine::process` runs measure → (level) → fit → half-turn choice → heading. It keeps the last
//! good fit to start the next frame's refinement (tracking) and falls back to a cold global
//! search when there is none or the tracked fit is lost. Its buffers are allocated at
//! construction; a tracked frame allocates nothing.

use crate::calibration::Calibration;
use crate::geometry::angles::{wrap_360, wrap_pi};
use crate::geometry::coordinates::{bearing_from_chi, Tilt, C64};
use crate::geometry::sun::{sun_position, Position, SunAngles};
use crate::measure::{
    self, GeometryError, Measurement, Rejections, SensorMask, SensorNoise, SkyMask, UnitFilter,
    UnitGeometry,
};
use crate::pixel::RawFrame;
use crate::sensor::SensorGeometry;
use crate::sky::{ModelField, SunPos};
use crate::solver::{self, Fit, Params, SolverConfig};
use chrono::{DateTime, Utc};
use serde::Serialize;
use std::f64::consts::PI;

mod sun_disc;

pub use sun_disc::{SunDiscConfig, SunDiscReason, SunDiscReport, SunDiscStatus};

/// Everything the engine needs to know about the sensor, the optics and the solve.
#[derive(Debug, Clone)]
pub struct EngineConfig {
    /// The frames' size, lens, mosaic, readout and mount.
    pub sensor: SensorGeometry,
    /// Full FOV cone angle, degrees.
    pub fov_deg: f64,
    /// Unit rejection thresholds.
    pub filter: UnitFilter,
    /// The sensor's noise, which weights every unit by what its AOP is worth.
    pub noise: SensorNoise,
    /// Huber threshold of the fit's loss on the normalised AOP residual (in standard
    /// deviations of the unit's noise): units further off (a cloud edge, a reflection, an
    /// antenna) count linearly, not quadratically.
    pub huber_threshold: f64,
    /// Integrity checks of every solution.
    pub integrity: IntegrityConfig,
    /// Fewest usable units for a solution.
    pub min_units: usize,
    /// Largest RMS AOP residual of a solution, degrees.
    pub max_residual_deg: f64,
    /// Smallest relative brightness contrast between the two halves of the sky for a safe
    /// half-turn choice.
    pub ambiguity_min_contrast: f64,
    /// The fit.
    pub solver: SolverConfig,
    /// The sky mask that keeps cloud and obstructions out of the fit.
    pub sky_mask: SkyMask,
    /// Smallest usable share of the FOV's units (after every mask and test) for a solution:
    /// below it the frame is published invalid with the reason `clouds` or `obstructed`.
    pub min_usable_sky_fraction: f64,
    /// The vehicle's own parts in view: pixels never used (None: none).
    pub static_mask: Option<std::sync::Arc<SensorMask>>,
    /// The sun disc as a measurement.
    pub sun_disc: SunDiscConfig,
    /// How the fit follows the sky from frame to frame.
    pub tracking: TrackingConfig,
}

/// How the engine follows the sky from one frame to the next, and searches when it has lost it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackingConfig {
    /// Frames without a fit (too little sky under leaves or cloud, a fit refused) over which
    /// the last good fit is still the next frame's start: a vehicle that passes under a tree
    /// picks the sky up again where it left it, without a cold search.
    pub max_gap_frames: usize,
    /// While the track is lost, a cold search runs at most once in this many frames after one
    /// that found nothing (1: on every frame); the frames between are published invalid with
    /// the reason `lost`. Keeps a long stretch of sky the model cannot explain from costing a
    /// cold search on every frame.
    pub cold_search_interval_frames: usize,
}

impl Default for TrackingConfig {
    /// About 5 s of gap and a cold search every half second while lost, at 22 frames/s.
    fn default() -> Self {
        Self {
            max_gap_frames: 110,
            cold_search_interval_frames: 11,
        }
    }
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            sensor: SensorGeometry::default(),
            fov_deg: 88.0,
            filter: UnitFilter::default(),
            noise: SensorNoise::default(),
            huber_threshold: 3.0,
            integrity: IntegrityConfig::default(),
            min_units: 200,
            max_residual_deg: 15.0,
            ambiguity_min_contrast: 0.02,
            solver: SolverConfig::default(),
            sky_mask: SkyMask::default(),
            min_usable_sky_fraction: 0.1,
            static_mask: None,
            sun_disc: SunDiscConfig::default(),
            tracking: TrackingConfig::default(),
        }
    }
}

/// The checks that keep a solution the data cannot support from being published as valid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegrityConfig {
    /// Largest disagreement between the fitted sun elevation and the computed one (SPA, in
    /// the levelled frame) beyond three of the fit's standard deviations, degrees. Catches
    /// a wrong time, position or tilt, or optics that do not match the frames.
    pub sun_elevation_tolerance_deg: f64,
    /// Smallest share of the FOV's units that must not be dark (below the dark floor): a
    /// lens or sensor size that does not match the frames leaves most of the FOV dark.
    pub min_lit_fraction: f64,
    /// Smallest similarity (eq. 28, over every unit of the FOV) of a valid solution: a sky
    /// that the model explains this badly (a flipped polarizer sense, mirrored frames, thick
    /// cloud) gives no heading.
    pub min_similarity: f64,
    /// Largest reduced χ² of the noise-weighted residual: structure the model leaves far
    /// above the sensor's noise (optics that do not match the frames, a sky unlike the model)
    /// gives no heading.
    pub max_residual_chi2: f64,
}

impl Default for IntegrityConfig {
    fn default() -> Self {
        Self {
            sun_elevation_tolerance_deg: 20.0,
            min_lit_fraction: 0.5,
            min_similarity: 0.5,
            max_residual_chi2: 5.0,
        }
    }
}

/// What is known about one frame besides its pixels.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameContext {
    /// Capture time (UTC).
    pub time: Option<DateTime<Utc>>,
    /// Where the camera is.
    pub position: Option<Position>,
    /// Roll and pitch, when an attitude source gives them.
    pub tilt: Option<Tilt>,
    /// The sun's position if known directly (overrides time and position).
    pub sun: Option<SunAngles>,
}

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

    fn failed(error: SolveFailure, used: usize, rejected: Rejections) -> Self {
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
fn usable_fraction(used: usize, rejected: &Rejections) -> f64 {
    let all = used + rejected.total();
    if all == 0 {
        0.0
    } else {
        used as f64 / all as f64
    }
}

/// Errors of building an engine.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The geometry could not be built.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}

/// Brightness regression of s0 on the coordinate along the solar meridian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SunSide {
    /// Relative contrast: brightness change across the FOV along the meridian toward the
    /// assumed sun, divided by the mean brightness. Positive: the assumed half is brighter.
    pub contrast: f64,
    /// t statistic of the slope.
    pub t: f64,
}

/// Every how many brightness samples the half-turn regression reads: at full resolution about
/// 30,000 samples, far more than the brightness gradient needs.
const SUN_SIDE_STRIDE: usize = 4;

/// Which half of the sky is brighter, along the direction χ.
pub fn sun_side(m: &Measurement, chi: f64) -> SunSide {
    let (s, c) = chi.sin_cos();
    let all = m.bright_s0.len();
    let stride = if all >= 4000 { SUN_SIDE_STRIDE } else { 1 };
    let n = all.div_ceil(stride);
    if n < 3 {
        return SunSide {
            contrast: 0.0,
            t: 0.0,
        };
    }
    let (mut su, mut suu, mut ss, mut sss, mut sus) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in (0..all).step_by(stride) {
        let u = m.bright_x[i] * c + m.bright_y[i] * s;
        let b = m.bright_s0[i];
        su += u;
        suu += u * u;
        ss += b;
        sss += b * b;
        sus += u * b;
    }
    let nf = n as f64;
    let sxx = suu - su * su / nf;
    let sxy = sus - su * ss / nf;
    let syy = sss - ss * ss / nf;
    let mean = ss / nf;
    if sxx <= 0.0 || mean <= 0.0 {
        return SunSide {
            contrast: 0.0,
            t: 0.0,
        };
    }
    let slope = sxy / sxx;
    let resid = ((syy - slope * sxy) / (nf - 2.0)).max(1e-300);
    let t = slope / (resid / sxx).sqrt();
    // Brightness change over ±1 standard deviation of the coordinate, relative to the mean.
    let contrast = 2.0 * slope * (sxx / nf).sqrt() / mean;
    SunSide { contrast, t }
}

/// Share of a frame's units (sampled on a grid of about 48 × 48) whose intensity is above
/// `dark_floor` (full scale).
fn frame_lit_fraction(frame: &RawFrame<'_>, dark_floor: f64) -> f64 {
    let (rows, cols) = (frame.unit_rows(), frame.unit_cols());
    if rows == 0 || cols == 0 {
        return 0.0;
    }
    let max = f64::from(frame.format().max_value());
    let (sr, sc) = ((rows / 48).max(1), (cols / 48).max(1));
    let (mut lit, mut all) = (0usize, 0usize);
    for r in (0..rows).step_by(sr as usize) {
        for c in (0..cols).step_by(sc as usize) {
            let q = frame.unit(r, c);
            let s0 = q.iter().map(|&v| f64::from(v)).sum::<f64>() * 0.5 / max;
            all += 1;
            if s0 >= dark_floor {
                lit += 1;
            }
        }
    }
    lit as f64 / all as f64
}

/// Largest RMS residual of a tracked start (before the DOP mask) from which the refinement
/// is tried, degrees: a sky with an unrelated AOP everywhere has 45°.
const TRACK_GIVE_UP_MAX_DEG: f64 = 40.0;

/// The heading engine.
#[derive(Debug, Clone)]
pub struct Engine {
    cfg: EngineConfig,
    geom: UnitGeometry,
    meas: Measurement,
    prior: Option<Params>,
    /// RMS residual of the previous fit over every unit its frame measured, before the DOP
    /// mask took thick cloud out, degrees.
    prior_rms_deg: f64,
    /// χ change per frame between the last two tracked fits: the next start is extrapolated
    /// by it.
    turn: f64,
    /// Frames since the prior's own frame (1: the previous frame).
    prior_age: usize,
    /// Frames since a cold search that found nothing, while the track is lost (None: no such
    /// search since the last fit).
    cold_failed_ago: Option<usize>,
    /// Buffers of the sun disc search.
    disc_scratch: crate::measure::sun_disc::DiscScratch,
}

impl Engine {
    /// Builds the unit table and buffers. `calibration` corrects the sensor; None is ideal.
    pub fn new(cfg: EngineConfig, calibration: Option<&Calibration>) -> Result<Self, EngineError> {
        let s = &cfg.sensor;
        let geom = UnitGeometry::build_masked(
            &s.lens,
            s.width,
            s.height,
            cfg.fov_deg,
            calibration,
            s.readout.as_ref(),
            cfg.static_mask.as_deref(),
        )?;
        // The measurement in two halves where there is a second core: most of a tracked frame's
        // time (see the README's speed section).
        let meas =
            Measurement::with_helper(geom.len(), crate::parallel::Helper::for_this_machine());
        Ok(Self {
            cfg,
            geom,
            meas,
            prior: None,
            prior_rms_deg: 90.0,
            turn: 0.0,
            prior_age: 0,
            cold_failed_ago: None,
            disc_scratch: Default::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EngineConfig {
        &self.cfg
    }

    /// Number of units in the FOV.
    pub fn units_in_fov(&self) -> usize {
        self.geom.len()
    }

    /// Forgets the previous frames: the next frame is solved cold.
    pub fn reset_tracking(&mut self) {
        self.prior = None;
        self.cold_failed_ago = None;
    }

    /// Whether the next frame will be refined from a prior.
    pub fn is_tracking(&self) -> bool {
        self.prior.is_some()
    }

    /// The measurement of the last processed frame.
    pub fn last_measurement(&self) -> &Measurement {
        &self.meas
    }

    /// The units the engine measures: their sensor positions, view directions and
    /// corrections.
    pub fn geometry(&self) -> &UnitGeometry {
        &self.geom
    }

    /// The parameters of the last fit that explained its frame (the start of the next
    /// frame's tracking); None after a frame without one, or once tracking was reset.
    pub fn last_fit(&self) -> Option<Params> {
        self.prior
    }

    /// Solves one frame.
    pub fn process(&mut self, frame: &RawFrame<'_>, ctx: &FrameContext) -> HeadingSolution {
        // The track ages by a frame; a fit older than the longest gap is no start any more.
        self.prior_age = self.prior_age.saturating_add(1);
        if self.prior_age > self.cfg.tracking.max_gap_frames.saturating_add(1) {
            self.prior = None;
        }
        if let Some(ago) = &mut self.cold_failed_ago {
            *ago = ago.saturating_add(1);
        }
        if frame.width() != self.cfg.sensor.width || frame.height() != self.cfg.sensor.height {
            self.prior = None;
            return HeadingSolution::failed(
                SolveFailure::FrameSize {
                    width: frame.width(),
                    height: frame.height(),
                    expected_width: self.cfg.sensor.width,
                    expected_height: self.cfg.sensor.height,
                },
                0,
                Rejections::default(),
            );
        }
        measure::measure(
            frame,
            &self.geom,
            &self.cfg.sensor.layout,
            &self.cfg.filter,
            &self.cfg.noise,
            &mut self.meas,
        );
        self.meas.fit.huber = self.cfg.huber_threshold;
        measure::apply_sky_mask(&mut self.meas, &self.geom, &self.cfg.sky_mask);
        self.meas.rejected.masked = self.geom.masked;
        // A FOV that is mostly dark while the frame elsewhere is lit: the lens or the sensor
        // size does not match the frames (a dark frame is night, or a lens cap).
        let lit = 1.0 - self.meas.rejected.dark as f64 / self.geom.len().max(1) as f64;
        let need = self.cfg.integrity.min_lit_fraction;
        if lit < need && frame_lit_fraction(frame, self.cfg.filter.dark_floor) > lit + 0.2 {
            self.prior = None;
            return HeadingSolution::failed(
                SolveFailure::Geometry {
                    lit_fraction: lit,
                    required: need,
                },
                self.meas.fit.len(),
                self.meas.rejected,
            );
        }
        if let Some(tilt) = ctx.tilt.filter(|t| !t.is_level()) {
            measure::level(&mut self.meas, self.cfg.sensor.mount_yaw_offset_deg, tilt);
        }
        self.solve_measured(frame, ctx)
    }

    fn solve_measured(&mut self, frame: &RawFrame<'_>, ctx: &FrameContext) -> HeadingSolution {
        let used = self.meas.fit.len();
        let rejected = self.meas.rejected;
        let in_fov = (self.geom.len() + self.geom.masked).max(1);
        let usable = usable_fraction(used, &rejected);
        // Too little sky is a gap in the track, not its end: the prior stays the next start.
        if let Some(failure) = self.too_little_sky(used, usable) {
            return HeadingSolution::failed(failure, used, rejected);
        }
        if used < self.cfg.min_units {
            let cause = if rejected.total() == 0 {
                "the FOV holds too few units".to_string()
            } else if rejected.dark >= rejected.saturated && rejected.dark >= rejected.low_dop {
                format!("{} units too dark", rejected.dark)
            } else if rejected.saturated >= rejected.low_dop {
                format!("{} units saturated", rejected.saturated)
            } else {
                format!(
                    "{} units unpolarized (cloud, haze or occlusion)",
                    rejected.low_dop
                )
            };
            return HeadingSolution::failed(
                SolveFailure::TooFewUnits {
                    used,
                    required: self.cfg.min_units,
                    cause,
                },
                used,
                rejected,
            );
        }

        let scfg = &self.cfg.solver;
        let limit = self.cfg.max_residual_deg;
        let mut mode = SolveMode::Tracking;
        // A turning vehicle keeps turning: start where the last turn rate leads.
        let turn = self.turn;
        // A start that explains the sky far worse than the last frame's fit means the track is
        // lost: search cold at once instead of iterating from there. Both are measured before
        // the DOP mask takes thick cloud out: on a clouded sky that residual is far above the
        // limit of a solution, and says nothing against the track.
        let give_up = (3.0 * self.prior_rms_deg)
            .max(self.prior_rms_deg + 3.0)
            .min(TRACK_GIVE_UP_MAX_DEG);
        let age = self.prior_age as f64;
        let mut tracked = self.prior.and_then(|p| {
            let start = Params {
                chi: p.chi + turn * age,
                ..p
            };
            let (fit, helper) = self.meas.fit_and_helper();
            solver::refine_tracking(fit, start, scfg, scfg.max_iterations, give_up, helper).ok()
        });
        if let Some(f) = &tracked {
            if f.residual_rms_deg() > give_up {
                tracked = None;
            }
        }
        let (mut best, mut alt): (Fit, Option<Fit>) = match tracked {
            Some(f) => (f, None),
            None => {
                let interval = self.cfg.tracking.cold_search_interval_frames;
                if let Some(ago) = self.cold_failed_ago.filter(|&a| a < interval) {
                    return HeadingSolution::failed(
                        SolveFailure::Lost {
                            frames_since_search: ago,
                            interval_frames: interval,
                        },
                        used,
                        rejected,
                    );
                }
                mode = SolveMode::Cold;
                let (fit, helper) = self.meas.fit_and_helper();
                let (a, b) = solver::solve_cold(fit, scfg, helper);
                (a, Some(b))
            }
        };
        let unmasked_rms = best.residual_rms_deg();
        // Thick cloud the fit now shows to be far less polarized than the sky it placed: out,
        // and the fit again without it.
        let field = ModelField::new(
            scfg.model,
            SunPos::new(best.params.chi, best.params.beta),
            best.params.atmos,
        );
        let shape = |x: f64, y: f64| field.modulus(C64::new(x, y));
        // Rayleigh's DOP has no neutral points, unlike the sky's: its shape cannot tell cloud.
        let model_dop = scfg.model != crate::sky::ModelKind::Rayleigh;
        if model_dop
            && measure::apply_polarization_mask(
                &mut self.meas,
                &self.geom,
                shape,
                &self.cfg.sky_mask,
            ) > 0
        {
            let used = self.meas.fit.len();
            let rejected = self.meas.rejected;
            let usable = usable_fraction(used, &rejected);
            if let Some(failure) = self.too_little_sky(used, usable) {
                return HeadingSolution::failed(failure, used, rejected);
            }
            let (fit, helper) = self.meas.fit_and_helper();
            best = solver::refine_full(fit, &best, scfg, helper);
            alt = alt.map(|b| solver::refine_full(fit, &b, scfg, helper));
        }
        let (used, rejected) = (self.meas.fit.len(), self.meas.rejected);
        let usable = usable_fraction(used, &rejected);

        // Half-turn choice from the intensity image.
        let mut side = sun_side(&self.meas, best.params.chi);
        let safe =
            |s: &SunSide| s.contrast.abs() >= self.cfg.ambiguity_min_contrast && s.t.abs() >= 5.0;
        if side.contrast < 0.0 && safe(&side) {
            if mode == SolveMode::Tracking {
                // The tracked solution sits on the dark half: search again.
                mode = SolveMode::Cold;
                let (fit, helper) = self.meas.fit_and_helper();
                let (a, b) = solver::solve_cold(fit, scfg, helper);
                best = a;
                alt = Some(b);
                side = sun_side(&self.meas, best.params.chi);
            }
            if side.contrast < 0.0 {
                if let Some(b) = alt.take() {
                    alt = Some(best);
                    let (fit, helper) = self.meas.fit_and_helper();
                    best = solver::refine_full(fit, &b, scfg, helper);
                    side = sun_side(&self.meas, best.params.chi);
                }
            }
        }
        let resolved = side.contrast > 0.0 && safe(&side);

        let rms = best.residual_rms_deg();
        if rms > limit {
            // A frame the model cannot explain does not refute the last good fit, which stays
            // the start; a cold search that found nothing waits out its interval.
            if mode == SolveMode::Cold {
                self.cold_failed_ago = Some(0);
            }
            // The search that was made, so that a log shows what a failed frame cost.
            return HeadingSolution {
                mode: Some(mode),
                iterations: best.iterations,
                ..HeadingSolution::failed(
                    SolveFailure::ResidualTooLarge {
                        residual_rms_deg: rms,
                        limit_deg: limit,
                    },
                    used,
                    rejected,
                )
            };
        }
        self.turn = match (mode, self.prior) {
            (SolveMode::Tracking, Some(p)) => {
                let t = wrap_pi(best.params.chi - p.chi) / age.max(1.0);
                if t.abs() < 10f64.to_radians() {
                    t
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
        self.prior = Some(best.params);
        self.prior_age = 0;
        self.cold_failed_ago = None;
        self.prior_rms_deg = unmasked_rms;

        let similarity = best.similar as f64 / in_fov as f64;
        let yaw = self.cfg.sensor.mount_yaw_offset_deg;
        let bearing = |chi: f64| wrap_360(bearing_from_chi(chi).to_degrees() - yaw);
        let sun_bearing = bearing(best.params.chi);
        // The partner basin's own fit when it lies near the half turn, else the half turn.
        let half_turn = wrap_pi(best.params.chi + PI);
        let alt_chi = alt
            .map(|f| f.params.chi)
            .filter(|c| wrap_pi(c - half_turn).abs() < 20f64.to_radians())
            .unwrap_or(half_turn);
        let sun_bearing_alt = bearing(alt_chi);

        let mut out = HeadingSolution {
            heading_deg: None,
            heading_alt_deg: None,
            ambiguity_resolved: resolved,
            ambiguity_margin: side.contrast,
            heading_std_deg: Some(best.var_chi.sqrt().to_degrees()),
            sun_bearing_deg: Some(sun_bearing),
            sun_bearing_alt_deg: Some(sun_bearing_alt),
            sun_elevation_deg: Some(best.params.beta.to_degrees()),
            sun_elevation_std_deg: Some(best.var_beta.sqrt().to_degrees()),
            sun_azimuth_deg: None,
            sun_elevation_expected_deg: None,
            a: Some(best.params.atmos.a),
            k1: Some(best.params.atmos.k1),
            k2: Some(best.params.atmos.k2),
            residual_rms_deg: Some(rms),
            residual_chi2: Some(best.chi2),
            similarity: Some(similarity),
            units_used: used,
            units_rejected: rejected.total(),
            usable_sky_fraction: usable,
            rejected,
            mode: Some(mode),
            iterations: best.iterations,
            error: None,
            sun_disc: SunDiscReport::not_looked_for(),
        };
        let sun = match (ctx.sun, ctx.time, ctx.position) {
            (Some(s), _, _) => Some(s),
            (None, Some(t), Some(p)) => match sun_position(&t, &p, Some(Default::default())) {
                Ok(s) => Some(s),
                Err(e) => {
                    out.error = Some(SolveFailure::SunPosition {
                        message: e.to_string(),
                    });
                    None
                }
            },
            _ => None,
        };
        if let Some(s) = sun {
            out.sun_azimuth_deg = Some(s.azimuth_deg);
            out.sun_elevation_expected_deg = Some(s.elevation_deg);
            out.heading_deg = Some(wrap_360(s.azimuth_deg - sun_bearing));
            out.heading_alt_deg = Some(wrap_360(s.azimuth_deg - sun_bearing_alt));
        }
        // The sun disc, where SPA's elevation (or the fit's) and the fit's bearing put it.
        let tilted = ctx.tilt.is_some_and(|t| !t.is_level());
        let pred = sun_disc::SunPrediction {
            chis: [best.params.chi, alt_chi],
            elevation: sun.map_or(best.params.beta, |s| s.elevation_deg.to_radians()),
            elevation_uncertainty_deg: match sun {
                Some(_) => {
                    if tilted {
                        2.0
                    } else {
                        0.0
                    }
                }
                None => (3.0 * best.var_beta.sqrt().to_degrees()).min(20.0) + 15.0,
            },
            tilt: ctx.tilt,
        };
        let (report, disc) = self.look_for_sun_disc(frame, &pred);
        out.sun_disc = report;
        if let Some(d) = disc {
            self.use_sun_disc(&mut out, &d, sun.as_ref(), &best.params, alt_chi, tilted);
        }
        if out.error.is_none() {
            out.error = self.integrity(&out, sun.as_ref());
        }
        out
    }

    /// The `clouds` or `obstructed` failure of a frame with too little usable sky (fewer
    /// than `min_units` units or less than `min_usable_sky_fraction` of the FOV), told apart
    /// by why the units were lost; None when enough is left, or when the frame is simply dark
    /// (night, a lens cap: nine tenths of the FOV below the dark floor).
    fn too_little_sky(&self, used: usize, usable: f64) -> Option<SolveFailure> {
        let r = &self.meas.rejected;
        let required = self.cfg.min_usable_sky_fraction;
        if used >= self.cfg.min_units && usable >= required {
            return None;
        }
        let all = used + r.total();
        if all == 0 || r.dark * 10 >= all * 9 {
            return None;
        }
        let dim_low_dop = self.meas.low_dop_dim.min(r.low_dop);
        let obstructed = r.dark + r.masked + r.obstructed + dim_low_dop;
        let clouds = r.cloud + r.saturated + (r.low_dop - dim_low_dop);
        Some(if obstructed > clouds {
            SolveFailure::Obstructed {
                usable_sky_fraction: usable,
                required,
            }
        } else {
            SolveFailure::Clouds {
                usable_sky_fraction: usable,
                required,
            }
        })
    }

    /// The integrity checks of a solution (None: it passes).
    fn integrity(&self, out: &HeadingSolution, sun: Option<&SunAngles>) -> Option<SolveFailure> {
        let ic = &self.cfg.integrity;
        if !out
            .heading_std_deg
            .is_some_and(|s| s < UNDETERMINED_STD_DEG)
        {
            return Some(SolveFailure::Undetermined);
        }
        // Over the units the masks and the DOP floor left as sky: cloud and obstructions taken
        // out do not count against the model (the usable sky fraction answers for them).
        let r = &out.rejected;
        let lost = r.cloud + r.obstructed + r.masked + r.low_dop + r.edge;
        let similarity = out.similarity.unwrap_or(0.0)
            * (out.units_used + out.units_rejected) as f64
            / (out.units_used + out.units_rejected)
                .saturating_sub(lost)
                .max(1) as f64;
        if similarity < ic.min_similarity {
            return Some(SolveFailure::Similarity {
                similarity,
                required: ic.min_similarity,
            });
        }
        if let Some(chi2) = out.residual_chi2.filter(|c| *c > ic.max_residual_chi2) {
            return Some(SolveFailure::ResidualStructure {
                chi2,
                limit: ic.max_residual_chi2,
            });
        }
        if let (Some(s), Some(fitted), Some(std)) =
            (sun, out.sun_elevation_deg, out.sun_elevation_std_deg)
        {
            // The fit's elevation is bounded: compare with the expected one clamped the same
            // way (a sun below the lower bound is fitted at the bound).
            let (lo, hi) = self.cfg.solver.bounds.beta;
            let expected = s.elevation_deg.clamp(lo.to_degrees(), hi.to_degrees());
            let tolerance = ic.sun_elevation_tolerance_deg + 3.0 * std.min(90.0);
            if (fitted - expected).abs() > tolerance {
                return Some(SolveFailure::SunElevation {
                    fitted_deg: fitted,
                    expected_deg: s.elevation_deg,
                    tolerance_deg: tolerance,
                });
            }
        }
        None
    }
}
