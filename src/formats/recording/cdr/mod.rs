//! A minimal CDR (XCDR1) encoder and decoder for the ROS 2 messages a recording holds:
//! `sensor_msgs/msg/Image` and `sensor_msgs/msg/Imu` here, `sensor_msgs/msg/CameraInfo` in
//! [`camera_info`], and the `skycompass_msgs` types in [`skycompass`].
//!
//! Encoding is little-endian with the encapsulation header `[0x00, 0x01, 0x00, 0x00]`.
//! Primitives are aligned to their size (doubles to 8) counted from the first byte after the
//! 4-byte header; a string is a `u32` length that includes the NUL terminator, the bytes, then
//! the NUL; a sequence is a `u32` element count then the elements; fixed arrays have no count.
//! Decoding also accepts big-endian encapsulation (`[0x00, 0x00, …]`) and checks every length
//! against the buffer.

use thiserror::Error;

pub mod camera_info;
pub mod skycompass;

pub use camera_info::{decode_camera_info, encode_camera_info, CameraInfoMsg, RegionOfInterest};
pub use skycompass::{
    decode_frame_metadata, decode_heading, encode_frame_metadata, encode_heading, FrameMetadataMsg,
    HeadingMsg,
};

/// Errors from decoding a CDR message.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrError {
    /// The buffer is shorter than the 4-byte encapsulation header.
    #[error("CDR message of {len} bytes is shorter than its 4-byte encapsulation header")]
    NoHeader {
        /// Length of the buffer.
        len: usize,
    },
    /// The encapsulation is not plain CDR (e.g. parameter-list or XCDR2).
    #[error(
        "unsupported CDR encapsulation {:#04x} {:#04x} (supported: 0x00 0x01 little-endian CDR, \
         0x00 0x00 big-endian CDR)",
        .0[0],
        .0[1]
    )]
    Encapsulation([u8; 2]),
    /// A field runs past the end of the buffer.
    #[error(
        "CDR field `{field}` needs {needed} bytes at offset {offset}, but the message body has \
         only {available}"
    )]
    UnexpectedEnd {
        /// The field being read.
        field: &'static str,
        /// Offset of the field after the encapsulation header.
        offset: usize,
        /// Bytes the field needs.
        needed: u64,
        /// Bytes left in the body.
        available: usize,
    },
    /// A string does not end with its NUL terminator.
    #[error("CDR string `{field}` of length {len} does not end with a NUL byte")]
    StringNotTerminated {
        /// The field.
        field: &'static str,
        /// Its length as encoded.
        len: u32,
    },
    /// A string is not UTF-8.
    #[error("CDR string `{field}` is not valid UTF-8")]
    InvalidUtf8 {
        /// The field.
        field: &'static str,
    },
    /// A `bool` byte is neither 0 nor 1.
    #[error("CDR bool `{field}` is {value}, neither 0 nor 1")]
    InvalidBool {
        /// The field.
        field: &'static str,
        /// The byte found.
        value: u8,
    },
}

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: i32,
    /// Nanoseconds within the second, `0..1_000_000_000`.
    pub nanosec: u32,
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame.
    pub frame_id: String,
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ImageMsg {
    /// Stamp and frame.
    pub header: Header,
    /// Number of rows.
    pub height: u32,
    /// Number of columns.
    pub width: u32,
    /// Pixel encoding (`"mono8"`, `"mono16"`, …).
    pub encoding: String,
    /// 1 if multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// `step × height` bytes.
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/Imu`. Vectors are `[x, y, z]`, the quaternion `[x, y, z, w]`, covariances
/// row-major 3×3.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImuMsg {
    /// Stamp and frame.
    pub header: Header,
    /// Orientation quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
    /// Orientation covariance; element 0 = −1 means "no orientation".
    pub orientation_covariance: [f64; 9],
    /// Angular velocity, rad/s.
    pub angular_velocity: [f64; 3],
    /// Angular velocity covariance; element 0 = −1 means "not provided".
    pub angular_velocity_covariance: [f64; 9],
    /// Linear acceleration, m/s².
    pub linear_acceleration: [f64; 3],
    /// Linear acceleration covariance; element 0 = −1 means "not provided".
    pub linear_acceleration_covariance: [f64; 9],
}

/// The little-endian CDR encapsulation header.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Little-endian XCDR1 writer; offsets count from the byte after the encapsulation header.
struct Encoder {
    buf: Vec<u8>,
}

impl Encoder {
    fn with_capacity(body: usize) -> Self {
        let mut buf = Vec::with_capacity(body.saturating_add(4));
        buf.extend_from_slice(&ENCAPSULATION_LE);
        Encoder { buf }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn i64(&mut self, v: i64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A fixed-size `float64[N]`: the doubles, no count.
    fn f64_array(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }

    /// A `float64[]`: the count, then the doubles.
    fn f64_seq(&mut self, v: &[f64]) {
        self.len(v.len());
        self.f64_array(v);
    }

    /// Writes a length as `u32`, saturating: callers keep lengths below 4 GiB.
    fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    fn bytes(&mut self, b: &[u8]) {
        self.len(b.len());
        self.buf.extend_from_slice(b);
    }

    fn header(&mut self, h: &Header) {
        self.i32(h.stamp.sec);
        self.u32(h.stamp.nanosec);
        self.string(&h.frame_id);
    }
}

/// Encodes an image as little-endian CDR with its encapsulation header.
///
/// Strings and `data` longer than `u32::MAX` bytes cannot be represented; callers keep them
/// far below that (a frame is a few MiB).
pub fn encode_image(msg: &ImageMsg) -> Vec<u8> {
    let mut e = Encoder::with_capacity(
        msg.data.len() + msg.header.frame_id.len() + msg.encoding.len() + 48,
    );
    e.header(&msg.header);
    e.u32(msg.height);
    e.u32(msg.width);
    e.string(&msg.encoding);
    e.u8(msg.is_bigendian);
    e.u32(msg.step);
    e.bytes(&msg.data);
    e.buf
}

/// Encodes an IMU sample as little-endian CDR with its encapsulation header.
pub fn encode_imu(msg: &ImuMsg) -> Vec<u8> {
    let mut e = Encoder::with_capacity(msg.header.frame_id.len() + 320);
    e.header(&msg.header);
    for v in msg
        .orientation
        .iter()
        .chain(&msg.orientation_covariance)
        .chain(&msg.angular_velocity)
        .chain(&msg.angular_velocity_covariance)
        .chain(&msg.linear_acceleration)
        .chain(&msg.linear_acceleration_covariance)
    {
        e.f64(*v);
    }
    e.buf
}

/// XCDR1 reader over the body after the encapsulation header.
struct Decoder<'a> {
    body: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl<'a> Decoder<'a> {
    fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        let (head, body) = data
            .split_first_chunk::<4>()
            .ok_or(CdrError::NoHeader { len: data.len() })?;
        let big_endian = match [head[0], head[1]] {
            [0x00, 0x01] => false,
            [0x00, 0x00] => true,
            other => return Err(CdrError::Encapsulation(other)),
        };
        Ok(Decoder {
            body,
            pos: 0,
            big_endian,
        })
    }

    /// Bytes of the body not read yet.
    fn remaining(&self) -> usize {
        self.body.len().saturating_sub(self.pos)
    }

    fn take(&mut self, field: &'static str, n: u64, align: usize) -> Result<&'a [u8], CdrError> {
        let pad = (align - self.pos % align) % align;
        let err = CdrError::UnexpectedEnd {
            field,
            offset: self.pos,
            needed: n.saturating_add(pad as u64),
            available: self.body.len().saturating_sub(self.pos),
        };
        let start = self.pos.checked_add(pad).ok_or(err.clone())?;
        let n = usize::try_from(n).map_err(|_| err.clone())?;
        let end = start.checked_add(n).ok_or(err.clone())?;
        let slice = self.body.get(start..end).ok_or(err)?;
        self.pos = end;
        Ok(slice)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        let s = self.take(field, N as u64, N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if self.big_endian {
            a.reverse();
        }
        Ok(a)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(field, 1, 1)?[0])
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.array::<4>(field).map(u32::from_le_bytes)
    }

    fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        self.array::<4>(field).map(i32::from_le_bytes)
    }

    fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        self.array::<8>(field).map(f64::from_le_bytes)
    }

    /// A float64 field appended to a message after its first version: NaN when the body ends
    /// before it (a recording from before the field; at most the 3 bytes that pad a payload
    /// to 4), else read, and an error when only part of it is there.
    fn f64_if_present(&mut self, field: &'static str) -> Result<f64, CdrError> {
        if self.body.len().saturating_sub(self.pos) < 4 {
            return Ok(f64::NAN);
        }
        self.f64(field)
    }

    fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::InvalidBool { field, value }),
        }
    }

    fn u64(&mut self, field: &'static str) -> Result<u64, CdrError> {
        self.array::<8>(field).map(u64::from_le_bytes)
    }

    fn i64(&mut self, field: &'static str) -> Result<i64, CdrError> {
        self.array::<8>(field).map(i64::from_le_bytes)
    }

    /// A `float64[]`: the count is checked against the bytes left before anything is
    /// allocated.
    fn f64_seq(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.u32(field)?;
        if n == 0 {
            // No element, so no alignment padding either.
            return Ok(Vec::new());
        }
        let bytes = self.take(field, u64::from(n) * 8, 8)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|b| {
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                if self.big_endian {
                    a.reverse();
                }
                f64::from_le_bytes(a)
            })
            .collect())
    }

    fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let len = self.u32(field)?;
        if len == 0 {
            // Not what CDR prescribes for "", but some writers emit it.
            return Ok(String::new());
        }
        let bytes = self.take(field, u64::from(len), 1)?;
        let (last, text) = bytes
            .split_last()
            .ok_or(CdrError::StringNotTerminated { field, len })?;
        if *last != 0 {
            return Err(CdrError::StringNotTerminated { field, len });
        }
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::InvalidUtf8 { field })
    }

    fn bytes(&mut self, field: &'static str) -> Result<Vec<u8>, CdrError> {
        let n = self.u32(field)?;
        Ok(self.take(field, u64::from(n), 1)?.to_vec())
    }

    fn header(&mut self) -> Result<Header, CdrError> {
        Ok(Header {
            stamp: Time {
                sec: self.i32("header.stamp.sec")?,
                nanosec: self.u32("header.stamp.nanosec")?,
            },
            frame_id: self.string("header.frame_id")?,
        })
    }

    fn f64s<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(field)?;
        }
        Ok(a)
    }
}

/// Decodes a CDR `sensor_msgs/msg/Image`, checking every length. Bytes after the message
/// (alignment padding some writers add) are ignored.
pub fn decode_image(data: &[u8]) -> Result<ImageMsg, CdrError> {
    let mut d = Decoder::new(data)?;
    Ok(ImageMsg {
        header: d.header()?,
        height: d.u32("height")?,
        width: d.u32("width")?,
        encoding: d.string("encoding")?,
        is_bigendian: d.u8("is_bigendian")?,
        step: d.u32("step")?,
        data: d.bytes("data")?,
    })
}

/// As [`decode_image`], but taking the message's bytes: the pixel data is moved to the front of
/// the same buffer and becomes the image's `data`, so that a 5 MB frame is not copied into a
/// second allocation.
pub fn decode_image_owned(mut bytes: Vec<u8>) -> Result<ImageMsg, CdrError> {
    let (mut msg, start, len) = {
        let mut d = Decoder::new(&bytes)?;
        let header = d.header()?;
        let height = d.u32("height")?;
        let width = d.u32("width")?;
        let encoding = d.string("encoding")?;
        let is_bigendian = d.u8("is_bigendian")?;
        let step = d.u32("step")?;
        let n = d.u32("data")?;
        let pixels = d.take("data", u64::from(n), 1)?;
        // Where the pixels start in `bytes` (both point into the same buffer).
        let start = pixels.as_ptr() as usize - bytes.as_ptr() as usize;
        let msg = ImageMsg {
            header,
            height,
            width,
            encoding,
            is_bigendian,
            step,
            data: Vec::new(),
        };
        (msg, start, pixels.len())
    };
    bytes.copy_within(start..start + len, 0);
    bytes.truncate(len);
    msg.data = bytes;
    Ok(msg)
}

/// Decodes a CDR `sensor_msgs/msg/Imu`, checking every length.
pub fn decode_imu(data: &[u8]) -> Result<ImuMsg, CdrError> {
    let mut d = Decoder::new(data)?;
    Ok(ImuMsg {
        header: d.header()?,
        orientation: d.f64s("orientation")?,
        orientation_covariance: d.f64s("orientation_covariance")?,
        angular_velocity: d.f64s("angular_velocity")?,
        angular_velocity_covariance: d.f64s("angular_velocity_covariance")?,
        linear_acceleration: d.f64s("linear_acceleration")?,
        linear_acceleration_covariance: d.f64s("linear_acceleration_covariance")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_image() -> ImageMsg {
        ImageMsg {
            header: Header {
                stamp: Time {
                    sec: 0x0102_0304,
                    nanosec: 5,
                },
                frame_id: "camera".into(),
            },
            height: 2,
            width: 2,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 2,
            data: vec![10, 20, 30, 40],
        }
    }

    /// The byte layout worked out by hand, offsets counted after the 4-byte header.
    const TINY_IMAGE_BYTES: &[u8] = &[
        0x00, 0x01, 0x00, 0x00, // encapsulation: CDR little-endian
        0x04, 0x03, 0x02, 0x01, // @0  stamp.sec
        0x05, 0x00, 0x00, 0x00, // @4  stamp.nanosec
        0x07, 0x00, 0x00, 0x00, // @8  frame_id length 7 ("camera" + NUL)
        b'c', b'a', b'm', b'e', b'r', b'a', 0x00, // @12 .. @18
        0x00, // @19 padding to 4
        0x02, 0x00, 0x00, 0x00, // @20 height
        0x02, 0x00, 0x00, 0x00, // @24 width
        0x06, 0x00, 0x00, 0x00, // @28 encoding length 6 ("mono8" + NUL)
        b'm', b'o', b'n', b'o', b'8', 0x00, // @32 .. @37
        0x00, // @38 is_bigendian
        0x00, // @39 padding to 4
        0x02, 0x00, 0x00, 0x00, // @40 step
        0x04, 0x00, 0x00, 0x00, // @44 data count
        10, 20, 30, 40, // @48 data
    ];

    #[test]
    fn owned_decoding_equals_borrowed_decoding() {
        let img = ImageMsg {
            header: Header {
                stamp: Time { sec: 5, nanosec: 7 },
                frame_id: "camera".into(),
            },
            height: 3,
            width: 5,
            encoding: "mono16".into(),
            is_bigendian: 0,
            step: 10,
            data: (0..30u8).collect(),
        };
        let bytes = encode_image(&img);
        assert_eq!(
            decode_image_owned(bytes.clone()).unwrap(),
            decode_image(&bytes).unwrap()
        );
        assert_eq!(decode_image_owned(bytes).unwrap(), img);
        assert!(decode_image_owned(vec![0, 1, 0, 0, 9]).is_err());
    }

    #[test]
    fn tiny_image_exact_bytes() {
        assert_eq!(encode_image(&tiny_image()), TINY_IMAGE_BYTES);
        assert_eq!(decode_image(TINY_IMAGE_BYTES).unwrap(), tiny_image());
    }

    #[test]
    fn padding_after_strings_depends_on_length() {
        // frame_id "cam" (len 4 incl. NUL) ends at @12: no padding before height.
        let mut m = tiny_image();
        m.header.frame_id = "cam".into();
        m.encoding = "mono16".into(); // len 7: @24..@31, then is_bigendian @31, no padding
        let b = encode_image(&m);
        assert_eq!(&b[4 + 8..4 + 16], &[4, 0, 0, 0, b'c', b'a', b'm', 0]);
        assert_eq!(&b[4 + 16..4 + 20], &2u32.to_le_bytes()); // height right away
        assert_eq!(&b[4 + 24..4 + 28], &7u32.to_le_bytes());
        assert_eq!(&b[4 + 28..4 + 35], b"mono16\0");
        assert_eq!(b[4 + 35], 0); // is_bigendian
        assert_eq!(&b[4 + 36..4 + 40], &2u32.to_le_bytes()); // step, aligned at 36
        assert_eq!(decode_image(&b).unwrap(), m);
        // Empty frame_id: length 1, just the NUL, then 3 bytes of padding.
        m.header.frame_id = String::new();
        let b = encode_image(&m);
        assert_eq!(&b[4 + 8..4 + 16], &[1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(decode_image(&b).unwrap(), m);
    }

    #[test]
    fn imu_layout_and_round_trip() {
        let mut m = ImuMsg {
            header: Header {
                stamp: Time {
                    sec: -3,
                    nanosec: 999_999_999,
                },
                frame_id: "base_link".into(),
            },
            orientation: [0.1, -0.2, 0.3, 0.9],
            ..Default::default()
        };
        m.orientation_covariance[4] = 0.5;
        m.angular_velocity = [1.0, 2.0, 3.0];
        m.angular_velocity_covariance[0] = -1.0;
        m.linear_acceleration = [0.0, 0.0, 9.81];
        m.linear_acceleration_covariance[0] = -1.0;
        let b = encode_imu(&m);
        // frame_id "base_link" (10 with NUL) is @8..@22, @12..@22 text; first double at @24.
        assert_eq!(&b[4 + 8..4 + 12], &10u32.to_le_bytes());
        assert_eq!(&b[4 + 12..4 + 22], b"base_link\0");
        assert_eq!(&b[4 + 22..4 + 24], &[0, 0]);
        assert_eq!(&b[4 + 24..4 + 32], &0.1f64.to_le_bytes());
        // 4 + 9 + 3 + 9 + 3 + 9 = 37 doubles.
        assert_eq!(b.len(), 4 + 24 + 37 * 8);
        assert_eq!(decode_imu(&b).unwrap(), m);
    }

    #[test]
    fn big_endian_encapsulation_is_read() {
        let be: Vec<u8> = vec![
            0x00, 0x00, 0x00, 0x00, // big-endian CDR
            0x01, 0x02, 0x03, 0x04, 0x00, 0x00, 0x00, 0x05, // stamp
            0x00, 0x00, 0x00, 0x02, b'x', 0x00, 0x00, 0x00, // frame_id "x" + padding
            0x00, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00, 0x02, // height, width
            0x00, 0x00, 0x00, 0x07, b'm', b'o', b'n', b'o', b'1', b'6', 0x00, // encoding
            0x01, // is_bigendian
            0x00, 0x00, 0x00, 0x04, // step
            0x00, 0x00, 0x00, 0x02, 0xAB, 0xCD, // data
        ];
        let m = decode_image(&be).unwrap();
        assert_eq!(m.header.stamp.sec, 0x0102_0304);
        assert_eq!(m.header.stamp.nanosec, 5);
        assert_eq!(m.header.frame_id, "x");
        assert_eq!((m.height, m.width, m.step), (2, 2, 4));
        assert_eq!(m.encoding, "mono16");
        assert_eq!(m.is_bigendian, 1);
        assert_eq!(m.data, vec![0xAB, 0xCD]);
    }

    #[test]
    fn every_truncation_is_an_error() {
        let full = TINY_IMAGE_BYTES;
        for cut in 0..full.len() {
            let err = decode_image(&full[..cut]).unwrap_err();
            if cut < 4 {
                assert_eq!(err, CdrError::NoHeader { len: cut });
            } else {
                assert!(
                    matches!(err, CdrError::UnexpectedEnd { .. }),
                    "{cut}: {err}"
                );
            }
        }
        let imu = encode_imu(&ImuMsg::default());
        for cut in 0..imu.len() {
            assert!(decode_imu(&imu[..cut]).is_err());
        }
    }

    #[test]
    fn bad_lengths_and_strings() {
        // data count far beyond the buffer.
        let mut b = TINY_IMAGE_BYTES.to_vec();
        b[4 + 44..4 + 48].copy_from_slice(&u32::MAX.to_le_bytes());
        let err = decode_image(&b).unwrap_err();
        assert_eq!(
            err.to_string(),
            "CDR field `data` needs 4294967295 bytes at offset 48, but the message body has only 4"
        );
        // frame_id without its NUL.
        let mut b = TINY_IMAGE_BYTES.to_vec();
        b[4 + 18] = b'!';
        assert_eq!(
            decode_image(&b).unwrap_err(),
            CdrError::StringNotTerminated {
                field: "header.frame_id",
                len: 7
            }
        );
        // Invalid UTF-8.
        let mut b = TINY_IMAGE_BYTES.to_vec();
        b[4 + 12] = 0xFF;
        assert_eq!(
            decode_image(&b).unwrap_err(),
            CdrError::InvalidUtf8 {
                field: "header.frame_id"
            }
        );
        // Parameter-list encapsulation.
        let mut b = TINY_IMAGE_BYTES.to_vec();
        b[1] = 0x03;
        let err = decode_image(&b).unwrap_err();
        assert_eq!(err, CdrError::Encapsulation([0x00, 0x03]));
        assert!(err.to_string().contains("0x00 0x03"), "{err}");
    }
}
