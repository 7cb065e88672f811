//! The scan of a recording's top-level records, done once when it is opened.
//!
//! Only record headers are read (and the few small records: header, schemas, channels,
//! statistics), so opening a large file is quick. The result is the index a
//! [`RecordingReader`] keeps: where each chunk or loose message sits, the earliest log time it
//! can hold, and how the data ends. A file cut short or damaged in the middle still opens: the
//! scan notes the problem and resumes at the next intact-looking chunk ([`find_chunk`]), so
//! that a damaged stretch costs only itself.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use mcap::read::parse_record;
use mcap::records::{op, Record};
use mcap::MAGIC;

use crate::formats::recording::RecordingError;

use super::order::MAX_REORDER_BYTES;
use super::{Item, ItemKind, Problem, RecordingReader, SummarySection};

/// Largest header, channel, schema or statistics record the scan reads into memory.
const MAX_SMALL_RECORD: u64 = 64 << 20;

/// Positional reads with errors that name the file.
pub(super) struct Source<'p> {
    pub(super) file: File,
    pub(super) path: &'p Path,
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

    pub(super) fn read_vec(&mut self, pos: u64, len: u64) -> Result<Vec<u8>, RecordingError> {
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

pub(super) fn le_u64(b: &[u8], at: usize) -> u64 {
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
}
