//! The seven AOP-relevant combinations of a unit's parameters, and the AOP error a
//! calibration leaves against the truth.

use crate::calibration::{UnitErrors, NOMINAL_ALPHA};

/// The seven AOP-relevant combinations of a unit's parameters (see the documentation of [`super`]),
/// each in the unit its AOP effect is naturally read in.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AopCombinations {
    /// Mean polarizer-angle error ¼Σ(α̃_k − nominal), degrees: a rotation of the whole AOP.
    pub mean_angle_deg: f64,
    /// ¼[(Δα₀ + Δα₉₀) − (Δα₄₅ + Δα₁₃₅)], degrees: the cos 4ψ term.
    pub pair_angle_deg: f64,
    /// ln(g₀/g₉₀), g = λβ: the sin 2ψ/d term.
    pub gain_ratio_0_90: f64,
    /// ln(g₄₅/g₁₃₅).
    pub gain_ratio_45_135: f64,
    /// ½ ln(p₄₅p₁₃₅ / (p₀p₉₀)), p = λβη: the sin 4ψ term.
    pub polarized_gain_balance: f64,
    /// (δ₀ − δ₉₀)/(2ḡ): offset difference in units of incident full scale.
    pub offset_0_90: f64,
    /// (δ₄₅ − δ₁₃₅)/(2ḡ).
    pub offset_45_135: f64,
}

impl AopCombinations {
    /// The combinations of `e`.
    pub fn of(e: &UnitErrors) -> Self {
        let g: [f64; 4] = std::array::from_fn(|k| e.lambda[k] * e.beta[k]);
        let p: [f64; 4] = std::array::from_fn(|k| g[k] * e.eta[k]);
        let da: [f64; 4] = std::array::from_fn(|k| (e.alpha[k] - NOMINAL_ALPHA[k]).to_degrees());
        let gm = 0.25 * g.iter().sum::<f64>();
        Self {
            mean_angle_deg: 0.25 * da.iter().sum::<f64>(),
            pair_angle_deg: 0.25 * (da[0] + da[2] - da[1] - da[3]),
            gain_ratio_0_90: (g[0] / g[2]).ln(),
            gain_ratio_45_135: (g[1] / g[3]).ln(),
            polarized_gain_balance: 0.5 * (p[1] * p[3] / (p[0] * p[2])).ln(),
            offset_0_90: (e.delta[0] - e.delta[2]) / (2.0 * gm),
            offset_45_135: (e.delta[1] - e.delta[3]) / (2.0 * gm),
        }
    }

    /// As an array in field order.
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.mean_angle_deg,
            self.pair_angle_deg,
            self.gain_ratio_0_90,
            self.gain_ratio_45_135,
            self.polarized_gain_balance,
            self.offset_0_90,
            self.offset_45_135,
        ]
    }

    /// Field names, in the order of [`AopCombinations::to_array`].
    pub const NAMES: [&'static str; 7] = [
        "mean_angle_deg",
        "pair_angle_deg",
        "gain_ratio_0_90",
        "gain_ratio_45_135",
        "polarized_gain_balance",
        "offset_0_90",
        "offset_45_135",
    ];
}

/// The largest AOP error, degrees, that correcting a sensor with errors `truth` by the
/// calibration `fitted` leaves over a grid of skylike light (intensity 0.3 and 0.6 of full
/// scale, DOP 0.2 to 0.6, every AOP): the exact measure of how well a calibration has recovered
/// the AOP-relevant part of the truth. `None` when `fitted` is singular.
pub fn aop_error_deg(fitted: &UnitErrors, truth: &UnitErrors) -> Option<f64> {
    let f = fitted.fold()?;
    let mut worst: f64 = 0.0;
    for &i in &[0.3, 0.6] {
        for &d in &[0.2, 0.4, 0.6] {
            for step in 0..36 {
                let psi = f64::from(step) * 5f64.to_radians();
                let s = f.apply(truth.response(i, d, psi));
                let err = crate::geometry::angles::wrap_axial(0.5 * s[2].atan2(s[1]) - psi);
                worst = worst.max(err.abs());
            }
        }
    }
    Some(worst.to_degrees())
}
