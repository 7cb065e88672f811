//! The real-skies table at full resolution, as a benchmark-style report: every row of
//! `tests/real_skies.rs` (which runs them binned 4 × 4 in CI) on 2448×2048 Mono8 frames,
//! 88° FOV, 8-bit noise, the whole fisheye rendered with the sun's disc as a lens shows it
//! (`sim::SunDisc`: in view where the sky lets it be), a vehicle turning 37° a frame, tracked: heading RMS, availability, usable
//! sky, the worst |error|/σ of a valid heading, the invalid frames' reasons, the sun disc's
//! status and the median
//! `Engine::process` time of a frame. Not in CI (a full-resolution frame takes seconds to
//! render).
//!
//! `cargo bench --bench real_skies` runs every row with `REAL_SKIES_FRAMES` frames (default
//! 16); arguments that are not options keep the rows whose name contains one of them (`cargo
//! bench --bench real_skies -- cloud canyon`); `REAL_SKIES_VERBOSE=1` prints every frame.

#[path = "../tests/skies/mod.rs"]
mod skies;

use skycompass::pixel::RawImage;
use skycompass::sim::{Camera, SunDisc};

/// Frames per row unless `REAL_SKIES_FRAMES` says otherwise.
const FRAMES: usize = 16;

/// Renders frames 0..n of `sky` on two threads (even and odd frames).
fn render_row(sky: &skies::Sky, cam: &Camera, n: usize) -> Vec<RawImage> {
    let render_every = |first: usize| {
        (first..n)
            .step_by(2)
            .map(|i| (i, skies::frame(sky, cam, i)))
            .collect::<Vec<_>>()
    };
    let (even, odd) = std::thread::scope(|s| {
        let odd = s.spawn(|| render_every(1));
        let even = render_every(0);
        (even, odd.join().expect("render thread"))
    });
    let mut all: Vec<_> = even.into_iter().chain(odd).collect();
    all.sort_by_key(|(i, _)| *i);
    all.into_iter().map(|(_, img)| img).collect()
}

fn main() {
    let frames = std::env::var("REAL_SKIES_FRAMES")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or(FRAMES);
    let filters: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let verbose = std::env::var_os("REAL_SKIES_VERBOSE").is_some();
    // The sun as a lens shows it: its disc with glare, blooming and a flare ghost.
    let cam = Camera {
        sun_disc: Some(SunDisc::default()),
        ..Camera::phx050s(1)
    };
    println!(
        "real skies at full resolution: {}×{} Mono8, 88° FOV, 8-bit noise, {frames} frames a row",
        cam.sensor.width, cam.sensor.height
    );
    println!(
        "{}",
        skies::header(&["sun disc", "cold searches", "median frame"])
    );
    for sky in skies::table() {
        if !filters.is_empty() && !filters.iter().any(|f| sky.name.contains(f.as_str())) {
            continue;
        }
        let images = render_row(&sky, &cam, frames);
        let row = skies::run(&sky, &cam, &images, verbose);
        println!(
            "{} {} | {} | {:.1} ms |",
            row.line(),
            row.sun_disc_line(),
            row.cold,
            row.median_time().as_secs_f64() * 1e3
        );
    }
}
