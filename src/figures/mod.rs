//! Figures drawn with `plotters`: the evaluation's heading error ([`heading`]) and AOP pictures
//! (the paper's Fig. 6, [`aop`]), the calibration maps ([`calibration_maps`]), and the sky-image
//! renderer they share with the live view ([`sky`], [`live`]).
//!
//! Everything is rendered in memory — a PNG as an [`image::RgbImage`], an SVG as a string —
//! with the DejaVu Sans font embedded in the binary, so no system font is looked up; writing
//! the files is the caller's.

pub mod aop;
pub mod calibration_maps;
mod canvas;
pub mod heading;
pub mod live;
pub mod sky;

pub use canvas::{FigureError, Rendered};

/// The colour-blind-safe palette of Okabe and Ito (2008), without its black, which the axes
/// and the zero line use: orange, sky blue, bluish green, yellow, blue, vermillion, reddish
/// purple.
pub const OKABE_ITO: [[u8; 3]; 7] = [
    [230, 159, 0],
    [86, 180, 233],
    [0, 158, 115],
    [240, 228, 66],
    [0, 114, 178],
    [213, 94, 0],
    [204, 121, 167],
];
