//! What one fit covers: every unit on its own (the per-unit fit of eq. 25), one set of
//! parameters for the whole sensor, or low-order maps over the sensor.
//!
//! A polarizer error common to the sensor (a gain imbalance of one channel, a polarizer angle
//! offset from the mask) shows in every unit alike; a handful of frames determines it, where the
//! per-unit fit needs twenty sky states and more. The sensor-wide fit pools every unit's
//! observations into one fit of the same parameterisation ([`super::unit_fit::fit_unit`]); the
//! smooth fit pools the units of each tile of a coarse grid and fits each of the twenty
//! parameters across the tiles with a quadratic surface in the unit's position (a plane where
//! too few tiles hold data), for variation that follows the optics (vignetting, a tilted mask).

use super::unit_fit::{fit_unit, UnitCost, UnitFit, UnitFitConfig, UnitObservation, NPARAM};
use crate::calibration::{ErrorBounds, UnitErrors, NOMINAL_ALPHA};
use serde::Serialize;

/// What one fit covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scope {
    /// One set of parameters (their AOP-visible combinations) for every unit.
    Sensor,
    /// Low-order maps over the sensor.
    Smooth,
    /// Every unit on its own (the paper's eq. 25).
    Unit,
}

impl Scope {
    /// Every scope, in the order of growing data needs.
    pub const ALL: [Scope; 3] = [Scope::Sensor, Scope::Smooth, Scope::Unit];

    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Scope::Sensor => "sensor",
            Scope::Smooth => "smooth",
            Scope::Unit => "unit",
        }
    }

    /// What the scope needs: fewest frames, fewest distinct sky states, smallest spread of
    /// the rotations (the smallest arc holding every heading), degrees.
    pub fn needs(self) -> Needs {
        match self {
            Scope::Sensor => Needs {
                frames: 8,
                states: 8,
                spread_deg: 90.0,
            },
            Scope::Smooth => Needs {
                frames: 12,
                states: 12,
                spread_deg: 90.0,
            },
            Scope::Unit => Needs {
                frames: super::MIN_SKY_STATES,
                states: super::MIN_SKY_STATES,
                spread_deg: 0.0,
            },
        }
    }

    /// The scope the data support best: `unit` from 36 sky states over at least 270° (the
    /// paper's 36 headings), `smooth` from 24 over at least 270°, `sensor` otherwise. Maps
    /// over the sensor need the sky to turn across it by more than a half turn: the AOP
    /// pattern is nearly symmetric under a half turn, and over 180° a map fixed to the sensor
    /// can stand in for the shape of the sky (with rotations relative to the first frame, a
    /// smooth fit of a narrow pinhole over 180° traded 13° of sun elevation for its maps).
    pub fn default_for(frames: usize, states: usize, spread_deg: f64) -> Scope {
        if frames >= 36 && states >= 36 && spread_deg >= 270.0 {
            Scope::Unit
        } else if frames >= 24 && states >= 24 && spread_deg >= 270.0 {
            Scope::Smooth
        } else {
            Scope::Sensor
        }
    }
}

impl std::str::FromStr for Scope {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Scope::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown scope {s:?} (sensor, smooth or unit)"))
    }
}

/// The data a scope needs (see [`Scope::needs`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Needs {
    /// Fewest frames.
    pub frames: usize,
    /// Fewest distinct sky states.
    pub states: usize,
    /// Smallest spread of the headings, degrees.
    pub spread_deg: f64,
}

/// The smallest arc (degrees) that holds every heading.
pub fn rotation_spread_deg(headings: &[f64]) -> f64 {
    let mut h: Vec<f64> = headings
        .iter()
        .filter(|v| v.is_finite())
        .map(|v| v.rem_euclid(360.0))
        .collect();
    if h.len() < 2 {
        return 0.0;
    }
    h.sort_by(f64::total_cmp);
    let mut gap = 360.0 - (h[h.len() - 1] - h[0]);
    for w in h.windows(2) {
        gap = gap.max(w[1] - w[0]);
    }
    360.0 - gap
}

/// Most observations in one pooled fit (an even subsample of the units beyond).
pub(super) const MAX_POOLED: usize = 400_000;

/// Tiles of the smooth fit along each axis of the unit grid.
const TILES: usize = 4;

/// The weighted RMS AOP residual (degrees) of observations corrected with `errors`, in the
/// convention of the per-unit fit (the angle whose sine is the RMS of sin Δψ).
pub fn aop_rms_deg(obs: &[UnitObservation], errors: &UnitErrors) -> f64 {
    let Some(corr) = errors.fold() else {
        return 90.0;
    };
    let (mut cost, mut wsum) = (0.0, 0.0);
    for o in obs {
        let s = corr.apply(o.i);
        let m = s[1].hypot(s[2]);
        if m.is_nan() || m <= 0.0 {
            continue;
        }
        // Doubled angles: measured (s1, s2)/m against the target (c, s).
        let cos2 = (s[1] * o.c + s[2] * o.s) / m;
        // sin²Δ = (1 − cos 2Δ)/2.
        cost += o.w * 0.5 * (1.0 - cos2.clamp(-1.0, 1.0));
        wsum += o.w;
    }
    if wsum <= 0.0 {
        return 90.0;
    }
    (cost / wsum).sqrt().min(1.0).asin().to_degrees()
}

/// One unit's observations for a pooled fit: its position and its observations (weights not
/// normalised).
pub struct PooledUnit<'a> {
    /// Row and column of the unit.
    pub row: u32,
    /// Column.
    pub col: u32,
    /// The observations.
    pub obs: &'a [UnitObservation],
}

/// Fits one set of parameters to the pooled observations of `units` (weights normalised to
/// mean one over the pool; with [`UnitCost::Stokes`] its scale set from the pool's). None
/// without observations.
pub fn fit_pooled(units: &[PooledUnit<'_>], cfg: &UnitFitConfig) -> Option<UnitFit> {
    let total: usize = units.iter().map(|u| u.obs.len()).sum();
    let stride = total.div_ceil(MAX_POOLED).max(1);
    let mut pool: Vec<UnitObservation> = Vec::with_capacity(total / stride + 1);
    for u in units.iter().step_by(stride) {
        pool.extend_from_slice(u.obs);
    }
    let mean = pool.iter().map(|o| o.w).sum::<f64>() / pool.len().max(1) as f64;
    if pool.is_empty() || mean.is_nan() || mean <= 0.0 {
        return None;
    }
    for o in &mut pool {
        o.w /= mean;
    }
    // The Stokes residuals' scale is the pool's (see [`UnitCost::Stokes`]).
    let cfg = match cfg.cost {
        UnitCost::Stokes { kappa, .. } => UnitFitConfig {
            cost: UnitCost::Stokes {
                kappa,
                scale: 0.25 / mean,
            },
            ..*cfg
        },
        UnitCost::Aop => *cfg,
    };
    fit_unit(&pool, &cfg)
}

/// The smooth fit: per tile of a [`TILES`]×[`TILES`] grid over the units' extent a pooled fit,
/// then each parameter as a quadratic surface in the unit's position (a plane with fewer than
/// ten tiles, a constant with fewer than four), weighted by each tile's observations, clamped
/// to `bounds`. Returns per unit (in the order of `units`) its parameters; None without data.
pub fn fit_smooth(units: &[PooledUnit<'_>], cfg: &UnitFitConfig) -> Option<Vec<UnitErrors>> {
    if units.is_empty() {
        return None;
    }
    let (r0, r1) = units
        .iter()
        .fold((u32::MAX, 0), |(a, b), u| (a.min(u.row), b.max(u.row)));
    let (c0, c1) = units
        .iter()
        .fold((u32::MAX, 0), |(a, b), u| (a.min(u.col), b.max(u.col)));
    let norm = |v: u32, lo: u32, hi: u32| {
        if hi > lo {
            2.0 * f64::from(v - lo) / f64::from(hi - lo) - 1.0
        } else {
            0.0
        }
    };
    let tile = |v: f64| (((v + 1.0) * 0.5 * TILES as f64) as usize).min(TILES - 1);
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); TILES * TILES];
    for (k, u) in units.iter().enumerate() {
        let (y, x) = (norm(u.row, r0, r1), norm(u.col, c0, c1));
        members[tile(y) * TILES + tile(x)].push(k);
    }
    // Per tile: its centre (mean position), weight (observations) and fitted parameters.
    let mut samples: Vec<(f64, f64, f64, [f64; NPARAM])> = Vec::new();
    for m in &members {
        let obs: usize = m.iter().map(|&k| units[k].obs.len()).sum();
        if obs < 4 * NPARAM {
            continue;
        }
        let pooled: Vec<PooledUnit<'_>> = m
            .iter()
            .map(|&k| PooledUnit {
                row: units[k].row,
                col: units[k].col,
                obs: units[k].obs,
            })
            .collect();
        let Some(fit) = fit_pooled(&pooled, cfg) else {
            continue;
        };
        let n = m.len() as f64;
        let y = m.iter().map(|&k| norm(units[k].row, r0, r1)).sum::<f64>() / n;
        let x = m.iter().map(|&k| norm(units[k].col, c0, c1)).sum::<f64>() / n;
        samples.push((x, y, obs as f64, fit.errors.to_array()));
    }
    if samples.is_empty() {
        return None;
    }
    let terms = if samples.len() >= 10 {
        6
    } else if samples.len() >= 4 {
        3
    } else {
        1
    };
    let basis = |x: f64, y: f64| -> [f64; 6] { [1.0, x, y, x * x, x * y, y * y] };
    let mut ata = nalgebra::DMatrix::<f64>::zeros(terms, terms);
    let mut atb = nalgebra::DMatrix::<f64>::zeros(terms, NPARAM);
    for (x, y, w, p) in &samples {
        let b = basis(*x, *y);
        for r in 0..terms {
            for c in 0..terms {
                ata[(r, c)] += w * b[r] * b[c];
            }
            for (j, v) in p.iter().enumerate() {
                atb[(r, j)] += w * b[r] * v;
            }
        }
    }
    let coef = ata.lu().solve(&atb)?;
    let out = units
        .iter()
        .map(|u| {
            let b = basis(norm(u.col, c0, c1), norm(u.row, r0, r1));
            let mut p = [0.0; NPARAM];
            for (j, v) in p.iter_mut().enumerate() {
                *v = (0..terms).map(|r| coef[(r, j)] * b[r]).sum();
            }
            clamp_to(&UnitErrors::from_array(&p), &cfg.bounds)
        })
        .collect();
    Some(out)
}

/// `e` with every parameter inside `bounds`.
fn clamp_to(e: &UnitErrors, b: &ErrorBounds) -> UnitErrors {
    let mut out = *e;
    for (k, nominal) in NOMINAL_ALPHA.iter().enumerate() {
        out.lambda[k] = out.lambda[k].clamp(b.lambda.0, b.lambda.1);
        out.delta[k] = out.delta[k].clamp(b.delta.0, b.delta.1);
        out.beta[k] = out.beta[k].clamp(b.beta.0, b.beta.1);
        out.eta[k] = out.eta[k].clamp(b.eta.0, b.eta.1);
        out.alpha[k] = out.alpha[k].clamp(nominal - b.alpha_dev, nominal + b.alpha_dev);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spread_is_the_smallest_arc_holding_every_heading() {
        assert_eq!(rotation_spread_deg(&[0.0]), 0.0);
        assert!((rotation_spread_deg(&[0.0, 90.0, 45.0]) - 90.0).abs() < 1e-12);
        // Across north: 350°, 10°, 40° span 50°.
        assert!((rotation_spread_deg(&[350.0, 10.0, 40.0]) - 50.0).abs() < 1e-12);
        assert!((rotation_spread_deg(&[-10.0, 10.0]) - 20.0).abs() < 1e-12);
        let full: Vec<f64> = (0..36).map(|k| 10.0 * f64::from(k)).collect();
        assert!((rotation_spread_deg(&full) - 350.0).abs() < 1e-12);
    }

    #[test]
    fn the_default_scope_follows_frames_and_spread() {
        assert_eq!(Scope::default_for(8, 8, 90.0), Scope::Sensor);
        assert_eq!(Scope::default_for(19, 19, 180.0), Scope::Sensor);
        assert_eq!(Scope::default_for(37, 37, 180.0), Scope::Sensor);
        assert_eq!(Scope::default_for(24, 24, 345.0), Scope::Smooth);
        assert_eq!(Scope::default_for(36, 36, 350.0), Scope::Unit);
        assert_eq!(Scope::default_for(360, 36, 200.0), Scope::Sensor);
        assert_eq!("smooth".parse::<Scope>(), Ok(Scope::Smooth));
        assert!("tile"
            .parse::<Scope>()
            .unwrap_err()
            .contains("sensor, smooth or unit"));
    }

    /// Observations of one unit with sensor errors `e` under skylike light.
    fn observations(e: &UnitErrors, n: usize, phase: f64) -> Vec<UnitObservation> {
        (0..n)
            .map(|m| {
                let psi = phase + std::f64::consts::PI * m as f64 / n as f64;
                let (i, d) = (0.4, 0.4 + 0.1 * ((m % 3) as f64));
                let raw = e.response(i, d, psi);
                let (s, c) = (2.0 * psi).sin_cos();
                UnitObservation {
                    i: raw,
                    c,
                    s,
                    w: d * d * i,
                }
            })
            .collect()
    }

    #[test]
    fn a_sensor_wide_error_comes_back_from_the_pool_and_a_smooth_map_from_the_tiles() {
        let mut truth = UnitErrors::NOMINAL;
        truth.lambda[0] = 1.02;
        truth.alpha[1] += 0.5f64.to_radians();
        let obs: Vec<Vec<UnitObservation>> = (0..256)
            .map(|k| observations(&truth, 8, 0.003 * f64::from(k)))
            .collect();
        let units: Vec<PooledUnit<'_>> = obs
            .iter()
            .enumerate()
            .map(|(k, o)| PooledUnit {
                row: (k / 16) as u32,
                col: (k % 16) as u32,
                obs: o,
            })
            .collect();
        let cfg = UnitFitConfig::default();
        let fit = fit_pooled(&units, &cfg).expect("a fit");
        let all: Vec<UnitObservation> = obs.concat();
        assert!(aop_rms_deg(&all, &UnitErrors::NOMINAL) > 0.2);
        assert!(aop_rms_deg(&all, &fit.errors) < 1e-3, "{:?}", fit);
        let smooth = fit_smooth(&units, &cfg).expect("a smooth fit");
        assert_eq!(smooth.len(), units.len());
        for (u, e) in units.iter().zip(&smooth) {
            assert!(aop_rms_deg(u.obs, e) < 1e-3, "{e:?}");
        }
    }
}
