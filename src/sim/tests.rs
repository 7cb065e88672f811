use super::*;
use crate::stokes::Stokes;

#[test]
fn zenith_unit_carries_the_expected_polarization() {
    // DESIGN.md §9 row 2: α☉ 90°, β☉ 30°, H 30° → zenith ψ_pol = 60°.
    let scene = Scene {
        sun: SunAngles {
            azimuth_deg: 90.0,
            elevation_deg: 30.0,
        },
        heading_deg: 30.0,
        model: ModelKind::Rayleigh,
        ..Scene::default()
    };
    let mut cam = Camera::phx050s(4);
    cam.full_well_e = 0.0;
    cam.format = PixelFormat::Mono16;
    let img = render(&scene, &cam, 1).unwrap();
    let frame = img.as_frame().unwrap();
    let (cx, cy) = cam.sensor.lens.principal_point();
    let (row, col) = (
        ((cy - 0.5) / 2.0).round() as u32,
        ((cx - 0.5) / 2.0).round() as u32,
    );
    let quad = frame.unit(row, col);
    let ch = cam.sensor.layout.to_channels(quad.map(f64::from));
    let s = Stokes::from_intensities(ch);
    let psi_pol = s.aop().to_degrees().rem_euclid(180.0);
    assert!((psi_pol - 60.0).abs() < 0.5, "zenith ψ_pol {psi_pol}");
}

#[test]
fn rendering_is_deterministic_and_the_sun_saturates() {
    let cam = Camera::phx050s(8);
    let scene = Scene {
        sun: SunAngles {
            azimuth_deg: 10.0,
            elevation_deg: 60.0,
        },
        ..Scene::default()
    };
    let a = render(&scene, &cam, 5).unwrap();
    let b = render(&scene, &cam, 5).unwrap();
    let c = render(&scene, &cam, 6).unwrap();
    assert_eq!(a.data, b.data);
    assert_ne!(a.data, c.data);
    let saturated = a.data.iter().filter(|&&v| v == 255).count();
    assert!(saturated > 0, "the circumsolar sky should clip");
}

#[test]
fn random_errors_stay_inside_the_bounds_and_depend_on_the_unit() {
    let b = ErrorBounds::PAPER;
    let e1 = random_unit_errors(3, 10, 20, &b);
    let e2 = random_unit_errors(3, 10, 21, &b);
    assert_ne!(e1, e2);
    assert_eq!(e1, random_unit_errors(3, 10, 20, &b));
    for r in 0..50 {
        for c in 0..50 {
            random_unit_errors(9, r, c, &b).check(&b).unwrap();
        }
    }
}

#[test]
fn a_readout_laid_out_again_gives_back_the_sensor_image() {
    use crate::measure::{Readout, ReadoutError};
    let (w, h) = (24u32, 16u32);
    let values: Vec<u16> = (0..w * h).map(|n| (n % 4000 + 1) as u16).collect();
    for format in [
        PixelFormat::Mono8,
        PixelFormat::Mono16,
        PixelFormat::Mono12p,
    ] {
        let max = format.max_value();
        let v: Vec<u16> = values.iter().map(|&x| x.min(max)).collect();
        let sensor = RawImage::from_u16(w, h, format, &v).unwrap();
        let packed = format == PixelFormat::Mono12p;
        for (rx, ry) in [(false, false), (true, false), (false, true), (true, true)] {
            if packed && rx {
                continue; // read_out cannot mirror packed pairs
            }
            let readout = Readout {
                offset_x: 4,
                offset_y: 2,
                reverse_x: rx,
                reverse_y: ry,
                ..Readout::full(w, h)
            };
            let roi = read_out(&sensor, &readout, 16, 12).unwrap();
            // Back to the full, unmirrored sensor: the region matches, the rest is dark.
            let back = readout.relayout(&roi, &Readout::full(w, h)).unwrap();
            let (got, want) = (back.as_frame().unwrap(), sensor.as_frame().unwrap());
            let mut covered = 0;
            for y in 0..h {
                for x in 0..w {
                    let (fx, fy) = (
                        if rx { w - 1 - x } else { x },
                        if ry { h - 1 - y } else { y },
                    );
                    let inside = (4..20).contains(&fx) && (2..14).contains(&fy);
                    let expected = if inside { want.pixel(x, y) } else { 0 };
                    assert_eq!(got.pixel(x, y), expected, "{format} {rx} {ry} ({x}, {y})");
                    covered += usize::from(inside);
                }
            }
            assert_eq!(covered, 16 * 12);
            // Into a mirrored layout: the same as mirroring the full sensor image.
            let target = Readout {
                reverse_x: !packed,
                reverse_y: true,
                ..Readout::full(w, h)
            };
            let full = readout.relayout(&roi, &target).unwrap();
            let mirrored = read_out(&back, &target, w, h).unwrap();
            assert_eq!(full, mirrored, "{format} {rx} {ry}");
        }
    }
    // A region off the sensor and a target of another sensor are refused by name.
    let img = RawImage::from_u16(8, 8, PixelFormat::Mono8, &[1; 64]).unwrap();
    let off = Readout {
        offset_x: 20,
        ..Readout::full(24, 16)
    };
    let e = off.relayout(&img, &Readout::full(24, 16)).unwrap_err();
    assert!(matches!(e, ReadoutError::Roi { .. }), "{e}");
    assert!(
        e.to_string().contains("8×8 region of interest at +20+0"),
        "{e}"
    );
    let e = Readout::full(24, 16)
        .relayout(&img, &Readout::full(306, 256))
        .unwrap_err();
    assert!(e.to_string().contains("full 306×256 sensor"), "{e}");
}
