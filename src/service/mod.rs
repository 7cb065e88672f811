//! The daemon around the numerical core: the frame [`pipeline`] between the acquisition and
//! the processing thread, the [`frame_solver`] that turns frames into headings for `run` and
//! `record`, the live position and attitude [`inputs`], the process [`metrics`] and the
//! [`daemon`] that wires sources, engine and publishers together in one place.
//!
//! Threads, sockets and tokio live here and in [`crate::publish`] and [`crate::source`];
//! nothing in the numerical core depends on this module (`tests/layers.rs` checks it).

pub mod daemon;
pub mod frame_solver;
pub mod inputs;
pub mod metrics;
pub mod pipeline;
