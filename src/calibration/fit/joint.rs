//! The joint fit of a relative sequence: the sensor-wide error parameters and the sequence's
//! sun and atmosphere as one least-squares problem.
//!
//! Fitting them in turn (the sun and atmosphere to the AOP corrected so far, then the sensor
//! errors to the theoretical AOP of that sky) converges slowly: the sensor errors stay with the
//! camera while the sky turns, and over a few frames part of their AOP signature looks like a
//! change of the sky's shape (the anti-sun scales k1, k2, the elevation) or of the bearing. Each
//! half-step then only moves along that valley by the fraction the other half leaves, and a
//! loop stopped when the sun moves by less than a tolerance per pass stops far from the optimum
//! (eight frames over a quarter turn: k1, k2 at 1.64, 0.59 for a sky of 1.2, 0.9, and a held-out
//! error 8.7× the true calibration's). Here one Levenberg–Marquardt descent moves all of them
//! together, with the exact Jacobian of the residual in the sensor parameters (through the
//! folded correction K, as [`super::unit_fit`] does) and the theoretical AOP's derivatives in
//! the sun and atmosphere by forward differences of the model, per unit and frame.
//!
//! The parameters are the eight of the per-unit fit's reduced family (one set for the whole
//! sensor) and x = [o, e, A, k1, k2] of [`super::relative`]. Two directions carry no
//! information and are held by weak priors: the common gain (invisible to the AOP, as in the
//! per-unit fit) and the mean polarizer angle, which rotates every AOP as the bearing offset o
//! does (nearly exactly for a narrow lens): a relative calibration leaves it, with the absolute
//! heading, to an absolute reference. The information matrix at the solution is returned as
//! well: its smallest eigenvalues name what the data leave undetermined.
//!
//! The two offset differences (δ₀ − δ₉₀, δ₄₅ − δ₁₃₅) are held at nominal, zero: a channel's
//! offset is its black level, which a dark frame measures and the sensor's black-level clamp
//! sets alike for all channels. The sky tells an offset difference from the gain ratio of its
//! pair only through how the intensity varies between the observations (the offset's AOP error
//! goes as 1/(I·d), the gain ratio's as 1/d), and a narrow lens over a few frames barely sees
//! that: with eight frames of the 1280×720 pinhole over 90°, freeing the offsets multiplies
//! the standard error of the gain ratios by four (a correlation of 0.97 between the two), and
//! the held-out error went from 1.26× to 1.8× the true calibration's.
//!
//! With times, each frame's sun elevation is SPA's, and one offset is fitted to all of them:
//! the sky model's sun need not stand exactly where the sun does (in the renderer's sky seen
//! through the pinhole the model's fits put it 0.4°–0.8° low), and held at SPA's elevation that
//! mismatch went into the sensor's gain ratio (1.011 for a true 1.02, 70 standard errors off).
//!
//! The residuals are in Stokes space, normalised by their noise (see [`residual`]), so that the
//! channels' noise pulls no parameter; the noise's two coefficients (shot noise and a floor)
//! are estimated from the residuals in each pass.

use super::frame::FrameModel;
use super::report::JointReport;
use super::scope::MAX_POOLED;
use super::unit_fit::{
    correction_matrix, nominal_common_gain, AopCombinations, Reduced, COMMON_GAIN_PRIOR, NFIT,
    NPARAM, V8,
};
use super::{CalibrateConfig, FrameReference, RelativeSun};
use crate::calibration::UnitErrors;
use crate::geometry::angles::wrap_360;
use crate::measure::UnitGeometry;
use crate::sky::{AtmosParam, AtmosParams};
use nalgebra::{SMatrix, SVector};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// Sky parameters: bearing offset o (rad), elevation e (rad), A, k1, k2.
pub const NSKY: usize = 5;
/// Parameters of the joint fit: the sensor's eight, then the sky's five.
pub const NJOINT: usize = NFIT + NSKY;
/// Coordinates accumulated per observation: K's ten, then the sky's five.
const NACC: usize = 10 + NSKY;

type MJ = SMatrix<f64, NJOINT, NJOINT>;
type VJ = SVector<f64, NJOINT>;
type MA = SMatrix<f64, NACC, NACC>;
type VA = SVector<f64, NACC>;

/// Most Levenberg–Marquardt iterations of the joint fit.
pub const MAX_JOINT_ITERATIONS: usize = 60;

/// Weight per observation of the prior on the mean polarizer angle (normalised by its bound):
/// enough to fix the direction the bearing offset shares, far below what the data say about
/// any other.
const MEAN_ANGLE_PRIOR: f64 = 1e-4;

/// Largest offset of the model's sun elevation from each frame's own (SPA) elevation, when the
/// frames carry times, degrees.
const ELEVATION_OFFSET_MAX_DEG: f64 = 5.0;

/// Steps of the forward differences of the theoretical AOP in o, e (rad), A, k1, k2.
const SKY_STEP: [f64; NSKY] = [1e-6, 1e-6, 1e-6, 1e-6, 1e-6];

/// A relative descent stops once a step lowers the cost by less than this fraction.
const STOP_GAIN: f64 = 1e-10;

/// Observations per chunk of the parallel sums (fixed, so that the sums do not depend on the
/// number of threads).
const CHUNK: usize = 4096;

/// One observation of the joint fit: a unit in a frame and its four raw channels (full scale).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct JointObservation {
    /// Index of the unit in the geometry.
    pub unit: u32,
    /// Index of the frame.
    pub frame: u32,
    /// Raw channels [I0, I45, I90, I135].
    pub i: [f64; 4],
}

/// What the joint fit needs besides the observations.
pub(super) struct JointProblem<'a> {
    /// The calibration's settings (model, bounds, the per-unit fit's priors).
    pub cfg: &'a CalibrateConfig,
    /// The units.
    pub geom: &'a UnitGeometry,
    /// Each frame's base reference (see [`super::relative`]).
    pub base: &'a [FrameReference],
    /// How the sequence knows its sun.
    pub sun: RelativeSun,
    /// The observations.
    pub obs: &'a [JointObservation],
    /// The scale of the normalised residuals (see [`residual`]; [`cost_scale`]).
    pub scale: f64,
    /// Set to stop the descent early (the caller then reports the interruption).
    pub cancel: Option<&'a AtomicBool>,
}

/// The result of the joint fit.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct JointFit {
    /// The sensor's reduced parameters (see [`super::unit_fit`]).
    pub u: V8,
    /// The sky: bearing offset (rad), elevation (rad, when fitted), A, k1, k2.
    pub sky: SVector<f64, NSKY>,
    /// Accepted Levenberg–Marquardt steps.
    pub iterations: usize,
    /// Σ e² (see [`residual`]) at the start and at the solution.
    pub cost_start: f64,
    /// At the solution.
    pub cost: f64,
    /// The noise coefficients at the solution: a raw channel's variance (full scale) per unit
    /// of its value (shot noise) and its floor.
    pub noise: [f64; 2],
    /// Gauss–Newton information matrix at the solution (data and priors; rows and columns of
    /// fixed parameters zero).
    pub information: MJ,
    /// Which parameters were free.
    pub free: [bool; NJOINT],
}

/// Cost, normal matrix and gradient of half the cost, in the joint parameters.
struct Eval {
    /// Σ e² over the observations (see [`residual`]).
    data_cost: f64,
    /// The data cost with the priors: what the fit minimizes.
    cost: f64,
    n: MJ,
    g: VJ,
    /// The noise coefficients the residuals show at this point (see [`noise_coefficients`]).
    noise: [f64; 2],
}

/// Sums of one chunk of observations.
struct Partial {
    cost: f64,
    n: MA,
    g: VA,
    /// The regression of r² on the two noise terms of its variance, weighted by the inverse
    /// squared variance: Σ p pᵀ/V² and Σ p·r²/V².
    ppt: [[f64; 2]; 2],
    py: [f64; 2],
}

impl Partial {
    fn zero() -> Self {
        Self {
            cost: 0.0,
            n: MA::zeros(),
            g: VA::zeros(),
            ppt: [[0.0; 2]; 2],
            py: [0.0; 2],
        }
    }

    fn add(&mut self, o: &Partial) {
        self.cost += o.cost;
        self.n += o.n;
        self.g += o.g;
        for a in 0..2 {
            self.py[a] += o.py[a];
            for b in 0..2 {
                self.ppt[a][b] += o.ppt[a][b];
            }
        }
    }
}

/// One observation's normalised residual (see [`residual`]).
pub(super) struct Residual {
    /// e = r·√(scale/V), V = Σ a_j²·(v_j + κ).
    pub e: f64,
    /// The two terms of V: Σ a_j²·v_j and Σ a_j².
    pub p: [f64; 2],
    /// r².
    pub r2: f64,
    /// ∂e/∂K (row-major, 10), with the gradient asked for (else zero).
    pub de: [f64; 10],
    /// ∂e/∂θ, likewise.
    pub dtheta: f64,
}

/// The residual of one observation in Stokes space, normalised by its noise.
///
/// The corrected linear Stokes vector (x, y) = K·v must point along the theoretical doubled
/// AOP θ; its magnitude (the model's DOP is only proportional to the data's) is a nuisance, and
/// profiled out it leaves the component across θ, r = x·sin θ − y·cos θ = ρ·sin(θ − φ). r is
/// linear in the raw channels, so their Gaussian noise stays Gaussian in it, near a neutral
/// point as anywhere (where the AOP φ wraps and its noise is neither small nor Gaussian), with
/// the variance Σ_j a_j²·(c₁·v_j + c₀), a_j = K₀ⱼ sin θ − K₁ⱼ cos θ (shot noise and a floor;
/// the offset column carries none). Divided by its standard deviation, every observation's
/// expected noise share is the same whatever K: minimizing Σ r²/var r has no pull from the
/// noise, where Σ w·sin²(φ − θ) is pulled by how the correction scales the AOP noise (eight
/// frames of a pinhole: the held-out error 8.5× the true calibration's without a correction
/// for it). The magnitude of the variance does not matter to the fit, only the floor's share
/// κ = c₀/c₁; `scale` (¼ over the mean of ρ²/s₀ of the raw observations) keeps the cost the
/// size of Σ ¼w·sin²Δ with w = ρ²/s₀ normalised, so that the priors weigh as in the per-unit
/// fit.
///
/// None where the corrected light carries no polarization across θ to weigh.
#[inline]
pub(super) fn residual(
    k: &[[f64; 5]; 2],
    v: &[f64; 5],
    theta: f64,
    kappa: f64,
    scale: f64,
    grad: bool,
) -> Option<Residual> {
    let (st, ct) = theta.sin_cos();
    let a: [f64; 5] = std::array::from_fn(|j| k[0][j] * st - k[1][j] * ct);
    let r = (0..5).map(|j| a[j] * v[j]).sum::<f64>();
    let p1 = (0..4).map(|j| a[j] * a[j] * v[j].max(0.0)).sum::<f64>();
    let p0 = (0..4).map(|j| a[j] * a[j]).sum::<f64>();
    let var = p1 + kappa * p0;
    if var.is_nan() || var <= 1e-30 || !r.is_finite() {
        return None;
    }
    let norm = (scale / var).sqrt();
    let e = r * norm;
    let mut de = [0.0; 10];
    let mut dtheta = 0.0;
    if grad {
        // ∂e = ∂r·norm − e·∂V/(2V).
        let half_inv = 0.5 / var;
        for j in 0..5 {
            let n_j = if j < 4 { v[j].max(0.0) + kappa } else { 0.0 };
            let dv_da = 2.0 * a[j] * n_j;
            // ∂a_j/∂K0j = sin θ, ∂a_j/∂K1j = −cos θ.
            de[j] = st * (v[j] * norm - e * dv_da * half_inv);
            de[5 + j] = -ct * (v[j] * norm - e * dv_da * half_inv);
        }
        // ∂a_j/∂θ = K0j cos θ + K1j sin θ.
        let b: [f64; 5] = std::array::from_fn(|j| k[0][j] * ct + k[1][j] * st);
        let dr = (0..5).map(|j| b[j] * v[j]).sum::<f64>();
        let dvar = (0..4)
            .map(|j| 2.0 * a[j] * b[j] * (v[j].max(0.0) + kappa))
            .sum::<f64>();
        dtheta = dr * norm - e * dvar * half_inv;
    }
    Some(Residual {
        e,
        p: [p1, p0],
        r2: r * r,
        de,
        dtheta,
    })
}

/// The noise coefficients (shot, floor; both ≥ 0) that best explain r² from the sums of a
/// pass: a channel's variance c₁·v + c₀ (full scale).
fn noise_coefficients(p: &Partial) -> [f64; 2] {
    let [[a, b], [_, d]] = p.ppt;
    let [e, f] = p.py;
    let det = a * d - b * b;
    if det > 0.0 {
        let c1 = (d * e - b * f) / det;
        let c0 = (a * f - b * e) / det;
        if c1 >= 0.0 && c0 >= 0.0 {
            return [c1, c0];
        }
    }
    let one = |num: f64, den: f64| if den > 0.0 { (num / den).max(0.0) } else { 0.0 };
    let (s1, s0) = (one(e, a), one(f, d));
    // The better of the two single terms.
    let r1 = -2.0 * s1 * e + s1 * s1 * a;
    let r0 = -2.0 * s0 * f + s0 * s0 * d;
    if r1 <= r0 {
        [s1, 0.0]
    } else {
        [0.0, s0]
    }
}

/// Largest floor share κ: the noise floor equal to the shot noise of a full-scale channel.
const KAPPA_MAX: f64 = 1.0;

/// The floor's share κ = c₀/c₁ of the noise `noise`, at most [`KAPPA_MAX`] (0 without an
/// estimate).
pub(super) fn floor_share(noise: [f64; 2]) -> f64 {
    match noise {
        [c1, c0] if c1 > 0.0 => c0 / c1,
        [_, c0] if c0 > 0.0 => KAPPA_MAX,
        _ => 0.0,
    }
    .min(KAPPA_MAX)
}

impl JointProblem<'_> {
    pub fn red(&self) -> Reduced {
        Reduced::new(&self.cfg.unit.bounds)
    }

    /// Which parameters the fit moves.
    pub fn free(&self) -> [bool; NJOINT] {
        let m = self.cfg.model;
        let mut f = [true; NJOINT];
        // The offset differences are held at nominal (see the module documentation).
        f[4] = false;
        f[5] = false;
        f[NFIT + 2] = m.fits(AtmosParam::A);
        f[NFIT + 3] = m.fits(AtmosParam::K1);
        f[NFIT + 4] = m.fits(AtmosParam::K2);
        f
    }

    /// `x` inside the bounds.
    fn clamp(&self, mut x: VJ) -> VJ {
        let red = self.red();
        for j in 0..NFIT {
            x[j] = x[j].clamp(red.lo[j], red.hi[j]);
        }
        let b = &self.cfg.atmos_bounds;
        if self.sun.fit_elevation {
            x[NFIT + 1] = x[NFIT + 1].clamp(b.beta.0.max(0.5f64.to_radians()), b.beta.1);
        } else {
            let most = ELEVATION_OFFSET_MAX_DEG.to_radians();
            x[NFIT + 1] = x[NFIT + 1].clamp(-most, most);
        }
        x[NFIT + 2] = x[NFIT + 2].clamp(b.a.0, b.a.1);
        x[NFIT + 3] = x[NFIT + 3].clamp(b.k1.0, b.k1.1);
        x[NFIT + 4] = x[NFIT + 4].clamp(b.k2.0, b.k2.1);
        x
    }

    /// Frame `f`'s reference for the sky `s`.
    pub fn reference(&self, f: usize, s: &SVector<f64, NSKY>) -> FrameReference {
        let mut r = self.base[f];
        r.sun.azimuth_deg = wrap_360(r.sun.azimuth_deg + s[0].to_degrees());
        if self.sun.fit_elevation {
            r.sun.elevation_deg = s[1].to_degrees();
        } else {
            r.sun.elevation_deg += s[1].to_degrees();
        }
        r
    }

    /// The atmosphere of the sky `s`, as the model uses it.
    pub fn atmos(&self, s: &SVector<f64, NSKY>) -> AtmosParams {
        self.cfg.model.effective(AtmosParams {
            a: s[2],
            k1: s[3],
            k2: s[4],
        })
    }

    /// Per frame its model at `s` and, with `derivs`, at `s` stepped in each free sky
    /// parameter.
    fn models(&self, s: &SVector<f64, NSKY>, derivs: bool) -> Vec<Vec<FrameModel>> {
        let free = self.free();
        (0..self.base.len())
            .map(|f| {
                let mut out = Vec::with_capacity(1 + NSKY);
                let at = |s: &SVector<f64, NSKY>| {
                    FrameModel::new(
                        self.cfg,
                        &self.reference(f, s),
                        self.cfg.model,
                        self.atmos(s),
                    )
                };
                out.push(at(s));
                if derivs {
                    for j in 0..NSKY {
                        let mut t = *s;
                        if free[NFIT + j] {
                            t[j] += SKY_STEP[j];
                        }
                        out.push(at(&t));
                    }
                }
                out
            })
            .collect()
    }

    /// The cost at `x` and, with `derivs`, the normal equations and the noise the residuals
    /// show; `noise` sets the floor's share of each residual's variance (see [`residual`]).
    fn evaluate(&self, x: &VJ, derivs: bool, noise: [f64; 2]) -> Option<Eval> {
        let red = self.red();
        let u: V8 = x.fixed_rows::<NFIT>(0).into_owned();
        let s: SVector<f64, NSKY> = x.fixed_rows::<NSKY>(NFIT).into_owned();
        let (k, d20) = correction_matrix(&red.theta(&u), &[1.0; NPARAM], derivs)?;
        let models = self.models(&s, derivs);
        let sign = self.cfg.sensor.layout.e_vector_sign;
        let free = self.free();
        let geom = self.geom;
        let kappa = floor_share(noise);
        let scale = self.scale;
        let partial: Vec<Partial> = self
            .obs
            .par_chunks(CHUNK)
            .map(|chunk| {
                let mut acc = Partial::zero();
                for o in chunk {
                    let ms = &models[o.frame as usize];
                    let unit = o.unit as usize;
                    let theta = ms[0].target_f64(geom, unit, sign);
                    if !theta.is_finite() {
                        continue;
                    }
                    let v = [o.i[0], o.i[1], o.i[2], o.i[3], 1.0];
                    let Some(Residual {
                        e,
                        p,
                        r2,
                        de,
                        dtheta,
                    }) = residual(&k, &v, theta, kappa, scale, derivs)
                    else {
                        continue;
                    };
                    acc.cost += e * e;
                    if !derivs {
                        continue;
                    }
                    let var = p[0] + kappa * p[1];
                    let w2 = 1.0 / (var * var);
                    for a in 0..2 {
                        acc.py[a] += w2 * p[a] * r2;
                        for b in 0..2 {
                            acc.ppt[a][b] += w2 * p[a] * p[b];
                        }
                    }
                    let mut grad = VA::zeros();
                    for j in 0..10 {
                        grad[j] = de[j];
                    }
                    for j in 0..NSKY {
                        if free[NFIT + j] {
                            let t = ms[1 + j].target_f64(geom, unit, sign);
                            if t.is_finite() {
                                grad[10 + j] = dtheta * wrap_pi(t - theta) / SKY_STEP[j];
                            }
                        }
                    }
                    acc.n.ger(1.0, &grad, &grad, 1.0);
                    acc.g.axpy(e, &grad, 1.0);
                }
                acc
            })
            .collect();
        let mut sum = Partial::zero();
        for p in &partial {
            sum.add(p);
        }
        let noise = if derivs {
            noise_coefficients(&sum)
        } else {
            noise
        };
        let mut cost = sum.cost;
        let na = sum.n;
        let ga = sum.g;
        // From K's coordinates to the reduced parameters: ∂K/∂u = ∂K/∂θ·∂θ/∂u.
        let mut t = SMatrix::<f64, NACC, NJOINT>::zeros();
        let d: SMatrix<f64, 10, NFIT> = d20 * red.jacobian();
        t.fixed_view_mut::<10, NFIT>(0, 0).copy_from(&d);
        for j in 0..NSKY {
            t[(10 + j, NFIT + j)] = 1.0;
        }
        let mut n: MJ = t.transpose() * na * t;
        let mut g: VJ = t.transpose() * ga;
        // The priors: toward nominal (the per-unit fit's), the common gain, the mean angle.
        let wsum = self.obs.len() as f64;
        let p = self.cfg.unit.prior_weight * wsum;
        let common = COMMON_GAIN_PRIOR * wsum;
        let mean_angle = MEAN_ANGLE_PRIOR * wsum;
        let mut quadratic = MJ::zeros();
        for j in 0..NFIT {
            quadratic[(j, j)] += p;
        }
        for a in 0..4 {
            for b in 0..4 {
                quadratic[(a, b)] += common / 16.0;
            }
        }
        for a in 6..8 {
            for b in 6..8 {
                quadratic[(a, b)] += mean_angle / 4.0;
            }
        }
        let qx: VJ = quadratic * x;
        cost += x.dot(&qx);
        if derivs {
            n += quadratic;
            g += qx;
        }
        Some(Eval {
            data_cost: sum.cost,
            cost,
            n,
            g,
            noise,
        })
    }

    /// Levenberg–Marquardt from the sensor parameters `u0` and the sky `s0`, inside the
    /// bounds (projected steps). None when the correction cannot be formed at the start.
    pub fn fit(&self, u0: &V8, s0: &SVector<f64, NSKY>) -> Option<JointFit> {
        let free = self.free();
        let mut x = VJ::zeros();
        x.fixed_rows_mut::<NFIT>(0).copy_from(u0);
        x.fixed_rows_mut::<NSKY>(NFIT).copy_from(s0);
        for j in 0..NJOINT {
            if !free[j] && j < NFIT {
                x[j] = 0.0;
            }
        }
        let mut x = self.clamp(x);
        // The noise first (its floor's share weighs the residuals), then the start.
        let first = self.evaluate(&x, true, [0.0; 2])?;
        let mut cur = self.evaluate(&x, true, first.noise)?;
        let cost_start = cur.data_cost;
        let mut mu = 1e-3;
        let mut iterations = 0;
        for _ in 0..MAX_JOINT_ITERATIONS {
            if self.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                break;
            }
            let mut accepted = None;
            while mu < 1e8 {
                let mut a = MJ::identity();
                let mut b = VJ::zeros();
                for r in 0..NJOINT {
                    if !free[r] {
                        continue;
                    }
                    for c in 0..NJOINT {
                        if free[c] {
                            a[(r, c)] = cur.n[(r, c)];
                        }
                    }
                    a[(r, r)] += mu * cur.n[(r, r)].max(1e-12) + 1e-15;
                    b[r] = -cur.g[r];
                }
                let Some(chol) = a.cholesky() else {
                    mu *= 10.0;
                    continue;
                };
                let trial = self.clamp(x + chol.solve(&b));
                let moved = (trial - x).amax();
                let Some(t) = self.evaluate(&trial, false, cur.noise) else {
                    mu *= 10.0;
                    continue;
                };
                if t.cost < cur.cost {
                    accepted = Some((trial, t.cost, moved));
                    break;
                }
                if moved < 1e-12 {
                    break;
                }
                mu *= 10.0;
            }
            let Some((trial, cost, moved)) = accepted else {
                break;
            };
            let gain = (cur.cost - cost) / cur.data_cost.max(1e-300);
            x = trial;
            let Some(e) = self.evaluate(&x, true, cur.noise) else {
                break;
            };
            cur = e;
            mu = (mu * 0.3).max(1e-9);
            iterations += 1;
            if gain < STOP_GAIN || moved < 1e-10 {
                break;
            }
        }
        let mut information = cur.n;
        for r in 0..NJOINT {
            for c in 0..NJOINT {
                if !free[r] || !free[c] {
                    information[(r, c)] = 0.0;
                }
            }
        }
        Some(JointFit {
            u: x.fixed_rows::<NFIT>(0).into_owned(),
            sky: x.fixed_rows::<NSKY>(NFIT).into_owned(),
            iterations,
            cost_start,
            cost: cur.data_cost,
            noise: cur.noise,
            information,
            free,
        })
    }
}

/// `a` wrapped into (−π, π].
#[inline]
fn wrap_pi(a: f64) -> f64 {
    let t = a.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI {
        t - std::f64::consts::TAU
    } else {
        t
    }
}

impl JointFit {
    /// The sensor-wide errors of the fit (the common gain at nominal).
    pub fn errors(&self, red: &Reduced) -> UnitErrors {
        UnitErrors::from_array(&red.theta(&nominal_common_gain(red, self.u)))
    }

    /// What the fit reports: convergence, standard errors and the weakest combinations.
    pub fn report(&self, red: &Reduced, n: usize) -> JointReport {
        let rms = |c: f64| (c / n.max(1) as f64).sqrt().min(1.0).asin().to_degrees();
        let idx: Vec<usize> = (0..NJOINT).filter(|&j| self.free[j]).collect();
        let m = idx.len();
        let mut f = nalgebra::DMatrix::<f64>::zeros(m, m);
        for (a, &i) in idx.iter().enumerate() {
            for (b, &j) in idx.iter().enumerate() {
                f[(a, b)] = self.information[(i, j)];
            }
        }
        // The residual's scatter per observation as the noise variance of the GN residual.
        let sigma2 = self.cost / n.max(1) as f64;
        let cov = f.clone().try_inverse().map(|c| c * sigma2);
        // The 12 named quantities as functions of the 13 parameters (differences).
        let named = |x: &VJ| -> [f64; 12] {
            let u: V8 = x.fixed_rows::<NFIT>(0).into_owned();
            let c = AopCombinations::of(&UnitErrors::from_array(&red.theta(&u))).to_array();
            let mut out = [0.0; 12];
            out[..7].copy_from_slice(&c);
            out[7] = x[NFIT].to_degrees();
            out[8] = x[NFIT + 1].to_degrees();
            out[9] = x[NFIT + 2];
            out[10] = x[NFIT + 3];
            out[11] = x[NFIT + 4];
            out
        };
        let mut x = VJ::zeros();
        x.fixed_rows_mut::<NFIT>(0).copy_from(&self.u);
        x.fixed_rows_mut::<NSKY>(NFIT).copy_from(&self.sky);
        let base = named(&x);
        let mut jac = nalgebra::DMatrix::<f64>::zeros(12, m);
        for (b, &j) in idx.iter().enumerate() {
            let mut t = x;
            t[j] += 1e-7;
            let v = named(&t);
            for r in 0..12 {
                jac[(r, b)] = (v[r] - base[r]) / 1e-7;
            }
        }
        let fixed = |r: usize| {
            if r >= 7 {
                !self.free[NFIT + r - 7]
            } else {
                (r == 5 && !self.free[4]) || (r == 6 && !self.free[5])
            }
        };
        let covariance: Vec<Vec<f64>> = match &cov {
            Some(c) => {
                let cn = &jac * c * jac.transpose();
                (0..12)
                    .map(|r| {
                        (0..12)
                            .map(|q| {
                                if fixed(r) || fixed(q) {
                                    f64::NAN
                                } else {
                                    cn[(r, q)]
                                }
                            })
                            .collect()
                    })
                    .collect()
            }
            None => vec![vec![f64::NAN; 12]; 12],
        };
        let standard_errors = (0..12).map(|r| covariance[r][r].max(0.0).sqrt()).collect();
        let d: Vec<f64> = (0..m).map(|a| f[(a, a)].max(1e-300).sqrt()).collect();
        let scaled = nalgebra::DMatrix::<f64>::from_fn(m, m, |a, b| f[(a, b)] / (d[a] * d[b]));
        let eig = scaled.symmetric_eigen();
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let weakest = order
            .iter()
            .take(2)
            .map(|&k| {
                let mut v = vec![0.0; NJOINT];
                for (a, &i) in idx.iter().enumerate() {
                    v[i] = eig.eigenvectors[(a, k)];
                }
                v
            })
            .collect();
        JointReport {
            iterations: self.iterations,
            rms_start_deg: rms(self.cost_start),
            rms_deg: rms(self.cost),
            noise: self.noise,
            standard_errors,
            covariance,
            scaled_eigenvalues: order.iter().map(|&k| eig.eigenvalues[k]).collect(),
            weakest,
        }
    }
}

impl super::Calibrator {
    /// Every usable observation of an even subsample of the units (at most [`MAX_POOLED`] in
    /// all, as the pooled fit takes them) polarized at least as [`CalibrateConfig::dop_floor`]
    /// asks, with the scale of their residuals ([`cost_scale`]).
    pub(super) fn joint_observations(&self) -> (Vec<JointObservation>, f64) {
        let cap = self.capacity;
        let frames = self.frames;
        let total = self
            .obs
            .iter()
            .enumerate()
            .filter(|(k, o)| k % cap < frames && o.target.is_finite())
            .count();
        let stride = total.div_ceil(MAX_POOLED).max(1);
        const SCALE: f64 = 1.0 / 65535.0;
        // The observation floor only: in Stokes space a weakly polarized unit is no outlier
        // (its residual is small and its noise Gaussian), so the neutral points may stay in.
        let floor2 = self.cfg.dop_floor.powi(2);
        let mut out = Vec::with_capacity(total / stride + 1);
        let mut wsum = 0.0;
        for i in (0..self.geom.len()).step_by(stride) {
            for f in 0..frames {
                let s = self.obs[i * cap + f];
                if !s.target.is_finite() {
                    continue;
                }
                let v = s.codes.map(|c| f64::from(c) * SCALE);
                let s0 = 0.5 * (v[0] + v[1] + v[2] + v[3]);
                let (s1, s2) = (v[0] - v[2], v[1] - v[3]);
                if s1 * s1 + s2 * s2 < floor2 * s0 * s0 {
                    continue;
                }
                wsum += (s1 * s1 + s2 * s2) / s0.max(1e-3);
                out.push(JointObservation {
                    unit: i as u32,
                    frame: f as u32,
                    i: v,
                });
            }
        }
        let scale = cost_scale(wsum, out.len());
        (out, scale)
    }
}

/// The scale of the normalised residuals (see [`residual`]): ¼ over the mean of ρ²/s₀ of the
/// `n` raw observations whose sum of ρ²/s₀ is `wsum` (1 when there is none).
fn cost_scale(wsum: f64, n: usize) -> f64 {
    let mean = wsum / n.max(1) as f64;
    if mean.is_finite() && mean > 0.0 {
        0.25 / mean
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The normalised residual's gradients in K and θ are those of its value (central
    /// differences), and it is the component of the corrected Stokes vector across θ over its
    /// noise: ρ·sin(θ − φ)·√(scale/V).
    #[test]
    fn the_residual_and_its_gradients_agree_with_differences() {
        let k = [
            [1.02, 0.01, -0.98, -0.02, 0.003],
            [0.015, 0.99, -0.01, -1.01, -0.002],
        ];
        let v = [0.31, 0.22, 0.12, 0.25, 1.0];
        let (theta, kappa, scale) = (0.7, 0.05, 0.3);
        let Residual {
            e,
            p,
            r2,
            de,
            dtheta: dt,
        } = residual(&k, &v, theta, kappa, scale, true).expect("polarized");
        let x: f64 = k[0].iter().zip(&v).map(|(a, b)| a * b).sum();
        let y: f64 = k[1].iter().zip(&v).map(|(a, b)| a * b).sum();
        let r = x.hypot(y) * (theta - y.atan2(x)).sin();
        assert!((r * r - r2).abs() < 1e-15, "{r} {r2}");
        assert!((e - r * (scale / (p[0] + kappa * p[1])).sqrt()).abs() < 1e-14);
        let val = |k: &[[f64; 5]; 2], t: f64| residual(k, &v, t, kappa, scale, false).unwrap().e;
        for m in 0..10 {
            let (mut up, mut dn) = (k, k);
            up[m / 5][m % 5] += 1e-6;
            dn[m / 5][m % 5] -= 1e-6;
            let d = (val(&up, theta) - val(&dn, theta)) / 2e-6;
            assert!((d - de[m]).abs() < 1e-7, "K{m}: {d} against {}", de[m]);
        }
        let d = (val(&k, theta + 1e-6) - val(&k, theta - 1e-6)) / 2e-6;
        assert!((d - dt).abs() < 1e-7, "θ: {d} against {dt}");
    }

    /// The noise's share of the normalised cost does not depend on the correction: with the
    /// channels' variance c₁·v + c₀ the mean of e² over the noise (scale 1) is c₁, for a
    /// nominal K and for one with an offset that lengthens the corrected Stokes vector by a
    /// sixth, where the AOP's noise share, and with it Σ w·sin²Δ, falls by a quarter.
    #[test]
    fn the_normalised_residual_carries_the_same_noise_whatever_the_correction() {
        use rand::{Rng, SeedableRng};
        let (c1, c0) = (1e-4, 5e-6);
        let kappa = c0 / c1;
        let v0 = [0.40, 0.25, 0.10, 0.25, 1.0];
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut aop_share = Vec::new();
        for k in [
            [[1.0, 0.0, -1.0, 0.0, 0.0], [0.0, 1.0, 0.0, -1.0, 0.0]],
            [[1.0, 0.0, -1.0, 0.0, 0.05], [0.0, 1.0, 0.0, -1.0, 0.0]],
        ] {
            let dot = |r: &[f64; 5], v: &[f64; 5]| r.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
            // The noise-free light's corrected AOP.
            let theta = dot(&k[1], &v0).atan2(dot(&k[0], &v0));
            let n = 100_000;
            let (mut sum, mut aop) = (0.0, 0.0);
            for _ in 0..n {
                let mut v = v0;
                for j in 0..4 {
                    // Box–Muller.
                    let (a, b): (f64, f64) = (rng.gen::<f64>().max(1e-300), rng.gen());
                    let z = (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos();
                    v[j] += z * (c1 * v0[j] + c0).sqrt();
                }
                let e = residual(&k, &v, theta, kappa, 1.0, false).unwrap().e;
                sum += e * e;
                let phi = dot(&k[1], &v).atan2(dot(&k[0], &v));
                aop += 0.5 * (1.0 - (phi - theta).cos());
            }
            let mean = sum / n as f64;
            assert!(
                (mean / c1 - 1.0).abs() < 0.02,
                "K {k:?}: {mean} against {c1}"
            );
            aop_share.push(aop / n as f64);
        }
        let ratio = aop_share[1] / aop_share[0];
        assert!((ratio - 0.73).abs() < 0.03, "{aop_share:?}");
    }
}
