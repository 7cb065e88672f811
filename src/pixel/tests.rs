//! Tests of the pixel formats: names and PFNC codes, the exact bytes of every packing, round trips
//! of every format, unit values of a known mosaic and the refusals of bad geometry and values.

use super::*;

/// 4×4 pattern with odd 12-bit values.
const V12: [u16; 16] = [
    0xABC, 0x123, 4095, 0, //
    0x001, 0x800, 0xFFE, 0x7FF, //
    0x0F0, 0x00F, 0xF00, 0x555, //
    0xAAA, 0x321, 0xCBA, 0x999,
];

#[test]
fn names_round_trip_and_aliases() {
    for f in PixelFormat::ALL {
        assert_eq!(PixelFormat::from_name(f.name()), Ok(f));
        assert_eq!(
            PixelFormat::from_name(&format!("Polarize{}", f.name())),
            Ok(f)
        );
        assert_eq!(f.name().parse::<PixelFormat>(), Ok(f));
        assert_eq!(f.to_string(), f.name());
    }
}

#[test]
fn unknown_name_lists_accepted() {
    let err = PixelFormat::from_name("mono8").unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("\"mono8\""), "{msg}");
    assert!(msg.contains("PolarizeMono12Packed"), "{msg}");
    assert!(PixelFormat::from_name("Mono12P").is_err());
    assert!(PixelFormat::from_name(" Mono8").is_err());
    assert!(PixelFormat::from_name("").is_err());
}

#[test]
fn pfnc_codes() {
    assert_eq!(PixelFormat::Mono8.pfnc(), 0x0108_0001);
    assert_eq!(PixelFormat::Mono12.pfnc(), 0x0110_0005);
    assert_eq!(PixelFormat::Mono12p.pfnc(), 0x010C_0047);
    assert_eq!(PixelFormat::Mono12Packed.pfnc(), 0x010C_0006);
    assert_eq!(PixelFormat::Mono16.pfnc(), 0x0110_0007);
    for f in PixelFormat::ALL {
        assert_eq!(PixelFormat::from_pfnc(f.pfnc()), Some(f));
    }
    assert_eq!(PixelFormat::from_pfnc(0), None);
    // LUCID's vendor codes (Arena headers) decode as the same raw mosaic.
    let lucid = [
        (0x8108_0001, PixelFormat::Mono8, "PolarizeMono8"),
        (0x810C_0047, PixelFormat::Mono12p, "PolarizeMono12p"),
        (
            0x810C_0006,
            PixelFormat::Mono12Packed,
            "PolarizeMono12Packed",
        ),
        (0x8110_0008, PixelFormat::Mono12, "PolarizeMono12"),
        (0x8110_0007, PixelFormat::Mono16, "PolarizeMono16"),
    ];
    for (code, f, name) in lucid {
        assert_eq!(PixelFormat::from_pfnc(code), Some(f), "{code:#x}");
        assert_eq!(f.lucid_pfnc(), code);
        assert_eq!(f.lucid_name(), name);
        assert_eq!(PixelFormat::from_name(name), Ok(f));
    }
    // A vendor code that is not one of them (LUCID's processed formats use such codes).
    assert_eq!(PixelFormat::from_pfnc(0x8108_0002), None);
    assert_eq!(PixelFormat::from_pfnc(0x8000_0000), None);
}

#[test]
fn processed_polarization_formats_are_refused_by_name() {
    for name in [
        "PolarizedAngles_0d_45d_90d_135d_Mono8",
        "PolarizedDolpAolp_Mono8",
        "PolarizedStokes_S0_S1_S2_S3_Mono12p",
        "PolarizedDolp_Mono8",
    ] {
        let err = PixelFormat::from_name(name).unwrap_err();
        assert!(
            matches!(err, PixelError::ProcessedFormat { .. }),
            "{name}: {err:?}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains(name) && msg.contains("not the raw mosaic"),
            "{msg}"
        );
        assert!(msg.contains("PolarizeMono8"), "{msg}");
    }
}

#[test]
fn bits_and_max() {
    let got: Vec<(u32, u16)> = PixelFormat::ALL
        .iter()
        .map(|f| (f.bits(), f.max_value()))
        .collect();
    assert_eq!(
        got,
        vec![(8, 255), (12, 4095), (12, 4095), (12, 4095), (16, 65535)]
    );
}

#[test]
fn buffer_len_values() {
    assert_eq!(PixelFormat::Mono8.buffer_len(2448, 2048), Ok(5_013_504));
    assert_eq!(PixelFormat::Mono12.buffer_len(2448, 2048), Ok(10_027_008));
    assert_eq!(PixelFormat::Mono16.buffer_len(2448, 2048), Ok(10_027_008));
    assert_eq!(PixelFormat::Mono12p.buffer_len(2448, 2048), Ok(7_520_256));
    assert_eq!(
        PixelFormat::Mono12Packed.buffer_len(2448, 2048),
        Ok(7_520_256)
    );
    assert_eq!(PixelFormat::Mono8.buffer_len(3, 3), Ok(9));
    assert_eq!(
        PixelFormat::Mono12p.buffer_len(3, 2),
        Err(PixelError::OddPackedWidth {
            format: PixelFormat::Mono12p,
            width: 3
        })
    );
    assert_eq!(PixelFormat::Mono12Packed.buffer_len(0, 0), Ok(0));
}

#[test]
fn new_refuses_bad_geometry_and_length() {
    let buf = [0u8; 64];
    assert_eq!(
        RawFrame::new(0, 2, PixelFormat::Mono8, &buf[..0]),
        Err(PixelError::ZeroSize {
            width: 0,
            height: 2
        })
    );
    assert_eq!(
        RawFrame::new(3, 2, PixelFormat::Mono8, &buf[..6]),
        Err(PixelError::OddDimensions {
            width: 3,
            height: 2
        })
    );
    assert_eq!(
        RawFrame::new(2, 3, PixelFormat::Mono8, &buf[..6]),
        Err(PixelError::OddDimensions {
            width: 2,
            height: 3
        })
    );
    let err = RawFrame::new(4, 2, PixelFormat::Mono12p, &buf[..13]).unwrap_err();
    assert_eq!(
        err,
        PixelError::DataLength {
            format: PixelFormat::Mono12p,
            width: 4,
            height: 2,
            expected: 12,
            actual: 13
        }
    );
    assert_eq!(
        err.to_string(),
        "Mono12p frame 4x2 needs 12 bytes, but the buffer has 13"
    );
    let f = RawFrame::new(4, 2, PixelFormat::Mono16, &buf[..16]).unwrap();
    assert_eq!(
        (f.width(), f.height(), f.unit_cols(), f.unit_rows()),
        (4, 2, 2, 1)
    );
    assert_eq!(f.format(), PixelFormat::Mono16);
    assert_eq!(f.data().len(), 16);
}

#[test]
fn mono12p_exact_bytes() {
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono12p, &[0xABC, 0x123, 4095, 0]).unwrap();
    // p0=0xABC, p1=0x123: b0=0xBC, b1=0xA | 0x3<<4 = 0x3A, b2=0x12
    // p0=0xFFF, p1=0x000: b0=0xFF, b1=0x0F, b2=0x00
    assert_eq!(img.data, vec![0xBC, 0x3A, 0x12, 0xFF, 0x0F, 0x00]);
    let f = img.as_frame().unwrap();
    assert_eq!(f.to_u16(), vec![0xABC, 0x123, 4095, 0]);
    assert_eq!(f.unit(0, 0), [0xABC, 0x123, 4095, 0]);
}

#[test]
fn mono12packed_exact_bytes() {
    let img =
        RawImage::from_u16(2, 2, PixelFormat::Mono12Packed, &[0xABC, 0x123, 4095, 0]).unwrap();
    // p0=0xABC, p1=0x123: b0=0xAB, b1=0xC | 0x3<<4 = 0x3C, b2=0x12
    // p0=0xFFF, p1=0x000: b0=0xFF, b1=0x0F, b2=0x00
    assert_eq!(img.data, vec![0xAB, 0x3C, 0x12, 0xFF, 0x0F, 0x00]);
    let f = img.as_frame().unwrap();
    assert_eq!(f.to_u16(), vec![0xABC, 0x123, 4095, 0]);
    assert_eq!(f.unit(0, 0), [0xABC, 0x123, 4095, 0]);
}

#[test]
fn mono12_and_mono16_exact_bytes() {
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono12, &[0xABC, 0x123, 4095, 0]).unwrap();
    assert_eq!(img.data, vec![0xBC, 0x0A, 0x23, 0x01, 0xFF, 0x0F, 0, 0]);
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono16, &[0xABCD, 1, 65535, 0]).unwrap();
    assert_eq!(img.data, vec![0xCD, 0xAB, 1, 0, 0xFF, 0xFF, 0, 0]);
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono8, &[0xAB, 1, 255, 0]).unwrap();
    assert_eq!(img.data, vec![0xAB, 1, 255, 0]);
}

#[test]
fn round_trip_every_format() {
    for f in PixelFormat::ALL {
        let values: Vec<u16> = match f.bits() {
            8 => V12.iter().map(|v| v & 0xFF).collect(),
            12 => V12.to_vec(),
            _ => V12.iter().map(|v| v * 16 + 0xF).collect(),
        };
        let img = RawImage::from_u16(4, 4, f, &values).unwrap();
        assert_eq!(img.data.len(), f.buffer_len(4, 4).unwrap());
        let frame = img.as_frame().unwrap();
        assert_eq!(frame.to_u16(), values, "{f}");
        for y in 0..4 {
            for x in 0..4 {
                assert_eq!(frame.pixel(x, y), values[(y * 4 + x) as usize], "{f}");
            }
        }
        // Units in mosaic order.
        for r in 0..2u32 {
            for c in 0..2u32 {
                let at = |y: u32, x: u32| values[(y * 4 + x) as usize];
                let expect = [
                    at(2 * r, 2 * c),
                    at(2 * r, 2 * c + 1),
                    at(2 * r + 1, 2 * c),
                    at(2 * r + 1, 2 * c + 1),
                ];
                assert_eq!(frame.unit(r, c), expect, "{f} unit ({r},{c})");
                assert_eq!(frame.get_unit(r, c), Some(expect));
            }
        }
        assert_eq!(frame.get_unit(2, 0), None);
        assert_eq!(frame.get_unit(0, 2), None);
        assert_eq!(frame.get_pixel(4, 0), None);
        assert_eq!(frame.get_pixel(3, 3), Some(values[15]));
        assert_eq!(frame.check_values(), Ok(()));
    }
}

#[test]
fn unit_values_on_known_mosaic() {
    // Row 1 of unit row 1 checks the second-row offset for packed formats.
    let img = RawImage::from_u16(4, 4, PixelFormat::Mono12p, &V12).unwrap();
    let f = img.as_frame().unwrap();
    assert_eq!(f.unit(0, 0), [0xABC, 0x123, 0x001, 0x800]);
    assert_eq!(f.unit(0, 1), [4095, 0, 0xFFE, 0x7FF]);
    assert_eq!(f.unit(1, 0), [0x0F0, 0x00F, 0xAAA, 0x321]);
    assert_eq!(f.unit(1, 1), [0xF00, 0x555, 0xCBA, 0x999]);
}

#[test]
fn from_u16_refusals() {
    let err = RawImage::from_u16(2, 2, PixelFormat::Mono12p, &[0, 0, 0, 4096]).unwrap_err();
    assert_eq!(
        err,
        PixelError::ValueOutOfRange {
            x: 1,
            y: 1,
            value: 4096,
            format: PixelFormat::Mono12p,
            max: 4095
        }
    );
    assert_eq!(
        err.to_string(),
        "pixel (x=1, y=1) has value 4096, above the Mono12p maximum 4095"
    );
    assert!(matches!(
        RawImage::from_u16(2, 2, PixelFormat::Mono8, &[256, 0, 0, 0]),
        Err(PixelError::ValueOutOfRange { value: 256, .. })
    ));
    assert_eq!(
        RawImage::from_u16(2, 2, PixelFormat::Mono8, &[0, 0, 0]),
        Err(PixelError::ValueCount {
            width: 2,
            height: 2,
            expected: 4,
            actual: 3
        })
    );
    assert!(matches!(
        RawImage::from_u16(1, 2, PixelFormat::Mono8, &[0, 0]),
        Err(PixelError::OddDimensions { .. })
    ));
}

#[test]
fn check_values_finds_mono12_overflow() {
    let data = [0u8, 0, 0, 0, 0x00, 0x10, 0, 0]; // pixel 2 = 0x1000
    let f = RawFrame::new(2, 2, PixelFormat::Mono12, &data).unwrap();
    assert_eq!(
        f.check_values(),
        Err(PixelError::ValueOutOfRange {
            x: 0,
            y: 1,
            value: 0x1000,
            format: PixelFormat::Mono12,
            max: 4095
        })
    );
    // The same bytes as Mono16 are fine.
    let f = RawFrame::new(2, 2, PixelFormat::Mono16, &data).unwrap();
    assert_eq!(f.check_values(), Ok(()));
}

/// A generic visitor: sums every I0 code (last element of each unit).
struct SumI0;

impl UnitVisitor for SumI0 {
    type Output = u64;
    fn visit<R: UnitReader>(self, reader: R) -> u64 {
        let mut sum = 0u64;
        for r in 0..reader.unit_rows() {
            for c in 0..reader.unit_cols() {
                sum += u64::from(reader.unit(r, c)[3]);
            }
        }
        sum
    }
}

/// Generic helper over any reader, as a caller's kernel would be written.
fn first_unit<R: UnitReader>(reader: R) -> [u16; 4] {
    reader.unit(0, 0)
}

struct FirstUnit;

impl UnitVisitor for FirstUnit {
    type Output = [u16; 4];
    fn visit<R: UnitReader>(self, reader: R) -> [u16; 4] {
        first_unit(reader)
    }
}

#[test]
fn dispatch_is_generic_over_formats() {
    let i0_sum: u64 = [0x800u64, 0x7FF, 0x321, 0x999].iter().sum();
    for f in [
        PixelFormat::Mono12,
        PixelFormat::Mono12p,
        PixelFormat::Mono12Packed,
        PixelFormat::Mono16,
    ] {
        let img = RawImage::from_u16(4, 4, f, &V12).unwrap();
        let frame = img.as_frame().unwrap();
        assert_eq!(frame.dispatch(SumI0), i0_sum, "{f}");
        assert_eq!(frame.dispatch(FirstUnit), [0xABC, 0x123, 0x001, 0x800]);
    }
    let v8: Vec<u16> = V12.iter().map(|v| v & 0xFF).collect();
    let img = RawImage::from_u16(4, 4, PixelFormat::Mono8, &v8).unwrap();
    let frame = img.as_frame().unwrap();
    assert_eq!(frame.dispatch(SumI0), 0xFF + 0x21 + 0x99);
}

#[test]
#[should_panic(expected = "unit out of range")]
fn unit_out_of_range_panics_like_indexing() {
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono8, &[0; 4]).unwrap();
    let f = img.as_frame().unwrap();
    let _ = f.unit(1, 0);
}
