//! Writes recordings: raw frames with their metadata, attitude samples and headings.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use chrono::{DateTime, Utc};
use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions};

use super::tail::TailWriter;

use super::cdr::{self, CameraInfoMsg, FrameMetadataMsg, Header, HeadingMsg, ImageMsg, ImuMsg};
use super::{
    attitude_to_quaternion, time_to_ns, FrameMeta, MetadataRecord, RecordingError, BODY_FRAME_ID,
    CAMERA_FRAME_ID, CAMERA_INFO_TOPIC, HEADING_TOPIC, IMAGE_TOPIC, IMU_TOPIC, METADATA_TOPIC,
};
use crate::engine::HeadingSolution;
use crate::optics::Lens;

// The ROS 2 Humble `.msg` files, verbatim (typos included), as macros so that `concat!` can
// join them into constants.
macro_rules! image_msg {
    () => {
        r#"# This message contains an uncompressed image
# (0, 0) is at top-left corner of image

std_msgs/Header header # Header timestamp should be acquisition time of image
                             # Header frame_id should be optical frame of camera
                             # origin of frame should be optical center of cameara
                             # +x should point to the right in the image
                             # +y should point down in the image
                             # +z should point into to plane of the image
                             # If the frame_id here and the frame_id of the CameraInfo
                             # message associated with the image conflict
                             # the behavior is undefined

uint32 height                # image height, that is, number of rows
uint32 width                 # image width, that is, number of columns

# The legal values for encoding are in file include/sensor_msgs/image_encodings.hpp
# If you want to standardize a new string format, join
# ros-users@lists.ros.org and send an email proposing a new encoding.

string encoding       # Encoding of pixels -- channel meaning, ordering, size
                      # taken from the list of strings in include/sensor_msgs/image_encodings.hpp

uint8 is_bigendian    # is this data bigendian?
uint32 step           # Full row length in bytes
uint8[] data          # actual matrix data, size is (step * rows)
"#
    };
}
macro_rules! imu_msg {
    () => {
        r#"# This is a message to hold data from an IMU (Inertial Measurement Unit)
#
# Accelerations should be in m/s^2 (not in g's), and rotational velocity should be in rad/sec
#
# If the covariance of the measurement is known, it should be filled in (if all you know is the
# variance of each measurement, e.g. from the datasheet, just put those along the diagonal)
# A covariance matrix of all zeros will be interpreted as "covariance unknown", and to use the
# data a covariance will have to be assumed or gotten from some other source
#
# If you have no estimate for one of the data elements (e.g. your IMU doesn't produce an
# orientation estimate), please set element 0 of the associated covariance matrix to -1
# If you are interpreting this message, please check for a value of -1 in the first element of each
# covariance matrix, and disregard the associated estimate.

std_msgs/Header header

geometry_msgs/Quaternion orientation
float64[9] orientation_covariance # Row major about x, y, z axes

geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance # Row major about x, y, z axes

geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance # Row major x, y z
"#
    };
}
macro_rules! header_msg {
    () => {
        r#"# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
"#
    };
}
macro_rules! time_msg {
    () => {
        r#"# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 10e9).
uint32 nanosec
"#
    };
}
macro_rules! quaternion_msg {
    () => {
        r#"# This represents an orientation in free space in quaternion form.

float64 x 0
float64 y 0
float64 z 0
float64 w 1
"#
    };
}
macro_rules! vector3_msg {
    () => {
        r#"# This represents a vector in free space.

# This is semantically different than a point.
# A vector is always anchored at the origin.
# When a trasform is applied to a vector only
# the rotational component is applied.

float64 x
float64 y
float64 z
"#
    };
}
// `sensor_msgs/msg/CameraInfo` and `RegionOfInterest`: the ROS 2 fields, in their order,
// with short comments of their own.
macro_rules! camera_info_msg {
    () => {
        r#"# Meta information of a camera: the calibration its images were taken with.

# Acquisition time of the image it applies to; frame_id is the camera's optical frame.
std_msgs/Header header

# Size of the image the camera was calibrated with (normally the full sensor).
uint32 height
uint32 width

# The distortion model ("plumb_bob", "rational_polynomial", "equidistant") and its
# parameters: plumb_bob (k1, k2, t1, t2, k3); equidistant (k1, k2, k3, k4).
string distortion_model
float64[] d

# Intrinsic matrix of the raw (distorted) image, 3x3 row-major: [fx 0 cx; 0 fy cy; 0 0 1].
float64[9] k

# Rectification matrix, 3x3 row-major (the identity for a monocular camera).
float64[9] r

# Projection matrix of the rectified image, 3x4 row-major: [fx' 0 cx' Tx; 0 fy' cy' Ty; 0 0 1 0].
float64[12] p

# Binning (0 is the same as 1: none) and the region of interest actually read out, in
# full-resolution coordinates (all zero: the full resolution).
uint32 binning_x
uint32 binning_y
sensor_msgs/RegionOfInterest roi
"#
    };
}
macro_rules! roi_msg {
    () => {
        r#"# A rectangular subwindow of an image.

uint32 x_offset  # leftmost pixel of the region (0 if it includes the left edge)
uint32 y_offset  # topmost pixel of the region (0 if it includes the top edge)
uint32 height    # height of the region
uint32 width     # width of the region

# True if a distinct rectified region should be computed from this raw one.
bool do_rectify
"#
    };
}
/// rosbag2's separator before each dependency: a newline, 80 `=` and a newline.
macro_rules! sep {
    () => {
        "\n================================================================================\n"
    };
}

/// The last two dependencies of every schema here: `std_msgs/Header`, then the
/// `builtin_interfaces/Time` it holds.
macro_rules! header_dependencies {
    () => {
        concat!(
            sep!(),
            "MSG: std_msgs/Header\n",
            header_msg!(),
            sep!(),
            "MSG: builtin_interfaces/Time\n",
            time_msg!(),
        )
    };
}

/// `sensor_msgs/msg/Image` as rosbag2 stores it: the ROS 2 Humble `.msg` text followed by its
/// dependencies (depth first, each dependency once, in `std::set` order).
pub const IMAGE_SCHEMA: &str = concat!(image_msg!(), header_dependencies!(),);

/// `sensor_msgs/msg/Imu` as rosbag2 stores it (see [`IMAGE_SCHEMA`]).
pub const IMU_SCHEMA: &str = concat!(
    imu_msg!(),
    sep!(),
    "MSG: geometry_msgs/Quaternion\n",
    quaternion_msg!(),
    sep!(),
    "MSG: geometry_msgs/Vector3\n",
    vector3_msg!(),
    header_dependencies!(),
);

/// `sensor_msgs/msg/CameraInfo` with its dependencies (see [`IMAGE_SCHEMA`]).
pub const CAMERA_INFO_SCHEMA: &str = concat!(
    camera_info_msg!(),
    sep!(),
    "MSG: sensor_msgs/RegionOfInterest\n",
    roi_msg!(),
    header_dependencies!(),
);

/// `skycompass_msgs/msg/FrameMetadata` (`msg/skycompass_msgs/msg/FrameMetadata.msg`) with its
/// dependencies.
pub const FRAME_METADATA_SCHEMA: &str = concat!(
    include_str!("../../../msg/skycompass_msgs/msg/FrameMetadata.msg"),
    header_dependencies!(),
);

/// `skycompass_msgs/msg/HeadingSolution` (`msg/skycompass_msgs/msg/HeadingSolution.msg`) with
/// its dependencies.
pub const HEADING_SCHEMA: &str = concat!(
    include_str!("../../../msg/skycompass_msgs/msg/HeadingSolution.msg"),
    header_dependencies!(),
);

/// The QoS rosbag2 (Humble) records for a reliable, volatile publisher; the `ros2` profile
/// requires the key on every CDR channel.
const OFFERED_QOS: &str = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  \
deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    \
nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    \
nsec: 854775807\n  avoid_ros_namespace_conventions: false";

/// How the writer cuts and compresses chunks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingOptions {
    /// Target uncompressed chunk size in bytes: a chunk is closed once it is larger. A crash
    /// loses at most the open chunk. Default 1 MiB (one full-resolution frame per chunk).
    pub chunk_size: u64,
    /// Also close the chunk after this many messages (`None`: only by size). Use it when
    /// messages are small and rare, so a crash cannot lose a long stretch of them.
    pub flush_every_messages: Option<u64>,
    /// zstd level; 0 is zstd's default (3). Default 1: on a simulated 2448×2048 Mono8 sky it
    /// compresses about 3× faster than level 3 (some 4 ms a frame instead of 11, which matters
    /// at 22 fps on the vehicle computer) into files under a tenth larger, and decompresses
    /// faster too.
    pub compression_level: u32,
    /// zstd worker threads; 0 compresses on the calling thread.
    pub compression_threads: u32,
}

impl Default for RecordingOptions {
    fn default() -> Self {
        RecordingOptions {
            chunk_size: 1024 * 1024,
            flush_every_messages: None,
            compression_level: 1,
            compression_threads: 0,
        }
    }
}

/// What [`RecordingWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingStats {
    /// The file.
    pub path: PathBuf,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Number of chunks.
    pub chunks: u32,
    /// File size in bytes.
    pub bytes: u64,
    /// Earliest log time, if any message was written.
    pub start: Option<DateTime<Utc>>,
    /// Latest log time, if any message was written.
    pub end: Option<DateTime<Utc>>,
}

impl RecordingStats {
    /// Messages written on `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.messages.get(topic).copied().unwrap_or(0)
    }
}

/// The channels, in registration-slot order.
#[derive(Debug, Clone, Copy)]
enum Topic {
    Image = 0,
    Metadata = 1,
    Imu = 2,
    Heading = 3,
    CameraInfo = 4,
}

/// Number of [`Topic`]s.
const TOPICS: usize = 5;

impl Topic {
    fn name(self) -> &'static str {
        match self {
            Topic::Image => IMAGE_TOPIC,
            Topic::Metadata => METADATA_TOPIC,
            Topic::Imu => IMU_TOPIC,
            Topic::Heading => HEADING_TOPIC,
            Topic::CameraInfo => CAMERA_INFO_TOPIC,
        }
    }

    /// (schema name, schema text): every channel is CDR with a `ros2msg` schema.
    fn schema(self) -> (&'static str, &'static str) {
        match self {
            Topic::Image => ("sensor_msgs/msg/Image", IMAGE_SCHEMA),
            Topic::Metadata => ("skycompass_msgs/msg/FrameMetadata", FRAME_METADATA_SCHEMA),
            Topic::Imu => ("sensor_msgs/msg/Imu", IMU_SCHEMA),
            Topic::Heading => ("skycompass_msgs/msg/HeadingSolution", HEADING_SCHEMA),
            Topic::CameraInfo => ("sensor_msgs/msg/CameraInfo", CAMERA_INFO_SCHEMA),
        }
    }
}

/// Writes a recording (see the [module docs](super)).
///
/// Every message is checked before anything is written, so a refused frame or sample leaves
/// the file as it was. A writer dropped without [`finish`](Self::finish) still completes the
/// file (the MCAP library writes the summary on drop, ignoring errors); a killed process leaves
/// a file that [`super::Recording::open`] reads up to its last complete chunk.
pub struct RecordingWriter {
    path: PathBuf,
    mcap: mcap::Writer<TailWriter>,
    options: RecordingOptions,
    channels: [Option<u16>; TOPICS],
    sequences: [u32; TOPICS],
    messages: BTreeMap<String, u64>,
    bounds: Option<(u64, u64)>,
    since_flush: u64,
    /// The lens of the frames, for `/camera/camera_info`.
    lens: Option<Lens>,
    /// The camera information last written.
    camera_info: Option<CameraInfoMsg>,
}

impl std::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .field("options", &self.options)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl RecordingWriter {
    /// Creates (or replaces) the file at `path` with [`RecordingOptions::default`].
    pub fn create(path: &Path) -> Result<Self, RecordingError> {
        Self::create_with_options(path, RecordingOptions::default())
    }

    /// Creates (or replaces) the file at `path`.
    pub fn create_with_options(
        path: &Path,
        options: RecordingOptions,
    ) -> Result<Self, RecordingError> {
        let file =
            File::create(path).map_err(|e| RecordingError::io(path, "create the file", e))?;
        let opts = WriteOptions::new()
            .profile("ros2")
            .library(format!(
                "skycompass recording ({})",
                mcap::LIBRARY_IDENTIFIER
            ))
            .compression(Some(Compression::Zstd))
            .compression_level(options.compression_level)
            .compression_threads(options.compression_threads)
            .chunk_size(Some(options.chunk_size.max(1)))
            // Each chunk is built in memory and written as one whole record with its true
            // length, followed by a provisional footer (see `tail`): a chunk written in place
            // would carry a placeholder length until closed, and a file without a footer
            // stops stock readers at once.
            .disable_seeking(true);
        let mcap = opts
            .create(TailWriter::new(file))
            .map_err(|source| RecordingError::Write {
                path: path.to_owned(),
                action: "writing the MCAP header".into(),
                source,
            })?;
        Ok(RecordingWriter {
            path: path.to_owned(),
            mcap,
            options,
            channels: [None; TOPICS],
            sequences: [0; TOPICS],
            messages: BTreeMap::new(),
            bounds: None,
            since_flush: 0,
            lens: None,
            camera_info: None,
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sets the lens of the frames to come (intrinsics of the full, unmirrored sensor): from
    /// the next frame on, [`CAMERA_INFO_TOPIC`] gets a `sensor_msgs/msg/CameraInfo` before
    /// the first frame and before every frame whose camera information differs from the last
    /// written (another lens, readout or frame size), with that frame's stamp.
    pub fn set_lens(&mut self, lens: Lens) {
        self.lens = Some(lens);
    }

    /// Records a named set of key/value pairs as an MCAP metadata record (the camera's model,
    /// serial, firmware and applied settings under `skycompass.camera`, say).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: &[(String, String)],
    ) -> Result<(), RecordingError> {
        let metadata = mcap::records::Metadata {
            name: name.into(),
            metadata: entries.iter().cloned().collect(),
        };
        self.mcap
            .write_metadata(&metadata)
            .map_err(|source| RecordingError::Write {
                path: self.path.clone(),
                action: format!("writing metadata {name:?}"),
                source,
            })
    }

    /// Records one raw frame at `capture_time`: the camera information on
    /// [`CAMERA_INFO_TOPIC`] when a lens is set and it changed (see [`Self::set_lens`]), the
    /// metadata on [`METADATA_TOPIC`], then the image on [`IMAGE_TOPIC`], all with the same
    /// log time and header.
    ///
    /// `Mono8` is recorded as `mono8`; `Mono12`, `Mono16` and the packed 12-bit formats as
    /// `mono16` little-endian (packed data unpacked to values 0..4095). The metadata carries
    /// the camera's format name and bits. Refuses an invalid image or a time a ROS header
    /// cannot hold (before 1970 or after 2038-01-19T03:14:07Z).
    pub fn write_frame(
        &mut self,
        capture_time: DateTime<Utc>,
        image: &crate::pixel::RawImage,
        meta: &FrameMeta,
    ) -> Result<(), RecordingError> {
        use crate::pixel::PixelFormat;
        let (ns, stamp) = self.stamp(capture_time, "frame")?;
        let invalid = |reason: String| RecordingError::InvalidInput {
            path: self.path.clone(),
            what: "frame",
            reason,
        };
        let frame = image.as_frame().map_err(|e| invalid(e.to_string()))?;
        let (encoding, bytes_per_pixel, data) = match image.format {
            PixelFormat::Mono8 => ("mono8", 1u32, image.data.clone()),
            PixelFormat::Mono12 | PixelFormat::Mono16 => ("mono16", 2, image.data.clone()),
            PixelFormat::Mono12p | PixelFormat::Mono12Packed => (
                "mono16",
                2,
                frame
                    .to_u16()
                    .iter()
                    .flat_map(|v| v.to_le_bytes())
                    .collect(),
            ),
        };
        let step = image
            .width
            .checked_mul(bytes_per_pixel)
            .ok_or_else(|| invalid(format!("row of {} pixels is too long", image.width)))?;
        if u32::try_from(data.len()).is_err() {
            return Err(invalid(format!(
                "{} bytes of image data exceed the 4 GiB a ROS image can hold",
                data.len()
            )));
        }
        let header = Header {
            stamp,
            frame_id: CAMERA_FRAME_ID.into(),
        };
        let msg = ImageMsg {
            header: header.clone(),
            height: image.height,
            width: image.width,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        };
        let image_bytes = cdr::encode_image(&msg);
        let metadata = MetadataRecord {
            pixel_format: Some(image.format.name().to_owned()),
            bits: Some(image.format.bits()),
            meta: meta.clone(),
        };
        let meta_bytes =
            cdr::encode_frame_metadata(&FrameMetadataMsg::from_record(header.clone(), &metadata));
        let camera_info = self
            .lens
            .map(|lens| {
                CameraInfoMsg::from_lens(
                    header,
                    &lens,
                    meta.geometry(image.width, image.height).map(|g| g.readout),
                    image.width,
                    image.height,
                )
            })
            .filter(|c| !self.camera_info.as_ref().is_some_and(|l| l.same_camera(c)));
        if camera_info.is_some() {
            self.channel(Topic::CameraInfo)?;
        }
        self.channel(Topic::Metadata)?;
        self.channel(Topic::Image)?;
        if let Some(c) = camera_info {
            self.write_message(Topic::CameraInfo, ns, &cdr::encode_camera_info(&c))?;
            self.camera_info = Some(c);
        }
        self.write_message(Topic::Metadata, ns, &meta_bytes)?;
        self.write_message(Topic::Image, ns, &image_bytes)
    }

    /// Records the attitude reference at `time` on [`IMU_TOPIC`] as an ENU orientation
    /// quaternion (see [`attitude_to_quaternion`]): true heading clockwise from north, pitch
    /// positive nose up, roll positive right side down, degrees. Angular velocity and linear
    /// acceleration are marked "not provided" (covariance element 0 = −1); the orientation
    /// covariance is 0. Refuses non-finite angles.
    pub fn write_imu(
        &mut self,
        time: DateTime<Utc>,
        heading_deg: f64,
        pitch_deg: f64,
        roll_deg: f64,
    ) -> Result<(), RecordingError> {
        let (ns, stamp) = self.stamp(time, "attitude sample")?;
        if !(heading_deg.is_finite() && pitch_deg.is_finite() && roll_deg.is_finite()) {
            return Err(RecordingError::InvalidInput {
                path: self.path.clone(),
                what: "attitude sample",
                reason: format!(
                    "angles must be finite (heading {heading_deg}°, pitch {pitch_deg}°, roll {roll_deg}°)"
                ),
            });
        }
        let mut msg = ImuMsg {
            header: Header {
                stamp,
                frame_id: BODY_FRAME_ID.into(),
            },
            orientation: attitude_to_quaternion(heading_deg, pitch_deg, roll_deg),
            ..ImuMsg::default()
        };
        msg.angular_velocity_covariance[0] = -1.0;
        msg.linear_acceleration_covariance[0] = -1.0;
        let bytes = cdr::encode_imu(&msg);
        self.channel(Topic::Imu)?;
        self.write_message(Topic::Imu, ns, &bytes)
    }

    /// Records the engine's solution of the frame captured at `time` on [`HEADING_TOPIC`]
    /// (`skycompass_msgs/msg/HeadingSolution`, stamped with `time`, frame [`BODY_FRAME_ID`]).
    pub fn write_heading(
        &mut self,
        time: DateTime<Utc>,
        solution: &HeadingSolution,
    ) -> Result<(), RecordingError> {
        let (ns, stamp) = self.stamp(time, "heading")?;
        let header = Header {
            stamp,
            frame_id: BODY_FRAME_ID.into(),
        };
        let bytes = cdr::encode_heading(&HeadingMsg::from_solution(header, solution));
        self.channel(Topic::Heading)?;
        self.write_message(Topic::Heading, ns, &bytes)
    }

    /// Closes the open chunk and hands everything to the operating system, so that a crash
    /// from now on cannot lose what was written so far.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.since_flush = 0;
        self.mcap.flush().map_err(|source| RecordingError::Write {
            path: self.path.clone(),
            action: "closing a chunk".into(),
            source,
        })
    }

    /// Writes the last chunk, the summary and the indexes, syncs the file to disk and returns
    /// what was written.
    pub fn finish(self) -> Result<RecordingStats, RecordingError> {
        let RecordingWriter {
            path,
            mut mcap,
            messages,
            bounds,
            ..
        } = self;
        let summary = mcap.finish().map_err(|source| RecordingError::Write {
            path: path.clone(),
            action: "writing the summary".into(),
            source,
        })?;
        let file = mcap
            .into_inner()
            .finish()
            .map_err(|e| RecordingError::io(&path, "write the summary", e))?;
        file.sync_all()
            .map_err(|e| RecordingError::io(&path, "sync the file to disk", e))?;
        let bytes = file
            .metadata()
            .map_err(|e| RecordingError::io(&path, "read the file size", e))?
            .len();
        Ok(RecordingStats {
            path,
            messages,
            chunks: summary.stats.map_or(0, |s| s.chunk_count),
            bytes,
            start: bounds.and_then(|(s, _)| super::ns_to_time(s)),
            end: bounds.and_then(|(_, e)| super::ns_to_time(e)),
        })
    }

    /// Log time of `time`, or the refusal naming `what`.
    fn log_time(&self, time: DateTime<Utc>, what: &'static str) -> Result<u64, RecordingError> {
        time_to_ns(time).ok_or_else(|| RecordingError::InvalidInput {
            path: self.path.clone(),
            what,
            reason: format!("time {time} is before the Unix epoch (MCAP log times are unsigned)"),
        })
    }

    /// Log time and ROS header stamp of `time`.
    fn stamp(
        &self,
        time: DateTime<Utc>,
        what: &'static str,
    ) -> Result<(u64, cdr::Time), RecordingError> {
        let ns = self.log_time(time, what)?;
        let sec = i32::try_from(ns / 1_000_000_000).map_err(|_| RecordingError::InvalidInput {
            path: self.path.clone(),
            what,
            reason: format!(
                "time {time} is after 2038-01-19T03:14:07Z, the last time a ROS 2 header stamp \
                 (int32 seconds) can hold"
            ),
        })?;
        let nanosec = (ns % 1_000_000_000) as u32;
        Ok((ns, cdr::Time { sec, nanosec }))
    }

    /// The channel of `topic`, registering it (and its schema) on first use.
    fn channel(&mut self, topic: Topic) -> Result<u16, RecordingError> {
        if let Some(id) = self.channels[topic as usize] {
            return Ok(id);
        }
        let (schema_name, schema) = topic.schema();
        let err = |source| RecordingError::Write {
            path: self.path.clone(),
            action: format!("registering channel {}", topic.name()),
            source,
        };
        let schema_id = self
            .mcap
            .add_schema(schema_name, "ros2msg", schema.as_bytes())
            .map_err(err)?;
        let metadata =
            BTreeMap::from([("offered_qos_profiles".to_owned(), OFFERED_QOS.to_owned())]);
        let id = self
            .mcap
            .add_channel(schema_id, topic.name(), "cdr", &metadata)
            .map_err(|source| RecordingError::Write {
                path: self.path.clone(),
                action: format!("registering channel {}", topic.name()),
                source,
            })?;
        self.channels[topic as usize] = Some(id);
        Ok(id)
    }

    fn write_message(&mut self, topic: Topic, ns: u64, data: &[u8]) -> Result<(), RecordingError> {
        let channel_id = self.channel(topic)?;
        let slot = topic as usize;
        let header = MessageHeader {
            channel_id,
            sequence: self.sequences[slot],
            log_time: ns,
            publish_time: ns,
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|source| RecordingError::Write {
                path: self.path.clone(),
                action: format!("writing a message on {}", topic.name()),
                source,
            })?;
        self.sequences[slot] = self.sequences[slot].wrapping_add(1);
        *self.messages.entry(topic.name().to_owned()).or_insert(0) += 1;
        self.bounds = Some(match self.bounds {
            None => (ns, ns),
            Some((s, e)) => (s.min(ns), e.max(ns)),
        });
        self.since_flush += 1;
        if self
            .options
            .flush_every_messages
            .is_some_and(|n| self.since_flush >= n)
        {
            self.flush()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemas_have_the_rosbag2_shape() {
        let sep = "\n================================================================================\nMSG: ";
        let parts: Vec<&str> = IMAGE_SCHEMA.split(sep).collect();
        assert_eq!(parts.len(), 3);
        assert!(parts[0].contains("\nuint8[] data"));
        assert!(parts[1].starts_with("std_msgs/Header\n"));
        assert!(parts[2].starts_with("builtin_interfaces/Time\n"));
        assert!(parts[2].ends_with("uint32 nanosec\n"));
        let parts: Vec<&str> = IMU_SCHEMA.split(sep).collect();
        let names: Vec<&str> = parts[1..]
            .iter()
            .map(|p| p.split('\n').next().unwrap_or(""))
            .collect();
        assert_eq!(
            names,
            [
                "geometry_msgs/Quaternion",
                "geometry_msgs/Vector3",
                "std_msgs/Header",
                "builtin_interfaces/Time"
            ]
        );
        // Every part but the last ends in the .msg file's newline, then the separator's.
        assert!(IMU_SCHEMA.contains("x, y z\n\n===="));
    }

    /// The names of the definitions after the first, in order.
    fn dependencies(schema: &str) -> Vec<&str> {
        schema
            .split(SEPARATOR)
            .skip(1)
            .map(|p| p.split('\n').next().unwrap_or(""))
            .collect()
    }

    const SEPARATOR: &str =
        "\n================================================================================\nMSG: ";

    #[test]
    fn own_definitions_are_the_msg_files_of_the_repository() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("msg/skycompass_msgs/msg");
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        assert_eq!(files, ["FrameMetadata.msg", "HeadingSolution.msg"]);
        for (file, schema) in [
            ("FrameMetadata.msg", FRAME_METADATA_SCHEMA),
            ("HeadingSolution.msg", HEADING_SCHEMA),
        ] {
            let text = std::fs::read_to_string(dir.join(file)).unwrap();
            let parts: Vec<&str> = schema.split(SEPARATOR).collect();
            // The file's text, then each dependency once, as rosbag2 writes them.
            assert_eq!(
                parts[0],
                text.trim_end_matches('\n').to_owned() + "\n",
                "{file}"
            );
            assert_eq!(
                dependencies(schema),
                ["std_msgs/Header", "builtin_interfaces/Time"],
                "{file}"
            );
            assert_eq!(
                parts[1].strip_prefix("std_msgs/Header\n"),
                IMAGE_SCHEMA
                    .split(SEPARATOR)
                    .nth(1)
                    .and_then(|p| p.strip_prefix("std_msgs/Header\n"))
            );
            // Every field line is `type name`, of a type ROS 2 knows or one defined below.
            for line in text
                .lines()
                .map(|l| l.split('#').next().unwrap_or("").trim())
            {
                if line.is_empty() {
                    continue;
                }
                let words: Vec<&str> = line.split_whitespace().collect();
                assert_eq!(words.len(), 2, "{file}: {line:?}");
                assert!(
                    [
                        "bool",
                        "uint8",
                        "uint32",
                        "uint64",
                        "int64",
                        "float64",
                        "string",
                        "std_msgs/Header"
                    ]
                    .contains(&words[0]),
                    "{file}: {line:?}"
                );
            }
        }
        assert_eq!(
            dependencies(CAMERA_INFO_SCHEMA),
            [
                "sensor_msgs/RegionOfInterest",
                "std_msgs/Header",
                "builtin_interfaces/Time"
            ]
        );
    }
}
