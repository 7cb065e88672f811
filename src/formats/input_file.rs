//! Opening input files safely: only regular files are read (a device such as `/dev/zero`, a
//! FIFO or a directory is refused by name), and no read is larger than a limit that follows
//! from the file's header or from a documented cap.

use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

/// Largest configuration file read, bytes (1 MiB; the documented file is about 10 kB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// Largest attitude or reference CSV read, bytes (256 MiB).
pub const MAX_CSV_BYTES: u64 = 256 << 20;

/// What kind of file system object `meta` describes, for messages.
fn kind_name(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    if t.is_dir() {
        return "a directory";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    "not a regular file"
}

/// Opens `path` for reading if it is a regular file (symbolic links are followed) and returns
/// it with its length. Anything else fails with [`io::ErrorKind::InvalidInput`] and a message
/// naming what it is.
pub fn open_regular(path: &Path) -> io::Result<(File, u64)> {
    let file = File::open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{}, not a regular file", kind_name(&meta)),
        ));
    }
    Ok((file, meta.len()))
}

/// Reads the whole of the regular file `path` if it holds at most `max` bytes.
pub fn read_capped(path: &Path, max: u64) -> io::Result<Vec<u8>> {
    let (file, len) = open_regular(path)?;
    if len > max {
        return Err(too_large(len, max));
    }
    let mut buf = Vec::with_capacity(len as usize);
    // The file may grow while it is read: never take more than the cap.
    file.take(max + 1).read_to_end(&mut buf)?;
    if buf.len() as u64 > max {
        return Err(too_large(buf.len() as u64, max));
    }
    Ok(buf)
}

/// Reads the whole of the regular file `path` as UTF-8 text if it holds at most `max` bytes.
pub fn read_capped_string(path: &Path, max: u64) -> io::Result<String> {
    String::from_utf8(read_capped(path, max)?)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, format!("not UTF-8 text: {e}")))
}

fn too_large(len: u64, max: u64) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("the file holds {len} bytes, more than the limit of {max} bytes"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_directories_and_fifos_are_refused_by_name() {
        let e = open_regular(Path::new("/dev/zero")).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert_eq!(
            e.to_string(),
            "a character device, not a regular file",
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let e = read_capped(dir.path(), 10).unwrap_err();
        assert!(e.to_string().starts_with("a directory"), "{e}");
        let fifo = dir.path().join("fifo");
        let status = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(status.success());
        // Opening a FIFO for reading blocks until a writer comes; keep one open.
        let writer = {
            let f = fifo.clone();
            std::thread::spawn(move || std::fs::OpenOptions::new().write(true).open(f))
        };
        let e = read_capped(&fifo, 10).unwrap_err();
        assert!(e.to_string().starts_with("a FIFO"), "{e}");
        drop(writer.join());
    }

    #[test]
    fn reads_are_capped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        std::fs::write(&p, vec![7u8; 100]).unwrap();
        assert_eq!(read_capped(&p, 100).unwrap().len(), 100);
        let e = read_capped(&p, 99).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the file holds 100 bytes, more than the limit of 99 bytes"
        );
        std::fs::write(&p, [0xff, 0xfe]).unwrap();
        assert!(read_capped_string(&p, 10)
            .unwrap_err()
            .to_string()
            .starts_with("not UTF-8"));
    }
}
