//! File and wire formats, without knowledge of the heading: NumPy `.npy` arrays ([`npy`], the
//! calibration file), raw mosaics as image files ([`frame_file`]), NMEA 0183 sentences in and
//! out ([`nmea`]), MCAP recordings with ROS 2 messages ([`recording`]) and the safe opening of
//! input files that all of them read through ([`input_file`]).
//!
//! Encoding and decoding live here so that the numerical core receives typed values and never
//! parses bytes; the sockets and threads that carry them are in [`crate::service`] and
//! [`crate::publish`].

pub mod frame_file;
pub mod input_file;
pub mod nmea;
pub mod npy;
pub mod recording;
