//! The skies of the real-skies table (issue 12's rows and the deep canyon and closed canopy
//! beside them), and the run that measures one row: a vehicle turning 37° a frame under the
//! sky, tracked, every valid heading checked against the truth and its σ. Shared by
//! `tests/real_skies.rs` (frames binned 4 × 4, in CI) and `benches/real_skies.rs` (full
//! resolution, the benchmark-style report).
#![allow(dead_code)]

use skycompass::angles::heading_diff_deg;
use skycompass::engine::{Engine, EngineConfig, FrameContext, HeadingSolution, SolveMode};
use skycompass::pixel::RawImage;
use skycompass::service::metrics::FailReason;
use skycompass::sim::{
    render, Camera, Canopy, CloudField, HorizonProfile, Scene, SkyConditions, Surface,
};
use skycompass::sun::SunAngles;
use std::time::{Duration, Instant};

/// One sky of the table.
#[derive(Debug, Clone)]
pub struct Sky {
    /// The row's name.
    pub name: &'static str,
    /// Sun elevation, degrees (azimuth 135°).
    pub sun_el: f64,
    /// The clear sky's largest DOP.
    pub dop_max: f64,
    /// What stands between the camera and the clear sky.
    pub conditions: SkyConditions,
}

impl Sky {
    fn new(name: &'static str, sun_el: f64, dop_max: f64, conditions: SkyConditions) -> Self {
        Self {
            name,
            sun_el,
            dop_max,
            conditions,
        }
    }
}

/// A clear sky, sun at 35°.
pub fn clear() -> Sky {
    Sky::new("clear", 35.0, 0.7, SkyConditions::default())
}

/// A tree rising above the sun at its azimuth: no disc anywhere in the image.
pub fn sun_hidden() -> Sky {
    Sky::new(
        "clear, sun hidden by an obstruction",
        35.0,
        0.7,
        SkyConditions {
            horizon: Some(HorizonProfile::from_fn(
                |a| if (a - 135.0).abs() < 12.0 { 45.0 } else { 4.0 },
                Surface {
                    radiance: 0.08,
                    dop: 0.04,
                },
            )),
            ..SkyConditions::default()
        },
    )
}

/// Broken cloud of `cover` (of the sky within 45° of the zenith), 12° across, τ = 6.
pub fn broken_cloud(name: &'static str, cover: f64) -> Sky {
    Sky::new(
        name,
        35.0,
        0.7,
        SkyConditions {
            clouds: Some(CloudField::new(21, cover, 12.0, 6.0)),
            ..SkyConditions::default()
        },
    )
}

/// Thick cloud all over.
pub fn overcast() -> Sky {
    Sky::new(
        "overcast",
        35.0,
        0.7,
        SkyConditions {
            clouds: Some(CloudField::overcast(5)),
            ..SkyConditions::default()
        },
    )
}

/// An urban canyon blocking `share` of the hemisphere's solid angle.
pub fn canyon(name: &'static str, share: f64) -> Sky {
    Sky::new(
        name,
        35.0,
        0.7,
        SkyConditions {
            horizon: Some(HorizonProfile::urban_canyon(20.0, share)),
            ..SkyConditions::default()
        },
    )
}

/// A leaf canopy with `open` of the sky open.
pub fn canopy(name: &'static str, open: f64) -> Sky {
    Sky::new(
        name,
        35.0,
        0.7,
        SkyConditions {
            canopy: Some(Canopy::new(9, open, 10.0)),
            ..SkyConditions::default()
        },
    )
}

/// Civil twilight, the sun at `sun_el` below the horizon.
pub fn twilight(name: &'static str, sun_el: f64) -> Sky {
    Sky::new(name, sun_el, 0.8, SkyConditions::default())
}

/// Every row of the table, in its order.
pub fn table() -> Vec<Sky> {
    vec![
        clear(),
        sun_hidden(),
        broken_cloud("25 % broken cloud", 0.25),
        broken_cloud("50 % broken cloud", 0.5),
        broken_cloud("75 % broken cloud", 0.75),
        overcast(),
        canyon("urban canyon, 40 % of the hemisphere blocked", 0.4),
        // 40 % of the FOV itself.
        canyon("deep canyon, 80 % of the hemisphere blocked", 0.8),
        canopy("canopy with 20 % open sky", 0.2),
        canopy("canopy with 2 % open sky", 0.02),
        twilight("civil twilight, sun at −3°", -3.0),
        twilight("civil twilight, sun at −6°", -6.0),
    ]
}

/// What one row measured.
#[derive(Debug)]
pub struct Row {
    /// The sky's name.
    pub name: &'static str,
    /// Frames solved.
    pub frames: usize,
    /// Frames with a valid heading.
    pub valid: usize,
    /// RMS of the valid headings' errors, degrees.
    pub rms_deg: f64,
    /// The largest |error|/σ of a valid heading.
    pub worst_sigmas: f64,
    /// Mean usable sky fraction over the frames.
    pub usable: f64,
    /// The invalid frames' reasons, each once, in order of appearance.
    pub reasons: Vec<String>,
    /// Every frame's `Engine::process` time.
    pub times: Vec<Duration>,
    /// Frames solved by a cold search (the track lost: 37° a frame is more than a track
    /// follows).
    pub cold: usize,
    /// Every sun-disc status with its frames and the first frame's reason, in order of
    /// appearance (`used 8`, `not_visible 8 (the sun is outside the image)`).
    pub sun_disc: Vec<(&'static str, usize, String)>,
}

impl Row {
    /// Share of frames with a valid heading.
    pub fn availability(&self) -> f64 {
        self.valid as f64 / self.frames as f64
    }

    /// The median of the frames' processing times.
    pub fn median_time(&self) -> Duration {
        let mut t = self.times.clone();
        t.sort();
        t.get(t.len() / 2).copied().unwrap_or_default()
    }

    /// The sun-disc statuses, as "used 8, not_visible 8 (why)".
    pub fn sun_disc_line(&self) -> String {
        let part = |(status, n, why): &(&str, usize, String)| {
            if why.is_empty() {
                format!("{status} {n}")
            } else {
                format!("{status} {n} ({why})")
            }
        };
        self.sun_disc
            .iter()
            .map(part)
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The row's Markdown table line (without the processing time).
    pub fn line(&self) -> String {
        format!(
            "| {} | {} | {:.0} % | {:.0} % | {:.1} | {} |",
            self.name,
            if self.valid > 0 {
                format!("{:.3}°", self.rms_deg)
            } else {
                "none".into()
            },
            100.0 * self.availability(),
            100.0 * self.usable,
            self.worst_sigmas,
            self.reasons.join(", ")
        )
    }

    /// No valid frame more than 3σ off.
    pub fn assert_integrity(&self) {
        assert!(
            self.worst_sigmas <= 3.0,
            "{}: a valid heading {:.1}σ off",
            self.name,
            self.worst_sigmas
        );
    }
}

/// The table's Markdown header, with the columns `extra` after the row's own.
pub fn header(extra: &[&str]) -> String {
    let mut columns = vec![
        "sky",
        "heading RMS",
        "availability",
        "usable sky",
        "worst error / σ",
        "invalid reasons",
    ];
    columns.extend_from_slice(extra);
    let rule = vec!["---"; columns.len()];
    format!("| {} |\n| {} |", columns.join(" | "), rule.join(" | "))
}

/// An engine for `cam` at an 88° FOV, the default configuration otherwise.
pub fn engine(cam: &Camera) -> Engine {
    let cfg = EngineConfig {
        sensor: cam.sensor,
        fov_deg: 88.0,
        ..EngineConfig::default()
    };
    Engine::new(cfg, None).expect("engine")
}

/// The scene of frame `i` under `sky`: the vehicle at 11° + 37°·i.
pub fn scene(sky: &Sky, i: usize) -> Scene {
    Scene {
        sun: SunAngles {
            azimuth_deg: 135.0,
            elevation_deg: sky.sun_el,
        },
        heading_deg: 11.0 + 37.0 * i as f64,
        dop_max: sky.dop_max,
        conditions: sky.conditions.clone(),
        ..Scene::default()
    }
}

/// Frame `i` under `sky` through `cam` (noise seed 1000 + i).
pub fn frame(sky: &Sky, cam: &Camera, i: usize) -> RawImage {
    render(&scene(sky, i), cam, 1000 + i as u64).expect("render")
}

/// The reason of a solution's failure as the metrics label it ("none" without one).
pub fn failure_reason(sol: &HeadingSolution) -> String {
    sol.error
        .as_ref()
        .map_or("none", |e| FailReason::of(e).label())
        .to_string()
}

/// Solves `images` (frames 0, 1, … of `sky`, as [`frame`] renders them) in order with one
/// engine for `cam`, tracking, timing each `Engine::process`. With `verbose`, prints every
/// frame's error against its σ, or its failure.
pub fn run(sky: &Sky, cam: &Camera, images: &[RawImage], verbose: bool) -> Row {
    let mut eng = engine(cam);
    let mut errors = Vec::new();
    let (mut valid, mut worst, mut usable) = (0, 0.0f64, 0.0);
    let (mut reasons, mut times) = (Vec::new(), Vec::new());
    let mut sun_disc: Vec<(&'static str, usize, String)> = Vec::new();
    let mut cold = 0;
    let name = sky.name;
    for (i, img) in images.iter().enumerate() {
        let truth = scene(sky, i);
        let frame = img.as_frame().expect("frame");
        let ctx = FrameContext {
            sun: Some(truth.sun),
            ..FrameContext::default()
        };
        let t = Instant::now();
        let sol: HeadingSolution = eng.process(&frame, &ctx);
        times.push(t.elapsed());
        cold += usize::from(sol.mode == Some(SolveMode::Cold));
        usable += sol.usable_sky_fraction / images.len() as f64;
        let status = sol.sun_disc.status.name();
        match sun_disc.iter_mut().find(|(s, ..)| *s == status) {
            Some(entry) => entry.1 += 1,
            None => {
                let why = sol.sun_disc.reason.map_or(String::new(), |r| r.to_string());
                sun_disc.push((status, 1, why));
            }
        }
        match sol.heading_deg.filter(|_| sol.is_valid()) {
            Some(h) => {
                let e = heading_diff_deg(h, truth.heading_deg);
                let sigma = sol.heading_std_deg.unwrap_or(0.0).max(1e-9);
                worst = worst.max(e.abs() / sigma);
                if verbose {
                    println!(
                        "  {name} frame {i}: error {e:+.3}° = {:+.2}σ (σ {sigma:.3}°), χ² {:.2}, \
                         {} units, usable sky {:.1} %",
                        e / sigma,
                        sol.residual_chi2.unwrap_or(f64::NAN),
                        sol.units_used,
                        100.0 * sol.usable_sky_fraction
                    );
                }
                errors.push(e);
                valid += 1;
            }
            None => {
                if verbose {
                    println!(
                        "  {name} frame {i}: {}",
                        sol.error.as_ref().map_or(String::new(), |e| e.to_string())
                    );
                }
                let reason = failure_reason(&sol);
                if !reasons.contains(&reason) {
                    reasons.push(reason);
                }
            }
        }
    }
    let rms = (errors.iter().map(|x| x * x).sum::<f64>() / errors.len().max(1) as f64).sqrt();
    Row {
        name,
        frames: images.len(),
        valid,
        rms_deg: rms,
        worst_sigmas: worst,
        usable,
        reasons,
        times,
        cold,
        sun_disc,
    }
}
