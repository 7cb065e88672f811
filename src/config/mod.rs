//! The TOML configuration file: the engine's sections (sensor, polarizer, lens, optics, mount,
//! solver, quality thresholds, calibration file, an optional static location: [`engine`],
//! [`lens`]) and the daemon's (source, pipeline, publishers, live inputs, logging: [`daemon`];
//! `[publish.ros2]`: [`ros2`]).
//!
//! The file is parsed once, into types: addresses, times, pixel formats and the NMEA talker are
//! read into theirs as the file is read (`typed`), and a value that does not parse is refused
//! naming its key and line. Every section and key has a default, the section's `Default`, which
//! the runtime settings are built from ([`Config::engine_config`], [`Config::publish_config`]).
//! Unknown keys are refused, and [`Config::validate`] refuses out-of-range values naming the
//! key. The documented default file is `config/skycompass.toml` in the source tree
//! ([`DEFAULT_TOML`]).
//!
//! Ranges are written as two-element arrays `[min, max]`; angles are in degrees, lens
//! intrinsics in raw pixels of the sensor.

pub mod daemon;
pub mod engine;
pub mod lens;
pub mod mask;
pub mod ros2;
#[cfg(test)]
mod tests;
mod typed;

pub use daemon::*;
pub use engine::*;
pub use lens::*;
pub use mask::MaskSection;
pub use ros2::{Ros2Reliability, Ros2Section};

use crate::calibration::CalibrationError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The documented default configuration (the text of `config/skycompass.toml`).
pub const DEFAULT_TOML: &str = include_str!("../../config/skycompass.toml");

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

pub(crate) fn invalid(key: &str, detail: String) -> ConfigError {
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
    /// `[sun_disc]`: the sun disc as a measurement.
    pub sun_disc: SunDiscSection,
    /// `[tracking]`: how the fit follows the sky from frame to frame.
    pub tracking: TrackingSection,
    /// `[calibration]`: per-unit sensor calibration.
    pub calibration: CalibrationSection,
    /// `[mask]`: the vehicle's own parts in view.
    pub mask: MaskSection,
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
            cfg.mask.file.as_mut(),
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
        engine::validate(self)?;
        daemon::validate(&self.source, &self.pipeline, &self.publish, &self.inputs)?;
        engine::validate_location(self.location.as_ref())
    }
}
