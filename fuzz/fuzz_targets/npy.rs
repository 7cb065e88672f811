//! `.npy` arrays: parsing never panics, and what parses holds as many values as its shape.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok((shape, values)) = skycompass::npy::read_f64(data) {
        let count: usize = shape.iter().product();
        assert_eq!(count, values.len());
    }
});
