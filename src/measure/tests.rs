use super::*;
use crate::optics::Lens;
use crate::pixel::{PixelFormat, RawImage};
use crate::stokes::AngleDirection;

/// Centres of the 3×3-unit blocks that are saturated, dark and unpolarized.
const BLOCKS: [(u32, u32); 3] = [(4, 5), (10, 14), (16, 24)];

/// A 64×48 mosaic of light of DOP 0.4 whose polarizer angle ψ_pol grows by 1° per raw
/// pixel column (each pixel at its own column, as on the sensor), except for a saturated,
/// a dark and an unpolarized block of 3×3 units. Returns ψ_pol at every unit's centre.
fn mosaic(format: PixelFormat, layout: &MosaicLayout) -> (RawImage, Vec<f64>) {
    let (w, h) = (64u32, 48u32);
    let max = f64::from(format.max_value());
    let mut px = vec![0u16; (w * h) as usize];
    let psi_at = |x: f64| (x - 40.0).to_radians();
    let mut psis = Vec::new();
    for r in 0..h / 2 {
        for c in 0..w / 2 {
            psis.push(psi_at(2.0 * f64::from(c) + 0.5));
            let near = |(br, bc): (u32, u32)| r.abs_diff(br) <= 1 && c.abs_diff(bc) <= 1;
            let (i, d) = if near(BLOCKS[0]) {
                (3.0, 0.0) // saturates
            } else if near(BLOCKS[1]) {
                (0.004, 0.4) // dark
            } else if near(BLOCKS[2]) {
                (0.6, 0.0) // unpolarized
            } else {
                (0.6, 0.4)
            };
            for (p, (dy, dx)) in [(0usize, 0usize), (0, 1), (1, 0), (1, 1)]
                .into_iter()
                .enumerate()
            {
                let (x, y) = (2 * c as usize + dx, 2 * r as usize + dy);
                let a = [0.0f64, 45.0, 90.0, 135.0][layout.channel_of_position[p]];
                let psi = psi_at(x as f64);
                let v = 0.5 * i * (1.0 + d * (2.0 * (psi - a.to_radians())).cos());
                px[y * w as usize + x] = (v * max).round().min(max) as u16;
            }
        }
    }
    (RawImage::from_u16(w, h, format, &px).unwrap(), psis)
}

#[test]
fn every_format_and_layout_measures_the_known_polarization() {
    let lens = Lens::Equidistant {
        f: 40.0,
        cx: 31.5,
        cy: 23.5,
    };
    let geom = UnitGeometry::build(&lens, 64, 48, 179.0, None).unwrap();
    assert_eq!(geom.len(), 32 * 24);
    for format in [
        PixelFormat::Mono8,
        PixelFormat::Mono12,
        PixelFormat::Mono12p,
        PixelFormat::Mono12Packed,
        PixelFormat::Mono16,
    ] {
        for (dir, rx, ry) in [
            (AngleDirection::CounterClockwise, false, false),
            (AngleDirection::CounterClockwise, true, false),
            (AngleDirection::Clockwise, false, true),
        ] {
            let layout = MosaicLayout::new(dir, rx, ry);
            let (img, psis) = mosaic(format, &layout);
            let frame = img.as_frame().unwrap();
            let mut m = Measurement::with_capacity(geom.len());
            measure(
                &frame,
                &geom,
                &layout,
                &UnitFilter::default(),
                &SensorNoise::default(),
                &mut m,
            );
            // Each block's centre is rejected for its reason (its edges may be too: they
            // read pixels of the blocks' neighbours, and the neighbours theirs).
            let r = m.rejected;
            assert!(
                r.saturated >= 1 && r.dark >= 1 && r.low_dop >= 1,
                "{format:?}: {r:?}"
            );
            assert_eq!(m.fit.len() + r.total(), geom.len(), "{format:?}");
            let used: std::collections::HashMap<(u32, u32), usize> = (0..m.fit.len())
                .map(|k| ((m.fit.x[k].to_bits(), m.fit.y[k].to_bits()), k))
                .collect();
            // The used units' measured ψ_C = sign·ψ_pol at the unit's centre, away from
            // the frame's edge and the blocks.
            let tol = if format == PixelFormat::Mono8 {
                1.5
            } else {
                0.05
            };
            for i in 0..geom.len() {
                let (r, c) = (geom.rows[i], geom.cols[i]);
                let z = geom.zeta[i];
                let k = used.get(&((z.re as f32).to_bits(), (z.im as f32).to_bits()));
                if BLOCKS.contains(&(r, c)) {
                    assert!(k.is_none(), "{format:?}: block centre ({r}, {c}) was used");
                }
                let edge = r == 0 || c == 0 || r == 23 || c == 31;
                let near = BLOCKS
                    .iter()
                    .any(|&(br, bc)| r.abs_diff(br) <= 3 && c.abs_diff(bc) <= 3);
                if edge || near {
                    continue;
                }
                let k = *k.unwrap_or_else(|| panic!("{format:?}: unit ({r}, {c}) unused"));
                let got = 0.5 * f64::from(m.fit.mim[k]).atan2(f64::from(m.fit.mre[k]));
                let want = layout.e_vector_sign * psis[(r * 32 + c) as usize];
                let err = crate::geometry::angles::wrap_axial(got - want).to_degrees();
                assert!(
                    err.abs() < tol,
                    "{format:?} {dir:?} unit ({r}, {c}): {err}°"
                );
            }
        }
    }
}

/// DESIGN.md §4 forms the Stokes parameters from a unit's four pixels as they are. The four
/// polarizers sit one pixel apart, so a brightness gradient across the unit reads as
/// polarization: here 2 % of the centre's brightness per pixel turns light of DOP 0.3 at
/// 20° by more than half a degree. With each channel brought to the unit's centre by the
/// neighbours' brightness gradient, it is measured exactly.
/// A 64×48 Mono16 frame of light of DOP 0.3 at 20°, of brightness `intensity(x, y)` per
/// raw pixel, measured with `filter`: the measurement, its geometry, the worst AOP error
/// (degrees) of the used units off the frame's border, and the frame.
fn measure_sky(
    intensity: impl Fn(f64, f64) -> f64,
    filter: &UnitFilter,
) -> (Measurement, UnitGeometry, f64, RawImage) {
    let (w, h) = (64u32, 48u32);
    let format = PixelFormat::Mono16;
    let max = f64::from(format.max_value());
    let layout = MosaicLayout::default();
    let psi = 20f64.to_radians();
    let mut px = vec![0u16; (w * h) as usize];
    for y in 0..h as usize {
        for x in 0..w as usize {
            let p = (y % 2) * 2 + x % 2;
            let a = [0.0f64, 45.0, 90.0, 135.0][layout.channel_of_position[p]].to_radians();
            let v = 0.5 * intensity(x as f64, y as f64) * (1.0 + 0.3 * (2.0 * (psi - a)).cos());
            px[y * w as usize + x] = (v * max).round() as u16;
        }
    }
    let img = RawImage::from_u16(w, h, format, &px).unwrap();
    let lens = Lens::Equidistant {
        f: 40.0,
        cx: 31.5,
        cy: 23.5,
    };
    let geom = UnitGeometry::build(&lens, w, h, 179.0, None).unwrap();
    let mut m = Measurement::with_capacity(geom.len());
    let frame = img.as_frame().unwrap();
    measure(
        &frame,
        &geom,
        &layout,
        filter,
        &SensorNoise::default(),
        &mut m,
    );
    let want = layout.e_vector_sign * psi;
    let mut worst = 0f64;
    for k in 0..m.fit.len() {
        let i = m.used_unit[k] as usize;
        let (r, c) = (geom.rows[i], geom.cols[i]);
        if r == 0 || c == 0 || r == h / 2 - 1 || c == w / 2 - 1 {
            continue;
        }
        let got = 0.5 * f64::from(m.fit.mim[k]).atan2(f64::from(m.fit.mre[k]));
        let err = crate::geometry::angles::wrap_axial(got - want).to_degrees();
        worst = worst.max(err.abs());
    }
    (m, geom, worst, img)
}

#[test]
fn a_brightness_gradient_across_a_unit_is_not_read_as_polarization() {
    let intensity = |x: f64, y: f64| 0.3 * (1.0 + 0.02 * (x - 32.0) + 0.005 * (y - 24.0));
    let (m, geom, worst, img) = measure_sky(intensity, &UnitFilter::default());
    assert_eq!(m.fit.len(), geom.len());
    assert!(worst < 0.05, "at the centre: {worst}°");
    // The four pixels as they are.
    let frame = img.as_frame().unwrap();
    let layout = MosaicLayout::default();
    let want = layout.e_vector_sign * 20f64.to_radians();
    let mut worst_naive = 0f64;
    for i in 0..geom.len() {
        let (r, c) = (geom.rows[i], geom.cols[i]);
        if r == 0 || c == 0 || r == 23 || c == 31 {
            continue;
        }
        let q = layout.to_channels(frame.unit(r, c)).map(f64::from);
        let naive = 0.5 * (layout.e_vector_sign * (q[1] - q[3])).atan2(q[0] - q[2]);
        worst_naive = worst_naive.max(
            crate::geometry::angles::wrap_axial(naive - want)
                .to_degrees()
                .abs(),
        );
    }
    assert!(worst_naive > 0.5, "as they are: {worst_naive}°");
}

/// A leaf's edge (a fifth of the sky's brightness beyond raw column 31, inside unit column
/// 15) makes the gradient correction read the step: the unit across it and those whose
/// neighbours span it turn the AOP by degrees. The edge test takes exactly those units out.
/// A strongly curved sky (its brightness quadratic, cross term included, which adds the same
/// to all four channels of a unit) is measured exactly, and nothing of it is taken.
#[test]
fn a_sharp_edge_is_taken_out_and_a_curved_sky_is_not() {
    let leaf = |x: f64, _: f64| if x >= 31.0 { 0.06 } else { 0.3 };
    let off = UnitFilter {
        edge_sigmas: 0.0,
        ..UnitFilter::default()
    };
    let (m, _, worst, _) = measure_sky(leaf, &off);
    assert_eq!(m.rejected.edge, 0);
    assert!(worst > 2.0, "without the edge test: {worst}°");
    let (m, geom, worst, _) = measure_sky(leaf, &UnitFilter::default());
    assert!(worst < 0.05, "with it: {worst}°");
    // The units whose five-unit row stencil reaches across the step: columns 13 to 17 of
    // every row (the border rows' too, whose neighbours above or below are missing).
    assert_eq!(m.rejected.edge, 5 * 24, "{:?}", m.rejected);
    for &u in &m.used_unit {
        let c = geom.cols[u as usize];
        assert!(!(13..=17).contains(&c), "unit column {c} used");
    }
    let curved = |x: f64, y: f64| {
        let (u, v) = (x - 32.0, y - 24.0);
        0.3 * (1.0 + 0.02 * u + 4e-4 * u * u + 3e-4 * v * v + 5e-4 * u * v)
    };
    let (m, geom, worst, _) = measure_sky(curved, &UnitFilter::default());
    assert_eq!(m.rejected.edge, 0, "{:?}", m.rejected);
    assert_eq!(m.fit.len(), geom.len());
    assert!(worst < 0.05, "curved: {worst}°");
}

/// Everything a measurement holds, to compare two bit for bit.
fn contents(m: &Measurement) -> (Vec<Vec<u64>>, Vec<usize>, Rejections) {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let bits32 = |v: &[f32]| v.iter().map(|x| u64::from(x.to_bits())).collect::<Vec<_>>();
    (
        vec![
            bits32(&m.fit.x),
            bits32(&m.fit.y),
            bits32(&m.fit.mre),
            bits32(&m.fit.mim),
            bits32(&m.fit.w),
            bits(&m.bright_x),
            bits(&m.bright_y),
            bits(&m.bright_s0),
        ],
        m.fit.cluster_starts.clone(),
        m.rejected,
    )
}

#[test]
fn two_halves_on_two_threads_measure_what_one_thread_does_bit_for_bit() {
    use crate::calibration::ErrorBounds;
    use crate::sim::{render, true_calibration, Camera, Scene, SensorErrors};
    let mut cam = Camera::phx050s(4);
    cam.render_limit_deg = 50.0;
    cam.errors = SensorErrors::Random {
        seed: 3,
        bounds: ErrorBounds::PAPER,
    };
    // The sun in view: saturated and weakly polarized units among the used ones.
    let scene = Scene {
        sun: crate::geometry::sun::SunAngles {
            azimuth_deg: 200.0,
            elevation_deg: 70.0,
        },
        ..Scene::default()
    };
    let img = render(&scene, &cam, 5).unwrap();
    let frame = img.as_frame().unwrap();
    let cal = true_calibration(&cam, 88.0).unwrap();
    let s = cam.sensor;
    let mirrored = Readout {
        reverse_y: true,
        reverse_x: true,
        ..Readout::full(s.width, s.height)
    };
    let Lens::Equidistant { f, cx, cy } = s.lens else {
        panic!("the simulated camera's lens is equidistant")
    };
    let not_round = Lens::Fisheye {
        fx: f,
        fy: f * 1.02,
        cx: cx + 3.0,
        cy: cy - 2.0,
        k: [0.0; 4],
    };
    let cases = [
        ("ideal", s.lens, None, None),
        ("calibrated", s.lens, Some(&cal), None),
        ("mirrored", s.lens, Some(&cal), Some(&mirrored)),
        ("not round", not_round, None, None),
    ];
    let helper = Helper::new();
    let mut two = Measurement::with_helper(0, helper);
    for (name, lens, cal, readout) in cases {
        let geom =
            UnitGeometry::build_with_readout(&lens, s.width, s.height, 88.0, cal, readout).unwrap();
        let split = geom.split.expect("a split");
        assert_eq!(split.first_half_first, readout.is_none(), "{name}");
        assert!(
            split.unit > geom.len() / 3 && split.unit < 2 * geom.len() / 3,
            "{name}: {split:?} of {}",
            geom.len()
        );
        let mut one = Measurement::with_capacity(geom.len());
        let (filter, noise) = (UnitFilter::default(), SensorNoise::default());
        measure(&frame, &geom, &s.layout, &filter, &noise, &mut one);
        // Twice: the second frame reuses the buffers and the grid the first left.
        for _ in 0..2 {
            measure(&frame, &geom, &s.layout, &filter, &noise, &mut two);
            assert!(contents(&one) == contents(&two), "{name}");
        }
        let r = one.rejected;
        assert!(
            one.fit.len() > geom.len() / 2 && r.saturated > 0 && r.low_dop > 0,
            "{name}: {} used of {}, {r:?}",
            one.fit.len(),
            geom.len()
        );
        assert!(one.fit.cluster_starts.len() > 10, "{name}");
    }
}

/// The sky mask's two stages on the measurement's two halves on two threads take out what
/// they take out on one, bit for bit, under broken cloud, with the readout upright and
/// mirrored (the first half's units then in the lower band of the grid).
#[test]
fn the_sky_mask_on_two_threads_masks_what_one_thread_does_bit_for_bit() {
    use crate::engine::{Engine, EngineConfig, FrameContext};
    use crate::geometry::coordinates::C64;
    use crate::sim::{render, Camera, CloudField, Scene, SkyConditions};
    use crate::sky::{ModelField, SunPos};
    let mut cam = Camera::phx050s(4);
    cam.render_limit_deg = 50.0;
    let scene = Scene {
        conditions: SkyConditions {
            clouds: Some(CloudField::new(21, 0.5, 12.0, 6.0)),
            ..Default::default()
        },
        ..Scene::default()
    };
    let img = render(&scene, &cam, 5).unwrap();
    let frame = img.as_frame().unwrap();
    let s = cam.sensor;
    let cfg = EngineConfig {
        sensor: s,
        fov_deg: 88.0,
        ..EngineConfig::default()
    };
    let mut engine = Engine::new(cfg.clone(), None).unwrap();
    let ctx = FrameContext {
        sun: Some(scene.sun),
        ..FrameContext::default()
    };
    engine.process(&frame, &ctx);
    let p = engine.last_fit().expect("a fit under 50 % cloud");
    let field = ModelField::new(cfg.solver.model, SunPos::new(p.chi, p.beta), p.atmos);
    let shape = |x: f64, y: f64| field.modulus(C64::new(x, y));
    let mirrored = Readout {
        reverse_y: true,
        ..Readout::full(s.width, s.height)
    };
    let mut two = Measurement::with_helper(0, Helper::new());
    for (name, readout) in [("upright", None), ("mirrored", Some(&mirrored))] {
        let geom =
            UnitGeometry::build_with_readout(&s.lens, s.width, s.height, 88.0, None, readout)
                .unwrap();
        assert!(geom.split.is_some(), "{name}");
        let mut one = Measurement::with_capacity(geom.len());
        let (filter, noise) = (cfg.filter, cfg.noise);
        // Twice: the second frame reuses the buffers the first left.
        for _ in 0..2 {
            measure(&frame, &geom, &s.layout, &filter, &noise, &mut one);
            measure(&frame, &geom, &s.layout, &filter, &noise, &mut two);
            assert!(neighbourhood::Bands::of(&two, &geom).1.is_some(), "{name}");
            assert!(neighbourhood::Bands::of(&one, &geom).1.is_none(), "{name}");
            apply_sky_mask(&mut one, &geom, &cfg.sky_mask);
            apply_sky_mask(&mut two, &geom, &cfg.sky_mask);
            assert!(contents(&one) == contents(&two), "{name}");
            let a = apply_polarization_mask(&mut one, &geom, &shape, &cfg.sky_mask);
            let b = apply_polarization_mask(&mut two, &geom, &shape, &cfg.sky_mask);
            assert_eq!(a, b, "{name}");
            assert!(contents(&one) == contents(&two), "{name}");
            assert_eq!(one.used_unit, two.used_unit, "{name}");
            // Both stages had something to take out.
            let r = one.rejected;
            assert!(r.cloud > one.fit.len() / 20 && a > 0, "{name}: {r:?}, {a}");
        }
    }
}
