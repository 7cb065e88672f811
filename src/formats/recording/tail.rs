//! The recording's file sink: whole records only, always followed by a footer.
//!
//! The MCAP writer's bytes are held until they form whole top-level records; then those
//! records are written in one positional write together with a provisional footer (no
//! summary) and the closing magic, which the next write overwrites. So the file on disk is
//! at every moment a complete MCAP file holding every finished chunk: a `record` killed with
//! SIGKILL leaves a file that stock readers — the Python `mcap` package's default
//! `make_reader(f).iter_messages()`, which needs a footer — read up to its last chunk.
//! [`TailWriter::finish`] writes the real summary and footer in place of the provisional one.

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::os::unix::fs::FileExt;

use mcap::records::op;
use mcap::MAGIC;

/// A footer record with no summary section (summary start 0, no CRC).
const PROVISIONAL_FOOTER: [u8; 29] = {
    let mut f = [0u8; 29];
    f[0] = op::FOOTER;
    f[1] = 20;
    f
};

/// See the module documentation.
#[derive(Debug)]
pub struct TailWriter {
    file: File,
    /// Bytes on disk that belong to the recording (the provisional footer follows them).
    committed: u64,
    /// Bytes written by the MCAP writer and not yet on disk.
    pending: Vec<u8>,
    /// `pending[..whole]` is a run of whole records (after the file's opening magic).
    whole: usize,
    /// The real footer and closing magic are among the whole records: no provisional one.
    closed: bool,
}

impl TailWriter {
    /// Writes into `file` from its start.
    pub fn new(file: File) -> Self {
        Self {
            file,
            committed: 0,
            pending: Vec::with_capacity(1 << 20),
            whole: 0,
            closed: false,
        }
    }

    /// Advances `whole` over the complete records in `pending`.
    fn scan(&mut self) {
        loop {
            let at = self.whole;
            // The opening magic is not a record.
            if self.committed == 0 && at == 0 {
                if self.pending.len() >= MAGIC.len() {
                    self.whole = MAGIC.len();
                    continue;
                }
                return;
            }
            let Some(head) = self.pending.get(at..at + 9) else {
                return;
            };
            let mut len = [0u8; 8];
            len.copy_from_slice(&head[1..9]);
            let end = (at as u64 + 9).saturating_add(u64::from_le_bytes(len));
            if end > self.pending.len() as u64 {
                return;
            }
            self.whole = end as usize;
            // The real footer ends the file with the closing magic.
            if head[0] == op::FOOTER && self.pending.len() >= self.whole + MAGIC.len() {
                self.whole += MAGIC.len();
                self.closed = true;
                return;
            }
        }
    }

    /// Writes the whole records held, with the provisional footer after them, in one write.
    fn commit(&mut self) -> io::Result<()> {
        self.scan();
        if self.whole == 0 || (self.committed == 0 && self.whole == MAGIC.len()) {
            return Ok(());
        }
        let rest = self.pending.split_off(self.whole);
        if !self.closed {
            self.pending.extend_from_slice(&PROVISIONAL_FOOTER);
            self.pending.extend_from_slice(MAGIC);
        }
        self.file.write_all_at(&self.pending, self.committed)?;
        self.committed += self.whole as u64;
        self.pending = rest;
        self.whole = 0;
        if self.closed {
            // The real footer may end before the provisional one did.
            self.file.set_len(self.committed)?;
        }
        Ok(())
    }

    /// Writes everything held (the summary, the real footer and magic) and returns the file.
    pub fn finish(mut self) -> io::Result<File> {
        self.commit()?;
        if !self.pending.is_empty() || !self.closed {
            return Err(io::Error::other(
                "the recording ended without its footer and closing magic",
            ));
        }
        self.file.try_clone()
    }
}

impl Drop for TailWriter {
    /// Whatever whole records are held reach the file (a writer dropped without finishing).
    fn drop(&mut self) {
        let _ = self.commit();
    }
}

impl Write for TailWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.pending.extend_from_slice(buf);
        // A chunk's record is written in several pieces; commit once whole records are held
        // and enough has gathered to be worth a write.
        if self.pending.len() >= 64 << 10 {
            self.commit()?;
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.commit()
    }
}

impl Seek for TailWriter {
    /// Only the position is asked for (the MCAP writer runs with seeking disabled).
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        let here = self.committed + self.pending.len() as u64;
        match pos {
            SeekFrom::Current(0) => Ok(here),
            SeekFrom::Start(p) if p == here => Ok(here),
            SeekFrom::End(0) => Ok(here),
            _ => Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "the recording sink writes forward only",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_always_ends_with_a_footer_after_whole_records() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let mut w = TailWriter::new(File::create(&path).unwrap());
        w.write_all(MAGIC).unwrap();
        // A header record written in two pieces, then half of a chunk record.
        let header = [op::HEADER, 2, 0, 0, 0, 0, 0, 0, 0, 0xAA, 0xBB];
        w.write_all(&header[..4]).unwrap();
        w.flush().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"");
        w.write_all(&header[4..]).unwrap();
        let chunk = [op::CHUNK, 3, 0, 0, 0, 0, 0, 0, 0, 1, 2, 3];
        w.write_all(&chunk[..10]).unwrap();
        w.flush().unwrap();
        let mut expect = MAGIC.to_vec();
        expect.extend_from_slice(&header);
        expect.extend_from_slice(&PROVISIONAL_FOOTER);
        expect.extend_from_slice(MAGIC);
        assert_eq!(std::fs::read(&path).unwrap(), expect);
        assert_eq!(w.stream_position().unwrap(), (8 + 11 + 10) as u64);
        // The chunk completes: it replaces the provisional footer, which moves behind it.
        w.write_all(&chunk[10..]).unwrap();
        w.flush().unwrap();
        let mut expect = MAGIC.to_vec();
        expect.extend_from_slice(&header);
        expect.extend_from_slice(&chunk);
        expect.extend_from_slice(&PROVISIONAL_FOOTER);
        expect.extend_from_slice(MAGIC);
        assert_eq!(std::fs::read(&path).unwrap(), expect);
        // The real footer and magic end the file, shorter than with the provisional one.
        let footer = [op::FOOTER, 1, 0, 0, 0, 0, 0, 0, 0, 9];
        w.write_all(&footer).unwrap();
        w.write_all(MAGIC).unwrap();
        w.finish().unwrap();
        let mut expect = MAGIC.to_vec();
        expect.extend_from_slice(&header);
        expect.extend_from_slice(&chunk);
        expect.extend_from_slice(&footer);
        expect.extend_from_slice(MAGIC);
        assert_eq!(std::fs::read(&path).unwrap(), expect);
    }
}
