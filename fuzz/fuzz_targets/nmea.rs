//! NMEA 0183 input (GGA, RMC, `$PASHR`, …): parsing never panics, and a datagram fed to the
//! live inputs leaves only positions and attitudes in range.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::metrics::Metrics;
use skycompass::position::{handle_datagram, InputKind, LiveInputs, MAX_TILT_DEG};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = skycompass::nmea::parse(text);
    }
    let inputs = LiveInputs::new();
    let metrics = Metrics::new();
    // Twice, so that the second datagram is checked against the first's fixes.
    handle_datagram(data, &inputs, &metrics, InputKind::Both);
    handle_datagram(data, &inputs, &metrics, InputKind::Both);
    if let Some(p) = inputs.position_fix() {
        let p = p.position;
        assert!(
            (-90.0..=90.0).contains(&p.lat) && (-180.0..=180.0).contains(&p.lon),
            "{p:?}"
        );
        assert!(p.alt.is_finite());
    }
    if let Some(a) = inputs.attitude_fix() {
        assert!(a.roll_deg.abs() <= MAX_TILT_DEG && a.pitch_deg.abs() <= MAX_TILT_DEG);
    }
});
