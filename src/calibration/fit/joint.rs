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
//! together, with the exact Jacobian of the corrected AOP in the sensor parameters (through the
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
//! The cost is corrected for the share of the residual the channels' noise causes (see
//! [`noise_terms`]); the noise's two coefficients are estimated from the residuals in each
//! pass.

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

/// One observation of the joint fit: a unit in a frame, its four raw channels (full scale) and
/// its weight (normalised to mean one over the fit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct JointObservation {
    /// Index of the unit in the geometry.
    pub unit: u32,
    /// Index of the frame.
    pub frame: u32,
    /// Raw channels [I0, I45, I90, I135].
    pub i: [f64; 4],
    /// Weight.
    pub w: f64,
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
    /// Σ w·sin²Δψ at the start and at the solution.
    pub cost_start: f64,
    /// At the solution.
    pub cost: f64,
    /// The noise coefficients at the solution: doubled-AOP variance per unit of the shot and
    /// the floor term of [`noise_terms`].
    pub noise: [f64; 2],
    /// Gauss–Newton information matrix at the solution (data and priors; rows and columns of
    /// fixed parameters zero).
    pub information: MJ,
    /// Which parameters were free.
    pub free: [bool; NJOINT],
}

/// Cost, normal matrix and gradient of half the cost, in the joint parameters.
struct Eval {
    /// Σ w·sin²Δψ.
    data_cost: f64,
    /// The data cost less the noise's share, with the priors: what the fit minimizes.
    cost: f64,
    n: MJ,
    g: VJ,
    /// The noise model the cost's correction used (see [`noise_terms`]).
    noise: [f64; 2],
}

/// Sums of one chunk of observations.
struct Partial {
    cost: f64,
    n: MA,
    g: VA,
    /// Σ w·p for the two noise terms p (see [`noise_terms`]).
    p: [f64; 2],
    /// Σ ⅛w·∂p/∂K.
    dp: [SVector<f64, 10>; 2],
    /// The regression of 2(1 − cos Δ) on the two terms: Σ w·p pᵀ and Σ w·p·(2(1 − cos Δ)).
    ppt: [[f64; 2]; 2],
    py: [f64; 2],
}

impl Partial {
    fn zero() -> Self {
        Self {
            cost: 0.0,
            n: MA::zeros(),
            g: VA::zeros(),
            p: [0.0; 2],
            dp: [SVector::zeros(); 2],
            ppt: [[0.0; 2]; 2],
            py: [0.0; 2],
        }
    }

    fn add(&mut self, o: &Partial) {
        self.cost += o.cost;
        self.n += o.n;
        self.g += o.g;
        for a in 0..2 {
            self.p[a] += o.p[a];
            self.dp[a] += o.dp[a];
            self.py[a] += o.py[a];
            for b in 0..2 {
                self.ppt[a][b] += o.ppt[a][b];
            }
        }
    }
}

/// The variance of the corrected doubled AOP φ = atan2(y, x), (x, y) = K·v, that the noise of
/// the raw channels causes, as two terms: shot noise (each channel's variance proportional to
/// its value) and a floor (read noise and quantisation, the same for every channel), each per
/// unit of its coefficient, with their gradients in K (row-major, 10).
///
/// Why it matters: the expected cost of an observation is ½(1 − cos Δ₀) + ¼·var φ, and var φ
/// depends on K (the correction scales the noise, and offsets move the polarized magnitude it
/// is divided by). Minimizing the plain cost therefore also minimizes the noise's share, and
/// with per-observation AOP noise of about a degree that pulls the offset differences and
/// gain ratios by several standard errors (eight frames of a pinhole: the held-out error 8.5×
/// the true calibration's). Subtracting ¼·w·var φ, with the noise coefficients estimated from
/// the residuals, removes the bias to first order (a corrected score).
#[inline]
fn noise_terms(k: &[[f64; 5]; 2], v: &[f64; 5]) -> Option<([f64; 2], [SVector<f64, 10>; 2])> {
    let x = k[0].iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    let y = k[1].iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    let rho2 = x * x + y * y;
    if rho2.is_nan() || rho2 <= 1e-30 {
        return None;
    }
    let rho4 = rho2 * rho2;
    // ∂φ/∂v_j = b_j/ρ², b_j = x·K1j − y·K0j; the offset column carries no noise.
    let b: [f64; 4] = std::array::from_fn(|j| x * k[1][j] - y * k[0][j]);
    let mut vals = [0.0; 2];
    let mut grads = [SVector::<f64, 10>::zeros(); 2];
    for (t, (val, grad)) in vals.iter_mut().zip(grads.iter_mut()).enumerate() {
        let q = |j: usize| if t == 0 { v[j].max(0.0) } else { 1.0 };
        let s: f64 = (0..4).map(|j| b[j] * b[j] * q(j)).sum();
        let bk1: f64 = (0..4).map(|j| b[j] * q(j) * k[1][j]).sum();
        let bk0: f64 = (0..4).map(|j| b[j] * q(j) * k[0][j]).sum();
        *val = s / rho4;
        for m in 0..5 {
            let (bq, vm) = if m < 4 {
                (b[m] * q(m), v[m])
            } else {
                (0.0, v[m])
            };
            let ds0 = 2.0 * vm * bk1 - 2.0 * y * bq;
            let ds1 = 2.0 * x * bq - 2.0 * vm * bk0;
            grad[m] = ds0 / rho4 - 4.0 * s * x * vm / (rho4 * rho2);
            grad[5 + m] = ds1 / rho4 - 4.0 * s * y * vm / (rho4 * rho2);
        }
    }
    Some((vals, grads))
}

/// The noise coefficients (shot, floor; both ≥ 0) that best explain 2(1 − cos Δ) from the
/// sums of a pass.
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

    /// The cost at `x` and, with `derivs`, the normal equations, corrected for the noise's
    /// share (see [`noise_terms`]): with `derivs` the noise coefficients are estimated in the
    /// same pass, else `noise` is used.
    #[allow(clippy::needless_range_loop)]
    fn evaluate(&self, x: &VJ, derivs: bool, noise: [f64; 2]) -> Option<Eval> {
        let red = self.red();
        let u: V8 = x.fixed_rows::<NFIT>(0).into_owned();
        let s: SVector<f64, NSKY> = x.fixed_rows::<NSKY>(NFIT).into_owned();
        let (k, d20) = correction_matrix(&red.theta(&u), &[1.0; NPARAM], derivs)?;
        let models = self.models(&s, derivs);
        let sign = self.cfg.sensor.layout.e_vector_sign;
        let free = self.free();
        let geom = self.geom;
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
                    let dot = |r: &[f64; 5]| r.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>();
                    let (xx, yy) = (dot(&k[0]), dot(&k[1]));
                    let rho2 = xx * xx + yy * yy;
                    let Some((p, dp)) = noise_terms(&k, &v) else {
                        acc.cost += o.w;
                        continue;
                    };
                    let delta = wrap_pi(yy.atan2(xx) - theta);
                    let (sd, cd) = delta.sin_cos();
                    acc.cost += o.w * 0.5 * (1.0 - cd);
                    for t in 0..2 {
                        acc.p[t] += o.w * p[t];
                    }
                    if !derivs {
                        continue;
                    }
                    let yv = 2.0 * (1.0 - cd);
                    for a in 0..2 {
                        acc.dp[a].axpy(0.125 * o.w, &dp[a], 1.0);
                        acc.py[a] += o.w * p[a] * yv;
                        for b in 0..2 {
                            acc.ppt[a][b] += o.w * p[a] * p[b];
                        }
                    }
                    let mut grad = VA::zeros();
                    let inv2 = 1.0 / rho2;
                    for j in 0..5 {
                        grad[j] = -yy * v[j] * inv2;
                        grad[5 + j] = xx * v[j] * inv2;
                    }
                    for j in 0..NSKY {
                        if free[NFIT + j] {
                            let t = ms[1 + j].target_f64(geom, unit, sign);
                            if t.is_finite() {
                                grad[10 + j] = -wrap_pi(t - theta) / SKY_STEP[j];
                            }
                        }
                    }
                    let a = 0.125 * o.w * (1.0 + cd);
                    acc.n.ger(a, &grad, &grad, 1.0);
                    acc.g.axpy(0.25 * o.w * sd, &grad, 1.0);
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
        let mut cost = sum.cost - 0.25 * (noise[0] * sum.p[0] + noise[1] * sum.p[1]);
        let na = sum.n;
        let mut ga = sum.g;
        for t in 0..2 {
            for j in 0..10 {
                ga[j] -= noise[t] * sum.dp[t][j];
            }
        }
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
        let mut cur = self.evaluate(&x, true, [0.0; 2])?;
        let cost_start = cur.data_cost;
        let mut mu = 1e-3;
        let mut iterations = 0;
        for _ in 0..MAX_JOINT_ITERATIONS {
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
        let standard_errors = match &cov {
            Some(c) => {
                let cn = &jac * c * jac.transpose();
                (0..12)
                    .map(|r| {
                        let fixed = if r >= 7 {
                            !self.free[NFIT + r - 7]
                        } else {
                            (r == 5 && !self.free[4]) || (r == 6 && !self.free[5])
                        };
                        if fixed {
                            f64::NAN
                        } else {
                            cn[(r, r)].max(0.0).sqrt()
                        }
                    })
                    .collect()
            }
            None => vec![f64::NAN; 12],
        };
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
            scaled_eigenvalues: order.iter().map(|&k| eig.eigenvalues[k]).collect(),
            weakest,
        }
    }
}

impl super::Calibrator {
    /// Every usable observation of an even subsample of the units (at most [`MAX_POOLED`] in
    /// all, as the pooled fit takes them) polarized at least as the atmosphere fit asks
    /// ([`CalibrateConfig::atmosphere_dop_floor`]), weights normalised to mean one.
    pub(super) fn joint_observations(&self) -> Vec<JointObservation> {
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
        // The sky is fitted here too: the atmosphere fit's floor keeps the neutral points out.
        let floor2 = self
            .cfg
            .atmosphere_dop_floor
            .max(self.cfg.dop_floor)
            .powi(2);
        let mut out = Vec::with_capacity(total / stride + 1);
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
                out.push(JointObservation {
                    unit: i as u32,
                    frame: f as u32,
                    i: v,
                    w: (s1 * s1 + s2 * s2) / s0.max(1e-3),
                });
            }
        }
        let mean = out.iter().map(|o| o.w).sum::<f64>() / out.len().max(1) as f64;
        if mean.is_finite() && mean > 0.0 {
            for o in &mut out {
                o.w /= mean;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The noise terms' gradients in K are those of their values (central differences), and
    /// the shot term is the variance of φ for channel variances equal to the channels.
    #[test]
    #[allow(clippy::needless_range_loop)]
    fn the_noise_terms_and_their_gradients_agree_with_differences() {
        let k = [
            [1.02, 0.01, -0.98, -0.02, 0.003],
            [0.015, 0.99, -0.01, -1.01, -0.002],
        ];
        let v = [0.31, 0.22, 0.12, 0.25, 1.0];
        let (p, dp) = noise_terms(&k, &v).expect("polarized");
        let (x, y) = (
            k[0].iter().zip(&v).map(|(a, b)| a * b).sum::<f64>(),
            k[1].iter().zip(&v).map(|(a, b)| a * b).sum::<f64>(),
        );
        // var φ = Σ (∂φ/∂v_j)²·v_j by differences of φ.
        let phi = |v: &[f64; 5]| {
            let x = k[0].iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
            let y = k[1].iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
            y.atan2(x)
        };
        let mut var = 0.0;
        for j in 0..4 {
            let (mut up, mut dn) = (v, v);
            up[j] += 1e-6;
            dn[j] -= 1e-6;
            let d = (phi(&up) - phi(&dn)) / 2e-6;
            var += d * d * v[j];
        }
        assert!(x.hypot(y) > 0.1);
        assert!((p[0] - var).abs() < 1e-8 * var.max(1.0), "{} {var}", p[0]);
        for t in 0..2 {
            for m in 0..10 {
                let (mut up, mut dn) = (k, k);
                up[m / 5][m % 5] += 1e-6;
                dn[m / 5][m % 5] -= 1e-6;
                let d = (noise_terms(&up, &v).unwrap().0[t] - noise_terms(&dn, &v).unwrap().0[t])
                    / 2e-6;
                assert!(
                    (d - dp[t][m]).abs() < 1e-5 * d.abs().max(1.0),
                    "term {t}, K{m}: {d} against {}",
                    dp[t][m]
                );
            }
        }
    }
}
