//! One full-resolution 2448×2048 8-bit frame at 88° FOV through decode → calibration → AOP →
//! fit: tracking (warm start from the previous frame) and cold (no prior), with the ideal
//! sensor and with a per-unit calibration loaded; and the stages alone.

use criterion::{criterion_group, criterion_main, Criterion};
use skycompass::calibration::ErrorBounds;
use skycompass::engine::{Engine, EngineConfig, FrameContext};
use skycompass::measure::{measure, Measurement};
use skycompass::parallel::Helper;
use skycompass::sim::{render, true_calibration, Camera, Scene, SensorErrors};
use skycompass::solver::residuals;
use std::hint::black_box;

fn setup(errors: bool) -> (Camera, skycompass::pixel::RawImage, Engine, FrameContext) {
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 45.0;
    if errors {
        cam.errors = SensorErrors::Random {
            seed: 7,
            bounds: ErrorBounds::PAPER,
        };
    }
    let scene = Scene::default();
    let img = render(&scene, &cam, 1).expect("render");
    let cfg = EngineConfig {
        sensor: cam.sensor,
        fov_deg: 88.0,
        ..EngineConfig::default()
    };
    let cal = errors.then(|| true_calibration(&cam, 88.0).expect("calibration"));
    let engine = Engine::new(cfg, cal.as_ref()).expect("engine");
    let ctx = FrameContext {
        sun: Some(scene.sun),
        ..FrameContext::default()
    };
    (cam, img, engine, ctx)
}

/// The measurement of `frame` over `geom` with the engine configuration `cfg`'s filter and
/// noise model.
fn measured(
    frame: &skycompass::pixel::RawFrame<'_>,
    geom: &skycompass::measure::UnitGeometry,
    cfg: &EngineConfig,
) -> Measurement {
    let mut m = Measurement::with_capacity(geom.len());
    measure(
        frame,
        geom,
        &cfg.sensor.layout,
        &cfg.filter,
        &cfg.noise,
        &mut m,
    );
    m
}

fn frame_benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("frame_2448x2048_mono8_fov88");
    g.sample_size(30);
    for (name, errors) in [("ideal", false), ("calibrated", true)] {
        let (_cam, img, mut engine, ctx) = setup(errors);
        let frame = img.as_frame().expect("frame");
        engine.process(&frame, &ctx);
        g.bench_function(format!("tracking_{name}"), |b| {
            b.iter(|| black_box(engine.process(black_box(&frame), &ctx)))
        });
        g.bench_function(format!("cold_{name}"), |b| {
            b.iter(|| {
                engine.reset_tracking();
                black_box(engine.process(black_box(&frame), &ctx))
            })
        });
    }
    g.finish();
}

/// A tracked frame with the sun disc in view (the simulator's disc with glare and blooming,
/// the whole fisheye rendered), with the disc's search and fusion and without (`[sun_disc]
/// enabled = false`), alternating in one run: their difference is the disc's cost.
fn sun_disc_benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("sun_disc_2448x2048_mono8_fov88");
    g.sample_size(30);
    let mut cam = Camera::phx050s(1);
    cam.sun_disc = Some(skycompass::sim::SunDisc::default());
    let scene = Scene::default();
    let img = render(&scene, &cam, 1).expect("render");
    let frame = img.as_frame().expect("frame");
    let ctx = FrameContext {
        sun: Some(scene.sun),
        ..FrameContext::default()
    };
    for enabled in [true, false] {
        let cfg = EngineConfig {
            sensor: cam.sensor,
            fov_deg: 88.0,
            sun_disc: skycompass::engine::SunDiscConfig {
                enabled,
                ..Default::default()
            },
            ..EngineConfig::default()
        };
        let mut engine = Engine::new(cfg, None).expect("engine");
        let first = engine.process(&frame, &ctx);
        assert_eq!(
            first.sun_disc.status,
            if enabled {
                skycompass::engine::SunDiscStatus::Used
            } else {
                skycompass::engine::SunDiscStatus::Disabled
            },
            "{:?}",
            first.sun_disc
        );
        let name = if enabled {
            "tracking_disc_used"
        } else {
            "tracking_disc_disabled"
        };
        g.bench_function(name, |b| {
            b.iter(|| black_box(engine.process(black_box(&frame), &ctx)))
        });
    }
    g.finish();
}

fn stage_benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("stages_fov88");
    g.sample_size(30);
    // The measurement, with the calibrated sensor's per-unit corrections folded in and
    // without, on one thread and in two halves on two (the engine's choice on this machine).
    for calibrated in [true, false] {
        let (cam, img, engine, _ctx) = setup(calibrated);
        let frame = img.as_frame().expect("frame");
        let cal = calibrated.then(|| true_calibration(&cam, 88.0).expect("calibration"));
        let geom = cam.sensor.units(88.0, cal.as_ref()).expect("geometry");
        let cfg = engine.config().clone();
        let name = if calibrated {
            "measure_decode_stokes_calibrated"
        } else {
            "measure_decode_stokes"
        };
        for (threads, mut m) in [
            ("one_thread", Measurement::with_capacity(geom.len())),
            (
                "two_threads",
                Measurement::with_helper(geom.len(), Helper::new()),
            ),
        ] {
            g.bench_function(format!("{name}_{threads}"), |b| {
                b.iter(|| {
                    measure(
                        black_box(&frame),
                        &geom,
                        &cfg.sensor.layout,
                        &cfg.filter,
                        &cfg.noise,
                        &mut m,
                    )
                })
            });
        }
    }
    let (cam, img, engine, _ctx) = setup(false);
    let frame = img.as_frame().expect("frame");
    let geom = cam.sensor.units(88.0, None).expect("geometry");
    let m = measured(&frame, &geom, engine.config());
    let p = skycompass::solver::Params {
        chi: 0.3,
        beta: 0.6,
        atmos: Default::default(),
    };
    g.bench_function("normal_equations_all_units", |b| {
        b.iter(|| black_box(residuals::normal_equations(&m.fit, black_box(&p))))
    });
    g.bench_function("cost_all_units", |b| {
        b.iter(|| black_box(residuals::cost(&m.fit, black_box(&p))))
    });
    g.finish();
}

/// The sky mask's two stages on a full-resolution measurement, clear and under 50 % broken
/// cloud, on one thread and in the measurement's two halves on two (the engine's choice on
/// this machine): the coherence and dimness test before the fit (`sky_mask_*`), and the DOP
/// test against the fitted model after it (`polarization_mask_*`), with the model's |w| from
/// [`ModelField::modulus`] as the engine takes it and, for comparison in the same run, from the
/// general `ModelField::at` (`*_field_at`). Each iteration measures the frame afresh, not timed.
/// Which of the sky mask's stages a run of [`sky_mask_benches`] times.
#[derive(Clone, Copy)]
enum Stage {
    /// Coherence and dimness, before the fit.
    Coherence,
    /// The DOP test after it, with the engine's shape of the model.
    Dop,
    /// The DOP test with the model's |w| from the general field.
    DopFieldAt,
}

fn sky_mask_benches(c: &mut Criterion) {
    use skycompass::geometry::coordinates::{inverse_stereo, C64};
    use skycompass::measure::{apply_polarization_mask, apply_sky_mask};
    use skycompass::sky::{ModelField, SunPos};
    use std::time::{Duration, Instant};
    let mut g = c.benchmark_group("sky_mask_2448x2048_fov88");
    g.sample_size(30);
    let mut cam = Camera::phx050s(1);
    cam.render_limit_deg = 45.0;
    for (name, clouds) in [
        ("clear", None),
        (
            "broken_cloud_50",
            Some(skycompass::sim::CloudField::new(21, 0.5, 12.0, 6.0)),
        ),
    ] {
        let scene = Scene {
            conditions: skycompass::sim::SkyConditions {
                clouds,
                ..Default::default()
            },
            ..Scene::default()
        };
        let img = render(&scene, &cam, 1).expect("render");
        let frame = img.as_frame().expect("frame");
        let cfg = EngineConfig {
            sensor: cam.sensor,
            fov_deg: 88.0,
            ..EngineConfig::default()
        };
        let mut engine = Engine::new(cfg, None).expect("engine");
        let ctx = FrameContext {
            sun: Some(scene.sun),
            ..FrameContext::default()
        };
        let sol = engine.process(&frame, &ctx);
        assert!(sol.is_valid(), "{name}: {:?}", sol.error);
        let p = engine.last_fit().expect("a fit");
        let cfg = engine.config().clone();
        let geom = engine.geometry().clone();
        let field = ModelField::new(cfg.solver.model, SunPos::new(p.chi, p.beta), p.atmos);
        // The engine's shape, inlined into the test's loop, and the general field's |w|.
        let berry = field
            .berry()
            .expect("the default model is of the Berry family");
        let field_at = |x: f64, y: f64| {
            let z = C64::new(x, y);
            field.at(&inverse_stereo(z), z).norm()
        };
        // The stage's time over `iters` fresh measurements (the polarization stage's after
        // the first stage, as in the engine).
        let time = |m: &mut Measurement, iters: u64, stage: Stage| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                measure(
                    &frame,
                    &geom,
                    &cfg.sensor.layout,
                    &cfg.filter,
                    &cfg.noise,
                    m,
                );
                let t = Instant::now();
                apply_sky_mask(m, &geom, &cfg.sky_mask);
                let t = match stage {
                    Stage::Coherence => t,
                    Stage::Dop | Stage::DopFieldAt => Instant::now(),
                };
                match stage {
                    Stage::Coherence => {}
                    Stage::Dop => {
                        black_box(apply_polarization_mask(m, &geom, berry, &cfg.sky_mask));
                    }
                    Stage::DopFieldAt => {
                        black_box(apply_polarization_mask(m, &geom, &field_at, &cfg.sky_mask));
                    }
                }
                total += t.elapsed();
            }
            total
        };
        for (threads, mut m) in [
            ("one_thread", Measurement::with_capacity(geom.len())),
            (
                "two_threads",
                Measurement::with_helper(geom.len(), Helper::new()),
            ),
        ] {
            g.bench_function(format!("sky_mask_{name}_{threads}"), |b| {
                b.iter_custom(|iters| time(&mut m, iters, Stage::Coherence))
            });
            g.bench_function(format!("polarization_mask_{name}_{threads}"), |b| {
                b.iter_custom(|iters| time(&mut m, iters, Stage::Dop))
            });
            if threads == "one_thread" {
                g.bench_function(
                    format!("polarization_mask_{name}_field_at_{threads}"),
                    |b| b.iter_custom(|iters| time(&mut m, iters, Stage::DopFieldAt)),
                );
            }
        }
    }
    g.finish();
}

/// The live view while a viewer watches: the capture on the processing thread (a grid of at
/// most 180 units a side from the frame just solved; `capture` makes the grid too, as the
/// daemon does once per engine, `capture_on_grid` reads a grid made before) and the renderer
/// thread's three images at 360 pixels with their PNG encoding; each runs at most twice a
/// second.
fn live_view_benches(c: &mut Criterion) {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    use skycompass::figures::live::SkyView;
    let mut g = c.benchmark_group("live_view_2448x2048_fov88");
    g.sample_size(30);
    let (_cam, img, mut engine, ctx) = setup(true);
    let frame = img.as_frame().expect("frame");
    engine.process(&frame, &ctx);
    g.bench_function("capture", |b| {
        b.iter(|| black_box(SkyView::capture(&engine, black_box(&frame), true, None)))
    });
    // What the daemon does: the grid made once per engine, each capture reading its units.
    let grid = skycompass::figures::live::ViewGrid::of(engine.geometry()).expect("grid");
    g.bench_function("capture_on_grid", |b| {
        b.iter(|| {
            black_box(SkyView::capture_on(
                &grid,
                &engine,
                black_box(&frame),
                true,
                None,
            ))
        })
    });
    let view = SkyView::capture(&engine, &frame, true, None).expect("view");
    g.bench_function("render_360", |b| {
        b.iter(|| black_box(view.render(360).expect("render")))
    });
    g.bench_function("render_360_and_png", |b| {
        b.iter(|| {
            let images = view.render(360).expect("render");
            let mut bytes = 0;
            for im in [
                Some(&images.aop),
                Some(&images.dop),
                images.residual.as_ref(),
            ]
            .into_iter()
            .flatten()
            {
                let mut out = Vec::new();
                PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
                    .write_image(
                        im.as_raw(),
                        im.width(),
                        im.height(),
                        image::ExtendedColorType::Rgb8,
                    )
                    .expect("png");
                bytes += out.len();
            }
            black_box(bytes)
        })
    });
    g.finish();
}

criterion_group!(
    benches,
    frame_benches,
    sun_disc_benches,
    stage_benches,
    sky_mask_benches,
    live_view_benches
);
criterion_main!(benches);
