//! Coordinate frames (DESIGN.md §1, §2, §7): the camera frame C, the levelled frame L, the
//! stereographic coordinate ζ, the sun direction, the relation between the sun's angle χ in the
//! ζ-plane, the relative sun bearing δ and the heading H, and the transfer of an axial E-vector
//! sample between frames.
//!
//! Camera frame C is the OpenCV frame (x along +u, y along +v, z along the optical axis, toward
//! the sky). For a level camera, the image's up direction (−v) is the camera's forward axis; a
//! mounting yaw offset turns the vehicle's forward axis clockwise from it.

use nalgebra::{Complex, Matrix3, Vector3};

/// Complex number type used for the ζ-plane.
pub type C64 = Complex<f64>;

/// Stereographic coordinate ζ = (d_x + i·d_y)/(1 + d_z) of a unit direction (DESIGN.md §2).
/// The zenith maps to 0, the horizon to the unit circle. Returns `None` at the nadir.
#[inline]
pub fn stereo(d: &Vector3<f64>) -> Option<C64> {
    let den = 1.0 + d.z;
    if den <= 1e-12 {
        return None;
    }
    Some(C64::new(d.x / den, d.y / den))
}

/// Unit direction of a stereographic coordinate (inverse of [`stereo`]).
#[inline]
pub fn inverse_stereo(z: C64) -> Vector3<f64> {
    let s = 1.0 + z.norm_sqr();
    Vector3::new(2.0 * z.re / s, 2.0 * z.im / s, (2.0 - s) / s)
}

/// The ζ-plane direction (unnormalised complex number) of a 3-D tangent vector `t` at unit
/// direction `d`: the differential of the stereographic map.
#[inline]
pub fn tangent_to_zeta(d: &Vector3<f64>, t: &Vector3<f64>) -> C64 {
    let den = 1.0 + d.z;
    C64::new(t.x, t.y) / den - C64::new(d.x, d.y) * (t.z / (den * den))
}

/// The 3-D tangent vector at ζ of the ζ-plane direction `dz` (inverse of [`tangent_to_zeta`],
/// up to the positive conformal scale factor).
#[inline]
pub fn zeta_to_tangent(z: C64, dz: C64) -> Vector3<f64> {
    let (x, y) = (z.re, z.im);
    let s = 1.0 + x * x + y * y;
    let s2 = s * s;
    let a = 2.0 / s;
    let col_x = Vector3::new(a - 4.0 * x * x / s2, -4.0 * x * y / s2, -4.0 * x / s2);
    let col_y = Vector3::new(-4.0 * x * y / s2, a - 4.0 * y * y / s2, -4.0 * y / s2);
    col_x * dz.re + col_y * dz.im
}

/// Half-angle of a doubled-angle unit complex number: returns e^{iψ} for e^{2iψ} (the sign is
/// arbitrary, as befits an axial quantity).
#[inline]
pub fn half_angle(m: C64) -> C64 {
    let c = ((1.0 + m.re) * 0.5).max(0.0).sqrt();
    let s = ((1.0 - m.re) * 0.5).max(0.0).sqrt();
    C64::new(c, if m.im < 0.0 { -s } else { s })
}

/// Doubled-angle unit complex number e^{2iψ} of a (nonzero) direction e^{iψ}·r.
#[inline]
pub fn doubled_unit(dir: C64) -> Option<C64> {
    let sq = dir * dir;
    let n = sq.norm();
    if n <= 0.0 || !n.is_finite() {
        None
    } else {
        Some(sq / n)
    }
}

/// Transfers an axial ζ-plane sample (unit direction `d` in frame F, doubled angle `m` in F's
/// ζ-plane) through the rotation `r` (G ← F). Returns the direction and doubled angle in G, or
/// `None` when either end lies at a nadir.
pub fn transfer_axial(r: &Matrix3<f64>, d: &Vector3<f64>, m: C64) -> Option<(Vector3<f64>, C64)> {
    let z = stereo(d)?;
    let t = zeta_to_tangent(z, half_angle(m));
    let d2 = r * d;
    let t2 = r * t;
    if 1.0 + d2.z <= 1e-12 {
        return None;
    }
    let m2 = doubled_unit(tangent_to_zeta(&d2, &t2))?;
    Some((d2, m2))
}

/// Sun direction in the levelled camera frame for a sun at elevation β (radians) and relative
/// bearing δ (radians, clockwise from the image's up direction): DESIGN.md §1.
#[inline]
pub fn sun_direction(bearing: f64, elevation: f64) -> Vector3<f64> {
    let (sd, cd) = bearing.sin_cos();
    let (sb, cb) = elevation.sin_cos();
    Vector3::new(-cb * sd, -cb * cd, sb)
}

/// The sun's ζ-plane angle χ for a relative bearing δ (radians): χ = −π/2 − δ.
#[inline]
pub fn chi_from_bearing(bearing: f64) -> f64 {
    crate::geometry::angles::wrap_pi(-std::f64::consts::FRAC_PI_2 - bearing)
}

/// The relative bearing δ (radians, clockwise from image up) for a ζ-plane angle χ:
/// δ = atan2(−cos χ, −sin χ).
#[inline]
pub fn bearing_from_chi(chi: f64) -> f64 {
    (-chi.cos()).atan2(-chi.sin())
}

/// Roll and pitch of the vehicle (aerospace convention: body axes forward-right-down, pitch
/// positive nose up, roll positive right side down), in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Tilt {
    /// Roll angle in degrees, positive right side down.
    pub roll_deg: f64,
    /// Pitch angle in degrees, positive nose up.
    pub pitch_deg: f64,
}

impl Tilt {
    /// True when both angles are exactly zero.
    pub fn is_level(&self) -> bool {
        self.roll_deg == 0.0 && self.pitch_deg == 0.0
    }
}

/// Rotation L ← C taking directions from the camera frame into the levelled camera frame (the
/// camera frame the vehicle would have if it were level at the same heading), for a mount yaw
/// offset (degrees, vehicle forward clockwise from the image's up direction) and a tilt.
pub fn levelling_rotation(mount_yaw_offset_deg: f64, tilt: Tilt) -> Matrix3<f64> {
    let (sy, cy) = mount_yaw_offset_deg.to_radians().sin_cos();
    // Vehicle forward, starboard and down axes expressed in the camera frame. Image up (−y)
    // turned clockwise (seen from above) by 90° is −x for a camera looking up.
    let fwd = Vector3::new(-sy, -cy, 0.0);
    let stbd = Vector3::new(-cy, sy, 0.0);
    let down = Vector3::new(0.0, 0.0, -1.0);
    let b = Matrix3::from_columns(&[fwd, stbd, down]);
    let (sp, cp) = tilt.pitch_deg.to_radians().sin_cos();
    let (sr, cr) = tilt.roll_deg.to_radians().sin_cos();
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    b * ry * rx * b.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
    }

    #[test]
    fn worked_example_sun_vectors() {
        // DESIGN.md §9: (α☉, β☉, H) → s_C.
        let rows = [
            (90.0, 30.0, 0.0, [-0.86603, 0.0, 0.5]),
            (90.0, 30.0, 30.0, [-0.75, -0.43301, 0.5]),
            (200.0, 55.0, 300.0, [0.56486, 0.09960, 0.81915]),
        ];
        for (az, el, h, s) in rows {
            let v = sun_direction(f64::to_radians(az - h), f64::to_radians(el));
            for k in 0..3 {
                close(v[k], s[k], 1e-5);
            }
        }
    }

    #[test]
    fn chi_bearing_round_trip() {
        for k in 0..72 {
            let delta = (k as f64 * 5.0 - 180.0).to_radians() + 0.01;
            let s = sun_direction(delta, 0.4);
            let chi = s.y.atan2(s.x);
            close(
                crate::geometry::angles::wrap_pi(chi_from_bearing(delta) - chi),
                0.0,
                1e-12,
            );
            close(
                crate::geometry::angles::wrap_pi(bearing_from_chi(chi) - delta),
                0.0,
                1e-12,
            );
        }
    }

    #[test]
    fn stereo_round_trip_and_radius() {
        let d = Vector3::new(0.3, -0.4, 0.5).normalize();
        let z = stereo(&d).unwrap();
        let th = d.z.acos();
        close(z.norm(), (th / 2.0).tan(), 1e-14);
        let back = inverse_stereo(z);
        close((back - d).norm(), 0.0, 1e-14);
    }

    #[test]
    fn tangent_maps_are_inverse_in_direction() {
        let z = C64::new(0.2, -0.35);
        let d = inverse_stereo(z);
        for k in 0..12 {
            let dir = C64::from_polar(1.0, k as f64 * 0.5);
            let t = zeta_to_tangent(z, dir);
            close(t.dot(&d), 0.0, 1e-14);
            let back = tangent_to_zeta(&d, &t);
            close(
                crate::geometry::angles::wrap_pi(back.arg() - dir.arg()),
                0.0,
                1e-12,
            );
        }
    }

    #[test]
    fn level_rotation_is_identity_and_tilt_is_a_rotation() {
        let r = levelling_rotation(0.0, Tilt::default());
        close((r - Matrix3::identity()).norm(), 0.0, 1e-15);
        let r = levelling_rotation(
            17.0,
            Tilt {
                roll_deg: 5.0,
                pitch_deg: -8.0,
            },
        );
        close((r * r.transpose() - Matrix3::identity()).norm(), 0.0, 1e-14);
        close(r.determinant(), 1.0, 1e-14);
        // Nose up by 10°: the camera's optical axis tilts toward the vehicle's rear in the
        // levelled frame; image up (forward) is −y, so the axis moves toward +y.
        let r = levelling_rotation(
            0.0,
            Tilt {
                roll_deg: 0.0,
                pitch_deg: 10.0,
            },
        );
        let axis = r * Vector3::z();
        close(axis.y, 10f64.to_radians().sin(), 1e-14);
        close(axis.x, 0.0, 1e-14);
        // Right side down by 10°: the optical axis leans to starboard (−x in C).
        let r = levelling_rotation(
            0.0,
            Tilt {
                roll_deg: 10.0,
                pitch_deg: 0.0,
            },
        );
        let axis = r * Vector3::z();
        close(axis.x, -10f64.to_radians().sin(), 1e-14);
    }

    #[test]
    fn transfer_preserves_the_physical_e_vector() {
        let r = levelling_rotation(
            30.0,
            Tilt {
                roll_deg: 7.0,
                pitch_deg: 4.0,
            },
        );
        let d = Vector3::new(0.2, 0.1, 0.9).normalize();
        // An E-vector perpendicular to d and to a fixed vector s: it must stay perpendicular to
        // R·s after transfer.
        let s = Vector3::new(-0.5, 0.3, 0.6).normalize();
        let e = d.cross(&s);
        let m = doubled_unit(tangent_to_zeta(&d, &e)).unwrap();
        let (d2, m2) = transfer_axial(&r, &d, m).unwrap();
        let e2 = d2.cross(&(r * s));
        let m_expect = doubled_unit(tangent_to_zeta(&d2, &e2)).unwrap();
        close((m2 - m_expect).norm(), 0.0, 1e-12);
    }
}
