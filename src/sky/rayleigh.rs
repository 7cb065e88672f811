//! The single-scattering Rayleigh sky: the E-vector is perpendicular to the plane of the sun
//! and the view direction (E ∝ d × s).

use crate::geometry::coordinates::{tangent_to_zeta, C64};
use nalgebra::Vector3;

/// Rayleigh field in the ζ-plane at direction `d` (unit) for the sun direction `s` (unit): a
/// complex number whose argument is the doubled E-vector angle and whose modulus is
/// sin²γ/(1 + cos²γ), γ the scattering angle.
pub fn rayleigh_field(d: &Vector3<f64>, s: &Vector3<f64>) -> C64 {
    let e = d.cross(s);
    let t = tangent_to_zeta(d, &e);
    let sq = t * t;
    let n = sq.norm();
    let cos_g = d.dot(s).clamp(-1.0, 1.0);
    let dop = (1.0 - cos_g * cos_g) / (1.0 + cos_g * cos_g);
    if n <= 0.0 {
        C64::new(0.0, 0.0)
    } else {
        sq * (dop / n)
    }
}

/// Rayleigh AOP (ζ-plane, radians in (−π/2, π/2]) and DOP (for a maximum DOP of one).
pub fn rayleigh_aop_dop(d: &Vector3<f64>, s: &Vector3<f64>) -> (f64, f64) {
    let w = rayleigh_field(d, s);
    (crate::geometry::angles::wrap_axial(w.arg() * 0.5), w.norm())
}
