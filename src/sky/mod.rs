//! Skylight polarization models (DESIGN.md §3): Rayleigh, Berry and the improved Berry model of
//! Li et al., behind one interface.
//!
//! Every model answers, for a view direction given by its stereographic coordinate ζ, the
//! E-vector angle ψ in the ζ-plane (from +x toward +y) and the degree of polarization. The
//! models are evaluated in the frame in which the sun is given (the levelled camera frame when
//! the heading is solved).

mod berry;
mod rayleigh;

pub use berry::{berry_field, neutral_points, BerryField, NeutralPoints};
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

/// One atmospheric parameter of the Berry family, in the order [A, k1, k2] in which the
/// solver and the calibration lay them out (after χ and β).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AtmosParam {
    /// Turbidity A = tan(a).
    A,
    /// Anti-sun scale k1.
    K1,
    /// Anti-sun scale k2.
    K2,
}

impl AtmosParam {
    /// Position in [A, k1, k2].
    pub fn index(self) -> usize {
        match self {
            AtmosParam::A => 0,
            AtmosParam::K1 => 1,
            AtmosParam::K2 => 2,
        }
    }

    /// This parameter's value in `p`.
    pub fn get(self, p: &AtmosParams) -> f64 {
        match self {
            AtmosParam::A => p.a,
            AtmosParam::K1 => p.k1,
            AtmosParam::K2 => p.k2,
        }
    }

    /// Sets this parameter of `p` to `v`.
    pub fn set(self, p: &mut AtmosParams, v: f64) {
        match self {
            AtmosParam::A => p.a = v,
            AtmosParam::K1 => p.k1 = v,
            AtmosParam::K2 => p.k2 = v,
        }
    }
}

/// Which sky model to use. Everything that depends on the model — its name, which parameters
/// it fits, its field, how it is fitted — is asked of this type; every `match` on it is
/// exhaustive, so that a new model is a compile error wherever it needs a decision.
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

/// How the solver and the calibration fit a model's AOP to a measured one.
///
/// Only the Berry family has a residual kernel with analytic derivatives
/// ([`crate::solver::residuals`]: the residual and its Jacobian in [χ, β, A, k1, k2] for
/// w = −e^{2iχ}·F₁F₂F₃F₄). All three models are fitted with it: Berry and the improved Berry
/// model are members, and Rayleigh's AOP is exactly the family's at A = 0, k1 = k2 = 1
/// (`berry_with_a_zero_is_rayleigh_everywhere`), so Rayleigh is fitted as that member with
/// A, k1, k2 held. There is no finite-difference fallback: a model outside the family needs a
/// kernel of its own, added here as a variant, and the solver and the calibration refuse to
/// compile until they handle it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitKernel {
    /// The Berry-family residual with analytic derivatives; the parameters a model does not
    /// fit are held at their [`AtmosParams::RAYLEIGH`] values.
    BerryFamily,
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

    /// The atmospheric parameters this model fits, in [A, k1, k2] order: none for Rayleigh,
    /// A for Berry, all three for the improved Berry model. The others are held at their
    /// [`AtmosParams::RAYLEIGH`] values (A = 0, k1 = k2 = 1). The sun's χ and β are always
    /// fitted.
    pub fn free_atmosphere(&self) -> &'static [AtmosParam] {
        match self {
            ModelKind::Rayleigh => &[],
            ModelKind::Berry => &[AtmosParam::A],
            ModelKind::ImprovedBerry => &[AtmosParam::A, AtmosParam::K1, AtmosParam::K2],
        }
    }

    /// Whether this model fits the parameter `p`.
    pub fn fits(&self, p: AtmosParam) -> bool {
        self.free_atmosphere().contains(&p)
    }

    /// Whether the model's neutral points stand apart from the sun and the anti-sun, so that
    /// a figure can mark them: exactly when it fits the turbidity A (Rayleigh's coincide with
    /// the sun and the anti-sun).
    pub fn has_neutral_points(&self) -> bool {
        self.fits(AtmosParam::A)
    }

    /// How the solver and the calibration fit this model (see [`FitKernel`]).
    pub fn fit_kernel(&self) -> FitKernel {
        match self {
            ModelKind::Rayleigh | ModelKind::Berry | ModelKind::ImprovedBerry => {
                FitKernel::BerryFamily
            }
        }
    }

    /// The parameters this model actually uses: those it fits from `p`, the others at their
    /// [`AtmosParams::RAYLEIGH`] values (Rayleigh ignores A, k1, k2; Berry ignores k1, k2).
    pub fn effective(&self, p: AtmosParams) -> AtmosParams {
        let mut out = AtmosParams::RAYLEIGH;
        for q in self.free_atmosphere() {
            q.set(&mut out, q.get(&p));
        }
        out
    }
}

impl std::str::FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = if s == "improved_berry" {
            "improved-berry"
        } else {
            s
        };
        ModelKind::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = ModelKind::ALL.iter().map(|m| m.name()).collect();
                let (last, rest) = names.split_last().unwrap_or((&"", &[]));
                format!(
                    "unknown sky model '{s}': expected {} or {last}",
                    rest.join(", ")
                )
            })
    }
}

/// A model's field for one sun and atmosphere, evaluated at many view directions: the one
/// place that dispatches on the model to its field function.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelField {
    model: ModelKind,
    sun_dir: Vector3<f64>,
    /// The Berry family's field, worked out once.
    berry: BerryField,
}

impl ModelField {
    /// The field of `model` for the sun at `sun` and the parameters `atmos` (of which the
    /// model uses what [`ModelKind::effective`] keeps).
    pub fn new(model: ModelKind, sun: SunPos, atmos: AtmosParams) -> Self {
        Self::with_direction(model, sun, sun.direction(), atmos)
    }

    /// The field of `model` for the sun in the unit direction `s`.
    pub fn from_direction(model: ModelKind, s: &Vector3<f64>, atmos: AtmosParams) -> Self {
        Self::with_direction(model, SunPos::from_direction(s), *s, atmos)
    }

    fn with_direction(
        model: ModelKind,
        sun: SunPos,
        sun_dir: Vector3<f64>,
        atmos: AtmosParams,
    ) -> Self {
        Self {
            model,
            sun_dir,
            berry: BerryField::new(&sun, &model.effective(atmos)),
        }
    }

    /// The complex field at the unit view direction `d`, whose stereographic coordinate is
    /// `zeta`: its argument is the doubled E-vector angle in the ζ-plane, its modulus the
    /// degree of polarization before scaling.
    #[inline]
    pub fn at(&self, d: &Vector3<f64>, zeta: C64) -> C64 {
        match self.model {
            ModelKind::Rayleigh => rayleigh_field(d, &self.sun_dir),
            ModelKind::Berry | ModelKind::ImprovedBerry => self.berry.at(zeta),
        }
    }

    /// The Berry family's field, worked out once: None for Rayleigh's.
    pub fn berry(&self) -> Option<&BerryField> {
        match self.model {
            ModelKind::Rayleigh => None,
            ModelKind::Berry | ModelKind::ImprovedBerry => Some(&self.berry),
        }
    }

    /// |w| at the stereographic coordinate `zeta`: the model's degree of polarization before
    /// scaling, as `self.at(d, zeta).norm()` (the Berry family's without forming w, and
    /// without the view direction, which only Rayleigh's field needs).
    #[inline]
    pub fn modulus(&self, zeta: C64) -> f64 {
        match self.model {
            ModelKind::Rayleigh => rayleigh_field(&inverse_stereo(zeta), &self.sun_dir).norm(),
            ModelKind::Berry | ModelKind::ImprovedBerry => self.berry.modulus(zeta),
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
    let w = ModelField::new(model, *sun, *p).at(&inverse_stereo(zeta), zeta);
    SkyPolarization {
        aop: crate::geometry::angles::wrap_axial(w.arg() * 0.5),
        dop: (w.norm() * dop_max).clamp(0.0, 1.0),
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
