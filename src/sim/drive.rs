//! A vehicle's drive under a real sky: two minutes on a road that turns, under broken cloud
//! that the wind carries, through a wood whose leaves close over the road and past a stretch
//! of roadside trees. Every frame's scene (heading, clouds and leaves as the moving camera
//! sees them) is a function of its time alone, so that a test at reduced size and a benchmark
//! at full resolution drive the same road.

use super::{Canopy, CloudField, Scene, SkyConditions};
use crate::geometry::sun::SunAngles;

/// Where the drive is along the road.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stretch {
    /// Open road under the sky (and its clouds).
    Open,
    /// Through the wood: leaves close over the road, a little sky through their gaps.
    Wood,
    /// Past roadside trees: branches over half the sky.
    Trees,
}

impl Stretch {
    /// Its name in a report.
    pub fn name(self) -> &'static str {
        match self {
            Stretch::Open => "open road",
            Stretch::Wood => "wood",
            Stretch::Trees => "roadside trees",
        }
    }
}

/// One frame of the drive.
#[derive(Debug, Clone)]
pub struct DriveFrame {
    /// Seconds since the start.
    pub t_s: f64,
    /// The scene the camera sees.
    pub scene: Scene,
    /// Where along the road it is.
    pub stretch: Stretch,
}

/// A stretch of leaves over the road: from `from_s` to `to_s` seconds into the drive.
#[derive(Debug, Clone)]
struct Wood {
    from_s: f64,
    to_s: f64,
    canopy: Canopy,
    stretch: Stretch,
}

/// The drive: a fixed road, sky and weather; see the module's documentation.
#[derive(Debug, Clone)]
pub struct Drive {
    /// Frames per second.
    pub fps: f64,
    /// Length, seconds.
    pub duration_s: f64,
    /// The sun (fixed over the two minutes).
    pub sun: SunAngles,
    /// Height of the cloud layer, metres.
    pub cloud_height_m: f64,
    /// Height of the leaves above the camera, metres.
    pub leaf_height_m: f64,
    /// The wind that carries the clouds, east and north, m/s.
    pub wind_mps: [f64; 2],
    clouds: CloudField,
    woods: Vec<Wood>,
    /// (east, north) metres at every frame.
    positions: Vec<[f64; 2]>,
}

/// Speed on the road, m/s (about 43 km/h).
const SPEED_MPS: f64 = 12.0;

/// The road's heading at `t` seconds, degrees: straight stretches joined by turns, with the
/// slow weave of a driver keeping to the lane.
pub fn road_heading_deg(t: f64) -> f64 {
    // (start of the turn, its length, the heading after it)
    const LEGS: [(f64, f64, f64); 5] = [
        (15.0, 6.0, 110.0),
        (40.0, 4.0, 90.0),
        (80.0, 8.0, 180.0),
        (100.0, 6.0, 120.0),
        (112.0, 3.0, 150.0),
    ];
    let mut h = 20.0;
    for (start, len, to) in LEGS {
        if t >= start + len {
            h = to;
        } else if t > start {
            // A smooth turn: the heading eases in and out.
            let u = (t - start) / len;
            let s = u * u * (3.0 - 2.0 * u);
            h += (to - h) * s;
            break;
        } else {
            break;
        }
    }
    h + 1.5 * (std::f64::consts::TAU * t / 7.0).sin()
}

impl Drive {
    /// The two-minute drive at `fps` frames per second, the sun at 35° in the south-east.
    pub fn two_minutes(fps: f64) -> Self {
        let fps = fps.max(1.0);
        let duration_s = 120.0;
        let n = (duration_s * fps).round() as usize;
        // The road, integrated in small steps.
        let mut positions = Vec::with_capacity(n);
        let (mut e, mut north, mut t) = (0.0, 0.0, 0.0);
        let dt = 0.005;
        for i in 0..n {
            let ti = i as f64 / fps;
            while t + dt <= ti {
                let h = road_heading_deg(t + 0.5 * dt).to_radians();
                e += SPEED_MPS * h.sin() * dt;
                north += SPEED_MPS * h.cos() * dt;
                t += dt;
            }
            positions.push([e, north]);
        }
        let leaf_height_m = 12.0;
        // A wood that the road crosses on its eastward leg (50–60 s) and roadside trees after
        // it (64–74 s): bands across the road, in units of the leaves' height.
        let pos_at = |s: f64| positions[((s * fps) as usize).min(n - 1)];
        let band = |from_s: f64, to_s: f64| {
            let (a, b) = (pos_at(from_s), pos_at(to_s));
            let h = leaf_height_m;
            [a[0] / h, b[0] / h, (a[1] - 200.0) / h, (a[1] + 200.0) / h]
        };
        let woods = vec![
            Wood {
                from_s: 50.0,
                to_s: 60.0,
                canopy: Canopy::new(31, 0.15, 10.0).within(band(50.0, 60.0)),
                stretch: Stretch::Wood,
            },
            Wood {
                from_s: 64.0,
                to_s: 74.0,
                canopy: Canopy::new(47, 0.55, 14.0).within(band(64.0, 74.0)),
                stretch: Stretch::Trees,
            },
        ];
        Self {
            fps,
            duration_s,
            sun: SunAngles {
                azimuth_deg: 135.0,
                elevation_deg: 35.0,
            },
            cloud_height_m: 1500.0,
            leaf_height_m,
            wind_mps: [6.0, 3.0],
            clouds: CloudField::new(21, 0.35, 12.0, 6.0),
            woods,
            positions,
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the drive has no frames.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Frame `i` (None past the end).
    pub fn frame(&self, i: usize) -> Option<DriveFrame> {
        let p = *self.positions.get(i)?;
        let t_s = i as f64 / self.fps;
        let hc = self.cloud_height_m;
        // The clouds move with the wind: the camera stands at its position less the wind's
        // travel, relative to the layer.
        let cloud_origin = [
            (p[0] - self.wind_mps[0] * t_s) / hc,
            (p[1] - self.wind_mps[1] * t_s) / hc,
        ];
        let leaves = [p[0] / self.leaf_height_m, p[1] / self.leaf_height_m];
        // The leaves of the nearest wood within four leaf heights of the road (further off, the
        // wood is more than 76° from the zenith, far outside the 88° FOV).
        let reach = self.leaf_height_m / SPEED_MPS;
        let apart = |w: &&Wood| (w.from_s - t_s).max(t_s - w.to_s).max(0.0);
        let near = self
            .woods
            .iter()
            .filter(|w| apart(w) < 4.0 * reach)
            .min_by(|a, b| apart(a).total_cmp(&apart(b)));
        let stretch = self
            .woods
            .iter()
            .find(|w| t_s >= w.from_s && t_s < w.to_s)
            .map_or(Stretch::Open, |w| w.stretch);
        Some(DriveFrame {
            t_s,
            scene: Scene {
                sun: self.sun,
                heading_deg: road_heading_deg(t_s).rem_euclid(360.0),
                conditions: SkyConditions {
                    clouds: Some(self.clouds.clone().seen_from(cloud_origin)),
                    horizon: None,
                    canopy: near.map(|w| w.canopy.clone().seen_from(leaves)),
                },
                ..Scene::default()
            },
            stretch,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_road_turns_as_its_legs_say_and_the_wood_closes_over_it() {
        let d = Drive::two_minutes(22.0);
        assert_eq!(d.len(), 2640);
        // Headings on the straight legs (the weave is at most 1.5°).
        for (t, want) in [(10.0, 20.0), (30.0, 110.0), (60.0, 90.0), (95.0, 180.0)] {
            let h = road_heading_deg(t);
            assert!((h - want).abs() <= 1.5 + 1e-9, "{t} s: {h}");
        }
        // 12 m/s: 1440 m in two minutes, the road's length whatever its turns.
        let path: f64 = d
            .positions
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum();
        assert!((path - 1440.0).abs() < 2.0, "{path}");
        // In the wood the zenith is mostly leaves; on the open road never.
        let blocked_share = |from: f64, to: f64| {
            let frames: Vec<DriveFrame> = (0..d.len())
                .filter_map(|i| d.frame(i))
                .filter(|f| f.t_s >= from && f.t_s < to)
                .collect();
            let up = nalgebra::Vector3::z();
            let blocked = frames
                .iter()
                .filter(|f| f.scene.conditions.blocking(&up).is_some())
                .count();
            blocked as f64 / frames.len() as f64
        };
        assert!(blocked_share(51.0, 59.0) > 0.7);
        assert!(blocked_share(65.0, 73.0) > 0.2 && blocked_share(65.0, 73.0) < 0.8);
        assert_eq!(blocked_share(0.0, 45.0), 0.0);
        assert_eq!(blocked_share(80.0, 120.0), 0.0);
        assert_eq!(d.frame(10).unwrap().stretch, Stretch::Open);
        assert_eq!(d.frame(22 * 55).unwrap().stretch, Stretch::Wood);
        assert_eq!(d.frame(22 * 70).unwrap().stretch, Stretch::Trees);
    }
}
