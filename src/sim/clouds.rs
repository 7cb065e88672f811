//! Cloud fields: a layer of fractal value noise over the sky, deterministic from a seed, with a
//! cover fraction, a spatial scale and an optical thickness.
//!
//! The layer lies on a plane above the camera, so that clouds shrink toward the horizon as real
//! ones do. A sky point behind cloud sees the clear sky's light attenuated by the cloud's
//! transmittance t = exp(−τ), keeping its polarization, plus the cloud's own, nearly
//! unpolarized, scattered light, which is brighter than the clear sky next to it (and brightest
//! around the sun, where cloud droplets scatter forward). Thin cloud (small τ) lowers the DOP
//! and keeps the AOP; thick cloud leaves the cloud's own weak polarization, whose AOP has
//! nothing to do with the sky's.

use nalgebra::Vector3;

/// Zenith angle of the cone over which the cover fraction of clouds and the open fraction of
/// a canopy are measured: the sky the default 88° FOV sees, degrees.
pub const COVER_CONE_DEG: f64 = 45.0;

/// A cloud layer. Positions are taken in the world frame (east, north, up), so that clouds
/// stay put while the vehicle turns.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudField {
    /// Seed of the field.
    pub seed: u64,
    /// Share of the sky within [`COVER_CONE_DEG`] of the zenith covered by cloud, [0, 1].
    pub cover: f64,
    /// Size of a cloud as seen at the zenith, degrees (the noise's base wavelength).
    pub scale_deg: f64,
    /// Optical thickness τ in the clouds' cores: about 0.3 is thin (the sky shines through),
    /// 5 and more is thick.
    pub optical_depth: f64,
    /// Degree of polarization of the clouds' own scattered light.
    pub cloud_dop: f64,
    /// Where the camera stands under the layer, east and north, in units of the layer's
    /// height: a vehicle that drives moves it one way, a wind that carries the clouds the
    /// other (default: the origin).
    pub origin: [f64; 2],
    /// Offset of the noise's threshold that gives `cover`, found at construction.
    threshold: f64,
}

impl CloudField {
    /// A field with the given cover, scale (degrees) and optical thickness.
    pub fn new(seed: u64, cover: f64, scale_deg: f64, optical_depth: f64) -> Self {
        let mut f = Self {
            seed,
            cover: cover.clamp(0.0, 1.0),
            scale_deg: scale_deg.max(0.5),
            optical_depth: optical_depth.max(0.0),
            cloud_dop: 0.03,
            origin: [0.0; 2],
            threshold: 0.0,
        };
        f.threshold = quantile_over_cone(1.0 - f.cover, |d| f.noise(d));
        f
    }

    /// The same field seen from `origin` (east, north, in layer heights; see
    /// [`CloudField::origin`]).
    pub fn seen_from(mut self, origin: [f64; 2]) -> Self {
        self.origin = origin;
        self
    }

    /// Overcast: every point of the sky under thick cloud.
    pub fn overcast(seed: u64) -> Self {
        Self::new(seed, 1.0, 20.0, 8.0)
    }

    fn noise(&self, d: &Vector3<f64>) -> f64 {
        let (x, y) = layer_coordinates(d, self.scale_deg, self.origin);
        fbm(self.seed, x, y, 5)
    }

    /// The cloud's optical thickness along the world direction `d` (0: clear sky).
    pub fn optical_depth_at(&self, d: &Vector3<f64>) -> f64 {
        if self.cover <= 0.0 {
            return 0.0;
        }
        if self.cover >= 1.0 {
            return self.optical_depth;
        }
        // A soft edge: density rises from 0 at the threshold to 1 a little inside the cloud.
        let n = self.noise(d);
        let density = ((n - self.threshold) / 0.08).clamp(0.0, 1.0);
        self.optical_depth * density * density * (3.0 - 2.0 * density)
    }

    /// The E-vector angle of the clouds' own light at `d`, radians: a smooth field unrelated
    /// to the sky's pattern.
    pub fn own_angle(&self, d: &Vector3<f64>) -> f64 {
        let (x, y) = layer_coordinates(d, self.scale_deg * 0.5, self.origin);
        std::f64::consts::PI * 2.0 * fbm(self.seed ^ 0xC10D, x, y, 2)
    }
}

/// Radiance of a cloud relative to the clear zenith, at scattering angle `gamma` (radians)
/// from the sun: brighter than the clear sky next to it, brightest around the sun.
pub fn cloud_radiance(gamma: f64) -> f64 {
    1.8 + 6.0 * (-gamma / 20f64.to_radians()).exp()
}

/// Mixes the clear sky's light (intensity, DOP, angle) seen through a transmittance `t` with a
/// cloud's own light: the intensity, DOP and angle that reach the camera.
pub fn mix(sky: (f64, f64, f64), t: f64, cloud: (f64, f64, f64)) -> (f64, f64, f64) {
    let (i1, p1, a1) = sky;
    let (i2, p2, a2) = cloud;
    let i = t * i1 + (1.0 - t) * i2;
    let q = t * i1 * p1 * (2.0 * a1).cos() + (1.0 - t) * i2 * p2 * (2.0 * a2).cos();
    let u = t * i1 * p1 * (2.0 * a1).sin() + (1.0 - t) * i2 * p2 * (2.0 * a2).sin();
    if i <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    (i, (q.hypot(u) / i).clamp(0.0, 1.0), 0.5 * u.atan2(q))
}

/// Where the world direction `d` (up = z) meets a plane one unit above the camera, which
/// stands at `origin` (east, north, in units of the plane's height), in units of the feature
/// size `scale_deg` seen at the zenith. Directions at or below the horizon map far out (their
/// noise value does not matter: the lens or the horizon hides them).
pub(super) fn layer_coordinates(d: &Vector3<f64>, scale_deg: f64, origin: [f64; 2]) -> (f64, f64) {
    let (x, y) = layer_point(d, origin);
    let s = 1.0 / scale_deg.to_radians().tan();
    (x * s, y * s)
}

/// Where the world direction `d` meets a plane one unit above a camera standing at `origin`,
/// east and north in units of the plane's height.
pub(super) fn layer_point(d: &Vector3<f64>, origin: [f64; 2]) -> (f64, f64) {
    let up = d.z.max(0.05);
    (d.x / up + origin[0], d.y / up + origin[1])
}

/// The `q`-quantile of `f` over directions spread evenly in solid angle within
/// [`COVER_CONE_DEG`] of the zenith.
pub(super) fn quantile_over_cone(q: f64, f: impl Fn(&Vector3<f64>) -> f64) -> f64 {
    let n = 6000usize;
    let cmin = COVER_CONE_DEG.to_radians().cos();
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut v: Vec<f64> = (0..n)
        .map(|i| {
            // A Fibonacci spiral on the spherical cap: even in solid angle.
            let z = 1.0 - (1.0 - cmin) * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f64;
            f(&Vector3::new(r * phi.cos(), r * phi.sin(), z))
        })
        .collect();
    v.sort_by(f64::total_cmp);
    let k = ((q.clamp(0.0, 1.0) * n as f64) as usize).min(n - 1);
    if q <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if q >= 1.0 {
        return f64::INFINITY;
    }
    v[k]
}

/// Fractal value noise in [0, 1) at (x, y): `octaves` octaves of lattice noise, each at twice
/// the frequency and half the amplitude of the one before.
pub(super) fn fbm(seed: u64, x: f64, y: f64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(seed.wrapping_add(u64::from(o) * 0x51ED), x * f, y * f);
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

/// Lattice value noise in [0, 1), interpolated with a quintic fade.
fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let fade = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (ux, uy) = (fade(fx), fade(fy));
    let (ix, iy) = (x0 as i64, y0 as i64);
    let h = |dx: i64, dy: i64| lattice(seed, ix + dx, iy + dy);
    let a = h(0, 0) + ux * (h(1, 0) - h(0, 0));
    let b = h(0, 1) + ux * (h(1, 1) - h(0, 1));
    a + uy * (b - a)
}

/// A uniform value in [0, 1) for the lattice point (x, y) (SplitMix64).
fn lattice(seed: u64, x: i64, y: i64) -> f64 {
    let mut z = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cover_fraction_is_the_share_of_the_cone_under_cloud() {
        for cover in [0.25, 0.5, 0.75] {
            let f = CloudField::new(7, cover, 12.0, 4.0);
            let covered = quantile_check(&f);
            assert!((covered - cover).abs() < 0.02, "cover {cover}: {covered}");
        }
        assert_eq!(
            CloudField::new(1, 0.0, 10.0, 4.0).optical_depth_at(&Vector3::z()),
            0.0
        );
        assert_eq!(CloudField::overcast(1).optical_depth_at(&Vector3::z()), 8.0);
    }

    fn quantile_check(f: &CloudField) -> f64 {
        // The share of a different point set (a polar grid weighted by solid angle) inside cloud.
        let (mut inside, mut all) = (0.0, 0.0);
        for i in 0..200 {
            let theta = COVER_CONE_DEG.to_radians() * (f64::from(i) + 0.5) / 200.0;
            for j in 0..200 {
                let phi = std::f64::consts::TAU * f64::from(j) / 200.0;
                let d = Vector3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                );
                let w = theta.sin();
                all += w;
                if f.noise(&d) > f.threshold {
                    inside += w;
                }
            }
        }
        inside / all
    }

    #[test]
    fn thin_cloud_keeps_the_angle_and_thick_cloud_does_not() {
        let sky = (1.0, 0.6, 0.3);
        let cloud = (cloud_radiance(1.0), 0.03, 1.2);
        let thin = mix(sky, (-0.3f64).exp(), cloud);
        assert!(thin.1 < 0.6 && thin.1 > 0.2, "{thin:?}");
        assert!((thin.2 - 0.3).abs() < 0.02, "{thin:?}");
        assert!(thin.0 > 1.0);
        let thick = mix(sky, (-8f64).exp(), cloud);
        assert!(thick.1 < 0.04, "{thick:?}");
        assert!((thick.2 - 1.2).abs() < 0.05, "{thick:?}");
    }
}
