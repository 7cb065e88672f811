//! Step 2 of Sec. III-C: a frame's atmospheric parameters [A, k1, k2] fitted to its measured
//! AOP with the sun held at its theoretical position (eq. 26).

use crate::sky::{AtmosParams, ModelKind, SunPos};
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
    let free: &[usize] = match model {
        ModelKind::Rayleigh => &[],
        ModelKind::Berry => &[2],
        ModelKind::ImprovedBerry => &[2, 3, 4],
    };
    let lo = [0.0, 0.0, bounds.a.0, bounds.k1.0, bounds.k2.0];
    let hi = [0.0, 0.0, bounds.a.1, bounds.k1.1, bounds.k2.1];
    let clamp = |p: [f64; 5]| -> [f64; 5] {
        let mut q = p;
        for &j in free {
            q[j] = q[j].clamp(lo[j], hi[j]);
        }
        q
    };
    let start = model.effective(start);
    let mut x = clamp([sun.chi, sun.elevation, start.a, start.k1, start.k2]);
    let prior = if model == ModelKind::ImprovedBerry {
        k_prior_weight * data.len() as f64
    } else {
        0.0
    };
    let eval = |x: &[f64; 5]| {
        let mut ne = normal_equations(data, &Params::from_array(*x));
        for j in [3usize, 4] {
            if prior > 0.0 {
                ne.jtj[j][j] += prior;
                ne.jtr[j] += prior * (x[j] - 1.0);
                ne.cost += prior * (x[j] - 1.0) * (x[j] - 1.0);
            }
        }
        ne
    };
    let mut ne = eval(&x);
    let mut mu = 1e-3;
    if !free.is_empty() {
        for _ in 0..max_iterations {
            let nf = free.len();
            let mut a = Matrix3::<f64>::identity();
            let mut b = Vector3::<f64>::zeros();
            let mut accepted = false;
            let mut done = false;
            while mu < 1e8 {
                for (r, &i) in free.iter().enumerate() {
                    for (c, &j) in free.iter().enumerate() {
                        a[(r, c)] = ne.jtj[i][j];
                    }
                    a[(r, r)] += mu * ne.jtj[i][i].max(1e-12) + 1e-15;
                    b[r] = -ne.jtr[i];
                }
                let Some(chol) = a.cholesky() else {
                    mu *= 10.0;
                    continue;
                };
                let step = chol.solve(&b);
                let mut trial = x;
                for (r, &i) in free.iter().enumerate().take(nf) {
                    trial[i] += step[r];
                }
                let trial = clamp(trial);
                let moved = free
                    .iter()
                    .map(|&i| (trial[i] - x[i]).abs())
                    .fold(0.0, f64::max);
                let t = eval(&trial);
                if t.cost < ne.cost {
                    done = moved < 1e-8 || ne.cost - t.cost < 1e-12 * ne.cost;
                    x = trial;
                    ne = t;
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
    // The data part of the cost, without the prior.
    let plain = normal_equations(data, &Params::from_array(x));
    let p = Params::from_array(x);
    AtmosFit {
        atmos: model.effective(p.atmos),
        residual_rms_deg: rms_deg(plain.cost, plain.n),
        similarity: if plain.n == 0 {
            0.0
        } else {
            plain.similar as f64 / plain.n as f64
        },
        n: plain.n,
    }
}
