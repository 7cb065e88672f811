//! Frame files (PGM, PNG, TIFF): loading never panics and never allocates beyond the sensor.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::frame_file::{load_frame_with, LoadOptions};

#[path = "scratch.rs"]
mod scratch;

fuzz_target!(|data: &[u8]| {
    let path = scratch::write("frame", data);
    // The first byte picks the requested depth and whether a (small) sensor is configured.
    let selector = data.first().copied().unwrap_or(0);
    let bit_depth = [None, Some(8), Some(12), Some(16)][usize::from(selector & 3)];
    let sensor = (selector & 4 != 0).then_some((64, 48));
    let options = LoadOptions {
        bit_depth,
        bit_depth_from: "fuzz",
        sensor,
    };
    if let Ok(img) = load_frame_with(&path, &options) {
        assert!(img.as_frame().is_ok());
        if let Some((w, h)) = sensor {
            assert_eq!((img.width, img.height), (w, h));
        }
    }
});
