//! Raw polarization mosaics stored as single-channel grayscale image files
//! (binary PGM, PNG, TIFF).
//!
//! Values are stored and loaded as the raw sensor codes, never rescaled:
//! PGM is parsed here rather than by the `image` crate, because that crate
//! rescales samples to the full 8/16-bit range whenever maxval is not 255 or
//! 65535 (a maxval-4095 file would come back multiplied by ~16).
//!
//! Loading never produces the packed formats: a 12-bit frame loads as
//! [`PixelFormat::Mono12`] (16-bit container), whatever packing it was saved
//! from. Only PGM records 12-bit depth (maxval 4095); a 12-bit frame saved as
//! PNG or TIFF is a plain 16-bit image and loads as `Mono12` only when asked
//! for with `bit_depth = Some(12)`.

use std::fs;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use image::{ColorType, ExtendedColorType, ImageDecoder, ImageEncoder, ImageFormat, ImageReader};
use thiserror::Error;

use crate::optics::MAX_SENSOR_SIDE_PX;
use crate::pixel::{PixelError, PixelFormat, RawImage};

/// File extensions accepted by [`save_frame`].
const ACCEPTED_EXTENSIONS: &str = ".pgm, .png, .tif, .tiff";

/// Errors from loading or saving raw mosaic image files. Every message starts
/// with the file's path.
#[derive(Debug, Error)]
pub enum FrameFileError {
    /// The file could not be read (missing, unreadable, a directory, …).
    #[error("{}: cannot read file: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file could not be written.
    #[error("{}: cannot write file: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file's content is not PGM (P5), PNG or TIFF.
    #[error("{}: not a binary PGM (P5), PNG or TIFF file ({what})", path.display())]
    UnknownContent {
        /// The file.
        path: PathBuf,
        /// What the first bytes look like.
        what: String,
    },
    /// The file is an image, but not one that can hold a raw mosaic.
    #[error("{}: {what}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What the image is and why it is refused.
        what: String,
    },
    /// The file is damaged or truncated.
    #[error("{}: {kind} file is corrupt or truncated: {reason}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// File kind (`"PGM"`, `"PNG"`, `"TIFF"`).
        kind: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A pixel exceeds the maximum of its declared or requested depth.
    #[error(
        "{}: pixel (x={x}, y={y}) has value {value}, above the {bits}-bit maximum {max}",
        path.display()
    )]
    ValueTooLarge {
        /// The file.
        path: PathBuf,
        /// Column of the pixel.
        x: u32,
        /// Row of the pixel.
        y: u32,
        /// The offending value.
        value: u16,
        /// Maximum allowed value.
        max: u16,
        /// Bit depth that was declared or requested.
        bits: u32,
    },
    /// `bit_depth` was not 8, 12 or 16, or does not match the file's sample size.
    #[error("{}: bit depth {requested} requested{from}, but {reason}", path.display())]
    BitDepth {
        /// The file.
        path: PathBuf,
        /// The requested depth.
        requested: u32,
        /// Where the request came from (`" by --bit-depth"`), or empty.
        from: String,
        /// Why it cannot be applied.
        reason: String,
    },
    /// The header declares a size other than the configured sensor's.
    #[error(
        "{}: {kind} frame is {width}×{height} raw pixels, inconsistent with the configured sensor \
         ({expected_width}×{expected_height} raw pixels; see [sensor] width/height and [lens] in \
         the configuration)",
        path.display()
    )]
    Size {
        /// The file.
        path: PathBuf,
        /// File kind.
        kind: &'static str,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// The sensor's width.
        expected_width: u32,
        /// The sensor's height.
        expected_height: u32,
    },
    /// The header declares a size above the documented limit.
    #[error(
        "{}: {kind} frame claims {width}×{height} raw pixels, more than the {max} a side the \
         loader accepts",
        path.display()
    )]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// File kind.
        kind: &'static str,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// The limit of either side.
        max: u32,
    },
    /// The image is not a valid mosaic (odd or zero size) or the in-memory
    /// image is inconsistent.
    #[error("{}: {source}", path.display())]
    Pixel {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: PixelError,
    },
    /// `save_frame` was given an extension it does not know.
    #[error(
        "{}: unknown file extension {ext:?}; accepted: {accepted}",
        path.display()
    )]
    UnknownExtension {
        /// The file.
        path: PathBuf,
        /// The extension found (empty if none).
        ext: String,
        /// The accepted extensions.
        accepted: &'static str,
    },
    /// The image encoder failed.
    #[error("{}: cannot encode {kind}: {reason}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// File kind (`"PNG"`, `"TIFF"`).
        kind: &'static str,
        /// The encoder's message.
        reason: String,
    },
}

/// Decoded single-channel samples before the final format is chosen.
enum Samples {
    /// 8-bit samples.
    U8(Vec<u8>),
    /// 16-bit samples (host values).
    U16(Vec<u16>),
}

/// What the file itself says about significant bits.
struct Decoded {
    width: u32,
    height: u32,
    samples: Samples,
    /// PGM maxval 4095 declares 12 significant bits.
    declares_12_bit: bool,
}

/// Largest width or height of a frame file loaded without a configured sensor, raw pixels
/// (the largest sensor the configuration accepts, [`MAX_SENSOR_SIDE_PX`]).
pub const MAX_FRAME_SIDE_PX: u32 = MAX_SENSOR_SIDE_PX;
/// Largest PGM header (magic, size, maxval and comments) read, bytes.
pub const MAX_PGM_HEADER_BYTES: usize = 64 << 10;

/// How a frame file is to be loaded: see [`load_frame_with`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoadOptions<'a> {
    /// 8, 12 or 16 to require that depth (see [`load_frame`]); `None` takes the file's.
    pub bit_depth: Option<u32>,
    /// Where `bit_depth` came from, for messages (`"--bit-depth"`,
    /// `"[sensor] pixel_format = \"Mono8\""`); empty when not worth saying.
    pub bit_depth_from: &'a str,
    /// The configured sensor `(width, height)`: a file of another size is refused from its
    /// header, before anything is decoded. `None`: each side may be at most
    /// [`MAX_FRAME_SIDE_PX`].
    pub sensor: Option<(u32, u32)>,
}

/// Loads a raw mosaic from an 8- or 16-bit single-channel grayscale binary
/// PGM (P5), PNG or TIFF file, chosen by the file's magic bytes (not its
/// extension). Values are never rescaled.
///
/// * 8-bit samples → [`PixelFormat::Mono8`].
/// * 16-bit samples → [`PixelFormat::Mono16`], except a PGM with maxval 4095
///   → [`PixelFormat::Mono12`]. A 16-bit PNG/TIFF whose values happen to be
///   ≤ 4095 is still `Mono16`.
/// * `bit_depth`: `None` as above; `Some(8)` requires 8-bit samples;
///   `Some(12)` requires 16-bit samples all ≤ 4095 → `Mono12`; `Some(16)`
///   requires 16-bit samples → `Mono16` (even for PGM maxval 4095). Other
///   values are refused.
///
/// PGM values above the declared maxval are refused. Colour, alpha,
/// palette, bitmap, float and other bit depths are refused with a message
/// saying what the file is, as are zero or odd sizes (not whole 2×2 units).
/// A PGM's trailing bytes (e.g. further images) are ignored. Each side may be
/// at most [`MAX_FRAME_SIDE_PX`]; [`load_frame_with`] checks against a sensor.
pub fn load_frame(path: &Path, bit_depth: Option<u32>) -> Result<RawImage, FrameFileError> {
    load_frame_with(
        path,
        &LoadOptions {
            bit_depth,
            ..LoadOptions::default()
        },
    )
}

/// [`load_frame`] with the sensor the frame must fit and the origin of the bit depth.
///
/// Only regular files are read (a device such as `/dev/zero` or a FIFO is refused). The
/// header is read first and its size checked against `options.sensor` (or
/// [`MAX_FRAME_SIDE_PX`]) before any pixel is decoded; no more is read than the header's
/// size calls for.
pub fn load_frame_with(path: &Path, options: &LoadOptions<'_>) -> Result<RawImage, FrameFileError> {
    let bit_depth = options.bit_depth;
    if let Some(bits) = bit_depth {
        if !matches!(bits, 8 | 12 | 16) {
            return Err(FrameFileError::BitDepth {
                path: path.to_owned(),
                requested: bits,
                from: from_text(options.bit_depth_from),
                reason: "only 8, 12 or 16 are supported".to_owned(),
            });
        }
    }
    let read_err = |source| FrameFileError::Read {
        path: path.to_owned(),
        source,
    };
    let (mut file, len) = crate::formats::input_file::open_regular(path).map_err(read_err)?;
    let mut head = Vec::new();
    (&mut file)
        .take(MAX_PGM_HEADER_BYTES as u64)
        .read_to_end(&mut head)
        .map_err(read_err)?;
    let check = SizeCheck {
        path,
        sensor: options.sensor,
    };
    let decoded = if head.starts_with(b"P") && head.len() >= 2 {
        decode_pnm(path, &head, &mut file, len, &check)?
    } else if head.starts_with(b"\x89PNG\r\n\x1a\n") {
        check_png_header(path, &head, &check)?;
        decode_with_image(path, file, ImageFormat::Png, "PNG", &check)?
    } else if head.starts_with(b"II*\0")
        || head.starts_with(b"MM\0*")
        || head.starts_with(b"II+\0")
        || head.starts_with(b"MM\0+")
    {
        decode_with_image(path, file, ImageFormat::Tiff, "TIFF", &check)?
    } else {
        return Err(FrameFileError::UnknownContent {
            path: path.to_owned(),
            what: describe_start(&head),
        });
    };
    finish(path, decoded, bit_depth, options.bit_depth_from)
}

/// `" by ORIGIN"` for a bit depth's origin, or nothing.
fn from_text(origin: &str) -> String {
    if origin.is_empty() {
        String::new()
    } else {
        format!(" by {origin}")
    }
}

/// The size a frame's header declares must fit the sensor (or the documented limit).
struct SizeCheck<'a> {
    path: &'a Path,
    sensor: Option<(u32, u32)>,
}

impl SizeCheck<'_> {
    /// Refuses a declared size that is not the sensor's, or above [`MAX_FRAME_SIDE_PX`].
    fn check(&self, kind: &'static str, width: u32, height: u32) -> Result<(), FrameFileError> {
        match self.sensor {
            Some((w, h)) if (w, h) != (width, height) => Err(FrameFileError::Size {
                path: self.path.to_owned(),
                kind,
                width,
                height,
                expected_width: w,
                expected_height: h,
            }),
            None if width > MAX_FRAME_SIDE_PX || height > MAX_FRAME_SIDE_PX => {
                Err(FrameFileError::TooLarge {
                    path: self.path.to_owned(),
                    kind,
                    width,
                    height,
                    max: MAX_FRAME_SIDE_PX,
                })
            }
            _ => Ok(()),
        }
    }

    /// The largest sides a decoder may accept.
    fn max_sides(&self) -> (u32, u32) {
        self.sensor
            .unwrap_or((MAX_FRAME_SIDE_PX, MAX_FRAME_SIDE_PX))
    }
}

/// Describes the first bytes of an unrecognised file for the error message.
fn describe_start(bytes: &[u8]) -> String {
    if bytes.is_empty() {
        return "the file is empty".to_owned();
    }
    let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
    format!("starts with bytes {}", head.join(" "))
}

/// Chooses the pixel format and packs the samples.
fn finish(
    path: &Path,
    d: Decoded,
    bit_depth: Option<u32>,
    bit_depth_from: &str,
) -> Result<RawImage, FrameFileError> {
    let depth_err = |requested: u32, reason: &str| FrameFileError::BitDepth {
        path: path.to_owned(),
        requested,
        from: from_text(bit_depth_from),
        reason: reason.to_owned(),
    };
    let (format, data) = match d.samples {
        Samples::U8(v) => {
            if let Some(bits @ (12 | 16)) = bit_depth {
                return Err(depth_err(bits, "the file stores 8-bit samples"));
            }
            (PixelFormat::Mono8, v)
        }
        Samples::U16(v) => {
            let format = match bit_depth {
                Some(8) => return Err(depth_err(8, "the file stores 16-bit samples")),
                Some(12) => PixelFormat::Mono12,
                Some(_) => PixelFormat::Mono16,
                None if d.declares_12_bit => PixelFormat::Mono12,
                None => PixelFormat::Mono16,
            };
            if format == PixelFormat::Mono12 {
                check_max(path, d.width, &v, 4095, 12)?;
            }
            let data: Vec<u8> = v.iter().flat_map(|s| s.to_le_bytes()).collect();
            (format, data)
        }
    };
    let image = RawImage {
        width: d.width,
        height: d.height,
        format,
        data,
    };
    image.as_frame().map_err(|source| FrameFileError::Pixel {
        path: path.to_owned(),
        source,
    })?;
    Ok(image)
}

/// Refuses the first sample above `max`, naming its pixel.
fn check_max<T: Copy + Into<u16>>(
    path: &Path,
    width: u32,
    samples: &[T],
    max: u16,
    bits: u32,
) -> Result<(), FrameFileError> {
    let bad = samples
        .iter()
        .map(|&s| s.into())
        .enumerate()
        .find(|&(_, v)| v > max);
    match bad {
        None => Ok(()),
        Some((n, value)) => {
            let w = (width as usize).max(1);
            Err(FrameFileError::ValueTooLarge {
                path: path.to_owned(),
                x: (n % w) as u32,
                y: (n / w) as u32,
                value,
                max,
                bits,
            })
        }
    }
}

// ------------------------------------------------------------------- PGM --

/// Reads one header token of a PNM file, skipping whitespace and comments.
/// Returns the token and the position just after it.
fn pnm_token(bytes: &[u8], mut pos: usize) -> Option<(&[u8], usize)> {
    loop {
        match bytes.get(pos)? {
            b' ' | b'\t' | b'\n' | b'\r' | b'\x0b' | b'\x0c' => pos += 1,
            b'#' => {
                while !matches!(bytes.get(pos)?, b'\n' | b'\r') {
                    pos += 1;
                }
            }
            _ => break,
        }
    }
    let start = pos;
    while bytes
        .get(pos)
        .is_some_and(|b| !b.is_ascii_whitespace() && *b != b'#')
    {
        pos += 1;
    }
    Some((bytes.get(start..pos)?, pos))
}

/// Parses a binary PGM (P5); other Netpbm kinds are refused by name.
/// `bytes` is the start of the file (at most [`MAX_PGM_HEADER_BYTES`]); the raster is read
/// from `file`, whose length is `file_len`, once the header has been checked.
fn decode_pnm(
    path: &Path,
    bytes: &[u8],
    file: &mut fs::File,
    file_len: u64,
    size: &SizeCheck<'_>,
) -> Result<Decoded, FrameFileError> {
    let unsupported = |what: &str| FrameFileError::Unsupported {
        path: path.to_owned(),
        what: what.to_owned(),
    };
    let corrupt = |reason: String| FrameFileError::Corrupt {
        path: path.to_owned(),
        kind: "PGM",
        reason,
    };
    match bytes.get(..2) {
        Some(b"P5") => {}
        Some(b"P2") => {
            return Err(unsupported(
                "plain (ASCII) PGM (P2) is not supported; save it as binary PGM (P5)",
            ))
        }
        Some(b"P3") | Some(b"P6") => {
            return Err(unsupported(
                "colour image (PPM); a raw polarization mosaic is single-channel grayscale",
            ))
        }
        Some(b"P1") | Some(b"P4") => {
            return Err(unsupported(
                "bitmap image (PBM, 1-bit); a raw polarization mosaic needs 8- or 16-bit grayscale",
            ))
        }
        Some(b"P7") => {
            return Err(unsupported(
                "PAM (P7) files are not supported; use binary PGM (P5), PNG or TIFF",
            ))
        }
        _ => {
            return Err(FrameFileError::UnknownContent {
                path: path.to_owned(),
                what: describe_start(bytes),
            })
        }
    }
    // Magic must be followed by whitespace.
    if !bytes
        .get(2)
        .is_some_and(|b| b.is_ascii_whitespace() || *b == b'#')
    {
        return Err(corrupt(
            "no whitespace after the magic number P5".to_owned(),
        ));
    }
    let mut pos = 2;
    let mut fields = [0u32; 3];
    for (field, name) in fields.iter_mut().zip(["width", "height", "maxval"]) {
        let (tok, next) =
            pnm_token(bytes, pos).ok_or_else(|| corrupt(format!("header ends before {name}")))?;
        *field = std::str::from_utf8(tok)
            .ok()
            .filter(|s| s.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| {
                corrupt(format!(
                    "{name} {:?} is not a decimal number",
                    String::from_utf8_lossy(tok)
                ))
            })?;
        pos = next;
    }
    let [width, height, maxval] = fields;
    // Exactly one whitespace character separates maxval from the raster.
    if !bytes.get(pos).is_some_and(|b| b.is_ascii_whitespace()) {
        return Err(corrupt("no whitespace after maxval".to_owned()));
    }
    pos += 1;
    if maxval == 0 || maxval > 65535 {
        return Err(corrupt(format!("maxval {maxval} is outside 1..=65535")));
    }
    size.check("PGM", width, height)?;
    let sample_bytes: usize = if maxval < 256 { 1 } else { 2 };
    let needed = (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(sample_bytes))
        .ok_or_else(|| corrupt(format!("size {width}x{height} overflows")))?;
    let available = file_len.saturating_sub(pos as u64);
    if available < needed as u64 {
        return Err(corrupt(format!(
            "{width}x{height} raster with maxval {maxval} needs {needed} bytes after the header, \
             the file has {available}"
        )));
    }
    let mut raster = vec![0u8; needed];
    file.seek(SeekFrom::Start(pos as u64))
        .and_then(|_| file.read_exact(&mut raster))
        .map_err(|source| FrameFileError::Read {
            path: path.to_owned(),
            source,
        })?;
    let raster = raster.as_slice();
    let samples = if sample_bytes == 1 {
        check_max(path, width, raster, maxval as u16, 8)?;
        Samples::U8(raster.to_vec())
    } else {
        // Netpbm 16-bit samples are big-endian.
        let v: Vec<u16> = raster
            .as_chunks::<2>()
            .0
            .iter()
            .map(|c| u16::from_be_bytes(*c))
            .collect();
        check_max(path, width, &v, maxval as u16, 16)?;
        Samples::U16(v)
    };
    Ok(Decoded {
        width,
        height,
        samples,
        declares_12_bit: maxval == 4095,
    })
}

// ------------------------------------------------------------ PNG / TIFF --

/// Refuses PNG bit depths other than 8 and 16 for grayscale, which the
/// `image` crate would silently expand to 8 bits.
/// Checks the size IHDR declares against the sensor, too.
fn check_png_header(path: &Path, bytes: &[u8], size: &SizeCheck<'_>) -> Result<(), FrameFileError> {
    // Signature (8), IHDR length (4), "IHDR" (4), width (4), height (4),
    // bit depth (1), colour type (1).
    if bytes.get(12..16) != Some(b"IHDR") {
        return Err(FrameFileError::Corrupt {
            path: path.to_owned(),
            kind: "PNG",
            reason: "first chunk is not IHDR".to_owned(),
        });
    }
    if let (Some(w), Some(h)) = (bytes.get(16..20), bytes.get(20..24)) {
        let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        size.check("PNG", be(w), be(h))?;
    }
    if let (Some(&depth), Some(&colour)) = (bytes.get(24), bytes.get(25)) {
        if colour == 0 && depth != 8 && depth != 16 {
            return Err(FrameFileError::Unsupported {
                path: path.to_owned(),
                what: format!(
                    "{depth}-bit grayscale PNG; a raw polarization mosaic needs 8- or 16-bit samples"
                ),
            });
        }
        if colour == 3 {
            return Err(FrameFileError::Unsupported {
                path: path.to_owned(),
                what: "palette (indexed-colour) PNG; a raw polarization mosaic is \
                       single-channel grayscale"
                    .to_owned(),
            });
        }
    }
    Ok(())
}

/// Explains why a decoded colour type cannot be a raw mosaic, or `None` if it can.
fn refuse_color(color: ColorType) -> Option<String> {
    match color {
        ColorType::L8 | ColorType::L16 => None,
        ColorType::La8 | ColorType::La16 => Some(format!(
            "grayscale image with alpha ({color:?}); a raw polarization mosaic has no alpha channel"
        )),
        ColorType::Rgba8 | ColorType::Rgba16 | ColorType::Rgba32F => Some(format!(
            "colour image with alpha ({color:?}); a raw polarization mosaic is single-channel grayscale"
        )),
        ColorType::Rgb32F => Some(format!(
            "floating-point colour image ({color:?}); a raw polarization mosaic is single-channel \
             8- or 16-bit grayscale"
        )),
        _ => Some(format!(
            "colour image ({color:?}); a raw polarization mosaic is single-channel grayscale"
        )),
    }
}

/// Decodes a PNG or TIFF with the `image` crate, refusing anything but
/// 8/16-bit single-channel grayscale.
fn decode_with_image(
    path: &Path,
    file: fs::File,
    format: ImageFormat,
    kind: &'static str,
    size: &SizeCheck<'_>,
) -> Result<Decoded, FrameFileError> {
    let corrupt = |e: image::ImageError| match e {
        image::ImageError::Unsupported(u) => FrameFileError::Unsupported {
            path: path.to_owned(),
            what: format!("unsupported {kind}: {u}"),
        },
        other => FrameFileError::Corrupt {
            path: path.to_owned(),
            kind,
            reason: other.to_string(),
        },
    };
    // The decoder never allocates more than the largest accepted image (16-bit samples) and
    // some working memory, and never reads more than such an image could take compressed.
    let (max_w, max_h) = size.max_sides();
    let image_bytes = u64::from(max_w) * u64::from(max_h) * 2;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(max_w);
    limits.max_image_height = Some(max_h);
    limits.max_alloc = Some(image_bytes + (16 << 20));
    let mut file = file;
    file.seek(SeekFrom::Start(0))
        .map_err(|source| FrameFileError::Read {
            path: path.to_owned(),
            source,
        })?;
    let input = BufReader::new(file.take(2 * image_bytes + (1 << 20)));
    let mut reader = ImageReader::with_format(input, format);
    reader.limits(limits);
    let decoder = match reader.into_decoder() {
        Ok(d) => d,
        // The size is refused by the limits: say so with the size the header claims.
        Err(image::ImageError::Limits(e)) => {
            return Err(FrameFileError::Unsupported {
                path: path.to_owned(),
                what: format!(
                    "{kind} frame larger than the {max_w}×{max_h} raw pixels accepted ({e})"
                ),
            });
        }
        Err(e) => return Err(corrupt(e)),
    };
    let color = decoder.color_type();
    if let Some(what) = refuse_color(color) {
        return Err(FrameFileError::Unsupported {
            path: path.to_owned(),
            what,
        });
    }
    if decoder.original_color_type() == ExtendedColorType::L1 {
        return Err(FrameFileError::Unsupported {
            path: path.to_owned(),
            what: format!(
                "1-bit {kind}; a raw polarization mosaic needs 8- or 16-bit grayscale samples"
            ),
        });
    }
    let (width, height) = decoder.dimensions();
    size.check(kind, width, height)?;
    let total = usize::try_from(decoder.total_bytes()).map_err(|_| FrameFileError::Corrupt {
        path: path.to_owned(),
        kind,
        reason: format!("image size {width}x{height} is too large"),
    })?;
    let mut buf = vec![0u8; total];
    decoder.read_image(&mut buf).map_err(corrupt)?;
    let samples = if color == ColorType::L8 {
        Samples::U8(buf)
    } else {
        // `image` hands 16-bit samples over in native byte order.
        Samples::U16(
            buf.as_chunks::<2>()
                .0
                .iter()
                .map(|c| u16::from_ne_bytes(*c))
                .collect(),
        )
    };
    Ok(Decoded {
        width,
        height,
        samples,
        declares_12_bit: false,
    })
}

// ---------------------------------------------------------------- saving --

/// Output file kinds for [`save_frame`].
#[derive(Clone, Copy)]
enum Kind {
    Pgm,
    Png,
    Tiff,
}

/// Saves a raw mosaic; the file kind comes from the extension
/// (case-insensitive): `.pgm` (binary P5; Mono8 → maxval 255, the 12-bit
/// formats unpacked with maxval 4095, Mono16 → 65535), `.png` and
/// `.tif`/`.tiff` (8-bit grayscale for Mono8, otherwise 16-bit grayscale
/// with the raw values, so 12-bit formats are written as 0..=4095).
///
/// Refuses an unknown extension (listing the accepted ones), an image that
/// fails [`RawImage::as_frame`], and a `Mono12` image holding values above
/// 4095. The file is written in one piece after encoding succeeds.
pub fn save_frame(path: &Path, image: &RawImage) -> Result<(), FrameFileError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let kind = match ext.as_str() {
        "pgm" => Kind::Pgm,
        "png" => Kind::Png,
        "tif" | "tiff" => Kind::Tiff,
        _ => {
            return Err(FrameFileError::UnknownExtension {
                path: path.to_owned(),
                ext,
                accepted: ACCEPTED_EXTENSIONS,
            })
        }
    };
    let pixel_err = |source| FrameFileError::Pixel {
        path: path.to_owned(),
        source,
    };
    let frame = image.as_frame().map_err(pixel_err)?;
    frame.check_values().map_err(pixel_err)?;
    let (w, h) = (frame.width(), frame.height());
    let bytes = match (kind, frame.format()) {
        (Kind::Pgm, PixelFormat::Mono8) => {
            let mut out = format!("P5\n{w} {h}\n255\n").into_bytes();
            out.extend_from_slice(frame.data());
            out
        }
        (Kind::Pgm, format) => {
            let maxval = format.max_value();
            let mut out = format!("P5\n{w} {h}\n{maxval}\n").into_bytes();
            out.extend(frame.to_u16().iter().flat_map(|v| v.to_be_bytes()));
            out
        }
        (Kind::Png | Kind::Tiff, format) => {
            let (buf, color) = if format == PixelFormat::Mono8 {
                (frame.data().to_vec(), ExtendedColorType::L8)
            } else {
                let native: Vec<u8> = frame
                    .to_u16()
                    .iter()
                    .flat_map(|v| v.to_ne_bytes())
                    .collect();
                (native, ExtendedColorType::L16)
            };
            encode_with_image(path, kind, &buf, w, h, color)?
        }
    };
    fs::write(path, bytes).map_err(|source| FrameFileError::Write {
        path: path.to_owned(),
        source,
    })
}

/// Encodes a grayscale buffer as PNG or TIFF in memory.
fn encode_with_image(
    path: &Path,
    kind: Kind,
    buf: &[u8],
    width: u32,
    height: u32,
    color: ExtendedColorType,
) -> Result<Vec<u8>, FrameFileError> {
    let mut out = Cursor::new(Vec::new());
    let (result, name) = match kind {
        Kind::Png => (
            image::codecs::png::PngEncoder::new(&mut out).write_image(buf, width, height, color),
            "PNG",
        ),
        _ => (
            image::codecs::tiff::TiffEncoder::new(&mut out).write_image(buf, width, height, color),
            "TIFF",
        ),
    };
    result.map_err(|e| FrameFileError::Encode {
        path: path.to_owned(),
        kind: name,
        reason: e.to_string(),
    })?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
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
            msg.ends_with(
                "big.png: pixel (x=1, y=1) has value 4096, above the 12-bit maximum 4095"
            ),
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
            msg.ends_with(
                "x.jpg: unknown file extension \"jpg\"; accepted: .pgm, .png, .tif, .tiff"
            ),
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
}
