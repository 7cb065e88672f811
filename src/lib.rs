//! skycompass: heading from skylight polarization.
//!
//! A fisheye polarization camera looks at the sky; the angle-of-polarization pattern, fitted
//! with the improved Berry model, gives the sun's bearing relative to the camera, and the sun's
//! computed position turns that into a true heading. The modules follow the data:
//!
//! [`pixel`] (raw mosaic formats) → [`stokes`] (polarization units, Stokes) → [`calibration`]
//! (per-unit sensor errors) → [`optics`] (lens, per-unit view directions) → [`measure`]
//! (a frame's usable units) → [`sky`] (polarization models) → [`solver`] (the fit) →
//! [`engine`] (heading). [`frames`] and [`angles`] hold the conventions, [`attitude`] the
//! attitude reference at a frame's capture time, [`sun`] the solar
//! position, [`sim`] the simulator, [`frame_file`] and [`npy`] the file formats.

pub mod angles;
pub mod attitude;
pub mod calibrate;
pub mod calibration;
pub mod config;
pub mod daemon;
pub mod daemon_config;
pub mod engine;
pub mod evaluate;
pub mod figures;
pub mod frame_file;
pub mod frame_solver;
pub mod frames;
pub mod input_file;
pub mod measure;
pub mod metrics;
pub mod nmea;
pub mod npy;
pub mod optics;
pub mod pipeline;
pub mod pixel;
pub mod position;
pub mod publish;
pub mod recording;
pub mod sensor;
pub mod sim;
pub mod sky;
pub mod solver;
pub mod source;
pub mod stokes;
pub mod sun;
