//! Recordings in the first format (JSON `/camera/metadata` and `/skycompass/heading`) keep
//! reading as they always have: the fixture `fixtures/recordings/v1/record-3frames.mcap`,
//! which `record` wrote from the bundled replay before the channels became CDR, reads back
//! message for message as `record-3frames.expected.txt` lists it, and so does
//! `rich-metadata.mcap`, written by the first format's writer with every pixel format and full
//! camera metadata. The bundled recording, rewritten in the current format, holds the same
//! frames byte for byte.

use std::fmt::Write as _;
use std::path::Path;

use crate::formats::recording::{RecordedMessage, Recording};

/// 64-bit FNV-1a of `bytes`: names an image's pixels in one line.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// One line per item the reader yields: frames with their pixels as a hash, everything else
/// as its `Debug` text (floats print exactly).
pub(super) fn describe(path: &Path) -> String {
    let reader = Recording::open(path).unwrap();
    let mut out = String::new();
    for m in reader.messages() {
        match m {
            Ok(RecordedMessage::Frame(mut f)) => {
                let data = std::mem::take(&mut f.image.data);
                writeln!(
                    out,
                    "frame {:?} {:?} log {:?} {}x{} {:?} camera {:?} meta {:?} pixels {} fnv1a {:016x}",
                    f.time,
                    f.time_source,
                    f.log_time,
                    f.image.width,
                    f.image.height,
                    f.image.format,
                    f.camera_format,
                    f.meta,
                    data.len(),
                    fnv1a(&data)
                )
                .unwrap();
            }
            Ok(RecordedMessage::Heading { time, value }) => {
                writeln!(out, "heading {time:?} {value}").unwrap();
            }
            Ok(other) => writeln!(out, "{other:?}").unwrap(),
            Err(e) => writeln!(out, "error {e}").unwrap(),
        }
    }
    out
}

fn v1_fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/recordings/v1")
        .join(name)
}

/// Compares what `name.mcap` reads with `name.expected.txt`.
fn reads_as_listed(name: &str) -> String {
    let got = describe(&v1_fixture(&format!("{name}.mcap")));
    let want =
        std::fs::read_to_string(v1_fixture(&format!("{name}.expected.txt"))).unwrap_or_default();
    if got != want {
        let actual = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("target")
            .join(format!("{name}.actual.txt"));
        let _ = std::fs::write(&actual, &got);
        panic!(
            "the first-format fixture {name}.mcap reads differently (what it reads now: {})",
            actual.display()
        );
    }
    got
}

fn count(text: &str, prefix: &str) -> usize {
    text.lines().filter(|l| l.starts_with(prefix)).count()
}

#[test]
fn a_first_format_recording_reads_as_before() {
    let got = reads_as_listed("record-3frames");
    // Three frames, three attitude samples, three headings, nothing skipped.
    assert_eq!(count(&got, "frame "), 3);
    assert_eq!(count(&got, "Imu("), 3);
    assert_eq!(count(&got, "heading "), 3);
    assert!(!got.contains("error "), "{got}");
}

#[test]
fn first_format_metadata_of_every_pixel_format_reads_as_before() {
    // Five frames (Mono8, Mono12p, Mono16, Mono12, Mono12Packed) with full camera metadata
    // (ROI, mirroring, serial, exposure, temperature), attitude and JSON headings, one failed.
    let got = reads_as_listed("rich-metadata");
    assert_eq!(count(&got, "frame "), 5);
    assert_eq!(count(&got, "Imu("), 5);
    assert_eq!(count(&got, "heading "), 5);
    assert!(got.contains("offset_x: Some(200)"), "{got}");
    assert!(got.contains(r#""reason":"too_few_units""#), "{got}");
    assert!(!got.contains("error "), "{got}");
}

#[test]
fn the_bundled_recording_holds_the_first_format_frames_unchanged() {
    let frames = |text: &str| -> Vec<String> {
        text.lines()
            .filter(|l| l.starts_with("frame "))
            .map(|l| {
                l.split(" meta ").next().unwrap_or("").to_owned()
                    + " "
                    + l.rsplit(" pixels ").next().unwrap_or("")
            })
            .collect()
    };
    let old = reads_as_listed("record-3frames");
    let bundled = describe(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/recordings/turning/turning.mcap"),
    );
    // Time, size, format and the pixels' hash of every frame.
    assert_eq!(frames(&bundled)[..3], frames(&old)[..], "{bundled}");
    assert_eq!(frames(&bundled).len(), 20);
    assert_eq!(count(&bundled, "CameraInfo("), 1);
    assert_eq!(count(&bundled, "heading "), 20);
}
