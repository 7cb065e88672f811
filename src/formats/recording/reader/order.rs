//! Undecoded messages in log-time order, chunk after chunk.
//!
//! Nothing makes a writer log its messages in time order, or write its chunks in order:
//! [`RawMessages`] reads the indexed items one by one (a chunk is decompressed and
//! CRC-checked as a whole, and its messages kept only if all of it decodes) and holds messages
//! in a heap until no item still to be read can start earlier. The heap is bounded
//! ([`MAX_REORDER_BYTES`], [`MAX_REORDER_MESSAGES`]): an index that claims an early start
//! cannot make the reader hold the whole recording. Images are decoded here, while their
//! bytes still sit in the decompressed chunk, so that their pixels are copied once.

use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::sync::Arc;

use mcap::read::{parse_record, ChannelAccumulator};
use mcap::records::{op, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::Channel;

use crate::formats::recording::cdr;
use crate::formats::recording::{RecordingError, IMAGE_TOPIC};

use super::scan::Source;
use super::{Item, ItemKind, RecordingReader};

/// Messages held back to restore log-time order, at most this many bytes (a few full frames)
/// or [`MAX_REORDER_MESSAGES`] messages; beyond, they are delivered in the order read.
pub(super) const MAX_REORDER_BYTES: usize = 64 << 20;
/// See [`MAX_REORDER_BYTES`].
const MAX_REORDER_MESSAGES: usize = 100_000;
/// Cap on one record inside a chunk (bounds the decompression buffer).
const MAX_CHUNK_RECORD: u64 = 1 << 30;

/// A message taken out of the file, not decoded.
pub(super) struct RawMessage {
    pub(super) time: u64,
    seq: u64,
    pub(super) channel: Arc<Channel<'static>>,
    pub(super) data: Vec<u8>,
    /// An image message already decoded straight out of the decompressed chunk (its pixels
    /// copied once; `data` is then empty).
    pub(super) image: Option<cdr::ImageMsg>,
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

pub(super) struct RawMessages<'r> {
    pub(super) reader: &'r RecordingReader,
    file: Option<File>,
    pub(super) next_item: usize,
    channels: ChannelAccumulator<'static>,
    pub(super) heap: BinaryHeap<Reverse<RawMessage>>,
    /// Bytes held by the messages in `heap`.
    pub(super) heap_bytes: usize,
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
    pub(super) fn new(reader: &'r RecordingReader) -> Self {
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
    pub(super) fn process(&mut self, index: usize) -> Result<(), RecordingError> {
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
