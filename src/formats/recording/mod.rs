//! Recordings: raw frames, attitude and headings in an MCAP file that ROS 2 tools open.
//!
//! A recording is an [MCAP](https://mcap.dev) file with profile `ros2` and zstd-compressed
//! chunks of about 1 MiB, so a crash loses at most the chunk being written. Every channel is
//! CDR with a `ros2msg` schema, its definition embedded as rosbag2 embeds it (the `.msg` text,
//! then each dependency after a line of 80 `=` and a `MSG: pkg/Type` line), so that ROS 2
//! tools (rosbags, `ros2 bag`, Foxglove) decode every message from the file alone. Each channel
//! is registered when first written:
//!
//! | topic | type | content |
//! | --- | --- | --- |
//! | [`IMAGE_TOPIC`] | `sensor_msgs/msg/Image` | the raw mosaic: `mono8`, or `mono16` little-endian for 12/16-bit data (packed 12-bit is unpacked to 0..4095) |
//! | [`METADATA_TOPIC`] | `skycompass_msgs/msg/FrameMetadata` | one per frame, same log time and header: pixel format, bits and [`FrameMeta`] |
//! | [`CAMERA_INFO_TOPIC`] | `sensor_msgs/msg/CameraInfo` | the lens, before the first frame and before every frame where it changes |
//! | [`IMU_TOPIC`] | `sensor_msgs/msg/Imu` | the attitude reference as an ENU quaternion (REP 103) |
//! | [`HEADING_TOPIC`] | `skycompass_msgs/msg/HeadingSolution` | the engine's solution of a frame: heading, σ, validity and reason, sun, atmosphere, quality figures |
//!
//! The `skycompass_msgs` definitions are the files `msg/skycompass_msgs/msg/*.msg` of the
//! repository. Floats without a value are NaN there; [`cdr::HeadingMsg::to_json`] reads a
//! heading back with the field names of the JSON output.
//!
//! **Camera information** ([`cdr::CameraInfoMsg::from_lens`]): `width`/`height` are the full
//! sensor's; `k = [fx 0 cx; 0 fy cy; 0 0 1]` in raw pixels (pixel centres at integer
//! coordinates), `r` the identity, `p = [k | 0]`, `binning_x = binning_y = 0` (the 2×2
//! polarizer mosaic is the image itself, not binning). The equidistant lens r = f·θ is
//! `distortion_model = "equidistant"` with `d = [0, 0, 0, 0]`: ROS's `equidistant` is the
//! Kannala–Brandt model of OpenCV's `cv::fisheye`, θ_d = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸),
//! which reduces to r = f·θ with every k zero; the OpenCV fisheye lens is `equidistant` with
//! `d = [k1, k2, k3, k4]`; the OpenCV pinhole lens is `plumb_bob` with
//! `d = [k1, k2, p1, p2, k3]`. A mirrored readout (ReverseX/ReverseY) mirrors the principal
//! point (cx' = W − 1 − cx) and the sign of p2 (ReverseX) or p1 (ReverseY); a region of
//! interest is `roi` (offset in the mirrored sensor image, the frame's size), all zero for the
//! full sensor.
//!
//! Log time and publish time are the capture time in nanoseconds since the Unix epoch, and so
//! is every `header.stamp`. Reading, a frame's or attitude sample's time is its `header.stamp`
//! (another tool may log a message later than its capture); only a zero stamp falls back to
//! the log time ([`TimeSource`]). `/ins/imu` orientations are ENU (REP 103) with the body
//! x forward, y left, z up; a `header.frame_id` ending in `_ned` marks a NED orientation of a
//! forward-right-down body, which is converted ([`ned_frd_to_enu_flu`]). Samples without
//! orientation (`orientation_covariance[0] = -1`) are passed over.
//!
//! Recordings of the first format, whose [`METADATA_TOPIC`] and [`HEADING_TOPIC`] were JSON
//! channels (`jsonschema`), read as they always have: the reader takes either encoding on
//! those topics.
//!
//! [`RecordingWriter`] writes, [`Recording::open`] reads ([`RecordingReader`]); [`cdr`] holds
//! the message encoders and decoders. Attitude is converted with [`attitude_to_quaternion`] and
//! [`quaternion_to_attitude`].

pub mod cdr;
pub mod reader;
mod tail;
pub mod writer;

use std::path::{Path, PathBuf};

use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use crate::geometry::attitude::{attitude_to_quaternion, quaternion_to_attitude};
pub use reader::{
    Messages, RecordedCameraInfo, RecordedFrame, RecordedImu, RecordedMessage, Recording,
    RecordingReader, RecordingSummary, TimeSource,
};
pub use writer::{RecordingOptions, RecordingStats, RecordingWriter};

/// Topic of the raw images (`sensor_msgs/msg/Image`, CDR).
pub const IMAGE_TOPIC: &str = "/camera/image_raw";
/// Topic of the per-frame camera metadata (`skycompass_msgs/msg/FrameMetadata`, CDR; JSON in
/// recordings of the first format).
pub const METADATA_TOPIC: &str = "/camera/metadata";
/// Topic of the lens (`sensor_msgs/msg/CameraInfo`, CDR).
pub const CAMERA_INFO_TOPIC: &str = "/camera/camera_info";
/// Topic of the attitude reference (`sensor_msgs/msg/Imu`, CDR).
pub const IMU_TOPIC: &str = "/ins/imu";
/// Topic of the engine's solutions (`skycompass_msgs/msg/HeadingSolution`, CDR; JSON in
/// recordings of the first format).
pub const HEADING_TOPIC: &str = "/skycompass/heading";

/// `header.frame_id` of recorded images.
pub const CAMERA_FRAME_ID: &str = "camera";
/// `header.frame_id` of recorded attitude samples (the vehicle body, x forward, y left, z up).
pub const BODY_FRAME_ID: &str = "base_link";

/// What is known about one frame besides its pixels and pixel format.
///
/// Recorded on [`METADATA_TOPIC`] together with `pixel_format` (the camera's format name, e.g.
/// `"Mono12p"`) and `bits` (8, 12 or 16), which the writer takes from the image. In JSON
/// metadata (the first format, or other tools) missing fields read as `None` / `false`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FrameMeta {
    /// Exposure time in microseconds.
    pub exposure_us: Option<f64>,
    /// Analog gain in dB.
    pub gain_db: Option<f64>,
    /// The camera's own timestamp of the frame, nanoseconds.
    pub device_timestamp_ns: Option<u64>,
    /// Serial number of the camera.
    pub camera_serial: Option<String>,
    /// The camera's frame counter.
    pub frame_id: Option<u64>,
    /// Whether the sensor readout was mirrored horizontally (GenICam `ReverseX`).
    pub reverse_x: bool,
    /// Whether the sensor readout was mirrored vertically (GenICam `ReverseY`).
    pub reverse_y: bool,
    /// Full sensor width, raw pixels, when the frame is a region of interest of it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor_width: Option<u32>,
    /// Full sensor height, raw pixels, when the frame is a region of interest of it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor_height: Option<u32>,
    /// ROI column offset (GenICam `OffsetX`, in the mirrored image).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offset_x: Option<u32>,
    /// ROI row offset (GenICam `OffsetY`, in the mirrored image).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offset_y: Option<u32>,
    /// The camera's `DeviceTemperature` at the frame, °C (dark offsets rise with it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub device_temperature_c: Option<f64>,
}

impl FrameMeta {
    /// The frame's readout geometry for a `width`×`height` frame, when it is not simply the
    /// full, unmirrored sensor.
    pub fn geometry(&self, width: u32, height: u32) -> Option<crate::source::SourceGeometry> {
        let readout = crate::measure::Readout {
            sensor_width: self.sensor_width.unwrap_or(width),
            sensor_height: self.sensor_height.unwrap_or(height),
            offset_x: self.offset_x.unwrap_or(0),
            offset_y: self.offset_y.unwrap_or(0),
            reverse_x: self.reverse_x,
            reverse_y: self.reverse_y,
        };
        (readout != crate::measure::Readout::full(width, height)).then_some(
            crate::source::SourceGeometry {
                width,
                height,
                readout,
            },
        )
    }
}

/// What [`METADATA_TOPIC`] carries: the image's format and bits, then [`FrameMeta`] (as a JSON
/// object in the first format).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct MetadataRecord {
    /// The camera's pixel format name (`"Mono12p"`, …).
    pub pixel_format: Option<String>,
    /// Significant bits per pixel.
    pub bits: Option<u32>,
    /// The rest.
    #[serde(flatten)]
    pub meta: FrameMeta,
}

/// Errors from writing or reading a recording. Every message starts with the file's path.
#[derive(Debug, Error)]
pub enum RecordingError {
    /// An operating-system I/O operation on the file failed.
    #[error("{}: cannot {action}: {source}", path.display())]
    Io {
        /// The recording.
        path: PathBuf,
        /// What was being done (`"create the file"`, `"read 4096 bytes at byte 12"`, …).
        action: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused a write (the file keeps everything up to its last complete
    /// chunk).
    #[error("{}: MCAP write failed while {action}: {source}", path.display())]
    Write {
        /// The recording.
        path: PathBuf,
        /// What was being written.
        action: String,
        /// The library's error.
        #[source]
        source: mcap::McapError,
    },
    /// The file is empty.
    #[error("{}: file is empty (0 bytes); not an MCAP recording", path.display())]
    Empty {
        /// The recording.
        path: PathBuf,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{}: not an MCAP recording (the file does not start with the MCAP magic bytes)", path.display())]
    NotMcap {
        /// The recording.
        path: PathBuf,
    },
    /// The file ends before its footer, e.g. because the writer was killed. Every message of
    /// every complete chunk has been read before this error.
    #[error(
        "{}: recording is truncated after {messages} messages ({}): {detail}",
        path.display(),
        last_complete_chunk.map_or_else(
            || "no complete chunk".to_owned(),
            |b| format!("last complete chunk at byte {b}")
        )
    )]
    Truncated {
        /// The recording.
        path: PathBuf,
        /// MCAP messages read before the end.
        messages: u64,
        /// Byte offset just past the last complete chunk record, if there is one.
        last_complete_chunk: Option<u64>,
        /// Where and how the file ends.
        detail: String,
    },
    /// A record of the file is damaged. Every message before it has been read.
    #[error(
        "{}: recording is corrupt at byte {offset} after {messages} messages: {reason}",
        path.display()
    )]
    Corrupt {
        /// The recording.
        path: PathBuf,
        /// Byte offset of the damaged record.
        offset: u64,
        /// MCAP messages read before it.
        messages: u64,
        /// What is wrong.
        reason: String,
    },
    /// One message cannot be decoded or is not supported; reading goes on with the next one.
    #[error("{}: message on {topic} at log time {log_time_ns} ns: {reason}", path.display())]
    Message {
        /// The recording.
        path: PathBuf,
        /// The message's topic.
        topic: String,
        /// The message's log time, nanoseconds since the Unix epoch.
        log_time_ns: u64,
        /// What is wrong.
        reason: String,
    },
    /// The recording's summary counts messages that its data section does not hold (a
    /// damaged record that still parses, such as a chunk whose opcode was changed).
    #[error(
        "{}: the summary counts {expected} messages, {found} were read ({detail})",
        path.display()
    )]
    Missing {
        /// The recording.
        path: PathBuf,
        /// Messages the summary's statistics count.
        expected: u64,
        /// Messages read.
        found: u64,
        /// Missing messages per topic.
        detail: String,
    },
    /// A value given to the writer cannot be recorded; nothing was written for it.
    #[error("{}: cannot record {what}: {reason}", path.display())]
    InvalidInput {
        /// The recording.
        path: PathBuf,
        /// What was given (`"frame"`, `"attitude sample"`, …).
        what: &'static str,
        /// Why it was refused.
        reason: String,
    },
}

impl RecordingError {
    /// Whether reading goes on after this error (a bad message, a damaged chunk or missing
    /// messages), as opposed to the end of what can be read (a truncated file, an I/O error).
    pub fn is_skippable(&self) -> bool {
        matches!(
            self,
            RecordingError::Message { .. }
                | RecordingError::Corrupt { .. }
                | RecordingError::Missing { .. }
        )
    }

    /// Messages this error stands for: the missing count, else one.
    pub fn skipped_messages(&self) -> u64 {
        match self {
            RecordingError::Missing {
                expected, found, ..
            } => expected.saturating_sub(*found),
            _ => 1,
        }
    }

    pub(crate) fn io(path: &Path, action: impl Into<String>, source: std::io::Error) -> Self {
        RecordingError::Io {
            path: path.to_owned(),
            action: action.into(),
            source,
        }
    }
}

/// Nanoseconds since the Unix epoch of `t`, if it is representable as an MCAP log time
/// (1970 to 2262).
pub(crate) fn time_to_ns(t: DateTime<Utc>) -> Option<u64> {
    t.timestamp_nanos_opt()
        .and_then(|ns| u64::try_from(ns).ok())
}

/// The UTC time of a log time in nanoseconds since the Unix epoch.
pub(crate) fn ns_to_time(ns: u64) -> Option<DateTime<Utc>> {
    let secs = i64::try_from(ns / 1_000_000_000).ok()?;
    DateTime::from_timestamp(secs, (ns % 1_000_000_000) as u32)
}

/// Whether an `/ins/imu` `header.frame_id` names a NED frame (ends in `_ned`, any case).
pub fn is_ned_frame(frame_id: &str) -> bool {
    frame_id.to_ascii_lowercase().ends_with("_ned")
}

/// Hamilton product `a ⊗ b` of quaternions `[x, y, z, w]`.
fn quaternion_product(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// Converts the orientation quaternion `[x, y, z, w]` of a forward-right-down body in a
/// north-east-down frame (aerospace) into the one of the forward-left-up body in
/// east-north-up (REP 103): `R_enu←flu = T · R_ned←frd · F`, where T swaps north and east and
/// flips down (a half turn about (1, 1, 0)/√2) and F flips y and z (a half turn about x).
pub fn ned_frd_to_enu_flu(q: [f64; 4]) -> [f64; 4] {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let t = [h, h, 0.0, 0.0];
    let f = [1.0, 0.0, 0.0, 0.0];
    let out = quaternion_product(quaternion_product(t, q), f);
    if out[3] < 0.0 {
        out.map(|v| -v)
    } else {
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rotates `v` by the unit quaternion `q = [x, y, z, w]`.
    fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = q;
        let r = [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - w * z),
                2.0 * (x * z + w * y),
            ],
            [
                2.0 * (x * y + w * z),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - w * x),
            ],
            [
                2.0 * (x * z - w * y),
                2.0 * (y * z + w * x),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ];
        [0, 1, 2].map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
    }

    fn close3(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    const FWD: [f64; 3] = [1.0, 0.0, 0.0];
    const LEFT: [f64; 3] = [0.0, 1.0, 0.0];
    const UP: [f64; 3] = [0.0, 0.0, 1.0];

    #[test]
    fn known_cases() {
        let s10 = 10f64.to_radians().sin();
        let c10 = 10f64.to_radians().cos();
        // Heading 0: forward points north (ENU +y).
        let q = attitude_to_quaternion(0.0, 0.0, 0.0);
        assert!(close3(rotate(q, FWD), [0.0, 1.0, 0.0], 1e-12));
        // Heading 90: forward points east, which is ENU yaw 0: the identity.
        let q = attitude_to_quaternion(90.0, 0.0, 0.0);
        assert!(close3(rotate(q, FWD), [1.0, 0.0, 0.0], 1e-12));
        assert!((q[3] - 1.0).abs() < 1e-12, "{q:?}");
        // Heading 180: south.
        let q = attitude_to_quaternion(180.0, 0.0, 0.0);
        assert!(close3(rotate(q, FWD), [0.0, -1.0, 0.0], 1e-12));
        // Pitch 10 nose up: forward has z = +sin 10.
        let q = attitude_to_quaternion(90.0, 10.0, 0.0);
        assert!(close3(rotate(q, FWD), [c10, 0.0, s10], 1e-12));
        // Roll 10 right side down: the left axis has z = +sin 10, forward stays level.
        let q = attitude_to_quaternion(90.0, 0.0, 10.0);
        assert!(close3(rotate(q, LEFT), [0.0, c10, s10], 1e-12));
        assert!(close3(rotate(q, FWD), [1.0, 0.0, 0.0], 1e-12));
        // Heading 0, roll 10: left axis is west, tilted up.
        let q = attitude_to_quaternion(0.0, 0.0, 10.0);
        assert!(close3(rotate(q, LEFT), [-c10, 0.0, s10], 1e-12));
    }

    /// The rotation against an independent construction: aerospace NED/FRD direction cosine
    /// matrix, converted to ENU/FLU.
    #[test]
    fn matches_aerospace_dcm() {
        for &(h, p, r) in &[
            (0.0, 0.0, 0.0),
            (37.0, 12.0, -25.0),
            (200.0, -33.0, 71.0),
            (359.0, 80.0, 170.0),
            (123.4, -5.6, -178.9),
        ] {
            let (h, p, r): (f64, f64, f64) = (h, p, r);
            let (sh, ch) = h.to_radians().sin_cos();
            let (sp, cp) = p.to_radians().sin_cos();
            let (sr, cr) = r.to_radians().sin_cos();
            // Columns of R_ned<-frd = Rz(h) Ry(p) Rx(r).
            let x_frd = [ch * cp, sh * cp, -sp];
            let y_frd = [ch * sp * sr - sh * cr, sh * sp * sr + ch * cr, cp * sr];
            let z_frd = [ch * sp * cr + sh * sr, sh * sp * cr - ch * sr, cp * cr];
            // NED -> ENU: (n, e, d) -> (e, n, -d); FLU = (x_frd, -y_frd, -z_frd).
            let enu = |v: [f64; 3]| [v[1], v[0], -v[2]];
            let neg = |v: [f64; 3]| [-v[0], -v[1], -v[2]];
            let q = attitude_to_quaternion(h, p, r);
            assert!(close3(rotate(q, FWD), enu(x_frd), 1e-12), "{h} {p} {r}");
            assert!(
                close3(rotate(q, LEFT), enu(neg(y_frd)), 1e-12),
                "{h} {p} {r}"
            );
            assert!(close3(rotate(q, UP), enu(neg(z_frd)), 1e-12), "{h} {p} {r}");
        }
    }

    /// A NED/FRD quaternion from the aerospace Euler angles reads back as the same heading,
    /// pitch and roll once converted.
    #[test]
    fn ned_orientations_convert_to_enu() {
        for &(h, p, r) in &[
            (0.0, 0.0, 0.0),
            (37.0, 12.0, -25.0),
            (200.0, -33.0, 71.0),
            (300.0, 8.0, 3.0),
        ] {
            let (h, p, r): (f64, f64, f64) = (h, p, r);
            let half = |a: f64| (0.5 * a.to_radians()).sin_cos();
            let (sz, cz) = half(h);
            let (sy, cy) = half(p);
            let (sx, cx) = half(r);
            // q = qz(h) ⊗ qy(p) ⊗ qx(r), the aerospace ZYX sequence.
            let qz = [0.0, 0.0, sz, cz];
            let qy = [0.0, sy, 0.0, cy];
            let qx = [sx, 0.0, 0.0, cx];
            let q_ned = quaternion_product(quaternion_product(qz, qy), qx);
            let (h2, p2, r2) = quaternion_to_attitude(ned_frd_to_enu_flu(q_ned));
            let dh = ((h2 - h + 180.0).rem_euclid(360.0) - 180.0).abs();
            assert!(
                dh < 1e-9 && (p2 - p).abs() < 1e-9 && (r2 - r).abs() < 1e-9,
                "{h} {p} {r} -> {h2} {p2} {r2}"
            );
            // Read as ENU instead, the same numbers are another attitude.
            let (h3, _, _) = quaternion_to_attitude(q_ned);
            assert!(((h3 - h + 180.0).rem_euclid(360.0) - 180.0).abs() > 1.0);
        }
        assert!(is_ned_frame("imu_link_NED") && !is_ned_frame("base_link"));
    }

    #[test]
    fn round_trips() {
        let mut worst: f64 = 0.0;
        for hi in 0..36 {
            for pi in -8..=8 {
                for ri in -17..=18 {
                    let (h, p, r) = (
                        hi as f64 * 10.0 + 0.3,
                        pi as f64 * 10.0 + 0.1,
                        ri as f64 * 10.0 - 0.2,
                    );
                    let q = attitude_to_quaternion(h, p, r);
                    let n = q.iter().map(|v| v * v).sum::<f64>();
                    assert!((n - 1.0).abs() < 1e-14);
                    assert!(q[3] >= 0.0);
                    let (h2, p2, r2) = quaternion_to_attitude(q);
                    let dh = ((h2 - h + 180.0).rem_euclid(360.0) - 180.0).abs();
                    let dr = ((r2 - r + 180.0).rem_euclid(360.0) - 180.0).abs();
                    worst = worst.max(dh).max((p2 - p).abs()).max(dr);
                    assert!((0.0..360.0).contains(&h2));
                    assert!(r2 > -180.0 && r2 <= 180.0);
                }
            }
        }
        assert!(worst < 1e-9, "worst round-trip error {worst}°");
        // Scaling the quaternion does not matter.
        let q = attitude_to_quaternion(10.0, 20.0, 30.0).map(|v| -3.0 * v);
        let (h, p, r) = quaternion_to_attitude(q);
        assert!((h - 10.0).abs() < 1e-9 && (p - 20.0).abs() < 1e-9 && (r - 30.0).abs() < 1e-9);
        assert!(quaternion_to_attitude([0.0; 4]).0.is_nan());
        assert!(quaternion_to_attitude([f64::NAN, 0.0, 0.0, 1.0]).1.is_nan());
    }

    #[test]
    fn vertical_forward_keeps_the_rotation_in_heading() {
        let q = attitude_to_quaternion(30.0, 90.0, 0.0);
        let (h, p, r) = quaternion_to_attitude(q);
        assert!((p - 90.0).abs() < 1e-6);
        assert_eq!(r, 0.0);
        let q2 = attitude_to_quaternion(h, p, r);
        for v in [FWD, LEFT, UP] {
            assert!(close3(rotate(q, v), rotate(q2, v), 1e-6));
        }
    }

    #[test]
    fn metadata_json_shape() {
        let rec = MetadataRecord {
            pixel_format: Some("Mono12p".into()),
            bits: Some(12),
            meta: FrameMeta {
                exposure_us: Some(1250.5),
                gain_db: None,
                device_timestamp_ns: Some(7),
                camera_serial: Some("223400123".into()),
                frame_id: Some(42),
                reverse_x: true,
                reverse_y: false,
                ..FrameMeta::default()
            },
        };
        let v = serde_json::to_value(&rec).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"pixel_format": "Mono12p", "bits": 12, "exposure_us": 1250.5,
                "gain_db": null, "device_timestamp_ns": 7, "camera_serial": "223400123",
                "frame_id": 42, "reverse_x": true, "reverse_y": false})
        );
        let back: MetadataRecord = serde_json::from_value(v).unwrap();
        assert_eq!(back, rec);
        // Other tools' metadata with missing fields is accepted.
        let partial: MetadataRecord = serde_json::from_str(r#"{"bits": 12}"#).unwrap();
        assert_eq!(partial.bits, Some(12));
        assert_eq!(partial.meta, FrameMeta::default());
    }
}
