//! The per-unit fit of the paper's eq. (25): the 20 error parameters of one polarization unit
//! from its four raw channels in M frames and the theoretical AOP of each frame.
//!
//! # What the AOP can tell
//!
//! Channel k reports I_k = λ_k·β_k·I·(1 + η_k·d·cos(2ψ − 2α̃_k)) + δ_k. The corrected Stokes
//! vector is s̃ = F·(I_cmos) + g (see [`crate::calibration`]), and the corrected AOP is
//! ½·atan2(s̃₂, s̃₁): it depends on the parameters only through the 2×5 matrix
//! K = [F₁,₂ | g₁,₂] acting on (I₀, I₄₅, I₉₀, I₁₃₅, 1), and only up to a positive scale of K.
//! The raw data of a unit lie in a 3-dimensional affine subspace (spanned by I, I·d·cos 2ψ,
//! I·d·sin 2ψ, offset by δ), so of K only its action on that subspace matters: 2×4 numbers less
//! one scale — **seven** AOP-relevant degrees of freedom out of twenty. Linearising around the
//! nominal sensor, the AOP error is
//!
//! ```text
//! Δψ ≈ − ¼·Σ_k Δα_k                                            constant (mean polarizer angle)
//!      + ¼·[(Δα₀ + Δα₉₀) − (Δα₄₅ + Δα₁₃₅)]·cos 4ψ              (rotation of one pair against the other)
//!      + ¼·[(Δg₉₀ − Δg₀)·sin 2ψ + (Δg₄₅ − Δg₁₃₅)·cos 2ψ] / (g·d)   (gain ratio within a pair)
//!      + ⅛·[(Δp₄₅ + Δp₁₃₅) − (Δp₀ + Δp₉₀)]·sin 4ψ / p             (polarized-gain balance of the pairs)
//!      + ½·[(Δδ₉₀ − Δδ₀)·sin 2ψ + (Δδ₄₅ − Δδ₁₃₅)·cos 2ψ] / (I·d)   (offset difference within a pair)
//! ```
//!
//! with g_k = λ_k·β_k the channel's gain and p_k = λ_k·β_k·η_k its polarized gain. Hence:
//!
//! * λ_k and β_k only ever appear as the product g_k (even the intensities cannot split them);
//! * a common gain (all λ or all β scaled together, with δ) leaves the AOP unchanged;
//! * the common offset of a pair (δ₀ + δ₉₀, δ₄₅ + δ₁₃₅) is invisible;
//! * η enters only through the balance of polarized gains between the pairs;
//! * the difference of the two angles within a pair (Δα₀ − Δα₉₀, Δα₄₅ − Δα₁₃₅) is invisible to
//!   first order.
//!
//! The seven AOP-relevant combinations are [`AopCombinations`]; the rest is not determined by
//! the data. The fit therefore does not let all twenty parameters float (they would drift along
//! the thirteen invisible directions, and a Gauss–Newton iteration crawls along such curved
//! valleys): it fits eight parameters that produce every AOP-relevant change (see [`Reduced`])
//! and keeps the invisible combinations exactly at nominal, with a weak prior toward nominal for
//! the one invisible direction left among the eight (the common gain). The result is a full set
//! of 20 parameters, inside the bounds of Sec. IV-C, whose correction gives the same AOP as the
//! true parameters would.
//!
//! # Method
//!
//! Residual per frame m: r_m = √w_m·sin(ψ̂_m − ψ_m^sim) (the wrapped AOP difference; bounded, so a
//! frame where the model is off by a right angle cannot drag the fit), with w_m the unit's
//! polarized intensity squared over its intensity (its inverse AOP noise variance under shot
//! noise), normalised to mean one. Levenberg–Marquardt (Nielsen's damping update) with the
//! analytic Jacobian, through K: the normal equations are accumulated in K's ten coordinates
//! over the frames and mapped to the fitted parameters with ∂K/∂y (analytic as well), so one
//! iteration costs one pass over the frames with about 60 multiply-adds each. The start is a
//! linear least-squares estimate of the offset differences and the rotation (large offsets make
//! the AOP of weakly polarized light turn around, and a descent from nominal can end in a side
//! valley); a fit that still ends against an offset bound, or explains little, is restarted from
//! nominal and from offsets spread over their range, keeping the best. The descent that ends
//! lowest (and any other within [`POLISH_MARGIN`] of it) is finished by Newton's method on the
//! exact Hessian (accumulated in K-space in the same pass as the normal equations, with K's
//! second derivatives by central differences of the analytic ∂K/∂u), damped only where it is
//! not positive definite, until the Newton decrement vanishes: Gauss–Newton
//! alone converges only linearly along weakly determined directions (where the residuals' own
//! curvature rivals the information), and a fit stopped there by an iteration or relative-gain
//! limit jumps with tiny changes of the data. Bounds (Sec. IV-C) by
//! projection with an active set. Nothing is allocated.

use crate::calibration::{ErrorBounds, UnitErrors};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Matrix4x3, SMatrix, SVector};

mod combinations;
pub use combinations::{aop_error_deg, AopCombinations};

/// Number of error parameters of a unit.
pub const NPARAM: usize = 20;

type M10 = SMatrix<f64, 10, 10>;
type M10x20 = SMatrix<f64, 10, NPARAM>;

/// One frame's data of one unit, ready for the fit.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UnitObservation {
    /// Raw channels [I0, I45, I90, I135] in full-scale units.
    pub i: [f64; 4],
    /// cos of the theoretical doubled polarizer-frame AOP 2ψ^sim.
    pub c: f64,
    /// sin of it.
    pub s: f64,
    /// Weight.
    pub w: f64,
}

/// Settings of the per-unit fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitFitConfig {
    /// Parameter bounds (Sec. IV-C).
    pub bounds: ErrorBounds,
    /// Weight of the prior toward nominal, per unit of total observation weight, on the
    /// parameters normalised by their bound half-widths.
    pub prior_weight: f64,
    /// Iteration limit of the Levenberg–Marquardt descent (Newton's method follows it).
    pub max_iterations: usize,
    /// The residual minimized.
    pub cost: UnitCost,
}

impl Default for UnitFitConfig {
    fn default() -> Self {
        Self {
            bounds: ErrorBounds::PAPER,
            prior_weight: 1e-6,
            max_iterations: 30,
            cost: UnitCost::Aop,
        }
    }
}

/// The residual a fit minimizes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UnitCost {
    /// Σ w·sin²Δψ, the paper's eq. (25). The AOP noise's share of it depends on the
    /// correction, which pulls the fit a little (see [`super::joint`]).
    Aop,
    /// The corrected Stokes vector's component across the target, normalised by its noise
    /// (the joint fit's residual, see [`super::joint`]): no pull from the noise. `kappa` is the
    /// noise floor's share (floor over shot coefficient, full scale), `scale` ¼ over the mean
    /// of ρ²/s₀ of the raw observations (so that the cost is the size of the AOP cost's with
    /// its weights normalised).
    Stokes {
        /// Floor over shot noise coefficient.
        kappa: f64,
        /// The residuals' scale.
        scale: f64,
    },
}

/// Result of one unit's fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitFit {
    /// The fitted parameters.
    pub errors: UnitErrors,
    /// Weighted RMS AOP residual with the nominal parameters, degrees.
    pub rms_before_deg: f64,
    /// Weighted RMS AOP residual with the fitted parameters, degrees.
    pub rms_after_deg: f64,
    /// Observations used.
    pub n: usize,
    /// Levenberg–Marquardt and Newton iterations, over every start.
    pub iterations: usize,
    /// Parameters that ended on a bound.
    pub at_bound: usize,
}

/// Number of parameters actually fitted (see [`Reduced`]).
pub const NFIT: usize = 8;

pub(super) type M8 = SMatrix<f64, NFIT, NFIT>;
pub(super) type V8 = SVector<f64, NFIT>;

/// The fitted parameterisation: eight numbers that produce every AOP-relevant change while
/// leaving the directions the AOP cannot see exactly at nominal.
///
/// * u₀…u₃: the channel gains, λ_k = 1 + h_λ·u_k and β_k = 0.5·λ_k (λ and β only ever act as a
///   product, so the fit splits it evenly between them); the gain ratios within the pairs and the
///   polarized-gain balance between the pairs come from here. The common gain is the one
///   direction of these four that the AOP cannot see; the weak prior keeps it at nominal.
/// * u₄, u₅: the offset differences, δ₀ = −δ₉₀ = h_δ·u₄ and δ₄₅ = −δ₁₃₅ = h_δ·u₅ (the pairs'
///   common offsets stay zero).
/// * u₆, u₇: the polarizer angles of the pairs, Δα₀ = Δα₉₀ = h_α·u₆ and Δα₄₅ = Δα₁₃₅ = h_α·u₇:
///   their mean is the AOP rotation, their difference the cos 4ψ term.
/// * η stays at 1: it only enters through the polarized-gain balance, which the gains produce.
///
/// Seven combinations are AOP-relevant and the map from these eight parameters onto them has
/// full rank at nominal, so every sensor near nominal has an AOP-equivalent calibration in this
/// family, reached exactly on noise-free data.
#[derive(Debug, Clone, Copy)]
pub(super) struct Reduced {
    /// Half-widths h of the eight parameters.
    pub(super) h: [f64; NFIT],
    /// Lower bounds of the eight parameters.
    pub(super) lo: [f64; NFIT],
    /// Upper bounds of the eight parameters.
    pub(super) hi: [f64; NFIT],
}

impl Reduced {
    pub(super) fn new(b: &ErrorBounds) -> Self {
        let sym = |(lo, hi): (f64, f64), nominal: f64| {
            let half = (hi - nominal).min(nominal - lo);
            half.max(0.0)
        };
        // λ and β = 0.5·λ must both stay inside their bounds.
        let lam_lo = b.lambda.0.max(b.beta.0 / 0.5);
        let lam_hi = b.lambda.1.min(b.beta.1 / 0.5);
        let hl = (0.5 * (lam_hi - lam_lo)).max(1e-9);
        let hd = sym(b.delta, 0.0).max(1e-9);
        let ha = b.alpha_dev.max(1e-9);
        let mut r = Self {
            h: [hl, hl, hl, hl, hd, hd, ha, ha],
            lo: [-1.0; NFIT],
            hi: [1.0; NFIT],
        };
        for k in 0..4 {
            r.lo[k] = ((lam_lo - 1.0) / hl).min(0.0);
            r.hi[k] = ((lam_hi - 1.0) / hl).max(0.0);
        }
        r
    }

    pub(super) fn theta(&self, u: &V8) -> [f64; NPARAM] {
        let mut t = UnitErrors::NOMINAL.to_array();
        for k in 0..4 {
            let l = 1.0 + self.h[k] * u[k];
            t[k] = l;
            t[8 + k] = 0.5 * l;
        }
        let (o1, o2) = (self.h[4] * u[4], self.h[5] * u[5]);
        t[4] = o1;
        t[6] = -o1;
        t[5] = o2;
        t[7] = -o2;
        let (a1, a2) = (self.h[6] * u[6], self.h[7] * u[7]);
        t[16] += a1;
        t[18] += a1;
        t[17] += a2;
        t[19] += a2;
        t
    }

    /// dθ/du (20×8).
    pub(super) fn jacobian(&self) -> SMatrix<f64, NPARAM, NFIT> {
        let mut t = SMatrix::<f64, NPARAM, NFIT>::zeros();
        for k in 0..4 {
            t[(k, k)] = self.h[k];
            t[(8 + k, k)] = 0.5 * self.h[k];
        }
        t[(4, 4)] = self.h[4];
        t[(6, 4)] = -self.h[4];
        t[(5, 5)] = self.h[5];
        t[(7, 5)] = -self.h[5];
        t[(16, 6)] = self.h[6];
        t[(18, 6)] = self.h[6];
        t[(17, 7)] = self.h[7];
        t[(19, 7)] = self.h[7];
        t
    }
}

/// K (rows 1, 2 of the folded correction with the offset as a fifth column) and, optionally,
/// its derivative with respect to the normalised parameters (column j: vec(K) row-major).
pub(super) fn correction_matrix(
    theta: &[f64; NPARAM],
    h: &[f64; NPARAM],
    want_d: bool,
) -> Option<([[f64; 5]; 2], M10x20)> {
    let lam = &theta[0..4];
    let del = &theta[4..8];
    let bet = &theta[8..12];
    let eta = &theta[12..16];
    let alp = &theta[16..20];
    let mut hm = Matrix4x3::<f64>::zeros();
    let mut trig = [(0.0, 0.0); 4];
    for k in 0..4 {
        let (s, c) = (2.0 * alp[k]).sin_cos();
        trig[k] = (s, c);
        hm[(k, 0)] = bet[k];
        hm[(k, 1)] = eta[k] * bet[k] * c;
        hm[(k, 2)] = eta[k] * bet[k] * s;
    }
    if lam.iter().any(|l| l.is_nan() || l.abs() <= 1e-9) {
        return None;
    }
    let g: Matrix3<f64> = hm.transpose() * hm;
    let ginv = g.try_inverse()?;
    let q: Matrix3x4<f64> = ginv * hm.transpose();
    let mut k = [[0.0; 5]; 2];
    for r in 0..2 {
        let mut off = 0.0;
        for j in 0..4 {
            let f = q[(r + 1, j)] / lam[j];
            k[r][j] = f;
            off -= f * del[j];
        }
        k[r][4] = off;
    }
    let mut d = M10x20::zeros();
    if !want_d {
        return Some((k, d));
    }
    let e: Matrix4<f64> = Matrix4::identity() - hm * q;
    for kk in 0..4 {
        // λ_k
        for r in 0..2 {
            let f = k[r][kk];
            d[(5 * r + kk, kk)] = -f / lam[kk] * h[kk];
            d[(5 * r + 4, kk)] = f * del[kk] / lam[kk] * h[kk];
        }
        // δ_k
        for r in 0..2 {
            d[(5 * r + 4, 4 + kk)] = -k[r][kk] * h[4 + kk];
        }
        // β_k, η_k, α_k through row k of H.
        let (s, c) = trig[kk];
        let rows = [
            (8 + kk, [1.0, eta[kk] * c, eta[kk] * s]),
            (12 + kk, [0.0, bet[kk] * c, bet[kk] * s]),
            (
                16 + kk,
                [
                    0.0,
                    -2.0 * eta[kk] * bet[kk] * s,
                    2.0 * eta[kk] * bet[kk] * c,
                ],
            ),
        ];
        for (j, rho) in rows {
            // ρ·Q (1×4)
            let mut rq = [0.0; 4];
            for (col, v) in rq.iter_mut().enumerate() {
                *v = rho[0] * q[(0, col)] + rho[1] * q[(1, col)] + rho[2] * q[(2, col)];
            }
            for r in 0..2 {
                let rr = r + 1;
                let gr = ginv[(rr, 0)] * rho[0] + ginv[(rr, 1)] * rho[1] + ginv[(rr, 2)] * rho[2];
                let mut off = 0.0;
                for col in 0..4 {
                    let dq = gr * e[(kk, col)] - q[(rr, kk)] * rq[col];
                    let df = dq / lam[col];
                    d[(5 * r + col, j)] = df * h[j];
                    off -= df * del[col];
                }
                d[(5 * r + 4, j)] = off * h[j];
            }
        }
    }
    Some((k, d))
}

/// Sums over the observations, in K-space (x = K row 0 · v, y = K row 1 · v).
struct KSums {
    /// Σ w·sin²Δ.
    cost: f64,
    /// Gauss–Newton normal matrix of half the cost.
    n: M10,
    /// Gradient of half the cost.
    g: SVector<f64, 10>,
    /// Exact Hessian of half the cost, when asked for.
    h: Option<M10>,
}

/// The 10×10 matrix of the K-space blocks [[xx, xy], [xy, yy]], each Σ (weight)·vvᵀ given by
/// the upper triangle of its 5×5 sum.
fn k_blocks(xx: &[f64; 15], xy: &[f64; 15], yy: &[f64; 15]) -> M10 {
    let mut n = M10::zeros();
    let mut t = 0;
    for i in 0..5 {
        for j in i..5 {
            n[(i, j)] = xx[t];
            n[(5 + i, 5 + j)] = yy[t];
            n[(i, 5 + j)] = xy[t];
            n[(j, 5 + i)] = xy[t];
            n[(5 + i, j)] = xy[t];
            n[(5 + j, i)] = xy[t];
            if i != j {
                n[(j, i)] = xx[t];
                n[(5 + j, 5 + i)] = yy[t];
            }
            t += 1;
        }
    }
    n
}

/// Σ w·sin²Δ over the observations with the normal equations in K-space and, when `exact`, the
/// exact Hessian. With φ = atan2(y, x) the corrected doubled AOP and θ the theoretical one,
/// half the cost of a frame is ¼w·(1 − cos(φ − θ)): its Gauss–Newton matrix is
/// ⅛w·(1 + cos)·∇φ∇φᵀ and its Hessian ¼w·(cos·∇φ∇φᵀ + sin·∇²φ), both times vvᵀ.
#[inline]
fn accumulate(k: &[[f64; 5]; 2], obs: &[UnitObservation], exact: bool, cost: UnitCost) -> KSums {
    if let UnitCost::Stokes { kappa, scale } = cost {
        return accumulate_stokes(k, obs, exact, kappa, scale);
    }
    let mut cost = 0.0;
    // Upper triangles of the per-frame weights times vvᵀ over v = (I0..I135, 1): the
    // Gauss–Newton blocks (xx, xy, yy) and the exact ones.
    let mut nxx = [0.0f64; 15];
    let mut nxy = [0.0f64; 15];
    let mut nyy = [0.0f64; 15];
    let mut hxx = [0.0f64; 15];
    let mut hxy = [0.0f64; 15];
    let mut hyy = [0.0f64; 15];
    let mut gx = [0.0f64; 5];
    let mut gy = [0.0f64; 5];
    for o in obs {
        let v = [o.i[0], o.i[1], o.i[2], o.i[3], 1.0];
        let x = k[0][0] * v[0] + k[0][1] * v[1] + k[0][2] * v[2] + k[0][3] * v[3] + k[0][4];
        let y = k[1][0] * v[0] + k[1][1] * v[1] + k[1][2] * v[2] + k[1][3] * v[3] + k[1][4];
        let rho2 = x * x + y * y;
        if rho2.is_nan() || rho2 <= 1e-30 {
            // No polarization left after the correction: the worst residual.
            cost += o.w;
            continue;
        }
        let inv = 1.0 / rho2.sqrt();
        let c2 = (x * o.c + y * o.s) * inv;
        let s2 = (y * o.c - x * o.s) * inv;
        cost += o.w * 0.5 * (1.0 - c2);
        let inv2 = inv * inv;
        let a = o.w * (1.0 + c2) * 0.125 * inv2 * inv2;
        let b = o.w * s2 * 0.25 * inv2;
        let (ayy, axy, axx) = (a * y * y, a * x * y, a * x * x);
        let mut t = 0;
        for i in 0..5 {
            for j in i..5 {
                let vv = v[i] * v[j];
                nxx[t] += ayy * vv;
                nxy[t] -= axy * vv;
                nyy[t] += axx * vv;
                t += 1;
            }
            gx[i] -= b * y * v[i];
            gy[i] += b * x * v[i];
        }
        if exact {
            let q = 0.25 * o.w * inv2 * inv2;
            let (xx, xy, yy) = (x * x, x * y, y * y);
            let exx = q * (c2 * yy + 2.0 * s2 * xy);
            let exy = q * (s2 * (yy - xx) - c2 * xy);
            let eyy = q * (c2 * xx - 2.0 * s2 * xy);
            let mut t = 0;
            for i in 0..5 {
                for j in i..5 {
                    let vv = v[i] * v[j];
                    hxx[t] += exx * vv;
                    hxy[t] += exy * vv;
                    hyy[t] += eyy * vv;
                    t += 1;
                }
            }
        }
    }
    let mut g = SVector::<f64, 10>::zeros();
    for i in 0..5 {
        g[i] = gx[i];
        g[5 + i] = gy[i];
    }
    KSums {
        cost,
        n: k_blocks(&nxx, &nxy, &nyy),
        g,
        h: exact.then(|| k_blocks(&hxx, &hxy, &hyy)),
    }
}

/// As [`accumulate`] for the Stokes residual (see [`UnitCost::Stokes`]): Σ e², its
/// Gauss–Newton matrix and gradient of half the cost in K-space, and as the "exact" Hessian the
/// Gauss–Newton matrix again (the residual is nearly linear in K: its own curvature is left
/// out, K's in the parameters is not, see [`evaluate`]).
fn accumulate_stokes(
    k: &[[f64; 5]; 2],
    obs: &[UnitObservation],
    exact: bool,
    kappa: f64,
    scale: f64,
) -> KSums {
    let mut cost = 0.0;
    let mut n = M10::zeros();
    let mut g = SVector::<f64, 10>::zeros();
    for o in obs {
        let v = [o.i[0], o.i[1], o.i[2], o.i[3], 1.0];
        let theta = o.s.atan2(o.c);
        let Some(r) = super::joint::residual(k, &v, theta, kappa, scale, true) else {
            continue;
        };
        cost += r.e * r.e;
        let d = SVector::<f64, 10>::from(r.de);
        n.ger(1.0, &d, &d, 1.0);
        g.axpy(r.e, &d, 1.0);
    }
    KSums {
        cost,
        n,
        g,
        h: exact.then_some(n),
    }
}

/// Data cost, normal matrix and gradient in the fitted parameters, prior included.
#[derive(Clone, Copy)]
struct Eval {
    data_cost: f64,
    cost: f64,
    n: M8,
    g: V8,
    /// The exact Hessian of half the cost, when asked for.
    h: Option<M8>,
}

/// Step of the central differences of ∂K/∂u in the exact Hessian.
const HESSIAN_EPS: f64 = 1e-5;

/// (∂K/∂θ)ᵀ·g_K at `u`: the gradient in θ of K's inner product with a fixed K-space gradient.
fn k_gradient(red: &Reduced, u: &V8, gk: &SVector<f64, 10>) -> Option<SVector<f64, NPARAM>> {
    let (_, d20) = correction_matrix(&red.theta(u), &[1.0; NPARAM], true)?;
    Some(d20.transpose() * gk)
}

/// The cost, normal equations and gradient at `u` and, when `exact`, the exact Hessian:
/// DᵀH_K·D + Σ_i g_K,i·∇²K_i with D = ∂K/∂u, the second derivatives of K by central
/// differences of the analytic D (no further pass over the frames).
fn evaluate(
    red: &Reduced,
    t: &SMatrix<f64, NPARAM, NFIT>,
    u: &V8,
    obs: &[UnitObservation],
    prior: &M8,
    exact: bool,
    cost: UnitCost,
) -> Option<Eval> {
    let theta = red.theta(u);
    let (k, d20) = correction_matrix(&theta, &[1.0; NPARAM], true)?;
    let sums = accumulate(&k, obs, exact, cost);
    let data_cost = sums.cost;
    // The common gain (mean of u₀…u₃) is invisible to the AOP: a firm prior holds it at
    // nominal, so that the iteration does not crawl along it.
    let mean_gain = 0.25 * (u[0] + u[1] + u[2] + u[3]);
    let common = COMMON_GAIN_PRIOR * obs.len() as f64;
    let pu: V8 = prior * u;
    let cost = data_cost + u.dot(&pu) + common * mean_gain * mean_gain;
    let d: SMatrix<f64, 10, NFIT> = d20 * t;
    let mut quadratic: M8 = *prior;
    for j in 0..4 {
        for k in 0..4 {
            quadratic[(j, k)] += common / 16.0;
        }
    }
    let n: M8 = d.transpose() * sums.n * d + quadratic;
    let mut g: V8 = d.transpose() * sums.g + pu;
    for j in 0..4 {
        g[j] += common * mean_gain / 4.0;
    }
    let h = match sums.h {
        Some(hk) => {
            let mut h: M8 = d.transpose() * hk * d + quadratic;
            for j in 0..NFIT {
                let (mut up, mut dn) = (*u, *u);
                up[j] += HESSIAN_EPS;
                dn[j] -= HESSIAN_EPS;
                let dg = k_gradient(red, &up, &sums.g)? - k_gradient(red, &dn, &sums.g)?;
                let col: V8 = t.transpose() * dg / (2.0 * HESSIAN_EPS);
                for i in 0..NFIT {
                    h[(i, j)] += col[i];
                }
            }
            Some(0.5 * (h + h.transpose()))
        }
        None => None,
    };
    Some(Eval {
        data_cost,
        cost,
        n,
        g,
        h,
    })
}

fn rms_deg(cost: f64, wsum: f64) -> f64 {
    if wsum <= 0.0 {
        return 90.0;
    }
    (cost / wsum).max(0.0).sqrt().min(1.0).asin().to_degrees()
}

/// A linear first estimate of the offset differences and the common rotation: with nominal
/// gains, the corrected (s₁, s₂) = (I₀ − I₉₀ − 2δ₀, I₄₅ − I₁₃₅ − 2δ₄₅) must be parallel to the
/// theoretical direction rotated by the polarizer error a; linearised in a, that is one linear
/// equation per frame in (δ₀, δ₄₅, a), solved by weighted least squares.
fn linear_start(obs: &[UnitObservation], red: &Reduced) -> V8 {
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for o in obs {
        let (p, q) = (o.i[0] - o.i[2], o.i[1] - o.i[3]);
        let s0 = 0.5 * (o.i[0] + o.i[1] + o.i[2] + o.i[3]);
        let w = 1.0 / s0.max(1e-3);
        // q·c − p·s − 2δ₄₅·c + 2δ₀·s + 2a·(p·c + q·s) = 0 (a: the correction's rotation)
        let row = nalgebra::Vector3::new(2.0 * o.s, -2.0 * o.c, 2.0 * (p * o.c + q * o.s));
        let rhs = p * o.s - q * o.c;
        ata += w * row * row.transpose();
        atb += w * rhs * row;
    }
    let mut u = V8::zeros();
    for j in 0..3 {
        ata[(j, j)] += 1e-9 * ata.trace().max(1e-30);
    }
    if let Some(x) = ata.cholesky().map(|c| c.solve(&atb)) {
        if x.iter().all(|v| v.is_finite()) {
            u[4] = (x[0] / red.h[4]).clamp(red.lo[4], red.hi[4]);
            u[5] = (x[1] / red.h[5]).clamp(red.lo[5], red.hi[5]);
            let a = (x[2] / red.h[6]).clamp(red.lo[6], red.hi[6]);
            u[6] = a;
            u[7] = a;
        }
    }
    u
}

/// One unit's fit problem: the parameterisation, its Jacobian dθ/du, the observations and the
/// prior.
struct Problem<'a> {
    red: Reduced,
    t: SMatrix<f64, NPARAM, NFIT>,
    obs: &'a [UnitObservation],
    prior: M8,
    cost: UnitCost,
}

impl Problem<'_> {
    fn evaluate(&self, u: &V8, exact: bool) -> Option<Eval> {
        evaluate(
            &self.red,
            &self.t,
            u,
            self.obs,
            &self.prior,
            exact,
            self.cost,
        )
    }

    /// The active set: a parameter on a bound whose gradient points outward is held there.
    fn free(&self, u: &V8, g: &V8) -> [bool; NFIT] {
        std::array::from_fn(|j| {
            let at_lo = u[j] <= self.red.lo[j] + 1e-12 && g[j] > 0.0;
            let at_hi = u[j] >= self.red.hi[j] - 1e-12 && g[j] < 0.0;
            !(at_lo || at_hi)
        })
    }

    /// The damped step from `u`: (A + diag(damping))·δ = −g over the free parameters, the
    /// others held, and the trial point u + δ projected onto the bounds. `None` when the
    /// damped matrix is not positive definite.
    fn bounded_step(
        &self,
        a: &M8,
        damping: impl Fn(usize) -> f64,
        g: &V8,
        free: &[bool; NFIT],
        u: &V8,
    ) -> Option<(V8, V8)> {
        let mut a = *a;
        let mut b = -g;
        for j in 0..NFIT {
            if free[j] {
                a[(j, j)] += damping(j);
            } else {
                a.row_mut(j).fill(0.0);
                a.column_mut(j).fill(0.0);
                a[(j, j)] = 1.0;
                b[j] = 0.0;
            }
        }
        let step = a.cholesky()?.solve(&b);
        let mut trial = u + step;
        for j in 0..NFIT {
            trial[j] = trial[j].clamp(self.red.lo[j], self.red.hi[j]);
        }
        Some((step, trial))
    }

    /// Levenberg–Marquardt from `u` (evaluated as `cur`) inside the bounds.
    fn descend(&self, mut u: V8, mut cur: Eval, max_iterations: usize) -> (V8, Eval, usize) {
        let mut mu = 1e-2;
        let mut nu = 2.0;
        let mut iterations = 0;
        let mut use_active_set = true;
        let mut tries = 0;
        while iterations < max_iterations {
            iterations += 1;
            let free = if use_active_set {
                self.free(&u, &cur.g)
            } else {
                [true; NFIT]
            };
            let mut improved = false;
            let mut small_step = false;
            while mu < 1e10 {
                let damping = |j: usize| mu * cur.n[(j, j)] + 1e-15;
                let Some((_, trial)) = self.bounded_step(&cur.n, damping, &cur.g, &free, &u) else {
                    mu *= 10.0;
                    continue;
                };
                let moved = (trial - u).amax();
                if !moved.is_finite() {
                    mu *= 10.0;
                    continue;
                }
                // Predicted reduction of the Gauss–Newton model: −2gᵀδ − δᵀNδ.
                let delta = trial - u;
                let predicted =
                    -2.0 * cur.g.dot(&delta) - (delta.transpose() * cur.n * delta)[(0, 0)];
                match self.evaluate(&trial, false) {
                    Some(e) if e.cost < cur.cost => {
                        let gain = cur.cost - e.cost;
                        small_step = moved < 1e-6 || gain < STOP_GAIN * cur.cost;
                        u = trial;
                        cur = e;
                        // Nielsen's update: keep the damping that the model's accuracy earns.
                        let rho = if predicted > 0.0 {
                            gain / predicted
                        } else {
                            0.0
                        };
                        mu = (mu * (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0)).max(1e-9);
                        nu = 2.0;
                        improved = true;
                        break;
                    }
                    _ => {
                        if moved < 1e-9 {
                            break;
                        }
                        mu *= nu;
                        nu *= 2.0;
                    }
                }
            }
            if !improved && use_active_set && free.iter().any(|f| !f) && tries < 3 {
                // Stuck against a bound: try once more with every parameter free (projected).
                use_active_set = false;
                tries += 1;
                mu = 1e-2;
                continue;
            }
            use_active_set = true;
            if !improved || small_step {
                break;
            }
        }
        (u, cur, iterations)
    }

    /// Newton's method with the exact Hessian (see [`evaluate`]) from the end of the
    /// Levenberg–Marquardt descent, inside the bounds: Gauss–Newton alone converges only
    /// linearly along weakly determined directions, where the residuals' own curvature is
    /// comparable to the information. Damped (Levenberg-style, on the Gauss–Newton diagonal)
    /// only where the Hessian is not positive definite or a step does not lower the cost. Ends
    /// when the Newton decrement of the free parameters falls below `tol`, or when no step
    /// lowers the cost.
    fn polish(&self, mut u: V8, cur: Eval, tol: f64) -> (V8, Eval, usize) {
        let mut cur = match cur.h {
            Some(_) => cur,
            None => match self.evaluate(&u, true) {
                Some(e) => e,
                None => return (u, cur, 0),
            },
        };
        let mut iterations = 0;
        let mut lam_prev: f64 = 0.0;
        while iterations < NEWTON_MAX {
            iterations += 1;
            let Some(h) = cur.h else {
                break;
            };
            let free = self.free(&u, &cur.g);
            let mut lam = if lam_prev > 1e-5 {
                lam_prev / 10.0
            } else {
                0.0
            };
            let mut accepted = false;
            let mut converged = false;
            for _ in 0..40 {
                let damping = |j: usize| lam * cur.n[(j, j)].max(1e-12);
                let Some((step, trial)) = self.bounded_step(&h, damping, &cur.g, &free, &u) else {
                    lam = if lam == 0.0 { 1e-6 } else { lam * 10.0 };
                    continue;
                };
                if -cur.g.dot(&step) < tol && (lam == 0.0 || lam_prev == 0.0) {
                    // The last step is still taken: it squares the remaining error, so that
                    // the result does not depend on where the iteration happened to stop.
                    if let Some(e) = self.evaluate(&trial, false) {
                        if e.cost <= cur.cost {
                            u = trial;
                            cur = e;
                        }
                    }
                    converged = true;
                    break;
                }
                if (trial - u).amax() < 1e-14 {
                    converged = true;
                    break;
                }
                match self.evaluate(&trial, true) {
                    Some(e) if e.cost < cur.cost => {
                        u = trial;
                        cur = e;
                        accepted = true;
                        lam_prev = lam;
                        break;
                    }
                    _ => lam = if lam == 0.0 { 1e-6 } else { lam * 10.0 },
                }
            }
            if converged || !accepted {
                break;
            }
        }
        (u, cur, iterations)
    }
}

/// Newton iterations at most after the descent.
const NEWTON_MAX: usize = 50;

/// A start whose descent ends above the best fit so far by more than this fraction of its
/// cost is not refined by Newton's method (the descent leaves far less than this).
pub const POLISH_MARGIN: f64 = 0.1;

/// Newton decrement, per unit of observation weight, that ends the iteration.
const NEWTON_TOL: f64 = 1e-14;

/// A step that lowers the cost by less than this fraction ends the descent: with noisy data
/// the last few per mille come in a shallow curved valley at many iterations each, for AOP
/// changes far below the noise.
const STOP_GAIN: f64 = 1e-3;

/// Weight per observation of the prior on the common gain.
pub(super) const COMMON_GAIN_PRIOR: f64 = 1e-2;

/// A fit that leaves more than this RMS AOP residual (degrees) and explains less than three
/// quarters of the initial cost is tried again from other starts.
const STUCK_RMS_DEG: f64 = 2.5;

/// Fits one unit's error parameters to its observations, starting from nominal (eq. 29),
/// inside `cfg.bounds`, in the parameterisation of [`Reduced`]: the AOP-relevant part of all
/// 20 parameters, the rest at nominal. Returns `None` without observations.
#[allow(clippy::needless_range_loop)]
pub fn fit_unit(obs: &[UnitObservation], cfg: &UnitFitConfig) -> Option<UnitFit> {
    let wsum: f64 = obs.iter().map(|o| o.w).sum();
    if obs.is_empty() || !wsum.is_finite() || wsum <= 0.0 {
        return None;
    }
    let red = Reduced::new(&cfg.bounds);
    let p = Problem {
        red,
        t: red.jacobian(),
        obs,
        prior: M8::identity() * (cfg.prior_weight * wsum),
        cost: cfg.cost,
    };
    let start = p.evaluate(&V8::zeros(), false)?;
    let start_cost = start.data_cost;
    let rms_before_deg = rms_deg(start_cost, wsum);
    // First from the linear estimate of the offsets and the rotation, then from nominal.
    let mut best: Option<(V8, Eval)> = None;
    let mut iterations = 0;
    let mut consider = |u0: V8, e0: Option<Eval>, best: &mut Option<(V8, Eval)>| {
        let Some(e0) = e0 else {
            return;
        };
        let (u1, e1, n) = p.descend(u0, e0, cfg.max_iterations);
        iterations += n;
        // Newton's method only refines the valley the descent found: a start that ended
        // clearly above the best so far is not worth it.
        if best
            .as_ref()
            .is_some_and(|(_, b)| e1.cost > b.cost * (1.0 + POLISH_MARGIN))
        {
            return;
        }
        let (u1, e1, n) = p.polish(u1, e1, NEWTON_TOL * wsum);
        iterations += n;
        if best.as_ref().is_none_or(|(_, b)| e1.cost < b.cost) {
            *best = Some((u1, e1));
        }
    };
    let lin = linear_start(obs, &red);
    consider(lin, p.evaluate(&lin, false), &mut best);
    // An offset against its bound, or a fit that explains little, may be a side valley.
    let stuck = |u: &V8, e: &Eval| {
        (4..6).any(|j| u[j] <= red.lo[j] + 1e-9 || u[j] >= red.hi[j] - 1e-9)
            || (e.data_cost > 0.25 * start_cost && rms_deg(e.data_cost, wsum) > STUCK_RMS_DEG)
    };
    if best.as_ref().is_none_or(|(u, e)| stuck(u, e)) {
        consider(V8::zeros(), Some(start), &mut best);
    }
    if best.as_ref().is_none_or(|(u, e)| stuck(u, e)) {
        // Large offsets turn the AOP of weakly polarized light around: start again from
        // offsets spread over their range and keep the best.
        for (a, b) in [
            (-0.8, 0.0),
            (0.8, 0.0),
            (0.0, -0.8),
            (0.0, 0.8),
            (-0.6, -0.6),
            (-0.6, 0.6),
            (0.6, -0.6),
            (0.6, 0.6),
        ] {
            let mut u0 = lin;
            u0[4] = a;
            u0[5] = b;
            consider(u0, p.evaluate(&u0, false), &mut best);
        }
    }
    let (u, cur) = best?;
    let u = nominal_common_gain(&red, u);
    let errors = UnitErrors::from_array(&red.theta(&u));
    let at_bound = (0..NFIT)
        .filter(|&j| u[j] <= red.lo[j] + 1e-9 || u[j] >= red.hi[j] - 1e-9)
        .count();
    Some(UnitFit {
        errors,
        rms_before_deg,
        rms_after_deg: rms_deg(cur.data_cost, wsum),
        n: obs.len(),
        iterations,
        at_bound,
    })
}

/// `u` with its common gain put back at nominal: the common gain is invisible to the AOP (K
/// scales with it), so the mean λ is set to 1, or as close to it as the bounds of every gain
/// allow.
#[allow(clippy::needless_range_loop)]
pub(super) fn nominal_common_gain(red: &Reduced, mut u: V8) -> V8 {
    let lam: [f64; 4] = std::array::from_fn(|k| 1.0 + red.h[k] * u[k]);
    let mean = lam.iter().sum::<f64>() / 4.0;
    if mean > 0.0 && lam.iter().all(|l| *l > 0.0) {
        let (mut cmin, mut cmax) = (0.0f64, f64::INFINITY);
        for k in 0..4 {
            cmin = cmin.max((1.0 + red.h[k] * red.lo[k]) / lam[k]);
            cmax = cmax.min((1.0 + red.h[k] * red.hi[k]) / lam[k]);
        }
        if cmin <= cmax {
            let c = (1.0 / mean).clamp(cmin, cmax);
            for k in 0..4 {
                u[k] = ((lam[k] * c - 1.0) / red.h[k]).clamp(red.lo[k], red.hi[k]);
            }
        }
    }
    u
}

#[cfg(test)]
mod tests;
