//! Tests of the frame files: round trips of every format and extension, the exact PGM bytes, bit
//! depths, and the refusal of truncated, colour, odd-sized, oversized and non-regular files, naming
//! the file.

use super::*;

const V12: [u16; 16] = [
    0xABC, 0x123, 4095, 0, //
    0x001, 0x800, 0xFFE, 0x7FF, //
    0x0F0, 0x00F, 0xF00, 0x555, //
    0xAAA, 0x321, 0xCBA, 0x999,
];

fn values_for(format: PixelFormat) -> Vec<u16> {
    match format.bits() {
        8 => V12.iter().map(|v| v & 0xFF).collect(),
        12 => V12.to_vec(),
        _ => V12.iter().map(|v| v * 16 + 0xF).collect(),
    }
}

fn dir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

#[test]
fn every_format_and_extension_round_trips() {
    let d = dir();
    for format in PixelFormat::ALL {
        let values = values_for(format);
        let img = RawImage::from_u16(4, 4, format, &values).unwrap();
        for ext in ["pgm", "png", "tif", "tiff", "PNG"] {
            let path = d.path().join(format!("{format}.{ext}"));
            save_frame(&path, &img).unwrap();
            // Loaded format: Mono8 stays; 12-bit → Mono12 (PGM declares it,
            // PNG/TIFF need bit_depth 12); Mono16 stays.
            let hint = (format.bits() == 12 && ext != "pgm").then_some(12);
            let back = load_frame(&path, hint).unwrap();
            let expect_format = match format.bits() {
                8 => PixelFormat::Mono8,
                12 => PixelFormat::Mono12,
                _ => PixelFormat::Mono16,
            };
            assert_eq!(back.format, expect_format, "{format} .{ext}");
            assert_eq!((back.width, back.height), (4, 4));
            assert_eq!(back.as_frame().unwrap().to_u16(), values, "{format} .{ext}");
            // Exact byte identity where no packing changes.
            if !format.is_packed() {
                assert_eq!(back, img, "{format} .{ext}");
            }
        }
    }
}

#[test]
fn pgm_bytes_are_exact() {
    let d = dir();
    let path = d.path().join("a.pgm");
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono12p, &[0xABC, 0x123, 4095, 0]).unwrap();
    save_frame(&path, &img).unwrap();
    let mut expect = b"P5\n2 2\n4095\n".to_vec();
    expect.extend_from_slice(&[0x0A, 0xBC, 0x01, 0x23, 0x0F, 0xFF, 0, 0]);
    assert_eq!(fs::read(&path).unwrap(), expect);

    let img = RawImage::from_u16(2, 2, PixelFormat::Mono8, &[1, 2, 3, 255]).unwrap();
    save_frame(&path, &img).unwrap();
    assert_eq!(fs::read(&path).unwrap(), b"P5\n2 2\n255\n\x01\x02\x03\xff");
}

#[test]
fn twelve_bit_pgm_stays_twelve_bit_and_is_not_rescaled() {
    let d = dir();
    let path = d.path().join("m12.pgm");
    let img = RawImage::from_u16(4, 4, PixelFormat::Mono12, &V12).unwrap();
    save_frame(&path, &img).unwrap();
    let back = load_frame(&path, None).unwrap();
    assert_eq!(back.format, PixelFormat::Mono12);
    assert_eq!(back.as_frame().unwrap().pixel(0, 0), 0xABC);
    // Asked for 16 bits, the same file is Mono16 with the same values.
    let back16 = load_frame(&path, Some(16)).unwrap();
    assert_eq!(back16.format, PixelFormat::Mono16);
    assert_eq!(back16.as_frame().unwrap().to_u16(), V12.to_vec());
}

#[test]
fn hand_written_pgms() {
    let d = dir();
    let path = d.path().join("h.pgm");
    // Comments, odd whitespace, maxval 1023 (kept as raw values, Mono16).
    let mut f = b"P5 # comment\n2\t# w\n 2\r\n1023\n".to_vec();
    f.extend_from_slice(&[0x03, 0xFF, 0, 1, 0, 2, 0, 3]);
    fs::write(&path, &f).unwrap();
    let img = load_frame(&path, None).unwrap();
    assert_eq!(img.format, PixelFormat::Mono16);
    assert_eq!(img.as_frame().unwrap().to_u16(), vec![1023, 1, 2, 3]);
    // Maxval 15, 8-bit samples kept as-is.
    fs::write(&path, b"P5\n2 2\n15\n\x0f\x00\x01\x02").unwrap();
    let img = load_frame(&path, None).unwrap();
    assert_eq!(img.format, PixelFormat::Mono8);
    assert_eq!(img.data, vec![15, 0, 1, 2]);
    // Trailing bytes (a second image) are ignored.
    fs::write(&path, b"P5\n2 2\n255\n\x01\x02\x03\x04P5\n").unwrap();
    assert_eq!(load_frame(&path, None).unwrap().data, vec![1, 2, 3, 4]);
}

#[test]
fn pgm_value_above_maxval_is_refused() {
    let d = dir();
    let path = d.path().join("over.pgm");
    let mut f = b"P5\n2 2\n4095\n".to_vec();
    f.extend_from_slice(&[0, 0, 0, 0, 0x10, 0x00, 0, 0]);
    fs::write(&path, &f).unwrap();
    let err = load_frame(&path, None).unwrap_err();
    assert!(matches!(
        err,
        FrameFileError::ValueTooLarge {
            x: 0,
            y: 1,
            value: 4096,
            max: 4095,
            ..
        }
    ));
    assert!(err.to_string().contains("over.pgm"), "{err}");
}

#[test]
fn bit_depth_12_checks_values() {
    let d = dir();
    let path = d.path().join("big.png");
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono16, &[1, 2, 3, 4096]).unwrap();
    save_frame(&path, &img).unwrap();
    assert_eq!(load_frame(&path, None).unwrap().format, PixelFormat::Mono16);
    let err = load_frame(&path, Some(12)).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.ends_with("big.png: pixel (x=1, y=1) has value 4096, above the 12-bit maximum 4095"),
        "{msg}"
    );
}

#[test]
fn bit_depth_mismatches_are_refused() {
    let d = dir();
    let p8 = d.path().join("8.png");
    let p16 = d.path().join("16.tif");
    save_frame(
        &p8,
        &RawImage::from_u16(2, 2, PixelFormat::Mono8, &[1, 2, 3, 4]).unwrap(),
    )
    .unwrap();
    save_frame(
        &p16,
        &RawImage::from_u16(2, 2, PixelFormat::Mono16, &[1, 2, 3, 4]).unwrap(),
    )
    .unwrap();
    assert!(matches!(
        load_frame(&p8, Some(12)),
        Err(FrameFileError::BitDepth { requested: 12, .. })
    ));
    assert!(matches!(
        load_frame(&p16, Some(8)),
        Err(FrameFileError::BitDepth { requested: 8, .. })
    ));
    assert!(matches!(
        load_frame(&p16, Some(10)),
        Err(FrameFileError::BitDepth { requested: 10, .. })
    ));
    assert_eq!(load_frame(&p8, Some(8)).unwrap().format, PixelFormat::Mono8);
    assert_eq!(
        load_frame(&p16, Some(12)).unwrap().format,
        PixelFormat::Mono12
    );
}

#[test]
fn decoder_chosen_by_content_not_extension() {
    let d = dir();
    let png = d.path().join("really_png.png");
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono16, &[1, 2, 3, 65535]).unwrap();
    save_frame(&png, &img).unwrap();
    let misnamed = d.path().join("misnamed.pgm");
    fs::copy(&png, &misnamed).unwrap();
    assert_eq!(load_frame(&misnamed, None).unwrap(), img);
}

#[test]
fn truncated_pgm_names_file() {
    let d = dir();
    let path = d.path().join("trunc.pgm");
    fs::write(&path, b"P5\n4 2\n255\n\x01\x02\x03").unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(msg.contains("trunc.pgm"), "{msg}");
    assert!(
        msg.contains("needs 8 bytes after the header, the file has 3"),
        "{msg}"
    );
    fs::write(&path, b"P5\n4 2\n").unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(msg.contains("trunc.pgm") && msg.contains("maxval"), "{msg}");
    fs::write(&path, b"P5\n4 x 255\n").unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(
        msg.contains("height \"x\" is not a decimal number"),
        "{msg}"
    );
}

#[test]
fn truncated_png_names_file() {
    let d = dir();
    let path = d.path().join("t.png");
    let img = RawImage::from_u16(8, 8, PixelFormat::Mono16, &[7; 64]).unwrap();
    save_frame(&path, &img).unwrap();
    let bytes = fs::read(&path).unwrap();
    fs::write(&path, &bytes[..bytes.len() - 20]).unwrap();
    let err = load_frame(&path, None).unwrap_err();
    assert!(
        matches!(err, FrameFileError::Corrupt { kind: "PNG", .. }),
        "{err}"
    );
    assert!(err.to_string().contains("t.png"));
}

#[test]
fn colour_png_is_refused() {
    let d = dir();
    let path = d.path().join("rgb.png");
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&[0u8; 12], 2, 2, ExtendedColorType::Rgb8)
        .unwrap();
    fs::write(&path, &out).unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(
        msg.ends_with(
            "rgb.png: colour image (Rgb8); a raw polarization mosaic is single-channel grayscale"
        ),
        "{msg}"
    );
}

#[test]
fn alpha_and_ppm_are_refused() {
    let d = dir();
    let path = d.path().join("la.png");
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&[0u8; 8], 2, 2, ExtendedColorType::La8)
        .unwrap();
    fs::write(&path, &out).unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(
        msg.contains("la.png: grayscale image with alpha (La8)"),
        "{msg}"
    );

    let path = d.path().join("c.ppm");
    fs::write(&path, b"P6\n2 2\n255\n............").unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(msg.contains("c.ppm: colour image (PPM)"), "{msg}");
}

#[test]
fn odd_size_image_is_refused() {
    let d = dir();
    let path = d.path().join("odd.pgm");
    fs::write(&path, b"P5\n3 2\n255\n\x01\x02\x03\x04\x05\x06").unwrap();
    let err = load_frame(&path, None).unwrap_err();
    assert!(matches!(
        err,
        FrameFileError::Pixel {
            source: PixelError::OddDimensions { .. },
            ..
        }
    ));
}

#[test]
fn garbage_is_refused() {
    let d = dir();
    let path = d.path().join("junk.png");
    fs::write(&path, b"\x00\x01garbage bytes").unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(
        msg.ends_with(
            "junk.png: not a binary PGM (P5), PNG or TIFF file (starts with bytes 00 01 67 61 72 62 61 67)"
        ),
        "{msg}"
    );
    // PNG signature followed by garbage.
    fs::write(&path, b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDRgarbage").unwrap();
    assert!(matches!(
        load_frame(&path, None),
        Err(FrameFileError::Corrupt { kind: "PNG", .. })
    ));
    // TIFF magic followed by garbage.
    fs::write(&path, b"II*\0garbage garbage").unwrap();
    assert!(load_frame(&path, None).is_err());
    // Empty file.
    fs::write(&path, b"").unwrap();
    let msg = load_frame(&path, None).unwrap_err().to_string();
    assert!(msg.contains("the file is empty"), "{msg}");
}

#[test]
fn missing_file_names_path() {
    let d = dir();
    let path = d.path().join("no_such_frame.png");
    let err = load_frame(&path, None).unwrap_err();
    assert!(matches!(err, FrameFileError::Read { .. }));
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(msg.contains("cannot read file"), "{msg}");
}

#[test]
fn save_refusals() {
    let d = dir();
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono8, &[1, 2, 3, 4]).unwrap();
    let msg = save_frame(&d.path().join("x.jpg"), &img)
        .unwrap_err()
        .to_string();
    assert!(
        msg.ends_with("x.jpg: unknown file extension \"jpg\"; accepted: .pgm, .png, .tif, .tiff"),
        "{msg}"
    );
    assert!(matches!(
        save_frame(&d.path().join("noext"), &img),
        Err(FrameFileError::UnknownExtension { .. })
    ));
    // Inconsistent in-memory image.
    let bad = RawImage {
        width: 2,
        height: 2,
        format: PixelFormat::Mono16,
        data: vec![0; 3],
    };
    assert!(matches!(
        save_frame(&d.path().join("b.png"), &bad),
        Err(FrameFileError::Pixel {
            source: PixelError::DataLength { .. },
            ..
        })
    ));
    // Mono12 container holding a 13-bit value.
    let bad12 = RawImage {
        width: 2,
        height: 2,
        format: PixelFormat::Mono12,
        data: vec![0, 0x10, 0, 0, 0, 0, 0, 0],
    };
    assert!(matches!(
        save_frame(&d.path().join("b.pgm"), &bad12),
        Err(FrameFileError::Pixel {
            source: PixelError::ValueOutOfRange { value: 4096, .. },
            ..
        })
    ));
    // Unwritable path.
    let err = save_frame(&d.path().join("no_dir").join("f.pgm"), &img).unwrap_err();
    assert!(matches!(err, FrameFileError::Write { .. }));
    assert!(err.to_string().contains("f.pgm"));
}

/// The reported inputs (`repro/`): frames whose headers claim 200000×200000 pixels.
fn repro(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/repro")
        .join(name)
}

#[test]
fn headers_claiming_huge_sizes_are_refused_before_decoding() {
    for (name, kind) in [("png_200k.png", "PNG"), ("tif_200k.tif", "TIFF")] {
        let path = repro(name);
        let msg = load_frame(&path, None).unwrap_err().to_string();
        assert!(msg.contains(kind) && msg.contains("16384"), "{msg}");
        let e = load_frame_with(
            &path,
            &LoadOptions {
                sensor: Some((2448, 2048)),
                ..LoadOptions::default()
            },
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                FrameFileError::Size {
                    width: 200_000,
                    height: 200_000,
                    ..
                }
            ) || matches!(e, FrameFileError::Unsupported { .. }),
            "{e}"
        );
    }
    // The same headers, written here: a PNG IHDR and a TIFF IFD claiming 200000².
    let d = dir();
    let png = d.path().join("huge.png");
    let mut ihdr = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
    ihdr.extend(200_000u32.to_be_bytes());
    ihdr.extend(200_000u32.to_be_bytes());
    ihdr.extend([16, 0, 0, 0, 0, 0, 0, 0, 0]);
    fs::write(&png, &ihdr).unwrap();
    let e = load_frame_with(
        &png,
        &LoadOptions {
            sensor: Some((2448, 2048)),
            ..LoadOptions::default()
        },
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: PNG frame is 200000×200000 raw pixels, inconsistent with the configured \
             sensor (2448×2048 raw pixels; see [sensor] width/height and [lens] in the \
             configuration)",
            png.display()
        )
    );
    // A PGM of 16384² 16-bit pixels is refused from its header for a smaller sensor,
    // though the file holds only the header.
    let pgm = d.path().join("big.pgm");
    fs::write(&pgm, b"P5\n16384 16384\n65535\n").unwrap();
    let e = load_frame_with(
        &pgm,
        &LoadOptions {
            sensor: Some((2448, 2048)),
            ..LoadOptions::default()
        },
    )
    .unwrap_err();
    assert!(matches!(e, FrameFileError::Size { kind: "PGM", .. }), "{e}");
    // Without a sensor it is within the limit, and refused for the missing raster.
    let e = load_frame(&pgm, None).unwrap_err();
    assert!(e.to_string().contains("needs 536870912 bytes"), "{e}");
    fs::write(&pgm, b"P5\n16386 2\n255\n").unwrap();
    assert!(matches!(
        load_frame(&pgm, None),
        Err(FrameFileError::TooLarge {
            width: 16386,
            max: 16384,
            ..
        })
    ));
}

#[test]
fn devices_are_refused_without_reading() {
    let e = load_frame(Path::new("/dev/zero"), None).unwrap_err();
    assert_eq!(
        e.to_string(),
        "/dev/zero: cannot read file: a character device, not a regular file"
    );
}

#[test]
fn bit_depth_errors_name_where_the_depth_came_from() {
    let d = dir();
    let path = d.path().join("a.png");
    let img = RawImage::from_u16(2, 2, PixelFormat::Mono16, &[1, 2, 3, 4]).unwrap();
    save_frame(&path, &img).unwrap();
    let e = load_frame_with(
        &path,
        &LoadOptions {
            bit_depth: Some(8),
            bit_depth_from: "[sensor] pixel_format = \"Mono8\"",
            sensor: None,
        },
    )
    .unwrap_err();
    assert!(
        e.to_string().ends_with(
            "bit depth 8 requested by [sensor] pixel_format = \"Mono8\", but the file \
             stores 16-bit samples"
        ),
        "{e}"
    );
}
