//! The two-minute drive of `sim::Drive` at 22 frames/s, at reduced size (frames binned 4 × 4,
//! 88° FOV, 8-bit noise): an open road under broken cloud that the wind carries, a wood whose
//! leaves close over the road, roadside trees, and turns between them. The engine tracks
//! through it as the daemon does, one frame after the other.
//!
//! `cargo test --release --test drive -- --nocapture` prints the table the README's "Real
//! skies" section shows.

mod common;

use common::*;
use skycompass::angles::heading_diff_deg;
use skycompass::engine::{Engine, EngineConfig, FrameContext, SolveMode, TrackingConfig};
use skycompass::pixel::RawImage;
use skycompass::sim::{render, Camera, Drive, DriveFrame, Stretch};
use std::collections::BTreeMap;

/// Binning of the test frames.
const BIN: u32 = 4;
/// Frames per second of the drive.
const FPS: f64 = 22.0;

/// What one stretch of the drive measured.
#[derive(Debug, Default)]
struct Tally {
    frames: usize,
    valid: usize,
    errors: Vec<f64>,
    worst_sigmas: f64,
    /// Valid frames within 1σ, 2σ and 3σ of the truth.
    within: [usize; 3],
    cold: usize,
    reasons: BTreeMap<String, usize>,
}

impl Tally {
    fn availability(&self) -> f64 {
        self.valid as f64 / self.frames.max(1) as f64
    }

    /// Share of the valid frames within `k`σ (k = 1, 2, 3).
    fn coverage(&self, k: usize) -> f64 {
        self.within[k - 1] as f64 / self.valid.max(1) as f64
    }
}

/// What the whole drive measured.
#[derive(Debug, Default)]
struct DriveResult {
    by_stretch: BTreeMap<Stretch, Tally>,
    /// Frame by frame: whether it ran a cold search.
    cold: Vec<bool>,
    /// Frame by frame: whether its heading was valid.
    valid: Vec<bool>,
}

impl DriveResult {
    /// The longest run of consecutive frames that each searched cold.
    fn longest_cold_run(&self) -> usize {
        let (mut best, mut run) = (0, 0);
        for &c in &self.cold {
            run = if c { run + 1 } else { 0 };
            best = best.max(run);
        }
        best
    }

    fn cold_searches(&self) -> usize {
        self.cold.iter().filter(|&&c| c).count()
    }

    fn print(&self) {
        println!(
            "| stretch | frames | heading RMS | availability | within 1σ / 2σ / 3σ | worst \\|error\\|/σ | cold searches | invalid reasons |"
        );
        println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
        for (s, t) in &self.by_stretch {
            let reasons: Vec<String> = t.reasons.iter().map(|(r, n)| format!("{r} {n}")).collect();
            println!(
                "| {} | {} | {} | {:.1} % | {} | {} | {} | {} |",
                s.name(),
                t.frames,
                if t.valid > 0 {
                    format!("{:.3}°", rms(&t.errors))
                } else {
                    "none".into()
                },
                100.0 * t.availability(),
                if t.valid > 0 {
                    format!(
                        "{:.0} / {:.1} / {:.1} %",
                        100.0 * t.coverage(1),
                        100.0 * t.coverage(2),
                        100.0 * t.coverage(3)
                    )
                } else {
                    String::new()
                },
                if t.valid > 0 {
                    format!("{:.1}", t.worst_sigmas)
                } else {
                    String::new()
                },
                t.cold,
                reasons.join(", ")
            );
        }
        println!(
            "cold searches {} in {} frames, longest run {}",
            self.cold_searches(),
            self.cold.len(),
            self.longest_cold_run()
        );
    }
}

/// Drives frames `range` of the drive through `eng`, the frames rendered on a second thread.
fn drive(eng: &mut Engine, range: std::ops::Range<usize>) -> DriveResult {
    let d = Drive::two_minutes(FPS);
    let cam = Camera::phx050s(BIN);
    let mut out = DriveResult::default();
    let (tx, rx) = std::sync::mpsc::sync_channel::<(usize, DriveFrame, RawImage)>(4);
    std::thread::scope(|s| {
        let (d, cam) = (&d, &cam);
        let r = range.clone();
        s.spawn(move || {
            for i in r {
                let f = d.frame(i).expect("a frame of the drive");
                let img = render(&f.scene, cam, 7000 + i as u64).expect("render");
                if tx.send((i, f, img)).is_err() {
                    return;
                }
            }
        });
        for (i, f, img) in rx {
            let frame = img.as_frame().expect("a frame");
            let ctx = FrameContext {
                sun: Some(f.scene.sun),
                ..FrameContext::default()
            };
            let sol = eng.process(&frame, &ctx);
            let t = out.by_stretch.entry(f.stretch).or_default();
            t.frames += 1;
            let cold = sol.mode == Some(SolveMode::Cold);
            t.cold += usize::from(cold);
            out.cold.push(cold);
            out.valid.push(sol.is_valid());
            if sol.is_valid() {
                let e = heading_diff_deg(sol.heading_deg.expect("a heading"), f.scene.heading_deg);
                let sigma = sol.heading_std_deg.unwrap_or(0.0).max(1e-9);
                t.worst_sigmas = t.worst_sigmas.max(e.abs() / sigma);
                for (k, n) in t.within.iter_mut().enumerate() {
                    *n += usize::from(e.abs() <= (k + 1) as f64 * sigma);
                }
                if std::env::var_os("DRIVE_VERBOSE").is_some() {
                    println!(
                        "  frame {i} ({:.2} s, {}): error {e:.3}° σ {sigma:.3}° {:?}, χ² {:.2}, usable {:.2}, {} units, rejected {:?}, disc {:?}",
                        f.t_s,
                        f.stretch.name(),
                        sol.mode,
                        sol.residual_chi2.unwrap_or(f64::NAN),
                        sol.usable_sky_fraction,
                        sol.units_used,
                        sol.rejected,
                        sol.sun_disc
                    );
                }
                t.errors.push(e);
                t.valid += 1;
            } else {
                let reason = failure_reason(&sol);
                if std::env::var_os("DRIVE_VERBOSE").is_some() {
                    println!(
                        "  frame {i} ({:.2} s, {}): {} mode {:?}",
                        f.t_s,
                        f.stretch.name(),
                        sol.error.as_ref().map_or(String::new(), |e| e.to_string()),
                        sol.mode
                    );
                }
                *t.reasons.entry(reason).or_default() += 1;
            }
        }
    });
    out
}

fn engine(tracking: TrackingConfig) -> Engine {
    engine_with(EngineConfig {
        tracking,
        ..EngineConfig::default()
    })
}

fn engine_with(cfg: EngineConfig) -> Engine {
    engine_for(&Camera::phx050s(BIN), 88.0, Some(cfg))
}

#[test]
fn the_drive_tracks_through_clouds_and_trees_without_a_storm_of_cold_searches() {
    let d = Drive::two_minutes(FPS);
    let mut eng = engine(TrackingConfig::default());
    let r = drive(&mut eng, 0..d.len());
    r.print();
    // One cold search to start; in the wood (10 s of leaves), one once the track has been gone
    // longer than its gap, and then at most one in every 11 frames that show enough sky;
    // never two frames in a row.
    assert!(
        r.cold_searches() <= 10,
        "{} cold searches",
        r.cold_searches()
    );
    assert!(
        r.longest_cold_run() <= 1,
        "{} cold searches in a row",
        r.longest_cold_run()
    );
    let open = &r.by_stretch[&Stretch::Open];
    // Broken cloud over the open road: 25–50 % of the FOV's sky at a time (the targets
    // there, ×4 for the reduced size: 0.48°–1°, availability ≥ 90 %).
    assert!(open.availability() >= 0.95, "{open:?}");
    assert!(rms(&open.errors) <= 0.15, "{open:?}");
    // The uncertainty tells the truth over two thousand frames: about two thirds within 1σ, and
    // no more beyond 3σ than a normal error would put there (0.27 %); none beyond 4σ.
    assert!(open.coverage(1) >= 0.6, "{open:?}");
    assert!(open.coverage(3) >= 0.995, "{open:?}");
    for (s, t) in &r.by_stretch {
        assert!(
            t.worst_sigmas <= 4.0,
            "{}: a valid heading {:.1}σ off",
            s.name(),
            t.worst_sigmas
        );
    }
    // After the wood and the trees the heading is back, tracked: the first valid frame on
    // the open road after them was refined from the track, not searched for.
    let after = (74.0 * FPS) as usize;
    let first = (after..d.len())
        .find(|&i| r.valid[i])
        .expect("a valid heading after the trees");
    assert!(!r.cold[first], "frame {first} searched cold");
    assert!(
        first < after + (2.0 * FPS) as usize,
        "no heading until frame {first}"
    );
}

/// A vehicle parked for 2 s under leaves that leave 20 % of the sky open, sun at 35°, with the
/// engine's edge test off (`quality.edge_sigmas = 0`): the units at the leaves' edges stay in,
/// and the sky is one the model cannot explain on any frame (`residual_too_large`); with the
/// test on, too little sky is left (`obstructed`). Returns the frames' cold searches and
/// failure reasons.
fn parked_under_leaves(tracking: TrackingConfig) -> (usize, BTreeMap<String, usize>) {
    let cam = Camera::phx050s(BIN);
    let mut cfg = EngineConfig {
        tracking,
        ..EngineConfig::default()
    };
    cfg.filter.edge_sigmas = 0.0;
    let mut eng = engine_with(cfg);
    let (mut cold, mut reasons) = (0, BTreeMap::new());
    for i in 0..44u64 {
        let scene = skycompass::sim::Scene {
            sun: skycompass::sun::SunAngles {
                azimuth_deg: 135.0,
                elevation_deg: 35.0,
            },
            heading_deg: 70.0,
            conditions: skycompass::sim::SkyConditions {
                canopy: Some(skycompass::sim::Canopy::new(9, 0.2, 10.0)),
                ..Default::default()
            },
            ..Default::default()
        };
        let (sol, _) = solve_scene(&mut eng, &cam, &scene, 500 + i);
        assert!(!sol.is_valid(), "frame {i}: {sol:?}");
        cold += usize::from(sol.mode == Some(SolveMode::Cold));
        *reasons.entry(failure_reason(&sol)).or_default() += 1;
    }
    (cold, reasons)
}

#[test]
fn a_sky_the_model_cannot_explain_is_searched_cold_once_in_an_interval_not_on_every_frame() {
    // Every frame searched: one cold search a frame, a whole cold search's cost each.
    let (every, reasons) = parked_under_leaves(TrackingConfig {
        max_gap_frames: 110,
        cold_search_interval_frames: 1,
    });
    println!("interval 1: {every} cold searches in 44 frames, {reasons:?}");
    assert_eq!(every, 44, "{reasons:?}");
    // The default: a search, then ten frames published `lost`, then the next.
    let (limited, reasons) = parked_under_leaves(TrackingConfig::default());
    println!("interval 11: {limited} cold searches in 44 frames, {reasons:?}");
    assert_eq!(limited, 4, "{reasons:?}");
    assert_eq!(reasons.get("lost"), Some(&40), "{reasons:?}");
}
