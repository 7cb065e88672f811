//! Reads recordings, including truncated ones and files written by other tools.
//!
//! [`Recording::open`] scans the file's top-level records once (reading only record headers,
//! so opening is quick for large files) and notes where the data ends. [`RecordingReader::messages`]
//! then decompresses chunks one by one and yields the messages in log-time order: a message
//! is released once no chunk still to be read starts earlier, so memory holds only
//! overlapping chunks. A file that ends early (a crash mid-write) yields every message of
//! every complete chunk and then one [`RecordingError::Truncated`].
//!
//! Reading has three stages, one file each, so that a change to one (a new message type, a
//! new kind of damage) does not have to be read through the others:
//!
//! 1. `scan`: the top-level records of the file — header, chunks, summary, footer — into
//!    the index a [`RecordingReader`] keeps, resynchronising at the next intact chunk after
//!    damage.
//! 2. `order`: chunk after chunk, decompressed and CRC-checked, into undecoded messages
//!    released in log-time order within a bounded window.
//! 3. `decode`: those messages into frames (images paired with their metadata), attitude
//!    samples and headings ([`Messages`]).
//!
//! This file holds the public types and what the index answers by itself (the summary).

mod decode;
mod order;
mod scan;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::pixel::{PixelFormat, RawImage};
use chrono::{DateTime, Utc};
use mcap::records::Statistics;

use super::{ns_to_time, FrameMeta, RecordingError, IMAGE_TOPIC, IMU_TOPIC};

pub use decode::Messages;
use order::RawMessages;

/// Entry point for reading: `Recording::open(path)`.
#[derive(Debug, Clone, Copy)]
pub struct Recording;

impl Recording {
    /// Opens a recording for reading (see [`RecordingReader::open`]).
    pub fn open(path: impl AsRef<Path>) -> Result<RecordingReader, RecordingError> {
        RecordingReader::open(path.as_ref())
    }
}

/// Which clock a message's [`time`](RecordedFrame::time) comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TimeSource {
    /// The ROS `header.stamp`: the capture or sample time the writer put in the message.
    Stamp,
    /// The MCAP log time, because the stamp is zero (when the message was logged, which can
    /// be later than the capture).
    LogTime,
}

impl TimeSource {
    /// `header.stamp` or `log time`.
    pub fn label(self) -> &'static str {
        match self {
            TimeSource::Stamp => "header.stamp",
            TimeSource::LogTime => "log time",
        }
    }
}

/// One camera frame read back.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    /// Capture time: the image's `header.stamp`, or its log time when the stamp is zero.
    pub time: DateTime<Utc>,
    /// Where `time` comes from.
    pub time_source: TimeSource,
    /// The message's MCAP log time.
    pub log_time: DateTime<Utc>,
    /// The raw mosaic: `Mono8` for 8-bit data; for 16-bit data `Mono12` when the metadata
    /// says 12 bits and no value exceeds 4095, else `Mono16`.
    pub image: RawImage,
    /// The frame's metadata, if the recording has it.
    pub meta: Option<FrameMeta>,
    /// The camera's pixel format as the metadata names it (e.g. `Mono12p`, unpacked in the
    /// file), if known.
    pub camera_format: Option<PixelFormat>,
}

/// One attitude sample read back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedImu {
    /// Sample time: the message's `header.stamp`, or its log time when the stamp is zero.
    pub time: DateTime<Utc>,
    /// Where `time` comes from.
    pub time_source: TimeSource,
    /// The message's MCAP log time.
    pub log_time: DateTime<Utc>,
    /// True heading of the forward axis, degrees clockwise from north, `[0, 360)`.
    pub heading_deg: f64,
    /// Pitch, degrees, positive nose up.
    pub pitch_deg: f64,
    /// Roll, degrees, positive right side down.
    pub roll_deg: f64,
    /// The ENU orientation quaternion `[x, y, z, w]` (REP 103): as recorded, or converted from
    /// NED when `header.frame_id` ends in `_ned`.
    pub orientation: [f64; 4],
}

/// The camera information of the frames from `time` on.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedCameraInfo {
    /// Its `header.stamp`, or its log time when the stamp is zero.
    pub time: DateTime<Utc>,
    /// The message as recorded.
    pub info: crate::formats::recording::cdr::CameraInfoMsg,
}

/// A message read back, in log-time order.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordedMessage {
    /// An image with its metadata (paired by log time).
    Frame(RecordedFrame),
    /// An attitude sample.
    Imu(RecordedImu),
    /// An `/ins/imu` sample without orientation (`orientation_covariance[0] = -1`, legal in
    /// ROS): nothing to use, nothing wrong.
    ImuWithoutOrientation {
        /// Sample time (stamp, or log time when the stamp is zero).
        time: DateTime<Utc>,
    },
    /// The engine's solution of a frame.
    Heading {
        /// Log time.
        time: DateTime<Utc>,
        /// As JSON: the value as written in the first format; from a
        /// `skycompass_msgs/msg/HeadingSolution`, [`cdr::HeadingMsg::to_json`].
        ///
        /// [`cdr::HeadingMsg::to_json`]: crate::formats::recording::cdr::HeadingMsg::to_json
        value: serde_json::Value,
    },
    /// The lens of the frames that follow.
    CameraInfo(RecordedCameraInfo),
    /// A message on another topic (or metadata without an image at its log time).
    Other {
        /// The topic.
        topic: String,
        /// Log time.
        time: DateTime<Utc>,
    },
}

impl RecordedMessage {
    /// The message's time: the capture or sample time of a frame or attitude sample (see
    /// [`RecordedFrame::time`]), else the log time.
    pub fn time(&self) -> DateTime<Utc> {
        match self {
            RecordedMessage::Frame(f) => f.time,
            RecordedMessage::Imu(i) => i.time,
            RecordedMessage::CameraInfo(c) => c.time,
            RecordedMessage::ImuWithoutOrientation { time }
            | RecordedMessage::Heading { time, .. }
            | RecordedMessage::Other { time, .. } => *time,
        }
    }
}

/// What a recording holds, from its summary section or, when it has none (a truncated file),
/// from reading it through.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    /// MCAP messages per topic (a frame counts on both the image and the metadata topic).
    pub topics: BTreeMap<String, u64>,
    /// All MCAP messages.
    pub messages: u64,
    /// Earliest log time.
    pub start: Option<DateTime<Utc>>,
    /// Latest log time.
    pub end: Option<DateTime<Utc>>,
    /// Whether the file is complete (ends with its footer and magic).
    pub complete: bool,
    /// Why reading stopped early, for an incomplete or damaged file.
    pub problem: Option<String>,
}

impl RecordingSummary {
    /// Messages on `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.topics.get(topic).copied().unwrap_or(0)
    }

    /// Number of images.
    pub fn frames(&self) -> u64 {
        self.count(IMAGE_TOPIC)
    }

    /// Whether the recording has attitude samples on [`IMU_TOPIC`].
    pub fn has_attitude(&self) -> bool {
        self.count(IMU_TOPIC) > 0
    }
}

/// A top-level data-section record that holds or defines messages.
#[derive(Debug, Clone)]
struct Item {
    offset: u64,
    body_len: u64,
    kind: ItemKind,
    /// Earliest log time the item can hold (chunk start time, message log time).
    min_time: Option<u64>,
}

#[derive(Debug, Clone)]
enum ItemKind {
    /// A damaged stretch of the data section that was skipped.
    Damage {
        /// What was wrong and what was skipped.
        reason: String,
    },
    Chunk {
        uncompressed_size: u64,
    },
    Message,
    /// A schema or channel record, with its opcode.
    Definition(u8),
}

/// Why the data ends before a proper footer.
#[derive(Debug, Clone)]
enum Problem {
    Truncated { detail: String },
    Corrupt { offset: u64, reason: String },
}

/// What the summary section says.
#[derive(Debug, Clone, Default)]
struct SummarySection {
    stats: Option<Statistics>,
    topics: HashMap<u16, String>,
}

/// An opened recording. Cheap to keep: it holds the record index, not the data.
#[derive(Debug, Clone)]
pub struct RecordingReader {
    path: PathBuf,
    file_len: u64,
    profile: String,
    library: String,
    items: Vec<Item>,
    /// `suffix_min[i]`: the smallest `min_time` of `items[i..]`.
    suffix_min: Vec<Option<u64>>,
    problem: Option<Problem>,
    last_complete_chunk: Option<u64>,
    summary: SummarySection,
    /// Bytes of messages held back to restore log-time order ([`MAX_REORDER_BYTES`]).
    reorder_bytes: usize,
}

impl RecordingReader {
    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// File size in bytes when opened.
    pub fn file_len(&self) -> u64 {
        self.file_len
    }

    /// The MCAP header's profile (`"ros2"` for recordings).
    pub fn profile(&self) -> &str {
        &self.profile
    }

    /// The MCAP header's library (the writing program).
    pub fn library(&self) -> &str {
        &self.library
    }

    /// Whether the file ends with a proper footer (not truncated or damaged).
    pub fn is_complete(&self) -> bool {
        self.problem.is_none()
    }

    /// All messages in log-time order (file order among equal times), images paired with
    /// their metadata.
    ///
    /// An item is `Err` for a message that cannot be decoded or is not supported (e.g. an
    /// `rgb8` image); iteration goes on after it. A truncated or damaged file ends with one
    /// [`RecordingError::Truncated`] or [`RecordingError::Corrupt`] after every message that
    /// could be read; nothing follows it.
    pub fn messages(&self) -> Messages<'_> {
        Messages::new(self)
    }

    /// Counts per topic and the time span: from the summary section of a complete file, else
    /// by reading the file through (without decoding images).
    pub fn summary(&self) -> Result<RecordingSummary, RecordingError> {
        if self.problem.is_none() {
            if let Some(stats) = &self.summary.stats {
                let mut topics = BTreeMap::new();
                for (id, n) in &stats.channel_message_counts {
                    let topic = self
                        .summary
                        .topics
                        .get(id)
                        .cloned()
                        .unwrap_or_else(|| format!("(channel {id})"));
                    *topics.entry(topic).or_insert(0) += n;
                }
                let any = stats.message_count > 0;
                return Ok(RecordingSummary {
                    topics,
                    messages: stats.message_count,
                    start: any.then(|| ns_to_time(stats.message_start_time)).flatten(),
                    end: any.then(|| ns_to_time(stats.message_end_time)).flatten(),
                    complete: true,
                    problem: None,
                });
            }
        }
        let mut s = RecordingSummary {
            topics: BTreeMap::new(),
            messages: 0,
            start: None,
            end: None,
            complete: self.problem.is_none(),
            problem: None,
        };
        let (mut lo, mut hi) = (u64::MAX, 0u64);
        for m in RawMessages::new(self) {
            match m {
                Ok(m) => {
                    *s.topics.entry(m.channel.topic.clone()).or_insert(0) += 1;
                    s.messages += 1;
                    lo = lo.min(m.time);
                    hi = hi.max(m.time);
                }
                Err(e) => s.problem = Some(e.to_string()),
            }
        }
        if s.messages > 0 {
            s.start = ns_to_time(lo);
            s.end = ns_to_time(hi);
        }
        Ok(s)
    }

    /// Whether the recording has attitude samples (see [`RecordingSummary::has_attitude`]).
    pub fn has_attitude(&self) -> Result<bool, RecordingError> {
        self.summary().map(|s| s.has_attitude())
    }

    fn problem_error(&self, problem: &Problem, messages: u64) -> RecordingError {
        match problem {
            Problem::Truncated { detail } => RecordingError::Truncated {
                path: self.path.clone(),
                messages,
                last_complete_chunk: self.last_complete_chunk,
                detail: detail.clone(),
            },
            Problem::Corrupt { offset, reason } => RecordingError::Corrupt {
                path: self.path.clone(),
                offset: *offset,
                messages,
                reason: reason.clone(),
            },
        }
    }
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_cdr;
#[cfg(test)]
mod tests_damage;
#[cfg(test)]
mod tests_v1;
