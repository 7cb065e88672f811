//! Raw polarization-mosaic pixel formats (Sony IMX250MZR on the LUCID PHX050S-P).
//!
//! Every 2×2 block of raw pixels is one *polarization unit* holding four
//! micro-polarizers laid out as
//!
//! ```text
//! row 0: [ 90°,  45°]
//! row 1: [135°,   0°]
//! ```
//!
//! so a unit read in mosaic order gives `[I90, I45, I135, I0]`.
//!
//! [`RawFrame`] borrows a validated camera buffer; [`RawImage`] owns one.
//! For hot loops, [`RawFrame::dispatch`] hands a format-specific
//! [`UnitReader`] to a [`UnitVisitor`], so the format `match` happens once per
//! frame instead of once per unit.

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// Names accepted by [`PixelFormat::from_name`], in the order they are listed
/// in error messages.
const ACCEPTED_NAMES: &str = "Mono8, Mono12, Mono12p, Mono12Packed, Mono16, \
PolarizeMono8, PolarizeMono12, PolarizeMono12p, PolarizeMono12Packed, PolarizeMono16";

/// Whether `name` is one of LUCID's processed polarization pixel formats
/// (`PolarizedAngles_0d_45d_90d_135d_Mono8`, `PolarizedDolpAolp_Mono8`,
/// `PolarizedStokes_S0_S1_S2_Mono12`, `PolarizedDolp_Mono8`, …): images the camera computes
/// from the mosaic, which are not the mosaic.
pub fn is_processed_polarization_name(name: &str) -> bool {
    name.starts_with("Polarized")
}

/// Errors from describing, validating, packing or unpacking raw mosaic buffers.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PixelError {
    /// A pixel format name that is not one of the accepted GenICam / LUCID names.
    #[error("unknown pixel format name {name:?}; accepted (case-sensitive): {accepted}")]
    UnknownFormatName {
        /// The name that was given.
        name: String,
        /// The accepted names, comma-separated.
        accepted: &'static str,
    },
    /// A LUCID processed polarization format (angles, DoLP/AoLP, Stokes): computed by the
    /// camera from the mosaic, not the raw mosaic the engine reads.
    #[error("pixel format {name:?} is computed by the camera from the polarizer mosaic (LUCID's processed output), not the raw mosaic skycompass reads; use one of {accepted}")]
    ProcessedFormat {
        /// The name that was given.
        name: String,
        /// The accepted names, comma-separated.
        accepted: &'static str,
    },
    /// Width or height is zero.
    #[error("frame size {width}x{height} is empty; a mosaic needs at least one 2x2 unit")]
    ZeroSize {
        /// Frame width in raw pixels.
        width: u32,
        /// Frame height in raw pixels.
        height: u32,
    },
    /// Width or height is odd, so the frame is not made of whole 2×2 units.
    #[error(
        "frame size {width}x{height} is not a whole number of 2x2 polarization units \
         (width and height must both be even)"
    )]
    OddDimensions {
        /// Frame width in raw pixels.
        width: u32,
        /// Frame height in raw pixels.
        height: u32,
    },
    /// A packed 12-bit format was given a row with an odd number of pixels.
    #[error("{format} packs pixels in pairs; a row of {width} pixels is odd")]
    OddPackedWidth {
        /// The packed format.
        format: PixelFormat,
        /// Row width in raw pixels.
        width: u32,
    },
    /// The buffer size of the frame does not fit in `usize`.
    #[error("{format} frame {width}x{height} is too large: its byte size overflows usize")]
    SizeOverflow {
        /// The format.
        format: PixelFormat,
        /// Frame width in raw pixels.
        width: u32,
        /// Frame height in raw pixels.
        height: u32,
    },
    /// The byte buffer does not have the length the format and size require.
    #[error("{format} frame {width}x{height} needs {expected} bytes, but the buffer has {actual}")]
    DataLength {
        /// The format.
        format: PixelFormat,
        /// Frame width in raw pixels.
        width: u32,
        /// Frame height in raw pixels.
        height: u32,
        /// Required number of bytes.
        expected: usize,
        /// Number of bytes given.
        actual: usize,
    },
    /// The number of pixel values does not equal width × height.
    #[error("frame {width}x{height} needs {expected} pixel values, but {actual} were given")]
    ValueCount {
        /// Frame width in raw pixels.
        width: u32,
        /// Frame height in raw pixels.
        height: u32,
        /// Required number of values.
        expected: usize,
        /// Number of values given.
        actual: usize,
    },
    /// A pixel value exceeds what the format can represent.
    #[error("pixel (x={x}, y={y}) has value {value}, above the {format} maximum {max}")]
    ValueOutOfRange {
        /// Column of the offending pixel.
        x: u32,
        /// Row of the offending pixel.
        y: u32,
        /// The offending value.
        value: u16,
        /// The format.
        format: PixelFormat,
        /// The format's maximum value.
        max: u16,
    },
}

/// A raw monochrome mosaic pixel format as streamed by the camera.
///
/// * `Mono8`: one byte per pixel.
/// * `Mono12`: 12 significant bits in a 16-bit little-endian container.
/// * `Mono12p`: GenICam PFNC packed 12-bit, LSB first; pixels `p0, p1` in
///   3 bytes: `b0 = p0[7:0]`, `b1 = p0[11:8] | p1[3:0] << 4`, `b2 = p1[11:4]`.
/// * `Mono12Packed`: GigE Vision packed 12-bit; `b0 = p0[11:4]`,
///   `b1 = p0[3:0] | p1[3:0] << 4`, `b2 = p1[11:4]`.
/// * `Mono16`: 16-bit little-endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// 8 bits per pixel.
    Mono8,
    /// 12 significant bits in a 16-bit little-endian container.
    Mono12,
    /// GenICam PFNC packed 12-bit (LSB first), 3 bytes per pixel pair.
    Mono12p,
    /// GigE Vision packed 12-bit, 3 bytes per pixel pair.
    Mono12Packed,
    /// 16 bits per pixel, little-endian.
    Mono16,
}

impl PixelFormat {
    /// All formats, in declaration order.
    pub const ALL: [PixelFormat; 5] = [
        PixelFormat::Mono8,
        PixelFormat::Mono12,
        PixelFormat::Mono12p,
        PixelFormat::Mono12Packed,
        PixelFormat::Mono16,
    ];

    /// Parses a GenICam `PixelFormat` name (`Mono8`, `Mono12`, `Mono12p`,
    /// `Mono12Packed`, `Mono16`) or LUCID's polarization alias
    /// (`PolarizeMono8`, `PolarizeMono12`, `PolarizeMono12p`,
    /// `PolarizeMono12Packed`, `PolarizeMono16`). Names are exact and
    /// case-sensitive; the error lists the accepted names.
    pub fn from_name(name: &str) -> Result<Self, PixelError> {
        match name {
            "Mono8" | "PolarizeMono8" => Ok(PixelFormat::Mono8),
            "Mono12" | "PolarizeMono12" => Ok(PixelFormat::Mono12),
            "Mono12p" | "PolarizeMono12p" => Ok(PixelFormat::Mono12p),
            "Mono12Packed" | "PolarizeMono12Packed" => Ok(PixelFormat::Mono12Packed),
            "Mono16" | "PolarizeMono16" => Ok(PixelFormat::Mono16),
            _ if is_processed_polarization_name(name) => Err(PixelError::ProcessedFormat {
                name: name.to_owned(),
                accepted: ACCEPTED_NAMES,
            }),
            _ => Err(PixelError::UnknownFormatName {
                name: name.to_owned(),
                accepted: ACCEPTED_NAMES,
            }),
        }
    }

    /// The GenICam name of the format (`"Mono12p"`, …).
    pub fn name(&self) -> &'static str {
        match self {
            PixelFormat::Mono8 => "Mono8",
            PixelFormat::Mono12 => "Mono12",
            PixelFormat::Mono12p => "Mono12p",
            PixelFormat::Mono12Packed => "Mono12Packed",
            PixelFormat::Mono16 => "Mono16",
        }
    }

    /// LUCID's name for the same raw polarizer mosaic (`"PolarizeMono12p"`, …), which its
    /// polarization cameras offer instead of, or beside, the generic name.
    pub fn lucid_name(&self) -> &'static str {
        match self {
            PixelFormat::Mono8 => "PolarizeMono8",
            PixelFormat::Mono12 => "PolarizeMono12",
            PixelFormat::Mono12p => "PolarizeMono12p",
            PixelFormat::Mono12Packed => "PolarizeMono12Packed",
            PixelFormat::Mono16 => "PolarizeMono16",
        }
    }

    /// LUCID's vendor-specific PFNC code of [`PixelFormat::lucid_name`] (bit 31 set), as
    /// its cameras put it in the stream when that name is selected (from LUCID's Arena
    /// headers).
    pub fn lucid_pfnc(&self) -> u32 {
        match self {
            PixelFormat::Mono8 => 0x8108_0001,
            PixelFormat::Mono12 => 0x8110_0008,
            PixelFormat::Mono12p => 0x810C_0047,
            PixelFormat::Mono12Packed => 0x810C_0006,
            PixelFormat::Mono16 => 0x8110_0007,
        }
    }

    /// The GenICam PFNC / GigE Vision pixel format code.
    pub fn pfnc(&self) -> u32 {
        match self {
            PixelFormat::Mono8 => 0x0108_0001,
            PixelFormat::Mono12 => 0x0110_0005,
            PixelFormat::Mono12p => 0x010C_0047,
            PixelFormat::Mono12Packed => 0x010C_0006,
            PixelFormat::Mono16 => 0x0110_0007,
        }
    }

    /// The format with the given PFNC / GigE Vision code: the standard one, or LUCID's
    /// vendor-specific code of the same raw mosaic ([`PixelFormat::lucid_pfnc`]). Any other
    /// code (LUCID's processed polarization formats among them) is `None`.
    pub fn from_pfnc(code: u32) -> Option<Self> {
        PixelFormat::ALL
            .into_iter()
            .find(|f| f.pfnc() == code || f.lucid_pfnc() == code)
    }

    /// Number of significant bits per pixel: 8, 12 or 16.
    pub fn bits(&self) -> u32 {
        match self {
            PixelFormat::Mono8 => 8,
            PixelFormat::Mono12 | PixelFormat::Mono12p | PixelFormat::Mono12Packed => 12,
            PixelFormat::Mono16 => 16,
        }
    }

    /// Largest representable pixel value: 255, 4095 or 65535.
    pub fn max_value(&self) -> u16 {
        match self.bits() {
            8 => 0x00FF,
            12 => 0x0FFF,
            _ => 0xFFFF,
        }
    }

    /// Whether the format packs two 12-bit pixels into three bytes.
    pub fn is_packed(&self) -> bool {
        matches!(self, PixelFormat::Mono12p | PixelFormat::Mono12Packed)
    }

    /// Number of bytes of a `width` × `height` frame in this format.
    ///
    /// Packed formats need an even number of pixels per row. Zero sizes are
    /// allowed here (they give 0); [`RawFrame::new`] refuses them.
    pub fn buffer_len(&self, width: u32, height: u32) -> Result<usize, PixelError> {
        if self.is_packed() && !width.is_multiple_of(2) {
            return Err(PixelError::OddPackedWidth {
                format: *self,
                width,
            });
        }
        let overflow = || PixelError::SizeOverflow {
            format: *self,
            width,
            height,
        };
        let w = usize::try_from(width).map_err(|_| overflow())?;
        let h = usize::try_from(height).map_err(|_| overflow())?;
        let pixels = w.checked_mul(h).ok_or_else(overflow)?;
        match self {
            PixelFormat::Mono8 => Ok(pixels),
            PixelFormat::Mono12 | PixelFormat::Mono16 => pixels.checked_mul(2).ok_or_else(overflow),
            PixelFormat::Mono12p | PixelFormat::Mono12Packed => {
                (pixels / 2).checked_mul(3).ok_or_else(overflow)
            }
        }
    }
}

/// A pixel format by the name a configuration gives it: GenICam's (`Mono12p`) or LUCID's
/// polarization alias (`PolarizeMono12p`) for the same raw mosaic. A camera that offers both
/// names is set by the one given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FormatName {
    /// The format.
    pub format: PixelFormat,
    /// Named by LUCID's alias.
    pub lucid: bool,
}

impl FormatName {
    /// The name given.
    pub fn name(&self) -> &'static str {
        if self.lucid {
            self.format.lucid_name()
        } else {
            self.format.name()
        }
    }
}

impl From<PixelFormat> for FormatName {
    fn from(format: PixelFormat) -> Self {
        Self {
            format,
            lucid: false,
        }
    }
}

impl std::str::FromStr for FormatName {
    type Err = PixelError;

    /// [`PixelFormat::from_name`], remembering which of the two names was given.
    fn from_str(name: &str) -> Result<Self, PixelError> {
        let format = PixelFormat::from_name(name)?;
        Ok(Self {
            format,
            lucid: name == format.lucid_name(),
        })
    }
}

impl std::fmt::Display for FormatName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PixelFormat {
    type Err = PixelError;

    /// Same as [`PixelFormat::from_name`].
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        PixelFormat::from_name(s)
    }
}

/// Checks the mosaic geometry shared by [`RawFrame::new`] and
/// [`RawImage::from_u16`] and returns the required byte length.
fn check_geometry(width: u32, height: u32, format: PixelFormat) -> Result<usize, PixelError> {
    if width == 0 || height == 0 {
        return Err(PixelError::ZeroSize { width, height });
    }
    if !width.is_multiple_of(2) || !height.is_multiple_of(2) {
        return Err(PixelError::OddDimensions { width, height });
    }
    format.buffer_len(width, height)
}

// ---------------------------------------------------------------------------
// Per-format decoding kernels. `data` has been validated by `RawFrame::new`;
// `i` and `stride` are byte offsets computed from in-range coordinates.
// ---------------------------------------------------------------------------

#[inline(always)]
fn le16(data: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([data[i], data[i + 1]])
}

/// Decodes one 3-byte Mono12p group into its two pixels.
#[inline(always)]
fn unpack_12p(b0: u8, b1: u8, b2: u8) -> [u16; 2] {
    let (b0, b1, b2) = (u16::from(b0), u16::from(b1), u16::from(b2));
    [b0 | ((b1 & 0x0F) << 8), (b1 >> 4) | (b2 << 4)]
}

/// Decodes one 3-byte Mono12Packed group into its two pixels.
#[inline(always)]
fn unpack_12packed(b0: u8, b1: u8, b2: u8) -> [u16; 2] {
    let (b0, b1, b2) = (u16::from(b0), u16::from(b1), u16::from(b2));
    [(b0 << 4) | (b1 & 0x0F), (b1 >> 4) | (b2 << 4)]
}

/// Encodes two 12-bit pixels as one Mono12p group.
#[inline(always)]
fn pack_12p(p0: u16, p1: u16) -> [u8; 3] {
    [
        (p0 & 0xFF) as u8,
        (((p0 >> 8) & 0x0F) | ((p1 & 0x0F) << 4)) as u8,
        ((p1 >> 4) & 0xFF) as u8,
    ]
}

/// Encodes two 12-bit pixels as one Mono12Packed group.
#[inline(always)]
fn pack_12packed(p0: u16, p1: u16) -> [u8; 3] {
    [
        ((p0 >> 4) & 0xFF) as u8,
        ((p0 & 0x0F) | ((p1 & 0x0F) << 4)) as u8,
        ((p1 >> 4) & 0xFF) as u8,
    ]
}

/// Reads whole polarization units from a frame of one fixed pixel format.
///
/// Implementations are small `Copy` structs whose type encodes the format,
/// so a loop written generically over `R: UnitReader` is monomorphized per
/// format with no per-unit `match`. Obtain one through [`RawFrame::dispatch`].
pub trait UnitReader: Copy + Sync {
    /// The four raw codes of unit (`row`, `col`) in mosaic order
    /// `[(2r, 2c), (2r, 2c+1), (2r+1, 2c), (2r+1, 2c+1)]` = `[I90, I45, I135, I0]`.
    ///
    /// # Panics
    /// If `row >= unit_rows()` or `col >= unit_cols()`, like slice indexing.
    fn unit(&self, row: u32, col: u32) -> [u16; 4];
    /// Number of unit columns (raw width / 2).
    fn unit_cols(&self) -> u32;
    /// Number of unit rows (raw height / 2).
    fn unit_rows(&self) -> u32;
}

/// A frame reads its own units, matching its format on every call: for code that reads a few
/// units (or is not worth a [`UnitVisitor`]); the per-frame loops dispatch once instead.
impl UnitReader for RawFrame<'_> {
    #[inline]
    fn unit(&self, row: u32, col: u32) -> [u16; 4] {
        RawFrame::unit(self, row, col)
    }

    #[inline]
    fn unit_cols(&self) -> u32 {
        RawFrame::unit_cols(self)
    }

    #[inline]
    fn unit_rows(&self) -> u32 {
        RawFrame::unit_rows(self)
    }
}

/// A computation over a frame that is generic in the [`UnitReader`], run by
/// [`RawFrame::dispatch`] with the reader matching the frame's format.
pub trait UnitVisitor {
    /// The result of the computation.
    type Output;
    /// Runs the computation with a format-specific reader.
    fn visit<R: UnitReader>(self, reader: R) -> Self::Output;
}

macro_rules! reader_struct {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy)]
        pub struct $name<'a> {
            data: &'a [u8],
            /// Raw width in pixels.
            width: usize,
            unit_cols: u32,
            unit_rows: u32,
        }

        impl<'a> $name<'a> {
            fn from_frame(frame: &RawFrame<'a>) -> Self {
                $name {
                    data: frame.data,
                    width: frame.width as usize,
                    unit_cols: frame.unit_cols(),
                    unit_rows: frame.unit_rows(),
                }
            }
        }
    };
}

reader_struct!(
    /// [`UnitReader`] for `Mono8` frames.
    Mono8Reader
);
reader_struct!(
    /// [`UnitReader`] for 16-bit little-endian containers: `Mono12` and `Mono16`.
    Mono16Reader
);
reader_struct!(
    /// [`UnitReader`] for GenICam packed `Mono12p` frames.
    Mono12pReader
);
reader_struct!(
    /// [`UnitReader`] for GigE Vision packed `Mono12Packed` frames.
    Mono12PackedReader
);

impl UnitReader for Mono8Reader<'_> {
    #[inline(always)]
    fn unit(&self, row: u32, col: u32) -> [u16; 4] {
        assert!(
            row < self.unit_rows && col < self.unit_cols,
            "unit out of range"
        );
        let i = 2 * row as usize * self.width + 2 * col as usize;
        let j = i + self.width;
        let d = self.data;
        [
            u16::from(d[i]),
            u16::from(d[i + 1]),
            u16::from(d[j]),
            u16::from(d[j + 1]),
        ]
    }
    #[inline]
    fn unit_cols(&self) -> u32 {
        self.unit_cols
    }
    #[inline]
    fn unit_rows(&self) -> u32 {
        self.unit_rows
    }
}

impl UnitReader for Mono16Reader<'_> {
    #[inline(always)]
    fn unit(&self, row: u32, col: u32) -> [u16; 4] {
        assert!(
            row < self.unit_rows && col < self.unit_cols,
            "unit out of range"
        );
        let i = (2 * row as usize * self.width + 2 * col as usize) * 2;
        let j = i + 2 * self.width;
        let d = self.data;
        [le16(d, i), le16(d, i + 2), le16(d, j), le16(d, j + 2)]
    }
    #[inline]
    fn unit_cols(&self) -> u32 {
        self.unit_cols
    }
    #[inline]
    fn unit_rows(&self) -> u32 {
        self.unit_rows
    }
}

macro_rules! packed_reader_impl {
    ($name:ident, $unpack:ident) => {
        impl UnitReader for $name<'_> {
            #[inline(always)]
            fn unit(&self, row: u32, col: u32) -> [u16; 4] {
                assert!(
                    row < self.unit_rows && col < self.unit_cols,
                    "unit out of range"
                );
                // width is even, so (y*width + 2c) is even and the pair is one group.
                let i = (2 * row as usize * self.width + 2 * col as usize) / 2 * 3;
                let j = i + self.width / 2 * 3;
                let d = self.data;
                let [a, b] = $unpack(d[i], d[i + 1], d[i + 2]);
                let [c, e] = $unpack(d[j], d[j + 1], d[j + 2]);
                [a, b, c, e]
            }
            #[inline]
            fn unit_cols(&self) -> u32 {
                self.unit_cols
            }
            #[inline]
            fn unit_rows(&self) -> u32 {
                self.unit_rows
            }
        }
    };
}

packed_reader_impl!(Mono12pReader, unpack_12p);
packed_reader_impl!(Mono12PackedReader, unpack_12packed);

/// A validated, borrowed raw mosaic frame.
///
/// Construction checks that width and height are even and non-zero and that
/// the buffer length matches the format, so the accessors need no further
/// input validation.
///
/// # Hot loops
/// [`RawFrame::unit`] matches on the format at every call (cheap, but a
/// branch). For per-frame loops over all ~1.25 M units, implement
/// [`UnitVisitor`] and call [`RawFrame::dispatch`]: the format is matched once
/// and the loop body is monomorphized for the format's [`UnitReader`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame<'a> {
    width: u32,
    height: u32,
    format: PixelFormat,
    data: &'a [u8],
}

impl<'a> RawFrame<'a> {
    /// Wraps `data` as a `width` × `height` frame in `format`.
    ///
    /// Refuses zero or odd width/height (a mosaic needs whole 2×2 units) and a
    /// buffer whose length differs from [`PixelFormat::buffer_len`].
    pub fn new(
        width: u32,
        height: u32,
        format: PixelFormat,
        data: &'a [u8],
    ) -> Result<Self, PixelError> {
        let expected = check_geometry(width, height, format)?;
        if data.len() != expected {
            return Err(PixelError::DataLength {
                format,
                width,
                height,
                expected,
                actual: data.len(),
            });
        }
        Ok(RawFrame {
            width,
            height,
            format,
            data,
        })
    }

    /// Width in raw pixels.
    #[inline]
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in raw pixels.
    #[inline]
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Pixel format of the buffer.
    #[inline]
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// The raw bytes.
    #[inline]
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Number of unit columns (width / 2).
    #[inline]
    pub fn unit_cols(&self) -> u32 {
        self.width / 2
    }

    /// Number of unit rows (height / 2).
    #[inline]
    pub fn unit_rows(&self) -> u32 {
        self.height / 2
    }

    /// Runs `visitor` with the [`UnitReader`] for this frame's format
    /// ([`Mono8Reader`], [`Mono16Reader`] for Mono12 and Mono16,
    /// [`Mono12pReader`], [`Mono12PackedReader`]). The format is matched once
    /// here, not in the visitor's loop.
    pub fn dispatch<V: UnitVisitor>(&self, visitor: V) -> V::Output {
        match self.format {
            PixelFormat::Mono8 => visitor.visit(Mono8Reader::from_frame(self)),
            PixelFormat::Mono12 | PixelFormat::Mono16 => {
                visitor.visit(Mono16Reader::from_frame(self))
            }
            PixelFormat::Mono12p => visitor.visit(Mono12pReader::from_frame(self)),
            PixelFormat::Mono12Packed => visitor.visit(Mono12PackedReader::from_frame(self)),
        }
    }

    /// The four raw codes of unit (`row`, `col`) in mosaic order
    /// `[I90, I45, I135, I0]` (see [`UnitReader::unit`]).
    ///
    /// # Panics
    /// If `row >= unit_rows()` or `col >= unit_cols()`; use
    /// [`RawFrame::get_unit`] for a checked version.
    #[inline]
    pub fn unit(&self, row: u32, col: u32) -> [u16; 4] {
        match self.format {
            PixelFormat::Mono8 => Mono8Reader::from_frame(self).unit(row, col),
            PixelFormat::Mono12 | PixelFormat::Mono16 => {
                Mono16Reader::from_frame(self).unit(row, col)
            }
            PixelFormat::Mono12p => Mono12pReader::from_frame(self).unit(row, col),
            PixelFormat::Mono12Packed => Mono12PackedReader::from_frame(self).unit(row, col),
        }
    }

    /// Checked [`RawFrame::unit`]: `None` if the unit is outside the frame.
    pub fn get_unit(&self, row: u32, col: u32) -> Option<[u16; 4]> {
        (row < self.unit_rows() && col < self.unit_cols()).then(|| self.unit(row, col))
    }

    /// The raw code of pixel (`x`, `y`).
    ///
    /// # Panics
    /// If `x >= width()` or `y >= height()`; use [`RawFrame::get_pixel`] for
    /// a checked version.
    #[inline]
    pub fn pixel(&self, x: u32, y: u32) -> u16 {
        assert!(x < self.width && y < self.height, "pixel out of range");
        let n = y as usize * self.width as usize + x as usize;
        let d = self.data;
        match self.format {
            PixelFormat::Mono8 => u16::from(d[n]),
            PixelFormat::Mono12 | PixelFormat::Mono16 => le16(d, 2 * n),
            PixelFormat::Mono12p | PixelFormat::Mono12Packed => {
                let g = n / 2 * 3;
                let pair = if self.format == PixelFormat::Mono12p {
                    unpack_12p(d[g], d[g + 1], d[g + 2])
                } else {
                    unpack_12packed(d[g], d[g + 1], d[g + 2])
                };
                pair[n % 2]
            }
        }
    }

    /// Checked [`RawFrame::pixel`]: `None` if the pixel is outside the frame.
    pub fn get_pixel(&self, x: u32, y: u32) -> Option<u16> {
        (x < self.width && y < self.height).then(|| self.pixel(x, y))
    }

    /// All pixel values, row-major, one `u16` per raw pixel.
    pub fn to_u16(&self) -> Vec<u16> {
        let d = self.data;
        match self.format {
            PixelFormat::Mono8 => d.iter().map(|&b| u16::from(b)).collect(),
            PixelFormat::Mono12 | PixelFormat::Mono16 => d
                .as_chunks::<2>()
                .0
                .iter()
                .map(|c| u16::from_le_bytes(*c))
                .collect(),
            PixelFormat::Mono12p => d
                .as_chunks::<3>()
                .0
                .iter()
                .flat_map(|&[a, b, c]| unpack_12p(a, b, c))
                .collect(),
            PixelFormat::Mono12Packed => d
                .as_chunks::<3>()
                .0
                .iter()
                .flat_map(|&[a, b, c]| unpack_12packed(a, b, c))
                .collect(),
        }
    }

    /// Checks that every pixel is at most [`PixelFormat::max_value`].
    ///
    /// Only `Mono12` can fail: its 16-bit container can hold codes above
    /// 4095, which [`RawFrame::new`] does not scan for (it would cost a pass
    /// over the frame). The error names the first offending pixel.
    pub fn check_values(&self) -> Result<(), PixelError> {
        if self.format != PixelFormat::Mono12 {
            return Ok(());
        }
        let max = self.format.max_value();
        let bad = self
            .data
            .as_chunks::<2>()
            .0
            .iter()
            .map(|c| u16::from_le_bytes(*c))
            .enumerate()
            .find(|&(_, v)| v > max);
        match bad {
            None => Ok(()),
            Some((n, value)) => {
                let w = self.width as usize;
                Err(PixelError::ValueOutOfRange {
                    x: (n % w) as u32,
                    y: (n / w) as u32,
                    value,
                    format: self.format,
                    max,
                })
            }
        }
    }
}

/// An owned raw mosaic frame; fields are public, so validate with
/// [`RawImage::as_frame`] before use.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawImage {
    /// Width in raw pixels.
    pub width: u32,
    /// Height in raw pixels.
    pub height: u32,
    /// Pixel format of `data`.
    pub format: PixelFormat,
    /// The raw bytes, laid out as the format specifies.
    pub data: Vec<u8>,
}

impl RawImage {
    /// Borrows the image as a validated [`RawFrame`].
    pub fn as_frame(&self) -> Result<RawFrame<'_>, PixelError> {
        RawFrame::new(self.width, self.height, self.format, &self.data)
    }

    /// Packs row-major pixel values (one `u16` per raw pixel) into `format`.
    ///
    /// Refuses sizes [`RawFrame::new`] would refuse, a value count other than
    /// width × height, and values above [`PixelFormat::max_value`] (the error
    /// names the first offending pixel and value).
    pub fn from_u16(
        width: u32,
        height: u32,
        format: PixelFormat,
        values: &[u16],
    ) -> Result<RawImage, PixelError> {
        let len = check_geometry(width, height, format)?;
        // Geometry passed, so width * height fits in usize.
        let expected = width as usize * height as usize;
        if values.len() != expected {
            return Err(PixelError::ValueCount {
                width,
                height,
                expected,
                actual: values.len(),
            });
        }
        let max = format.max_value();
        if let Some((n, &value)) = values.iter().enumerate().find(|&(_, &v)| v > max) {
            let w = width as usize;
            return Err(PixelError::ValueOutOfRange {
                x: (n % w) as u32,
                y: (n / w) as u32,
                value,
                format,
                max,
            });
        }
        let mut data = Vec::with_capacity(len);
        match format {
            PixelFormat::Mono8 => data.extend(values.iter().map(|&v| v as u8)),
            PixelFormat::Mono12 | PixelFormat::Mono16 => {
                data.extend(values.iter().flat_map(|v| v.to_le_bytes()))
            }
            PixelFormat::Mono12p => data.extend(
                values
                    .as_chunks::<2>()
                    .0
                    .iter()
                    .flat_map(|&[a, b]| pack_12p(a, b)),
            ),
            PixelFormat::Mono12Packed => data.extend(
                values
                    .as_chunks::<2>()
                    .0
                    .iter()
                    .flat_map(|&[a, b]| pack_12packed(a, b)),
            ),
        }
        Ok(RawImage {
            width,
            height,
            format,
            data,
        })
    }
}

#[cfg(test)]
mod tests;
