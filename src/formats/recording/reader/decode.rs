//! Messages decoded into what the recording holds: frames, attitude samples, headings.
//!
//! [`Messages`] takes the ordered raw messages of one log time together, so that the k-th
//! image of a time is paired with the k-th metadata message of the same time whichever came
//! first in the file. Every message is checked against the encoding and schema its topic
//! needs (CDR `sensor_msgs/msg/Image`, `Imu` and `CameraInfo`; metadata and headings as CDR
//! `skycompass_msgs` messages or, in the first format, JSON); one that does not decode is an
//! `Err` item naming the topic, the log time and the reason, and reading goes on after it. Times come from `header.stamp`, or the log time when the stamp is zero.

use std::collections::VecDeque;
use std::path::Path;

use crate::pixel::{PixelFormat, RawImage};
use chrono::{DateTime, Utc};

use crate::formats::recording::cdr;
use crate::formats::recording::{
    is_ned_frame, ned_frd_to_enu_flu, ns_to_time, quaternion_to_attitude, MetadataRecord,
    RecordingError, CAMERA_INFO_TOPIC, HEADING_TOPIC, IMAGE_TOPIC, IMU_TOPIC, METADATA_TOPIC,
};

use super::order::{RawMessage, RawMessages};
use super::{
    RecordedCameraInfo, RecordedFrame, RecordedImu, RecordedMessage, RecordingReader, TimeSource,
};

/// Iterator over a recording's messages; see [`RecordingReader::messages`].
pub struct Messages<'r> {
    raw: RawMessages<'r>,
    lookahead: Option<Result<RawMessage, RecordingError>>,
    out: VecDeque<Result<RecordedMessage, RecordingError>>,
}

impl Iterator for Messages<'_> {
    type Item = Result<RecordedMessage, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(m) = self.out.pop_front() {
                return Some(m);
            }
            let first = match self.lookahead.take().or_else(|| self.raw.next())? {
                Ok(m) => m,
                Err(e) => return Some(Err(e)),
            };
            let mut group = vec![first];
            loop {
                match self.raw.next() {
                    Some(Ok(m)) if m.time == group[0].time => group.push(m),
                    other => {
                        self.lookahead = other;
                        break;
                    }
                }
            }
            self.decode_group(group);
        }
    }
}

impl<'r> Messages<'r> {
    /// The messages of `reader`, from its first item.
    pub(super) fn new(reader: &'r RecordingReader) -> Self {
        Messages {
            raw: RawMessages::new(reader),
            lookahead: None,
            out: VecDeque::new(),
        }
    }

    fn path(&self) -> &Path {
        &self.raw.reader.path
    }

    fn message_error(&self, m: &RawMessage, reason: String) -> RecordingError {
        RecordingError::Message {
            path: self.path().to_owned(),
            topic: m.channel.topic.clone(),
            log_time_ns: m.time,
            reason,
        }
    }

    fn time(&self, m: &RawMessage) -> Result<DateTime<Utc>, RecordingError> {
        ns_to_time(m.time)
            .ok_or_else(|| self.message_error(m, "log time is out of the calendar's range".into()))
    }

    /// Decodes messages of one log time, pairing the k-th image with the k-th metadata.
    fn decode_group(&mut self, group: Vec<RawMessage>) {
        let mut metas: VecDeque<Option<MetadataRecord>> = VecDeque::new();
        let mut meta_errors = Vec::new();
        let images = group
            .iter()
            .filter(|m| m.channel.topic == IMAGE_TOPIC)
            .count();
        let mut meta_seen = 0usize;
        let mut unpaired_meta = Vec::new();
        for (i, m) in group.iter().enumerate() {
            if m.channel.topic != METADATA_TOPIC {
                continue;
            }
            meta_seen += 1;
            if meta_seen > images {
                unpaired_meta.push(i);
                continue;
            }
            match self.decode_metadata(m) {
                Ok(r) => metas.push_back(Some(r)),
                Err(e) => {
                    metas.push_back(None);
                    meta_errors.push(e);
                }
            }
        }
        self.out.extend(meta_errors.into_iter().map(Err));
        for (i, mut m) in group.into_iter().enumerate() {
            let m = &mut m;
            let item = match m.channel.topic.as_str() {
                IMAGE_TOPIC => {
                    let meta = metas.pop_front().flatten();
                    self.decode_frame(m, meta).map(RecordedMessage::Frame)
                }
                METADATA_TOPIC if !unpaired_meta.contains(&i) => continue,
                IMU_TOPIC => self.decode_imu(m),
                HEADING_TOPIC => self.decode_heading(m),
                CAMERA_INFO_TOPIC => self.decode_camera_info(m),
                _ => self.time(m).map(|time| RecordedMessage::Other {
                    topic: m.channel.topic.clone(),
                    time,
                }),
            };
            self.out.push_back(item);
        }
    }

    /// Whether the channel is JSON (the first format), else CDR of `type_name` (or an error).
    fn is_json(&self, m: &RawMessage, type_name: &str) -> Result<bool, RecordingError> {
        if m.channel.message_encoding == "json" {
            return Ok(true);
        }
        if m.channel.message_encoding != "cdr" {
            return Err(self.message_error(
                m,
                format!(
                    "message encoding {:?} is not supported (expected \"cdr\" with \
                     {type_name:?}, or \"json\")",
                    m.channel.message_encoding
                ),
            ));
        }
        self.check_cdr(m, type_name).map(|()| false)
    }

    /// Checks the channel is CDR of `type_name` (or has no schema).
    fn check_cdr(&self, m: &RawMessage, type_name: &str) -> Result<(), RecordingError> {
        if m.channel.message_encoding != "cdr" {
            return Err(self.message_error(
                m,
                format!(
                    "message encoding {:?} is not supported (expected \"cdr\")",
                    m.channel.message_encoding
                ),
            ));
        }
        if let Some(schema) = &m.channel.schema {
            let short = type_name.replacen("/msg/", "/", 1);
            if schema.name != type_name && schema.name != short {
                return Err(self.message_error(
                    m,
                    format!(
                        "message type {:?} is not supported (expected {type_name:?})",
                        schema.name
                    ),
                ));
            }
        }
        Ok(())
    }

    fn decode_metadata(&self, m: &RawMessage) -> Result<MetadataRecord, RecordingError> {
        if self.is_json(m, "skycompass_msgs/msg/FrameMetadata")? {
            return serde_json::from_slice(&m.data)
                .map_err(|e| self.message_error(m, format!("metadata is not valid: {e}")));
        }
        cdr::decode_frame_metadata(&m.data)
            .map_err(|e| e.to_string())
            .and_then(|msg| msg.to_record())
            .map_err(|e| self.message_error(m, format!("metadata is not valid: {e}")))
    }

    fn decode_heading(&self, m: &RawMessage) -> Result<RecordedMessage, RecordingError> {
        let value = if self.is_json(m, "skycompass_msgs/msg/HeadingSolution")? {
            serde_json::from_slice(&m.data)
                .map_err(|e| self.message_error(m, format!("heading is not valid JSON: {e}")))?
        } else {
            cdr::decode_heading(&m.data)
                .map_err(|e| self.message_error(m, e.to_string()))?
                .to_json()
        };
        Ok(RecordedMessage::Heading {
            time: self.time(m)?,
            value,
        })
    }

    fn decode_camera_info(&self, m: &RawMessage) -> Result<RecordedMessage, RecordingError> {
        self.check_cdr(m, "sensor_msgs/msg/CameraInfo")?;
        let info =
            cdr::decode_camera_info(&m.data).map_err(|e| self.message_error(m, e.to_string()))?;
        let (time, _) = self.stamp_time(m, info.header.stamp)?;
        Ok(RecordedMessage::CameraInfo(RecordedCameraInfo {
            time,
            info,
        }))
    }

    /// The message's time: its `header.stamp`, or the log time when the stamp is zero.
    fn stamp_time(
        &self,
        m: &RawMessage,
        stamp: cdr::Time,
    ) -> Result<(DateTime<Utc>, TimeSource), RecordingError> {
        if stamp == cdr::Time::default() {
            return Ok((self.time(m)?, TimeSource::LogTime));
        }
        let t = (stamp.nanosec < 1_000_000_000)
            .then(|| DateTime::from_timestamp(i64::from(stamp.sec), stamp.nanosec))
            .flatten()
            .ok_or_else(|| {
                self.message_error(
                    m,
                    format!(
                        "header.stamp {}.{:09} s is not a valid time",
                        stamp.sec, stamp.nanosec
                    ),
                )
            })?;
        Ok((t, TimeSource::Stamp))
    }

    fn decode_imu(&self, m: &RawMessage) -> Result<RecordedMessage, RecordingError> {
        self.check_cdr(m, "sensor_msgs/msg/Imu")?;
        let msg = cdr::decode_imu(&m.data).map_err(|e| self.message_error(m, e.to_string()))?;
        let (time, time_source) = self.stamp_time(m, msg.header.stamp)?;
        if msg.orientation_covariance[0] == -1.0 {
            return Ok(RecordedMessage::ImuWithoutOrientation { time });
        }
        let orientation = if is_ned_frame(&msg.header.frame_id) {
            ned_frd_to_enu_flu(msg.orientation)
        } else {
            msg.orientation
        };
        let (heading_deg, pitch_deg, roll_deg) = quaternion_to_attitude(orientation);
        if heading_deg.is_nan() || pitch_deg.is_nan() || roll_deg.is_nan() {
            return Err(self.message_error(
                m,
                format!(
                    "orientation quaternion {:?} is zero or not finite",
                    msg.orientation
                ),
            ));
        }
        Ok(RecordedMessage::Imu(RecordedImu {
            time,
            time_source,
            log_time: self.time(m)?,
            heading_deg,
            pitch_deg,
            roll_deg,
            orientation,
        }))
    }

    fn decode_frame(
        &self,
        m: &mut RawMessage,
        meta: Option<MetadataRecord>,
    ) -> Result<RecordedFrame, RecordingError> {
        self.check_cdr(m, "sensor_msgs/msg/Image")?;
        let log_time = self.time(m)?;
        // Decoded when it was taken out of its chunk, or now, in place.
        let msg = match m.image.take() {
            Some(msg) => msg,
            None => cdr::decode_image_owned(std::mem::take(&mut m.data))
                .map_err(|e| self.message_error(m, e.to_string()))?,
        };
        let (time, time_source) = self.stamp_time(m, msg.header.stamp)?;
        let bytes_per_pixel: u64 = match msg.encoding.as_str() {
            "mono8" | "8UC1" => 1,
            "mono16" | "16UC1" => 2,
            other => {
                return Err(self.message_error(
                    m,
                    format!(
                        "image encoding {other:?} is not supported (accepted: mono8, 8UC1, \
                         mono16, 16UC1)"
                    ),
                ))
            }
        };
        let (width, height, step) = (
            u64::from(msg.width),
            u64::from(msg.height),
            u64::from(msg.step),
        );
        let row = width * bytes_per_pixel;
        if step < row {
            return Err(self.message_error(
                m,
                format!(
                    "step {step} is shorter than a row of {width} {}-byte pixels",
                    bytes_per_pixel
                ),
            ));
        }
        let needed = step * height;
        if (msg.data.len() as u64) < needed {
            return Err(self.message_error(
                m,
                format!(
                    "image {width}x{height} with step {step} needs {needed} bytes of data, but \
                     has {}",
                    msg.data.len()
                ),
            ));
        }
        // Both fit in usize: they are at most data.len().
        let (row, step) = (row as usize, step as usize);
        let mut data = if step == row {
            let mut d = msg.data;
            d.truncate(row * height as usize);
            d
        } else {
            msg.data
                .chunks(step)
                .take(height as usize)
                .flat_map(|r| &r[..row])
                .copied()
                .collect()
        };
        let format = if bytes_per_pixel == 1 {
            PixelFormat::Mono8
        } else {
            if msg.is_bigendian != 0 {
                for px in data.chunks_exact_mut(2) {
                    px.swap(0, 1);
                }
            }
            let says_12 = meta.as_ref().is_some_and(|r| r.bits == Some(12));
            let fits_12 = || {
                data.chunks_exact(2)
                    .all(|px| u16::from_le_bytes([px[0], px[1]]) <= 0x0FFF)
            };
            if says_12 && fits_12() {
                PixelFormat::Mono12
            } else {
                PixelFormat::Mono16
            }
        };
        let image = RawImage {
            width: msg.width,
            height: msg.height,
            format,
            data,
        };
        image
            .as_frame()
            .map_err(|e| self.message_error(m, format!("not a usable mosaic: {e}")))?;
        let camera_format = meta
            .as_ref()
            .and_then(|r| r.pixel_format.as_deref())
            .and_then(|n| PixelFormat::from_name(n).ok());
        Ok(RecordedFrame {
            time,
            time_source,
            log_time,
            image,
            meta: meta.map(|r| r.meta),
            camera_format,
        })
    }
}
