//! A tracked frame allocates nothing: decode, calibration, AOP and the warm-started fit all run
//! in buffers made when the engine was built. Counted with a global allocator in this test
//! binary of its own.

use skycompass::calibration::ErrorBounds;
use skycompass::engine::{Engine, EngineConfig, FrameContext, SolveMode};
use skycompass::sim::{render, true_calibration, Camera, Scene, SensorErrors};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_tracked_frame_allocates_nothing() {
    let mut cam = Camera::phx050s(2);
    cam.render_limit_deg = 45.0;
    cam.errors = SensorErrors::Random {
        seed: 3,
        bounds: ErrorBounds::PAPER,
    };
    let cal = true_calibration(&cam, 88.0).unwrap();
    let cfg = EngineConfig {
        sensor: cam.sensor,
        fov_deg: 88.0,
        ..EngineConfig::default()
    };
    let mut engine = Engine::new(cfg, Some(&cal)).unwrap();
    let frames: Vec<_> = (0..4)
        .map(|i| {
            let scene = Scene {
                heading_deg: 10.0 + i as f64,
                ..Scene::default()
            };
            render(&scene, &cam, i).unwrap()
        })
        .collect();
    let ctx = FrameContext {
        sun: Some(Scene::default().sun),
        time: Some("2026-06-21T09:00:00Z".parse().unwrap()),
        ..FrameContext::default()
    };
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let first = engine.process(&frames[0].as_frame().unwrap(), &ctx);
    assert_eq!(first.mode, Some(SolveMode::Cold));
    // The counter works: a cold search builds its grid and subsample.
    assert!(ALLOCATIONS.load(Ordering::Relaxed) > before);
    for img in &frames[1..] {
        let frame = img.as_frame().unwrap();
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let sol = engine.process(&frame, &ctx);
        let after = ALLOCATIONS.load(Ordering::Relaxed);
        assert_eq!(sol.mode, Some(SolveMode::Tracking));
        assert!(sol.heading_deg.is_some());
        assert_eq!(
            after - before,
            0,
            "a tracked frame made {} allocations",
            after - before
        );
    }
}
