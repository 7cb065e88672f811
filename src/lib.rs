//! skycompass: heading from skylight polarization.
//!
//! A fisheye polarization camera looks at the sky; the angle-of-polarization pattern, fitted
//! with the improved Berry model, gives the sun's bearing relative to the camera, and the sun's
//! computed position turns that into a true heading. The modules follow the data, in layers
//! that only look down:
//!
//! 1. The numerical core, without I/O: [`pixel`] (raw mosaic formats) → [`stokes`]
//!    (polarization units, Stokes) → [`calibration`] (per-unit sensor errors; its [`fit`]
//!    the offline field calibration) → [`optics`] (lens, per-unit view directions) →
//!    [`measure`] (a frame's usable units) → [`sky`] (polarization models) → [`solver`] (the
//!    fit) → [`engine`] (heading); [`sensor`] the sensor geometry that the engine, the
//!    calibration and the simulator share. [`geometry`] holds the conventions under all of them:
//!    angles, coordinate frames, the solar position and the attitude reference.
//! 2. [`formats`]: the files and sentences — `.npy`, frame image files, NMEA 0183, MCAP
//!    recordings.
//! 3. The service: frame sources behind one trait ([`source`]), the daemon's pipeline, frame
//!    solver, live inputs, metrics and wiring ([`service`]), and the publishers ([`publish`]).
//!
//! Beside them: [`sim`] the simulator, [`evaluate`] the paper's evaluation, [`figures`] its
//! pictures, [`config`] the TOML configuration (its daemon sections also as [`daemon_config`]). The numerical core
//! imports no tokio, no socket and nothing of the service side; `tests/layers.rs` enforces it.
//!
//! [`fit`]: calibration::fit

pub mod calibration;
pub mod config;
pub mod engine;
pub mod error_text;
pub mod evaluate;
pub mod figures;
pub mod formats;
pub mod geometry;
pub mod measure;
pub mod optics;
pub mod parallel;
pub mod pixel;
pub mod publish;
pub mod sensor;
pub mod service;
pub mod sim;
pub mod sky;
pub mod solver;
pub mod source;
pub mod stokes;

// The modules of the layer folders are also reachable from the crate root, so that paths such
// as `skycompass::npy` or `skycompass::sun` stay short.
pub use calibration::fit as calibrate;
pub use config::daemon as daemon_config;
pub use formats::{frame_file, input_file, nmea, npy, recording};
pub use geometry::coordinates as frames;
pub use geometry::{angles, attitude, sun};
pub use service::inputs as position;
pub use service::{daemon, frame_solver, metrics, pipeline};
