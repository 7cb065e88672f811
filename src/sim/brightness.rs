//! Sky radiance: the CIE standard clear sky (ISO 15469 type 12), relative to the zenith, so
//! that the sun's half of the sky is brighter and the circumsolar region saturates at a sky
//! exposure.

/// Angular radius around the sun that renders saturated at a sky exposure: the 0.27° disc
/// together with its glare and blooming on the sensor, degrees.
pub const SUN_GLARE_RADIUS_DEG: f64 = 3.0;

// CIE type 12 (clear sky, low turbidity): gradation a, b; indicatrix c, d, e.
const A: f64 = -1.0;
const B: f64 = -0.32;
const C: f64 = 10.0;
const D: f64 = -3.0;
const E: f64 = 0.45;

fn gradation(cos_zenith: f64) -> f64 {
    if cos_zenith <= 1e-3 {
        1.0
    } else {
        1.0 + A * (B / cos_zenith).exp()
    }
}

fn indicatrix(gamma: f64) -> f64 {
    1.0 + C * ((D * gamma).exp() - (D * std::f64::consts::FRAC_PI_2).exp())
        + E * gamma.cos().powi(2)
}

/// Radiance of the sky point at zenith-angle cosine `cos_zenith` and scattering-angle cosine
/// `cos_gamma`, relative to the zenith's, for a sun whose zenith-angle cosine is `cos_sun`.
pub fn cie_clear_sky(cos_zenith: f64, cos_gamma: f64, cos_sun: f64) -> f64 {
    let gamma = cos_gamma.clamp(-1.0, 1.0).acos();
    let sun_zenith = cos_sun.clamp(-1.0, 1.0).acos();
    let zen = indicatrix(sun_zenith) * gradation(1.0);
    indicatrix(gamma) * gradation(cos_zenith.max(0.0)) / zen
}

/// Radiance of the twilight sky (the sun at `sun_elevation_rad` < 0) at zenith-angle cosine
/// `cos_zenith` and scattering-angle cosine `cos_gamma`, relative to the zenith's.
///
/// With the sun below the horizon no direct light reaches the air the camera sees; what lights
/// it is sunlight scattered once high up, where the sun still shines, so the sky is brightest
/// toward the sun's horizon (the twilight glow), darkest opposite it (the Earth's shadow), and
/// a little brighter toward every horizon than at the zenith. The shape here is that of an
/// exponential in the cosine of the scattering angle with a mild horizon brightening; its
/// absolute fall (about a decade of zenith radiance for every 2.5° the sun sinks between 0° and
/// −6°) is the camera's exposure's business: [`super::Camera::exposure`] is the zenith's level.
pub fn twilight_sky(cos_zenith: f64, cos_gamma: f64, sun_elevation_rad: f64) -> f64 {
    // Steeper as the sun sinks: the glow draws toward the solar horizon.
    let depression_deg = (-sun_elevation_rad.to_degrees()).clamp(0.0, 18.0);
    let k = 1.0 + 0.1 * depression_deg;
    let cos_gamma_zenith = sun_elevation_rad.sin();
    let horizon = 1.0 + 0.5 * (1.0 - cos_zenith.clamp(0.0, 1.0));
    (k * (cos_gamma - cos_gamma_zenith)).exp() * horizon
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_twilight_sky_is_brightest_toward_the_sun_horizon() {
        let el = (-4f64).to_radians();
        assert!((twilight_sky(1.0, el.sin(), el) - 1.0).abs() < 1e-12);
        // 40° from the zenith toward the sun's azimuth and away from it.
        let z = 40f64.to_radians();
        let toward = (z.sin() * el.cos() + z.cos() * el.sin()).clamp(-1.0, 1.0);
        let away = (-z.sin() * el.cos() + z.cos() * el.sin()).clamp(-1.0, 1.0);
        let (t, a) = (
            twilight_sky(z.cos(), toward, el),
            twilight_sky(z.cos(), away, el),
        );
        assert!(t > 2.0 && a < 0.7, "toward {t}, away {a}");
    }

    #[test]
    fn zenith_is_one_and_the_sun_side_is_brighter() {
        let cs = 30f64.to_radians().sin();
        assert!((cie_clear_sky(1.0, cs, cs) - 1.0).abs() < 1e-12);
        // 30° from the zenith toward the sun vs away from it (sun at elevation 30°).
        let toward = cie_clear_sky(30f64.to_radians().cos(), 30f64.to_radians().cos(), cs);
        let away = cie_clear_sky(30f64.to_radians().cos(), 90f64.to_radians().cos(), cs);
        assert!(toward > 1.5 * away, "{toward} vs {away}");
    }
}
