//! The half-turn evidence from brightness: which half of the sky along the fitted meridian is
//! brighter, and how much of a frame is lit at all.

use crate::measure::Measurement;
use crate::pixel::RawFrame;

/// Brightness regression of s0 on the coordinate along the solar meridian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SunSide {
    /// Relative contrast: brightness change across the FOV along the meridian toward the
    /// assumed sun, divided by the mean brightness. Positive: the assumed half is brighter.
    pub contrast: f64,
    /// t statistic of the slope.
    pub t: f64,
}

/// Every how many brightness samples the half-turn regression reads: at full resolution about
/// 30,000 samples, far more than the brightness gradient needs.
const SUN_SIDE_STRIDE: usize = 4;

/// Which half of the sky is brighter, along the direction χ.
pub fn sun_side(m: &Measurement, chi: f64) -> SunSide {
    let (s, c) = chi.sin_cos();
    let all = m.bright_s0.len();
    let stride = if all >= 4000 { SUN_SIDE_STRIDE } else { 1 };
    let n = all.div_ceil(stride);
    if n < 3 {
        return SunSide {
            contrast: 0.0,
            t: 0.0,
        };
    }
    let (mut su, mut suu, mut ss, mut sss, mut sus) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in (0..all).step_by(stride) {
        let u = m.bright_x[i] * c + m.bright_y[i] * s;
        let b = m.bright_s0[i];
        su += u;
        suu += u * u;
        ss += b;
        sss += b * b;
        sus += u * b;
    }
    let nf = n as f64;
    let sxx = suu - su * su / nf;
    let sxy = sus - su * ss / nf;
    let syy = sss - ss * ss / nf;
    let mean = ss / nf;
    if sxx <= 0.0 || mean <= 0.0 {
        return SunSide {
            contrast: 0.0,
            t: 0.0,
        };
    }
    let slope = sxy / sxx;
    let resid = ((syy - slope * sxy) / (nf - 2.0)).max(1e-300);
    let t = slope / (resid / sxx).sqrt();
    // Brightness change over ±1 standard deviation of the coordinate, relative to the mean.
    let contrast = 2.0 * slope * (sxx / nf).sqrt() / mean;
    SunSide { contrast, t }
}

/// Share of a frame's units (sampled on a grid of about 48 × 48) whose intensity is above
/// `dark_floor` (full scale).
pub(super) fn frame_lit_fraction(frame: &RawFrame<'_>, dark_floor: f64) -> f64 {
    let (rows, cols) = (frame.unit_rows(), frame.unit_cols());
    if rows == 0 || cols == 0 {
        return 0.0;
    }
    let max = f64::from(frame.format().max_value());
    let (sr, sc) = ((rows / 48).max(1), (cols / 48).max(1));
    let (mut lit, mut all) = (0usize, 0usize);
    for r in (0..rows).step_by(sr as usize) {
        for c in (0..cols).step_by(sc as usize) {
            let q = frame.unit(r, c);
            let s0 = q.iter().map(|&v| f64::from(v)).sum::<f64>() * 0.5 / max;
            all += 1;
            if s0 >= dark_floor {
                lit += 1;
            }
        }
    }
    lit as f64 / all as f64
}
