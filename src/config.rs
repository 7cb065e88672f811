//! The TOML configuration file: sensor, polarizer, lens, optics, mount, solver, quality
//! thresholds, calibration file and an optional static location.
//!
//! Every section and key has a default (those of [`EngineConfig::default`]), unknown keys are
//! refused, and [`Config::validate`] refuses out-of-range values naming the key. The documented
//! default file is `config/skycompass.toml` in the source tree ([`DEFAULT_TOML`]).
//!
//! Ranges are written as two-element arrays `[min, max]`; angles are in degrees, lens
//! intrinsics in raw pixels of the sensor.

use crate::calibration::{Calibration, CalibrationError};
use crate::daemon_config::{
    InputsSection, LoggingSection, PipelineSection, PublishSection, SourceSection,
};
use crate::engine::{EngineConfig, IntegrityConfig};
use crate::measure::{Readout, SensorNoise, UnitFilter};
use crate::optics::{Lens, FE185C057HA_FOCAL_LENGTH_M, MAX_SENSOR_SIDE_PX, PHX050S_PIXEL_PITCH_M};
use crate::pixel::PixelFormat;
use crate::sensor::SensorGeometry;
use crate::sky::{AtmosParams, ModelKind};
use crate::solver::{Bounds, SolverConfig};
use crate::stokes::{AngleDirection, MosaicLayout};
use crate::sun::Position;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The documented default configuration (the text of `config/skycompass.toml`).
pub const DEFAULT_TOML: &str = include_str!("../config/skycompass.toml");

/// Errors of reading, parsing and checking a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{}: cannot read configuration file: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid TOML or does not match the schema (unknown key, wrong type).
    #[error("{origin}: {message}")]
    Parse {
        /// Where the text came from (a path or a name).
        origin: String,
        /// The parser's message; it names the offending key and its line.
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("{}{detail}", origin_prefix(.origin))]
    Invalid {
        /// Where the configuration came from, when known.
        origin: Option<String>,
        /// The offending key, dotted (`optics.fov_deg`).
        key: String,
        /// What is wrong, starting with the key.
        detail: String,
    },
    /// The calibration file named by `calibration.file` could not be loaded.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
}

fn origin_prefix(origin: &Option<String>) -> String {
    origin
        .as_ref()
        .map(|o| format!("{o}: "))
        .unwrap_or_default()
}

impl ConfigError {
    /// The offending key of an [`ConfigError::Invalid`] error.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { key, .. } => Some(key),
            _ => None,
        }
    }

    fn with_origin(self, o: &str) -> Self {
        match self {
            ConfigError::Invalid {
                origin: None,
                key,
                detail,
            } => ConfigError::Invalid {
                origin: Some(o.to_string()),
                key,
                detail,
            },
            other => other,
        }
    }
}

fn invalid(key: &str, detail: String) -> ConfigError {
    ConfigError::Invalid {
        origin: None,
        key: key.to_string(),
        detail,
    }
}

/// A closed range `[min, max]`.
pub type Range = [f64; 2];

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// `[sensor]`: size and readout of the camera.
    pub sensor: SensorSection,
    /// `[polarizer]`: sense of the polarizer angles.
    pub polarizer: PolarizerSection,
    /// `[lens]`: intrinsics.
    pub lens: LensSection,
    /// `[optics]`: the field of view used.
    pub optics: OpticsSection,
    /// `[mount]`: how the camera sits on the vehicle.
    pub mount: MountSection,
    /// `[solver]`: the fit.
    pub solver: SolverSection,
    /// `[quality]`: unit and solution acceptance.
    pub quality: QualitySection,
    /// `[calibration]`: per-unit sensor calibration.
    pub calibration: CalibrationSection,
    /// `[location]`: a static position, when the sensor does not move far.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub location: Option<LocationSection>,
    /// `[source]`: what feeds the daemon.
    pub source: SourceSection,
    /// `[pipeline]`: the frame queue.
    pub pipeline: PipelineSection,
    /// `[publish]`: NMEA, JSON and metrics outputs.
    pub publish: PublishSection,
    /// `[inputs]`: live position and attitude.
    pub inputs: InputsSection,
    /// `[logging]`: log format.
    pub logging: LoggingSection,
}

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
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pixel_format: Option<String>,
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

impl SensorSection {
    /// The pixel format named by `pixel_format`, if any.
    pub fn pixel_format(&self) -> Result<Option<PixelFormat>, ConfigError> {
        match &self.pixel_format {
            None => Ok(None),
            Some(name) => PixelFormat::from_name(name)
                .map(Some)
                .map_err(|e| invalid("sensor.pixel_format", format!("sensor.pixel_format: {e}"))),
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

/// Which lens model `[lens]` describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LensModel {
    /// Ideal equidistant fisheye r = f·θ: keys `f`, `cx`, `cy`.
    #[default]
    Equidistant,
    /// OpenCV fisheye (Kannala–Brandt): keys `fx`, `fy`, `cx`, `cy`, `k = [k1, k2, k3, k4]`.
    Fisheye,
    /// OpenCV pinhole with radial-tangential distortion: keys `fx`, `fy`, `cx`, `cy`, `k1`,
    /// `k2`, `p1`, `p2`, `k3`.
    Pinhole,
}

impl LensModel {
    /// The name used in the file.
    pub fn name(&self) -> &'static str {
        match self {
            LensModel::Equidistant => "equidistant",
            LensModel::Fisheye => "fisheye",
            LensModel::Pinhole => "pinhole",
        }
    }
}

/// `[lens]`: the model and its intrinsics in raw pixels. Keys of other models are refused;
/// keys left out take the default lens's values (focal lengths f, principal point) or zero
/// (distortion).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LensSection {
    /// The lens model.
    pub model: LensModel,
    /// Equidistant focal length, raw pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f: Option<f64>,
    /// Focal length along u, raw pixels (fisheye, pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fx: Option<f64>,
    /// Focal length along v, raw pixels (fisheye, pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fy: Option<f64>,
    /// Principal point column, raw pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Principal point row, raw pixels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// Kannala–Brandt coefficients `[k1, k2, k3, k4]` (fisheye).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k: Option<[f64; 4]>,
    /// Radial r² coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    /// Radial r⁴ coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    /// First tangential coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p1: Option<f64>,
    /// Second tangential coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p2: Option<f64>,
    /// Radial r⁶ coefficient (pinhole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k3: Option<f64>,
}

impl LensSection {
    /// The section describing `lens` with every key written out.
    pub fn from_lens(lens: &Lens) -> Self {
        let mut s = Self::default();
        match *lens {
            Lens::Equidistant { f, cx, cy } => {
                s.model = LensModel::Equidistant;
                s.f = Some(f);
                s.cx = Some(cx);
                s.cy = Some(cy);
            }
            Lens::Fisheye { fx, fy, cx, cy, k } => {
                s.model = LensModel::Fisheye;
                (s.fx, s.fy, s.cx, s.cy, s.k) = (Some(fx), Some(fy), Some(cx), Some(cy), Some(k));
            }
            Lens::Pinhole {
                fx,
                fy,
                cx,
                cy,
                k1,
                k2,
                p1,
                p2,
                k3,
            } => {
                s.model = LensModel::Pinhole;
                (s.fx, s.fy, s.cx, s.cy) = (Some(fx), Some(fy), Some(cx), Some(cy));
                (s.k1, s.k2, s.p1, s.p2, s.k3) = (Some(k1), Some(k2), Some(p1), Some(p2), Some(k3));
            }
        }
        s
    }

    /// The lens, after checking that only the model's keys are present and its values usable.
    pub fn to_lens(&self) -> Result<Lens, ConfigError> {
        let present: [(&str, bool); 11] = [
            ("f", self.f.is_some()),
            ("fx", self.fx.is_some()),
            ("fy", self.fy.is_some()),
            ("cx", self.cx.is_some()),
            ("cy", self.cy.is_some()),
            ("k", self.k.is_some()),
            ("k1", self.k1.is_some()),
            ("k2", self.k2.is_some()),
            ("p1", self.p1.is_some()),
            ("p2", self.p2.is_some()),
            ("k3", self.k3.is_some()),
        ];
        let allowed: &[&str] = match self.model {
            LensModel::Equidistant => &["f", "cx", "cy"],
            LensModel::Fisheye => &["fx", "fy", "cx", "cy", "k"],
            LensModel::Pinhole => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"],
        };
        if let Some((name, _)) = present
            .iter()
            .find(|(name, set)| *set && !allowed.contains(name))
        {
            return Err(invalid(
                &format!("lens.{name}"),
                format!(
                    "lens.{name}: not a parameter of the {} lens model (its keys: {})",
                    self.model.name(),
                    allowed.join(", ")
                ),
            ));
        }
        let f0 = FE185C057HA_FOCAL_LENGTH_M / PHX050S_PIXEL_PITCH_M;
        let (cx0, cy0) = Lens::default_phx050s_fe185().principal_point();
        let cx = self.cx.unwrap_or(cx0);
        let cy = self.cy.unwrap_or(cy0);
        let fx = self.fx.unwrap_or(f0);
        let fy = self.fy.unwrap_or(f0);
        let lens = match self.model {
            LensModel::Equidistant => Lens::Equidistant {
                f: self.f.unwrap_or(f0),
                cx,
                cy,
            },
            LensModel::Fisheye => Lens::Fisheye {
                fx,
                fy,
                cx,
                cy,
                k: self.k.unwrap_or([0.0; 4]),
            },
            LensModel::Pinhole => Lens::Pinhole {
                fx,
                fy,
                cx,
                cy,
                k1: self.k1.unwrap_or(0.0),
                k2: self.k2.unwrap_or(0.0),
                p1: self.p1.unwrap_or(0.0),
                p2: self.p2.unwrap_or(0.0),
                k3: self.k3.unwrap_or(0.0),
            },
        };
        lens.validate().map_err(|e| {
            let key = match &e {
                crate::optics::OpticsError::InvalidLensParameter { name, .. } => {
                    format!("lens.{}", name.split('[').next().unwrap_or(name))
                }
                _ => "lens".to_string(),
            };
            invalid(&key, format!("{key}: {e}"))
        })?;
        Ok(lens)
    }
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
}

impl Default for QualitySection {
    fn default() -> Self {
        let d = EngineConfig::default();
        Self {
            dop_floor: d.filter.dop_floor,
            dark_floor: d.filter.dark_floor,
            min_units: d.min_units,
            max_residual_deg: d.max_residual_deg,
            ambiguity_min_contrast: d.ambiguity_min_contrast,
            huber_threshold: d.huber_threshold,
            sun_elevation_tolerance_deg: d.integrity.sun_elevation_tolerance_deg,
            min_lit_fraction: d.integrity.min_lit_fraction,
            min_similarity: d.integrity.min_similarity,
            max_residual_chi2: d.integrity.max_residual_chi2,
        }
    }
}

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

impl Config {
    /// Reads, parses and validates a configuration file. A relative `calibration.file` is
    /// resolved against the file's directory.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let cfg = Self::load_unvalidated(path)?;
        cfg.validate()
            .map_err(|e| e.with_origin(&path.display().to_string()))?;
        Ok(cfg)
    }

    /// [`Config::load`] without the validation, for a caller that applies overrides first and
    /// then validates once ([`Config::validate`]).
    pub fn load_unvalidated(path: &Path) -> Result<Config, ConfigError> {
        let text = crate::input_file::read_capped_string(path, crate::input_file::MAX_CONFIG_BYTES)
            .map_err(|source| ConfigError::Read {
                path: path.to_owned(),
                source,
            })?;
        let origin = path.display().to_string();
        let mut cfg = Self::parse_toml(&text, &origin)?;
        let base = path.parent().unwrap_or_else(|| Path::new(""));
        for file in [
            cfg.calibration.file.as_mut(),
            cfg.source.replay.path.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            if file.is_relative() {
                *file = base.join(&*file);
            }
        }
        Ok(cfg)
    }

    /// Parses and validates configuration text; `origin` names it in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let cfg = Self::parse_toml(text, origin)?;
        cfg.validate().map_err(|e| e.with_origin(origin))?;
        Ok(cfg)
    }

    /// Parses configuration text without validating it.
    fn parse_toml(text: &str, origin: &str) -> Result<Config, ConfigError> {
        toml::from_str(text).map_err(|e| {
            let at = match e.span() {
                Some(span) => {
                    let before = text.get(..span.start).unwrap_or(text);
                    let line = before.matches('\n').count() + 1;
                    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
                    format!("line {line}, column {col}: ")
                }
                None => String::new(),
            };
            ConfigError::Parse {
                origin: origin.to_string(),
                message: format!("{at}{}", e.message().trim_end()),
            }
        })
    }

    /// The documented defaults of [`DEFAULT_TOML`].
    pub fn bundled() -> Result<Config, ConfigError> {
        Self::from_toml_str(DEFAULT_TOML, "bundled default configuration")
    }

    /// The configuration as TOML text (keys left at their defaults are written too).
    pub fn to_toml_string(&self) -> Result<String, ConfigError> {
        toml::to_string(self).map_err(|e| ConfigError::Parse {
            origin: "configuration".to_string(),
            message: e.to_string(),
        })
    }

    /// Refuses out-of-range values and inconsistent bounds, naming the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.sensor;
        for (key, v) in [("sensor.width", s.width), ("sensor.height", s.height)] {
            if v == 0 || v % 2 != 0 || v > MAX_SENSOR_SIDE_PX {
                return Err(invalid(
                    key,
                    format!(
                        "{key} = {v}: must be even and in [2, {MAX_SENSOR_SIDE_PX}] raw pixels"
                    ),
                ));
            }
        }
        s.pixel_format()?;

        let lens = self.lens.to_lens()?;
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

        check_in("optics.fov_deg", self.optics.fov_deg, 0.0, 180.0, true)?;
        check_in(
            "mount.yaw_offset_deg",
            self.mount.yaw_offset_deg,
            -360.0,
            360.0,
            false,
        )?;

        let l = &self.lens;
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

        let sv = &self.solver;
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

        let q = &self.quality;
        check_in("quality.dop_floor", q.dop_floor, 0.0, 1.0, false)?;
        check_in("quality.dark_floor", q.dark_floor, 0.0, 1.0, false)?;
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
        check_in(
            "quality.max_residual_chi2",
            q.max_residual_chi2,
            0.0,
            1e9,
            true,
        )?;
        check_in(
            "sensor.full_well_e",
            self.sensor.full_well_e,
            1.0,
            1e9,
            false,
        )?;
        check_in(
            "sensor.read_noise_e",
            self.sensor.read_noise_e,
            0.0,
            1e6,
            false,
        )?;
        check_in("solver.k_prior_sigma", sv.k_prior_sigma, 0.0, 100.0, false)?;

        if let Some(file) = &self.calibration.file {
            if file.as_os_str().is_empty() {
                return Err(invalid(
                    "calibration.file",
                    "calibration.file: is empty (leave the key out for an ideal sensor)"
                        .to_string(),
                ));
            }
        }
        crate::daemon_config::validate(&self.source, &self.pipeline, &self.publish, &self.inputs)
            .map_err(|(key, detail)| invalid(&key, detail))?;
        if let Some(l) = &self.location {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml_str(text, "test.toml")
    }

    fn assert_engine_eq(a: &EngineConfig, b: &EngineConfig) {
        assert_eq!(a.sensor, b.sensor);
        assert_eq!(a.fov_deg, b.fov_deg);
        assert_eq!(a.filter, b.filter);
        assert_eq!(a.min_units, b.min_units);
        assert_eq!(a.max_residual_deg, b.max_residual_deg);
        assert_eq!(a.ambiguity_min_contrast, b.ambiguity_min_contrast);
        assert_eq!(a.solver, b.solver);
    }

    #[test]
    fn defaults_equal_the_engine_defaults() {
        let e = Config::default().engine_config().unwrap();
        assert_engine_eq(&e, &EngineConfig::default());
        let empty = parse("").unwrap();
        assert_eq!(empty, Config::default());
        assert_eq!(Config::default().load_calibration().unwrap(), None);
        assert_eq!(Config::default().position(), None);
    }

    #[test]
    fn bundled_file_equals_the_defaults() {
        let cfg = Config::bundled().unwrap();
        // The bundled file writes every lens key of the default model.
        let expect = Config {
            lens: LensSection::from_lens(&Lens::default_phx050s_fe185()),
            ..Config::default()
        };
        assert_eq!(cfg, expect);
        assert_engine_eq(&cfg.engine_config().unwrap(), &EngineConfig::default());
    }

    #[test]
    fn serialized_config_round_trips() {
        let mut cfg = Config::default();
        cfg.sensor.width = 612;
        cfg.sensor.height = 512;
        cfg.sensor.pixel_format = Some("Mono12".into());
        cfg.lens =
            LensSection::from_lens(&crate::sim::scale_lens(&Lens::default_phx050s_fe185(), 4));
        cfg.location = Some(LocationSection {
            lat: 48.1,
            lon: 11.6,
            alt: 500.0,
        });
        let text = cfg.to_toml_string().unwrap();
        assert_eq!(parse(&text).unwrap(), cfg);
    }

    #[test]
    fn unknown_keys_are_refused_with_their_name() {
        for (text, name) in [
            ("[optics]\nfov = 60.0\n", "fov"),
            ("[sensor]\nwidht = 2448\n", "widht"),
            ("[solver.bounds]\nk3 = [0.5, 2.0]\n", "k3"),
            ("[lens]\nmodel = \"equidistant\"\nfocal = 3.0\n", "focal"),
            ("[weather]\nsunny = true\n", "weather"),
            ("top_level = 1\n", "top_level"),
        ] {
            let msg = parse(text).unwrap_err().to_string();
            assert!(msg.contains(name) && msg.contains("unknown field"), "{msg}");
            assert!(msg.starts_with("test.toml: "), "{msg}");
        }
        assert_eq!(
            parse("[optics]\nfov = 60.0\n").unwrap_err().to_string(),
            "test.toml: line 2, column 1: unknown field `fov`, expected `fov_deg`"
        );
        let msg = parse("[polarizer]\nangle_direction = \"sideways\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("sideways") && msg.contains("counter-clockwise"),
            "{msg}"
        );
        let msg = parse("[solver]\nmodel = \"mie\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("mie") && msg.contains("improved-berry"),
            "{msg}"
        );
    }

    #[test]
    fn range_errors_name_the_key() {
        let cases = [
            (
                "[optics]\nfov_deg = 200.0\n",
                "optics.fov_deg",
                "optics.fov_deg = 200: must be in (0, 180]",
            ),
            (
                "[optics]\nfov_deg = 0.0\n",
                "optics.fov_deg",
                "must be in (0, 180]",
            ),
            (
                "[solver.bounds]\na = [0.5, 0.3]\n",
                "solver.bounds.a",
                "solver.bounds.a: min 0.5 is above max 0.3",
            ),
            (
                "[solver.bounds]\nk1 = [-1.0, 2.0]\n",
                "solver.bounds.k1",
                "solver.bounds.k1: min -1 must be in",
            ),
            (
                "[solver.bounds]\nsun_elevation_deg = [10.0, 95.0]\n",
                "solver.bounds.sun_elevation_deg",
                "max 95",
            ),
            (
                "[sensor]\nwidth = 2447\n",
                "sensor.width",
                "sensor.width = 2447: must be even",
            ),
            (
                "[sensor]\nheight = 0\n",
                "sensor.height",
                "sensor.height = 0",
            ),
            (
                "[sensor]\npixel_format = \"RGB8\"\n",
                "sensor.pixel_format",
                "RGB8",
            ),
            (
                "[quality]\ndop_floor = 1.5\n",
                "quality.dop_floor",
                "quality.dop_floor = 1.5: must be in [0, 1]",
            ),
            (
                "[quality]\nmin_units = 3\n",
                "quality.min_units",
                "quality.min_units = 3",
            ),
            (
                "[quality]\nmax_residual_deg = -1.0\n",
                "quality.max_residual_deg",
                "(0, 90]",
            ),
            (
                "[solver]\nmax_iterations = 0\n",
                "solver.max_iterations",
                "solver.max_iterations = 0",
            ),
            (
                "[solver.search]\nsun_elevations_deg = []\n",
                "solver.search.sun_elevations_deg",
                "at least one",
            ),
            (
                "[mount]\nyaw_offset_deg = nan\n",
                "mount.yaw_offset_deg",
                "NaN",
            ),
            (
                "[location]\nlat = 91.0\nlon = 0.0\n",
                "location.lat",
                "location.lat = 91",
            ),
            (
                "[location]\nlat = 21.3\nlon = 202.2\n",
                "location.lon",
                "write -157.8",
            ),
            (
                "[inputs]\nattitude_max_gap_s = -1.0\n",
                "inputs.attitude_max_gap_s",
                "must be in [0, 10]",
            ),
            (
                "[lens]\nf = -3.0\n",
                "lens.f",
                "lens.f: lens parameter f = -3 must be a positive",
            ),
            (
                "[lens]\nmodel = \"fisheye\"\nk = [0.0, 0.0, inf, 0.0]\n",
                "lens.k",
                "k[2] = inf",
            ),
            (
                "[lens]\nmodel = \"fisheye\"\nk1 = 0.1\n",
                "lens.k1",
                "not a parameter of the fisheye lens model",
            ),
            (
                "[lens]\nmodel = \"pinhole\"\nf = 500.0\n",
                "lens.f",
                "not a parameter of the pinhole",
            ),
            (
                "[lens]\ncx = 5000.0\n",
                "lens.cx",
                "lens.cx = 5000: the principal point must lie on the 2448×2048 sensor",
            ),
            (
                "[calibration]\nfile = \"\"\n",
                "calibration.file",
                "calibration.file: is empty",
            ),
        ];
        for (text, key, want) in cases {
            let err = parse(text).unwrap_err();
            assert_eq!(err.key(), Some(key), "{text}: {err}");
            let msg = err.to_string();
            assert!(msg.contains(want), "{text}: {msg}");
            assert!(msg.starts_with("test.toml: "), "{msg}");
        }
        // validate() alone has no origin.
        let mut cfg = Config::default();
        cfg.optics.fov_deg = 200.0;
        assert_eq!(
            cfg.validate().unwrap_err().to_string(),
            "optics.fov_deg = 200: must be in (0, 180]"
        );
        assert!(cfg.engine_config().is_err());
    }

    #[test]
    fn lens_models_build_their_lens() {
        let cfg = parse(
            "[lens]\nmodel = \"fisheye\"\nfx = 520.0\nfy = 521.0\ncx = 1220.0\ncy = 1020.0\nk = [0.01, -0.002, 0.0, 0.0]\n",
        )
        .unwrap();
        assert_eq!(
            cfg.engine_config().unwrap().sensor.lens,
            Lens::Fisheye {
                fx: 520.0,
                fy: 521.0,
                cx: 1220.0,
                cy: 1020.0,
                k: [0.01, -0.002, 0.0, 0.0]
            }
        );
        let cfg = parse(
            "[lens]\nmodel = \"pinhole\"\nfx = 800.0\nfy = 780.0\ncx = 1200.0\ncy = 1000.0\nk1 = -0.1\np2 = 0.001\n",
        )
        .unwrap();
        assert_eq!(
            cfg.engine_config().unwrap().sensor.lens,
            Lens::Pinhole {
                fx: 800.0,
                fy: 780.0,
                cx: 1200.0,
                cy: 1000.0,
                k1: -0.1,
                k2: 0.0,
                p1: 0.0,
                p2: 0.001,
                k3: 0.0
            }
        );
        for lens in [
            Lens::default_phx050s_fe185(),
            Lens::Fisheye {
                fx: 1.0,
                fy: 2.0,
                cx: 3.0,
                cy: 4.0,
                k: [0.1, 0.2, 0.3, 0.4],
            },
        ] {
            assert_eq!(LensSection::from_lens(&lens).to_lens().unwrap(), lens);
        }
    }

    #[test]
    fn other_sections_reach_the_engine() {
        let cfg = parse(
            "[sensor]\nwidth = 1224\nheight = 1024\nreverse_x = true\n\
             [polarizer]\nangle_direction = \"clockwise\"\n\
             [lens]\ncx = 611.5\ncy = 511.5\n\
             [optics]\nfov_deg = 51.8\n[mount]\nyaw_offset_deg = 90.0\n\
             [solver]\nmodel = \"berry\"\nmax_iterations = 12\nsubsample_units = 500\n\
             [solver.bounds]\na = [0.1, 0.4]\nsun_elevation_deg = [5.0, 80.0]\n\
             [quality]\ndop_floor = 0.05\ndark_floor = 0.02\nmin_units = 50\nmax_residual_deg = 10.0\nambiguity_min_contrast = 0.1\n\
             [location]\nlat = 48.1\nlon = 11.6\n",
        )
        .unwrap();
        let e = cfg.engine_config().unwrap();
        assert_eq!((e.sensor.width, e.sensor.height), (1224, 1024));
        assert_eq!(
            e.sensor.layout,
            MosaicLayout::for_readout(AngleDirection::Clockwise, true, false)
        );
        assert_eq!(
            e.sensor.readout,
            Some(Readout {
                reverse_x: true,
                ..Readout::full(1224, 1024)
            })
        );
        assert_eq!(e.fov_deg, 51.8);
        assert_eq!(e.sensor.mount_yaw_offset_deg, 90.0);
        assert_eq!(e.solver.model, ModelKind::Berry);
        assert_eq!(e.solver.max_iterations, 12);
        assert_eq!(e.solver.subsample_units, 500);
        assert_eq!(e.solver.bounds.a, (0.1, 0.4));
        assert_eq!(e.solver.bounds.beta.1, 80f64.to_radians());
        assert_eq!(e.filter.dop_floor, 0.05);
        assert_eq!(e.filter.dark_floor, 0.02);
        assert_eq!(e.min_units, 50);
        assert_eq!(e.max_residual_deg, 10.0);
        assert_eq!(e.ambiguity_min_contrast, 0.1);
        assert_eq!(
            cfg.position(),
            Some(Position {
                lat: 48.1,
                lon: 11.6,
                alt: 0.0
            })
        );
    }

    #[test]
    fn a_sensor_geometry_written_into_the_file_comes_back() {
        let mut sim = crate::sim::Camera::phx050s(4).sensor;
        sim.mount_yaw_offset_deg = 12.5;
        let mirrored =
            parse("[sensor]\nreverse_y = true\n[polarizer]\nangle_direction = \"clockwise\"\n")
                .unwrap()
                .sensor_geometry()
                .unwrap();
        for g in [sim, mirrored, SensorGeometry::default()] {
            let mut cfg = Config::default();
            cfg.set_sensor_geometry(&g).unwrap();
            assert_eq!(parse(&cfg.to_toml_string().unwrap()).unwrap(), cfg);
            assert_eq!(cfg.sensor_geometry().unwrap(), g);
        }
        assert_eq!(mirrored.layout.e_vector_sign, 1.0);
        let roi = SensorGeometry {
            width: 1200,
            readout: Some(Readout {
                offset_x: 600,
                ..Readout::full(2448, 2048)
            }),
            ..SensorGeometry::default()
        };
        let e = Config::default().set_sensor_geometry(&roi).unwrap_err();
        assert_eq!(e.key(), Some("sensor"), "{e}");
        assert!(e.to_string().contains("region of interest"), "{e}");
        // A mirrored image taken as delivered (the angles' sense mirrored too) is no sensor.
        let delivered = SensorGeometry {
            layout: MosaicLayout::new(AngleDirection::CounterClockwise, true, false),
            ..SensorGeometry::default()
        };
        let e = Config::default()
            .set_sensor_geometry(&delivered)
            .unwrap_err();
        assert_eq!(e.key(), Some("polarizer.angle_direction"), "{e}");
    }

    #[test]
    fn calibration_path_is_relative_to_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut cal = Calibration::default();
        cal.units
            .insert((3, 4), crate::calibration::UnitErrors::NOMINAL);
        cal.save(&dir.path().join("cal.npy")).unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, "[calibration]\nfile = \"cal.npy\"\n").unwrap();
        let cfg = Config::load(&path).unwrap();
        assert_eq!(cfg.calibration.file, Some(dir.path().join("cal.npy")));
        assert_eq!(cfg.load_calibration().unwrap(), Some(cal));

        std::fs::write(&path, "[calibration]\nfile = \"missing.npy\"\n").unwrap();
        let msg = Config::load(&path)
            .unwrap()
            .load_calibration()
            .unwrap_err()
            .to_string();
        assert!(msg.contains("missing.npy"), "{msg}");

        let msg = Config::load(&dir.path().join("nope.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("nope.toml") && msg.contains("cannot read"),
            "{msg}"
        );
    }

    /// The bounds of one numeric key: the smallest and largest accepted value, whether each
    /// end is open (the end itself refused), and other keys that must be set with it.
    struct KeyBounds {
        key: &'static str,
        /// Element of an array value (`[min, max]` ranges, lists).
        index: Option<usize>,
        lo: f64,
        hi: f64,
        open: (bool, bool),
        integer: bool,
        with: &'static [(&'static str, f64)],
    }

    const fn float(key: &'static str, lo: f64, hi: f64, open: (bool, bool)) -> KeyBounds {
        KeyBounds {
            key,
            index: None,
            lo,
            hi,
            open,
            integer: false,
            with: &[],
        }
    }

    const fn int(key: &'static str, lo: f64, hi: f64) -> KeyBounds {
        KeyBounds {
            key,
            index: None,
            lo,
            hi,
            open: (false, false),
            integer: true,
            with: &[],
        }
    }

    const fn at(mut b: KeyBounds, index: usize) -> KeyBounds {
        b.index = Some(index);
        b
    }

    const fn with(mut b: KeyBounds, with: &'static [(&'static str, f64)]) -> KeyBounds {
        b.with = with;
        b
    }

    fn all_key_bounds() -> Vec<KeyBounds> {
        const CLOSED: (bool, bool) = (false, false);
        const OPEN_LO: (bool, bool) = (true, false);
        const OPEN: (bool, bool) = (true, true);
        let units = MAX_UNITS as f64;
        let side = f64::from(MAX_SENSOR_SIDE_PX);
        let mut v = vec![
            // A sensor of 2 pixels needs its principal point on it.
            with(
                int("sensor.width", 2.0, side),
                &[("lens.cx", 0.5), ("lens.cy", 0.5), ("sensor.height", 2.0)],
            ),
            with(
                int("sensor.height", 2.0, side),
                &[("lens.cx", 0.5), ("lens.cy", 0.5), ("sensor.width", 2.0)],
            ),
            float("lens.f", 0.0, MAX_FOCAL_PX, OPEN_LO),
            float("lens.cx", -0.5, 2447.5, CLOSED),
            float("lens.cy", -0.5, 2047.5, CLOSED),
            float("optics.fov_deg", 0.0, 180.0, OPEN_LO),
            float("mount.yaw_offset_deg", -360.0, 360.0, CLOSED),
            int("solver.max_iterations", 1.0, MAX_ITERATIONS as f64),
            int("solver.subsample_units", 1.0, units),
            float("solver.search.chi_step_deg", MIN_CHI_STEP_DEG, 90.0, CLOSED),
            at(
                float("solver.search.sun_elevations_deg", -10.0, 90.0, CLOSED),
                0,
            ),
            float("solver.start.a", 0.0, 10.0, CLOSED),
            float("solver.start.k1", 0.01, 100.0, CLOSED),
            float("solver.start.k2", 0.01, 100.0, CLOSED),
            float("quality.dop_floor", 0.0, 1.0, CLOSED),
            float("quality.dark_floor", 0.0, 1.0, CLOSED),
            int("quality.min_units", 10.0, units),
            float("quality.max_residual_deg", 0.0, 90.0, OPEN_LO),
            float("quality.ambiguity_min_contrast", 0.0, 10.0, CLOSED),
            float("quality.huber_threshold", 0.5, 1e6, CLOSED),
            float("quality.sun_elevation_tolerance_deg", 0.0, 90.0, CLOSED),
            float("quality.min_lit_fraction", 0.0, 1.0, CLOSED),
            float("quality.min_similarity", 0.0, 1.0, CLOSED),
            float("quality.max_residual_chi2", 0.0, 1e9, OPEN_LO),
            float("sensor.full_well_e", 1.0, 1e9, CLOSED),
            float("sensor.read_noise_e", 0.0, 1e6, CLOSED),
            float("solver.k_prior_sigma", 0.0, 100.0, CLOSED),
            float("source.replay.rate_hz", 0.001, 10_000.0, CLOSED),
            float("source.simulator.rate_hz", 0.001, 1000.0, CLOSED),
            int("source.simulator.frames", 1.0, 1000.0),
            int("source.simulator.scale", 1.0, 16.0),
            float("source.simulator.heading_deg", -360.0, 360.0, CLOSED),
            float("source.simulator.heading_step_deg", -180.0, 180.0, CLOSED),
            float("source.camera.exposure_us", 0.0, 1e7, OPEN_LO),
            at(
                float("source.camera.exposure_range_us", 0.0, 50_000.0, OPEN),
                0,
            ),
            at(
                float("source.camera.exposure_range_us", 20.0, 1e7, OPEN_LO),
                1,
            ),
            float("source.camera.auto_exposure_target", 0.05, 1.0, OPEN),
            float("source.camera.gain_db", 0.0, 48.0, CLOSED),
            float("source.camera.frame_rate_hz", 0.0, 1000.0, OPEN_LO),
            int("source.camera.packet_size", 576.0, 16_384.0),
            int(
                "source.camera.packet_delay_ns",
                0.0,
                f64::from(crate::daemon_config::MAX_PACKET_DELAY_NS),
            ),
            int(
                "source.camera.socket_buffer_bytes",
                0.0,
                f64::from(crate::daemon_config::MAX_SOCKET_BUFFER_BYTES),
            ),
            int("source.camera.stream_buffers", 2.0, 64.0),
            float("source.camera.frame_timeout_s", 0.0, 600.0, OPEN_LO),
            at(
                float("source.camera.reconnect_backoff_s", 0.0, 10.0, OPEN_LO),
                0,
            ),
            at(
                float("source.camera.reconnect_backoff_s", 0.5, 3600.0, CLOSED),
                1,
            ),
            int("pipeline.queue_depth", 1.0, 64.0),
            float("publish.stale_after_s", 0.0, 3600.0, OPEN_LO),
            float("inputs.max_age_s", 0.0, 3600.0, OPEN_LO),
            float("inputs.attitude_max_gap_s", 0.0, 10.0, CLOSED),
            with(
                float("location.lat", -90.0, 90.0, CLOSED),
                &[("location.lon", 0.0)],
            ),
            with(
                float("location.lon", -180.0, 180.0, CLOSED),
                &[("location.lat", 0.0)],
            ),
            with(
                float("location.alt", -1000.0, 100_000.0, CLOSED),
                &[("location.lat", 0.0), ("location.lon", 0.0)],
            ),
        ];
        for (key, lo, hi) in [
            ("solver.bounds.a", 0.0, 10.0),
            ("solver.bounds.k1", 0.01, 100.0),
            ("solver.bounds.k2", 0.01, 100.0),
            ("solver.bounds.sun_elevation_deg", -10.0, 90.0),
        ] {
            // Each end of a range may reach its limit; the other end stays where it is.
            let (d_lo, d_hi) = match key {
                "solver.bounds.a" => (0.0, 0.6),
                "solver.bounds.sun_elevation_deg" => (0.0, 88.0),
                _ => (0.5, 2.0),
            };
            v.push(at(float(key, lo, d_hi, CLOSED), 0));
            v.push(at(float(key, d_lo, hi, CLOSED), 1));
        }
        v
    }

    /// Sets the dotted `key` (creating tables on the way) to `value`, or its `index`-th element.
    fn set_key(root: &mut toml::Table, key: &str, index: Option<usize>, value: toml::Value) {
        let mut parts: Vec<&str> = key.split('.').collect();
        let last = parts.pop().unwrap();
        let mut t = root;
        for p in parts {
            t = t
                .entry(p)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap();
        }
        match index {
            None => {
                t.insert(last.to_string(), value);
            }
            Some(i) => {
                let arr = t.get_mut(last).and_then(|v| v.as_array_mut()).unwrap();
                arr[i] = value;
            }
        }
    }

    fn number(v: f64, integer: bool) -> toml::Value {
        if integer {
            toml::Value::Integer(v as i64)
        } else {
            toml::Value::Float(v)
        }
    }

    /// Numeric keys of a TOML table, dotted, with arrays of numbers counted once.
    fn numeric_keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(sub) => numeric_keys(sub, &key, out),
                toml::Value::Integer(_) | toml::Value::Float(_) => out.push(key),
                toml::Value::Array(a)
                    if a.iter()
                        .any(|e| matches!(e, toml::Value::Integer(_) | toml::Value::Float(_))) =>
                {
                    out.push(key)
                }
                _ => {}
            }
        }
    }

    #[test]
    fn every_numeric_key_is_accepted_at_its_bounds_and_refused_past_them() {
        let bundled: toml::Table = DEFAULT_TOML.parse().unwrap();
        let specs = all_key_bounds();
        // Every numeric key of the documented file has its bounds here (the commented
        // [location] keys are listed too).
        let mut keys = Vec::new();
        numeric_keys(&bundled, "", &mut keys);
        // `seed` takes any u64 (the file format cannot write past i64::MAX anyway).
        keys.retain(|k| k != "source.simulator.seed");
        for k in &keys {
            assert!(
                specs.iter().any(|s| s.key == k),
                "{k} has no bounds in the test"
            );
        }
        let try_value = |spec: &KeyBounds, v: f64| {
            let mut t = bundled.clone();
            for &(k, w) in spec.with {
                let integer = matches!(k, "sensor.width" | "sensor.height");
                set_key(&mut t, k, None, number(w, integer));
            }
            set_key(&mut t, spec.key, spec.index, number(v, spec.integer));
            Config::from_toml_str(&t.to_string(), "walk.toml")
        };
        for spec in &specs {
            let step = |end: f64| {
                if !spec.integer {
                    (end.abs() * 1e-6).max(1e-9)
                } else if spec.key.starts_with("sensor.") {
                    // Sensor sides move in whole polarizer units.
                    2.0
                } else {
                    1.0
                }
            };
            let (lo_in, lo_out) = if spec.open.0 {
                (spec.lo + step(spec.lo), spec.lo)
            } else {
                (spec.lo, spec.lo - step(spec.lo))
            };
            let (hi_in, hi_out) = if spec.open.1 {
                (spec.hi - step(spec.hi), spec.hi)
            } else {
                (spec.hi, spec.hi + step(spec.hi))
            };
            for v in [lo_in, hi_in] {
                if let Err(e) = try_value(spec, v) {
                    panic!("{}[{:?}] = {v} refused: {e}", spec.key, spec.index);
                }
            }
            for v in [lo_out, hi_out] {
                match try_value(spec, v) {
                    Ok(_) => panic!("{}[{:?}] = {v} accepted", spec.key, spec.index),
                    // Past an unsigned key's zero the file cannot even be parsed.
                    Err(ConfigError::Parse { message, .. }) => {
                        assert!(v < 0.0 && spec.integer, "{}: {message}", spec.key)
                    }
                    Err(e) => assert_eq!(e.key(), Some(spec.key), "{}: {e}", spec.key),
                }
            }
            // Not a number is refused too.
            if !spec.integer {
                assert!(try_value(spec, f64::NAN).is_err(), "{} = nan", spec.key);
            }
        }
        // The special values.
        for text in [
            "[source.simulator]\nrate_hz = 0.0\n",
            "[source.camera]\npacket_size = 0\n",
        ] {
            parse(text).unwrap();
        }
        for (text, key) in [
            ("[solver.search]\nsun_elevations_deg = []\n", "solver.search.sun_elevations_deg"),
            (
                "[solver.search]\nsun_elevations_deg = [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]\n",
                "solver.search.sun_elevations_deg",
            ),
            ("[source.camera]\nroi = [0, 0, 16386, 2]\n", "source.camera.roi"),
            ("[publish]\nnmea_udp = [\"127.0.0.1:0\"]\n", "publish.nmea_udp[0]"),
        ] {
            let e = parse(text).unwrap_err();
            assert_eq!(e.key(), Some(key), "{text}: {e}");
        }
        // Accepted extremes still convert without panicking where durations are made.
        let max =
            parse("[inputs]\nmax_age_s = 3600.0\n[publish]\nstale_after_s = 3600.0\n").unwrap();
        let _ = std::time::Duration::from_secs_f64(max.inputs.max_age_s);
        let _ = std::time::Duration::from_secs_f64(max.publish.stale_after_s);
        let _ = std::time::Duration::from_secs_f64(1.0 / crate::daemon_config::MIN_RATE_HZ);
    }
}
