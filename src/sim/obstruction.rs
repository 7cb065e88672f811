//! Obstructions fixed in the world: a horizon profile (the skyline of an urban canyon or a tree
//! line: its elevation as a function of azimuth) and a leaf canopy with gaps over the zenith.
//! They are not black: a building or leaves seen against the sky reflect a little of its light,
//! weakly polarized, at a small fraction of the sky's radiance. The vehicle's own parts in view
//! (a roof bar, an antenna) turn with the camera: [`super::Occluder`].

use super::clouds::{fbm, layer_coordinates, layer_point, quantile_over_cone};
use nalgebra::Vector3;

/// What an obstruction looks like: radiance relative to the clear zenith, DOP and the seed of
/// its E-vector angle (a smooth field of its own).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// Radiance relative to the clear zenith.
    pub radiance: f64,
    /// Degree of polarization.
    pub dop: f64,
}

/// The skyline around the camera: the elevation of the top of whatever stands on the horizon,
/// sampled every degree of azimuth (clockwise from true north), linearly interpolated.
#[derive(Debug, Clone, PartialEq)]
pub struct HorizonProfile {
    /// Skyline elevation at azimuth 0°, 1°, … 359°, degrees.
    pub elevation_deg: Vec<f64>,
    /// What the obstruction looks like.
    pub surface: Surface,
}

impl HorizonProfile {
    /// A skyline from a function of azimuth (degrees → elevation degrees).
    pub fn from_fn(f: impl Fn(f64) -> f64, surface: Surface) -> Self {
        Self {
            elevation_deg: (0..360).map(|a| f(f64::from(a))).collect(),
            surface,
        }
    }

    /// A street between two rows of buildings along `street_azimuth_deg`, as deep as blocks
    /// `blocked_fraction` of the hemisphere's solid angle: the skyline stands at
    /// atan(k·|sin(φ − φ_street)|), k = height / half-width of the street.
    pub fn urban_canyon(street_azimuth_deg: f64, blocked_fraction: f64) -> Self {
        let blocked = |k: f64| {
            // Share of the hemisphere below the skyline: the mean over azimuth of sin(e).
            (0..3600)
                .map(|i| {
                    let s = (f64::from(i) / 10.0).to_radians().sin().abs();
                    (k * s).atan().sin()
                })
                .sum::<f64>()
                / 3600.0
        };
        let target = blocked_fraction.clamp(0.0, 0.95);
        let (mut lo, mut hi) = (0.0, 1e3);
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if blocked(mid) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let k = 0.5 * (lo + hi);
        Self::from_fn(
            |a| {
                (k * (a - street_azimuth_deg).to_radians().sin().abs())
                    .atan()
                    .to_degrees()
            },
            Surface {
                radiance: 0.1,
                dop: 0.05,
            },
        )
    }

    /// A tree line around the camera: skyline elevation `mean_deg` ± `spread_deg`, varying
    /// with azimuth as fractal noise of the seed.
    pub fn tree_line(seed: u64, mean_deg: f64, spread_deg: f64) -> Self {
        Self::from_fn(
            |a| {
                let t = a.to_radians();
                // On a circle, so that 0° and 360° meet.
                let n = fbm(seed, 3.0 * t.cos() + 10.0, 3.0 * t.sin() + 10.0, 4);
                (mean_deg + spread_deg * (2.0 * n - 1.0)).max(0.0)
            },
            Surface {
                radiance: 0.06,
                dop: 0.04,
            },
        )
    }

    /// The skyline's elevation at azimuth `az_deg`, degrees.
    pub fn elevation_at(&self, az_deg: f64) -> f64 {
        let n = self.elevation_deg.len();
        if n == 0 {
            return f64::NEG_INFINITY;
        }
        let a = az_deg.rem_euclid(360.0) * n as f64 / 360.0;
        let i = (a.floor() as usize).min(n - 1);
        let f = a - i as f64;
        self.elevation_deg[i] * (1.0 - f) + self.elevation_deg[(i + 1) % n] * f
    }

    /// Whether the world direction `d` (east, north, up) lies below the skyline.
    pub fn blocks(&self, d: &Vector3<f64>) -> bool {
        let az = d.x.atan2(d.y).to_degrees();
        let el = d.z.clamp(-1.0, 1.0).asin().to_degrees();
        el < self.elevation_at(az)
    }
}

/// Leaves overhead: a layer of fractal noise with gaps, `open_fraction` of the sky within
/// [`super::clouds::COVER_CONE_DEG`] of the zenith seen through them.
#[derive(Debug, Clone, PartialEq)]
pub struct Canopy {
    /// Seed of the leaf pattern.
    pub seed: u64,
    /// Share of the sky within 45° of the zenith seen through the gaps.
    pub open_fraction: f64,
    /// Size of a gap seen at the zenith, degrees.
    pub scale_deg: f64,
    /// What the leaves look like.
    pub surface: Surface,
    /// Where the camera stands under the leaves, east and north, in units of their height
    /// above it (default: the origin).
    pub origin: [f64; 2],
    /// The wood's extent on the leaves' layer, `[east_min, east_max, north_min, north_max]`
    /// in units of its height: open sky outside it (None: leaves everywhere).
    pub extent: Option<[f64; 4]>,
    threshold: f64,
}

impl Canopy {
    /// A canopy with `open_fraction` of the sky open, gaps of about `scale_deg`.
    pub fn new(seed: u64, open_fraction: f64, scale_deg: f64) -> Self {
        let mut c = Self {
            seed,
            open_fraction: open_fraction.clamp(0.0, 1.0),
            scale_deg: scale_deg.max(0.5),
            surface: Surface {
                radiance: 0.05,
                dop: 0.04,
            },
            origin: [0.0; 2],
            extent: None,
            threshold: 0.0,
        };
        // Open where the noise is below the threshold.
        c.threshold = quantile_over_cone(c.open_fraction, |d| c.noise(d));
        c
    }

    /// The same leaves only within `extent` (see [`Canopy::extent`]).
    pub fn within(mut self, extent: [f64; 4]) -> Self {
        self.extent = Some(extent);
        self
    }

    /// The same leaves seen from `origin` (see [`Canopy::origin`]).
    pub fn seen_from(mut self, origin: [f64; 2]) -> Self {
        self.origin = origin;
        self
    }

    fn noise(&self, d: &Vector3<f64>) -> f64 {
        let (x, y) = layer_coordinates(d, self.scale_deg, self.origin);
        fbm(self.seed, x, y, 4)
    }

    /// Whether leaves block the world direction `d`.
    pub fn blocks(&self, d: &Vector3<f64>) -> bool {
        if let Some([e0, e1, n0, n1]) = self.extent {
            let (e, n) = layer_point(d, self.origin);
            if d.z <= 0.0 || !(e0..=e1).contains(&e) || !(n0..=n1).contains(&n) {
                return false;
            }
        }
        self.open_fraction < 1.0 && (self.open_fraction <= 0.0 || self.noise(d) >= self.threshold)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_canyon_blocks_the_share_of_the_hemisphere_it_is_built_for() {
        let c = HorizonProfile::urban_canyon(30.0, 0.4);
        // Along the street the sky is open to the horizon; across it the walls stand highest.
        assert!(c.elevation_at(30.0).abs() < 1e-9);
        assert!(c.elevation_at(120.0) > 30.0);
        // The share of a solid-angle-uniform sample of the hemisphere below the skyline.
        let (mut below, n) = (0usize, 100_000usize);
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for i in 0..n {
            let z = 1.0 - (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            if c.blocks(&Vector3::new(r * phi.cos(), r * phi.sin(), z)) {
                below += 1;
            }
        }
        let share = below as f64 / n as f64;
        assert!((share - 0.4).abs() < 0.01, "{share}");
    }

    #[test]
    fn a_canopy_leaves_its_open_fraction_of_the_cone() {
        let c = Canopy::new(3, 0.2, 8.0);
        let (mut open, mut all) = (0.0, 0.0);
        for i in 0..150 {
            let theta = 45f64.to_radians() * (f64::from(i) + 0.5) / 150.0;
            for j in 0..300 {
                let phi = std::f64::consts::TAU * f64::from(j) / 300.0;
                let d = Vector3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                );
                all += theta.sin();
                if !c.blocks(&d) {
                    open += theta.sin();
                }
            }
        }
        assert!((open / all - 0.2).abs() < 0.02, "{}", open / all);
    }
}
