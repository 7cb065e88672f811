//! The physical conventions every stage shares (DESIGN.md §1, §2, §7): angle wrapping
//! ([`angles`]), the coordinate frames — camera frame C, levelled frame L, the stereographic
//! coordinate ζ and the tilt between them ([`coordinates`]) — the solar position ([`sun`]) and
//! the attitude reference at a frame's capture time ([`attitude`]).
//!
//! Pure functions and plain data, without I/O, at the bottom of the numerical core.

pub mod angles;
pub mod attitude;
pub mod coordinates;
pub mod sun;
