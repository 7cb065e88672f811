//! Tests of the lens models: known values, projection round trips of every model, the OpenCV
//! formulas, folds of distorted lenses, the ROI offset and the messages of bad intrinsics.

use super::*;

fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

fn dir_from(theta: f64, phi: f64) -> Vector3<f64> {
    Vector3::new(
        theta.sin() * phi.cos(),
        theta.sin() * phi.sin(),
        theta.cos(),
    )
}

fn fisheye_asym() -> Lens {
    Lens::Fisheye {
        fx: 515.0,
        fy: 528.0,
        cx: 1220.25,
        cy: 1030.75,
        k: [-0.01, 0.002, -0.0005, 0.00003],
    }
}

fn pinhole_asym() -> Lens {
    Lens::Pinhole {
        fx: 800.0,
        fy: 780.0,
        cx: 641.3,
        cy: 478.9,
        k1: -0.1,
        k2: 0.01,
        p1: 0.001,
        p2: -0.0005,
        k3: 0.0,
    }
}

/// Pixel → direction → pixel over a polar grid of normalised radii up to
/// θ_d(theta_max_deg); returns the worst pixel error.
fn pixel_round_trip(lens: &Lens, theta_max_deg: f64) -> f64 {
    let (fx, fy, cx, cy, k) = match *lens {
        Lens::Equidistant { f, cx, cy } => (f, f, cx, cy, [0.0; 4]),
        Lens::Fisheye { fx, fy, cx, cy, k } => (fx, fy, cx, cy, k),
        Lens::Pinhole { .. } => unreachable!("fisheye helper"),
    };
    let tmax = theta_max_deg.to_radians();
    let td_max = tmax * kb_poly(&k, tmax * tmax);
    let mut worst = 0.0_f64;
    for i in 0..=60 {
        let td = td_max * f64::from(i) / 60.0;
        for j in 0..72 {
            let phi = 2.0 * PI * f64::from(j) / 72.0 + 0.013;
            let u = cx + fx * td * phi.cos();
            let v = cy + fy * td * phi.sin();
            let d = lens.unproject(u, v).unwrap();
            assert!((d.norm() - 1.0).abs() < 1e-14);
            let (u2, v2) = lens.project(&d).unwrap();
            worst = worst.max((u2 - u).hypot(v2 - v));
        }
    }
    worst
}

/// Direction → pixel → direction for θ up to theta_max_deg; worst angle.
fn direction_round_trip(lens: &Lens, theta_max_deg: f64) -> f64 {
    let mut worst = 0.0_f64;
    for i in 0..=90 {
        let theta = theta_max_deg.to_radians() * f64::from(i) / 90.0;
        for j in 0..36 {
            let d = dir_from(theta, 2.0 * PI * f64::from(j) / 36.0 + 0.07);
            let (u, v) = lens.project(&d).unwrap();
            let d2 = lens.unproject(u, v).unwrap();
            worst = worst.max(angle_between(&d, &d2));
        }
    }
    worst
}

#[test]
fn default_lens_focal_length() {
    let Lens::Equidistant { f, cx, cy } = Lens::default_phx050s_fe185() else {
        panic!("default lens must be equidistant");
    };
    assert!((f - 521.739_130_434_782_6).abs() < 1e-9);
    assert_eq!((cx, cy), (1223.5, 1023.5));
}

#[test]
fn equidistant_zenith_and_40_degrees() {
    let lens = Lens::default_phx050s_fe185();
    let f = 1.8e-3 / 3.45e-6;
    let (u, v) = lens.project(&Vector3::z()).unwrap();
    assert_eq!((u, v), (1223.5, 1023.5));
    let t = 40f64.to_radians();
    let (u, v) = lens.project(&Vector3::new(t.sin(), 0.0, t.cos())).unwrap();
    assert!((u - (1223.5 + f * 0.698_131_700_797_731_8)).abs() < 1e-9);
    assert!((v - 1023.5).abs() < 1e-9);
    // θ beyond 90° still projects outward.
    let t = 92f64.to_radians();
    let (u, _) = lens.project(&Vector3::new(0.0, t.sin(), t.cos())).unwrap();
    assert_eq!(u, 1223.5);
    let (_, v) = lens.project(&Vector3::new(0.0, t.sin(), t.cos())).unwrap();
    assert!((v - (1023.5 + f * t)).abs() < 1e-9);
}

#[test]
fn equidistant_worked_sun_examples() {
    let lens = Lens::default_phx050s_fe185();
    let cases = [
        ((-0.86603, 0.0, 0.5), (677.1, 1023.5)),
        ((-0.75, -0.43301, 0.5), (750.3, 750.3)),
        ((0.56486, 0.09960, 0.81915), (1537.4, 1078.8)),
    ];
    for ((x, y, z), (eu, ev)) in cases {
        let (u, v) = lens.project(&Vector3::new(x, y, z)).unwrap();
        assert!((u - eu).abs() <= 0.1, "u = {u}, expected {eu}");
        assert!((v - ev).abs() <= 0.1, "v = {v}, expected {ev}");
    }
}

#[test]
fn equidistant_round_trips() {
    let lens = Lens::default_phx050s_fe185();
    assert!(pixel_round_trip(&lens, 92.5) <= 1e-6);
    assert!(direction_round_trip(&lens, 92.5) <= 1e-9);
    // Beyond 180° there is no inverse.
    let err = lens.unproject(1223.5 + 521.74 * 3.2, 1023.5).unwrap_err();
    assert!(matches!(err, OpticsError::NoInverse { .. }), "{err}");
}

#[test]
fn fisheye_round_trips_asymmetric_with_distortion() {
    let lens = fisheye_asym();
    let px = pixel_round_trip(&lens, 92.0);
    assert!(px <= 1e-6, "pixel round trip {px}");
    let ang = direction_round_trip(&lens, 92.0);
    assert!(ang <= 1e-9, "direction round trip {ang}");
    assert!(!lens.is_rotationally_symmetric());
}

#[test]
fn fisheye_rectangular_grid_round_trip() {
    // Every raw pixel (on a coarse grid) of the sensor inside θ ≤ 92°.
    let lens = fisheye_asym();
    let t = 92f64.to_radians();
    let td_max =
        t * (1.0 - 0.01 * t * t + 0.002 * t.powi(4) - 0.0005 * t.powi(6) + 0.00003 * t.powi(8));
    let mut worst = 0.0_f64;
    let mut n = 0;
    for v in (0..2048).step_by(7) {
        for u in (0..2448).step_by(7) {
            let (u, v) = (f64::from(u), f64::from(v));
            let x = (u - 1220.25) / 515.0;
            let y = (v - 1030.75) / 528.0;
            if x.hypot(y) > td_max {
                continue;
            }
            let d = lens.unproject(u, v).unwrap();
            let (u2, v2) = lens.project(&d).unwrap();
            worst = worst.max((u2 - u).hypot(v2 - v));
            n += 1;
        }
    }
    assert!(n > 40_000, "{n}");
    assert!(worst <= 1e-6, "{worst}");
}

#[test]
fn fisheye_with_zero_k_equals_equidistant() {
    let f = 521.739_130_434_782_6;
    let eq = Lens::Equidistant {
        f,
        cx: 1223.5,
        cy: 1023.5,
    };
    let kb = Lens::Fisheye {
        fx: f,
        fy: f,
        cx: 1223.5,
        cy: 1023.5,
        k: [0.0; 4],
    };
    assert!(kb.is_rotationally_symmetric());
    for i in 0..=46 {
        let theta = (2.0 * f64::from(i)).to_radians();
        let d = dir_from(theta, 0.3 + f64::from(i));
        let (u1, v1) = eq.project(&d).unwrap();
        let (u2, v2) = kb.project(&d).unwrap();
        assert!((u1 - u2).abs() < 1e-9 && (v1 - v2).abs() < 1e-9);
        let a = eq.unproject(u1, v1).unwrap();
        let b = kb.unproject(u1, v1).unwrap();
        assert!(angle_between(&a, &b) < 1e-12);
    }
}

#[test]
fn fisheye_fold_is_rejected() {
    // dθ_d/dθ = 1 - 0.6 θ² vanishes at θ = sqrt(1/0.6) = 1.290994 rad.
    let lens = Lens::Fisheye {
        fx: 500.0,
        fy: 500.0,
        cx: 1000.0,
        cy: 1000.0,
        k: [-0.2, 0.0, 0.0, 0.0],
    };
    let model = lens.prepare().unwrap();
    assert!((model.limit - (1.0f64 / 0.6).sqrt()).abs() < 1e-12);
    assert!(lens.project(&dir_from(70f64.to_radians(), 0.4)).is_some());
    assert!(lens.project(&dir_from(80f64.to_radians(), 0.4)).is_none());
    // θ_d,max = θ(1 - 0.2θ²) at θ_max = 0.860663.
    let err = lens.unproject(1000.0 + 500.0 * 0.87, 1000.0).unwrap_err();
    match err {
        OpticsError::NoInverse {
            theta_d,
            theta_d_max,
            ..
        } => {
            assert!((theta_d - 0.87).abs() < 1e-12);
            assert!((theta_d_max - 0.860_662_965_823_870_2).abs() < 1e-9);
        }
        other => panic!("unexpected {other}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("fisheye polynomial has no inverse at θ_d = 0.87"));
    // Just inside the fold still round-trips.
    let d = lens.unproject(1000.0 + 500.0 * 0.8606, 1000.0).unwrap();
    let (u, _) = lens.project(&d).unwrap();
    assert!((u - (1000.0 + 500.0 * 0.8606)).abs() < 1e-6);
}

#[test]
fn fold_search_finds_narrow_dip() {
    // dθ_d/dθ = ((t - 2)² - 1e-8) / (4 - 1e-8) with t = θ²: it dips below
    // zero only for t in 2 ± 1e-4 (a θ-window of 7e-5 rad).
    let e = 1e-8;
    let k = [-4.0 / (3.0 * (4.0 - e)), 1.0 / (5.0 * (4.0 - e)), 0.0, 0.0];
    let theta_max = kb_theta_max(&k);
    assert!(
        (theta_max - (2.0f64 - 1e-4).sqrt()).abs() < 1e-9,
        "{theta_max}"
    );
    // Pinhole: 1 + 3k1 s + 5k2 s² + 7k3 s³ = (1 - s)³ + 0.001 s³ first
    // vanishes where 1 - s = -0.1 s, i.e. s = 1 / 0.9.
    let r_max = pinhole_r_max(-1.0, 0.6, -(1.0 - 0.001) / 7.0);
    assert!((r_max - (1.0f64 / 0.9).sqrt()).abs() < 1e-9, "{r_max}");
    assert_eq!(pinhole_r_max(-0.1, 0.01, 0.0), f64::INFINITY);
    assert_eq!(kb_theta_max(&[0.01, -0.001, 0.0, 0.0]), PI);
}

#[test]
fn pinhole_round_trips() {
    let lens = pinhole_asym();
    assert!(!lens.is_rotationally_symmetric());
    let mut worst = 0.0_f64;
    for v in (0..960).step_by(5) {
        for u in (0..1280).step_by(5) {
            let (u, v) = (f64::from(u) + 0.25, f64::from(v) + 0.75);
            let d = lens.unproject(u, v).unwrap();
            let (u2, v2) = lens.project(&d).unwrap();
            worst = worst.max((u2 - u).hypot(v2 - v));
        }
    }
    assert!(worst <= 1e-6, "pixel round trip {worst}");
    let ang = direction_round_trip(&lens, 50.0);
    assert!(ang <= 1e-9, "direction round trip {ang}");
}

#[test]
fn pinhole_matches_opencv_formula() {
    let lens = pinhole_asym();
    let d = Vector3::new(0.3, -0.2, 1.0);
    let (x, y) = (0.3, -0.2);
    let r2: f64 = 0.13;
    let rad = 1.0 - 0.1 * r2 + 0.01 * r2 * r2;
    let xd = x * rad + 2.0 * 0.001 * x * y + -0.0005 * (r2 + 2.0 * x * x);
    let yd = y * rad + 0.001 * (r2 + 2.0 * y * y) + 2.0 * -0.0005 * x * y;
    let (u, v) = lens.project(&(d * 3.0)).unwrap();
    assert!((u - (800.0 * xd + 641.3)).abs() < 1e-9);
    assert!((v - (780.0 * yd + 478.9)).abs() < 1e-9);
}

#[test]
fn pinhole_rejects_behind_and_garbage() {
    let lens = pinhole_asym();
    assert_eq!(lens.project(&Vector3::new(0.1, 0.1, 0.0)), None);
    assert_eq!(lens.project(&Vector3::new(0.1, 0.1, -1.0)), None);
    assert_eq!(lens.project(&Vector3::new(f64::NAN, 0.0, 1.0)), None);
    assert!(matches!(
        lens.unproject(f64::NAN, 3.0),
        Err(OpticsError::NonFinitePixel { .. })
    ));
    assert!(lens.unproject(1.0, f64::INFINITY).is_err());
    let fish = Lens::default_phx050s_fe185();
    assert_eq!(fish.project(&Vector3::zeros()), None);
    assert_eq!(fish.project(&Vector3::new(0.0, 0.0, -1.0)), None);
    assert!(fish.unproject(f64::NAN, f64::NAN).is_err());
}

#[test]
fn pinhole_fold() {
    // d(r·radial)/dr = 1 - 0.9 r² vanishes at r = 1.054093.
    let lens = Lens::Pinhole {
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
        k1: -0.3,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };
    assert!(lens.is_rotationally_symmetric());
    let model = lens.prepare().unwrap();
    assert!((model.limit - (1.0f64 / 0.9).sqrt()).abs() < 1e-12);
    assert!(lens.project(&Vector3::new(1.0, 0.0, 1.0)).is_some());
    assert!(lens.project(&Vector3::new(1.1, 0.0, 1.0)).is_none());
    // r_d,max = 1.054093·(1 - 0.3·1.111111) = 0.702728: beyond has no solution.
    let err = lens.unproject(320.0 + 500.0 * 0.71, 240.0).unwrap_err();
    match err {
        OpticsError::PinholeFolded { r_d, r_d_max, .. } => {
            assert!((r_d - 0.71).abs() < 1e-12);
            assert!((r_d_max - 2.0 / 3.0 * (1.0f64 / 0.9).sqrt()).abs() < 1e-9);
        }
        other => panic!("unexpected {other}"),
    }
    // With tangential terms the fold is not a circle: Newton reports failure.
    let tangential = Lens::Pinhole {
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
        k1: -0.3,
        k2: 0.0,
        p1: 1e-4,
        p2: 0.0,
        k3: 0.0,
    };
    assert!(matches!(
        tangential.unproject(320.0 + 500.0 * 0.8, 240.0),
        Err(OpticsError::NotConverged { .. })
    ));
    let d = lens.unproject(320.0 + 500.0 * 0.70, 240.0).unwrap();
    let (u, _) = lens.project(&d).unwrap();
    assert!((u - 670.0).abs() < 1e-6);
}

#[test]
fn roi_offset() {
    let (ox, oy) = (424.0, 312.0);
    for lens in [
        Lens::default_phx050s_fe185(),
        fisheye_asym(),
        pinhole_asym(),
    ] {
        let roi = lens.for_roi(ox, oy);
        assert_eq!(roi, lens.with_principal_offset(-ox, -oy));
        let (cx, cy) = lens.principal_point();
        assert_eq!(roi.principal_point(), (cx - ox, cy - oy));
        for d in [
            Vector3::new(0.2, -0.1, 0.9),
            Vector3::new(-0.5, 0.3, 0.7),
            Vector3::z(),
        ] {
            let (u, v) = lens.project(&d).unwrap();
            let (ur, vr) = roi.project(&d).unwrap();
            assert!((ur - (u - ox)).abs() < 1e-9 && (vr - (v - oy)).abs() < 1e-9);
            let back = roi.unproject(ur, vr).unwrap();
            assert!(angle_between(&back, &d.normalize()) < 1e-9);
        }
    }
}

#[test]
fn validate_messages() {
    let bad = Lens::Pinhole {
        fx: -3.0,
        fy: 1.0,
        cx: 0.0,
        cy: 0.0,
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };
    let err = bad.validate().unwrap_err();
    assert_eq!(
        err.to_string(),
        "lens parameter fx = -3 must be a positive finite number"
    );
    assert_eq!(bad.project(&Vector3::z()), None);
    assert!(bad.unproject(1.0, 1.0).is_err());
    let bad = Lens::Fisheye {
        fx: 1.0,
        fy: 1.0,
        cx: 0.0,
        cy: 0.0,
        k: [0.0, 0.0, f64::NAN, 0.0],
    };
    assert_eq!(
        bad.validate().unwrap_err().to_string(),
        "lens parameter k[2] = NaN must be a finite number"
    );
    let bad = Lens::Equidistant {
        f: 0.0,
        cx: 0.0,
        cy: 0.0,
    };
    assert_eq!(
        bad.validate().unwrap_err().to_string(),
        "lens parameter f = 0 must be a positive finite number"
    );
    assert_eq!(Lens::default_phx050s_fe185().validate(), Ok(()));
    assert_eq!(fisheye_asym().validate(), Ok(()));
    assert_eq!(pinhole_asym().validate(), Ok(()));
}
