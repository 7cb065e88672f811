//! Skylight polarization models (DESIGN.md §3): Rayleigh, Berry and the improved Berry model of
//! Li et al., behind one interface.
//!
//! Every model answers, for a view direction given by its stereographic coordinate ζ, the
//! E-vector angle ψ in the ζ-plane (from +x toward +y) and the degree of polarization. The
//! models are evaluated in the frame in which the sun is given (the levelled camera frame when
//! the heading is solved).

mod berry;
mod rayleigh;

pub use berry::{berry_field, neutral_points, NeutralPoints};
pub use rayleigh::{rayleigh_aop_dop, rayleigh_field};

use crate::geometry::coordinates::{inverse_stereo, stereo, C64};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// Sun position in the ζ-plane: ζ☉ = ρ·e^{iχ} with ρ = tan(θ☉/2), θ☉ the sun's zenith angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SunPos {
    /// Angle χ of the sun's coordinate in the ζ-plane, radians.
    pub chi: f64,
    /// Sun elevation β above the horizon of the frame, radians.
    pub elevation: f64,
}

impl SunPos {
    /// The sun at ζ-plane angle `chi` and elevation `elevation` (radians).
    pub fn new(chi: f64, elevation: f64) -> Self {
        Self { chi, elevation }
    }

    /// The sun position of a unit direction vector.
    pub fn from_direction(s: &Vector3<f64>) -> Self {
        let s = s.normalize();
        Self {
            chi: s.y.atan2(s.x),
            elevation: s.z.clamp(-1.0, 1.0).asin(),
        }
    }

    /// ρ = tan(θ☉/2), θ☉ = 90° − β.
    #[inline]
    pub fn rho(&self) -> f64 {
        ((FRAC_PI_2 - self.elevation) * 0.5).tan()
    }

    /// The sun's stereographic coordinate.
    pub fn zeta(&self) -> C64 {
        C64::from_polar(self.rho(), self.chi)
    }

    /// The sun's unit direction vector.
    pub fn direction(&self) -> Vector3<f64> {
        inverse_stereo(self.zeta())
    }
}

/// Atmospheric parameters of the Berry family: A = tan(a) ≥ 0 sets the angular distance
/// 2·arctan(A) of the neutral points from the sun; k1, k2 scale the anti-sun points (k1 = k2 = 1
/// is Berry's model).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AtmosParams {
    /// Turbidity parameter A = tan(a).
    pub a: f64,
    /// Scale of the anti-sun point opposite the neutral point below the sun.
    pub k1: f64,
    /// Scale of the anti-sun point opposite the neutral point above the sun.
    pub k2: f64,
}

impl AtmosParams {
    /// Parameters that reduce every Berry-family model to Rayleigh's AOP.
    pub const RAYLEIGH: AtmosParams = AtmosParams {
        a: 0.0,
        k1: 1.0,
        k2: 1.0,
    };
}

impl Default for AtmosParams {
    fn default() -> Self {
        Self {
            a: 0.2,
            k1: 1.0,
            k2: 1.0,
        }
    }
}

/// Which sky model to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// Single-scattering Rayleigh sky: AOP perpendicular to the scattering plane.
    Rayleigh,
    /// Berry et al.'s singularity model: four neutral points, k1 = k2 = 1.
    Berry,
    /// The improved Berry model: free anti-sun scales k1, k2.
    ImprovedBerry,
}

impl ModelKind {
    /// The name used in configuration files and on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            ModelKind::Rayleigh => "rayleigh",
            ModelKind::Berry => "berry",
            ModelKind::ImprovedBerry => "improved-berry",
        }
    }

    /// All models, in the paper's order.
    pub const ALL: [ModelKind; 3] = [
        ModelKind::Rayleigh,
        ModelKind::Berry,
        ModelKind::ImprovedBerry,
    ];

    /// The parameters this model actually uses: Rayleigh ignores A, k1, k2; Berry ignores k1, k2.
    pub fn effective(&self, p: AtmosParams) -> AtmosParams {
        match self {
            ModelKind::Rayleigh => AtmosParams::RAYLEIGH,
            ModelKind::Berry => AtmosParams {
                a: p.a,
                k1: 1.0,
                k2: 1.0,
            },
            ModelKind::ImprovedBerry => p,
        }
    }
}

impl std::str::FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "rayleigh" => Ok(ModelKind::Rayleigh),
            "berry" => Ok(ModelKind::Berry),
            "improved-berry" | "improved_berry" => Ok(ModelKind::ImprovedBerry),
            other => Err(format!(
                "unknown sky model '{other}': expected rayleigh, berry or improved-berry"
            )),
        }
    }
}

/// Polarization of one sky point: E-vector angle in the ζ-plane and degree of polarization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkyPolarization {
    /// E-vector angle ψ in the ζ-plane from +x toward +y, radians, in (−π/2, π/2].
    pub aop: f64,
    /// Degree of linear polarization in [0, 1].
    pub dop: f64,
}

/// Evaluates `model` at ζ for the sun `sun` and parameters `p`. `dop_max` scales the degree of
/// polarization (Rayleigh's maximum, and the Berry models' |w|).
pub fn evaluate(
    model: ModelKind,
    sun: &SunPos,
    p: &AtmosParams,
    zeta: C64,
    dop_max: f64,
) -> SkyPolarization {
    match model {
        ModelKind::Rayleigh => {
            let d = inverse_stereo(zeta);
            let (aop, dop) = rayleigh_aop_dop(&d, &sun.direction());
            SkyPolarization {
                aop,
                dop: (dop * dop_max).clamp(0.0, 1.0),
            }
        }
        ModelKind::Berry | ModelKind::ImprovedBerry => {
            let w = berry_field(sun, &model.effective(*p), zeta);
            SkyPolarization {
                aop: crate::geometry::angles::wrap_axial(w.arg() * 0.5),
                dop: (w.norm() * dop_max).clamp(0.0, 1.0),
            }
        }
    }
}

/// Evaluates `model` for a unit view direction `d`; `None` at the nadir.
pub fn evaluate_direction(
    model: ModelKind,
    sun: &SunPos,
    p: &AtmosParams,
    d: &Vector3<f64>,
    dop_max: f64,
) -> Option<SkyPolarization> {
    stereo(d).map(|z| evaluate(model, sun, p, z, dop_max))
}

#[cfg(test)]
mod tests;
