//! Angle helpers shared by every stage: degree/radian conversion and the wrapping rules
//! for directional (mod 360°) and axial (mod 180°) angles.

use std::f64::consts::{PI, TAU};

/// Wraps an angle in degrees to [0, 360).
pub fn wrap_360(deg: f64) -> f64 {
    let w = deg.rem_euclid(360.0);
    if w >= 360.0 {
        0.0
    } else {
        w
    }
}

/// Wraps an angle in degrees to (−180, 180].
pub fn wrap_180(deg: f64) -> f64 {
    let w = wrap_360(deg);
    if w > 180.0 {
        w - 360.0
    } else {
        w
    }
}

/// Wraps an axial angle difference in degrees to (−90, 90]: AOP is defined modulo 180°.
pub fn wrap_axial_deg(deg: f64) -> f64 {
    let w = deg.rem_euclid(180.0);
    if w > 90.0 {
        w - 180.0
    } else {
        w
    }
}

/// Wraps an angle in radians to (−π, π].
pub fn wrap_pi(rad: f64) -> f64 {
    let w = rad.rem_euclid(TAU);
    if w > PI {
        w - TAU
    } else {
        w
    }
}

/// Wraps an axial angle difference in radians to (−π/2, π/2].
pub fn wrap_axial(rad: f64) -> f64 {
    let w = rad.rem_euclid(PI);
    if w > PI / 2.0 {
        w - PI
    } else {
        w
    }
}

/// Signed difference a − b of two headings in degrees, in (−180, 180].
pub fn heading_diff_deg(a: f64, b: f64) -> f64 {
    wrap_180(a - b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps() {
        assert_eq!(wrap_360(-10.0), 350.0);
        assert_eq!(wrap_360(720.0), 0.0);
        assert_eq!(wrap_180(190.0), -170.0);
        assert_eq!(wrap_180(180.0), 180.0);
        assert_eq!(wrap_axial_deg(100.0), -80.0);
        assert_eq!(wrap_axial_deg(-90.0), 90.0);
        assert!((wrap_axial(3.0 * PI / 4.0) + PI / 4.0).abs() < 1e-15);
        assert!((wrap_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert_eq!(heading_diff_deg(1.0, 359.0), 2.0);
        assert_eq!(wrap_360(-1e-18), 0.0);
    }
}
