//! Tests of the per-unit fit.

use super::*;
use crate::sim::random_unit_errors;

/// The K-space normal matrix is the Gauss–Newton matrix of the residuals √w·sin Δ, built
/// here independently from the definition: Σ w·cos²Δ·(½·∂θ)(½·∂θ)ᵀ, with the corrected
/// angle θ = atan2(y, x) differentiated numerically in the ten entries of K.
#[test]
fn the_normal_matrix_in_k_space_is_the_gauss_newton_matrix_of_the_residuals() {
    let obs: Vec<UnitObservation> = (0..40)
        .map(|m| {
            let f = m as f64;
            let psi = 0.37 * f;
            UnitObservation {
                i: [
                    0.31 + 0.1 * (0.5 * f).sin(),
                    0.27 + 0.1 * (0.3 * f).cos(),
                    0.22 + 0.05 * (0.7 * f).sin(),
                    0.29 + 0.05 * (0.2 * f).cos(),
                ],
                c: (2.0 * psi).cos(),
                s: (2.0 * psi).sin(),
                w: 1.0 + 0.1 * f,
            }
        })
        .collect();
    let k = [
        [1.02, 0.03, -0.97, -0.02, 0.004],
        [0.01, 0.99, -0.03, -1.01, -0.003],
    ];
    let n = accumulate(&k, &obs, false, UnitCost::Aop).n;
    let theta = |k: &[[f64; 5]; 2], o: &UnitObservation| {
        let v = [o.i[0], o.i[1], o.i[2], o.i[3], 1.0];
        let dot = |r: &[f64; 5]| r.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>();
        dot(&k[1]).atan2(dot(&k[0]))
    };
    let mut want = M10::zeros();
    for o in &obs {
        let t0 = theta(&k, o);
        let c2 = (t0 - o.s.atan2(o.c)).cos();
        let h = 1e-6;
        let mut grad = [0.0; 10];
        for (p, g) in grad.iter_mut().enumerate() {
            let (mut up, mut down) = (k, k);
            up[p / 5][p % 5] += h;
            down[p / 5][p % 5] -= h;
            *g = 0.5 * (theta(&up, o) - theta(&down, o)) / (2.0 * h);
        }
        for a in 0..10 {
            for b in 0..10 {
                want[(a, b)] += o.w * 0.5 * (1.0 + c2) * grad[a] * grad[b];
            }
        }
    }
    let scale = want.abs().max();
    for a in 0..10 {
        for b in 0..10 {
            assert!(
                (n[(a, b)] - want[(a, b)]).abs() < 1e-6 * scale,
                "N[{a}][{b}] = {}, the Gauss–Newton matrix has {}",
                n[(a, b)],
                want[(a, b)]
            );
        }
    }
}

fn synthetic(truth: &UnitErrors, n: usize) -> Vec<UnitObservation> {
    (0..n)
        .map(|m| {
            let psi = m as f64 * 0.37;
            let i = 0.2 + 0.3 * ((m as f64) * 0.11).sin().abs();
            let d = 0.2 + 0.4 * ((m as f64) * 0.07).cos().abs();
            let r = truth.response(i, d, psi);
            UnitObservation {
                i: r,
                c: (2.0 * psi).cos(),
                s: (2.0 * psi).sin(),
                w: 1.0,
            }
        })
        .collect()
}

#[test]
fn analytic_derivative_of_k_matches_finite_differences() {
    let h = [0.1; NPARAM];
    let e = random_unit_errors(7, 3, 4, &ErrorBounds::PAPER);
    let theta = e.to_array();
    let (k0, d) = correction_matrix(&theta, &h, true).unwrap();
    for j in 0..NPARAM {
        let eps = 1e-6;
        let mut t = theta;
        t[j] += eps * h[j];
        let (k1, _) = correction_matrix(&t, &h, false).unwrap();
        for r in 0..2 {
            for c in 0..5 {
                let fd = (k1[r][c] - k0[r][c]) / eps;
                let an = d[(5 * r + c, j)];
                assert!(
                    (fd - an).abs() < 1e-4 * (1.0 + an.abs()),
                    "param {j}, K[{r}][{c}]: analytic {an}, numeric {fd}"
                );
            }
        }
    }
}

#[test]
fn exact_hessian_matches_finite_differences_of_the_gradient() {
    // Noisy, badly fitted data away from nominal, so that the residuals' own curvature
    // (what Gauss–Newton leaves out) matters.
    let truth = random_unit_errors(5, 9, 1, &ErrorBounds::PAPER);
    let mut obs = synthetic(&truth, 200);
    for (m, o) in obs.iter_mut().enumerate() {
        for (k, v) in o.i.iter_mut().enumerate() {
            *v += 0.01 * ((((m * 7 + k * 13) % 17) as f64) / 8.0 - 1.0);
        }
        o.w = 0.5 + ((m % 5) as f64) * 0.25;
    }
    let red = Reduced::new(&ErrorBounds::PAPER);
    let t = red.jacobian();
    let prior = M8::identity() * 1e-3;
    let u = V8::from_column_slice(&[0.3, -0.2, 0.1, 0.25, 0.4, -0.3, 0.5, -0.2]);
    let e = evaluate(&red, &t, &u, &obs, &prior, true, UnitCost::Aop).unwrap();
    let h = e.h.unwrap();
    let mut worst_gn: f64 = 0.0;
    for j in 0..NFIT {
        let eps = 1e-6;
        let (mut up, mut dn) = (u, u);
        up[j] += eps;
        dn[j] -= eps;
        let gu = evaluate(&red, &t, &up, &obs, &prior, false, UnitCost::Aop)
            .unwrap()
            .g;
        let gd = evaluate(&red, &t, &dn, &obs, &prior, false, UnitCost::Aop)
            .unwrap()
            .g;
        let fd = (gu - gd) / (2.0 * eps);
        for i in 0..NFIT {
            let scale = (h[(i, i)] * h[(j, j)]).abs().sqrt();
            assert!(
                (fd[i] - h[(i, j)]).abs() < 1e-6 * scale,
                "H[{i}][{j}]: analytic {}, numeric {}",
                h[(i, j)],
                fd[i]
            );
            worst_gn = worst_gn.max((fd[i] - e.n[(i, j)]).abs() / scale);
        }
    }
    // The check can tell: the Gauss–Newton matrix differs from the Hessian here.
    assert!(worst_gn > 1e-3, "{worst_gn}");
    // And the gradient is the derivative of half the cost.
    for j in 0..NFIT {
        let eps = 1e-6;
        let (mut up, mut dn) = (u, u);
        up[j] += eps;
        dn[j] -= eps;
        let cu = evaluate(&red, &t, &up, &obs, &prior, false, UnitCost::Aop)
            .unwrap()
            .cost;
        let cd = evaluate(&red, &t, &dn, &obs, &prior, false, UnitCost::Aop)
            .unwrap()
            .cost;
        let fd = 0.5 * (cu - cd) / (2.0 * eps);
        assert!(
            (fd - e.g[j]).abs() < 1e-6 * (1.0 + e.g[j].abs()),
            "g[{j}]: {} vs {fd}",
            e.g[j]
        );
    }
}

#[test]
fn exact_data_recovers_the_aop_relevant_part() {
    let cfg = UnitFitConfig::default();
    for unit in 0..20 {
        let truth = random_unit_errors(11, unit, 2 * unit, &ErrorBounds::PAPER);
        let obs = synthetic(&truth, 360);
        let fit = fit_unit(&obs, &cfg).unwrap();
        let before = aop_error_deg(&UnitErrors::NOMINAL, &truth).unwrap();
        let after = aop_error_deg(&fit.errors, &truth).unwrap();
        println!(
            "unit {unit}: {before:.3}° → {after:.5}°, {} iterations, {} at bound",
            fit.iterations, fit.at_bound
        );
        assert!(
            after < 0.05 && after < before / 20.0,
            "unit {unit}: AOP error {before:.3}° before, {after:.4}° after, rms {} → {}",
            fit.rms_before_deg,
            fit.rms_after_deg
        );
        fit.errors.check(&ErrorBounds::PAPER).unwrap();
        // Invisible directions stay near nominal: the common gain.
        let mean_l = fit.errors.lambda.iter().sum::<f64>() / 4.0;
        let mean_b = fit.errors.beta.iter().sum::<f64>() / 4.0;
        assert!((mean_l - 1.0).abs() < 0.02, "{mean_l}");
        assert!((mean_b - 0.5).abs() < 0.01, "{mean_b}");
    }
}

/// The Stokes residual (the pooled fits of a relative sequence) recovers exact data as the AOP
/// cost does.
#[test]
fn exact_data_recovers_the_aop_relevant_part_with_the_stokes_residual() {
    let cfg = UnitFitConfig {
        cost: UnitCost::Stokes {
            kappa: 0.01,
            scale: 1.0,
        },
        ..UnitFitConfig::default()
    };
    for unit in 0..10 {
        let truth = random_unit_errors(11, unit, 2 * unit, &ErrorBounds::PAPER);
        let obs = synthetic(&truth, 360);
        let fit = fit_unit(&obs, &cfg).unwrap();
        let before = aop_error_deg(&UnitErrors::NOMINAL, &truth).unwrap();
        let after = aop_error_deg(&fit.errors, &truth).unwrap();
        assert!(
            after < 0.05 && after < before / 20.0,
            "unit {unit}: AOP error {before:.3}° before, {after:.4}° after"
        );
    }
}

#[test]
fn nominal_sensor_stays_nominal() {
    let obs = synthetic(&UnitErrors::NOMINAL, 100);
    let fit = fit_unit(&obs, &UnitFitConfig::default()).unwrap();
    let d = fit
        .errors
        .to_array()
        .iter()
        .zip(UnitErrors::NOMINAL.to_array())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(d < 1e-9, "{d}");
    assert!(fit.rms_after_deg < 1e-6);
}
