//! Step 2 of Sec. III-C: a frame's atmospheric parameters [A, k1, k2] fitted to its measured
//! AOP with the sun held at its theoretical position (eq. 26).

use crate::sky::{AtmosParam, AtmosParams, FitKernel, ModelKind, SunPos};
use crate::solver::residuals::normal_equations;
use crate::solver::{Bounds, FitData, Params};
use nalgebra::{Matrix3, Vector3};

/// The fitted atmosphere of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtmosFit {
    /// Fitted parameters (Rayleigh: A = 0, k1 = k2 = 1; Berry: k1 = k2 = 1).
    pub atmos: AtmosParams,
    /// RMS AOP residual (as the angle whose sine is the RMS of sin Δ), degrees.
    pub residual_rms_deg: f64,
    /// Fraction of units within 10° of the model (eq. 28).
    pub similarity: f64,
    /// Units used.
    pub n: usize,
}

fn rms_deg(cost: f64, n: usize) -> f64 {
    if n == 0 {
        return 90.0;
    }
    (cost / n as f64).sqrt().min(1.0).asin().to_degrees()
}

/// Fits the atmospheric parameters `model` uses to `data` (units in the frame the sun is given
/// in) for the sun fixed at `sun`, starting from `start`, inside `bounds`. `k_prior_weight`
/// pulls k1, k2 toward 1 as in the heading solve (per unit).
pub fn fit_atmosphere(
    data: &FitData,
    sun: SunPos,
    model: ModelKind,
    bounds: &Bounds,
    start: AtmosParams,
    k_prior_weight: f64,
    max_iterations: usize,
) -> AtmosFit {
    let (atmos, fits) = fit_atmosphere_joint(
        &[(data, sun)],
        model,
        bounds,
        start,
        k_prior_weight,
        max_iterations,
    );
    fits.first().copied().unwrap_or(AtmosFit {
        atmos,
        residual_rms_deg: 90.0,
        similarity: 0.0,
        n: 0,
    })
}

/// One atmosphere for several frames, each with its own sun: the sum of their costs is
/// minimized. Returns the parameters and each frame's fit statistics at them.
#[allow(clippy::needless_range_loop)]
pub fn fit_atmosphere_joint(
    frames: &[(&FitData, SunPos)],
    model: ModelKind,
    bounds: &Bounds,
    start: AtmosParams,
    k_prior_weight: f64,
    max_iterations: usize,
) -> (AtmosParams, Vec<AtmosFit>) {
    // Indices into [A, k1, k2] of what the model fits.
    let free: Vec<usize> = model.free_atmosphere().iter().map(|p| p.index()).collect();
    let lo = [bounds.a.0, bounds.k1.0, bounds.k2.0];
    let hi = [bounds.a.1, bounds.k1.1, bounds.k2.1];
    let clamp = |p: [f64; 3]| -> [f64; 3] {
        let mut q = p;
        for &j in &free {
            q[j] = q[j].clamp(lo[j], hi[j]);
        }
        q
    };
    let start = model.effective(start);
    let mut x = clamp([start.a, start.k1, start.k2]);
    let units: usize = frames.iter().map(|(d, _)| d.len()).sum();
    let prior = k_prior_weight * units as f64;
    // The anti-sun scales the prior holds near 1: those the model fits.
    let prior_on: Vec<usize> = [AtmosParam::K1, AtmosParam::K2]
        .into_iter()
        .filter(|k| model.fits(*k))
        .map(AtmosParam::index)
        .collect();
    let params =
        |x: &[f64; 3], sun: &SunPos| Params::from_array([sun.chi, sun.elevation, x[0], x[1], x[2]]);
    let normal = |data: &FitData, p: &Params| match model.fit_kernel() {
        FitKernel::BerryFamily => normal_equations(data, p),
    };
    // Summed normal equations over the frames, in [A, k1, k2].
    let eval = |x: &[f64; 3]| {
        let mut jtj = [[0.0; 3]; 3];
        let mut jtr = [0.0; 3];
        let mut cost = 0.0;
        for (data, sun) in frames {
            let ne = normal(data, &params(x, sun));
            for r in 0..3 {
                for c in 0..3 {
                    jtj[r][c] += ne.jtj[r + 2][c + 2];
                }
                jtr[r] += ne.jtr[r + 2];
            }
            cost += ne.cost;
        }
        if prior > 0.0 {
            for &j in &prior_on {
                jtj[j][j] += prior;
                jtr[j] += prior * (x[j] - 1.0);
                cost += prior * (x[j] - 1.0) * (x[j] - 1.0);
            }
        }
        (jtj, jtr, cost)
    };
    if !free.is_empty() {
        let mut cur = eval(&x);
        let mut mu = 1e-3;
        for _ in 0..max_iterations {
            let mut accepted = false;
            let mut done = false;
            while mu < 1e8 {
                let mut a = Matrix3::<f64>::identity();
                let mut b = Vector3::<f64>::zeros();
                for (r, &i) in free.iter().enumerate() {
                    for (c, &j) in free.iter().enumerate() {
                        a[(r, c)] = cur.0[i][j];
                    }
                    a[(r, r)] += mu * cur.0[i][i].max(1e-12) + 1e-15;
                    b[r] = -cur.1[i];
                }
                let Some(chol) = a.cholesky() else {
                    mu *= 10.0;
                    continue;
                };
                let step = chol.solve(&b);
                let mut trial = x;
                for (r, &i) in free.iter().enumerate() {
                    trial[i] += step[r];
                }
                let trial = clamp(trial);
                let moved = (0..3).map(|i| (trial[i] - x[i]).abs()).fold(0.0, f64::max);
                let t = eval(&trial);
                if t.2 < cur.2 {
                    done = moved < 1e-8 || cur.2 - t.2 < 1e-12 * cur.2;
                    x = trial;
                    cur = t;
                    mu = (mu * 0.3).max(1e-9);
                    accepted = true;
                    break;
                }
                if moved < 1e-10 {
                    break;
                }
                mu *= 10.0;
            }
            if !accepted || done {
                break;
            }
        }
    }
    let atmos = model.effective(AtmosParams {
        a: x[0],
        k1: x[1],
        k2: x[2],
    });
    let fits = frames
        .iter()
        .map(|(data, sun)| {
            let plain = normal(data, &params(&x, sun));
            AtmosFit {
                atmos,
                residual_rms_deg: rms_deg(plain.cost, plain.n),
                similarity: if plain.n == 0 {
                    0.0
                } else {
                    plain.similar as f64 / plain.n as f64
                },
                n: plain.n,
            }
        })
        .collect();
    (atmos, fits)
}
