//! Field calibration (the paper's Sec. III-C): the per-unit sensor errors from a sequence of raw
//! frames with a reference attitude for each.
//!
//! 1. Per frame, the sun's theoretical position in the levelled sensor frame from the time, the
//!    place and the reference attitude (eq. 26), given here as a [`FrameReference`].
//! 2. The frame's atmospheric parameters [A, k1, k2] fitted to its measured AOP with the sun
//!    held there ([`atmosphere::fit_atmosphere`]), then the theoretical AOP of every unit.
//! 3. Per unit, the 20 error parameters minimizing eq. (25) inside the bounds of Sec. IV-C,
//!    starting from eq. (29) ([`unit_fit::fit_unit`]); which of them the AOP determines is
//!    discussed there.
//!
//! [`Calibrator`] streams the frames in ([`Calibrator::add_frame`]), keeping per unit and frame
//! only the four raw channels and the theoretical AOP (12 bytes, laid out per unit
//! contiguously), then solves all units in parallel ([`Calibrator::solve`]), interruptibly, with
//! the same result for any number of threads. No I/O happens here.

pub mod atmosphere;
mod frame;
mod joint;
pub mod relative;
mod report;
pub mod scope;
pub mod unit_fit;

pub use frame::{analyse_frame, FrameAnalysis};
use frame::{atmosphere_data, measure_units, FrameModel};
pub use relative::RelativeSun;
pub use report::{
    CalibrationOutcome, CalibrationReport, Control, FrameReport, JointReport, ParamStats,
    RelativeSunReport,
};
pub use scope::Scope;

use crate::calibration::{Calibration, UnitErrors};
use crate::geometry::angles::wrap_360;
use crate::geometry::coordinates::{sun_direction, Tilt, C64};
use crate::geometry::sun::SunAngles;
use crate::measure::{GeometryError, Measurement, UnitGeometry};
use crate::pixel::RawFrame;
use crate::sensor::SensorGeometry;
use crate::sky::{AtmosParams, ModelKind, SunPos};
use crate::solver::{Bounds, FitData};
use atmosphere::{fit_atmosphere, fit_atmosphere_joint, AtmosFit};
use joint::JointProblem;
use rayon::prelude::*;
use relative::{fit_sun_and_atmosphere, sun_sky_at, SunSkyFit};
use scope::{aop_rms_deg, fit_pooled, fit_smooth, rotation_spread_deg, PooledUnit};
use serde::Serialize;
use std::collections::BTreeSet;
use std::sync::atomic::Ordering;
use unit_fit::{fit_unit, Reduced, UnitCost, UnitFit, UnitFitConfig, UnitObservation, NPARAM, V8};

/// Fewest frames, and fewest distinct sky states (sun bearing, elevation, tilt), for the 20
/// parameters of a unit: the paper asks for more than 20 AOP images of different positions.
pub const MIN_SKY_STATES: usize = 20;

/// Settings of a field calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateConfig {
    /// The frames' size, lens, mosaic and mount (the frames are the full sensor: see
    /// [`Calibrator::new`]).
    pub sensor: SensorGeometry,
    /// Full FOV cone angle of the calibrated units, degrees.
    pub fov_deg: f64,
    /// Model of the theoretical AOP.
    pub model: ModelKind,
    /// Bounds of the per-frame atmosphere fit.
    pub atmos_bounds: Bounds,
    /// Start of the per-frame atmosphere fit.
    pub start_atmos: AtmosParams,
    /// Prior weight pulling k1, k2 toward 1, per unit (0: none; with the sun held at its
    /// reference the data determine them).
    pub k_prior_weight: f64,
    /// Smallest DOP of a usable observation (before correction).
    pub dop_floor: f64,
    /// Smallest intensity s0 of a usable observation, full scale.
    pub dark_floor: f64,
    /// Fewest usable observations of a unit; units with fewer keep nominal values.
    pub min_observations: usize,
    /// Fewest distinct sky states of the whole sequence.
    pub min_sky_states: usize,
    /// Units used by the per-frame atmosphere fit (an even subsample).
    pub atmosphere_units: usize,
    /// Smallest DOP of a unit entering the per-frame atmosphere fit. The uncorrected AOP error
    /// of a unit grows as 1/DOP, and near the neutral points it would bias A, k1, k2.
    pub atmosphere_dop_floor: f64,
    /// The per-unit fit.
    pub unit: UnitFitConfig,
    /// One atmosphere for the whole sequence, or one per frame (the paper's Step 2).
    pub atmosphere: AtmosphereFit,
    /// Passes: after the first, each frame's atmosphere is fitted again to the AOP corrected
    /// with the calibration so far, and the units are fitted again to the new theoretical AOP
    /// (the sensor errors bias the first atmosphere fit slightly, and every unit would inherit
    /// the bias). A relative sequence makes two instead: the sky fitted to the uncorrected AOP,
    /// then the sky and the sensor-wide errors fitted jointly (see [`joint`]), and the scope's
    /// fit at that sky.
    pub passes: usize,
    /// What one fit covers: each unit, the whole sensor, or smooth maps over it.
    pub scope: Scope,
    /// Rotations relative to the first frame instead of absolute headings: the sun's bearing
    /// (and without a time its elevation) fitted once for the sequence (see [`relative`]).
    pub relative: Option<RelativeSun>,
}

impl Default for CalibrateConfig {
    fn default() -> Self {
        let e = crate::engine::EngineConfig::default();
        Self::from_engine(&e, ModelKind::ImprovedBerry)
    }
}

impl CalibrateConfig {
    /// The calibration settings matching an engine configuration, with `model` for the
    /// theoretical AOP.
    pub fn from_engine(e: &crate::engine::EngineConfig, model: ModelKind) -> Self {
        Self {
            sensor: e.sensor,
            fov_deg: e.fov_deg,
            model,
            atmos_bounds: e.solver.bounds,
            start_atmos: e.solver.start_atmos,
            // With the sun held at its reference, k1 and k2 are well determined: no pull to 1.
            k_prior_weight: 0.0,
            dop_floor: 0.05,
            dark_floor: e.filter.dark_floor,
            min_observations: MIN_SKY_STATES,
            min_sky_states: MIN_SKY_STATES,
            atmosphere_units: 8000,
            atmosphere_dop_floor: 0.15,
            unit: UnitFitConfig::default(),
            passes: 2,
            atmosphere: AtmosphereFit::Sequence,
            scope: Scope::Unit,
            relative: None,
        }
    }
}

/// How the atmosphere of the theoretical AOP is fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AtmosphereFit {
    /// [A, k1, k2] per frame, as the paper's Step 2 does. The uncorrected sensor errors stay
    /// with the camera while the sky turns, so on their own they move a single frame's k1, k2
    /// along the ridge the FOV cannot resolve (by ±0.5 in the tests), and every unit inherits
    /// the error.
    PerFrame,
    /// One [A, k1, k2] for all frames, fitted jointly (each frame with its own sun): the sky of
    /// a ten-minute calibration run is one sky, and across the headings the sensor errors
    /// average out. The default.
    Sequence,
}

/// The reference of one frame: where the sun stands and how the vehicle is oriented.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameReference {
    /// The sun (SPA azimuth and apparent elevation) at the frame's time and place.
    pub sun: SunAngles,
    /// Reference heading of the vehicle's forward axis, degrees.
    pub heading_deg: f64,
    /// Reference roll and pitch.
    pub tilt: Tilt,
}

impl FrameReference {
    /// The sun in the levelled camera frame (eq. 26 with the mounting yaw offset).
    pub fn sun_levelled(&self, mount_yaw_offset_deg: f64) -> SunPos {
        let up_heading = self.heading_deg - mount_yaw_offset_deg;
        let s = sun_direction(
            (self.sun.azimuth_deg - up_heading).to_radians(),
            self.sun.elevation_deg.to_radians(),
        );
        SunPos::from_direction(&s)
    }
}

/// Errors of a field calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The unit geometry could not be built.
    #[error("the configured sensor, lens and field of view: {0}")]
    Geometry(#[from] GeometryError),
    /// The FOV holds no unit.
    #[error("the {fov_deg}° field of view holds no polarization unit")]
    NoUnits {
        /// The FOV.
        fov_deg: f64,
    },
    /// A frame does not match the configured sensor.
    #[error("frame {index} is {width}×{height} raw pixels, but the configured sensor and lens are {expected_width}×{expected_height}")]
    FrameSize {
        /// Index of the frame.
        index: usize,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// Configured width.
        expected_width: u32,
        /// Configured height.
        expected_height: u32,
    },
    /// More frames than announced.
    #[error("more than the announced {capacity} frames")]
    TooManyFrames {
        /// The announced number.
        capacity: usize,
    },
    /// Too few frames or sky states for the 20 parameters.
    #[error("too few frames or headings for the 20 error parameters of a unit: {frames} frames with {states} distinct sky states (sun bearing, elevation, tilt to 1°); at least {required} of each are needed, e.g. the paper's 36 headings 10° apart")]
    TooFewStates {
        /// Frames.
        frames: usize,
        /// Distinct states.
        states: usize,
        /// Required.
        required: usize,
    },
    /// Too few frames, or too little rotation, for a sensor-wide or smooth calibration.
    #[error("too few frames or too little rotation for the {scope} calibration: {frames} frames ({states} distinct sky states) over {spread_deg:.1}° of rotation; it needs at least {need_frames} frames over at least {need_spread_deg}°")]
    TooLittleData {
        /// The scope's name.
        scope: &'static str,
        /// Frames.
        frames: usize,
        /// Distinct states.
        states: usize,
        /// Spread of the headings, degrees.
        spread_deg: f64,
        /// Frames needed.
        need_frames: usize,
        /// Spread needed, degrees.
        need_spread_deg: f64,
    },
    /// A reference value is not finite or the sun is below the horizon.
    #[error("reference of frame {index}: {reason}")]
    BadReference {
        /// Index of the frame.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// The frames are not the full, unmirrored sensor.
    #[error(
        "the calibration reads frames of the full, unmirrored sensor; frames of a region of \
         interest or a mirrored readout are laid out so first"
    )]
    Readout,
    /// The run was interrupted.
    #[error("interrupted")]
    Interrupted,
}

/// Checks a sequence of references before any frame is processed: finite values, a sun above
/// the horizon, and enough frames and distinct sky states for the 20 parameters. Returns the
/// number of distinct states.
pub fn check_references(
    refs: &[FrameReference],
    mount_yaw_offset_deg: f64,
    min_states: usize,
) -> Result<usize, CalibrateError> {
    let mut states = BTreeSet::new();
    for (index, r) in refs.iter().enumerate() {
        let vals = [
            r.sun.azimuth_deg,
            r.sun.elevation_deg,
            r.heading_deg,
            r.tilt.roll_deg,
            r.tilt.pitch_deg,
        ];
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(CalibrateError::BadReference {
                index,
                reason: "a value is not finite".into(),
            });
        }
        if r.sun.elevation_deg <= 0.0 {
            return Err(CalibrateError::BadReference {
                index,
                reason: format!("the sun is {:.2}° below the horizon", -r.sun.elevation_deg),
            });
        }
        let bearing = wrap_360(r.sun.azimuth_deg - r.heading_deg + mount_yaw_offset_deg);
        let key = [
            (bearing.round() as i64).rem_euclid(360),
            r.sun.elevation_deg.round() as i64,
            r.tilt.roll_deg.round() as i64,
            r.tilt.pitch_deg.round() as i64,
        ];
        states.insert(key);
    }
    let n = states.len();
    if refs.len() < min_states || n < min_states {
        return Err(CalibrateError::TooFewStates {
            frames: refs.len(),
            states: n,
            required: min_states,
        });
    }
    Ok(n)
}

/// Checks a sequence as [`check_references`] does, against what `scope` needs (frames,
/// distinct sky states, the spread of the headings). Returns the number of distinct states and
/// the spread, degrees.
pub fn check_sequence(
    refs: &[FrameReference],
    mount_yaw_offset_deg: f64,
    scope: Scope,
) -> Result<(usize, f64), CalibrateError> {
    let needs = scope.needs();
    let spread = rotation_spread_deg(&refs.iter().map(|r| r.heading_deg).collect::<Vec<_>>());
    if scope == Scope::Unit {
        return Ok((
            check_references(refs, mount_yaw_offset_deg, needs.states)?,
            spread,
        ));
    }
    let states = check_references(refs, mount_yaw_offset_deg, 0)?;
    if refs.len() < needs.frames || states < needs.states || spread < needs.spread_deg {
        return Err(CalibrateError::TooLittleData {
            scope: scope.name(),
            frames: refs.len(),
            states,
            spread_deg: spread,
            need_frames: needs.frames,
            need_spread_deg: needs.spread_deg,
        });
    }
    Ok((states, spread))
}

/// One observation as stored: the four channels (0..65535 of full scale) and the theoretical
/// doubled polarizer-frame AOP (NaN: unusable).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Stored {
    codes: [u16; 4],
    target: f32,
}

const UNUSABLE: Stored = Stored {
    codes: [0; 4],
    target: f32::NAN,
};

/// Streams frames in and solves the per-unit calibration.
#[derive(Debug)]
pub struct Calibrator {
    cfg: CalibrateConfig,
    geom: UnitGeometry,
    capacity: usize,
    frames: usize,
    obs: Vec<Stored>,
    refs: Vec<FrameReference>,
    reports: Vec<FrameReport>,
    work: FrameAnalysis,
}

impl Calibrator {
    /// A calibrator for up to `max_frames` frames (the storage is allocated here:
    /// 12 bytes per unit and frame). The frames are the full sensor, unmirrored (a
    /// calibration refers to the sensor's own units; [`crate::measure::Readout::relayout`]
    /// lays out frames of another readout so): a readout in `cfg.sensor` is refused.
    pub fn new(cfg: CalibrateConfig, max_frames: usize) -> Result<Self, CalibrateError> {
        if cfg.sensor.readout.is_some() {
            return Err(CalibrateError::Readout);
        }
        let geom = cfg.sensor.units(cfg.fov_deg, None)?;
        if geom.is_empty() {
            return Err(CalibrateError::NoUnits {
                fov_deg: cfg.fov_deg,
            });
        }
        let obs = vec![UNUSABLE; geom.len() * max_frames];
        Ok(Self {
            cfg,
            geom,
            capacity: max_frames,
            frames: 0,
            obs,
            refs: Vec::with_capacity(max_frames),
            reports: Vec::with_capacity(max_frames),
            work: FrameAnalysis::default(),
        })
    }

    /// Units in the FOV.
    pub fn units(&self) -> usize {
        self.geom.len()
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The configuration.
    pub fn config(&self) -> &CalibrateConfig {
        &self.cfg
    }

    /// Adds one frame with its reference: steps 1 and 2 of Sec. III-C.
    pub fn add_frame(
        &mut self,
        frame: &RawFrame<'_>,
        reference: &FrameReference,
    ) -> Result<FrameReport, CalibrateError> {
        let index = self.frames;
        if frame.width() != self.cfg.sensor.width || frame.height() != self.cfg.sensor.height {
            return Err(CalibrateError::FrameSize {
                index,
                width: frame.width(),
                height: frame.height(),
                expected_width: self.cfg.sensor.width,
                expected_height: self.cfg.sensor.height,
            });
        }
        if index >= self.capacity {
            return Err(CalibrateError::TooManyFrames {
                capacity: self.capacity,
            });
        }
        check_one(index, reference)?;
        measure_units(frame, &self.geom, &self.cfg, &mut self.work);
        let cap = self.capacity;
        for i in 0..self.geom.len() {
            self.obs[i * cap + index] = if self.work.valid[i] {
                Stored {
                    codes: self.work.codes[i],
                    target: 0.0,
                }
            } else {
                UNUSABLE
            };
        }
        let report = FrameReport {
            index,
            heading_deg: reference.heading_deg,
            sun_azimuth_deg: reference.sun.azimuth_deg,
            sun_elevation_deg: reference.sun.elevation_deg,
            valid_units: self.work.valid_units,
            a: f64::NAN,
            k1: f64::NAN,
            k2: f64::NAN,
            residual_rms_deg: f64::NAN,
            similarity: f64::NAN,
        };
        tracing::debug!(
            frame = index,
            heading = reference.heading_deg,
            valid = report.valid_units,
            "frame read"
        );
        self.frames += 1;
        self.refs.push(*reference);
        self.reports.push(report);
        Ok(report)
    }

    /// The checks of the sequence for the configured scope: distinct sky states and the
    /// spread of the headings.
    fn check(&self) -> Result<(usize, f64), CalibrateError> {
        let yaw = self.cfg.sensor.mount_yaw_offset_deg;
        match self.cfg.scope {
            Scope::Unit => {
                let states = check_references(&self.refs, yaw, self.cfg.min_sky_states)?;
                let headings: Vec<f64> = self.refs.iter().map(|r| r.heading_deg).collect();
                Ok((states, rotation_spread_deg(&headings)))
            }
            scope => check_sequence(&self.refs, yaw, scope),
        }
    }

    /// What [`Calibrator::solve`] counts its progress up to: the units once per pass (a
    /// relative sequence fits the units once, after its joint fit).
    pub fn progress_total(&self) -> usize {
        let passes = if self.cfg.relative.is_some() {
            1
        } else {
            self.cfg.passes.max(1)
        };
        self.geom.len() * passes
    }

    /// Step 3: fits every unit in parallel, in `passes` passes (see [`CalibrateConfig::passes`]).
    /// Deterministic: the result does not depend on the number of threads. `control.progress`
    /// counts units over all passes, up to [`Calibrator::progress_total`].
    pub fn solve(&self, control: &Control<'_>) -> Result<CalibrationOutcome, CalibrateError> {
        self.check()?;
        if let Some(rel) = self.cfg.relative {
            return self.solve_relative(control, rel);
        }
        let mut modelled = self.model_targets(None, None);
        let mut out = self.solve_pass(control, &modelled, None, self.cfg.unit.cost)?;
        let mut pass = 1;
        while pass < self.cfg.passes.max(1) {
            if control.cancelled() {
                return Err(CalibrateError::Interrupted);
            }
            modelled = self.model_targets(Some(&out.calibration), None);
            out = self.solve_pass(control, &modelled, None, self.cfg.unit.cost)?;
            pass += 1;
        }
        out.report.passes = pass;
        Ok(out)
    }

    /// A relative sequence: the sky fitted to the uncorrected AOP (from a coarse grid), then
    /// the sensor-wide errors and the sky fitted jointly from there ([`joint`]), then the
    /// scope's fit with the sky held at the joint solution. Fitting the sky and the sensor in
    /// turn instead crawls along the valley where part of the sensor's signature looks like
    /// the sky's shape, and stops far from the optimum.
    fn solve_relative(
        &self,
        control: &Control<'_>,
        rel: RelativeSun,
    ) -> Result<CalibrationOutcome, CalibrateError> {
        let first = self.model_targets(None, None);
        let Some(sky0) = first.sky.as_ref() else {
            return self.solve_pass(control, &first, None, self.cfg.unit.cost);
        };
        if control.cancelled() {
            return Err(CalibrateError::Interrupted);
        }
        let (obs, scale) = self.joint_observations();
        let problem = JointProblem {
            cfg: &self.cfg,
            geom: &self.geom,
            base: &self.refs,
            sun: rel,
            obs: &obs,
            scale,
            cancel: control.cancel,
        };
        let s0 = nalgebra::SVector::<f64, { joint::NSKY }>::from([
            sky0.bearing_offset_deg.to_radians(),
            sky0.elevation_deg.map_or(0.0, f64::to_radians),
            sky0.atmos.a,
            sky0.atmos.k1,
            sky0.atmos.k2,
        ]);
        let Some(fit) = problem.fit(&V8::zeros(), &s0) else {
            return self.solve_pass(control, &first, None, self.cfg.unit.cost);
        };
        if control.cancelled() {
            return Err(CalibrateError::Interrupted);
        }
        let red: Reduced = problem.red();
        let errors = fit.errors(&red);
        let mut calibration = Calibration::default();
        for i in 0..self.geom.len() {
            calibration
                .units
                .insert((self.geom.rows[i], self.geom.cols[i]), errors);
        }
        let hold = SunSkyFit {
            bearing_offset_deg: wrap_360(fit.sky[0].to_degrees()),
            elevation_deg: rel.fit_elevation.then(|| fit.sky[1].to_degrees()),
            elevation_offset_deg: if rel.fit_elevation {
                0.0
            } else {
                fit.sky[1].to_degrees()
            },
            atmos: problem.atmos(&fit.sky),
            frames: Vec::new(),
        };
        tracing::debug!(
            iterations = fit.iterations,
            offset = hold.bearing_offset_deg,
            elevation = hold.elevation_deg,
            a = hold.atmos.a,
            k1 = hold.atmos.k1,
            k2 = hold.atmos.k2,
            "joint fit of the sensor-wide errors and the sky"
        );
        let modelled = self.model_targets(Some(&calibration), Some(&hold));
        // The sensor-wide errors are the joint fit's (its residuals in Stokes space, normalised
        // by their noise); the other scopes fit their maps or units to the sky found, the
        // smooth maps with the same residuals and the joint fit's noise.
        let stokes = UnitCost::Stokes {
            kappa: joint::floor_share(fit.noise),
            // Each pooled fit sets the scale from its pool.
            scale: 1.0,
        };
        let mut out = self.solve_pass(control, &modelled, Some(&errors), stokes)?;
        out.report.passes = 2;
        out.report.joint = Some(fit.report(&red, obs.len()));
        Ok(out)
    }

    /// Step 2 from the stored observations: the atmosphere fitted to the AOP corrected with
    /// `calibration` (nominal when None) with the sun held at each frame's reference, and the
    /// theoretical doubled polarizer-frame AOP of every stored observation (unit-major like the
    /// observations; NaN: unusable), with the frame reports. A relative sequence fits its sun
    /// and atmosphere (from a coarse grid), or with `hold` takes that sky as it is.
    fn model_targets(
        &self,
        calibration: Option<&Calibration>,
        hold: Option<&SunSkyFit>,
    ) -> Modelled {
        let n = self.geom.len();
        let cap = self.capacity;
        let folded: Vec<Option<crate::calibration::FoldedCorrection>> = (0..n)
            .map(|i| match calibration {
                Some(c) => c.get(self.geom.rows[i], self.geom.cols[i]).fold(),
                None => crate::calibration::UnitErrors::NOMINAL.fold(),
            })
            .collect();
        let sign = self.cfg.sensor.layout.e_vector_sign;
        let atmos_floor2 = self
            .cfg
            .atmosphere_dop_floor
            .max(self.cfg.dop_floor)
            .powi(2);
        const SCALE: f64 = 1.0 / 65535.0;
        let datas: Vec<FitData> = (0..self.frames)
            .into_par_iter()
            .map_init(Measurement::default, |meas, f| {
                meas.fit.clear();
                meas.bright_x.clear();
                meas.bright_y.clear();
                meas.bright_s0.clear();
                for i in 0..n {
                    let st = self.obs[i * cap + f];
                    let Some(corr) = folded[i].filter(|_| st.target.is_finite()) else {
                        continue;
                    };
                    let s = corr.apply(st.codes.map(|c| f64::from(c) * SCALE));
                    let pol2 = s[1] * s[1] + s[2] * s[2];
                    if pol2.is_nan() || pol2 <= 0.0 || pol2 < atmos_floor2 * s[0] * s[0] {
                        continue;
                    }
                    let inv = 1.0 / pol2.sqrt();
                    let mut m = C64::new(s[1] * inv, sign * s[2] * inv);
                    if let Some(t) = &self.geom.image_to_zeta {
                        m *= t[i];
                    }
                    let z = self.geom.zeta[i];
                    meas.fit.push(z.re, z.im, m.re, m.im);
                }
                atmosphere_data(&self.cfg, &self.refs[f], meas)
            })
            .collect();
        let suns: Vec<SunPos> = self
            .refs
            .iter()
            .map(|r| r.sun_levelled(self.cfg.sensor.mount_yaw_offset_deg))
            .collect();
        let c = &self.cfg;
        let mut refs = self.refs.clone();
        let mut sun_fit = None;
        let mut sky = None;
        let fits: Vec<AtmosFit> = match (c.relative, c.atmosphere) {
            (Some(rel), _) => {
                let frames: Vec<(&FitData, SunPos)> =
                    datas.iter().zip(suns.iter().copied()).collect();
                let fit: SunSkyFit = match hold {
                    Some(h) => sun_sky_at(&frames, h, rel, c.model),
                    None => fit_sun_and_atmosphere(
                        &frames,
                        rel,
                        c.model,
                        &c.atmos_bounds,
                        c.start_atmos,
                        c.k_prior_weight,
                    ),
                };
                for r in &mut refs {
                    r.sun.azimuth_deg = wrap_360(r.sun.azimuth_deg + fit.bearing_offset_deg);
                    match fit.elevation_deg {
                        Some(e) => r.sun.elevation_deg = e,
                        None => r.sun.elevation_deg += fit.elevation_offset_deg,
                    }
                }
                tracing::debug!(
                    offset = fit.bearing_offset_deg,
                    elevation = fit.elevation_deg,
                    "relative sun fitted"
                );
                sun_fit = Some(RelativeSunReport {
                    bearing_offset_deg: fit.bearing_offset_deg,
                    elevation_deg: fit.elevation_deg,
                    elevation_offset_deg: fit.elevation_offset_deg,
                });
                let frames = fit.frames.clone();
                sky = Some(fit);
                frames
            }
            (None, AtmosphereFit::Sequence) => {
                let frames: Vec<(&FitData, SunPos)> =
                    datas.iter().zip(suns.iter().copied()).collect();
                fit_atmosphere_joint(
                    &frames,
                    c.model,
                    &c.atmos_bounds,
                    c.start_atmos,
                    c.k_prior_weight,
                    50,
                )
                .1
            }
            (None, AtmosphereFit::PerFrame) => datas
                .par_iter()
                .zip(&suns)
                .map(|(d, sun)| {
                    fit_atmosphere(
                        d,
                        *sun,
                        c.model,
                        &c.atmos_bounds,
                        c.start_atmos,
                        c.k_prior_weight,
                        30,
                    )
                })
                .collect(),
        };
        let models: Vec<FrameModel> = (0..self.frames)
            .map(|f| FrameModel::new(c, &refs[f], c.model, fits[f].atmos))
            .collect();
        let mut targets = vec![f32::NAN; self.obs.len()];
        let frames = self.frames;
        targets
            .par_chunks_mut(cap)
            .enumerate()
            .with_min_len(64)
            .for_each(|(i, row)| {
                for (f, fm) in models.iter().enumerate().take(frames) {
                    if self.obs[i * cap + f].target.is_finite() {
                        row[f] = fm.target(&self.geom, i, sign);
                    }
                }
            });
        let mut reports = self.reports.clone();
        for ((r, fit), fr) in reports.iter_mut().zip(&fits).zip(&refs) {
            r.a = fit.atmos.a;
            r.k1 = fit.atmos.k1;
            r.k2 = fit.atmos.k2;
            r.residual_rms_deg = fit.residual_rms_deg;
            r.similarity = fit.similarity;
            r.sun_azimuth_deg = fr.sun.azimuth_deg;
            r.sun_elevation_deg = fr.sun.elevation_deg;
        }
        Modelled {
            targets,
            reports,
            sun: sun_fit,
            sky,
        }
    }

    /// The scope's fit to the theoretical AOP of `modelled`; with `sensor`, a sensor-wide
    /// scope takes those errors instead of fitting them. The pooled fits (`sensor`, `smooth`)
    /// minimize `pooled_cost`, the per-unit fit the configured cost.
    fn solve_pass(
        &self,
        control: &Control<'_>,
        modelled: &Modelled,
        sensor: Option<&UnitErrors>,
        pooled_cost: UnitCost,
    ) -> Result<CalibrationOutcome, CalibrateError> {
        let (states, spread) = self.check()?;
        let targets = &modelled.targets;
        let cap = self.capacity;
        let frames = self.frames;
        let n = self.geom.len();
        let min_obs = self.cfg.min_observations.max(1);
        let ucfg = self.cfg.unit;
        let fits: Vec<Option<UnitFit>> = match self.cfg.scope {
            Scope::Unit => self.fit_each_unit(control, targets, min_obs)?,
            scope => {
                // Every unit's observations, then one pooled fit (or one per tile).
                let obs: Vec<Vec<UnitObservation>> = (0..n)
                    .into_par_iter()
                    .with_min_len(64)
                    .map(|i| {
                        let mut buf = Vec::with_capacity(frames);
                        unpack(
                            &self.obs[i * cap..i * cap + frames],
                            &targets[i * cap..i * cap + frames],
                            &mut buf,
                        );
                        buf
                    })
                    .collect();
                if control.cancelled() {
                    return Err(CalibrateError::Interrupted);
                }
                let units: Vec<PooledUnit<'_>> = (0..n)
                    .map(|i| PooledUnit {
                        row: self.geom.rows[i],
                        col: self.geom.cols[i],
                        obs: &obs[i],
                    })
                    .collect();
                let pcfg = UnitFitConfig {
                    cost: pooled_cost,
                    ..ucfg
                };
                let errors: Option<Vec<UnitErrors>> = if scope == Scope::Sensor {
                    match sensor {
                        Some(e) => Some(vec![*e; n]),
                        None => fit_pooled(&units, &pcfg).map(|f| vec![f.errors; n]),
                    }
                } else {
                    fit_smooth(&units, &pcfg)
                };
                if let Some(p) = control.progress {
                    p.fetch_add(n, Ordering::Relaxed);
                }
                match errors {
                    None => vec![None; n],
                    Some(errors) => obs
                        .par_iter()
                        .zip(errors.par_iter())
                        .map(|(o, e)| {
                            (!o.is_empty()).then(|| UnitFit {
                                errors: *e,
                                rms_before_deg: aop_rms_deg(o, &UnitErrors::NOMINAL),
                                rms_after_deg: aop_rms_deg(o, e),
                                n: o.len(),
                                iterations: 0,
                                at_bound: 0,
                            })
                        })
                        .collect(),
                }
            }
        };
        let units: Vec<(u32, u32)> = (0..n)
            .map(|i| (self.geom.rows[i], self.geom.cols[i]))
            .collect();
        let mut calibration = Calibration::default();
        for (u, f) in units.iter().zip(&fits) {
            if let Some(f) = f {
                calibration.units.insert(*u, f.errors);
            }
        }
        let mut report = self.report(&fits, states, &modelled.reports);
        report.rotation_spread_deg = spread;
        report.relative_sun = modelled.sun;
        Ok(CalibrationOutcome {
            calibration,
            fits,
            units,
            report,
        })
    }

    /// The per-unit fit of every unit (eq. 25).
    fn fit_each_unit(
        &self,
        control: &Control<'_>,
        targets: &[f32],
        min_obs: usize,
    ) -> Result<Vec<Option<UnitFit>>, CalibrateError> {
        let cap = self.capacity;
        let frames = self.frames;
        let ucfg = self.cfg.unit;
        let fits: Vec<Option<Option<UnitFit>>> = (0..self.geom.len())
            .into_par_iter()
            .with_min_len(16)
            .map_init(
                || Vec::with_capacity(frames),
                |buf: &mut Vec<UnitObservation>, i| {
                    if control.cancelled() {
                        return None;
                    }
                    let row = &self.obs[i * cap..i * cap + frames];
                    let t = &targets[i * cap..i * cap + frames];
                    let fit = solve_unit(row, t, buf, min_obs, &ucfg);
                    if let Some(p) = control.progress {
                        p.fetch_add(1, Ordering::Relaxed);
                    }
                    Some(fit)
                },
            )
            .collect();
        if control.cancelled() || fits.iter().any(|f| f.is_none()) {
            return Err(CalibrateError::Interrupted);
        }
        Ok(fits.into_iter().flatten().collect())
    }

    fn report(
        &self,
        fits: &[Option<UnitFit>],
        states: usize,
        reports: &[FrameReport],
    ) -> CalibrationReport {
        let done: Vec<&UnitFit> = fits.iter().flatten().collect();
        let median = |mut v: Vec<f64>| -> f64 {
            if v.is_empty() {
                return f64::NAN;
            }
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let m = done.len().max(1) as f64;
        let names = ["lambda", "delta", "beta", "eta", "alpha"];
        let channels = ["0", "45", "90", "135"];
        let mut parameters = Vec::with_capacity(NPARAM);
        for j in 0..NPARAM {
            let conv = |v: f64| if j >= 16 { v.to_degrees() } else { v };
            let vals: Vec<f64> = done.iter().map(|f| conv(f.errors.to_array()[j])).collect();
            let mean = vals.iter().sum::<f64>() / m;
            let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / m;
            parameters.push(ParamStats {
                name: format!("{}_{}", names[j / 4], channels[j % 4]),
                mean,
                std: var.sqrt(),
                min: vals.iter().copied().fold(f64::INFINITY, f64::min),
                max: vals.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            });
        }
        CalibrationReport {
            model: self.cfg.model,
            scope: self.cfg.scope,
            passes: 1,
            rotation_spread_deg: f64::NAN,
            relative_sun: None,
            joint: None,
            fov_deg: self.cfg.fov_deg,
            frames: self.frames,
            sky_states: states,
            units_in_fov: fits.len(),
            units_calibrated: done.len(),
            units_skipped: fits.len() - done.len(),
            aop_rms_before_deg: median(done.iter().map(|f| f.rms_before_deg).collect()),
            aop_rms_after_deg: median(done.iter().map(|f| f.rms_after_deg).collect()),
            mean_iterations: done.iter().map(|f| f.iterations as f64).sum::<f64>() / m,
            mean_params_at_bound: done.iter().map(|f| f.at_bound as f64).sum::<f64>() / m,
            parameters,
            frames_detail: reports.to_vec(),
        }
    }
}

fn check_one(index: usize, r: &FrameReference) -> Result<(), CalibrateError> {
    check_references(std::slice::from_ref(r), 0.0, 0).map_err(|e| match e {
        CalibrateError::BadReference { reason, .. } => {
            CalibrateError::BadReference { index, reason }
        }
        other => other,
    })?;
    Ok(())
}

/// Unpacks one unit's stored observations and fits it.
fn solve_unit(
    row: &[Stored],
    targets: &[f32],
    buf: &mut Vec<UnitObservation>,
    min_obs: usize,
    cfg: &UnitFitConfig,
) -> Option<UnitFit> {
    unpack(row, targets, buf);
    if buf.len() < min_obs {
        return None;
    }
    let mean = buf.iter().map(|o| o.w).sum::<f64>() / buf.len() as f64;
    if mean.is_nan() || mean <= 0.0 {
        return None;
    }
    for o in buf.iter_mut() {
        o.w /= mean;
    }
    fit_unit(buf, cfg)
}

/// One unit's stored observations as the fit takes them (weights not normalised).
fn unpack(row: &[Stored], targets: &[f32], buf: &mut Vec<UnitObservation>) {
    buf.clear();
    const SCALE: f64 = 1.0 / 65535.0;
    for (f, s) in row.iter().enumerate() {
        let target = targets[f];
        if !s.target.is_finite() || !target.is_finite() {
            continue;
        }
        let i = s.codes.map(|c| f64::from(c) * SCALE);
        let s0 = 0.5 * (i[0] + i[1] + i[2] + i[3]);
        let (s1, s2) = (i[0] - i[2], i[1] - i[3]);
        let w = (s1 * s1 + s2 * s2) / s0.max(1e-3);
        let (sn, cs) = f64::from(target).sin_cos();
        buf.push(UnitObservation { i, c: cs, s: sn, w });
    }
}

/// The theoretical AOP of every stored observation, the frame reports and the fitted sun of a
/// relative sequence.
struct Modelled {
    targets: Vec<f32>,
    reports: Vec<FrameReport>,
    sun: Option<RelativeSunReport>,
    /// The fitted sun and atmosphere of a relative sequence, the start of the joint fit.
    sky: Option<SunSkyFit>,
}
