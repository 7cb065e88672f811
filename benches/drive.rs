//! The per-frame cost of `sim::Drive` (the drive of `tests/drive.rs`) at full resolution:
//! 2448×2048 Mono8, 88° FOV, 8-bit noise, tracking, one second of each stretch (22 frames)
//! solved in order, forth and back so that the track carries on from frame to frame: the open
//! road under clouds (at 20 s, in a turn, and at 40 s), the wood and the roadside trees. Each
//! iteration is one frame; the engine and its track persist across iterations. The frames are
//! rendered once, before the timing (about a second each).

use criterion::{criterion_group, criterion_main, Criterion};
use skycompass::engine::{Engine, EngineConfig, FrameContext};
use skycompass::pixel::RawImage;
use skycompass::sim::{render, Camera, Drive};
use std::hint::black_box;

/// Frames rendered for each stretch: one second of the drive.
const FRAMES: usize = 22;
const FPS: f64 = 22.0;

fn drive_benches(c: &mut Criterion) {
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 46.0;
    let d = Drive::two_minutes(FPS);
    let mut g = c.benchmark_group("drive_2448x2048_mono8_fov88");
    g.sample_size(20);
    for (name, start_s) in [
        ("open_road_20s", 20.0),
        ("open_road_40s", 40.0),
        ("wood_55s", 55.0),
        ("roadside_trees_68s", 68.0),
    ] {
        let first = (start_s * FPS) as usize;
        let frames: Vec<(RawImage, FrameContext)> = (first..first + FRAMES)
            .map(|i| {
                let f = d.frame(i).expect("a frame of the drive");
                let img = render(&f.scene, &cam, 7000 + i as u64).expect("render");
                let ctx = FrameContext {
                    sun: Some(f.scene.sun),
                    ..FrameContext::default()
                };
                (img, ctx)
            })
            .collect();
        // Forth and back: 0, 1, …, 21, 20, …, 1, then 0 again.
        let order: Vec<usize> = (0..FRAMES).chain((1..FRAMES - 1).rev()).collect();
        let cfg = EngineConfig {
            sensor: cam.sensor,
            fov_deg: 88.0,
            ..EngineConfig::default()
        };
        let mut engine = Engine::new(cfg, None).expect("engine");
        // The track established and the buffers grown before the timing.
        let (mut next, mut valid) = (0usize, 0usize);
        for &k in &order {
            let (img, ctx) = &frames[k];
            let frame = img.as_frame().expect("frame");
            valid += usize::from(engine.process(&frame, ctx).is_valid());
        }
        println!("{name}: {valid} of {} frames valid", order.len());
        g.bench_function(name, |b| {
            b.iter(|| {
                let (img, ctx) = &frames[order[next % order.len()]];
                next += 1;
                let frame = img.as_frame().expect("frame");
                black_box(engine.process(black_box(&frame), ctx))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, drive_benches);
criterion_main!(benches);
