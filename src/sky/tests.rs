use super::*;
use crate::geometry::angles::wrap_axial;
use crate::geometry::coordinates::{stereo, sun_direction};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_direction(rng: &mut ChaCha8Rng, max_zenith: f64) -> Vector3<f64> {
    let th = rng.gen_range(0.0..max_zenith);
    let ph = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
    Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
}

fn aop_deg(model: ModelKind, sun: &SunPos, p: &AtmosParams, d: &Vector3<f64>) -> f64 {
    evaluate_direction(model, sun, p, d, 1.0)
        .expect("not the nadir")
        .aop
        .to_degrees()
        .rem_euclid(180.0)
}

#[test]
fn berry_with_a_zero_is_rayleigh_everywhere() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut worst: f64 = 0.0;
    for _ in 0..20_000 {
        let s = random_direction(&mut rng, 1.55);
        let d = random_direction(&mut rng, 1.6);
        if d.dot(&s) > 0.999_999 || d.dot(&s) < -0.999_999 {
            continue;
        }
        let sun = SunPos::from_direction(&s);
        let w = berry_field(&sun, &AtmosParams::RAYLEIGH, stereo(&d).unwrap());
        let (ray, ray_dop) = rayleigh_aop_dop(&d, &s);
        let err = wrap_axial(w.arg() * 0.5 - ray);
        worst = worst.max(err.abs());
        // Berry's normalisation makes |w| = sin²γ for A = 0.
        let cos_g = d.dot(&s);
        assert!((w.norm() - (1.0 - cos_g * cos_g)).abs() < 1e-9);
        assert!(ray_dop <= 1.0 + 1e-12);
    }
    assert!(worst < 1e-10, "worst AOP difference {worst:e} rad");
}

#[test]
fn worked_examples_of_design_section_9() {
    let d40 = Vector3::new(40f64.to_radians().sin(), 0.0, 40f64.to_radians().cos());
    let zenith = Vector3::z();
    let rows = [
        // α☉, β☉, H, zenith ψ_C, Rayleigh ψ_C at 40°, improved Berry ψ_C at 40°
        (90.0, 30.0, 0.0, 90.0, 90.000, 90.000),
        (90.0, 30.0, 30.0, 120.0, 115.795, 112.877),
        (200.0, 55.0, 300.0, 100.0, 43.292, 11.322),
    ];
    let improved = AtmosParams {
        a: 0.2,
        k1: 1.5,
        k2: 1.5,
    };
    for (az, el, h, zen, ray40, ib40) in rows {
        let s = sun_direction(f64::to_radians(az - h), f64::to_radians(el));
        let sun = SunPos::from_direction(&s);
        for model in ModelKind::ALL {
            let z = aop_deg(model, &sun, &improved, &zenith);
            assert!((z - zen).abs() < 1e-9, "{model:?} zenith {z} vs {zen}");
        }
        let r = aop_deg(ModelKind::Rayleigh, &sun, &improved, &d40);
        assert!((r - ray40).abs() < 5e-4, "Rayleigh {r} vs {ray40}");
        let b = aop_deg(ModelKind::ImprovedBerry, &sun, &improved, &d40);
        assert!((b - ib40).abs() < 5e-4, "improved Berry {b} vs {ib40}");
    }
}

#[test]
fn improved_berry_with_unit_k_equals_berry() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..2000 {
        let sun = SunPos::from_direction(&random_direction(&mut rng, 1.5));
        let d = random_direction(&mut rng, 1.5);
        let a = rng.gen_range(0.0..0.6);
        let unit_k = AtmosParams {
            a,
            k1: 1.0,
            k2: 1.0,
        };
        let other_k = AtmosParams {
            a,
            k1: 1.7,
            k2: 0.6,
        };
        let ib = evaluate_direction(ModelKind::ImprovedBerry, &sun, &unit_k, &d, 1.0).unwrap();
        let b = evaluate_direction(ModelKind::Berry, &sun, &other_k, &d, 1.0).unwrap();
        assert!((ib.aop - b.aop).abs() < 1e-13 && (ib.dop - b.dop).abs() < 1e-13);
        // And the free k's do change the field.
        let ibk = evaluate_direction(ModelKind::ImprovedBerry, &sun, &other_k, &d, 1.0).unwrap();
        assert!(ibk.dop != b.dop);
    }
}

#[test]
fn turning_the_sun_turns_the_field() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let p = AtmosParams {
        a: 0.25,
        k1: 1.3,
        k2: 0.8,
    };
    for _ in 0..2000 {
        let sun = SunPos::new(rng.gen_range(-3.1..3.1), rng.gen_range(0.05..1.5));
        let gamma: f64 = rng.gen_range(-3.1..3.1);
        let d = random_direction(&mut rng, 1.5);
        let z = stereo(&d).unwrap();
        let turned_sun = SunPos::new(sun.chi + gamma, sun.elevation);
        let turned_z = z * C64::from_polar(1.0, gamma);
        for model in ModelKind::ALL {
            let a = evaluate(model, &sun, &p, z, 1.0);
            let b = evaluate(model, &turned_sun, &p, turned_z, 1.0);
            let err = wrap_axial(b.aop - a.aop - gamma);
            assert!(err.abs() < 1e-10, "{model:?}: field turned by {err} extra");
            assert!((a.dop - b.dop).abs() < 1e-10);
        }
    }
}

#[test]
fn neutral_points_are_unpolarised_and_two_arctan_a_from_the_sun() {
    let p = AtmosParams {
        a: 0.3,
        k1: 1.2,
        k2: 0.9,
    };
    let sun = SunPos::new(0.7, 35f64.to_radians());
    let np = neutral_points(&sun, &p);
    let sun_dir = sun.direction();
    let zs = np.zetas(sun.chi);
    for (j, z) in zs.iter().enumerate() {
        let w = berry_field(&sun, &p, *z);
        assert!(w.norm() < 1e-12, "point {j} has |w| = {}", w.norm());
    }
    for z in &zs[..2] {
        let sep = crate::geometry::coordinates::inverse_stereo(*z)
            .dot(&sun_dir)
            .acos();
        assert!((sep - 2.0 * p.a.atan()).abs() < 1e-12);
    }
}

#[test]
fn field_is_continuous_when_a_neutral_point_crosses_the_zenith() {
    // A = 0.2 puts the upper neutral point at the zenith when ρ = A, i.e. β☉ = 90° − 2·atan(0.2).
    let p = AtmosParams {
        a: 0.2,
        k1: 1.0,
        k2: 1.0,
    };
    let beta_cross = std::f64::consts::FRAC_PI_2 - 2.0 * p.a.atan();
    let d = Vector3::new(0.3, 0.5, 0.81).normalize();
    let z = stereo(&d).unwrap();
    let below = SunPos::new(0.4, beta_cross - 1e-7);
    let above = SunPos::new(0.4, beta_cross + 1e-7);
    let a = berry_field(&below, &p, z);
    let b = berry_field(&above, &p, z);
    let jump = wrap_axial(0.5 * (b.arg() - a.arg()));
    assert!(jump.abs() < 1e-5, "this model jumps by {jump} rad");
    // The literal modulus form of DESIGN.md §3 jumps by 90° at the same instant.
    let literal = |sun: &SunPos| {
        let zs = neutral_points(sun, &p).zetas(sun.chi);
        let num = (z - zs[0]) * (z - zs[1]) * (z - zs[2]) * (z - zs[3]);
        -4.0 * C64::from_polar(1.0, -2.0 * sun.chi) * num
            / ((1.0 + z.norm_sqr()).powi(2) * (zs[0] - zs[2]).norm() * (zs[1] - zs[3]).norm())
    };
    let la = literal(&below);
    let lb = literal(&above);
    let literal_jump = wrap_axial(0.5 * (lb.arg() - la.arg()));
    assert!((literal_jump.abs() - std::f64::consts::FRAC_PI_2).abs() < 1e-4);
    // Away from the crossing both forms agree.
    let normal = SunPos::new(0.4, 30f64.to_radians());
    let diff = wrap_axial(0.5 * (literal(&normal).arg() - berry_field(&normal, &p, z).arg()));
    assert!(diff.abs() < 1e-12);
}

#[test]
fn zenith_e_vector_is_perpendicular_to_the_solar_meridian_for_a_low_sun() {
    for model in ModelKind::ALL {
        let sun = SunPos::new(1.0, 20f64.to_radians());
        let z = evaluate(
            model,
            &sun,
            &AtmosParams::default(),
            C64::new(0.0, 0.0),
            1.0,
        );
        assert!(wrap_axial(z.aop - 1.0 - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}

#[test]
fn modulus_is_the_fields_norm_and_the_literal_formulas_for_every_model() {
    let p = AtmosParams {
        a: 0.25,
        k1: 1.15,
        k2: 0.85,
    };
    let sun = SunPos::new(-2.1, 28f64.to_radians());
    let zs = neutral_points(&sun, &p).zetas(sun.chi);
    // DESIGN.md §3's literal form, whose modulus does not depend on the sign it flips.
    let literal = |z: C64| {
        let num = (z - zs[0]) * (z - zs[1]) * (z - zs[2]) * (z - zs[3]);
        num.norm() * 4.0
            / ((1.0 + z.norm_sqr()).powi(2) * (zs[0] - zs[2]).norm() * (zs[1] - zs[3]).norm())
    };
    let mut checked = 0;
    for model in ModelKind::ALL {
        let field = ModelField::new(model, sun, p);
        // A spiral over the upper hemisphere, and the neutral points themselves.
        let points = (0..400)
            .map(|i| {
                let t = f64::from(i) / 400.0;
                let d = Vector3::new(
                    (t * 60.0).cos() * t.sqrt(),
                    (t * 60.0).sin() * t.sqrt(),
                    (1.0 - t).sqrt(),
                );
                stereo(&d).unwrap()
            })
            .chain(zs[..2].iter().copied());
        for z in points {
            let d = crate::geometry::coordinates::inverse_stereo(z);
            let want = field.at(&d, z).norm();
            let got = field.modulus(z);
            assert!(
                (got - want).abs() <= 1e-12 * want.max(1.0),
                "{model:?} at {z}: {got} against {want}"
            );
            if model == ModelKind::ImprovedBerry {
                assert!(
                    (got - literal(z)).abs() <= 1e-12,
                    "{z}: {got} against {}",
                    literal(z)
                );
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 3 * 402);
}
