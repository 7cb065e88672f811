//! What the engine is built from: the sensor, optics, filter and solver settings, tracking and
//! integrity limits, and what is known about a frame besides its pixels.

use super::SunDiscConfig;
use crate::geometry::coordinates::Tilt;
use crate::geometry::sun::{Position, SunAngles};
use crate::measure::{SensorMask, SensorNoise, SkyMask, UnitFilter};
use crate::sensor::SensorGeometry;
use crate::solver::SolverConfig;
use chrono::{DateTime, Utc};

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
