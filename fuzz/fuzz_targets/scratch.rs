//! A scratch file per fuzzing process, for the parsers that read files.

use std::path::PathBuf;

/// Writes `data` to this process's scratch file (in the temporary directory) and returns it.
pub fn write(name: &str, data: &[u8]) -> PathBuf {
    let path = std::env::temp_dir().join(format!("skycompass-fuzz-{name}-{}", std::process::id()));
    std::fs::write(&path, data).expect("writing the scratch file");
    path
}
