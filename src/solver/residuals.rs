//! The per-unit residual of the AOP fit and its analytic derivatives.
//!
//! Unknowns p = [χ, β, A, k1, k2]. For a unit at ζ with measured doubled angle M = e^{2iψ_m}
//! (both in the frame where the sun is sought), the model's doubled angle is arg(w(ζ)) with
//! w = −e^{2iχ}·F₁F₂F₃F₄ (positive real factors dropped), z = ζ·e^{−iχ} and
//! F₁ = e₁z − n₁, F₂ = n₁z + k₁e₁, F₃ = e₂z − n₂, F₄ = n₂z + k₂e₂ (see `sky::berry`).
//! The residual is r = sin Δ with Δ = ψ_model − ψ_m wrapped to (−90°, 90°]: r² = (1 − cos 2Δ)/2
//! is smooth in the doubled angle, has a single minimum at Δ = 0 and is bounded, which keeps a
//! few wild units from dragging the fit.

pub use super::fit_data::{FitData, MAX_CLUSTERS};
#[cfg(target_arch = "x86_64")]
use super::lanes::F64x4;
use super::lanes::Lane;
use crate::parallel::Helper;
use crate::sky::{neutral_points, AtmosParams, SunPos};

/// Number of unknowns.
pub const NP: usize = 5;

/// Model parameters of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Sun angle χ in the ζ-plane, radians.
    pub chi: f64,
    /// Sun elevation β, radians.
    pub beta: f64,
    /// Atmospheric parameters.
    pub atmos: AtmosParams,
}

impl Params {
    /// As an array [χ, β, A, k1, k2].
    pub fn to_array(&self) -> [f64; NP] {
        [
            self.chi,
            self.beta,
            self.atmos.a,
            self.atmos.k1,
            self.atmos.k2,
        ]
    }

    /// From an array [χ, β, A, k1, k2].
    pub fn from_array(a: [f64; NP]) -> Self {
        Self {
            chi: a[0],
            beta: a[1],
            atmos: AtmosParams {
                a: a[2],
                k1: a[3],
                k2: a[4],
            },
        }
    }
}

/// Per-evaluation constants shared by every unit.
#[derive(Debug, Clone, Copy)]
struct Consts {
    c: f64,
    s: f64,
    // −e^{2iχ}
    qre: f64,
    qim: f64,
    n1: f64,
    e1: f64,
    n2: f64,
    e2: f64,
    k1: f64,
    k2: f64,
    a: f64,
    rho: f64,
    drho_dbeta: f64,
    /// w₀² over the square of the field's scale: a unit's share of the model's polarization is
    /// |p|² / (|p|² + lev·(1 + |ζ|²)⁴), p the product of the factors (see [`share`]).
    lev: f64,
}

impl Consts {
    fn new(p: &Params) -> Self {
        let sun = SunPos::new(p.chi, p.beta);
        let np = neutral_points(&sun, &p.atmos);
        let (s, c) = p.chi.sin_cos();
        let (s2, c2) = (2.0 * p.chi).sin_cos();
        let rho = sun.rho();
        // |w| = 4·|p| / ((1 + |ζ|²)²·|den|), den the two pairs' normalisers (`sky::berry`).
        let den = (np.n1 * np.n1 + np.k1 * np.e1 * np.e1) * (np.n2 * np.n2 + np.k2 * np.e2 * np.e2);
        Self {
            lev: SHARE_W0 * SHARE_W0 * den * den / 16.0,
            c,
            s,
            qre: -c2,
            qim: -s2,
            n1: np.n1,
            e1: np.e1,
            n2: np.n2,
            e2: np.e2,
            k1: np.k1,
            k2: np.k2,
            a: p.atmos.a,
            rho,
            drho_dbeta: -0.5 * (1.0 + rho * rho),
        }
    }
}

/// The fit's objective over all units: Σ ρ(φ·w·sin²Δ), ρ the Huber loss of the data's
/// threshold on the normalised residual (plain Σ φ·w·sin²Δ without one), φ the unit's share of
/// the model's polarization (see [`share`]).
pub fn cost(data: &FitData, p: &Params) -> f64 {
    let k = Consts::new(p);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { cost_avx2(&k, data) };
    }
    cost_run::<f64>(&k, data)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn cost_avx2(k: &Consts, data: &FitData) -> f64 {
    cost_run::<F64x4>(k, data)
}

/// The model's degree of polarization (|w|, before scaling) below which a unit's weight falls:
/// see [`share`].
pub const SHARE_W0: f64 = 0.01;

/// The share φ = |w|² / (|w|² + w₀²) of a unit's weight that the fit uses, from |p|² (the
/// squared modulus of the factors' product) at (x, y). Next to a neutral point (or Rayleigh's
/// sun) the model's AOP turns ever faster while its DOP falls to zero: a unit there that is
/// polarized at all (by cloud light, haze, a neutral point a little off the model's) would
/// carry a frame's heading by itself, its information on χ growing as the inverse square of
/// its distance from the point. Weighting it by the model's polarization bounds that; away
/// from the points (|w| ≥ 0.03) φ ≥ 0.9, so that the units that place the neutral points
/// (and fit A, k1 and k2) keep their weight. The share is held fixed in each Gauss–Newton step (its
/// own gradient, of the order of the squared residual, is left out).
#[inline(always)]
fn share<V: Lane>(k: &Consts, x: V, y: V, p2: V) -> V {
    let s = V::splat;
    let q = s(1.0) + x * x + y * y;
    let q2 = q * q;
    let den = p2 + s(k.lev) * q2 * q2;
    V::select(den.gt(s(1e-300)), p2.div(den), s(0.0))
}

/// Huber loss ρ and IRLS weight ω of squared normalised residuals `e2` for threshold `c`
/// (c = ∞: ρ = e², ω = 1).
#[inline(always)]
fn huber<V: Lane>(e2: V, c: f64) -> (V, V) {
    let (rho, omega, _) = huber_inlier(e2, c);
    (rho, omega)
}

/// [`huber`], with 1 where the residual is within the threshold (the loss is quadratic there)
/// and 0 beyond it.
#[inline(always)]
fn huber_inlier<V: Lane>(e2: V, c: f64) -> (V, V, V) {
    let s = V::splat;
    let inside = V::gt(s(c * c), e2);
    let e = e2.sqrt();
    let rho = V::select(inside, e2, s(2.0 * c) * e - s(c * c));
    let omega = V::select(inside, s(1.0), s(c).div(e.max(s(1e-300))));
    (rho, omega, V::select(inside, s(1.0), s(0.0)))
}

/// c = w·conj(M) (unnormalised e^{2iΔ}) and the four factors F₁…F₄ of one group of units.
#[inline(always)]
fn doubled_residual<V: Lane>(k: &Consts, x: V, y: V, mre: V, mim: V) -> (V, V, [V; 8]) {
    let s = V::splat;
    let (c, sn) = (s(k.c), s(k.s));
    let zx = x * c + y * sn;
    let zy = y * c - x * sn;
    let (e1, n1, e2, n2) = (s(k.e1), s(k.n1), s(k.e2), s(k.n2));
    let f1 = (e1 * zx - n1, e1 * zy);
    let f2 = (n1 * zx + s(k.k1 * k.e1), n1 * zy);
    let f3 = (e2 * zx - n2, e2 * zy);
    let f4 = (n2 * zx + s(k.k2 * k.e2), n2 * zy);
    let p12 = (f1.0 * f2.0 - f1.1 * f2.1, f1.0 * f2.1 + f1.1 * f2.0);
    let p34 = (f3.0 * f4.0 - f3.1 * f4.1, f3.0 * f4.1 + f3.1 * f4.0);
    let p = (p12.0 * p34.0 - p12.1 * p34.1, p12.0 * p34.1 + p12.1 * p34.0);
    // w = q·p; c = w·conj(M)
    let (qre, qim) = (s(k.qre), s(k.qim));
    let w = (qre * p.0 - qim * p.1, qre * p.1 + qim * p.0);
    let cre = w.0 * mre + w.1 * mim;
    let cim = w.1 * mre - w.0 * mim;
    (cre, cim, [f1.0, f1.1, f2.0, f2.1, f3.0, f3.1, f4.0, f4.1])
}

/// One group's r² = ½·(1 − cos 2Δ) = sin²Δ (0 at a model singularity, where a unit
/// contributes nothing) and the model's |w|² at it (what the unit's share of the model's polarization
/// reads), with the constants `k`.
#[inline(always)]
fn residual_and_modulus<V: Lane>(k: &Consts, x: V, y: V, mre: V, mim: V) -> (V, V) {
    let (cre, cim, _) = doubled_residual(k, x, y, mre, mim);
    let nn = (cre * cre + cim * cim).sqrt();
    let ok = nn.gt(V::splat(1e-300));
    let c2 = V::select(ok, cre.div(nn), V::splat(1.0));
    (V::splat(0.5) * (V::splat(1.0) - c2), nn * nn)
}

/// One group's objective ρ(w·share·r²).
#[inline(always)]
fn cost_unit<V: Lane>(k: &Consts, x: V, y: V, mre: V, mim: V, w: V, c: f64) -> V {
    let (r2, p2) = residual_and_modulus(k, x, y, mre, mim);
    let w = w * share(k, x, y, p2);
    huber(w * r2, c).0
}

#[inline(always)]
fn cost_run<V: Lane>(k: &Consts, data: &FitData) -> f64 {
    let n = data.len();
    let (x, y, mre, mim, wt) = data.columns();
    let c = data.huber;
    let w = V::WIDTH;
    let full = n / w * w;
    let mut acc = V::splat(0.0);
    for b in (0..full).step_by(w) {
        acc = acc
            + cost_unit(
                k,
                V::load(&x[b..]),
                V::load(&y[b..]),
                V::load(&mre[b..]),
                V::load(&mim[b..]),
                V::load(&wt[b..]),
                c,
            );
    }
    let mut total = acc.sum();
    for i in full..n {
        let [x, y, mre, mim, wt] = [x[i], y[i], mre[i], mim[i], wt[i]].map(f64::from);
        total += cost_unit::<f64>(k, x, y, mre, mim, wt, c);
    }
    total
}

/// Normal equations of one Gauss–Newton step, with the score sums of every cluster.
#[derive(Debug, Clone, Copy)]
pub struct Normal {
    /// JᵀΩWJ (W the unit weights, Ω the robust loss's IRLS weights): the Gauss–Newton
    /// matrix the steps are taken with.
    pub jtj: [[f64; NP]; NP],
    /// The objective's Hessian at these parameters, the bread of the sandwich covariance:
    /// JᵀΨ′WJ, Ψ′ the Huber loss's ψ′ at each unit's residual (1 within the threshold, 0
    /// beyond it), the terms in the residuals' second derivatives left out as in JᵀΩWJ. Where
    /// every unit is within the threshold it is JᵀΩWJ. Where the units' errors are far above
    /// their noise (an uncalibrated sensor's polarizer errors, a sky unlike the model) most
    /// units are beyond it: their IRLS weight ω = c/|e| keeps them in JᵀΩWJ as if each told
    /// the fit a share of what a unit within its noise does, while the objective, linear in
    /// their residual, does not curve with them. JᵀΩWJ then overstates the information, and a
    /// covariance built on it alone understates the error (by 2–3× on the paper's
    /// uncalibrated sensor).
    pub bread: [[f64; NP]; NP],
    /// JᵀΩWr.
    pub jtr: [f64; NP],
    /// The objective Σ ρ(w·r²) (see [`cost`]).
    pub cost: f64,
    /// Σ ω·w·r²: the weighted residual sum of the IRLS step.
    pub wsumsq: f64,
    /// Σ r² unweighted (the RMS residual's sum).
    pub sumsq: f64,
    /// Units with |Δ| < 10° (the paper's similarity count).
    pub similar: usize,
    /// Units that contributed.
    pub n: usize,
    /// JᵀΩWr of each cluster (the first `clusters` rows).
    pub scores: [[f64; NP]; MAX_CLUSTERS],
    /// The objective's Hessian of each cluster, its upper triangle row by row (see
    /// [`Normal::cluster_bread`]).
    pub cluster_upper: [[f64; NP * (NP + 1) / 2]; MAX_CLUSTERS],
    /// Number of clusters.
    pub clusters: usize,
}

impl Default for Normal {
    fn default() -> Self {
        Self {
            jtj: [[0.0; NP]; NP],
            bread: [[0.0; NP]; NP],
            jtr: [0.0; NP],
            cost: 0.0,
            wsumsq: 0.0,
            sumsq: 0.0,
            similar: 0,
            n: 0,
            scores: [[0.0; NP]; MAX_CLUSTERS],
            cluster_upper: [[0.0; NP * (NP + 1) / 2]; MAX_CLUSTERS],
            clusters: 0,
        }
    }
}

impl Normal {
    /// Cluster `g`'s expected Hessian (its part of [`Normal::bread`]).
    pub fn cluster_bread(&self, g: usize) -> [[f64; NP]; NP] {
        let mut out = [[0.0; NP]; NP];
        for (q, &(r, c)) in UPPER.iter().enumerate() {
            out[r][c] = self.cluster_upper[g][q];
            out[c][r] = self.cluster_upper[g][q];
        }
        out
    }

    /// The equations of two disjoint sets of clusters together (`self`'s first).
    fn plus(&self, other: &Normal) -> Normal {
        let mut out = *self;
        for (row, o) in out.jtj.iter_mut().zip(&other.jtj) {
            for (v, x) in row.iter_mut().zip(o) {
                *v += x;
            }
        }
        for (row, o) in out.bread.iter_mut().zip(&other.bread) {
            for (v, x) in row.iter_mut().zip(o) {
                *v += x;
            }
        }
        for (v, x) in out.jtr.iter_mut().zip(&other.jtr) {
            *v += x;
        }
        out.cost += other.cost;
        out.wsumsq += other.wsumsq;
        out.sumsq += other.sumsq;
        out.similar += other.similar;
        out.n += other.n;
        for g in self.clusters..other.clusters {
            out.scores[g] = other.scores[g];
            out.cluster_upper[g] = other.cluster_upper[g];
        }
        out.clusters = self.clusters.max(other.clusters);
        out
    }
}

/// cos 20°: |Δ| < 10° ⇔ cos 2Δ > cos 20°.
const COS_20: f64 = 0.939_692_620_785_908_4;

/// Residuals and Jacobian of every unit folded into the normal equations.
pub fn normal_equations(data: &FitData, p: &Params) -> Normal {
    normal_clusters(&Consts::new(p), data, 0..MAX_CLUSTERS)
}

/// [`normal_equations`] in two halves of the clusters, the second on `helper`'s thread: the
/// same equations, summed in another order.
pub fn normal_equations_split(data: &FitData, p: &Params, helper: &mut Helper) -> Normal {
    let k = Consts::new(p);
    // The cluster at which half the units have gone by.
    let half = data.len() / 2;
    let split = data
        .clusters()
        .take(MAX_CLUSTERS)
        .position(|r| r.end > half)
        .map_or(0, |g| g + 1);
    let clusters = data.clusters().take(MAX_CLUSTERS).count();
    if !helper.is_parallel() || split == 0 || split >= clusters {
        return normal_clusters(&k, data, 0..MAX_CLUSTERS);
    }
    let (a, b) = helper.join(
        || normal_clusters(&k, data, 0..split),
        || normal_clusters(&k, data, split..MAX_CLUSTERS),
    );
    a.plus(&b)
}

/// The normal equations of the clusters `groups` (indices, as [`FitData::clusters`] counts
/// them).
fn normal_clusters(k: &Consts, data: &FitData, groups: std::ops::Range<usize>) -> Normal {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { normal_avx2(k, data, groups) };
    }
    normal_run::<f64>(k, data, groups)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn normal_avx2(k: &Consts, data: &FitData, groups: std::ops::Range<usize>) -> Normal {
    normal_run::<F64x4>(k, data, groups)
}

/// One group's contribution.
struct UnitTerms<V> {
    /// Jacobian rows.
    j: [V; NP],
    /// 1 within the Huber threshold, 0 beyond it: ψ′ of the loss, the unit's share of the
    /// objective's Hessian.
    inlier: V,
    /// Residual r = sin Δ.
    r: V,
    /// r².
    r2: V,
    /// 1 where |Δ| < 10°.
    similar: V,
    /// ω·w: the unit's weight in this step.
    wt: V,
    /// ρ(w·r²).
    rho: V,
}

#[inline(always)]
fn normal_unit<V: Lane>(
    k: &Consts,
    x: V,
    y: V,
    mre: V,
    mim: V,
    w: V,
    huber_c: f64,
) -> UnitTerms<V> {
    let s = V::splat;
    let (cre, cim, f) = doubled_residual(k, x, y, mre, mim);
    // |F_j|², and |c| = Π|F_j| (|M| = 1).
    let a = f[0] * f[0] + f[1] * f[1];
    let b = f[2] * f[2] + f[3] * f[3];
    let c = f[4] * f[4] + f[5] * f[5];
    let d = f[6] * f[6] + f[7] * f[7];
    let (ab, cd) = (a * b, c * d);
    let abcd = ab * cd;
    let norm = abcd.sqrt();
    // t = 2|c|·cos Δ; r = sin Δ = Im c / t.
    let t = (s(2.0) * norm * (norm + cre)).max(s(0.0)).sqrt();
    let den = abcd * t;
    // At a model singularity or exactly 90° off there is no usable gradient: the unit counts
    // as a full miss with a zero Jacobian row.
    let ok = V::and(den.gt(s(1e-300)), den.lt(s(f64::INFINITY)));
    let inv = V::select(ok, s(1.0).div(den), s(0.0));
    let u = t * inv; // 1/abcd
    let g = [b * cd * u, a * cd * u, d * ab * u, c * ab * u];
    let r = cim * abcd * inv;
    let h = s(0.25) * t * norm * u; // ½·cos Δ, zero where not ok
    let zx = x * s(k.c) + y * s(k.s);
    let zy = y * s(k.c) - x * s(k.s);
    // Im(F'·conj F) = F'.im·F.re − F'.re·F.im
    let im = |dre: V, dim: V, fre: V, fim: V| dim * fre - dre * fim;
    let (e1, n1, e2, n2) = (s(k.e1), s(k.n1), s(k.e2), s(k.n2));
    let (ka, rho, k1, k2) = (s(k.a), s(k.rho), s(k.k1), s(k.k2));
    let one = s(1.0);
    // χ: F' = −i·(dF/dz)·z, dF/dz = e1, n1, e2, n2.
    let dchi = s(2.0)
        + g[0] * im(e1 * zy, -(e1 * zx), f[0], f[1])
        + g[1] * im(n1 * zy, -(n1 * zx), f[2], f[3])
        + g[2] * im(e2 * zy, -(e2 * zx), f[4], f[5])
        + g[3] * im(n2 * zy, -(n2 * zx), f[6], f[7]);
    // ρ: dn1 = 1, de1 = −A, dn2 = 1, de2 = A.
    let drho = g[0] * im(-(ka * zx) - one, -(ka * zy), f[0], f[1])
        + g[1] * im(zx - k1 * ka, zy, f[2], f[3])
        + g[2] * im(ka * zx - one, ka * zy, f[4], f[5])
        + g[3] * im(zx + k2 * ka, zy, f[6], f[7]);
    // A: dn1 = 1, de1 = −ρ, dn2 = −1, de2 = ρ.
    let da = g[0] * im(-(rho * zx) - one, -(rho * zy), f[0], f[1])
        + g[1] * im(zx - k1 * rho, zy, f[2], f[3])
        + g[2] * im(rho * zx + one, rho * zy, f[4], f[5])
        + g[3] * im(k2 * rho - zx, -zy, f[6], f[7]);
    let zero = s(0.0);
    let dk1 = g[1] * im(e1, zero, f[2], f[3]);
    let dk2 = g[3] * im(e2, zero, f[6], f[7]);
    let j = [
        h * dchi,
        h * drho * s(k.drho_dbeta),
        h * da,
        h * dk1,
        h * dk2,
    ];
    let r2 = V::select(ok, r * r, one);
    let similar = V::select(V::and(ok, cre.gt(s(COS_20) * norm)), one, zero);
    let w = w * share(k, x, y, abcd);
    let (rho, omega, inlier) = huber_inlier(w * r2, huber_c);
    UnitTerms {
        j,
        inlier,
        r,
        r2,
        similar,
        wt: omega * w,
        rho,
    }
}

/// Index pairs (a, b), a ≤ b, of the upper triangle of JᵀJ.
const UPPER: [(usize, usize); NP * (NP + 1) / 2] = {
    let mut out = [(0, 0); NP * (NP + 1) / 2];
    let mut idx = 0;
    let mut a = 0;
    while a < NP {
        let mut b = a;
        while b < NP {
            out[idx] = (a, b);
            idx += 1;
            b += 1;
        }
        a += 1;
    }
    out
};

/// Running sums of the normal equations over groups of units.
struct Sums<V> {
    jtj: [V; UPPER.len()],
    /// The upper triangle of the objective's Hessian (see [`Normal::bread`]).
    bread: [V; UPPER.len()],
    jtr: [V; NP],
    cost: V,
    wsumsq: V,
    sumsq: V,
    similar: V,
}

impl<V: Lane> Sums<V> {
    fn new() -> Self {
        let z = V::splat(0.0);
        Self {
            jtj: [z; UPPER.len()],
            bread: [z; UPPER.len()],
            jtr: [z; NP],
            cost: z,
            wsumsq: z,
            sumsq: z,
            similar: z,
        }
    }

    #[inline(always)]
    fn add(&mut self, t: UnitTerms<V>) {
        let jw = t.j.map(|v| v * t.wt);
        let jb = jw.map(|v| v * t.inlier);
        for (q, &(a, b)) in UPPER.iter().enumerate() {
            self.jtj[q] = self.jtj[q] + jw[a] * t.j[b];
            self.bread[q] = self.bread[q] + jb[a] * t.j[b];
        }
        for (acc, ja) in self.jtr.iter_mut().zip(jw) {
            *acc = *acc + ja * t.r;
        }
        self.cost = self.cost + t.rho;
        self.wsumsq = self.wsumsq + t.wt * t.r2;
        self.sumsq = self.sumsq + t.r2;
        self.similar = self.similar + t.similar;
    }

    /// Takes the score sums of the cluster just finished out of the running sums.
    fn take_jtr(&mut self) -> [f64; NP] {
        let out = self.jtr.map(|v| v.sum());
        self.jtr = [V::splat(0.0); NP];
        out
    }

    /// Takes the information sums (the upper triangle of JᵀΩWJ) of the cluster just
    /// finished out of the running sums.
    fn take_jtj(&mut self) -> [f64; UPPER.len()] {
        let out = self.jtj.map(|v| v.sum());
        self.jtj = [V::splat(0.0); UPPER.len()];
        out
    }

    /// Takes the objective's Hessian sums of the cluster just finished out of the running sums.
    fn take_bread(&mut self) -> [f64; UPPER.len()] {
        let out = self.bread.map(|v| v.sum());
        self.bread = [V::splat(0.0); UPPER.len()];
        out
    }
}

#[inline(always)]
fn normal_run<V: Lane>(k: &Consts, data: &FitData, groups: std::ops::Range<usize>) -> Normal {
    let (x, y, mre, mim, wt) = data.columns();
    let c = data.huber;
    let w = V::WIDTH;
    let mut sums = Sums::<V>::new();
    let mut tail = Sums::<f64>::new();
    let mut out = Normal::default();
    let clusters = data.clusters().enumerate().take(MAX_CLUSTERS);
    for (g, range) in clusters.skip(groups.start).take(groups.len()) {
        out.n += range.len();
        let full = range.start + range.len() / w * w;
        for b in (range.start..full).step_by(w) {
            sums.add(normal_unit(
                k,
                V::load(&x[b..]),
                V::load(&y[b..]),
                V::load(&mre[b..]),
                V::load(&mim[b..]),
                V::load(&wt[b..]),
                c,
            ));
        }
        for i in full..range.end {
            let [x, y, mre, mim, wt] = [x[i], y[i], mre[i], mim[i], wt[i]].map(f64::from);
            tail.add(normal_unit::<f64>(k, x, y, mre, mim, wt, c));
        }
        let (a, b) = (sums.take_jtr(), tail.take_jtr());
        for q in 0..NP {
            out.scores[g][q] = a[q] + b[q];
            out.jtr[q] += a[q] + b[q];
        }
        let (a, b) = (sums.take_jtj(), tail.take_jtj());
        for (q, &(r, c)) in UPPER.iter().enumerate() {
            out.jtj[r][c] += a[q] + b[q];
        }
        let (a, b) = (sums.take_bread(), tail.take_bread());
        for (q, &(r, c)) in UPPER.iter().enumerate() {
            let v = a[q] + b[q];
            out.cluster_upper[g][q] = v;
            out.bread[r][c] += v;
        }
        out.clusters = g + 1;
    }
    for r in 0..NP {
        for c in 0..r {
            out.jtj[r][c] = out.jtj[c][r];
            out.bread[r][c] = out.bread[c][r];
        }
    }
    out.cost = sums.cost.sum() + tail.cost;
    out.wsumsq = sums.wsumsq.sum() + tail.wsumsq;
    out.sumsq = sums.sumsq.sum() + tail.sumsq;
    out.similar = (sums.similar.sum() + tail.similar).round() as usize;
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::coordinates::C64;
    use crate::sky::berry_field;

    fn sample_data(truth: &Params, noise_turn: f64) -> FitData {
        let mut d = FitData::default();
        for i in 0..40 {
            for j in 0..40 {
                let z = C64::new(-0.6 + 0.03 * i as f64, -0.6 + 0.03 * j as f64);
                let w = berry_field(&SunPos::new(truth.chi, truth.beta), &truth.atmos, z);
                let m = (w / w.norm())
                    * C64::from_polar(1.0, noise_turn * ((i * 7 + j * 3) % 5) as f64);
                d.push(z.re, z.im, m.re, m.im);
            }
        }
        d
    }

    #[test]
    fn zero_residual_at_the_truth_and_similarity_counts_everything() {
        let truth = Params {
            chi: 0.7,
            beta: 0.6,
            atmos: AtmosParams {
                a: 0.25,
                k1: 1.3,
                k2: 0.8,
            },
        };
        let d = sample_data(&truth, 0.0);
        let ne = normal_equations(&d, &truth);
        // The columns are f32: what is left is their rounding, an RMS residual under 1e-7 rad.
        let per_unit = |c: f64| c / d.len() as f64;
        assert!(per_unit(ne.cost) < 1e-14, "{}", ne.cost);
        assert_eq!(ne.similar, ne.n);
        assert_eq!(ne.n, d.len());
        assert!(per_unit(cost(&d, &truth)) < 1e-14);
    }

    /// The objective's Hessian for the sandwich is JᵀΩWJ without the units beyond the Huber
    /// threshold: the same as JᵀΩWJ when none is (a threshold of ∞, least squares), and when
    /// some are, JᵀΩWJ less exactly their terms.
    #[test]
    fn the_sandwich_bread_leaves_out_the_units_beyond_the_huber_threshold() {
        let truth = Params {
            chi: 0.4,
            beta: 0.6,
            atmos: AtmosParams::default(),
        };
        let mut d = sample_data(&truth, 0.05);
        let at = Params { chi: 0.45, ..truth };
        let ls = normal_equations(&d, &at);
        assert_eq!(ls.bread, ls.jtj);
        // With a threshold that bites (σψ = 0.05 rad), the bread is what the units within it
        // give alone.
        d.w.iter_mut().for_each(|w| *w = 400.0);
        d.huber = 1.0;
        let robust = normal_equations(&d, &at);
        let k = Consts::new(&at);
        let mut inside = FitData::default();
        let mut beyond = 0;
        for i in 0..d.len() {
            let u = [d.x[i], d.y[i], d.mre[i], d.mim[i], d.w[i]].map(f64::from);
            let t = normal_unit::<f64>(&k, u[0], u[1], u[2], u[3], u[4], d.huber);
            if t.inlier == 1.0 {
                inside.push_weighted(u[0], u[1], u[2], u[3], u[4]);
            } else {
                beyond += 1;
            }
        }
        assert!(beyond > 100 && beyond < d.len() - 100, "{beyond} beyond");
        let only = normal_equations(&inside, &at);
        for a in 0..NP {
            for b in 0..NP {
                let (x, y) = (robust.bread[a][b], only.jtj[a][b]);
                assert!((x - y).abs() <= 1e-9 * (1.0 + y.abs()), "{a} {b}: {x} {y}");
            }
        }
        assert!(robust.jtj[0][0] > 1.05 * robust.bread[0][0]);
    }

    /// The dispatched kernels (AVX2 where the CPU has it) equal the portable scalar ones.
    #[test]
    fn vector_and_scalar_kernels_agree() {
        let truth = Params {
            chi: 1.1,
            beta: 0.5,
            atmos: AtmosParams {
                a: 0.2,
                k1: 1.1,
                k2: 0.9,
            },
        };
        // 1600 units plus a tail that is not a multiple of the lane width.
        let mut d = sample_data(&truth, 0.07);
        d.push(0.01, -0.02, 0.6, 0.8);
        d.push(0.3, 0.1, -1.0, 0.0);
        d.push(0.0, 0.0, 0.0, 1.0);
        let at = Params { chi: 1.0, ..truth };
        let k = Consts::new(&at);
        let (v, s) = (
            normal_equations(&d, &at),
            normal_run::<f64>(&k, &d, 0..MAX_CLUSTERS),
        );
        assert_eq!(v.n, s.n);
        assert_eq!(v.similar, s.similar);
        assert!((v.cost - s.cost).abs() < 1e-9 * s.cost);
        for a in 0..NP {
            assert!((v.jtr[a] - s.jtr[a]).abs() < 1e-9 * (1.0 + s.jtr[a].abs()));
            for b in 0..NP {
                assert!((v.jtj[a][b] - s.jtj[a][b]).abs() < 1e-9 * (1.0 + s.jtj[a][b].abs()));
                let bread = (v.bread[a][b] - s.bread[a][b]).abs();
                assert!(bread < 1e-9 * (1.0 + s.bread[a][b].abs()));
            }
        }
        for g in 0..s.clusters {
            for (x, y) in v.cluster_upper[g].iter().zip(&s.cluster_upper[g]) {
                assert!((x - y).abs() < 1e-9 * (1.0 + y.abs()));
            }
        }
        assert!((cost(&d, &at) - cost_run::<f64>(&k, &d)).abs() < 1e-9 * s.cost);
    }

    #[test]
    fn a_unit_on_a_neutral_point_does_not_carry_the_heading() {
        let truth = Params {
            chi: 0.7,
            beta: 0.6,
            atmos: AtmosParams {
                a: 0.3,
                k1: 1.0,
                k2: 1.0,
            },
        };
        let d = sample_data(&truth, 0.0);
        let base = normal_equations(&d, &truth).jtj[0][0];
        // A unit 1e-4 from the Babinet point (inside the FOV for this sun), polarized as the
        // clear sky 30° away and measured with the model's angle a little further out.
        let np = neutral_points(&SunPos::new(truth.chi, truth.beta), &truth.atmos);
        let babinet = np.zetas(truth.chi)[1];
        assert!(babinet.norm() < 0.6, "{babinet}");
        let near = babinet + C64::new(1e-4, 0.0);
        let w = berry_field(
            &SunPos::new(truth.chi, truth.beta),
            &truth.atmos,
            near + 0.01,
        );
        let m = w / w.norm();
        let mut with = d.clone();
        with.push(near.re, near.im, m.re, m.im);
        let info = normal_equations(&with, &truth).jtj[0][0] - base;
        // Without the share, this one unit would hold about a million times an average unit's
        // information on χ; with it, a few hundred units'.
        let average = base / d.len() as f64;
        assert!(info.is_finite() && info >= 0.0, "{info}");
        assert!(info < 1000.0 * average, "{} average units", info / average);
        // Far from the points the share is nearly all of the weight.
        let k = Consts::new(&truth);
        let (cre, cim, _) = doubled_residual(&k, 0.0, 0.0, 1.0, 0.0);
        let at_zenith = share(&k, 0.0, 0.0, cre * cre + cim * cim);
        assert!(at_zenith > 0.9, "{at_zenith}");
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let truth = Params {
            chi: -2.1,
            beta: 0.9,
            atmos: AtmosParams {
                a: 0.3,
                k1: 1.2,
                k2: 0.7,
            },
        };
        let d = sample_data(&truth, 0.05);
        let at = Params {
            chi: -2.05,
            beta: 0.85,
            atmos: AtmosParams {
                a: 0.27,
                k1: 1.1,
                k2: 0.75,
            },
        };
        // Gradient of ½Σr² is Jᵀr; compare with central differences of ½·cost, the units'
        // shares of the model's polarization held at `at`, as a Gauss–Newton step holds them.
        let ne = normal_equations(&d, &at);
        let x = at.to_array();
        let shares = Consts::new(&at);
        let cost = |d: &FitData, p: &Params| {
            let k = Consts::new(p);
            (0..d.len())
                .map(|i| {
                    let [x, y, mre, mim, w] =
                        [d.x[i], d.y[i], d.mre[i], d.mim[i], d.w[i]].map(f64::from);
                    let (r2, _) = residual_and_modulus::<f64>(&k, x, y, mre, mim);
                    let (_, p2) = residual_and_modulus::<f64>(&shares, x, y, mre, mim);
                    huber(w * share(&shares, x, y, p2) * r2, d.huber).0
                })
                .sum::<f64>()
        };
        for a in 0..NP {
            let h = 1e-6;
            let mut xp = x;
            let mut xm = x;
            xp[a] += h;
            xm[a] -= h;
            let fd = 0.5 * (cost(&d, &Params::from_array(xp)) - cost(&d, &Params::from_array(xm)))
                / (2.0 * h);
            let rel = (fd - ne.jtr[a]).abs() / fd.abs().max(1e-6);
            assert!(
                rel < 1e-5,
                "parameter {a}: analytic {} vs numeric {fd}",
                ne.jtr[a]
            );
        }
    }

    #[test]
    fn the_normal_equations_in_two_halves_on_two_threads_are_those_of_one_pass() {
        let truth = Params {
            chi: 0.7,
            beta: 0.5,
            atmos: AtmosParams::default(),
        };
        let mut d = FitData::default();
        // Seven clusters of different sizes, weights and a Huber loss that bites.
        let base = sample_data(&truth, 0.07);
        for i in 0..base.len() {
            if i % 230 == 0 {
                d.mark_cluster();
            }
            let w = 1.0 + (i % 7) as f64;
            let u = [base.x[i], base.y[i], base.mre[i], base.mim[i]].map(f64::from);
            d.push_weighted(u[0], u[1], u[2], u[3], w);
        }
        d.huber = 2.0;
        let at = Params { chi: 0.9, ..truth };
        let one = normal_equations(&d, &at);
        let mut helper = Helper::new();
        for _ in 0..3 {
            let two = normal_equations_split(&d, &at, &mut helper);
            assert_eq!(
                (two.n, two.similar, two.clusters),
                (one.n, one.similar, one.clusters)
            );
            assert_eq!(one.clusters, 7);
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + b.abs());
            assert!(close(two.cost, one.cost) && close(two.sumsq, one.sumsq));
            assert!(close(two.wsumsq, one.wsumsq));
            for a in 0..NP {
                assert!(close(two.jtr[a], one.jtr[a]), "{a}");
                for b in 0..NP {
                    assert!(close(two.jtj[a][b], one.jtj[a][b]), "{a} {b}");
                    assert!(close(two.bread[a][b], one.bread[a][b]), "{a} {b}");
                }
            }
            // Each cluster's score and Hessian sums are its own, bit for bit (each half sums
            // its own).
            assert_eq!(two.scores, one.scores);
            assert_eq!(two.cluster_upper, one.cluster_upper);
        }
        // One cluster: no split, the same pass.
        let mut single = d.clone();
        single.cluster_starts.clear();
        let s = normal_equations_split(&single, &at, &mut helper);
        assert_eq!(s.jtj, normal_equations(&single, &at).jtj);
    }
}
