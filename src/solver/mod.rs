//! The heading solve (DESIGN.md §6): fit [χ, β, A, k1, k2] to the measured AOP.
//!
//! A coarse global search over χ and β on a subsample of units finds the basin when there is no
//! prior; Levenberg–Marquardt with analytic derivatives (module [`residuals`]) refines on the
//! subsample and then on every unit. Which parameters are free, and the kernel a model is
//! fitted with, are the model's ([`ModelKind::free_atmosphere`], [`ModelKind::fit_kernel`]):
//! only the Berry family has analytic derivatives, and every model today is fitted as a member
//! of it (Rayleigh with A, k1, k2 held); there is no finite-difference path. When tracking, the previous frame's solution starts the
//! refinement directly and nothing is allocated.

mod fit_data;
mod lanes;
pub mod residuals;

use crate::parallel::Helper;
pub use residuals::{FitData, Normal, Params, MAX_CLUSTERS, NP};

use crate::sky::{AtmosParam, AtmosParams, FitKernel, ModelKind};
use nalgebra::{Matrix5, Vector5};
use std::f64::consts::PI;

/// Box bounds of the fitted parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Sun elevation β, radians.
    pub beta: (f64, f64),
    /// Turbidity A.
    pub a: (f64, f64),
    /// k1.
    pub k1: (f64, f64),
    /// k2.
    pub k2: (f64, f64),
}

impl Default for Bounds {
    fn default() -> Self {
        Self {
            beta: ((-10f64).to_radians(), 88f64.to_radians()),
            a: (0.0, 0.6),
            k1: (0.5, 2.0),
            k2: (0.5, 2.0),
        }
    }
}

/// How the solver searches and refines.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverConfig {
    /// Sky model fitted.
    pub model: ModelKind,
    /// Parameter bounds.
    pub bounds: Bounds,
    /// Starting atmosphere of the coarse search (clamped into the bounds).
    pub start_atmos: AtmosParams,
    /// χ step of the coarse search, radians.
    pub search_chi_step: f64,
    /// Sun elevations tried by the coarse search, radians.
    pub search_betas: Vec<f64>,
    /// Units used by the coarse search and the first refinement.
    pub subsample_units: usize,
    /// Iteration limit of a refinement.
    pub max_iterations: usize,
    /// 1-σ of the Gaussian prior that holds k1 and k2 near Berry's 1 (improved model only;
    /// 0 or ∞: no prior). Its information 1/σ² is fixed, not multiplied by the number of
    /// units, so it decides only the directions of (A, k1, k2) that the AOP in the FOV does
    /// not resolve (a high sun, a narrow FOV): there the anti-sun scales stay near 1 instead
    /// of wandering to a bound, and wherever the data resolve them, they move freely.
    pub k_prior_sigma: f64,
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            model: ModelKind::ImprovedBerry,
            bounds: Bounds::default(),
            start_atmos: AtmosParams::default(),
            search_chi_step: 6f64.to_radians(),
            search_betas: [8.0f64, 24.0, 40.0, 56.0, 72.0]
                .iter()
                .map(|d| d.to_radians())
                .collect(),
            subsample_units: 4000,
            max_iterations: 30,
            k_prior_sigma: 0.3,
        }
    }
}

impl SolverConfig {
    /// Which of [χ, β, A, k1, k2] the model fits: χ and β always, the atmosphere as
    /// [`ModelKind::free_atmosphere`] says.
    pub fn free(&self) -> [bool; NP] {
        let mut free = [true, true, false, false, false];
        for p in self.model.free_atmosphere() {
            free[ATMOS_START + p.index()] = true;
        }
        free
    }

    /// Lower and upper bounds as arrays over [χ, β, A, k1, k2] (χ unbounded).
    pub fn bounds_array(&self) -> ([f64; NP], [f64; NP]) {
        let b = &self.bounds;
        (
            [f64::NEG_INFINITY, b.beta.0, b.a.0, b.k1.0, b.k2.0],
            [f64::INFINITY, b.beta.1, b.a.1, b.k1.1, b.k2.1],
        )
    }

    /// Clamps parameters into the bounds and fixes what the model does not fit.
    pub fn clamp(&self, p: Params) -> Params {
        let b = &self.bounds;
        let atmos = self.model.effective(AtmosParams {
            a: p.atmos.a.clamp(b.a.0, b.a.1),
            k1: p.atmos.k1.clamp(b.k1.0, b.k1.1),
            k2: p.atmos.k2.clamp(b.k2.0, b.k2.1),
        });
        Params {
            chi: crate::geometry::angles::wrap_pi(p.chi),
            beta: p.beta.clamp(b.beta.0, b.beta.1),
            atmos,
        }
    }
}

/// Index of A in [χ, β, A, k1, k2]: the atmosphere follows the sun's two angles.
const ATMOS_START: usize = 2;

/// Result of one refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Fitted parameters.
    pub params: Params,
    /// The objective at the solution (weighted, robust; see [`residuals::cost`]).
    pub cost: f64,
    /// Σ sin²Δ at the solution, unweighted.
    pub sumsq: f64,
    /// Units that contributed.
    pub n: usize,
    /// Units with |Δ| < 10°.
    pub similar: usize,
    /// Variance of χ, radians²: the largest of the model-based covariance (reduced χ² times
    /// the inverse information), the cluster-robust (sandwich) covariance over the fit's
    /// clusters, which also counts residual structure the model does not explain, and the
    /// clusters' jackknife (see `variances`); infinite when χ is not determined: too few
    /// units for the free parameters, a singular information, or without one of the
    /// clusters.
    pub var_chi: f64,
    /// Variance of the sun elevation β, radians², the same way.
    pub var_beta: f64,
    /// Reduced χ² of the weighted residual, Σ ω·w·r² / (n − free): about 1 where the model
    /// explains the sky to the noise, larger by the share of structure it leaves.
    pub chi2: f64,
    /// Iterations used.
    pub iterations: usize,
    /// Whether the step size fell below the tolerance.
    pub converged: bool,
}

impl Fit {
    /// RMS of sin Δ expressed as an angle, degrees.
    pub fn residual_rms_deg(&self) -> f64 {
        if self.n == 0 {
            return 90.0;
        }
        (self.sumsq / self.n as f64)
            .sqrt()
            .min(1.0)
            .asin()
            .to_degrees()
    }

    /// Fraction of units with |Δ| < 10° (the paper's similarity coefficient, eq. 28).
    pub fn similarity(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.similar as f64 / self.n as f64
        }
    }
}

/// Normal equations of the data plus the prior on k1, k2.
fn normal_with_prior(
    data: &FitData,
    p: &Params,
    cfg: &SolverConfig,
    helper: &mut Helper,
) -> Normal {
    let mut ne = match cfg.model.fit_kernel() {
        FitKernel::BerryFamily => residuals::normal_equations_split(data, p, helper),
    };
    add_prior(&mut ne, p, cfg);
    ne
}

/// Information of the k prior (0: none).
fn k_prior_information(cfg: &SolverConfig) -> f64 {
    let s = cfg.k_prior_sigma;
    if s > 0.0 && s.is_finite() {
        1.0 / (s * s)
    } else {
        0.0
    }
}

/// The anti-sun scales the model fits, each with its value in `p`: what the k prior holds.
fn fitted_ks(p: &Params, model: ModelKind) -> impl Iterator<Item = (AtmosParam, f64)> + '_ {
    [AtmosParam::K1, AtmosParam::K2]
        .into_iter()
        .filter(move |k| model.fits(*k))
        .map(|k| (k, k.get(&p.atmos)))
}

fn add_prior(ne: &mut Normal, p: &Params, cfg: &SolverConfig) {
    let w = k_prior_information(cfg);
    if w > 0.0 {
        for (param, k) in fitted_ks(p, cfg.model) {
            let i = ATMOS_START + param.index();
            ne.jtj[i][i] += w;
            ne.bread[i][i] += w;
            ne.jtr[i] += w * (k - 1.0);
            ne.cost += w * (k - 1.0) * (k - 1.0);
        }
    }
}

/// Objective of the data plus the prior.
fn cost_with_prior(data: &FitData, p: &Params, cfg: &SolverConfig) -> f64 {
    let w = k_prior_information(cfg);
    let prior = if w > 0.0 {
        w * fitted_ks(p, cfg.model)
            .map(|(_, k)| (k - 1.0).powi(2))
            .sum::<f64>()
    } else {
        0.0
    };
    let cost = match cfg.model.fit_kernel() {
        FitKernel::BerryFamily => residuals::cost(data, p),
    };
    cost + prior
}

/// Solves the damped normal equations for the free parameters.
fn lm_step(ne: &Normal, free: &[bool; NP], mu: f64) -> Option<[f64; NP]> {
    let mut a = Matrix5::<f64>::zeros();
    let mut b = Vector5::<f64>::zeros();
    for i in 0..NP {
        for j in 0..NP {
            a[(i, j)] = if free[i] && free[j] {
                ne.jtj[i][j]
            } else {
                0.0
            };
        }
        if free[i] {
            a[(i, i)] += mu * ne.jtj[i][i].max(1e-12) + 1e-15;
            b[i] = -ne.jtr[i];
        } else {
            a[(i, i)] = 1.0;
        }
    }
    let chol = a.cholesky()?;
    let x = chol.solve(&b);
    let out = [x[0], x[1], x[2], x[3], x[4]];
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Variances of χ and β at a solution whose normal equations are `ne`: the largest of the
/// model-based covariance s²·B⁻¹ (B the information JᵀΩWJ with the prior, s² the reduced χ²),
/// the cluster-robust sandwich A⁻¹·M·A⁻¹ (A the objective's Gauss–Newton Hessian with the
/// Huber loss's ψ′ and the prior, [`Normal::bread`]: the units beyond the Huber threshold
/// count there as the loss curves with them, not at their IRLS weight), M = G/(G−1)·Σ_g g_g·g_gᵀ over the G clusters'
/// scores g_g, and the clusters' jackknife. The sandwich sees what the model-based form cannot:
/// residuals that are correlated across the sky because the sky is not quite the model. With
/// few clusters, or a few that carry most of the information (a sky mostly clouded over, the
/// clear patches left in some tiles), the sandwich falls short: each cluster's own residual
/// has pulled the fit toward it. The jackknife asks how far the fit moves without each
/// cluster in turn, one Newton step from the solution, d_g = (A − A_g)⁻¹·g_g (A_g the
/// cluster's part of A), and takes (G−1)/G·Σ_g (d_g − d̄)(d_g − d̄)ᵀ (the CR3 estimator). A
/// cluster without which χ or β is not determined at all makes its variance infinite, and so
/// does a singular A.
fn variances(ne: &Normal, free: &[bool; NP]) -> (f64, f64) {
    let nfree = free.iter().filter(|f| **f).count();
    if ne.n <= nfree {
        return (f64::INFINITY, f64::INFINITY);
    }
    let s2 = ne.wsumsq / (ne.n - nfree) as f64;
    // The information restricted to the free parameters (identity on the fixed ones).
    let restricted = |jtj: &[[f64; NP]; NP]| {
        Matrix5::<f64>::from_fn(|i, j| {
            if free[i] && free[j] {
                jtj[i][j]
            } else if i == j {
                1.0
            } else {
                0.0
            }
        })
    };
    let Some(inv) = restricted(&ne.jtj).try_inverse() else {
        return (f64::INFINITY, f64::INFINITY);
    };
    let score = |g: usize| Vector5::from_fn(|i, _| if free[i] { ne.scores[g][i] } else { 0.0 });
    let g = ne.clusters;
    let (sandwich, jackknife) = if g > nfree {
        // The robust forms rest on the objective's Hessian with the Huber loss's ψ′. Where it
        // is singular, too few units are within their noise of the model to pin the solution
        // down: no σ.
        let Some(bread_inv) = restricted(&ne.bread)
            .cholesky()
            .map(|c| c.inverse())
            .filter(|m| m.iter().all(|v| v.is_finite()))
        else {
            return (f64::INFINITY, f64::INFINITY);
        };
        let mut m = Matrix5::<f64>::zeros();
        for k in 0..g {
            let v = score(k);
            m += v * v.transpose();
        }
        let sandwich = bread_inv * m * bread_inv * (g as f64 / (g - 1) as f64);
        // Clusters that add nothing (no unit with a gradient) are left out of the count; a
        // cluster whose units all lie beyond the Huber threshold adds no curvature but its
        // score, and counts. On the stack: a tracked frame allocates nothing.
        let mut moves = [Vector5::<f64>::zeros(); residuals::MAX_CLUSTERS];
        let mut count = 0;
        let mut undetermined = false;
        for k in 0..g {
            let own = ne.cluster_bread(k);
            if own.iter().flatten().all(|&v| v == 0.0) && ne.scores[k].iter().all(|&v| v == 0.0) {
                continue;
            }
            let mut rest = ne.bread;
            for (row, o) in rest.iter_mut().zip(&own) {
                for (v, x) in row.iter_mut().zip(o) {
                    *v -= x;
                }
            }
            match restricted(&rest).try_inverse() {
                Some(r) if r.iter().all(|v| v.is_finite()) => {
                    moves[count] = r * score(k);
                    count += 1;
                }
                _ => undetermined = true,
            }
        }
        let jackknife = if undetermined {
            Some(Matrix5::from_element(f64::INFINITY))
        } else if count > nfree {
            let moves = &moves[..count];
            let n = count as f64;
            let mean = moves.iter().sum::<Vector5<f64>>() / n;
            let spread = moves
                .iter()
                .map(|d| (d - mean) * (d - mean).transpose())
                .sum::<Matrix5<f64>>();
            Some(spread * ((n - 1.0) / n))
        } else {
            None
        };
        (Some(sandwich), jackknife)
    } else {
        (None, None)
    };
    let pick = |i: usize| {
        let model = s2 * inv[(i, i)];
        let robust = sandwich.map_or(0.0, |c| c[(i, i)]);
        let jack = jackknife.map_or(0.0, |c| c[(i, i)]);
        let v = model.max(robust).max(jack);
        if v > 0.0 && v.is_finite() {
            v
        } else {
            f64::INFINITY
        }
    };
    (pick(0), pick(1))
}

/// Levenberg–Marquardt refinement from `start` over every unit of `data`.
pub fn refine(data: &FitData, start: Params, cfg: &SolverConfig, max_iter: usize) -> Fit {
    refine_from(
        data,
        start,
        cfg,
        max_iter,
        f64::INFINITY,
        &mut Helper::serial(),
    )
    .unwrap_or_else(|f| f)
}

/// [`refine`] for a start carried over from the previous frame, which gives up at once —
/// returning the unrefined start as `Err` — when the start explains the sky no better than an
/// RMS residual of `give_up_rms_deg`: the track is lost (a jump in heading or attitude), and
/// iterating from there would cost more than a cold search. Its passes over the units run in
/// two halves where `helper` has a thread.
pub fn refine_tracking(
    data: &FitData,
    start: Params,
    cfg: &SolverConfig,
    max_iter: usize,
    give_up_rms_deg: f64,
    helper: &mut Helper,
) -> Result<Fit, Fit> {
    refine_from(data, start, cfg, max_iter, give_up_rms_deg, helper)
}

fn refine_from(
    data: &FitData,
    start: Params,
    cfg: &SolverConfig,
    max_iter: usize,
    give_up_rms_deg: f64,
    helper: &mut Helper,
) -> Result<Fit, Fit> {
    let free = cfg.free();
    let mut x = cfg.clamp(start);
    let mut ne = normal_with_prior(data, &x, cfg, helper);
    if give_up_rms_deg < 90.0 && ne.n > 0 {
        let limit = give_up_rms_deg.to_radians().sin().powi(2) * ne.n as f64;
        if ne.sumsq > limit {
            return Err(fit_at(x, &ne, &free, 0, false));
        }
    }
    let mut mu = 1e-4;
    let mut converged = false;
    let mut iterations = 0;
    while iterations < max_iter {
        iterations += 1;
        // Parameters held at a bound by a gradient pointing outward stay fixed this step.
        let xa = x.to_array();
        let (lo, hi) = cfg.bounds_array();
        let mut active = free;
        for i in 1..NP {
            let at_lo = xa[i] <= lo[i] + 1e-12 && ne.jtr[i] > 0.0;
            let at_hi = xa[i] >= hi[i] - 1e-12 && ne.jtr[i] < 0.0;
            if at_lo || at_hi {
                active[i] = false;
            }
        }
        let Some(step) = lm_step(&ne, &active, mu) else {
            mu *= 10.0;
            if mu > 1e10 {
                break;
            }
            continue;
        };
        let mut arr = xa;
        for (v, s) in arr.iter_mut().zip(step) {
            *v += s;
        }
        let cand = cfg.clamp(Params::from_array(arr));
        // The step actually taken, after the bounds.
        let ca = cand.to_array();
        let taken = |i: usize| (ca[i] - xa[i]).abs();
        // Heading and sun elevation settled; the weakly determined k's may still creep.
        // Gauss–Newton on these residuals converges linearly, about tenfold a step: a χ step
        // under 5e-5 rad (0.003°) leaves some 5e-6 rad once taken, far below the noise.
        let small = crate::geometry::angles::wrap_pi(ca[0] - xa[0]).abs() < 5e-5
            && taken(1) < 1e-4
            && taken(2) < 1e-3
            && taken(3) < 2e-2
            && taken(4) < 2e-2;
        if small {
            // Within tolerance: take the (tiny) Gauss–Newton step without another pass.
            x = cand;
            converged = true;
            break;
        }
        let ne_c = normal_with_prior(data, &cand, cfg, helper);
        if ne_c.cost <= ne.cost {
            let rel = (ne.cost - ne_c.cost) / ne.cost.max(1e-300);
            x = cand;
            ne = ne_c;
            mu = (mu / 4.0).max(1e-9);
            if rel < 1e-8 {
                converged = true;
                break;
            }
        } else {
            mu *= 6.0;
            if mu > 1e10 {
                break;
            }
        }
    }
    Ok(fit_at(x, &ne, &free, iterations, converged))
}

/// The fit at `x`, whose normal equations are `ne`.
fn fit_at(x: Params, ne: &Normal, free: &[bool; NP], iterations: usize, converged: bool) -> Fit {
    let (var_chi, var_beta) = variances(ne, free);
    let nfree = free.iter().filter(|f| **f).count();
    let chi2 = if ne.n > nfree {
        ne.wsumsq / (ne.n - nfree) as f64
    } else {
        f64::INFINITY
    };
    Fit {
        chi2,
        params: x,
        cost: ne.cost,
        sumsq: ne.sumsq,
        n: ne.n,
        similar: ne.similar,
        var_chi,
        var_beta,
        iterations,
        converged,
    }
}

/// Coarse global search over `data` (a subsample): the best grid points of up to three
/// distinct basins (best first) and the best grid point near the best one's half turn.
pub fn coarse_search(data: &FitData, cfg: &SolverConfig) -> (Vec<Params>, Params) {
    let steps = ((2.0 * PI) / cfg.search_chi_step).round().max(4.0) as usize;
    let atmos = cfg.start_atmos;
    let mut best = (
        f64::INFINITY,
        Params::from_array([0.0, 0.5, atmos.a, atmos.k1, atmos.k2]),
    );
    let mut grid: Vec<(f64, Params)> = Vec::with_capacity(steps * cfg.search_betas.len());
    for &beta in &cfg.search_betas {
        for s in 0..steps {
            let chi = -PI + (s as f64 + 0.5) * 2.0 * PI / steps as f64;
            let p = cfg.clamp(Params { chi, beta, atmos });
            let c = cost_with_prior(data, &p, cfg);
            grid.push((c, p));
            if c < best.0 {
                best = (c, p);
            }
        }
    }
    // Keep the best few distinct basins: a high sun in a narrow FOV leaves several.
    grid.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut seeds: Vec<Params> = Vec::with_capacity(3);
    for (_, p) in &grid {
        if seeds.len() >= 3 {
            break;
        }
        if seeds
            .iter()
            .all(|q| crate::geometry::angles::wrap_pi(q.chi - p.chi).abs() > 20f64.to_radians())
        {
            seeds.push(*p);
        }
    }
    let target = best.1.chi + PI;
    let partner = grid
        .iter()
        .filter(|(_, p)| crate::geometry::angles::wrap_pi(p.chi - target).abs() < PI / 3.0)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|g| g.1)
        .unwrap_or(Params {
            chi: target,
            ..best.1
        });
    (seeds, cfg.clamp(partner))
}

/// A cold solve: coarse search, refinement on a subsample, then on all units. Returns the best
/// fit and the best fit of the opposite half turn. The refinements on every unit run their
/// passes in two halves where `helper` has a thread (the subsample's stay on this one: a few
/// thousand units are not worth a hand-off).
pub fn solve_cold(data: &FitData, cfg: &SolverConfig, helper: &mut Helper) -> (Fit, Fit) {
    let sub = data.subsample(cfg.subsample_units);
    let (seeds, b) = coarse_search(&sub, cfg);
    // The turbidity trades against the sun's elevation when a neutral point is near the
    // zenith; start each basin's refinement from a spread of A and keep the best.
    let spread: &[f64] = if cfg.model.fits(AtmosParam::A) {
        &[0.1, 0.5, 0.9]
    } else {
        &[]
    };
    let mut fa: Option<Fit> = None;
    for seed in &seeds {
        let starts = std::iter::once(*seed).chain(spread.iter().map(|t| Params {
            atmos: AtmosParams {
                a: cfg.bounds.a.0 + t * (cfg.bounds.a.1 - cfg.bounds.a.0),
                ..seed.atmos
            },
            ..*seed
        }));
        for start in starts {
            let f = refine(&sub, start, cfg, cfg.max_iterations * 2);
            if fa.is_none_or(|g| f.cost < g.cost) {
                fa = Some(f);
            }
        }
    }
    let Some(fa) = fa else {
        let f = refine_split(data, b, cfg, helper);
        return (f, f);
    };
    let fb = refine(&sub, b, cfg, cfg.max_iterations * 2);
    // The partner basin: if its refinement fell into the first one, restart it from the exact
    // half turn of the first solution.
    let fb = if crate::geometry::angles::wrap_pi(fb.params.chi - fa.params.chi).abs() < PI / 2.0 {
        let start = Params {
            chi: fa.params.chi + PI,
            ..fa.params
        };
        refine(&sub, start, cfg, cfg.max_iterations * 2)
    } else {
        fb
    };
    // Refine the better basin on every unit; the other stays a subsample solution until it is
    // chosen (see `refine_full`).
    let (first, second) = if fb.cost < fa.cost {
        (fb, fa)
    } else {
        (fa, fb)
    };
    let mut best = refine_split(data, first.params, cfg, helper);
    // A neutral point near the zenith leaves narrow side valleys about a degree wide in χ:
    // probe both sides and keep the lowest.
    for offset in [-1.5f64, 1.5] {
        let start = Params {
            chi: best.params.chi + offset.to_radians(),
            ..best.params
        };
        let f = refine_split(data, start, cfg, helper);
        if f.cost < best.cost {
            best = f;
        }
    }
    (best, second)
}

/// Refines a (subsample) fit on every unit, its passes in two halves where `helper` has a
/// thread.
pub fn refine_full(data: &FitData, fit: &Fit, cfg: &SolverConfig, helper: &mut Helper) -> Fit {
    refine_split(data, fit.params, cfg, helper)
}

/// [`refine`] with `cfg.max_iterations`, its passes in two halves where `helper` has a thread.
fn refine_split(data: &FitData, start: Params, cfg: &SolverConfig, helper: &mut Helper) -> Fit {
    refine_from(data, start, cfg, cfg.max_iterations, f64::INFINITY, helper).unwrap_or_else(|f| f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::coordinates::C64;
    use crate::sky::{berry_field, SunPos};

    /// The sun at χ = 40°, β = 35° over an improved-Berry atmosphere (A 0.3, k1 1.4, k2 0.8).
    fn truth_40_35() -> Params {
        Params {
            chi: 40f64.to_radians(),
            beta: 35f64.to_radians(),
            atmos: AtmosParams {
                a: 0.3,
                k1: 1.4,
                k2: 0.8,
            },
        }
    }

    fn disc_data(truth: &Params, radius: f64) -> FitData {
        let mut d = FitData::default();
        let n = 60;
        for i in 0..n {
            // A cluster a row, as the measurement marks its sensor tiles' rows.
            d.mark_cluster();
            for j in 0..n {
                let z = C64::new(
                    radius * (2.0 * i as f64 / (n - 1) as f64 - 1.0),
                    radius * (2.0 * j as f64 / (n - 1) as f64 - 1.0),
                );
                if z.norm() > radius {
                    continue;
                }
                let w = berry_field(&SunPos::new(truth.chi, truth.beta), &truth.atmos, z);
                let m = w / w.norm();
                d.push(z.re, z.im, m.re, m.im);
            }
        }
        d
    }

    #[test]
    fn a_tracking_start_far_off_gives_up_without_iterating() {
        let truth = truth_40_35();
        let data = disc_data(&truth, (44f64.to_radians() / 2.0).tan());
        let cfg = SolverConfig {
            k_prior_sigma: 0.0,
            ..SolverConfig::default()
        };
        // Where the last turn rate leads, half a degree off: refined, as without the guard.
        let near = Params {
            chi: truth.chi + 0.5f64.to_radians(),
            ..truth
        };
        let fit = refine_tracking(
            &data,
            near,
            &cfg,
            cfg.max_iterations,
            3.0,
            &mut Helper::serial(),
        )
        .expect("tracked");
        assert!(crate::geometry::angles::wrap_pi(fit.params.chi - truth.chi).abs() < 1e-4);
        assert_eq!(fit, refine(&data, near, &cfg, cfg.max_iterations));
        // A 21.5° jump: the start explains the sky far worse than 3° RMS; no iteration spent.
        let far = Params {
            chi: truth.chi - 21.5f64.to_radians(),
            ..truth
        };
        let lost = refine_tracking(
            &data,
            far,
            &cfg,
            cfg.max_iterations,
            3.0,
            &mut Helper::serial(),
        )
        .unwrap_err();
        assert_eq!(lost.iterations, 0);
        assert!(lost.residual_rms_deg() > 3.0, "{}", lost.residual_rms_deg());
    }

    #[test]
    fn cold_solve_finds_the_truth_for_every_model() {
        let mut two = Helper::new();
        assert!(two.is_parallel());
        for (model, atmos) in [
            (
                ModelKind::ImprovedBerry,
                AtmosParams {
                    a: 0.3,
                    k1: 1.4,
                    k2: 0.8,
                },
            ),
            (
                ModelKind::Berry,
                AtmosParams {
                    a: 0.2,
                    k1: 1.0,
                    k2: 1.0,
                },
            ),
            (ModelKind::Rayleigh, AtmosParams::RAYLEIGH),
        ] {
            for chi_deg in [-170.0f64, -60.0, 10.0, 135.0] {
                let truth = Params {
                    chi: chi_deg.to_radians(),
                    beta: 35f64.to_radians(),
                    atmos,
                };
                let data = disc_data(&truth, (44f64.to_radians() / 2.0).tan());
                // Exact data determine k1, k2: no prior, so the truth is the exact minimum.
                let cfg = SolverConfig {
                    model,
                    k_prior_sigma: 0.0,
                    ..SolverConfig::default()
                };
                let (fit, alt) = solve_cold(&data, &cfg, &mut Helper::serial());
                // On two threads the full-data passes sum the same terms in another order.
                let (fit2, alt2) = solve_cold(&data, &cfg, &mut two);
                let apart = |a: &Fit, b: &Fit| {
                    crate::geometry::angles::wrap_pi(a.params.chi - b.params.chi)
                        .abs()
                        .max((a.params.beta - b.params.beta).abs())
                };
                assert!(
                    apart(&fit, &fit2) < 1e-9,
                    "{model:?} χ {chi_deg}: two threads"
                );
                assert!(apart(&alt, &alt2) < 1e-9, "{model:?} χ {chi_deg}: partner");
                let err = crate::geometry::angles::wrap_pi(fit.params.chi - truth.chi).to_degrees();
                assert!(err.abs() < 1e-4, "{model:?} χ {chi_deg}: error {err}°");
                assert!((fit.params.beta - truth.beta).abs() < 1e-4);
                assert!(fit.residual_rms_deg() < 1e-4);
                let alt_err =
                    crate::geometry::angles::wrap_pi(alt.params.chi - truth.chi - PI).to_degrees();
                assert!(alt_err.abs() < 30.0, "partner {alt_err}");
            }
        }
    }

    /// Eight patches of clear sky between clouds, each a cluster, σψ = 1° of noise; the cloud's
    /// own light turns the AOP of one patch by `turn_deg`. Returns the fit's χ error over its σ,
    /// and the σ (degrees).
    fn patchy_sky(turn_deg: f64, seed: u64) -> (f64, f64) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let truth = truth_40_35();
        let sigma = 1f64.to_radians();
        let r = (44f64.to_radians() / 2.0).tan();
        let mut d = FitData::default();
        for p in 0..8 {
            d.mark_cluster();
            let (cx, cy) = if p == 0 {
                (0.0, 0.0)
            } else {
                let a = f64::from(p) * std::f64::consts::TAU / 7.0;
                (0.65 * r * a.cos(), 0.65 * r * a.sin())
            };
            for i in 0..8 {
                for j in 0..8 {
                    let z = C64::new(cx + 0.01 * r * f64::from(i), cy + 0.01 * r * f64::from(j));
                    let w = berry_field(&SunPos::new(truth.chi, truth.beta), &truth.atmos, z);
                    let turn = if p == 3 { turn_deg.to_radians() } else { 0.0 };
                    let psi = 0.5 * w.arg()
                        + turn
                        + sigma * rng.sample::<f64, _>(rand_distr::StandardNormal);
                    let m = C64::from_polar(1.0, 2.0 * psi);
                    d.push_weighted(z.re, z.im, m.re, m.im, 1.0 / (sigma * sigma));
                }
            }
        }
        let cfg = SolverConfig::default();
        let fit = refine(&d, truth, &cfg, cfg.max_iterations);
        let err = crate::geometry::angles::wrap_pi(fit.params.chi - truth.chi);
        (err / fit.var_chi.sqrt(), fit.var_chi.sqrt().to_degrees())
    }

    /// One patch of eight turned by the cloud's own light pulls the fit toward it. The
    /// sandwich over the eight clusters saw 1.1–1.45σ of error at every turn (each patch's
    /// score is small once the fit has moved toward it); the clusters' jackknife sees how far
    /// the fit moves without each one, and its σ covers the error. A clear sky's σ is not
    /// made much larger.
    #[test]
    fn a_patch_that_pulls_the_fit_widens_its_sigma_to_cover_the_error() {
        for turn in [2.0, 5.0, 10.0] {
            for seed in 0..5 {
                let (e, s) = patchy_sky(turn, seed);
                assert!(
                    e.abs() <= 1.0,
                    "turn {turn}°, seed {seed}: {e:.2}σ (σ {s:.3}°)"
                );
            }
        }
        for seed in 0..5 {
            let (e, s) = patchy_sky(0.0, seed);
            // 1° of noise on 512 units: about 0.07° of χ.
            assert!(
                e.abs() <= 3.0 && s < 0.1,
                "clear, seed {seed}: {e:.2}σ (σ {s:.3}°)"
            );
        }
    }

    /// A fit that all but one cluster leave undetermined (the others all look at one point of
    /// the sky) has no honest σ: its χ variance is infinite, or beyond any use.
    #[test]
    fn a_fit_resting_on_one_cluster_has_no_finite_sigma() {
        let truth = truth_40_35();
        let mut d = disc_data(&truth, 0.2);
        // One cluster of everything, then six of one unit each, all at the same point.
        let all = FitData {
            cluster_starts: Vec::new(),
            ..d.clone()
        };
        d = all;
        let z = C64::new(0.05, 0.02);
        let w = berry_field(&SunPos::new(truth.chi, truth.beta), &truth.atmos, z);
        let m = w / w.norm();
        for _ in 0..6 {
            d.mark_cluster();
            d.push(z.re, z.im, m.re, m.im);
        }
        let cfg = SolverConfig::default();
        let fit = refine(&d, truth, &cfg, cfg.max_iterations);
        let sigma = fit.var_chi.sqrt().to_degrees();
        assert!(sigma.is_nan() || sigma >= 45.0, "σ {sigma}°");
    }
}
