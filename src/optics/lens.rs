//! Lens models: projection of camera-frame directions to raw sensor pixels and
//! the inverse (unprojection).
//!
//! All models share the OpenCV camera frame and raw-pixel coordinates of the
//! full sensor (see the parent module). Inverses are iterative where needed and
//! always check convergence; directions that a model cannot image (behind a
//! pinhole, past the fold of a distortion polynomial, non-finite) project to
//! `None` instead of a wrong pixel.

use std::f64::consts::PI;

use nalgebra::Vector3;

use super::OpticsError;

/// Focal length of the Fujinon FE185C057HA-1 fisheye, in metres.
pub const FE185C057HA_FOCAL_LENGTH_M: f64 = 1.8e-3;

/// Raw pixel pitch of the LUCID PHX050S-P (Sony IMX250MZR), in metres.
pub const PHX050S_PIXEL_PITCH_M: f64 = 3.45e-6;

/// Iteration cap for the inverses.
const MAX_ITERATIONS: u32 = 100;

/// A camera lens model (intrinsics in raw pixels of the full sensor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lens {
    /// Ideal equidistant fisheye, image radius r = f·θ.
    Equidistant {
        /// Focal length in raw pixels.
        f: f64,
        /// Principal point column in raw pixels.
        cx: f64,
        /// Principal point row in raw pixels.
        cy: f64,
    },
    /// OpenCV fisheye (Kannala–Brandt) model:
    /// θ_d = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸), x' = θ_d cos φ, y' = θ_d sin φ,
    /// u = fx x' + cx, v = fy y' + cy, with θ = atan2(hypot(dx, dy), dz) so that
    /// it extends past 90°. Usable only while θ_d(θ) is monotonic.
    Fisheye {
        /// Focal length along u in raw pixels.
        fx: f64,
        /// Focal length along v in raw pixels.
        fy: f64,
        /// Principal point column in raw pixels.
        cx: f64,
        /// Principal point row in raw pixels.
        cy: f64,
        /// Distortion coefficients `[k1, k2, k3, k4]`.
        k: [f64; 4],
    },
    /// OpenCV pinhole model with radial-tangential distortion
    /// (x = X/Z, y = Y/Z, r² = x² + y²,
    /// x_d = x(1 + k1r² + k2r⁴ + k3r⁶) + 2p1xy + p2(r² + 2x²),
    /// y_d = y(1 + k1r² + k2r⁴ + k3r⁶) + p1(r² + 2y²) + 2p2xy,
    /// u = fx x_d + cx, v = fy y_d + cy). Only directions with z > 0 project.
    Pinhole {
        /// Focal length along u in raw pixels.
        fx: f64,
        /// Focal length along v in raw pixels.
        fy: f64,
        /// Principal point column in raw pixels.
        cx: f64,
        /// Principal point row in raw pixels.
        cy: f64,
        /// Radial coefficient of r².
        k1: f64,
        /// Radial coefficient of r⁴.
        k2: f64,
        /// First tangential coefficient.
        p1: f64,
        /// Second tangential coefficient.
        p2: f64,
        /// Radial coefficient of r⁶.
        k3: f64,
    },
}

impl Lens {
    /// The default skycompass optics: Fujinon FE185C057HA-1 on a LUCID
    /// PHX050S-P, ideal equidistant with f = 1.8 mm / 3.45 µm ≈ 521.739 raw
    /// pixels and the principal point at the sensor centre (1223.5, 1023.5).
    pub fn default_phx050s_fe185() -> Lens {
        Lens::Equidistant {
            f: FE185C057HA_FOCAL_LENGTH_M / PHX050S_PIXEL_PITCH_M,
            cx: 1223.5,
            cy: 1023.5,
        }
    }

    /// Principal point `(cx, cy)` in raw pixels.
    pub fn principal_point(&self) -> (f64, f64) {
        match *self {
            Lens::Equidistant { cx, cy, .. }
            | Lens::Fisheye { cx, cy, .. }
            | Lens::Pinhole { cx, cy, .. } => (cx, cy),
        }
    }

    /// True when the image radius depends on θ alone: always for
    /// `Equidistant`, for `Fisheye` when fx == fy, for `Pinhole` when fx == fy
    /// and p1 == p2 == 0.
    pub fn is_rotationally_symmetric(&self) -> bool {
        match *self {
            Lens::Equidistant { .. } => true,
            Lens::Fisheye { fx, fy, .. } => fx == fy,
            Lens::Pinhole { fx, fy, p1, p2, .. } => fx == fy && p1 == 0.0 && p2 == 0.0,
        }
    }

    /// The same lens with its principal point moved by `(du, dv)` raw pixels:
    /// `cx + du`, `cy + dv`. For a sensor ROI whose top-left raw pixel sits at
    /// `(ox, oy)` of the full sensor use `with_principal_offset(-ox, -oy)` (or
    /// [`Lens::for_roi`]).
    pub fn with_principal_offset(&self, du: f64, dv: f64) -> Lens {
        let mut out = *self;
        match &mut out {
            Lens::Equidistant { cx, cy, .. }
            | Lens::Fisheye { cx, cy, .. }
            | Lens::Pinhole { cx, cy, .. } => {
                *cx += du;
                *cy += dv;
            }
        }
        out
    }

    /// The lens as seen by a sensor ROI whose top-left raw pixel is at
    /// `(ox, oy)` of the full sensor (principal point `cx - ox`, `cy - oy`).
    pub fn for_roi(&self, ox: f64, oy: f64) -> Lens {
        self.with_principal_offset(-ox, -oy)
    }

    /// Checks that every parameter is finite and the focal lengths positive.
    /// The error names the first offending parameter and the reason.
    pub fn validate(&self) -> Result<(), OpticsError> {
        fn positive(name: &'static str, value: f64) -> Result<(), OpticsError> {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(OpticsError::InvalidLensParameter {
                    name,
                    value,
                    reason: "must be a positive finite number",
                })
            }
        }
        fn finite(name: &'static str, value: f64) -> Result<(), OpticsError> {
            if value.is_finite() {
                Ok(())
            } else {
                Err(OpticsError::InvalidLensParameter {
                    name,
                    value,
                    reason: "must be a finite number",
                })
            }
        }
        match *self {
            Lens::Equidistant { f, cx, cy } => {
                positive("f", f)?;
                finite("cx", cx)?;
                finite("cy", cy)
            }
            Lens::Fisheye { fx, fy, cx, cy, k } => {
                positive("fx", fx)?;
                positive("fy", fy)?;
                finite("cx", cx)?;
                finite("cy", cy)?;
                const NAMES: [&str; 4] = ["k[0]", "k[1]", "k[2]", "k[3]"];
                for (name, value) in NAMES.iter().zip(k) {
                    finite(name, value)?;
                }
                Ok(())
            }
            Lens::Pinhole {
                fx,
                fy,
                cx,
                cy,
                k1,
                k2,
                p1,
                p2,
                k3,
            } => {
                positive("fx", fx)?;
                positive("fy", fy)?;
                finite("cx", cx)?;
                finite("cy", cy)?;
                finite("k1", k1)?;
                finite("k2", k2)?;
                finite("p1", p1)?;
                finite("p2", p2)?;
                finite("k3", k3)
            }
        }
    }

    /// Projects a camera-frame direction (any non-zero length) to a raw pixel
    /// `(u, v)`. `None` when the model cannot image it: invalid lens,
    /// non-finite or zero direction, the exact antipode of the axis for
    /// fisheyes, z ≤ 0 for a pinhole, or a direction past the first fold
    /// (loss of monotonicity) of the radial distortion polynomial.
    pub fn project(&self, d: &Vector3<f64>) -> Option<(f64, f64)> {
        self.prepare().ok()?.project(d)
    }

    /// Inverse of [`Lens::project`]: the unit direction seen by raw pixel
    /// `(u, v)`. Fisheyes solve θ from θ_d by safeguarded Newton inside the
    /// monotonic range; the pinhole undistorts by damped Newton to a residual
    /// of ~1e-15 (accepting ≤ 1e-12, relative to 1 + r_d) in normalised coordinates;
    /// a purely radial pinhole pixel beyond the fold is [`OpticsError::PinholeFolded`].
    pub fn unproject(&self, u: f64, v: f64) -> Result<Vector3<f64>, OpticsError> {
        self.prepare()?.unproject(u, v)
    }

    /// Validates the lens and precomputes its fold limit.
    pub(super) fn prepare(&self) -> Result<Model, OpticsError> {
        self.validate()?;
        let (limit, limit_d) = match *self {
            Lens::Equidistant { .. } => (PI, PI),
            Lens::Fisheye { k, .. } => {
                let t = kb_theta_max(&k);
                (t, t * kb_poly(&k, t * t))
            }
            Lens::Pinhole { k1, k2, k3, .. } => {
                let r = pinhole_r_max(k1, k2, k3);
                (r, r * radial(k1, k2, k3, r * r))
            }
        };
        Ok(Model {
            lens: *self,
            limit,
            limit_d,
        })
    }
}

/// A validated lens with its fold limit precomputed (for bulk use).
#[derive(Debug, Clone, Copy)]
pub(super) struct Model {
    lens: Lens,
    /// θ_max (fisheyes, radians) or undistorted r_max (pinhole).
    limit: f64,
    /// Distorted radius at `limit`.
    limit_d: f64,
}

impl Model {
    /// For equidistant/Kannala–Brandt lenses: `(fx, fy, cx, cy, rho)` such
    /// that every pixel looking within `half_angle` of +z satisfies
    /// `((u-cx)/fx)² + ((v-cy)/fy)² ≤ rho²`. `None` for the pinhole.
    pub(super) fn cone_ellipse(&self, half_angle: f64) -> Option<(f64, f64, f64, f64, f64)> {
        match self.lens {
            Lens::Equidistant { f, cx, cy } => Some((f, f, cx, cy, half_angle.min(PI))),
            Lens::Fisheye { fx, fy, cx, cy, k } => {
                let t = half_angle.min(self.limit);
                Some((fx, fy, cx, cy, t * kb_poly(&k, t * t)))
            }
            Lens::Pinhole { .. } => None,
        }
    }

    /// See [`Lens::project`].
    pub(super) fn project(&self, d: &Vector3<f64>) -> Option<(f64, f64)> {
        if !(d.x.is_finite() && d.y.is_finite() && d.z.is_finite()) {
            return None;
        }
        let (u, v) = match self.lens {
            Lens::Equidistant { f, cx, cy } => project_radial(f, f, cx, cy, &[0.0; 4], PI, d)?,
            Lens::Fisheye { fx, fy, cx, cy, k } => {
                project_radial(fx, fy, cx, cy, &k, self.limit, d)?
            }
            Lens::Pinhole {
                fx,
                fy,
                cx,
                cy,
                k1,
                k2,
                p1,
                p2,
                k3,
            } => {
                if d.z <= 0.0 {
                    return None;
                }
                let x = d.x / d.z;
                let y = d.y / d.z;
                let r2 = x * x + y * y;
                if !r2.is_finite() || r2.sqrt() > self.limit {
                    return None;
                }
                let (xd, yd) = distort(k1, k2, p1, p2, k3, x, y);
                (fx * xd + cx, fy * yd + cy)
            }
        };
        (u.is_finite() && v.is_finite()).then_some((u, v))
    }

    /// See [`Lens::unproject`].
    pub(super) fn unproject(&self, u: f64, v: f64) -> Result<Vector3<f64>, OpticsError> {
        if !(u.is_finite() && v.is_finite()) {
            return Err(OpticsError::NonFinitePixel { u, v });
        }
        match self.lens {
            Lens::Equidistant { f, cx, cy } => {
                let x = (u - cx) / f;
                let y = (v - cy) / f;
                let td = x.hypot(y);
                if td > PI {
                    return Err(OpticsError::NoInverse {
                        u,
                        v,
                        model: "equidistant mapping",
                        theta_d: td,
                        theta_d_max: PI,
                    });
                }
                Ok(radial_direction(x, y, td, td))
            }
            Lens::Fisheye { fx, fy, cx, cy, k } => {
                let x = (u - cx) / fx;
                let y = (v - cy) / fy;
                let td = x.hypot(y);
                // Tiny slack so that the image of θ_max itself inverts.
                if !td.is_finite() || td > self.limit_d * (1.0 + 1e-12) {
                    return Err(OpticsError::NoInverse {
                        u,
                        v,
                        model: "fisheye polynomial",
                        theta_d: td,
                        theta_d_max: self.limit_d,
                    });
                }
                let theta =
                    kb_solve_theta(&k, td, self.limit).map_err(|(iterations, residual)| {
                        OpticsError::NotConverged {
                            u,
                            v,
                            model: "fisheye polynomial",
                            iterations,
                            residual,
                        }
                    })?;
                Ok(radial_direction(x, y, td, theta))
            }
            Lens::Pinhole {
                fx,
                fy,
                cx,
                cy,
                k1,
                k2,
                p1,
                p2,
                k3,
            } => {
                let xd = (u - cx) / fx;
                let yd = (v - cy) / fy;
                if !(xd.is_finite() && yd.is_finite()) {
                    return Err(OpticsError::NonFinitePixel { u, v });
                }
                let r_d = xd.hypot(yd);
                if p1 == 0.0 && p2 == 0.0 && r_d > self.limit_d * (1.0 + 1e-12) {
                    // Purely radial: r·radial(r²) peaks at limit_d, nothing beyond is imaged.
                    return Err(OpticsError::PinholeFolded {
                        u,
                        v,
                        r_d,
                        r_d_max: self.limit_d,
                    });
                }
                let (x, y) = undistort(k1, k2, p1, p2, k3, xd, yd, self.limit).map_err(
                    |(iterations, residual)| OpticsError::NotConverged {
                        u,
                        v,
                        model: "pinhole undistortion",
                        iterations,
                        residual,
                    },
                )?;
                Ok(Vector3::new(x, y, 1.0).normalize())
            }
        }
    }
}

/// Kannala–Brandt radial factor 1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸ with t = θ².
fn kb_poly(k: &[f64; 4], t: f64) -> f64 {
    1.0 + t * (k[0] + t * (k[1] + t * (k[2] + t * k[3])))
}

/// dθ_d/dθ = 1 + 3k1θ² + 5k2θ⁴ + 7k3θ⁶ + 9k4θ⁸ with t = θ².
fn kb_dpoly(k: &[f64; 4], t: f64) -> f64 {
    1.0 + t * (3.0 * k[0] + t * (5.0 * k[1] + t * (7.0 * k[2] + t * 9.0 * k[3])))
}

/// Pinhole radial factor 1 + k1r² + k2r⁴ + k3r⁶ with s = r².
fn radial(k1: f64, k2: f64, k3: f64, s: f64) -> f64 {
    1.0 + s * (k1 + s * (k2 + s * k3))
}

/// Evaluates the polynomial with coefficients `c` (lowest degree first) at `x`.
fn poly_eval(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &a| acc * x + a)
}

/// `c` without its vanishing highest-degree coefficients.
fn poly_trim(c: &[f64]) -> &[f64] {
    let mut n = c.len();
    while n > 1 && c[n - 1] == 0.0 {
        n -= 1;
    }
    &c[..n]
}

/// Bisects between `a` and `b`, where `g(a)` and `g(b)` differ in sign (or
/// `g(b) == 0`), down to adjacent floats; returns the end on `a`'s side.
fn bisect_sign_change(g: &impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let a_positive = g(a) > 0.0;
    for _ in 0..2100 {
        let mid = 0.5 * (a + b);
        if mid == a || mid == b {
            break;
        }
        if (g(mid) > 0.0) == a_positive {
            a = mid;
        } else {
            b = mid;
        }
    }
    a
}

/// Sorted points in `(lo, hi)` where the derivative of polynomial `c` vanishes
/// or changes sign. Between consecutive returned points (and `lo`, `hi`) the
/// polynomial is monotonic. Recurses on the derivative, so nothing is missed.
fn poly_critical_points(c: &[f64], lo: f64, hi: f64) -> Vec<f64> {
    let c = poly_trim(c);
    let d: Vec<f64> = c
        .iter()
        .enumerate()
        .skip(1)
        .map(|(i, &a)| a * i as f64)
        .collect();
    let d = poly_trim(&d);
    if d.len() <= 1 {
        // Constant (or empty) derivative: monotonic everywhere.
        return Vec::new();
    }
    let g = |x: f64| poly_eval(d, x);
    let mut pts = vec![lo];
    pts.extend(poly_critical_points(d, lo, hi));
    pts.push(hi);
    let mut out = Vec::new();
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (ga, gb) = (g(a), g(b));
        if ga == 0.0 && a > lo {
            out.push(a);
        } else if ga * gb < 0.0 {
            out.push(bisect_sign_change(&g, a, b));
        }
    }
    out
}

/// Given a polynomial `c` with `c(0) > 0`, the largest `x` in `[0, hi]` with
/// `c > 0` on `[0, x)`, i.e. just below its first non-positive point, or
/// `None` when `c > 0` on all of `[0, hi]`. Exact up to bisection precision:
/// the interval is split at the polynomial's critical points first.
fn poly_first_nonpositive(c: &[f64], hi: f64) -> Option<f64> {
    let g = |x: f64| poly_eval(c, x);
    let mut prev = 0.0;
    let mut pts = poly_critical_points(c, 0.0, hi);
    pts.push(hi);
    for x in pts {
        if g(x) <= 0.0 {
            return Some(bisect_sign_change(&g, prev, x));
        }
        prev = x;
    }
    None
}

/// Largest θ in [0, π] up to which θ_d(θ) is strictly increasing (the first
/// zero of dθ_d/dθ), or π.
fn kb_theta_max(k: &[f64; 4]) -> f64 {
    if k.iter().all(|&c| c >= 0.0) {
        return PI;
    }
    // dθ_d/dθ as a polynomial in t = θ².
    let c = [1.0, 3.0 * k[0], 5.0 * k[1], 7.0 * k[2], 9.0 * k[3]];
    poly_first_nonpositive(&c, PI * PI).map_or(PI, |t| t.sqrt().min(PI))
}

/// Largest undistorted radius r up to which r·radial(r²) is strictly
/// increasing, or +∞.
fn pinhole_r_max(k1: f64, k2: f64, k3: f64) -> f64 {
    if k1 >= 0.0 && k2 >= 0.0 && k3 >= 0.0 {
        return f64::INFINITY;
    }
    // d(r·radial)/dr as a polynomial in s = r².
    let c = [1.0, 3.0 * k1, 5.0 * k2, 7.0 * k3];
    let c = poly_trim(&c);
    let lead = c[c.len() - 1];
    // Cauchy bound: every real root lies below 1 + max |c_i / c_n|.
    let bound = 1.0
        + c[..c.len() - 1]
            .iter()
            .map(|a| (a / lead).abs())
            .fold(0.0, f64::max);
    if !bound.is_finite() {
        return f64::INFINITY;
    }
    poly_first_nonpositive(c, bound).map_or(f64::INFINITY, f64::sqrt)
}

/// Forward map shared by the equidistant and Kannala–Brandt models.
fn project_radial(
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    k: &[f64; 4],
    theta_max: f64,
    d: &Vector3<f64>,
) -> Option<(f64, f64)> {
    let rho = d.x.hypot(d.y);
    if rho == 0.0 && d.z <= 0.0 {
        // Zero vector, or the antipode of the axis (azimuth undefined).
        return None;
    }
    let theta = rho.atan2(d.z);
    if theta > theta_max {
        return None;
    }
    let td = theta * kb_poly(k, theta * theta);
    let (c, s) = if rho > 0.0 {
        (d.x / rho, d.y / rho)
    } else {
        (1.0, 0.0)
    };
    Some((fx * td * c + cx, fy * td * s + cy))
}

/// Unit direction at zenith angle `theta` along normalised image point
/// `(x, y)` of distorted radius `td`.
fn radial_direction(x: f64, y: f64, td: f64, theta: f64) -> Vector3<f64> {
    if td == 0.0 {
        return Vector3::z();
    }
    let s = theta.sin() / td;
    Vector3::new(x * s, y * s, theta.cos()).normalize()
}

/// Solves θ·(1 + k1θ² + …) = td for θ in [0, theta_max] by Newton's method
/// safeguarded with a bisection bracket. `Err((iterations, residual))` when it
/// does not converge.
fn kb_solve_theta(k: &[f64; 4], td: f64, theta_max: f64) -> Result<f64, (u32, f64)> {
    let f = |t: f64| t * kb_poly(k, t * t) - td;
    let tol = 1e-12 * td.max(1.0);
    let (mut lo, mut hi) = (0.0_f64, theta_max);
    let mut t = td.min(theta_max);
    for _ in 0..MAX_ITERATIONS {
        let ft = f(t);
        if ft == 0.0 {
            return Ok(t);
        }
        if ft > 0.0 {
            hi = t;
        } else {
            lo = t;
        }
        let dft = kb_dpoly(k, t * t);
        let mut next = t - ft / dft;
        if !(next.is_finite() && next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        let step = (next - t).abs();
        t = next;
        if step <= 1e-15 * t.max(1.0) || hi - lo <= 4.0 * f64::EPSILON * hi.max(1.0) {
            break;
        }
    }
    let residual = f(t).abs();
    if residual <= tol {
        Ok(t)
    } else {
        Err((MAX_ITERATIONS, residual))
    }
}

/// OpenCV radial-tangential distortion of normalised point `(x, y)`.
fn distort(k1: f64, k2: f64, p1: f64, p2: f64, k3: f64, x: f64, y: f64) -> (f64, f64) {
    let r2 = x * x + y * y;
    let rad = radial(k1, k2, k3, r2);
    let xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    (xd, yd)
}

/// Inverts [`distort`] by Newton's method with step halving, starting from
/// the distorted point and keeping iterates inside `r < r_max`.
/// `Err((iterations, residual))` when the residual stays above 1e-12.
#[allow(clippy::too_many_arguments)]
fn undistort(
    k1: f64,
    k2: f64,
    p1: f64,
    p2: f64,
    k3: f64,
    xd: f64,
    yd: f64,
    r_max: f64,
) -> Result<(f64, f64), (u32, f64)> {
    let scale = 1.0 + xd.hypot(yd);
    let residual = |x: f64, y: f64| {
        let (ex, ey) = distort(k1, k2, p1, p2, k3, x, y);
        (ex - xd, ey - yd)
    };
    let (mut x, mut y) = (xd, yd);
    let r0 = x.hypot(y);
    if r0 >= r_max {
        let shrink = 0.5 * r_max / r0;
        x *= shrink;
        y *= shrink;
    }
    let (mut ex, mut ey) = residual(x, y);
    let mut norm = ex.hypot(ey);
    let mut iterations = 0;
    while iterations < MAX_ITERATIONS && norm > 1e-15 * scale {
        iterations += 1;
        let r2 = x * x + y * y;
        let rad = radial(k1, k2, k3, r2);
        let drad = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3);
        let j11 = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x;
        let j12 = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y;
        let j21 = j12;
        let j22 = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x;
        let det = j11 * j22 - j12 * j21;
        if !(det.is_finite() && det != 0.0) {
            break;
        }
        let sx = (j22 * ex - j12 * ey) / det;
        let sy = (j11 * ey - j21 * ex) / det;
        // Damped step: halve until inside the monotonic disc and the residual drops.
        let mut lambda = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            let nx = x - lambda * sx;
            let ny = y - lambda * sy;
            if nx.hypot(ny) < r_max {
                let (nex, ney) = residual(nx, ny);
                let nnorm = nex.hypot(ney);
                if nnorm < norm {
                    x = nx;
                    y = ny;
                    ex = nex;
                    ey = ney;
                    norm = nnorm;
                    accepted = true;
                    break;
                }
            }
            lambda *= 0.5;
        }
        if !accepted {
            break;
        }
    }
    if norm <= 1e-12 * scale {
        Ok((x, y))
    } else {
        Err((iterations, norm))
    }
}

#[cfg(test)]
mod tests;
