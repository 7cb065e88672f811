//! Minimal NumPy `.npy` reader and writer for little-endian float arrays.
//!
//! Writes format version 1.0, dtype `'<f8'`, C order, with the header laid
//! out byte-for-byte as `numpy.save` does (including numpy's spare spaces for
//! growing the first axis), so the files are interchangeable with numpy.
//! Reads versions 1.0, 2.0 and 3.0 with dtype `'<f8'` or `'<f4'` (widened to
//! `f64`), C order only. The header dict is parsed by a small strict parser
//! of the Python literal numpy writes.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

/// The six magic bytes every `.npy` file starts with.
const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// Header alignment numpy uses (magic + lengths + header dict).
const ALIGN: usize = 64;
/// numpy's spare room for the first axis to grow in place.
const GROWTH_AXIS_MAX_DIGITS: usize = 21;
/// Largest number of dimensions accepted (numpy's `NPY_MAXDIMS`).
pub const MAX_DIMS: usize = 64;
/// Largest header accepted when reading; numpy itself refuses more than
/// 10,000 bytes by default.
pub const MAX_HEADER_LEN: usize = 1 << 20;

/// Errors from reading or writing `.npy` data.
#[derive(Debug, Error)]
pub enum NpyError {
    /// An I/O error while reading or writing.
    #[error("I/O error while {context}: {source}")]
    Io {
        /// What was being done.
        context: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The data does not start with the `.npy` magic.
    #[error("not a .npy file: starts with {found:02x?}, expected 93 4e 55 4d 50 59 (\\x93NUMPY)")]
    BadMagic {
        /// The first bytes found.
        found: Vec<u8>,
    },
    /// The data ends early.
    #[error("truncated .npy data: {what} needs {expected} bytes, only {actual} present")]
    Truncated {
        /// Which part was being read.
        what: &'static str,
        /// Bytes needed.
        expected: u64,
        /// Bytes present.
        actual: u64,
    },
    /// A format version other than 1.0, 2.0, 3.0.
    #[error("unsupported .npy format version {major}.{minor}; supported: 1.0, 2.0, 3.0")]
    UnsupportedVersion {
        /// Major version byte.
        major: u8,
        /// Minor version byte.
        minor: u8,
    },
    /// The declared header length is implausibly large.
    #[error(".npy header length {len} exceeds the limit of {max} bytes")]
    HeaderTooLong {
        /// Declared length.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// The header dict is not the literal numpy writes.
    #[error("malformed .npy header: {reason} (header: {header:?})")]
    MalformedHeader {
        /// What is wrong.
        reason: String,
        /// The header text.
        header: String,
    },
    /// The dtype is not `'<f8'` or `'<f4'`.
    #[error("unsupported .npy dtype {descr:?}: {reason}")]
    UnsupportedDtype {
        /// The `descr` value.
        descr: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The array is stored in Fortran (column-major) order.
    #[error("unsupported .npy array: fortran_order is True (column-major); only C order is read")]
    FortranOrder,
    /// Too many dimensions.
    #[error(".npy shape has {ndim} dimensions; at most {max} are supported")]
    TooManyDims {
        /// Number of dimensions.
        ndim: usize,
        /// Limit.
        max: usize,
    },
    /// The element or byte count of the shape overflows.
    #[error(".npy shape {shape:?} is absurd: its size overflows")]
    ShapeOverflow {
        /// The shape as written.
        shape: Vec<u64>,
    },
    /// `write_f64` was given data whose length is not the product of the shape.
    #[error("shape {shape:?} holds {expected} elements, but {actual} values were given")]
    ShapeMismatch {
        /// The shape.
        shape: Vec<usize>,
        /// Product of the shape, or a note that it overflows.
        expected: String,
        /// Number of values.
        actual: usize,
    },
    /// Bytes remain after the array in a `.npy` file.
    #[error("{extra} unexpected byte(s) after the array data")]
    TrailingData {
        /// Number of extra bytes (at least).
        extra: u64,
    },
    /// An error in a named file.
    #[error("{}: {source}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// The error.
        source: Box<NpyError>,
    },
}

fn io_err(context: &'static str) -> impl FnOnce(std::io::Error) -> NpyError {
    move |source| NpyError::Io { context, source }
}

/// Formats a shape as the Python tuple numpy writes: `()`, `(3,)`, `(2, 3)`.
fn shape_repr(shape: &[usize]) -> String {
    match shape {
        [] => "()".to_owned(),
        [n] => format!("({n},)"),
        _ => {
            let parts: Vec<String> = shape.iter().map(|n| n.to_string()).collect();
            format!("({})", parts.join(", "))
        }
    }
}

/// The complete version-1.0 preamble (magic, version, length, padded dict)
/// for a C-order `'<f8'` array of `shape`, identical to numpy's.
fn header_bytes(shape: &[usize]) -> Result<Vec<u8>, NpyError> {
    if shape.len() > MAX_DIMS {
        return Err(NpyError::TooManyDims {
            ndim: shape.len(),
            max: MAX_DIMS,
        });
    }
    let mut dict = format!(
        "{{'descr': '<f8', 'fortran_order': False, 'shape': {}, }}",
        shape_repr(shape)
    );
    if let Some(first) = shape.first() {
        let digits = first.to_string().len();
        dict.push_str(&" ".repeat(GROWTH_AXIS_MAX_DIGITS.saturating_sub(digits)));
    }
    let unpadded = MAGIC.len() + 2 + 2 + dict.len() + 1; // +1 for '\n'
    let pad = (ALIGN - unpadded % ALIGN) % ALIGN;
    dict.push_str(&" ".repeat(pad));
    dict.push('\n');
    // At most 64 dims of 20 digits: far below u16::MAX.
    let len = u16::try_from(dict.len()).map_err(|_| NpyError::TooManyDims {
        ndim: shape.len(),
        max: MAX_DIMS,
    })?;
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    Ok(out)
}

/// Refuses `data` whose length is not the product of `shape`.
fn check_shape(shape: &[usize], data: &[f64]) -> Result<(), NpyError> {
    let count = shape.iter().try_fold(1usize, |acc, &n| acc.checked_mul(n));
    if count != Some(data.len()) {
        return Err(NpyError::ShapeMismatch {
            shape: shape.to_vec(),
            expected: count
                .map_or_else(|| "an overflowing number of".to_owned(), |c| c.to_string()),
            actual: data.len(),
        });
    }
    if shape.len() > MAX_DIMS {
        return Err(NpyError::TooManyDims {
            ndim: shape.len(),
            max: MAX_DIMS,
        });
    }
    Ok(())
}

/// Writes `data` as a C-order `'<f8'` array of `shape` in `.npy` format 1.0,
/// header padded as numpy pads it (magic + header a multiple of 64 bytes,
/// ending in `'\n'`). Refuses `data.len()` ≠ product of `shape`.
pub fn write_f64<W: Write>(mut w: W, shape: &[usize], data: &[f64]) -> Result<(), NpyError> {
    check_shape(shape, data)?;
    let header = header_bytes(shape)?;
    w.write_all(&header)
        .map_err(io_err("writing .npy header"))?;
    let mut buf = Vec::with_capacity(8 * 8192);
    for chunk in data.chunks(8192) {
        buf.clear();
        buf.extend(chunk.iter().flat_map(|v| v.to_le_bytes()));
        w.write_all(&buf).map_err(io_err("writing .npy data"))?;
    }
    w.flush().map_err(io_err("flushing .npy data"))
}

/// Reads up to `buf.len()` bytes, returning how many were read before EOF.
fn read_full<R: Read>(r: &mut R, buf: &mut [u8], context: &'static str) -> Result<usize, NpyError> {
    let mut n = 0;
    while let Some(rest) = buf.get_mut(n..).filter(|rest| !rest.is_empty()) {
        match r.read(rest) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(NpyError::Io { context, source: e }),
        }
    }
    Ok(n)
}

fn read_exact_or_truncated<R: Read>(
    r: &mut R,
    buf: &mut [u8],
    what: &'static str,
) -> Result<(), NpyError> {
    let n = read_full(r, buf, "reading .npy data")?;
    if n < buf.len() {
        return Err(NpyError::Truncated {
            what,
            expected: buf.len() as u64,
            actual: n as u64,
        });
    }
    Ok(())
}

/// Element type of the array being read.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Dtype {
    F8,
    F4,
}

impl Dtype {
    fn size(self) -> usize {
        match self {
            Dtype::F8 => 8,
            Dtype::F4 => 4,
        }
    }
}

/// The three header fields.
#[derive(Debug, PartialEq)]
struct Header {
    dtype: Dtype,
    shape: Vec<usize>,
}

/// Strict parser for the header dict literal.
struct Parser<'h> {
    text: &'h str,
    pos: usize,
}

/// A parsed value of the dict.
enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<u64>),
}

impl<'h> Parser<'h> {
    fn fail(&self, reason: impl Into<String>) -> NpyError {
        NpyError::MalformedHeader {
            reason: reason.into(),
            header: self.text.to_owned(),
        }
    }

    fn rest(&self) -> &'h str {
        self.text.get(self.pos..).unwrap_or_default()
    }

    fn skip_ws(&mut self) {
        let rest = self.rest();
        self.pos += rest.len() - rest.trim_start_matches([' ', '\t', '\n', '\r']).len();
    }

    fn peek(&mut self) -> Option<char> {
        self.skip_ws();
        self.rest().chars().next()
    }

    fn expect(&mut self, c: char) -> Result<(), NpyError> {
        match self.peek() {
            Some(found) if found == c => {
                self.pos += c.len_utf8();
                Ok(())
            }
            Some(found) => Err(self.fail(format!(
                "expected {c:?} at byte {}, found {found:?}",
                self.pos
            ))),
            None => Err(self.fail(format!("expected {c:?}, found end of header"))),
        }
    }

    fn string(&mut self) -> Result<String, NpyError> {
        let quote = match self.peek() {
            Some(q @ ('\'' | '"')) => q,
            _ => return Err(self.fail(format!("expected a quoted string at byte {}", self.pos))),
        };
        self.pos += 1;
        let rest = self.rest();
        let end = rest
            .find(quote)
            .ok_or_else(|| self.fail("unterminated string"))?;
        let s = rest.get(..end).unwrap_or_default();
        if s.contains('\\') {
            return Err(self.fail("escape sequences in strings are not supported"));
        }
        self.pos += end + 1;
        Ok(s.to_owned())
    }

    fn word(&mut self) -> &'h str {
        self.skip_ws();
        let rest = self.rest();
        let len = rest
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(rest.len());
        self.pos += len;
        rest.get(..len).unwrap_or_default()
    }

    fn tuple(&mut self) -> Result<Vec<u64>, NpyError> {
        self.expect('(')?;
        let mut items = Vec::new();
        let mut trailing_comma = false;
        loop {
            if self.peek() == Some(')') {
                self.pos += 1;
                break;
            }
            let w = self.word();
            if w.is_empty() || !w.bytes().all(|b| b.is_ascii_digit()) {
                return Err(self.fail(format!("shape entry {w:?} is not a non-negative integer")));
            }
            let n: u64 = w
                .parse()
                .map_err(|_| self.fail(format!("shape entry {w} does not fit in 64 bits")))?;
            items.push(n);
            if items.len() > MAX_DIMS {
                return Err(NpyError::TooManyDims {
                    ndim: items.len(),
                    max: MAX_DIMS,
                });
            }
            match self.peek() {
                Some(',') => {
                    self.pos += 1;
                    trailing_comma = true;
                }
                Some(')') => {
                    self.pos += 1;
                    trailing_comma = false;
                    break;
                }
                _ => return Err(self.fail("expected ',' or ')' in shape tuple")),
            }
        }
        if items.len() == 1 && !trailing_comma {
            return Err(self.fail(
                "shape (n) is an integer, not a tuple; a one-element tuple is written (n,)",
            ));
        }
        Ok(items)
    }

    fn value(&mut self, key: &str) -> Result<Value, NpyError> {
        match self.peek() {
            Some('\'' | '"') => Ok(Value::Str(self.string()?)),
            Some('(') => Ok(Value::Tuple(self.tuple()?)),
            Some('[') if key == "descr" => {
                Err(self.fail("structured dtypes (a list descr) are not supported"))
            }
            Some('[') => Err(self.fail(format!("key '{key}' holds a list"))),
            _ => match self.word() {
                "True" => Ok(Value::Bool(true)),
                "False" => Ok(Value::Bool(false)),
                w => Err(self.fail(format!("unexpected value {w:?}"))),
            },
        }
    }

    fn header(mut self) -> Result<Header, NpyError> {
        let (mut descr, mut fortran, mut shape) = (None, None, None);
        self.expect('{')?;
        loop {
            if self.peek() == Some('}') {
                self.pos += 1;
                break;
            }
            let key = self.string()?;
            if !matches!(key.as_str(), "descr" | "fortran_order" | "shape") {
                return Err(self.fail(format!("unexpected key '{key}'")));
            }
            self.expect(':')?;
            let value = self.value(&key)?;
            let slot_taken = match (key.as_str(), value) {
                ("descr", Value::Str(s)) => descr.replace(s).is_some(),
                ("fortran_order", Value::Bool(b)) => fortran.replace(b).is_some(),
                ("shape", Value::Tuple(t)) => shape.replace(t).is_some(),
                ("descr" | "fortran_order" | "shape", _) => {
                    return Err(self.fail(format!("key '{key}' has a value of the wrong type")))
                }
                _ => return Err(self.fail(format!("unexpected key '{key}'"))),
            };
            if slot_taken {
                return Err(self.fail(format!("key '{key}' appears twice")));
            }
            match self.peek() {
                Some(',') => self.pos += 1,
                Some('}') => {
                    self.pos += 1;
                    break;
                }
                _ => return Err(self.fail("expected ',' or '}' after a value")),
            }
        }
        if self.peek().is_some() {
            return Err(self.fail("text after the closing '}'"));
        }
        let descr = descr.ok_or_else(|| self.fail("missing key 'descr'"))?;
        let fortran = fortran.ok_or_else(|| self.fail("missing key 'fortran_order'"))?;
        let shape = shape.ok_or_else(|| self.fail("missing key 'shape'"))?;
        let dtype = parse_descr(&descr)?;
        if fortran {
            return Err(NpyError::FortranOrder);
        }
        let overflow = || NpyError::ShapeOverflow {
            shape: shape.clone(),
        };
        let shape = shape
            .iter()
            .map(|&n| usize::try_from(n).map_err(|_| overflow()))
            .collect::<Result<Vec<usize>, _>>()?;
        Ok(Header { dtype, shape })
    }
}

fn parse_descr(descr: &str) -> Result<Dtype, NpyError> {
    let refuse = |reason| {
        Err(NpyError::UnsupportedDtype {
            descr: descr.to_owned(),
            reason,
        })
    };
    match descr {
        "<f8" => Ok(Dtype::F8),
        "<f4" => Ok(Dtype::F4),
        ">f8" | ">f4" | ">f2" | ">f16" => refuse("big-endian floats are not supported"),
        "|O" | "O" | "<O" | ">O" => refuse("object arrays are not supported"),
        _ => refuse("only little-endian float64 '<f8' and float32 '<f4' are supported"),
    }
}

/// Parses the header text of a `.npy` file.
fn parse_header(text: &str) -> Result<Header, NpyError> {
    Parser { text, pos: 0 }.header()
}

/// Reads a C-order `'<f8'` or `'<f4'` array in `.npy` format 1.0, 2.0 or
/// 3.0, returning its shape and its values (float32 widened to f64).
///
/// Refuses other versions, dtypes (big-endian, object, integer, structured),
/// Fortran order, a malformed header, a shape whose size overflows, and a
/// body shorter than the shape requires. The body is read incrementally, so
/// a header claiming a huge shape over a short body fails without allocating
/// the claimed size. Stops right after the array: bytes after it are left in
/// `r` (numpy allows several arrays in one stream); [`read_f64_file`]
/// refuses them.
pub fn read_f64<R: Read>(mut r: R) -> Result<(Vec<usize>, Vec<f64>), NpyError> {
    let mut pre = [0u8; 8];
    let n = read_full(&mut r, &mut pre, "reading .npy magic")?;
    let head = pre.get(..n.min(6)).unwrap_or_default();
    if MAGIC.get(..head.len()) != Some(head) {
        return Err(NpyError::BadMagic {
            found: head.to_vec(),
        });
    }
    if n < 6 {
        return Err(NpyError::Truncated {
            what: "magic",
            expected: 6,
            actual: n as u64,
        });
    }
    if n < 8 {
        return Err(NpyError::Truncated {
            what: "version",
            expected: 8,
            actual: n as u64,
        });
    }
    let (major, minor) = (pre[6], pre[7]);
    let header_len = match (major, minor) {
        (1, 0) => {
            let mut b = [0u8; 2];
            read_exact_or_truncated(&mut r, &mut b, "header length")?;
            usize::from(u16::from_le_bytes(b))
        }
        (2, 0) | (3, 0) => {
            let mut b = [0u8; 4];
            read_exact_or_truncated(&mut r, &mut b, "header length")?;
            usize::try_from(u32::from_le_bytes(b)).unwrap_or(usize::MAX)
        }
        _ => return Err(NpyError::UnsupportedVersion { major, minor }),
    };
    if header_len > MAX_HEADER_LEN {
        return Err(NpyError::HeaderTooLong {
            len: header_len,
            max: MAX_HEADER_LEN,
        });
    }
    let mut raw = vec![0u8; header_len];
    read_exact_or_truncated(&mut r, &mut raw, "header")?;
    let text = if major == 3 {
        String::from_utf8(raw).map_err(|_| NpyError::MalformedHeader {
            reason: "version 3.0 header is not valid UTF-8".to_owned(),
            header: String::new(),
        })?
    } else {
        // Versions 1.0 and 2.0 are latin-1.
        raw.iter().map(|&b| char::from(b)).collect()
    };
    let header = parse_header(&text)?;
    let overflow = || NpyError::ShapeOverflow {
        shape: header.shape.iter().map(|&n| n as u64).collect(),
    };
    let count = header
        .shape
        .iter()
        .try_fold(1usize, |acc, &n| acc.checked_mul(n))
        .ok_or_else(overflow)?;
    let size = header.dtype.size();
    let nbytes = count.checked_mul(size).ok_or_else(overflow)?;
    let nbytes_u64 = u64::try_from(nbytes).map_err(|_| overflow())?;

    // Read the body through `take`, letting the buffer grow only as data
    // actually arrives.
    let mut body = Vec::with_capacity(nbytes.min(1 << 24));
    (&mut r)
        .take(nbytes_u64)
        .read_to_end(&mut body)
        .map_err(io_err("reading .npy data"))?;
    if body.len() < nbytes {
        return Err(NpyError::Truncated {
            what: "array data",
            expected: nbytes_u64,
            actual: body.len() as u64,
        });
    }
    let values: Vec<f64> = match header.dtype {
        Dtype::F8 => body
            .as_chunks::<8>()
            .0
            .iter()
            .map(|c| f64::from_le_bytes(*c))
            .collect(),
        Dtype::F4 => body
            .as_chunks::<4>()
            .0
            .iter()
            .map(|c| f64::from(f32::from_le_bytes(*c)))
            .collect(),
    };
    Ok((header.shape, values))
}

fn in_file(path: &Path) -> impl FnOnce(NpyError) -> NpyError + '_ {
    move |e| NpyError::File {
        path: path.to_owned(),
        source: Box::new(e),
    }
}

/// Writes a `.npy` file with [`write_f64`]; errors name the path. The shape
/// is checked before the file is created, so a refused call leaves any
/// existing file untouched.
pub fn write_f64_file(path: &Path, shape: &[usize], data: &[f64]) -> Result<(), NpyError> {
    check_shape(shape, data).map_err(in_file(path))?;
    let file = File::create(path)
        .map_err(io_err("creating the file"))
        .map_err(in_file(path))?;
    write_f64(BufWriter::new(file), shape, data).map_err(in_file(path))
}

/// Reads a `.npy` file with [`read_f64`], refusing bytes after the array;
/// errors name the path.
pub fn read_f64_file(path: &Path) -> Result<(Vec<usize>, Vec<f64>), NpyError> {
    let (file, _) = crate::formats::input_file::open_regular(path)
        .map_err(io_err("opening the file"))
        .map_err(in_file(path))?;
    let mut r = BufReader::new(file);
    let out = read_f64(&mut r).map_err(in_file(path))?;
    let mut extra = [0u8; 1];
    let n = read_full(&mut r, &mut extra, "reading .npy data").map_err(in_file(path))?;
    if n > 0 {
        return Err(in_file(path)(NpyError::TrailingData { extra: n as u64 }));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(header: &str, body: &[u8], version: u8) -> Vec<u8> {
        let mut v = MAGIC.to_vec();
        v.extend_from_slice(&[version, 0]);
        if version == 1 {
            v.extend_from_slice(&(header.len() as u16).to_le_bytes());
        } else {
            v.extend_from_slice(&(header.len() as u32).to_le_bytes());
        }
        v.extend_from_slice(header.as_bytes());
        v.extend_from_slice(body);
        v
    }

    fn f8_body(values: &[f64]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn header_bytes_match_numpy_for_2x3() {
        let mut out = Vec::new();
        write_f64(&mut out, &[2, 3], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        // numpy 2.4: np.save(f, np.arange(6.0).reshape(2, 3)) -> 128-byte preamble.
        let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
        let mut expect = b"\x93NUMPY\x01\x00v\x00".to_vec();
        expect.extend_from_slice(dict.as_bytes());
        expect.extend(std::iter::repeat_n(b' ', 128 - 10 - dict.len() - 1));
        expect.push(b'\n');
        assert_eq!(expect.len(), 128);
        assert_eq!(&out[..128], &expect[..]);
        assert_eq!(out.len(), 128 + 48);
        assert_eq!(&out[128..136], &0.0f64.to_le_bytes());
        assert_eq!(&out[168..176], &5.0f64.to_le_bytes());
    }

    #[test]
    fn header_lengths_match_numpy() {
        // numpy 2.4 preamble lengths for (), (3,), (126000, 22).
        for shape in [&[][..], &[3], &[126_000, 22]] {
            let h = header_bytes(shape).unwrap();
            assert_eq!(h.len(), 128, "{shape:?}");
            assert_eq!(h.last(), Some(&b'\n'));
            assert_eq!(h[8..10], [118, 0]);
        }
        let h = header_bytes(&[]).unwrap();
        assert!(h.starts_with(
            b"\x93NUMPY\x01\x00v\x00{'descr': '<f8', 'fortran_order': False, 'shape': (), }"
        ));
        let h = header_bytes(&[3]).unwrap();
        assert!(String::from_utf8_lossy(&h).contains("'shape': (3,), }"));
    }

    #[test]
    fn round_trip() {
        let data: Vec<f64> = (0..24).map(|i| f64::from(i) * 0.5 - 3.25).collect();
        let mut out = Vec::new();
        write_f64(&mut out, &[2, 3, 4], &data).unwrap();
        assert_eq!(out.len() % 8, 0);
        let (shape, back) = read_f64(&out[..]).unwrap();
        assert_eq!(shape, vec![2, 3, 4]);
        assert_eq!(back, data);
        // Special values survive bit-exactly.
        let special = [f64::NAN, f64::INFINITY, -0.0, f64::MIN_POSITIVE, 1e300];
        let mut out = Vec::new();
        write_f64(&mut out, &[5], &special).unwrap();
        let (_, back) = read_f64(&out[..]).unwrap();
        let bits: Vec<u64> = back.iter().map(|v| v.to_bits()).collect();
        let expect: Vec<u64> = special.iter().map(|v| v.to_bits()).collect();
        assert_eq!(bits, expect);
        // Scalar and empty arrays.
        let mut out = Vec::new();
        write_f64(&mut out, &[], &[7.5]).unwrap();
        assert_eq!(read_f64(&out[..]).unwrap(), (vec![], vec![7.5]));
        let mut out = Vec::new();
        write_f64(&mut out, &[0, 22], &[]).unwrap();
        assert_eq!(read_f64(&out[..]).unwrap(), (vec![0, 22], vec![]));
    }

    #[test]
    fn write_refuses_shape_mismatch() {
        let err = write_f64(Vec::new(), &[2, 3], &[1.0; 5]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "shape [2, 3] holds 6 elements, but 5 values were given"
        );
        assert!(matches!(
            write_f64(Vec::new(), &[usize::MAX, 2], &[]),
            Err(NpyError::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn reads_f4_and_v2_v3_and_any_key_order() {
        let body: Vec<u8> = [1.5f32, -2.0, 0.1]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let h = "{'shape': (3,), 'fortran_order': False, 'descr': '<f4'}\n";
        let (shape, v) = read_f64(&npy(h, &body, 1)[..]).unwrap();
        assert_eq!(shape, vec![3]);
        assert_eq!(v, vec![1.5, -2.0, f64::from(0.1f32)]);
        let h = "{\"descr\": \"<f8\", \"fortran_order\": False, \"shape\": (1, 2)}";
        for version in [2, 3] {
            let (shape, v) = read_f64(&npy(h, &f8_body(&[4.0, 5.0]), version)[..]).unwrap();
            assert_eq!((shape, v), (vec![1, 2], vec![4.0, 5.0]));
        }
    }

    fn read_err(bytes: &[u8]) -> String {
        read_f64(bytes).unwrap_err().to_string()
    }

    #[test]
    fn refusals() {
        let ok = "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }";
        let one = f8_body(&[1.0]);
        assert!(read_f64(&npy(ok, &one, 1)[..]).is_ok());

        let e = read_err(&npy(
            "{'descr': '<f8', 'fortran_order': True, 'shape': (1,), }",
            &one,
            1,
        ));
        assert!(e.contains("fortran_order is True"), "{e}");
        let e = read_err(&npy(
            "{'descr': '>f8', 'fortran_order': False, 'shape': (1,), }",
            &one,
            1,
        ));
        assert!(e.contains("\">f8\": big-endian"), "{e}");
        let e = read_err(&npy(
            "{'descr': '|O', 'fortran_order': False, 'shape': (1,), }",
            &one,
            1,
        ));
        assert!(e.contains("object arrays"), "{e}");
        let e = read_err(&npy(
            "{'descr': '|u1', 'fortran_order': False, 'shape': (1,), }",
            &one,
            1,
        ));
        assert!(e.contains("unsupported .npy dtype \"|u1\""), "{e}");
        let e = read_err(&npy(
            "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (1,), }",
            &one,
            1,
        ));
        assert!(e.contains("structured dtypes"), "{e}");

        let mut v4 = npy(ok, &one, 1);
        v4[6] = 4;
        assert_eq!(
            read_err(&v4),
            "unsupported .npy format version 4.0; supported: 1.0, 2.0, 3.0"
        );
        let mut v11 = npy(ok, &one, 1);
        v11[7] = 1;
        assert!(read_err(&v11).contains("version 1.1"));

        let e = read_err(b"PK\x03\x04zipfile");
        assert!(
            e.starts_with("not a .npy file: starts with [50, 4b, 03, 04, 7a, 69]"),
            "{e}"
        );
        assert_eq!(
            read_err(b"\x93NUM"),
            "truncated .npy data: magic needs 6 bytes, only 4 present"
        );
        assert!(read_err(b"").contains("magic needs 6 bytes, only 0"));
    }

    #[test]
    fn truncated_body_and_header() {
        let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), }";
        let e = read_err(&npy(h, &f8_body(&[1.0, 2.0, 3.0]), 1));
        assert_eq!(
            e,
            "truncated .npy data: array data needs 32 bytes, only 24 present"
        );
        let full = npy(h, &[], 1);
        let e = read_err(&full[..full.len() - 5]);
        assert!(e.contains("header needs"), "{e}");
        let e = read_err(&full[..9]);
        assert!(e.contains("header length needs 2 bytes, only 1"), "{e}");
    }

    #[test]
    fn absurd_shapes_fail_before_allocating() {
        let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296), }";
        assert!(read_err(&npy(h, &[], 1)).contains("is absurd"));
        let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (2305843009213693952,), }";
        assert!(read_err(&npy(h, &[], 1)).contains("is absurd"));
        let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (99999999999999999999,), }";
        assert!(read_err(&npy(h, &[], 1)).contains("does not fit in 64 bits"));
        // Large but representable claim over a tiny body: truncated, not OOM.
        let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }";
        let e = read_err(&npy(h, &f8_body(&[1.0]), 1));
        assert_eq!(
            e,
            "truncated .npy data: array data needs 8000000000000 bytes, only 8 present"
        );
        // Huge declared header length.
        let mut v = MAGIC.to_vec();
        v.extend_from_slice(&[2, 0]);
        v.extend_from_slice(&u32::MAX.to_le_bytes());
        assert!(read_err(&v).contains("exceeds the limit"));
        let dims = vec!["1"; 65].join(", ");
        let h = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({dims}), }}");
        assert!(read_err(&npy(&h, &[], 1)).contains("65 dimensions"));
    }

    #[test]
    fn malformed_headers() {
        let cases = [
            ("'descr': '<f8'", "expected '{'"),
            (
                "{'descr': '<f8', 'fortran_order': False}",
                "missing key 'shape'",
            ),
            (
                "{'descr': '<f8', 'shape': (1,)}",
                "missing key 'fortran_order'",
            ),
            (
                "{'descr': '<f8', 'descr': '<f8', 'fortran_order': False, 'shape': (1,)}",
                "appears twice",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), 'x': 1}",
                "unexpected key 'x'",
            ),
            (
                "{'descr': '<f8', 'fortran_order': 0, 'shape': (1,)}",
                "unexpected value \"0\"",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': [1]}",
                "key 'shape' holds a list",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1)}",
                "not a tuple",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (-1,)}",
                "not a non-negative integer",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1,,)}",
                "not a non-negative integer",
            ),
            (
                "{'descr': '<f8', 'fortran_order': 'no', 'shape': (1,)}",
                "wrong type",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1,)} x",
                "text after the closing",
            ),
            ("{'descr: '<f8'}", "unexpected key 'descr: '"),
            ("{'descr", "unterminated string"),
            ("{'descr' '<f8'}", "expected ':'"),
        ];
        for (h, want) in cases {
            let e = read_err(&npy(h, &f8_body(&[1.0]), 1));
            assert!(e.starts_with("malformed .npy header: "), "{h}: {e}");
            assert!(e.contains(want), "{h}: {e}");
        }
    }

    #[test]
    fn stream_of_two_arrays() {
        let mut out = Vec::new();
        write_f64(&mut out, &[1], &[1.0]).unwrap();
        write_f64(&mut out, &[2], &[2.0, 3.0]).unwrap();
        let mut r = &out[..];
        assert_eq!(read_f64(&mut r).unwrap(), (vec![1], vec![1.0]));
        assert_eq!(read_f64(&mut r).unwrap(), (vec![2], vec![2.0, 3.0]));
        assert!(r.is_empty());
    }

    #[test]
    fn files_name_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cal.npy");
        write_f64_file(&path, &[2, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(
            read_f64_file(&path).unwrap(),
            (vec![2, 2], vec![1.0, 2.0, 3.0, 4.0])
        );
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.push(0);
        std::fs::write(&path, &bytes).unwrap();
        let e = read_f64_file(&path).unwrap_err().to_string();
        assert!(
            e.ends_with("cal.npy: 1 unexpected byte(s) after the array data"),
            "{e}"
        );
        bytes.truncate(bytes.len() - 9);
        std::fs::write(&path, &bytes).unwrap();
        let e = read_f64_file(&path).unwrap_err().to_string();
        assert!(
            e.contains("cal.npy: truncated .npy data: array data needs 32 bytes, only 24"),
            "{e}"
        );
        let missing = dir.path().join("missing.npy");
        let e = read_f64_file(&missing).unwrap_err().to_string();
        assert!(
            e.contains("missing.npy: I/O error while opening the file"),
            "{e}"
        );
        let e = write_f64_file(&dir.path().join("no/x.npy"), &[1], &[1.0])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x.npy: I/O error while creating the file"),
            "{e}"
        );
        let e = write_f64_file(&path, &[3], &[1.0]).unwrap_err().to_string();
        assert!(e.contains("cal.npy: shape [3] holds 3 elements"), "{e}");
    }
}
