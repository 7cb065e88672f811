//! MCAP recordings: opening, reading every message and the summary never panic, and reading
//! always ends.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::recording::Recording;

#[path = "scratch.rs"]
mod scratch;

fuzz_target!(|data: &[u8]| {
    let path = scratch::write("mcap", data);
    if let Ok(reader) = Recording::open(&path) {
        let mut n = 0usize;
        for m in reader.messages() {
            let _ = m;
            n += 1;
            assert!(
                n <= 2 * data.len() + 16,
                "more items than the file can hold"
            );
        }
        let _ = reader.summary();
    }
});
