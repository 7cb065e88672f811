//! Reads recordings, including truncated ones and files written by other tools.
//!
//! [`Recording::open`] scans the file's top-level records once (reading only record headers,
//! so opening is quick for large files) and notes where the data ends. [`RecordingReader::messages`]
//! then decompresses chunks one by one and yields the messages in log-time order: a message
//! is released once no chunk still to be read starts earlier, so memory holds only
//! overlapping chunks. A file that ends early (a crash mid-write) yields every message of
//! every complete chunk and then one [`RecordingError::Truncated`].

use std::cmp::{Ordering, Reverse};
use std::collections::{BTreeMap, BinaryHeap, HashMap, VecDeque};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::pixel::{PixelFormat, RawImage};
use chrono::{DateTime, Utc};
use mcap::read::{parse_record, ChannelAccumulator};
use mcap::records::{op, Record, Statistics};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::{Channel, MAGIC};

use super::cdr;
use super::{
    is_ned_frame, ned_frd_to_enu_flu, ns_to_time, quaternion_to_attitude, FrameMeta,
    MetadataRecord, RecordingError, HEADING_TOPIC, IMAGE_TOPIC, IMU_TOPIC, METADATA_TOPIC,
};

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
    /// The daemon's output for a frame.
    Heading {
        /// Log time.
        time: DateTime<Utc>,
        /// The JSON value as written.
        value: serde_json::Value,
    },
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

/// Largest header, channel, schema or statistics record the scan reads into memory.
const MAX_SMALL_RECORD: u64 = 64 << 20;
/// Messages held back to restore log-time order, at most this many bytes (a few full frames)
/// or [`MAX_REORDER_MESSAGES`] messages; beyond, they are delivered in the order read.
const MAX_REORDER_BYTES: usize = 64 << 20;
/// See [`MAX_REORDER_BYTES`].
const MAX_REORDER_MESSAGES: usize = 100_000;
/// Cap on one record inside a chunk (bounds the decompression buffer).
const MAX_CHUNK_RECORD: u64 = 1 << 30;

/// Positional reads with errors that name the file.
struct Source<'p> {
    file: File,
    path: &'p Path,
}

impl Source<'_> {
    fn read_at(&mut self, pos: u64, buf: &mut [u8]) -> Result<(), RecordingError> {
        self.file
            .seek(SeekFrom::Start(pos))
            .and_then(|_| self.file.read_exact(buf))
            .map_err(|e| {
                RecordingError::io(
                    self.path,
                    format!("read {} bytes at byte {pos}", buf.len()),
                    e,
                )
            })
    }

    fn read_vec(&mut self, pos: u64, len: u64) -> Result<Vec<u8>, RecordingError> {
        let n = usize::try_from(len).map_err(|_| {
            RecordingError::io(
                self.path,
                format!("read {len} bytes at byte {pos}"),
                std::io::Error::other("record larger than memory"),
            )
        })?;
        let mut buf = vec![0u8; n];
        self.read_at(pos, &mut buf)?;
        Ok(buf)
    }
}

/// Compression names a chunk may carry.
const COMPRESSIONS: [&[u8]; 3] = [b"", b"zstd", b"lz4"];

/// Whether `b` (at least 57 bytes from a record's opcode) starts an intact-looking chunk record
/// that ends by `room` bytes from its start: opcode, a body length that matches its compression
/// and records fields, a known compression, start time ≤ end time.
fn looks_like_chunk(b: &[u8], room: u64) -> bool {
    if b.first() != Some(&op::CHUNK) || b.len() < 57 {
        return false;
    }
    let body_len = le_u64(b, 1);
    let (start, end) = (le_u64(b, 9), le_u64(b, 17));
    let mut c = [0u8; 4];
    c.copy_from_slice(&b[37..41]);
    let clen = u32::from_le_bytes(c) as usize;
    if clen > 4 || b.len() < 41 + clen + 8 || start > end {
        return false;
    }
    let name = &b[41..41 + clen];
    let records_len = le_u64(b, 41 + clen);
    COMPRESSIONS.contains(&name)
        && body_len.checked_add(9).is_some_and(|n| n <= room)
        && (40 + clen as u64).checked_add(records_len) == Some(body_len)
}

/// The offset of the first intact-looking chunk record at or after `from`, if any.
fn find_chunk(src: &mut Source<'_>, from: u64, len: u64) -> Result<Option<u64>, RecordingError> {
    const BLOCK: u64 = 1 << 20;
    const HEAD: u64 = 64;
    let mut at = from;
    while at < len {
        let n = (len - at).min(BLOCK + HEAD);
        let buf = src.read_vec(at, n)?;
        let scan = if n == len - at { n } else { BLOCK };
        for i in 0..scan as usize {
            if buf[i] == op::CHUNK {
                let end = (i + HEAD as usize).min(buf.len());
                if looks_like_chunk(&buf[i..end], len - (at + i as u64)) {
                    return Ok(Some(at + i as u64));
                }
            }
        }
        at += scan;
    }
    Ok(None)
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    if let Some(s) = b.get(at..at + 8) {
        a.copy_from_slice(s);
    }
    u64::from_le_bytes(a)
}

impl RecordingReader {
    /// Opens `path` and scans its record structure.
    ///
    /// Fails for a missing or unreadable file, an empty file, a file that is not MCAP, and a
    /// file cut inside its 8 magic bytes. A file that is truncated or damaged later opens, and
    /// [`messages`](Self::messages) ends with the error.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let (file, file_len) = crate::formats::input_file::open_regular(path)
            .map_err(|e| RecordingError::io(path, "open the file", e))?;
        let mut src = Source { file, path };
        if file_len == 0 {
            return Err(RecordingError::Empty {
                path: path.to_owned(),
            });
        }
        let n = file_len.min(MAGIC.len() as u64) as usize;
        let mut magic = [0u8; 8];
        src.read_at(0, &mut magic[..n])?;
        if magic[..n] != MAGIC[..n] {
            return Err(RecordingError::NotMcap {
                path: path.to_owned(),
            });
        }
        if n < MAGIC.len() {
            return Err(RecordingError::Truncated {
                path: path.to_owned(),
                messages: 0,
                last_complete_chunk: None,
                detail: format!("the file ends inside the MCAP magic bytes ({n} of 8)"),
            });
        }
        let mut reader = RecordingReader {
            path: path.to_owned(),
            file_len,
            profile: String::new(),
            library: String::new(),
            items: Vec::new(),
            suffix_min: Vec::new(),
            problem: None,
            last_complete_chunk: None,
            summary: SummarySection::default(),
            reorder_bytes: MAX_REORDER_BYTES,
        };
        reader.problem = reader.scan(&mut src)?;
        let mut min = None;
        reader.suffix_min = vec![None; reader.items.len() + 1];
        for (i, item) in reader.items.iter().enumerate().rev() {
            min = match (min, item.min_time) {
                (Some(a), Some(b)) => Some(u64::min(a, b)),
                (a, b) => a.or(b),
            };
            reader.suffix_min[i] = min;
        }
        Ok(reader)
    }

    /// Walks the top-level records from byte 8. Returns how the data ends, or `None` for a
    /// complete file.
    fn scan(&mut self, src: &mut Source<'_>) -> Result<Option<Problem>, RecordingError> {
        let len = self.file_len;
        let mut pos = MAGIC.len() as u64;
        let mut first = true;
        let mut in_summary = false;
        let corrupt = |offset: u64, reason: String| Ok(Some(Problem::Corrupt { offset, reason }));
        loop {
            if pos == len {
                return Ok(Some(Problem::Truncated {
                    detail: format!(
                        "the file ends at byte {len} without a footer (the writer did not finish)"
                    ),
                }));
            }
            if len - pos < 9 {
                return Ok(Some(Problem::Truncated {
                    detail: format!(
                        "the file ends at byte {len}, inside the record header at byte {pos}"
                    ),
                }));
            }
            let mut head = [0u8; 9];
            src.read_at(pos, &mut head)?;
            let opcode = head[0];
            let rlen = le_u64(&head, 1);
            let body = pos + 9;
            let Some(end) = body.checked_add(rlen).filter(|&e| e <= len) else {
                let problem = Problem::Truncated {
                    detail: format!(
                        "the record at byte {pos} (opcode {opcode:#04x}) claims {rlen} bytes, \
                         but the file ends at byte {len}"
                    ),
                };
                if first || in_summary {
                    return Ok(Some(problem));
                }
                // A damaged length, or the writer's cut: a later chunk tells which.
                match self.resync(src, pos, problem)? {
                    Ok(next) => {
                        pos = next;
                        continue;
                    }
                    Err(problem) => return Ok(Some(problem)),
                }
            };
            if first {
                if opcode != op::HEADER {
                    return corrupt(
                        pos,
                        format!("the first record has opcode {opcode:#04x}, not a header"),
                    );
                }
                if rlen > MAX_SMALL_RECORD {
                    return corrupt(pos, format!("header record of {rlen} bytes"));
                }
                match parse_record(op::HEADER, &src.read_vec(body, rlen)?) {
                    Ok(Record::Header(h)) => {
                        self.profile = h.profile;
                        self.library = h.library;
                    }
                    Ok(_) => {}
                    Err(e) => return corrupt(pos, format!("unreadable header record: {e}")),
                }
                first = false;
                pos = end;
                continue;
            }
            // Damage in the data section costs the damaged part only: reading resumes at the
            // next intact chunk.
            let damage = match opcode {
                _ if in_summary => None,
                0x00 => Some("invalid record opcode 0x00".to_owned()),
                op::FOOTER if rlen != 20 => Some(format!("footer record of {rlen} bytes, not 20")),
                op::MESSAGE if rlen < 22 => Some(format!("message record of {rlen} bytes")),
                op::CHUNK if rlen < 40 => Some(format!("chunk record of {rlen} bytes")),
                _ => None,
            };
            if let Some(reason) = damage {
                match self.resync(
                    src,
                    pos,
                    Problem::Corrupt {
                        offset: pos,
                        reason,
                    },
                )? {
                    Ok(next) => {
                        pos = next;
                        continue;
                    }
                    Err(problem) => return Ok(Some(problem)),
                }
            }
            match opcode {
                0x00 => return corrupt(pos, "invalid record opcode 0x00".into()),
                op::FOOTER => {
                    if rlen != 20 {
                        return corrupt(pos, format!("footer record of {rlen} bytes, not 20"));
                    }
                    let rest = len - end;
                    if rest < MAGIC.len() as u64 {
                        return Ok(Some(Problem::Truncated {
                            detail: format!(
                                "the file ends at byte {len}, inside the closing magic bytes"
                            ),
                        }));
                    }
                    let mut magic = [0u8; 8];
                    src.read_at(end, &mut magic)?;
                    if magic != MAGIC {
                        return corrupt(end, "the footer is not followed by the MCAP magic".into());
                    }
                    if rest > MAGIC.len() as u64 {
                        return corrupt(
                            end + 8,
                            format!("{} bytes follow the closing magic", rest - 8),
                        );
                    }
                    return Ok(None);
                }
                op::SCHEMA | op::CHANNEL if !in_summary => self.items.push(Item {
                    offset: pos,
                    body_len: rlen,
                    kind: ItemKind::Definition(opcode),
                    min_time: None,
                }),
                op::CHANNEL | op::STATISTICS if in_summary => {
                    if rlen > MAX_SMALL_RECORD {
                        return corrupt(pos, format!("summary record of {rlen} bytes"));
                    }
                    match parse_record(opcode, &src.read_vec(body, rlen)?) {
                        Ok(Record::Channel(c)) => {
                            self.summary.topics.insert(c.id, c.topic);
                        }
                        Ok(Record::Statistics(s)) => self.summary.stats = Some(s),
                        Ok(_) => {}
                        Err(e) => return corrupt(pos, format!("unreadable summary record: {e}")),
                    }
                }
                op::MESSAGE if !in_summary => {
                    // channel_id u16, sequence u32, log_time u64, publish_time u64
                    if rlen < 22 {
                        return corrupt(pos, format!("message record of {rlen} bytes"));
                    }
                    let mut h = [0u8; 14];
                    src.read_at(body, &mut h)?;
                    self.items.push(Item {
                        offset: pos,
                        body_len: rlen,
                        kind: ItemKind::Message,
                        min_time: Some(le_u64(&h, 6)),
                    });
                }
                op::CHUNK if !in_summary => {
                    // start u64, end u64, uncompressed size u64, crc u32, compression string,
                    // compressed size u64
                    if rlen < 40 {
                        return corrupt(pos, format!("chunk record of {rlen} bytes"));
                    }
                    let mut h = [0u8; 24];
                    src.read_at(body, &mut h)?;
                    self.items.push(Item {
                        offset: pos,
                        body_len: rlen,
                        kind: ItemKind::Chunk {
                            uncompressed_size: le_u64(&h, 16),
                        },
                        min_time: Some(le_u64(&h, 0)),
                    });
                    self.last_complete_chunk = Some(end);
                }
                op::DATA_END => in_summary = true,
                _ => {}
            }
            pos = end;
        }
    }

    /// Looks for the next intact chunk record after the damaged record at `pos`. Found: the
    /// damage is noted as an item (reported in its place when the messages are read) and the
    /// chunk's offset returned. Not found: `problem`, which ends the data.
    fn resync(
        &mut self,
        src: &mut Source<'_>,
        pos: u64,
        problem: Problem,
    ) -> Result<Result<u64, Problem>, RecordingError> {
        let Some(next) = find_chunk(src, pos + 1, self.file_len)? else {
            return Ok(Err(problem));
        };
        let reason = match problem {
            Problem::Corrupt { reason, .. } => reason,
            Problem::Truncated { detail } => detail,
        };
        self.items.push(Item {
            offset: pos,
            body_len: 0,
            kind: ItemKind::Damage {
                reason: format!(
                    "{reason}; bytes {pos}..{next} skipped, reading resumed at the chunk at byte {next}"
                ),
            },
            min_time: None,
        });
        Ok(Ok(next))
    }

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
        Messages {
            raw: RawMessages::new(self),
            lookahead: None,
            out: VecDeque::new(),
        }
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

/// A message taken out of the file, not decoded.
struct RawMessage {
    time: u64,
    seq: u64,
    channel: Arc<Channel<'static>>,
    data: Vec<u8>,
    /// An image message already decoded straight out of the decompressed chunk (its pixels
    /// copied once; `data` is then empty).
    image: Option<cdr::ImageMsg>,
}

impl RawMessage {
    /// Memory held by the message's payload.
    fn bytes(&self) -> usize {
        self.data.len() + self.image.as_ref().map_or(0, |i| i.data.len())
    }
}

impl PartialEq for RawMessage {
    fn eq(&self, other: &Self) -> bool {
        (self.time, self.seq) == (other.time, other.seq)
    }
}
impl Eq for RawMessage {}
impl PartialOrd for RawMessage {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for RawMessage {
    fn cmp(&self, other: &Self) -> Ordering {
        (self.time, self.seq).cmp(&(other.time, other.seq))
    }
}

/// Undecoded messages in log-time order, ending with the file's problem if it has one.
/// A message collected from a chunk: log time, channel, bytes, and the image when it is one.
type Collected = (u64, Arc<Channel<'static>>, Vec<u8>, Option<cdr::ImageMsg>);

struct RawMessages<'r> {
    reader: &'r RecordingReader,
    file: Option<File>,
    next_item: usize,
    channels: ChannelAccumulator<'static>,
    heap: BinaryHeap<Reverse<RawMessage>>,
    /// Bytes held by the messages in `heap`.
    heap_bytes: usize,
    /// Messages taken out of the file so far.
    taken: u64,
    /// The same, per channel id.
    taken_per_channel: HashMap<u16, u64>,
    /// No more items are read (all done, or an error is pending).
    stopped: bool,
    terminal: Option<RecordingError>,
    done: bool,
}

impl<'r> RawMessages<'r> {
    fn new(reader: &'r RecordingReader) -> Self {
        RawMessages {
            reader,
            file: None,
            next_item: 0,
            channels: ChannelAccumulator::default(),
            heap: BinaryHeap::new(),
            heap_bytes: 0,
            taken: 0,
            taken_per_channel: HashMap::new(),
            stopped: false,
            terminal: None,
            done: false,
        }
    }

    fn corrupt(&self, offset: u64, reason: String) -> RecordingError {
        RecordingError::Corrupt {
            path: self.reader.path.clone(),
            offset,
            messages: self.taken,
            reason,
        }
    }

    /// Reads one item, pushing its messages. A chunk's messages are pushed only when the
    /// whole chunk decoded.
    fn process(&mut self, index: usize) -> Result<(), RecordingError> {
        let path = self.reader.path.as_path();
        let item = self.reader.items[index].clone();
        if self.file.is_none() {
            self.file =
                Some(File::open(path).map_err(|e| RecordingError::io(path, "open the file", e))?);
        }
        let Some(file) = self.file.take() else {
            return Ok(());
        };
        let mut src = Source { file, path };
        let result = match item.kind {
            ItemKind::Damage { reason } => Err(self.corrupt(item.offset, reason)),
            ItemKind::Chunk { uncompressed_size } => {
                self.read_chunk(&mut src, &item, uncompressed_size)
            }
            ItemKind::Message | ItemKind::Definition(_) => {
                let opcode = match item.kind {
                    ItemKind::Definition(opcode) => opcode,
                    _ => op::MESSAGE,
                };
                src.read_vec(item.offset + 9, item.body_len)
                    .and_then(|body| {
                        let mut out = Vec::new();
                        self.handle_record(opcode, &body, item.offset, &mut out)
                            .map(|()| out)
                    })
                    .map(|out| self.push(out))
            }
        };
        self.file = Some(src.file);
        result
    }

    fn push(&mut self, messages: Vec<Collected>) {
        for (time, channel, data, image) in messages {
            let seq = self.taken;
            self.taken += 1;
            *self.taken_per_channel.entry(channel.id).or_insert(0) += 1;
            let m = RawMessage {
                time,
                seq,
                channel,
                data,
                image,
            };
            self.heap_bytes += m.bytes();
            self.heap.push(Reverse(m));
        }
    }

    /// For a complete file, the messages its statistics count that were not read.
    fn missing(&self) -> Option<RecordingError> {
        let stats = self.reader.summary.stats.as_ref()?;
        if self.taken >= stats.message_count {
            return None;
        }
        let mut detail = Vec::new();
        for (id, &n) in &stats.channel_message_counts {
            let got = self.taken_per_channel.get(id).copied().unwrap_or(0);
            if got < n {
                let topic = self
                    .reader
                    .summary
                    .topics
                    .get(id)
                    .cloned()
                    .unwrap_or_else(|| format!("channel {id}"));
                detail.push(format!("{} of {n} on {topic}", n - got));
            }
        }
        Some(RecordingError::Missing {
            path: self.reader.path.clone(),
            expected: stats.message_count,
            found: self.taken,
            detail: if detail.is_empty() {
                "missing on no single channel".to_owned()
            } else {
                format!("missing: {}", detail.join(", "))
            },
        })
    }

    /// Links a schema or channel, or collects a message.
    fn handle_record(
        &mut self,
        opcode: u8,
        body: &[u8],
        offset: u64,
        out: &mut Vec<Collected>,
    ) -> Result<(), RecordingError> {
        if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
            return Ok(());
        }
        let record = parse_record(opcode, body)
            .map_err(|e| self.corrupt(offset, format!("unreadable record: {e}")))?;
        match record {
            Record::Schema { header, data } => self
                .channels
                .add_schema_from_slice(header, &data)
                .map_err(|e| self.corrupt(offset, format!("bad schema record: {e}"))),
            Record::Channel(c) => self
                .channels
                .add_channel(c)
                .map_err(|e| self.corrupt(offset, format!("bad channel record: {e}"))),
            Record::Message { header, data } => {
                let channel = self.channels.get(header.channel_id).ok_or_else(|| {
                    self.corrupt(
                        offset,
                        format!(
                            "a message refers to channel {} before it is defined",
                            header.channel_id
                        ),
                    )
                })?;
                // Images are decoded here, while their bytes still sit in the decompressed chunk:
                // the pixels are copied once, straight into the image. Anything that does not
                // decode is kept whole and reported when it is read.
                let image = (channel.topic == IMAGE_TOPIC && channel.message_encoding == "cdr")
                    .then(|| cdr::decode_image(&data).ok())
                    .flatten();
                let data = if image.is_some() {
                    Vec::new()
                } else {
                    data.into_owned()
                };
                out.push((header.log_time, channel, data, image));
                Ok(())
            }
            _ => Ok(()),
        }
    }

    fn read_chunk(
        &mut self,
        src: &mut Source<'_>,
        item: &Item,
        uncompressed_size: u64,
    ) -> Result<(), RecordingError> {
        let limit =
            usize::try_from(uncompressed_size.clamp(64, MAX_CHUNK_RECORD)).unwrap_or(usize::MAX);
        let mut lr = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_validate_chunk_crcs(true)
                .with_record_length_limit(limit),
        );
        let mut remaining = item.body_len + 9;
        let mut pos = item.offset;
        let mut out = Vec::new();
        src.file
            .seek(SeekFrom::Start(pos))
            .map_err(|e| RecordingError::io(src.path, format!("seek to byte {pos}"), e))?;
        while let Some(event) = lr.next_event() {
            match event {
                Err(e) => return Err(self.corrupt(item.offset, format!("bad chunk: {e}"))),
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = remaining.min(need as u64) as usize;
                    let buf = lr.insert(n);
                    src.file.read_exact(buf).map_err(|e| {
                        RecordingError::io(src.path, format!("read {n} bytes at byte {pos}"), e)
                    })?;
                    lr.notify_read(n);
                    remaining -= n as u64;
                    pos += n as u64;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    self.handle_record(opcode, data, item.offset, &mut out)?;
                }
            }
        }
        self.push(out);
        Ok(())
    }
}

impl Iterator for RawMessages<'_> {
    type Item = Result<RawMessage, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.done {
                return None;
            }
            if let Some(Reverse(top)) = self.heap.peek() {
                let bound = self.reader.suffix_min[self.next_item];
                // A chunk still to come may start earlier, but the window is bounded: past it
                // the messages go out in the order they were read (an index claiming an early
                // start cannot make the reader hold the whole recording).
                let full = self.heap_bytes > self.reader.reorder_bytes
                    || self.heap.len() > MAX_REORDER_MESSAGES;
                if self.stopped || full || bound.is_none_or(|b| top.time <= b) {
                    return self.heap.pop().map(|Reverse(m)| {
                        self.heap_bytes -= m.bytes();
                        Ok(m)
                    });
                }
            }
            if self.stopped {
                self.done = true;
                return self.terminal.take().map(Err);
            }
            if self.next_item == self.reader.items.len() {
                self.stopped = true;
                self.terminal = match &self.reader.problem {
                    Some(p) => Some(self.reader.problem_error(p, self.taken)),
                    None => self.missing(),
                };
                continue;
            }
            match self.process(self.next_item) {
                Ok(()) => self.next_item += 1,
                // A damaged chunk or record costs only itself: reading goes on at the next.
                Err(e @ RecordingError::Corrupt { .. }) => {
                    self.next_item += 1;
                    return Some(Err(e));
                }
                Err(e) => {
                    self.stopped = true;
                    self.terminal = Some(e);
                }
            }
        }
    }
}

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

impl Messages<'_> {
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
                _ => self.time(m).map(|time| RecordedMessage::Other {
                    topic: m.channel.topic.clone(),
                    time,
                }),
            };
            self.out.push_back(item);
        }
    }

    fn check_json(&self, m: &RawMessage) -> Result<(), RecordingError> {
        if m.channel.message_encoding != "json" {
            return Err(self.message_error(
                m,
                format!(
                    "message encoding {:?} is not supported (expected \"json\")",
                    m.channel.message_encoding
                ),
            ));
        }
        Ok(())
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
        self.check_json(m)?;
        serde_json::from_slice(&m.data)
            .map_err(|e| self.message_error(m, format!("metadata is not valid: {e}")))
    }

    fn decode_heading(&self, m: &RawMessage) -> Result<RecordedMessage, RecordingError> {
        self.check_json(m)?;
        let value = serde_json::from_slice(&m.data)
            .map_err(|e| self.message_error(m, format!("heading is not valid JSON: {e}")))?;
        Ok(RecordedMessage::Heading {
            time: self.time(m)?,
            value,
        })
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

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};

    use crate::pixel::{PixelFormat, RawImage};
    use chrono::{DateTime, TimeZone, Utc};
    use mcap::records::MessageHeader;

    use crate::formats::recording::cdr::{self, Header, ImageMsg, ImuMsg, Time};
    use crate::formats::recording::writer::IMAGE_SCHEMA;
    use crate::formats::recording::{
        attitude_to_quaternion, FrameMeta, RecordedMessage, Recording, RecordingError,
        RecordingOptions, RecordingWriter, HEADING_TOPIC, IMAGE_TOPIC, IMU_TOPIC, METADATA_TOPIC,
    };

    /// Deterministic pseudo-random values.
    struct Lcg(u64);

    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            self.0 >> 33
        }
    }

    fn t0() -> DateTime<Utc> {
        Utc.with_ymd_and_hms(2025, 6, 21, 12, 0, 0).unwrap()
    }

    fn at_ms(ms: i64) -> DateTime<Utc> {
        t0() + chrono::Duration::milliseconds(ms) + chrono::Duration::nanoseconds(ms * 7 + 3)
    }

    fn image(format: PixelFormat, seed: u64) -> (RawImage, Vec<u16>) {
        let mut rng = Lcg(seed);
        let max = u64::from(format.max_value());
        let values: Vec<u16> = (0..64 * 48)
            .map(|_| (rng.next() % (max + 1)) as u16)
            .collect();
        (RawImage::from_u16(64, 48, format, &values).unwrap(), values)
    }

    fn meta(n: u64) -> FrameMeta {
        FrameMeta {
            exposure_us: Some(100.0 + n as f64 * 0.5),
            gain_db: if n.is_multiple_of(2) { None } else { Some(1.5) },
            device_timestamp_ns: Some(1_000_000 * n),
            camera_serial: Some("223400123".into()),
            frame_id: Some(n),
            reverse_x: !n.is_multiple_of(2),
            reverse_y: false,
            sensor_width: Some(2448),
            sensor_height: Some(2048),
            offset_x: Some(200),
            offset_y: Some(0),
            device_temperature_c: if n.is_multiple_of(3) {
                None
            } else {
                Some(38.5 + n as f64 * 0.1)
            },
        }
    }

    fn collect(path: &Path) -> (Vec<RecordedMessage>, Vec<RecordingError>) {
        let reader = Recording::open(path).unwrap();
        let mut ok = Vec::new();
        let mut errors = Vec::new();
        for m in reader.messages() {
            match m {
                Ok(m) => ok.push(m),
                Err(e) => errors.push(e),
            }
        }
        (ok, errors)
    }

    const FORMATS: [PixelFormat; 5] = [
        PixelFormat::Mono8,
        PixelFormat::Mono12p,
        PixelFormat::Mono16,
        PixelFormat::Mono12,
        PixelFormat::Mono12Packed,
    ];

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("round.mcap");
        let mut w = RecordingWriter::create(&path).unwrap();
        let mut images = Vec::new();
        let imu = [
            (350.25, 3.5, -2.25),
            (0.0, -10.0, 45.0),
            (123.456, 60.0, -170.0),
        ];
        for (i, format) in FORMATS.into_iter().enumerate() {
            let (img, values) = image(format, i as u64 + 1);
            w.write_frame(at_ms(100 * i as i64), &img, &meta(i as u64))
                .unwrap();
            if i < 3 {
                // Written after the frame, but 30 ms earlier.
                let (h, p, r) = imu[i];
                w.write_imu(at_ms(100 * i as i64 - 30), h, p, r).unwrap();
            }
            if i == 1 || i == 3 {
                w.write_heading(
                    at_ms(100 * i as i64),
                    &serde_json::json!({"frame": i, "heading_deg": 12.5, "ok": true}),
                )
                .unwrap();
            }
            images.push((img, values));
        }
        let stats = w.finish().unwrap();
        assert_eq!(stats.count(IMAGE_TOPIC), 5);
        assert_eq!(stats.count(METADATA_TOPIC), 5);
        assert_eq!(stats.count(IMU_TOPIC), 3);
        assert_eq!(stats.count(HEADING_TOPIC), 2);
        assert_eq!(stats.start, Some(at_ms(-30)));
        assert_eq!(stats.end, Some(at_ms(400)));
        assert!(stats.chunks >= 1);
        assert_eq!(stats.bytes, std::fs::metadata(&path).unwrap().len());

        let reader = Recording::open(&path).unwrap();
        assert!(reader.is_complete());
        assert_eq!(reader.profile(), "ros2");
        let summary = reader.summary().unwrap();
        assert!(summary.complete && summary.has_attitude());
        assert_eq!(summary.frames(), 5);
        assert_eq!(summary.messages, 15);
        assert_eq!(summary.start, Some(at_ms(-30)));
        assert_eq!(summary.end, Some(at_ms(400)));

        let (msgs, errors) = collect(&path);
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!(msgs.len(), 10);
        let times: Vec<_> = msgs.iter().map(|m| m.time()).collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
        let mut frames = 0;
        let mut imus = 0;
        let mut headings = 0;
        for m in &msgs {
            match m {
                RecordedMessage::Frame(f) => {
                    let (orig, values) = &images[frames];
                    assert_eq!(f.time, at_ms(100 * frames as i64));
                    assert_eq!(f.meta.as_ref(), Some(&meta(frames as u64)));
                    assert_eq!(f.camera_format, Some(orig.format));
                    let expect_format = match orig.format {
                        PixelFormat::Mono12p | PixelFormat::Mono12Packed => PixelFormat::Mono12,
                        other => other,
                    };
                    assert_eq!(f.image.format, expect_format);
                    assert_eq!((f.image.width, f.image.height), (64, 48));
                    if orig.format.is_packed() {
                        assert_eq!(&f.image.as_frame().unwrap().to_u16(), values);
                    } else {
                        assert_eq!(f.image, *orig);
                    }
                    frames += 1;
                }
                RecordedMessage::Imu(s) => {
                    let (h, p, r) = imu[imus];
                    assert_eq!(s.time, at_ms(100 * imus as i64 - 30));
                    assert!((s.heading_deg - h).abs() < 1e-9, "{s:?}");
                    assert!((s.pitch_deg - p).abs() < 1e-9, "{s:?}");
                    assert!((s.roll_deg - r).abs() < 1e-9, "{s:?}");
                    assert_eq!(s.orientation, attitude_to_quaternion(h, p, r));
                    imus += 1;
                }
                RecordedMessage::Heading { time, value } => {
                    let i = [1, 3][headings];
                    assert_eq!(*time, at_ms(100 * i));
                    assert_eq!(value["frame"], i);
                    headings += 1;
                }
                RecordedMessage::Other { topic, .. } => panic!("unexpected topic {topic}"),
                RecordedMessage::ImuWithoutOrientation { .. } => panic!("{m:?}"),
            }
        }
        assert_eq!((frames, imus, headings), (5, 3, 2));
    }

    #[test]
    fn channels_follow_the_format() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("channels.mcap");
        let mut w = RecordingWriter::create(&path).unwrap();
        let (img, _) = image(PixelFormat::Mono12p, 9);
        let time = at_ms(5);
        w.write_frame(time, &img, &FrameMeta::default()).unwrap();
        w.write_imu(time, 90.0, 0.0, 0.0).unwrap();
        w.write_heading(time, &serde_json::json!(1.5)).unwrap();
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let mut seen = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().unwrap();
            seen.insert(
                m.channel.topic.clone(),
                (
                    schema.name.clone(),
                    schema.encoding.clone(),
                    m.channel.message_encoding.clone(),
                ),
            );
            assert_eq!(m.log_time, m.publish_time);
            assert_eq!(m.log_time, 1_750_507_200_005_000_038);
            match m.channel.topic.as_str() {
                IMAGE_TOPIC => {
                    assert_eq!(&schema.data[..], IMAGE_SCHEMA.as_bytes());
                    assert!(m.channel.metadata.contains_key("offered_qos_profiles"));
                    let im = cdr::decode_image(&m.data).unwrap();
                    assert_eq!(im.encoding, "mono16");
                    assert_eq!((im.width, im.height, im.step), (64, 48, 128));
                    assert_eq!(im.is_bigendian, 0);
                    assert_eq!(im.header.frame_id, "camera");
                    assert_eq!(im.header.stamp.sec, 1_750_507_200);
                    assert_eq!(im.header.stamp.nanosec, 5_000_038);
                    let values: Vec<u16> = im
                        .data
                        .chunks_exact(2)
                        .map(|c| u16::from_le_bytes([c[0], c[1]]))
                        .collect();
                    assert_eq!(values, img.as_frame().unwrap().to_u16());
                }
                METADATA_TOPIC => {
                    let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                    assert_eq!(v["pixel_format"], "Mono12p");
                    assert_eq!(v["bits"], 12);
                    assert!(v["exposure_us"].is_null());
                    assert_eq!(v["reverse_x"], false);
                }
                IMU_TOPIC => {
                    let imu = cdr::decode_imu(&m.data).unwrap();
                    assert_eq!(imu.orientation, [0.0, 0.0, 0.0, 1.0]);
                    assert_eq!(imu.orientation_covariance, [0.0; 9]);
                    assert_eq!(imu.angular_velocity_covariance[0], -1.0);
                    assert_eq!(imu.linear_acceleration_covariance[0], -1.0);
                    assert_eq!(imu.header.frame_id, "base_link");
                }
                _ => {}
            }
        }
        let expect = |a: &str, b: &str, c: &str| (a.to_owned(), b.to_owned(), c.to_owned());
        assert_eq!(
            seen,
            BTreeMap::from([
                (
                    IMAGE_TOPIC.to_owned(),
                    expect("sensor_msgs/msg/Image", "ros2msg", "cdr")
                ),
                (
                    METADATA_TOPIC.to_owned(),
                    expect("skycompass/CameraMetadata", "jsonschema", "json")
                ),
                (
                    IMU_TOPIC.to_owned(),
                    expect("sensor_msgs/msg/Imu", "ros2msg", "cdr")
                ),
                (
                    HEADING_TOPIC.to_owned(),
                    expect("skycompass/Heading", "jsonschema", "json")
                ),
            ])
        );
        // The summary the MCAP library reads agrees.
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 4);
    }

    /// Writes `frames` noisy frames (and an IMU sample each) in small chunks.
    fn write_many(path: &Path, frames: usize) {
        let options = RecordingOptions {
            chunk_size: 8 * 1024,
            ..RecordingOptions::default()
        };
        let mut w = RecordingWriter::create_with_options(path, options).unwrap();
        for i in 0..frames {
            let format = FORMATS[i % FORMATS.len()];
            let (img, _) = image(format, 100 + i as u64);
            w.write_frame(at_ms(50 * i as i64), &img, &meta(i as u64))
                .unwrap();
            w.write_imu(at_ms(50 * i as i64 + 10), i as f64, 1.0, -1.0)
                .unwrap();
        }
        w.finish().unwrap();
    }

    #[test]
    fn truncated_at_any_offset() {
        let dir = tempfile::tempdir().unwrap();
        let full = dir.path().join("full.mcap");
        write_many(&full, 20);
        let bytes = std::fs::read(&full).unwrap();
        let len = bytes.len();
        let mut offsets: Vec<usize> = (0..=64).collect();
        offsets.extend((1..100).map(|p| len * p / 100));
        offsets.extend([len - 30, len - 9, len - 8, len - 1, len]);
        offsets.sort_unstable();
        offsets.dedup();
        let mut previous = 0;
        let mut chunk_errors = 0;
        for &cut in &offsets {
            let path = dir.path().join(format!("cut-{cut}.mcap"));
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let shown = path.display().to_string();
            let reader = match Recording::open(&path) {
                Ok(r) => r,
                Err(e) => {
                    assert!(cut < 8, "open failed at {cut}: {e}");
                    let text = e.to_string();
                    assert!(text.starts_with(&shown), "{text}");
                    assert!(
                        matches!(
                            e,
                            RecordingError::Empty { .. } | RecordingError::Truncated { .. }
                        ),
                        "{text}"
                    );
                    assert_eq!(previous, 0);
                    continue;
                }
            };
            let mut frames = 0;
            let mut errors = Vec::new();
            let mut after_error = 0;
            for m in reader.messages() {
                match m {
                    Ok(RecordedMessage::Frame(f)) => {
                        assert!(errors.is_empty());
                        assert!(f.meta.is_some(), "cut {cut}: frame without metadata");
                        frames += 1;
                    }
                    Ok(_) => {}
                    Err(e) => errors.push(e),
                }
                if !errors.is_empty() {
                    after_error += 1;
                }
            }
            assert!(
                frames >= previous,
                "cut {cut}: {frames} frames < {previous}"
            );
            previous = frames;
            if cut == len {
                assert!(errors.is_empty(), "{errors:?}");
                assert_eq!(frames, 20);
                assert!(reader.is_complete());
            } else {
                assert_eq!(errors.len(), 1, "cut {cut}: {errors:?}");
                assert_eq!(after_error, 1, "cut {cut}: items after the error");
                let text = errors[0].to_string();
                assert!(text.starts_with(&shown), "{text}");
                assert!(text.contains("recording is truncated after"), "{text}");
                match errors[0] {
                    RecordingError::Truncated {
                        last_complete_chunk: Some(b),
                        ..
                    } => {
                        assert!(b <= cut as u64);
                        assert!(text.contains(&format!("(last complete chunk at byte {b})")));
                        chunk_errors += 1;
                    }
                    _ => assert!(text.contains("(no complete chunk)"), "{text}"),
                }
                // The summary of a truncated file reads what is there.
                let s = reader.summary().unwrap();
                assert!(!s.complete);
                assert_eq!(s.frames(), frames as u64, "cut {cut}");
                assert!(s.problem.is_some());
            }
        }
        assert_eq!(previous, 20);
        assert!(chunk_errors > 50);
    }

    #[test]
    fn killed_writer_leaves_a_readable_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("killed.mcap");
        let mut w = RecordingWriter::create(&path).unwrap();
        for i in 0..3 {
            let (img, _) = image(PixelFormat::Mono16, i);
            w.write_frame(at_ms(i as i64), &img, &meta(i)).unwrap();
        }
        w.flush().unwrap();
        for i in 3..6 {
            let (img, _) = image(PixelFormat::Mono16, i);
            w.write_frame(at_ms(i as i64), &img, &meta(i)).unwrap();
        }
        // Like a killed process: nothing more reaches the file, no summary is written. The
        // file ends with the provisional footer after its last whole chunk.
        std::mem::forget(w);
        let (msgs, errors) = collect(&path);
        let frames = msgs
            .iter()
            .filter(|m| matches!(m, RecordedMessage::Frame(_)))
            .count();
        assert!((3..6).contains(&frames), "{frames}");
        assert!(errors.is_empty(), "{errors:?}");
        // Cut anywhere after the footer was overwritten, it still reads its whole chunks.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 20]).unwrap();
        let (msgs, errors) = collect(&cut);
        assert_eq!(
            msgs.iter()
                .filter(|m| matches!(m, RecordedMessage::Frame(_)))
                .count(),
            frames
        );
        assert!(
            matches!(errors[..], [RecordingError::Truncated { .. }]),
            "{errors:?}"
        );

        // A writer dropped without finish completes the file.
        let path = dir.path().join("dropped.mcap");
        let mut w = RecordingWriter::create(&path).unwrap();
        let (img, _) = image(PixelFormat::Mono8, 1);
        w.write_frame(at_ms(0), &img, &meta(0)).unwrap();
        drop(w);
        let (msgs, errors) = collect(&path);
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!(msgs.len(), 1);
    }

    #[test]
    fn flush_every_messages_closes_chunks() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flush.mcap");
        let options = RecordingOptions {
            flush_every_messages: Some(4),
            ..RecordingOptions::default()
        };
        let mut w = RecordingWriter::create_with_options(&path, options).unwrap();
        for i in 0..12 {
            w.write_imu(at_ms(i), 1.0, 2.0, 3.0).unwrap();
        }
        assert_eq!(w.finish().unwrap().chunks, 3);
    }

    #[test]
    fn garbage_and_empty_files() {
        let dir = tempfile::tempdir().unwrap();
        let empty = dir.path().join("empty.mcap");
        std::fs::write(&empty, b"").unwrap();
        let e = Recording::open(&empty).unwrap_err();
        assert!(matches!(e, RecordingError::Empty { .. }));
        assert!(
            e.to_string().starts_with(&empty.display().to_string()),
            "{e}"
        );

        let mut rng = Lcg(7);
        let noise: Vec<u8> = (0..10_000).map(|_| rng.next() as u8).collect();
        let garbage = dir.path().join("garbage.mcap");
        std::fs::write(&garbage, &noise).unwrap();
        let e = Recording::open(&garbage).unwrap_err();
        assert!(matches!(e, RecordingError::NotMcap { .. }), "{e}");
        assert!(e.to_string().contains("garbage.mcap"), "{e}");
        assert!(e.to_string().contains("not an MCAP recording"), "{e}");

        let missing = dir.path().join("missing.mcap");
        let e = Recording::open(&missing).unwrap_err();
        assert!(matches!(e, RecordingError::Io { .. }), "{e}");
        assert!(e.to_string().contains("missing.mcap"), "{e}");

        // The magic, then noise: one error, no panic.
        for seed in 0..50 {
            let mut rng = Lcg(seed);
            let mut bytes = mcap::MAGIC.to_vec();
            if seed.is_multiple_of(2) {
                // A valid header record first.
                bytes.extend_from_slice(&[0x01, 8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
            }
            bytes.extend((0..2000).map(|_| rng.next() as u8));
            let path = dir.path().join(format!("noise-{seed}.mcap"));
            std::fs::write(&path, &bytes).unwrap();
            let (msgs, errors) = collect(&path);
            assert!(msgs.is_empty());
            assert_eq!(errors.len(), 1, "{errors:?}");
        }
    }

    /// The offsets of the top-level chunk records of a file.
    fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
        let mut out = Vec::new();
        let mut pos = 8;
        while pos + 9 <= bytes.len() {
            let len = super::le_u64(bytes, pos + 1) as usize;
            if bytes[pos] == 0x06 {
                out.push(pos);
            }
            if bytes[pos] == 0x02 {
                break;
            }
            pos += 9 + len;
        }
        out
    }

    fn frame_times(msgs: &[RecordedMessage]) -> Vec<DateTime<Utc>> {
        msgs.iter()
            .filter_map(|m| match m {
                RecordedMessage::Frame(f) => Some(f.time),
                _ => None,
            })
            .collect()
    }

    /// Frames (by time) of the chunk at `offset` in `bytes`.
    fn frames_in_chunk(path: &Path, offset: usize) -> usize {
        let reader = Recording::open(path).unwrap();
        let mut raw = super::RawMessages::new(&reader);
        let i = reader
            .items
            .iter()
            .position(|it| it.offset == offset as u64)
            .unwrap();
        for j in 0..i {
            raw.process(j).unwrap();
        }
        raw.heap.clear();
        raw.process(i).unwrap();
        raw.heap
            .iter()
            .filter(|m| m.0.channel.topic == IMAGE_TOPIC)
            .count()
    }

    #[test]
    fn a_damaged_chunk_costs_only_itself() {
        let dir = tempfile::tempdir().unwrap();
        let full = dir.path().join("full.mcap");
        write_many(&full, 20);
        let bytes = std::fs::read(&full).unwrap();
        let chunks = chunk_offsets(&bytes);
        assert!(chunks.len() >= 5, "{}", chunks.len());
        let victim = chunks[1];
        let lost = frames_in_chunk(&full, victim);
        assert!(lost > 0);

        // One flipped bit in the compressed data of chunk 2: its CRC fails, the rest reads.
        let mut damaged = bytes.clone();
        let next = chunks[2];
        damaged[(victim + next) / 2] ^= 0x10;
        let path = dir.path().join("bitflip.mcap");
        std::fs::write(&path, &damaged).unwrap();
        let (msgs, errors) = collect(&path);
        assert_eq!(frame_times(&msgs).len(), 20 - lost);
        assert!(
            matches!(errors[0], RecordingError::Corrupt { offset, .. } if offset == victim as u64),
            "{errors:?}"
        );
        // The summary's statistics tell how much is missing.
        match &errors[1] {
            RecordingError::Missing { detail, .. } => {
                assert!(
                    detail.contains(&format!("{lost} of 20 on {IMAGE_TOPIC}")),
                    "{detail}"
                )
            }
            e => panic!("{e}"),
        }
        assert_eq!(errors.len(), 2);

        // A flipped bit in the chunk's length: reading resumes at the next chunk.
        let mut damaged = bytes.clone();
        damaged[victim + 8] ^= 0x40;
        let path = dir.path().join("length.mcap");
        std::fs::write(&path, &damaged).unwrap();
        let (msgs, errors) = collect(&path);
        assert_eq!(frame_times(&msgs).len(), 20 - lost, "{errors:?}");
        let text = errors[0].to_string();
        assert!(
            text.contains(&format!("reading resumed at the chunk at byte {next}")),
            "{text}"
        );

        // A flipped chunk opcode hides the chunk from the scan: the loss is reported, not
        // silent.
        for flipped in [0x06 ^ 0x01, 0x06 ^ 0x02, 0x06 ^ 0x80] {
            let mut damaged = bytes.clone();
            damaged[victim] = flipped;
            let path = dir.path().join("opcode.mcap");
            std::fs::write(&path, &damaged).unwrap();
            let (msgs, errors) = collect(&path);
            assert_eq!(
                frame_times(&msgs).len(),
                20 - lost,
                "{flipped:#x}: {errors:?}"
            );
            assert!(
                errors.iter().any(|e| matches!(
                    e,
                    RecordingError::Missing { expected, found, .. } if expected > found
                )),
                "{flipped:#x}: {errors:?}"
            );
        }
    }

    #[test]
    fn a_chunk_claiming_an_early_start_cannot_hold_back_the_recording() {
        let dir = tempfile::tempdir().unwrap();
        let full = dir.path().join("full.mcap");
        write_many(&full, 40);
        let mut bytes = std::fs::read(&full).unwrap();
        let chunks = chunk_offsets(&bytes);
        // The last chunk's message_start_time (not covered by its CRC) claims time 0.
        let last = *chunks.last().unwrap();
        bytes[last + 9..last + 17].fill(0);
        let path = dir.path().join("early.mcap");
        std::fs::write(&path, &bytes).unwrap();
        let mut reader = Recording::open(&path).unwrap();
        let window = 64 << 10;
        reader.reorder_bytes = window;
        let mut raw = super::RawMessages::new(&reader);
        let (mut peak, mut n, mut first_at) = (0usize, 0usize, None);
        while let Some(m) = raw.next() {
            m.unwrap();
            n += 1;
            peak = peak.max(raw.heap_bytes);
            first_at.get_or_insert(raw.next_item);
        }
        // Without the window every message waits for the last chunk (`first_at` would be
        // the item count); with it, memory stays near the window.
        assert!(first_at.unwrap() < reader.items.len() / 2, "{first_at:?}");
        // One decompressed chunk (8 KiB, or one image message) beyond the window.
        assert!(peak <= window + (32 << 10), "{peak}");
        let (msgs, errors) = collect(&path);
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!(frame_times(&msgs).len(), 40);
        assert_eq!(n, msgs.len() + 40, "metadata pairs with its image");
    }

    #[test]
    fn random_damage_never_panics() {
        let dir = tempfile::tempdir().unwrap();
        let full = dir.path().join("full.mcap");
        write_many(&full, 6);
        let bytes = std::fs::read(&full).unwrap();
        let mut rng = Lcg(99);
        for round in 0..300 {
            let mut damaged = bytes.clone();
            for _ in 0..1 + rng.next() % 8 {
                // Mostly the structure near the start and the summary at the end, else anywhere.
                let at = match rng.next() % 3 {
                    0 => rng.next() as usize % 200,
                    1 => damaged.len() - 1 - rng.next() as usize % 400,
                    _ => rng.next() as usize % damaged.len(),
                };
                damaged[at] ^= 1 << (rng.next() % 8);
            }
            let path = dir.path().join(format!("damaged-{round}.mcap"));
            std::fs::write(&path, &damaged).unwrap();
            let shown = path.display().to_string();
            match Recording::open(&path) {
                Err(e) => assert!(e.to_string().starts_with(&shown), "{e}"),
                Ok(reader) => {
                    for m in reader.messages() {
                        if let Err(e) = m {
                            assert!(e.to_string().starts_with(&shown), "{e}");
                        }
                    }
                    let _ = reader.summary();
                }
            }
        }
    }

    /// A `sensor_msgs/msg/Image` as another tool might write it.
    fn foreign_image(
        encoding: &str,
        big_endian: bool,
        width: u32,
        height: u32,
        pad: u32,
        values: &[u16],
    ) -> Vec<u8> {
        let bpp = if encoding.contains("16") { 2 } else { 1 };
        let step = width * bpp + pad;
        let mut data = Vec::new();
        for row in values.chunks(width as usize) {
            for &v in row {
                match (bpp, big_endian) {
                    (1, _) => data.push(v as u8),
                    (_, true) => data.extend_from_slice(&v.to_be_bytes()),
                    (_, false) => data.extend_from_slice(&v.to_le_bytes()),
                }
            }
            data.extend((0..pad).map(|i| 0xE0 + i as u8));
        }
        cdr::encode_image(&ImageMsg {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "cam_optical".into(),
            },
            height,
            width,
            encoding: encoding.into(),
            is_bigendian: u8::from(big_endian),
            step,
            data,
        })
    }

    fn write_foreign(path: &PathBuf, chunked: bool, messages: &[(&str, u64, Vec<u8>)]) {
        let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .use_chunks(chunked)
            .create(file)
            .unwrap();
        let image_schema = w
            .add_schema(
                "sensor_msgs/msg/Image",
                "ros2msg",
                b"std_msgs/Header header\nuint32 height\n",
            )
            .unwrap();
        let mut channels = BTreeMap::new();
        for (seq, (topic, time, data)) in messages.iter().enumerate() {
            let id = *channels.entry(topic.to_string()).or_insert_with(|| {
                let (schema, encoding) = match *topic {
                    IMAGE_TOPIC => (image_schema, "cdr"),
                    METADATA_TOPIC => (0, "json"),
                    _ => (0, "cdr"),
                };
                w.add_channel(schema, topic, encoding, &BTreeMap::new())
                    .unwrap()
            });
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: id,
                    sequence: seq as u32,
                    log_time: *time,
                    publish_time: *time,
                },
                data,
            )
            .unwrap();
        }
        w.finish().unwrap();
    }

    #[test]
    fn files_from_other_tools() {
        let dir = tempfile::tempdir().unwrap();
        let values16: Vec<u16> = (0..6 * 4).map(|i| (i * 2731 + 17) as u16).collect();
        let values8: Vec<u16> = (0..4 * 2).map(|i| i * 31).collect();
        for chunked in [true, false] {
            let path = dir.path().join(format!("foreign-{chunked}.mcap"));
            write_foreign(
                &path,
                chunked,
                &[
                    (
                        IMAGE_TOPIC,
                        1_000,
                        foreign_image("16UC1", true, 6, 4, 6, &values16),
                    ),
                    (
                        IMAGE_TOPIC,
                        2_000,
                        foreign_image("rgb8", false, 2, 2, 0, &[0; 12]),
                    ),
                    (
                        IMAGE_TOPIC,
                        3_000,
                        foreign_image("8UC1", false, 4, 2, 3, &values8),
                    ),
                    (
                        IMAGE_TOPIC,
                        4_000,
                        foreign_image("mono16", false, 6, 4, 0, &values16),
                    ),
                    ("/tf", 4_500, vec![0, 1, 0, 0]),
                ],
            );
            let reader = Recording::open(&path).unwrap();
            assert!(!reader.has_attitude().unwrap());
            let items: Vec<_> = reader.messages().collect();
            assert_eq!(items.len(), 5, "{items:?}");
            let Ok(RecordedMessage::Frame(f)) = &items[0] else {
                panic!("{:?}", items[0]);
            };
            assert_eq!(f.image.format, PixelFormat::Mono16);
            assert_eq!((f.image.width, f.image.height), (6, 4));
            assert_eq!(f.image.as_frame().unwrap().to_u16(), values16);
            assert_eq!(f.meta, None);
            // The capture time is the header stamp (1 s 2 ns), not the log time.
            assert_eq!(f.time, DateTime::from_timestamp_nanos(1_000_000_002));
            assert_eq!(f.time_source, crate::formats::recording::TimeSource::Stamp);
            assert_eq!(f.log_time, DateTime::from_timestamp_nanos(1_000));
            let Err(e) = &items[1] else {
                panic!("{:?}", items[1]);
            };
            let text = e.to_string();
            assert!(
                text.contains(IMAGE_TOPIC) && text.contains("2000") && text.contains("\"rgb8\""),
                "{text}"
            );
            let Ok(RecordedMessage::Frame(f)) = &items[2] else {
                panic!("{:?}", items[2]);
            };
            assert_eq!(f.image.format, PixelFormat::Mono8);
            assert_eq!(f.image.as_frame().unwrap().to_u16(), values8);
            let Ok(RecordedMessage::Frame(f)) = &items[3] else {
                panic!("{:?}", items[3]);
            };
            assert_eq!(f.image.format, PixelFormat::Mono16);
            assert_eq!(f.image.as_frame().unwrap().to_u16(), values16);
            assert!(
                matches!(&items[4], Ok(RecordedMessage::Other { topic, .. }) if topic == "/tf")
            );
        }
    }

    #[test]
    fn metadata_pairs_by_log_time_in_either_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pairs.mcap");
        let small: Vec<u16> = (0..4).map(|i| i * 1000).collect();
        let big: Vec<u16> = vec![1, 2, 3, 40_000];
        let meta12 = br#"{"pixel_format": "Mono12", "bits": 12, "frame_id": 7}"#.to_vec();
        write_foreign(
            &path,
            true,
            &[
                // Image before its metadata.
                (
                    IMAGE_TOPIC,
                    10,
                    foreign_image("mono16", false, 2, 2, 0, &small),
                ),
                (METADATA_TOPIC, 10, meta12.clone()),
                // Metadata before its image.
                (METADATA_TOPIC, 20, meta12.clone()),
                (
                    IMAGE_TOPIC,
                    20,
                    foreign_image("mono16", false, 2, 2, 0, &small),
                ),
                // Metadata says 12 bits but a value does not fit: Mono16.
                (METADATA_TOPIC, 30, meta12.clone()),
                (
                    IMAGE_TOPIC,
                    30,
                    foreign_image("mono16", false, 2, 2, 0, &big),
                ),
                // Metadata alone.
                (METADATA_TOPIC, 40, meta12),
                // Image alone.
                (
                    IMAGE_TOPIC,
                    50,
                    foreign_image("mono16", false, 2, 2, 0, &small),
                ),
            ],
        );
        let items: Vec<_> = Recording::open(&path)
            .unwrap()
            .messages()
            .map(Result::unwrap)
            .collect();
        assert_eq!(items.len(), 5, "{items:?}");
        let frame = |i: usize| match &items[i] {
            RecordedMessage::Frame(f) => f.clone(),
            other => panic!("{other:?}"),
        };
        for i in [0, 1] {
            let f = frame(i);
            assert_eq!(f.image.format, PixelFormat::Mono12);
            assert_eq!(f.meta.as_ref().and_then(|m| m.frame_id), Some(7));
            assert_eq!(f.camera_format, Some(PixelFormat::Mono12));
        }
        assert_eq!(frame(2).image.format, PixelFormat::Mono16);
        assert_eq!(frame(2).image.as_frame().unwrap().to_u16(), big);
        assert!(
            matches!(&items[3], RecordedMessage::Other { topic, .. } if topic == METADATA_TOPIC)
        );
        let f = frame(4);
        assert_eq!((f.image.format, f.meta), (PixelFormat::Mono16, None));
    }

    #[test]
    fn out_of_order_chunks_come_back_sorted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("order.mcap");
        let mut w = RecordingWriter::create(&path).unwrap();
        for i in (0..10).rev() {
            w.write_imu(at_ms(i * 10), i as f64, 0.0, 0.0).unwrap();
            if i % 3 == 0 {
                w.flush().unwrap();
            }
        }
        w.write_imu(at_ms(25), 25.0, 0.0, 0.0).unwrap();
        w.finish().unwrap();
        let headings: Vec<f64> = Recording::open(&path)
            .unwrap()
            .messages()
            .map(|m| match m.unwrap() {
                RecordedMessage::Imu(s) => s.heading_deg.round(),
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(
            headings,
            [0.0, 1.0, 2.0, 25.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
        );
    }

    #[test]
    fn imu_from_other_tools() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("imu.mcap");
        let mut msg = ImuMsg {
            orientation: attitude_to_quaternion(45.0, 5.0, -5.0),
            ..ImuMsg::default()
        };
        let good = cdr::encode_imu(&msg);
        msg.orientation_covariance[0] = -1.0;
        let no_orientation = cdr::encode_imu(&msg);
        write_foreign(
            &path,
            true,
            &[
                (IMU_TOPIC, 1, good),
                (IMU_TOPIC, 2, no_orientation),
                (IMU_TOPIC, 3, vec![0, 1, 0, 0, 1, 2]),
            ],
        );
        let reader = Recording::open(&path).unwrap();
        assert!(reader.has_attitude().unwrap());
        let items: Vec<_> = reader.messages().collect();
        let Ok(RecordedMessage::Imu(s)) = &items[0] else {
            panic!("{:?}", items[0]);
        };
        assert!((s.heading_deg - 45.0).abs() < 1e-9);
        assert!((s.pitch_deg - 5.0).abs() < 1e-9);
        assert!((s.roll_deg + 5.0).abs() < 1e-9);
        // A zero stamp: the log time.
        assert_eq!(
            s.time_source,
            crate::formats::recording::TimeSource::LogTime
        );
        assert_eq!(s.time, DateTime::from_timestamp_nanos(1));
        // Without orientation: passed over, not an error.
        assert_eq!(
            items[1].as_ref().unwrap(),
            &RecordedMessage::ImuWithoutOrientation {
                time: DateTime::from_timestamp_nanos(2)
            }
        );
        let e = items[2].as_ref().unwrap_err().to_string();
        assert!(e.contains(IMU_TOPIC) && e.contains("CDR field"), "{e}");
    }

    /// The header stamp is the sample's time; a NED frame is converted to ENU.
    #[test]
    fn imu_stamps_and_ned_frames() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ned.mcap");
        let enu = ImuMsg {
            header: Header {
                stamp: Time {
                    sec: 1_750_507_200,
                    nanosec: 250_000_000,
                },
                frame_id: "base_link".into(),
            },
            orientation: attitude_to_quaternion(300.0, 8.0, 3.0),
            ..ImuMsg::default()
        };
        // The same attitude as a NED quaternion of a forward-right-down body.
        let mut ned = enu.clone();
        ned.header.frame_id = "imu_link_ned".into();
        let q = enu.orientation;
        // Inverse of ned_frd_to_enu_flu: both half turns are their own inverses.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let mul = |a: [f64; 4], b: [f64; 4]| {
            let [ax, ay, az, aw] = a;
            let [bx, by, bz, bw] = b;
            [
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
                aw * bw - ax * bx - ay * by - az * bz,
            ]
        };
        ned.orientation = mul(mul([-h, -h, 0.0, 0.0], q), [-1.0, 0.0, 0.0, 0.0]);
        let log = 1_750_507_260_000_000_000; // a minute after the stamp
        write_foreign(
            &path,
            true,
            &[
                (IMU_TOPIC, log, cdr::encode_imu(&enu)),
                (IMU_TOPIC, log + 1, cdr::encode_imu(&ned)),
            ],
        );
        let items: Vec<_> = Recording::open(&path).unwrap().messages().collect();
        for item in &items {
            let Ok(RecordedMessage::Imu(s)) = item else {
                panic!("{item:?}");
            };
            assert_eq!(s.time_source, crate::formats::recording::TimeSource::Stamp);
            assert_eq!(s.time.timestamp_millis(), 1_750_507_200_250);
            assert_eq!(s.log_time.timestamp(), 1_750_507_260);
            assert!((s.heading_deg - 300.0).abs() < 1e-9, "{s:?}");
            assert!((s.pitch_deg - 8.0).abs() < 1e-9, "{s:?}");
            assert!((s.roll_deg - 3.0).abs() < 1e-9, "{s:?}");
        }
    }

    #[test]
    fn writer_refuses_bad_input_and_keeps_going() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("refuse.mcap");
        let mut w = RecordingWriter::create(&path).unwrap();
        let (mut img, _) = image(PixelFormat::Mono16, 1);
        img.data.pop();
        let e = w.write_frame(at_ms(0), &img, &FrameMeta::default());
        let e = e.unwrap_err().to_string();
        assert!(
            e.contains("refuse.mcap") && e.contains("cannot record frame"),
            "{e}"
        );
        let e = w.write_imu(at_ms(0), f64::NAN, 0.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("finite"), "{e}");
        let before_1970 = Utc.with_ymd_and_hms(1969, 12, 31, 0, 0, 0).unwrap();
        let e = w.write_imu(before_1970, 0.0, 0.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("Unix epoch"), "{e}");
        let after_2038 = Utc.with_ymd_and_hms(2038, 1, 19, 3, 14, 8).unwrap();
        let e = w.write_imu(after_2038, 0.0, 0.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("int32 seconds"), "{e}");
        // JSON headings have no ROS stamp, so 2038 is fine there.
        w.write_heading(after_2038, &serde_json::json!({})).unwrap();
        let (img, _) = image(PixelFormat::Mono16, 2);
        w.write_frame(at_ms(1), &img, &FrameMeta::default())
            .unwrap();
        let stats = w.finish().unwrap();
        assert_eq!(stats.count(IMAGE_TOPIC), 1);
        assert_eq!(stats.count(IMU_TOPIC), 0);
        let (msgs, errors) = collect(&path);
        assert!(errors.is_empty());
        assert_eq!(msgs.len(), 2);
    }
}
