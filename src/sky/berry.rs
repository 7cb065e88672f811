//! Berry's four-singularity sky model and the improved Berry model (free anti-sun scales).
//!
//! With the sun at ζ☉ = ρ·e^{iχ} and A = tan(a), the neutral points lie on the solar meridian at
//! m₁ = (ρ + A)/(1 − Aρ) and m₂ = (ρ − A)/(1 + Aρ) (times e^{iχ}), the anti-sun points at
//! m₃ = −k₁/m₁ and m₄ = −k₂/m₂. DESIGN.md §3 gives the field as
//!
//! ```text
//! w(ζ) = −4·e^{−2iχ}·Π(ζ − ζⱼ) / ((1 + |ζ|²)²·|ζ₁ − ζ₃|·|ζ₂ − ζ₄|)
//! ```
//!
//! Here each pair (ζ − ζ₁)(ζ − ζ₃)/|ζ₁ − ζ₃| is written with m₁ = n₁/e₁ as
//! (e₁z − n₁)(n₁z + k₁e₁)/(n₁² + k₁e₁²), z = ζ·e^{−iχ}, which is the same number when m₁ > 0 and
//! stays continuous when a neutral point passes through the zenith (ρ = A, a high sun in a turbid
//! sky). The literal modulus form flips every E-vector in the sky by 90° at that instant; the
//! test `field_is_continuous_when_a_neutral_point_crosses_the_zenith` shows it.

use super::{AtmosParams, SunPos};
use crate::geometry::coordinates::C64;

/// Positions of the four singular points along the solar meridian, as numerators and
/// denominators so that points at infinity stay representable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeutralPoints {
    /// n₁ = ρ + A.
    pub n1: f64,
    /// e₁ = 1 − Aρ.
    pub e1: f64,
    /// n₂ = ρ − A.
    pub n2: f64,
    /// e₂ = 1 + Aρ.
    pub e2: f64,
    /// Anti-sun scale k₁.
    pub k1: f64,
    /// Anti-sun scale k₂.
    pub k2: f64,
}

impl NeutralPoints {
    /// ζ-plane coordinates [ζ₁, ζ₂, ζ₃, ζ₄] for a sun at angle χ (infinite where a point is at
    /// the nadir).
    pub fn zetas(&self, chi: f64) -> [C64; 4] {
        let r = C64::from_polar(1.0, chi);
        let m1 = self.n1 / self.e1;
        let m2 = self.n2 / self.e2;
        [r * m1, r * m2, r * (-self.k1 / m1), r * (-self.k2 / m2)]
    }
}

/// The singular points for the sun `sun` and parameters `p`.
#[inline]
pub fn neutral_points(sun: &SunPos, p: &AtmosParams) -> NeutralPoints {
    let rho = sun.rho();
    NeutralPoints {
        n1: rho + p.a,
        e1: 1.0 - p.a * rho,
        n2: rho - p.a,
        e2: 1.0 + p.a * rho,
        k1: p.k1,
        k2: p.k2,
    }
}

/// The complex field w(ζ) of the (improved) Berry model: arg(w)/2 is the E-vector angle in the
/// ζ-plane, |w| the degree of polarization before scaling.
pub fn berry_field(sun: &SunPos, p: &AtmosParams, zeta: C64) -> C64 {
    BerryField::new(sun, p).at(zeta)
}

/// The (improved) Berry field for one sun and atmosphere, with everything that does not depend
/// on the view direction worked out once: for evaluating it at many units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BerryField {
    np: NeutralPoints,
    /// e^{iχ}.
    rot: C64,
    /// −4·e^{2iχ} over the two pairs' normalisers.
    scale: C64,
    /// |scale|.
    scale_abs: f64,
}

impl BerryField {
    /// The field for the sun `sun` and parameters `p`.
    pub fn new(sun: &SunPos, p: &AtmosParams) -> Self {
        let np = neutral_points(sun, p);
        let rot = C64::from_polar(1.0, sun.chi);
        let den = (np.n1 * np.n1 + np.k1 * np.e1 * np.e1) * (np.n2 * np.n2 + np.k2 * np.e2 * np.e2);
        Self {
            np,
            rot,
            scale: -4.0 * rot * rot / den,
            scale_abs: 4.0 / den.abs(),
        }
    }

    /// The four factors (e₁z − n₁), (e₂z − n₂), (n₁z + k₁e₁), (n₂z + k₂e₂) at ζ.
    #[inline(always)]
    fn factors(&self, zeta: C64) -> [C64; 4] {
        let np = &self.np;
        let z = zeta * self.rot.conj();
        [
            z * np.e1 - np.n1,
            z * np.e2 - np.n2,
            z * np.n1 + np.k1 * np.e1,
            z * np.n2 + np.k2 * np.e2,
        ]
    }

    /// w(ζ).
    #[inline]
    pub fn at(&self, zeta: C64) -> C64 {
        let [f1, f2, f3, f4] = self.factors(zeta);
        self.scale * f1 * f2 * f3 * f4 / (1.0 + zeta.norm_sqr()).powi(2)
    }

    /// |w(ζ)|, the model's degree of polarization before scaling, without forming w: the
    /// product of the factors' squared moduli and one square root.
    #[inline(always)]
    pub fn modulus(&self, zeta: C64) -> f64 {
        let [f1, f2, f3, f4] = self.factors(zeta);
        let m2 = f1.norm_sqr() * f2.norm_sqr() * f3.norm_sqr() * f4.norm_sqr();
        self.scale_abs * m2.sqrt() / (1.0 + zeta.norm_sqr()).powi(2)
    }
}

/// The DOP test's shape: |w| at the fit coordinate (x, y), inlined into its vectorized loop.
impl crate::measure::ModelShape for BerryField {
    #[inline(always)]
    fn shape(&self, x: f64, y: f64) -> f64 {
        self.modulus(C64::new(x, y))
    }
}
