//! Calibration from rotations relative to the first frame (a turntable, a loop against an INS
//! without north): the sun's bearing in the reference frame, and its elevation when no time is
//! given, become unknowns fitted once for the whole sequence together with the atmosphere.
//!
//! Each frame's [`super::FrameReference`] then holds the frame's rotation as `heading_deg` and a
//! base sun: azimuth 0 and any elevation without a time, or the SPA sun of the frame's time. The
//! fit adds one bearing offset o to every base azimuth (the unknown heading of the first frame,
//! up to sign) and, without a time, replaces the elevation by one fitted value. A rotation of
//! all polarizers together (the mean polarizer angle) looks almost exactly like o, so a relative
//! calibration leaves the absolute heading to an absolute reference.

use super::atmosphere::AtmosFit;
use crate::sky::{AtmosParams, FitKernel, ModelKind, SunPos};
use crate::solver::residuals::normal_equations;
use crate::solver::{Bounds, FitData, Params};
use nalgebra::{SMatrix, SVector};

/// How a relative sequence knows its sun.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RelativeSun {
    /// The elevation is an unknown (no time and place): one value for the sequence. Otherwise
    /// each frame's elevation is its reference's (SPA at the frame's time).
    pub fit_elevation: bool,
}

/// The sun and atmosphere fitted to a relative sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SunSkyFit {
    /// Offset added to every frame's base sun azimuth, degrees in [0, 360).
    pub bearing_offset_deg: f64,
    /// The fitted elevation, degrees (None: each frame keeps its own).
    pub elevation_deg: Option<f64>,
    /// Without a fitted elevation: the offset added to every frame's own (SPA) elevation,
    /// degrees (the sky model's sun may stand a little off the true one; 0 unless the joint
    /// fit moved it).
    pub elevation_offset_deg: f64,
    /// The atmosphere.
    pub atmos: AtmosParams,
    /// Per frame, the fit statistics at the solution.
    pub frames: Vec<AtmosFit>,
}

type M5 = SMatrix<f64, 5, 5>;
type V5 = SVector<f64, 5>;

/// Coarse grid of the bearing offset, degrees.
const GRID_STEP_DEG: f64 = 10.0;
/// Coarse grid of the elevation, degrees.
const GRID_ELEVATIONS_DEG: [f64; 6] = [10.0, 22.0, 34.0, 46.0, 58.0, 70.0];
/// Units per frame in the coarse grid.
const GRID_UNITS: usize = 1500;
/// Grid starts refined.
const STARTS: usize = 3;

/// Fits the bearing offset, the elevation (when `sun.fit_elevation`) and the atmosphere of
/// `model` to the frames (each its levelled data and its base sun), after a coarse grid over
/// the offset and elevation. `k_prior_weight` pulls k1, k2 toward 1 per unit, as in
/// [`super::atmosphere::fit_atmosphere_joint`].
pub fn fit_sun_and_atmosphere(
    frames: &[(&FitData, SunPos)],
    sun: RelativeSun,
    model: ModelKind,
    bounds: &Bounds,
    start: AtmosParams,
    k_prior_weight: f64,
) -> SunSkyFit {
    let lm = Lm {
        sun,
        model,
        bounds,
        prior: k_prior_weight,
    };
    let x = grid_start(frames, &lm, start);
    solution(frames, &x, sun, model)
}

/// The per-frame statistics of the sky `fit` (its bearing offset, elevation and atmosphere,
/// held) on `frames`.
pub fn sun_sky_at(
    frames: &[(&FitData, SunPos)],
    fit: &SunSkyFit,
    sun: RelativeSun,
    model: ModelKind,
) -> SunSkyFit {
    let x = V5::new(
        fit.bearing_offset_deg.to_radians(),
        fit.elevation_deg
            .map_or(fit.elevation_offset_deg.to_radians(), f64::to_radians),
        fit.atmos.a,
        fit.atmos.k1,
        fit.atmos.k2,
    );
    solution(frames, &x, sun, model)
}

/// The best of the coarse grid's starts, refined.
fn grid_start(frames: &[(&FitData, SunPos)], lm: &Lm<'_>, start: AtmosParams) -> V5 {
    let (sun, model, bounds, k_prior_weight) = (lm.sun, lm.model, lm.bounds, lm.prior);
    let start = model.effective(start);
    let a0 = [start.a, start.k1, start.k2];
    let small: Vec<FitData> = frames
        .iter()
        .map(|(d, _)| {
            if d.len() > GRID_UNITS {
                d.subsample(GRID_UNITS)
            } else {
                (*d).clone()
            }
        })
        .collect();
    let small_frames: Vec<(&FitData, SunPos)> =
        small.iter().zip(frames.iter().map(|f| f.1)).collect();
    let elevations: Vec<f64> = if sun.fit_elevation {
        GRID_ELEVATIONS_DEG
            .iter()
            .map(|e| e.to_radians().clamp(bounds.beta.0, bounds.beta.1))
            .collect()
    } else {
        vec![0.0]
    };
    let mut grid = Vec::new();
    let steps = (360.0 / GRID_STEP_DEG) as usize;
    for k in 0..steps {
        let o = (k as f64 * GRID_STEP_DEG).to_radians();
        for &e in &elevations {
            let x = V5::new(o, e, a0[0], a0[1], a0[2]);
            let c = total(&small_frames, &x, sun, model, 0.0).cost;
            grid.push((c, x));
        }
    }
    grid.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best: Option<(f64, V5)> = None;
    for (_, x0) in grid.iter().take(STARTS) {
        // The subsample first, then every unit.
        let x1 = lm.run(&small_frames, *x0, 40);
        let x2 = lm.run(frames, x1, 30);
        let c = total(frames, &x2, sun, model, k_prior_weight).cost;
        if best.is_none_or(|(bc, _)| c < bc) {
            best = Some((c, x2));
        }
    }
    best.map_or(grid[0].1, |b| b.1)
}

/// The fit at `x` with each frame's statistics.
fn solution(
    frames: &[(&FitData, SunPos)],
    x: &V5,
    sun: RelativeSun,
    model: ModelKind,
) -> SunSkyFit {
    let atmos = model.effective(AtmosParams {
        a: x[2],
        k1: x[3],
        k2: x[4],
    });
    let stats = frames
        .iter()
        .map(|(d, s)| {
            let ne = normal(d, &params(x, s, sun), model);
            AtmosFit {
                atmos,
                residual_rms_deg: if ne.n == 0 {
                    90.0
                } else {
                    (ne.cost / ne.n as f64).sqrt().min(1.0).asin().to_degrees()
                },
                similarity: if ne.n == 0 {
                    0.0
                } else {
                    ne.similar as f64 / ne.n as f64
                },
                n: ne.n,
            }
        })
        .collect();
    SunSkyFit {
        bearing_offset_deg: crate::geometry::angles::wrap_360(x[0].to_degrees()),
        elevation_deg: sun.fit_elevation.then(|| x[1].to_degrees()),
        elevation_offset_deg: if sun.fit_elevation {
            0.0
        } else {
            x[1].to_degrees()
        },
        atmos,
        frames: stats,
    }
}

/// The solver's parameters of one frame: χ turns against the bearing (χ = −π/2 − δ).
fn params(x: &V5, base: &SunPos, sun: RelativeSun) -> Params {
    // Without a fitted elevation x[1] is an offset to each frame's own (0 unless held so).
    let elevation = if sun.fit_elevation {
        x[1]
    } else {
        base.elevation + x[1]
    };
    Params::from_array([base.chi - x[0], elevation, x[2], x[3], x[4]])
}

fn normal(data: &FitData, p: &Params, model: ModelKind) -> crate::solver::residuals::Normal {
    match model.fit_kernel() {
        FitKernel::BerryFamily => normal_equations(data, p),
    }
}

/// Summed normal equations in x = [o, e, A, k1, k2].
struct Total {
    jtj: M5,
    jtr: V5,
    cost: f64,
}

fn total(
    frames: &[(&FitData, SunPos)],
    x: &V5,
    sun: RelativeSun,
    model: ModelKind,
    prior: f64,
) -> Total {
    // ∂χ/∂o = −1; ∂β/∂e = 1 when fitted.
    let t = [
        -1.0,
        if sun.fit_elevation { 1.0 } else { 0.0 },
        1.0,
        1.0,
        1.0,
    ];
    let mut out = Total {
        jtj: M5::zeros(),
        jtr: V5::zeros(),
        cost: 0.0,
    };
    let mut units = 0usize;
    for (d, s) in frames {
        let ne = normal(d, &params(x, s, sun), model);
        for r in 0..5 {
            for c in 0..5 {
                out.jtj[(r, c)] += t[r] * t[c] * ne.jtj[r][c];
            }
            out.jtr[r] += t[r] * ne.jtr[r];
        }
        out.cost += ne.cost;
        units += d.len();
    }
    let p = prior * units as f64;
    if p > 0.0 {
        for j in [3, 4] {
            out.jtj[(j, j)] += p;
            out.jtr[j] += p * (x[j] - 1.0);
            out.cost += p * (x[j] - 1.0).powi(2);
        }
    }
    out
}

struct Lm<'a> {
    sun: RelativeSun,
    model: ModelKind,
    bounds: &'a Bounds,
    prior: f64,
}

impl Lm<'_> {
    fn free(&self) -> [bool; 5] {
        let m = self.model;
        [
            true,
            self.sun.fit_elevation,
            m.fits(crate::sky::AtmosParam::A),
            m.fits(crate::sky::AtmosParam::K1),
            m.fits(crate::sky::AtmosParam::K2),
        ]
    }

    fn clamp(&self, mut x: V5) -> V5 {
        let b = self.bounds;
        if self.sun.fit_elevation {
            x[1] = x[1].clamp(b.beta.0.max(0.5f64.to_radians()), b.beta.1);
        }
        x[2] = x[2].clamp(b.a.0, b.a.1);
        x[3] = x[3].clamp(b.k1.0, b.k1.1);
        x[4] = x[4].clamp(b.k2.0, b.k2.1);
        x
    }

    /// Levenberg–Marquardt from `x` inside the bounds (projected steps).
    fn run(&self, frames: &[(&FitData, SunPos)], x: V5, iterations: usize) -> V5 {
        let free = self.free();
        let mut x = self.clamp(x);
        let mut cur = total(frames, &x, self.sun, self.model, self.prior);
        let mut mu = 1e-3;
        for _ in 0..iterations {
            let mut accepted = false;
            let mut done = false;
            while mu < 1e8 {
                let mut a = M5::identity();
                let mut b = V5::zeros();
                for r in 0..5 {
                    if !free[r] {
                        continue;
                    }
                    for c in 0..5 {
                        if free[c] {
                            a[(r, c)] = cur.jtj[(r, c)];
                        }
                    }
                    a[(r, r)] += mu * cur.jtj[(r, r)].max(1e-12) + 1e-15;
                    b[r] = -cur.jtr[r];
                }
                let Some(chol) = a.cholesky() else {
                    mu *= 10.0;
                    continue;
                };
                let step = chol.solve(&b);
                let trial = self.clamp(x + step);
                let moved = (trial - x).amax();
                let t = total(frames, &trial, self.sun, self.model, self.prior);
                if t.cost < cur.cost {
                    done = moved < 1e-9 || cur.cost - t.cost < 1e-12 * cur.cost;
                    x = trial;
                    cur = t;
                    mu = (mu * 0.3).max(1e-9);
                    accepted = true;
                    break;
                }
                if moved < 1e-12 {
                    break;
                }
                mu *= 10.0;
            }
            if !accepted || done {
                break;
            }
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::coordinates::{stereo, sun_direction, C64};
    use crate::sky::ModelField;

    /// Model AOP data of a level sky for the sun at bearing `bearing_deg`, elevation `el_deg`.
    fn frame(bearing_deg: f64, el_deg: f64, atmos: AtmosParams) -> FitData {
        let s = sun_direction(bearing_deg.to_radians(), el_deg.to_radians());
        let field = ModelField::from_direction(ModelKind::ImprovedBerry, &s, atmos);
        let mut d = FitData::default();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (-0.6 + 0.03 * f64::from(i), -0.6 + 0.03 * f64::from(j));
                let n = nalgebra::Vector3::new(x, y, 1.0).normalize();
                let Some(z) = stereo(&n) else { continue };
                let w: C64 = field.at(&n, z);
                if w.norm() < 0.05 {
                    continue;
                }
                let m = w / w.norm();
                d.push(z.re, z.im, m.re, m.im);
            }
        }
        d
    }

    #[test]
    fn the_sun_of_a_turned_sequence_comes_back_without_time() {
        let atmos = AtmosParams {
            a: 0.2,
            k1: 1.2,
            k2: 0.9,
        };
        // The sun at azimuth 135° (in the first frame's frame), elevation 35°; the camera
        // turned by 0°, 20°, … 140°: bearing δ = 135° − rotation.
        let rotations: Vec<f64> = (0..8).map(|k| 20.0 * f64::from(k)).collect();
        let datas: Vec<FitData> = rotations
            .iter()
            .map(|r| frame(135.0 - r, 35.0, atmos))
            .collect();
        // Base sun: azimuth 0 relative to each rotation, elevation unknown (any value).
        let frames: Vec<(&FitData, SunPos)> = datas
            .iter()
            .zip(&rotations)
            .map(|(d, r)| {
                let s = sun_direction((-r).to_radians(), 45f64.to_radians());
                (d, SunPos::from_direction(&s))
            })
            .collect();
        let fit = fit_sun_and_atmosphere(
            &frames,
            RelativeSun {
                fit_elevation: true,
            },
            ModelKind::ImprovedBerry,
            &Bounds::default(),
            AtmosParams {
                a: 0.1,
                k1: 1.0,
                k2: 1.0,
            },
            0.0,
        );
        assert!(
            (fit.bearing_offset_deg - 135.0).abs() < 1e-4,
            "{}",
            fit.bearing_offset_deg
        );
        let el = fit.elevation_deg.unwrap_or(f64::NAN);
        assert!((el - 35.0).abs() < 1e-3, "{el}");
        assert!((fit.atmos.k1 - 1.2).abs() < 1e-3, "{:?}", fit.atmos);
        assert!(fit.frames.iter().all(|f| f.residual_rms_deg < 1e-3));
    }
}
