//! The engine's sections of the configuration file (`[sensor]`, `[polarizer]`, `[optics]`,
//! `[mount]`, `[solver]`, `[quality]`, `[sun_disc]`, `[tracking]`, `[calibration]`, `[location]`; `[lens]` in
//! [`super::lens`]), their checks, and the engine configuration and sensor geometry built from
//! them.

use super::{invalid, typed, Config, ConfigError, LensSection, Range};
use crate::calibration::Calibration;
use crate::engine::{EngineConfig, IntegrityConfig};
use crate::geometry::sun::Position;
use crate::measure::{Readout, SensorNoise, UnitFilter};
use crate::optics::MAX_SENSOR_SIDE_PX;
use crate::pixel::FormatName;
use crate::sensor::SensorGeometry;
use crate::sky::{AtmosParams, ModelKind};
use crate::solver::{Bounds, SolverConfig};
use crate::stokes::{AngleDirection, MosaicLayout};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[sensor]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorSection {
    /// Width in raw pixels (even).
    pub width: u32,
    /// Height in raw pixels (even).
    pub height: u32,
    /// Pixel format name (`Mono8`, `Mono12`, `Mono16`, …): a hint for the bit depth of frames
    /// stored in files. None: the file's own sample size.
    #[serde(
        skip_serializing_if = "Option::is_none",
        deserialize_with = "typed::sensor_pixel_format"
    )]
    pub pixel_format: Option<FormatName>,
    /// The camera mirrors its readout horizontally (GenICam ReverseX).
    pub reverse_x: bool,
    /// The camera mirrors its readout vertically (GenICam ReverseY).
    pub reverse_y: bool,
    /// Electrons at full scale (the shot noise), at the gain in use.
    pub full_well_e: f64,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
}

impl Default for SensorSection {
    fn default() -> Self {
        let d = EngineConfig::default();
        Self {
            width: d.sensor.width,
            height: d.sensor.height,
            pixel_format: None,
            reverse_x: false,
            reverse_y: false,
            full_well_e: d.noise.full_well_e,
            read_noise_e: d.noise.read_noise_e,
        }
    }
}

/// `[polarizer]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolarizerSection {
    /// Sense of the camera's polarizer angles as displayed.
    pub angle_direction: AngleDirection,
}

/// `[optics]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OpticsSection {
    /// Full angle of the cone around the optical axis whose units are used, degrees.
    pub fov_deg: f64,
}

impl Default for OpticsSection {
    fn default() -> Self {
        Self {
            fov_deg: EngineConfig::default().fov_deg,
        }
    }
}

/// `[mount]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MountSection {
    /// Vehicle forward clockwise from the image's up direction, degrees.
    pub yaw_offset_deg: f64,
}

impl Default for MountSection {
    fn default() -> Self {
        Self {
            yaw_offset_deg: EngineConfig::default().sensor.mount_yaw_offset_deg,
        }
    }
}

/// `[solver]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverSection {
    /// The fitted sky model.
    pub model: ModelKind,
    /// Iteration limit of one Levenberg–Marquardt refinement.
    pub max_iterations: usize,
    /// Units used by the coarse search and the first refinement.
    pub subsample_units: usize,
    /// `[solver.bounds]`.
    pub bounds: BoundsSection,
    /// `[solver.search]`.
    pub search: SearchSection,
    /// `[solver.start]`.
    pub start: StartSection,
    /// 1-σ of the prior that holds k1, k2 near 1 where the FOV cannot resolve them.
    pub k_prior_sigma: f64,
}

impl Default for SolverSection {
    fn default() -> Self {
        let d = SolverConfig::default();
        Self {
            model: d.model,
            max_iterations: d.max_iterations,
            subsample_units: d.subsample_units,
            k_prior_sigma: d.k_prior_sigma,
            bounds: BoundsSection::default(),
            search: SearchSection::default(),
            start: StartSection::default(),
        }
    }
}

/// `[solver.bounds]`: box bounds of the fitted parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoundsSection {
    /// Turbidity A = tan(a).
    #[serde(alias = "A")]
    pub a: Range,
    /// k1.
    pub k1: Range,
    /// k2.
    pub k2: Range,
    /// Sun elevation, degrees.
    pub sun_elevation_deg: Range,
}

impl Default for BoundsSection {
    fn default() -> Self {
        let b = Bounds::default();
        Self {
            a: [b.a.0, b.a.1],
            k1: [b.k1.0, b.k1.1],
            k2: [b.k2.0, b.k2.1],
            sun_elevation_deg: [degrees(b.beta.0), degrees(b.beta.1)],
        }
    }
}

/// `[solver.search]`: the coarse global search without a prior.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SearchSection {
    /// Step of the sun-bearing grid, degrees.
    pub chi_step_deg: f64,
    /// Sun elevations tried, degrees.
    pub sun_elevations_deg: Vec<f64>,
}

impl Default for SearchSection {
    fn default() -> Self {
        let d = SolverConfig::default();
        Self {
            chi_step_deg: degrees(d.search_chi_step),
            sun_elevations_deg: d.search_betas.iter().map(|&b| degrees(b)).collect(),
        }
    }
}

/// `[solver.start]`: the atmosphere the coarse search starts from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartSection {
    /// Turbidity A.
    #[serde(alias = "A")]
    pub a: f64,
    /// k1.
    pub k1: f64,
    /// k2.
    pub k2: f64,
}

impl Default for StartSection {
    fn default() -> Self {
        let a = SolverConfig::default().start_atmos;
        Self {
            a: a.a,
            k1: a.k1,
            k2: a.k2,
        }
    }
}

/// `[quality]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QualitySection {
    /// Smallest usable degree of polarization of a unit.
    pub dop_floor: f64,
    /// Smallest usable intensity s0 of a unit, full scale.
    pub dark_floor: f64,
    /// Largest departure of the brightness from a quadratic across a unit's neighbours (its
    /// third and fourth differences along a row or a column), in σ of its noise, before the unit is taken out as lying on an edge (of a cloud, a leaf, a
    /// building); 0 turns the test off.
    pub edge_sigmas: f64,
    /// Fewest usable units for a solution.
    pub min_units: usize,
    /// Largest RMS AOP residual of a solution, degrees.
    pub max_residual_deg: f64,
    /// Smallest brightness contrast between the two halves of the sky for a safe half-turn
    /// choice.
    pub ambiguity_min_contrast: f64,
    /// Huber threshold of the fit's loss, in standard deviations of a unit's AOP noise.
    pub huber_threshold: f64,
    /// Largest disagreement of the fitted and the computed sun elevation beyond 3σ, degrees.
    pub sun_elevation_tolerance_deg: f64,
    /// Smallest share of the FOV's units that must not be dark.
    pub min_lit_fraction: f64,
    /// Smallest similarity (eq. 28 over the FOV) of a valid solution.
    pub min_similarity: f64,
    /// Largest reduced χ² of the noise-weighted residual of a valid solution.
    pub max_residual_chi2: f64,
    /// Smallest agreement of a unit's AOP with its neighbours' (the length of their mean
    /// doubled E-vector) for it to count as clear sky, not cloud; 0 turns the test off.
    pub cloud_coherence_min: f64,
    /// Largest intensity of an obstruction as a fraction of the open sky's; 0 turns the test
    /// off.
    pub obstruction_dim_fraction: f64,
    /// Smallest DOP of a clear-sky unit as a fraction of what the fitted model expects there;
    /// 0 turns the test off.
    pub cloud_dop_fraction: f64,
    /// Smallest usable share of the FOV for a solution (below it: `clouds` or `obstructed`).
    pub min_usable_sky_fraction: f64,
}

impl Default for QualitySection {
    fn default() -> Self {
        let d = EngineConfig::default();
        Self {
            dop_floor: d.filter.dop_floor,
            dark_floor: d.filter.dark_floor,
            edge_sigmas: d.filter.edge_sigmas,
            min_units: d.min_units,
            max_residual_deg: d.max_residual_deg,
            ambiguity_min_contrast: d.ambiguity_min_contrast,
            huber_threshold: d.huber_threshold,
            sun_elevation_tolerance_deg: d.integrity.sun_elevation_tolerance_deg,
            min_lit_fraction: d.integrity.min_lit_fraction,
            min_similarity: d.integrity.min_similarity,
            max_residual_chi2: d.integrity.max_residual_chi2,
            cloud_coherence_min: d.sky_mask.coherence_min,
            obstruction_dim_fraction: d.sky_mask.dim_fraction,
            cloud_dop_fraction: d.sky_mask.cloud_dop_fraction,
            min_usable_sky_fraction: d.min_usable_sky_fraction,
        }
    }
}

/// `[sun_disc]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SunDiscSection {
    /// Look for the sun disc and use it as a measurement.
    pub enabled: bool,
    /// 1-σ of the disc's position from the lens model's accuracy, pixels of the configured
    /// lens.
    pub sigma_px: f64,
}

impl Default for SunDiscSection {
    fn default() -> Self {
        let d = EngineConfig::default().sun_disc;
        Self {
            enabled: d.enabled,
            sigma_px: d.sigma_px,
        }
    }
}

/// `[tracking]`: how the fit follows the sky from frame to frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingSection {
    /// Frames without a fit over which the last good fit still starts the next frame's.
    pub max_gap_frames: usize,
    /// While the track is lost, frames from a cold search that found nothing to the next.
    pub cold_search_interval_frames: usize,
}

impl Default for TrackingSection {
    fn default() -> Self {
        let d = EngineConfig::default().tracking;
        Self {
            max_gap_frames: d.max_gap_frames,
            cold_search_interval_frames: d.cold_search_interval_frames,
        }
    }
}

/// Most frames `[tracking]` counts: about 75 minutes at 22 frames/s.
pub const MAX_TRACKING_FRAMES: usize = 100_000;

/// `[calibration]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationSection {
    /// The per-unit calibration (`.npy`, see [`crate::calibration`]). [`Config::load`] resolves
    /// a relative path against the configuration file's directory. None: an ideal sensor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
}

/// `[location]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocationSection {
    /// Latitude, degrees north.
    pub lat: f64,
    /// Longitude, degrees east.
    pub lon: f64,
    /// Height above sea level, metres.
    #[serde(default)]
    pub alt: f64,
}

impl LocationSection {
    /// As a sun-position observer.
    pub fn position(&self) -> Position {
        Position {
            lat: self.lat,
            lon: self.lon,
            alt: self.alt,
        }
    }
}

/// Radians to degrees, rounded to 1e-9° so that the engine's defaults (written in whole degrees
/// and converted with `to_radians`) come back exactly when converted again.
fn degrees(rad: f64) -> f64 {
    (rad.to_degrees() * 1e9).round() / 1e9
}

/// Checks that `v` is finite and inside `[lo, hi]` (or `(lo, hi]` when `open_lo`).
fn check_in(key: &str, v: f64, lo: f64, hi: f64, open_lo: bool) -> Result<(), ConfigError> {
    let ok = v.is_finite() && if open_lo { v > lo } else { v >= lo } && v <= hi;
    if ok {
        Ok(())
    } else {
        let open = if open_lo { '(' } else { '[' };
        Err(invalid(
            key,
            format!("{key} = {v}: must be in {open}{lo}, {hi}]"),
        ))
    }
}

/// Smallest `quality.edge_sigmas` other than 0 (off): below it the noise alone takes a clear
/// sky's units out as edges.
pub const MIN_EDGE_SIGMAS: f64 = 2.0;
/// Largest `quality.edge_sigmas`.
pub const MAX_EDGE_SIGMAS: f64 = 1000.0;

/// `quality.edge_sigmas`: 0 (off) or in [[`MIN_EDGE_SIGMAS`], [`MAX_EDGE_SIGMAS`]].
fn check_edge_sigmas(v: f64) -> Result<(), ConfigError> {
    if v == 0.0 || (MIN_EDGE_SIGMAS..=MAX_EDGE_SIGMAS).contains(&v) {
        Ok(())
    } else {
        Err(invalid(
            "quality.edge_sigmas",
            format!(
                "quality.edge_sigmas = {v}: must be 0 (off) or in [{MIN_EDGE_SIGMAS}, \
                 {MAX_EDGE_SIGMAS}] (below {MIN_EDGE_SIGMAS} the noise alone marks clear sky \
                 as edges)"
            ),
        ))
    }
}

/// Largest focal length of `[lens]`, raw pixels (a 1.8 mm lens is 522 on the PHX050S-P; a
/// million pixels is a telephoto far narrower than any sky camera).
pub const MAX_FOCAL_PX: f64 = 1e6;
/// Largest magnitude of a lens distortion coefficient.
pub const MAX_DISTORTION: f64 = 10.0;
/// Largest Levenberg–Marquardt iteration limit (`solver.max_iterations`).
pub const MAX_ITERATIONS: usize = 1000;
/// Polarization units of the largest accepted sensor (`solver.subsample_units`,
/// `quality.min_units`).
pub const MAX_UNITS: usize = (MAX_SENSOR_SIDE_PX as usize / 2) * (MAX_SENSOR_SIDE_PX as usize / 2);
/// Finest step of the coarse search's sun-bearing grid, degrees (`solver.search.chi_step_deg`).
pub const MIN_CHI_STEP_DEG: f64 = 1.0;
/// Most sun elevations of the coarse search (`solver.search.sun_elevations_deg`).
pub const MAX_SEARCH_ELEVATIONS: usize = 32;

/// Checks that an integer key lies in `[lo, hi]`.
fn check_count(key: &str, v: usize, lo: usize, hi: usize) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("{key} = {v}: must be in [{lo}, {hi}]"),
        ))
    }
}

/// Checks a range: finite ends inside `[lo, hi]` and min ≤ max.
fn check_range(key: &str, r: Range, lo: f64, hi: f64) -> Result<(), ConfigError> {
    let [min, max] = r;
    for (end, v) in [("min", min), ("max", max)] {
        if !(v.is_finite() && v >= lo && v <= hi) {
            return Err(invalid(
                key,
                format!("{key}: {end} {v} must be in [{lo}, {hi}]"),
            ));
        }
    }
    if min > max {
        return Err(invalid(key, format!("{key}: min {min} is above max {max}")));
    }
    Ok(())
}

/// Checks the engine's keys, naming the first bad one: sensor, lens, optics, mount, solver,
/// quality and calibration.
pub(super) fn validate(cfg: &Config) -> Result<(), ConfigError> {
    let s = &cfg.sensor;
    for (key, v) in [("sensor.width", s.width), ("sensor.height", s.height)] {
        if v == 0 || v % 2 != 0 || v > MAX_SENSOR_SIDE_PX {
            return Err(invalid(
                key,
                format!("{key} = {v}: must be even and in [2, {MAX_SENSOR_SIDE_PX}] raw pixels"),
            ));
        }
    }

    let lens = cfg.lens.to_lens()?;
    let (cx, cy) = lens.principal_point();
    let (w, h) = (f64::from(s.width), f64::from(s.height));
    if !(-0.5..=w - 0.5).contains(&cx) {
        return Err(invalid(
            "lens.cx",
            format!(
                "lens.cx = {cx}: the principal point must lie on the {}×{} sensor, in [-0.5, {}]",
                s.width,
                s.height,
                w - 0.5
            ),
        ));
    }
    if !(-0.5..=h - 0.5).contains(&cy) {
        return Err(invalid(
            "lens.cy",
            format!(
                "lens.cy = {cy}: the principal point must lie on the {}×{} sensor, in [-0.5, {}]",
                s.width,
                s.height,
                h - 0.5
            ),
        ));
    }

    check_in("optics.fov_deg", cfg.optics.fov_deg, 0.0, 180.0, true)?;
    check_in(
        "mount.yaw_offset_deg",
        cfg.mount.yaw_offset_deg,
        -360.0,
        360.0,
        false,
    )?;

    let l = &cfg.lens;
    for (key, v) in [("lens.f", l.f), ("lens.fx", l.fx), ("lens.fy", l.fy)] {
        if let Some(v) = v {
            check_in(key, v, 0.0, MAX_FOCAL_PX, true)?;
        }
    }
    let k = l.k.unwrap_or_default();
    for (key, v) in [
        ("lens.k", Some(k[0])),
        ("lens.k", Some(k[1])),
        ("lens.k", Some(k[2])),
        ("lens.k", Some(k[3])),
        ("lens.k1", l.k1),
        ("lens.k2", l.k2),
        ("lens.p1", l.p1),
        ("lens.p2", l.p2),
        ("lens.k3", l.k3),
    ] {
        if let Some(v) = v {
            check_in(key, v, -MAX_DISTORTION, MAX_DISTORTION, false)?;
        }
    }

    let sv = &cfg.solver;
    check_count(
        "solver.max_iterations",
        sv.max_iterations,
        1,
        MAX_ITERATIONS,
    )?;
    check_count("solver.subsample_units", sv.subsample_units, 1, MAX_UNITS)?;
    let b = &sv.bounds;
    check_range("solver.bounds.a", b.a, 0.0, 10.0)?;
    check_range("solver.bounds.k1", b.k1, 0.01, 100.0)?;
    check_range("solver.bounds.k2", b.k2, 0.01, 100.0)?;
    check_range(
        "solver.bounds.sun_elevation_deg",
        b.sun_elevation_deg,
        -10.0,
        90.0,
    )?;
    check_in(
        "solver.search.chi_step_deg",
        sv.search.chi_step_deg,
        MIN_CHI_STEP_DEG,
        90.0,
        false,
    )?;
    let n = sv.search.sun_elevations_deg.len();
    if n == 0 || n > MAX_SEARCH_ELEVATIONS {
        return Err(invalid(
            "solver.search.sun_elevations_deg",
            format!(
                "solver.search.sun_elevations_deg: lists {n} elevations; must list at least \
                 one and at most {MAX_SEARCH_ELEVATIONS}"
            ),
        ));
    }
    for &e in &sv.search.sun_elevations_deg {
        check_in("solver.search.sun_elevations_deg", e, -10.0, 90.0, false)?;
    }
    check_in("solver.start.a", sv.start.a, 0.0, 10.0, false)?;
    check_in("solver.start.k1", sv.start.k1, 0.01, 100.0, false)?;
    check_in("solver.start.k2", sv.start.k2, 0.01, 100.0, false)?;

    let q = &cfg.quality;
    check_in("quality.dop_floor", q.dop_floor, 0.0, 1.0, false)?;
    check_in("quality.dark_floor", q.dark_floor, 0.0, 1.0, false)?;
    check_edge_sigmas(q.edge_sigmas)?;
    if !(10..=MAX_UNITS).contains(&q.min_units) {
        return Err(invalid(
            "quality.min_units",
            format!(
                "quality.min_units = {}: must be in [10, {MAX_UNITS}] (the fit has up to 5 \
                 unknowns; the largest sensor has {MAX_UNITS} units)",
                q.min_units
            ),
        ));
    }
    check_in(
        "quality.max_residual_deg",
        q.max_residual_deg,
        0.0,
        90.0,
        true,
    )?;
    check_in(
        "quality.ambiguity_min_contrast",
        q.ambiguity_min_contrast,
        0.0,
        10.0,
        false,
    )?;
    check_in(
        "quality.huber_threshold",
        q.huber_threshold,
        0.5,
        1e6,
        false,
    )?;
    check_in(
        "quality.sun_elevation_tolerance_deg",
        q.sun_elevation_tolerance_deg,
        0.0,
        90.0,
        false,
    )?;
    check_in(
        "quality.min_lit_fraction",
        q.min_lit_fraction,
        0.0,
        1.0,
        false,
    )?;
    check_in("quality.min_similarity", q.min_similarity, 0.0, 1.0, false)?;
    check_count(
        "tracking.max_gap_frames",
        cfg.tracking.max_gap_frames,
        0,
        MAX_TRACKING_FRAMES,
    )?;
    check_count(
        "tracking.cold_search_interval_frames",
        cfg.tracking.cold_search_interval_frames,
        1,
        MAX_TRACKING_FRAMES,
    )?;
    check_in(
        "sun_disc.sigma_px",
        cfg.sun_disc.sigma_px,
        0.01,
        100.0,
        false,
    )?;
    check_in(
        "quality.max_residual_chi2",
        q.max_residual_chi2,
        0.0,
        1e9,
        true,
    )?;
    check_in(
        "quality.cloud_coherence_min",
        q.cloud_coherence_min,
        0.0,
        1.0,
        false,
    )?;
    check_in(
        "quality.obstruction_dim_fraction",
        q.obstruction_dim_fraction,
        0.0,
        1.0,
        false,
    )?;
    check_in(
        "quality.cloud_dop_fraction",
        q.cloud_dop_fraction,
        0.0,
        1.0,
        false,
    )?;
    check_in(
        "quality.min_usable_sky_fraction",
        q.min_usable_sky_fraction,
        0.0,
        1.0,
        false,
    )?;
    super::mask::validate(&cfg.mask, (cfg.sensor.width, cfg.sensor.height))?;
    check_in(
        "sensor.full_well_e",
        cfg.sensor.full_well_e,
        1.0,
        1e9,
        false,
    )?;
    check_in(
        "sensor.read_noise_e",
        cfg.sensor.read_noise_e,
        0.0,
        1e6,
        false,
    )?;
    check_in("solver.k_prior_sigma", sv.k_prior_sigma, 0.0, 100.0, false)?;

    if let Some(file) = &cfg.calibration.file {
        if file.as_os_str().is_empty() {
            return Err(invalid(
                "calibration.file",
                "calibration.file: is empty (leave the key out for an ideal sensor)".to_string(),
            ));
        }
    }
    Ok(())
}

/// Checks `[location]`.
pub(super) fn validate_location(location: Option<&LocationSection>) -> Result<(), ConfigError> {
    if let Some(l) = location {
        check_in("location.lat", l.lat, -90.0, 90.0, false)?;
        if l.lon.is_finite() && l.lon > 180.0 && l.lon <= 360.0 {
            return Err(invalid(
                "location.lon",
                format!(
                    "location.lon = {}: longitudes are in [-180, 180] degrees east; write {} \
                     for {}° east",
                    l.lon,
                    l.lon - 360.0,
                    l.lon
                ),
            ));
        }
        check_in("location.lon", l.lon, -180.0, 180.0, false)?;
        check_in("location.alt", l.alt, -1000.0, 100_000.0, false)?;
    }
    Ok(())
}

impl Config {
    /// The engine configuration this file describes (validated first).
    // The struct updates keep any engine setting the file has no key for at its default.
    #[allow(clippy::needless_update)]
    pub fn engine_config(&self) -> Result<EngineConfig, ConfigError> {
        self.validate()?;
        let sv = &self.solver;
        let b = &sv.bounds;
        let pair = |r: Range| (r[0], r[1]);
        let solver = SolverConfig {
            model: sv.model,
            bounds: Bounds {
                beta: (
                    b.sun_elevation_deg[0].to_radians(),
                    b.sun_elevation_deg[1].to_radians(),
                ),
                a: pair(b.a),
                k1: pair(b.k1),
                k2: pair(b.k2),
            },
            start_atmos: AtmosParams {
                a: sv.start.a,
                k1: sv.start.k1,
                k2: sv.start.k2,
            },
            search_chi_step: sv.search.chi_step_deg.to_radians(),
            search_betas: sv
                .search
                .sun_elevations_deg
                .iter()
                .map(|d| d.to_radians())
                .collect(),
            subsample_units: sv.subsample_units,
            max_iterations: sv.max_iterations,
            k_prior_sigma: sv.k_prior_sigma,
            ..SolverConfig::default()
        };
        Ok(EngineConfig {
            sensor: self.sensor_geometry()?,
            fov_deg: self.optics.fov_deg,
            filter: UnitFilter {
                dop_floor: self.quality.dop_floor,
                dark_floor: self.quality.dark_floor,
                edge_sigmas: self.quality.edge_sigmas,
            },
            noise: SensorNoise {
                full_well_e: self.sensor.full_well_e,
                read_noise_e: self.sensor.read_noise_e,
            },
            huber_threshold: self.quality.huber_threshold,
            integrity: IntegrityConfig {
                sun_elevation_tolerance_deg: self.quality.sun_elevation_tolerance_deg,
                min_lit_fraction: self.quality.min_lit_fraction,
                min_similarity: self.quality.min_similarity,
                max_residual_chi2: self.quality.max_residual_chi2,
            },
            min_units: self.quality.min_units,
            max_residual_deg: self.quality.max_residual_deg,
            ambiguity_min_contrast: self.quality.ambiguity_min_contrast,
            solver,
            sky_mask: crate::measure::SkyMask {
                coherence_min: self.quality.cloud_coherence_min,
                dim_fraction: self.quality.obstruction_dim_fraction,
                cloud_dop_fraction: self.quality.cloud_dop_fraction,
            },
            min_usable_sky_fraction: self.quality.min_usable_sky_fraction,
            static_mask: self
                .mask
                .load((self.sensor.width, self.sensor.height))?
                .map(std::sync::Arc::new),
            sun_disc: crate::engine::SunDiscConfig {
                enabled: self.sun_disc.enabled,
                sigma_px: self.sun_disc.sigma_px,
            },
            tracking: crate::engine::TrackingConfig {
                max_gap_frames: self.tracking.max_gap_frames,
                cold_search_interval_frames: self.tracking.cold_search_interval_frames,
            },
            ..EngineConfig::default()
        })
    }

    /// The readout `[sensor]` describes: the full sensor, mirrored as `reverse_x` and
    /// `reverse_y` say (None: unmirrored).
    pub fn sensor_readout(&self) -> Option<Readout> {
        let s = &self.sensor;
        (s.reverse_x || s.reverse_y).then(|| Readout {
            reverse_x: s.reverse_x,
            reverse_y: s.reverse_y,
            ..Readout::full(s.width, s.height)
        })
    }

    /// The sensor geometry of `[sensor]`, `[polarizer]`, `[lens]` and `[mount]`, for frames
    /// read out as `[sensor]` says.
    pub fn sensor_geometry(&self) -> Result<SensorGeometry, ConfigError> {
        self.geometry_of(
            (self.sensor.width, self.sensor.height),
            self.sensor_readout(),
        )
    }

    /// The same sensor for frames of `width`×`height` raw pixels read out of it through
    /// `readout` (None: the full sensor, unmirrored), as a source reports them.
    pub fn geometry_of(
        &self,
        size: (u32, u32),
        readout: Option<Readout>,
    ) -> Result<SensorGeometry, ConfigError> {
        Ok(SensorGeometry {
            mount_yaw_offset_deg: self.mount.yaw_offset_deg,
            ..SensorGeometry::read_out(
                self.lens.to_lens()?,
                self.polarizer.angle_direction,
                size,
                readout,
            )
        })
    }

    /// Writes `geometry` into `[sensor]`, `[polarizer]`, `[lens]` and `[mount]`, so that
    /// [`Config::sensor_geometry`] gives it back. Refused for what the file cannot say: a
    /// region of interest, or a mosaic layout that is not the sensor's for its mirroring.
    pub fn set_sensor_geometry(&mut self, geometry: &SensorGeometry) -> Result<(), ConfigError> {
        let g = geometry;
        let r = g.readout.unwrap_or(Readout::full(g.width, g.height));
        if (r.sensor_width, r.sensor_height, r.offset_x, r.offset_y) != (g.width, g.height, 0, 0) {
            return Err(invalid(
                "sensor",
                format!(
                    "sensor: frames of {}×{} raw pixels at offset {}, {} of a {}×{} sensor: a \
                     region of interest is not a key of [sensor]",
                    g.width, g.height, r.offset_x, r.offset_y, r.sensor_width, r.sensor_height
                ),
            ));
        }
        let direction = if g.layout.e_vector_sign < 0.0 {
            AngleDirection::CounterClockwise
        } else {
            AngleDirection::Clockwise
        };
        if g.layout != MosaicLayout::for_readout(direction, r.reverse_x, r.reverse_y) {
            return Err(invalid(
                "polarizer.angle_direction",
                format!(
                    "polarizer.angle_direction: the mosaic layout {:?} is not the sensor's for \
                     its readout",
                    g.layout
                ),
            ));
        }
        self.sensor.width = g.width;
        self.sensor.height = g.height;
        self.sensor.reverse_x = r.reverse_x;
        self.sensor.reverse_y = r.reverse_y;
        self.polarizer.angle_direction = direction;
        self.lens = LensSection::from_lens(&g.lens);
        self.mount.yaw_offset_deg = g.mount_yaw_offset_deg;
        Ok(())
    }

    /// Loads the calibration named by `calibration.file`, if any.
    /// Refused when none of its units lies on the configured sensor; units off it are
    /// reported in the log and ignored.
    pub fn load_calibration(&self) -> Result<Option<Calibration>, ConfigError> {
        match &self.calibration.file {
            None => Ok(None),
            Some(p) => {
                let cal = Calibration::load(p)?;
                let shown = p.display().to_string();
                let off = cal.check_sensor(&shown, self.sensor.width, self.sensor.height)?;
                if off > 0 {
                    tracing::warn!(
                        file = %shown,
                        "{off} of the calibration's {} units lie off the {}×{} sensor and are ignored",
                        cal.units.len(),
                        self.sensor.width,
                        self.sensor.height
                    );
                }
                Ok(Some(cal))
            }
        }
    }

    /// The static location, if configured.
    pub fn position(&self) -> Option<Position> {
        self.location.map(|l| l.position())
    }
}
