//! The sun disc as a real lens shows it: the 0.53° disc, far brighter than the sky, saturated;
//! a glare halo around it that falls off with the angle from the sun; blooming, the charge that
//! overflows saturated pixels along the sensor's columns into saturated streaks; and optionally
//! a lens-flare ghost, a uniform blob mirrored through the image centre.
//!
//! [`super::Camera::sun_disc`] None keeps the simulator's older sun: every direction within
//! [`super::SUN_GLARE_RADIUS_DEG`] of the sun saturates, with the whole circumsolar sky of the
//! CIE clear-sky radiance, which at a sky exposure saturates tens of degrees around the sun.
//! That region is too large to be a disc, so the engine reports the disc as rejected on such
//! frames and every test written before the disc existed keeps its meaning. Some(SunDisc)
//! caps the circumsolar sky at [`SunDisc::aureole_cap`] (an exposure that keeps the aureole
//! just below saturation) and adds the disc, its glare, its blooming and the ghost.

use serde::{Deserialize, Serialize};

/// Angular radius of the sun's disc, degrees.
pub const SUN_DISC_RADIUS_DEG: f64 = 0.2665;

/// How the simulated lens and sensor show the sun.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SunDisc {
    /// Intensity of the disc, full scale, unpolarized.
    pub disc_intensity: f64,
    /// Glare at the disc's edge, full scale, unpolarized; it falls off as
    /// (ρ☉/γ)^`glare_exponent` with γ the angle from the sun's centre and ρ☉ the disc's radius.
    pub glare_peak: f64,
    /// Exponent of the glare's fall-off.
    pub glare_exponent: f64,
    /// Largest intensity of the sky itself around the sun, full scale.
    pub aureole_cap: f64,
    /// Saturated pixels a column's overflow fills per full well of excess charge (blooming).
    pub bloom_fraction: f64,
    /// Share of the overflow that goes toward row 0 (the rest goes the other way).
    pub bloom_up: f64,
    /// A lens-flare ghost mirrored through the principal point.
    pub ghost: Option<FlareGhost>,
}

impl Default for SunDisc {
    /// A saturated core about 2.6° wide (the disc and the inner glare), streaks of a few tens
    /// of pixels at full resolution, twice as long upward, and no ghost.
    fn default() -> Self {
        Self {
            disc_intensity: 1.0e3,
            glare_peak: 20.0,
            glare_exponent: 2.0,
            aureole_cap: 1.0,
            bloom_fraction: 0.01,
            bloom_up: 0.67,
            ghost: None,
        }
    }
}

/// A lens-flare ghost: a uniform, unpolarized disc of light mirrored through the principal
/// point from the sun.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlareGhost {
    /// Angular radius (converted with the lens's scale at its centre), degrees.
    pub radius_deg: f64,
    /// Intensity, full scale (above 2 it saturates every channel).
    pub intensity: f64,
}

impl SunDisc {
    /// The light of direction at scattering-angle cosine `cos_gamma` from the sun whose sky
    /// intensity is `sky` and degree of polarization `dop`: (intensity, degree of polarization)
    /// with the disc and glare added unpolarized, scaled by `transmittance`, the share of the
    /// sun's light that reaches the lens (1 in a clear sky, e^−τ behind cloud).
    pub fn light(&self, sky: f64, dop: f64, cos_gamma: f64, transmittance: f64) -> (f64, f64) {
        let rho = SUN_DISC_RADIUS_DEG.to_radians();
        let gamma = cos_gamma.clamp(-1.0, 1.0).acos();
        let sky = sky.min(self.aureole_cap);
        let mut extra = self.glare_peak * (rho / gamma.max(rho)).powf(self.glare_exponent);
        if gamma <= rho {
            extra += self.disc_intensity;
        }
        extra *= transmittance;
        let total = sky + extra;
        let dop = if total > 0.0 { dop * sky / total } else { 0.0 };
        (total, dop)
    }

    /// Blooming: in every column within `reach` pixels of the sun's image (`su`, `sv`), the
    /// charge above full scale (1.0) of the pixels within `reach` rows of it overflows past the
    /// column's saturated run, filling `bloom_fraction` pixels per full well of excess,
    /// `bloom_up` of them toward row 0. `lin` holds the `w`×`h` pixels' linear values (NaN:
    /// not imaged).
    pub fn bloom(&self, lin: &mut [f64], w: usize, h: usize, (su, sv): (f64, f64), reach: f64) {
        if !(su.is_finite() && sv.is_finite()) || self.bloom_fraction <= 0.0 {
            return;
        }
        let x0 = (su - reach).floor().max(0.0) as usize;
        let x1 = ((su + reach).ceil().max(0.0) as usize).min(w.saturating_sub(1));
        let y0 = (sv - reach).floor().max(0.0) as usize;
        let y1 = ((sv + reach).ceil().max(0.0) as usize).min(h.saturating_sub(1));
        for x in x0..=x1 {
            let (mut excess, mut top, mut bottom) = (0.0, usize::MAX, 0usize);
            for y in y0..=y1 {
                let v = lin[y * w + x];
                if v > 1.0 {
                    excess += v - 1.0;
                    top = top.min(y);
                    bottom = bottom.max(y);
                }
            }
            if top == usize::MAX {
                continue;
            }
            let spill = self.bloom_fraction * excess;
            let up = spill * self.bloom_up.clamp(0.0, 1.0);
            let down = spill - up;
            // Each full pixel's worth of overflow saturates the next pixel along the column;
            // the remainder adds its charge to the one after.
            let mut fill = |mut amount: f64, mut y: isize, step: isize| {
                while amount > 0.0 && y >= 0 && (y as usize) < h {
                    let i = y as usize * w + x;
                    if lin[i].is_nan() {
                        break;
                    }
                    if amount >= 1.0 {
                        lin[i] = lin[i].max(1.01);
                        amount -= 1.0;
                    } else {
                        lin[i] += amount;
                        amount = 0.0;
                    }
                    y += step;
                }
            };
            fill(up, top as isize - 1, -1);
            fill(down, bottom as isize + 1, 1);
        }
    }
}
