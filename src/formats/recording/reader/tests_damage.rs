//! Damaged recordings: truncation at every offset, a killed writer, garbage and empty files,
//! damaged chunks and chunk headers, a chunk that claims an early start, random damage.

use std::path::Path;

use crate::formats::recording::{
    RecordedMessage, Recording, RecordingError, RecordingOptions, RecordingWriter, IMAGE_TOPIC,
};
use crate::pixel::PixelFormat;
use chrono::{DateTime, Utc};

use super::tests::{at_ms, collect, image, meta, write_many, Lcg};

#[test]
fn truncated_at_any_offset() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    write_many(&full, 20);
    let bytes = std::fs::read(&full).unwrap();
    let len = bytes.len();
    let mut offsets: Vec<usize> = (0..=64).collect();
    offsets.extend((1..100).map(|p| len * p / 100));
    offsets.extend([len - 30, len - 9, len - 8, len - 1, len]);
    offsets.sort_unstable();
    offsets.dedup();
    let mut previous = 0;
    let mut chunk_errors = 0;
    for &cut in &offsets {
        let path = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let shown = path.display().to_string();
        let reader = match Recording::open(&path) {
            Ok(r) => r,
            Err(e) => {
                assert!(cut < 8, "open failed at {cut}: {e}");
                let text = e.to_string();
                assert!(text.starts_with(&shown), "{text}");
                assert!(
                    matches!(
                        e,
                        RecordingError::Empty { .. } | RecordingError::Truncated { .. }
                    ),
                    "{text}"
                );
                assert_eq!(previous, 0);
                continue;
            }
        };
        let mut frames = 0;
        let mut errors = Vec::new();
        let mut after_error = 0;
        for m in reader.messages() {
            match m {
                Ok(RecordedMessage::Frame(f)) => {
                    assert!(errors.is_empty());
                    assert!(f.meta.is_some(), "cut {cut}: frame without metadata");
                    frames += 1;
                }
                Ok(_) => {}
                Err(e) => errors.push(e),
            }
            if !errors.is_empty() {
                after_error += 1;
            }
        }
        assert!(
            frames >= previous,
            "cut {cut}: {frames} frames < {previous}"
        );
        previous = frames;
        if cut == len {
            assert!(errors.is_empty(), "{errors:?}");
            assert_eq!(frames, 20);
            assert!(reader.is_complete());
        } else {
            assert_eq!(errors.len(), 1, "cut {cut}: {errors:?}");
            assert_eq!(after_error, 1, "cut {cut}: items after the error");
            let text = errors[0].to_string();
            assert!(text.starts_with(&shown), "{text}");
            assert!(text.contains("recording is truncated after"), "{text}");
            match errors[0] {
                RecordingError::Truncated {
                    last_complete_chunk: Some(b),
                    ..
                } => {
                    assert!(b <= cut as u64);
                    assert!(text.contains(&format!("(last complete chunk at byte {b})")));
                    chunk_errors += 1;
                }
                _ => assert!(text.contains("(no complete chunk)"), "{text}"),
            }
            // The summary of a truncated file reads what is there.
            let s = reader.summary().unwrap();
            assert!(!s.complete);
            assert_eq!(s.frames(), frames as u64, "cut {cut}");
            assert!(s.problem.is_some());
        }
    }
    assert_eq!(previous, 20);
    assert!(chunk_errors > 50);
}

#[test]
fn killed_writer_leaves_a_readable_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut w = RecordingWriter::create(&path).unwrap();
    for i in 0..3 {
        let (img, _) = image(PixelFormat::Mono16, i);
        w.write_frame(at_ms(i as i64), &img, &meta(i)).unwrap();
    }
    w.flush().unwrap();
    for i in 3..6 {
        let (img, _) = image(PixelFormat::Mono16, i);
        w.write_frame(at_ms(i as i64), &img, &meta(i)).unwrap();
    }
    // Like a killed process: nothing more reaches the file, no summary is written. The
    // file ends with the provisional footer after its last whole chunk.
    std::mem::forget(w);
    let (msgs, errors) = collect(&path);
    let frames = msgs
        .iter()
        .filter(|m| matches!(m, RecordedMessage::Frame(_)))
        .count();
    assert!((3..6).contains(&frames), "{frames}");
    assert!(errors.is_empty(), "{errors:?}");
    // Cut anywhere after the footer was overwritten, it still reads its whole chunks.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 20]).unwrap();
    let (msgs, errors) = collect(&cut);
    assert_eq!(
        msgs.iter()
            .filter(|m| matches!(m, RecordedMessage::Frame(_)))
            .count(),
        frames
    );
    assert!(
        matches!(errors[..], [RecordingError::Truncated { .. }]),
        "{errors:?}"
    );

    // A writer dropped without finish completes the file.
    let path = dir.path().join("dropped.mcap");
    let mut w = RecordingWriter::create(&path).unwrap();
    let (img, _) = image(PixelFormat::Mono8, 1);
    w.write_frame(at_ms(0), &img, &meta(0)).unwrap();
    drop(w);
    let (msgs, errors) = collect(&path);
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(msgs.len(), 1);
}

#[test]
fn flush_every_messages_closes_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flush.mcap");
    let options = RecordingOptions {
        flush_every_messages: Some(4),
        ..RecordingOptions::default()
    };
    let mut w = RecordingWriter::create_with_options(&path, options).unwrap();
    for i in 0..12 {
        w.write_imu(at_ms(i), 1.0, 2.0, 3.0).unwrap();
    }
    assert_eq!(w.finish().unwrap().chunks, 3);
}

#[test]
fn garbage_and_empty_files() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let e = Recording::open(&empty).unwrap_err();
    assert!(matches!(e, RecordingError::Empty { .. }));
    assert!(
        e.to_string().starts_with(&empty.display().to_string()),
        "{e}"
    );

    let mut rng = Lcg(7);
    let noise: Vec<u8> = (0..10_000).map(|_| rng.next() as u8).collect();
    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, &noise).unwrap();
    let e = Recording::open(&garbage).unwrap_err();
    assert!(matches!(e, RecordingError::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("garbage.mcap"), "{e}");
    assert!(e.to_string().contains("not an MCAP recording"), "{e}");

    let missing = dir.path().join("missing.mcap");
    let e = Recording::open(&missing).unwrap_err();
    assert!(matches!(e, RecordingError::Io { .. }), "{e}");
    assert!(e.to_string().contains("missing.mcap"), "{e}");

    // The magic, then noise: one error, no panic.
    for seed in 0..50 {
        let mut rng = Lcg(seed);
        let mut bytes = mcap::MAGIC.to_vec();
        if seed.is_multiple_of(2) {
            // A valid header record first.
            bytes.extend_from_slice(&[0x01, 8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        }
        bytes.extend((0..2000).map(|_| rng.next() as u8));
        let path = dir.path().join(format!("noise-{seed}.mcap"));
        std::fs::write(&path, &bytes).unwrap();
        let (msgs, errors) = collect(&path);
        assert!(msgs.is_empty());
        assert_eq!(errors.len(), 1, "{errors:?}");
    }
}

/// The offsets of the top-level chunk records of a file.
fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let len = super::scan::le_u64(bytes, pos + 1) as usize;
        if bytes[pos] == 0x06 {
            out.push(pos);
        }
        if bytes[pos] == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    out
}

fn frame_times(msgs: &[RecordedMessage]) -> Vec<DateTime<Utc>> {
    msgs.iter()
        .filter_map(|m| match m {
            RecordedMessage::Frame(f) => Some(f.time),
            _ => None,
        })
        .collect()
}

/// Frames (by time) of the chunk at `offset` in `bytes`.
fn frames_in_chunk(path: &Path, offset: usize) -> usize {
    let reader = Recording::open(path).unwrap();
    let mut raw = super::RawMessages::new(&reader);
    let i = reader
        .items
        .iter()
        .position(|it| it.offset == offset as u64)
        .unwrap();
    for j in 0..i {
        raw.process(j).unwrap();
    }
    raw.heap.clear();
    raw.process(i).unwrap();
    raw.heap
        .iter()
        .filter(|m| m.0.channel.topic == IMAGE_TOPIC)
        .count()
}

#[test]
fn a_damaged_chunk_costs_only_itself() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    write_many(&full, 20);
    let bytes = std::fs::read(&full).unwrap();
    let chunks = chunk_offsets(&bytes);
    assert!(chunks.len() >= 5, "{}", chunks.len());
    let victim = chunks[1];
    let lost = frames_in_chunk(&full, victim);
    assert!(lost > 0);

    // One flipped bit in the compressed data of chunk 2: its CRC fails, the rest reads.
    let mut damaged = bytes.clone();
    let next = chunks[2];
    damaged[(victim + next) / 2] ^= 0x10;
    let path = dir.path().join("bitflip.mcap");
    std::fs::write(&path, &damaged).unwrap();
    let (msgs, errors) = collect(&path);
    assert_eq!(frame_times(&msgs).len(), 20 - lost);
    assert!(
        matches!(errors[0], RecordingError::Corrupt { offset, .. } if offset == victim as u64),
        "{errors:?}"
    );
    // The summary's statistics tell how much is missing.
    match &errors[1] {
        RecordingError::Missing { detail, .. } => {
            assert!(
                detail.contains(&format!("{lost} of 20 on {IMAGE_TOPIC}")),
                "{detail}"
            )
        }
        e => panic!("{e}"),
    }
    assert_eq!(errors.len(), 2);

    // A flipped bit in the chunk's length: reading resumes at the next chunk.
    let mut damaged = bytes.clone();
    damaged[victim + 8] ^= 0x40;
    let path = dir.path().join("length.mcap");
    std::fs::write(&path, &damaged).unwrap();
    let (msgs, errors) = collect(&path);
    assert_eq!(frame_times(&msgs).len(), 20 - lost, "{errors:?}");
    let text = errors[0].to_string();
    assert!(
        text.contains(&format!("reading resumed at the chunk at byte {next}")),
        "{text}"
    );

    // A flipped chunk opcode hides the chunk from the scan: the loss is reported, not
    // silent.
    for flipped in [0x06 ^ 0x01, 0x06 ^ 0x02, 0x06 ^ 0x80] {
        let mut damaged = bytes.clone();
        damaged[victim] = flipped;
        let path = dir.path().join("opcode.mcap");
        std::fs::write(&path, &damaged).unwrap();
        let (msgs, errors) = collect(&path);
        assert_eq!(
            frame_times(&msgs).len(),
            20 - lost,
            "{flipped:#x}: {errors:?}"
        );
        assert!(
            errors.iter().any(|e| matches!(
                e,
                RecordingError::Missing { expected, found, .. } if expected > found
            )),
            "{flipped:#x}: {errors:?}"
        );
    }
}

#[test]
fn a_chunk_claiming_an_early_start_cannot_hold_back_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    write_many(&full, 40);
    let mut bytes = std::fs::read(&full).unwrap();
    let chunks = chunk_offsets(&bytes);
    // The last chunk's message_start_time (not covered by its CRC) claims time 0.
    let last = *chunks.last().unwrap();
    bytes[last + 9..last + 17].fill(0);
    let path = dir.path().join("early.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let mut reader = Recording::open(&path).unwrap();
    let window = 64 << 10;
    reader.reorder_bytes = window;
    let mut raw = super::RawMessages::new(&reader);
    let (mut peak, mut n, mut first_at) = (0usize, 0usize, None);
    while let Some(m) = raw.next() {
        m.unwrap();
        n += 1;
        peak = peak.max(raw.heap_bytes);
        first_at.get_or_insert(raw.next_item);
    }
    // Without the window every message waits for the last chunk (`first_at` would be
    // the item count); with it, memory stays near the window.
    assert!(first_at.unwrap() < reader.items.len() / 2, "{first_at:?}");
    // One decompressed chunk (8 KiB, or one image message) beyond the window.
    assert!(peak <= window + (32 << 10), "{peak}");
    let (msgs, errors) = collect(&path);
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(frame_times(&msgs).len(), 40);
    assert_eq!(n, msgs.len() + 40, "metadata pairs with its image");
}

#[test]
fn random_damage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    write_many(&full, 6);
    let bytes = std::fs::read(&full).unwrap();
    let mut rng = Lcg(99);
    for round in 0..300 {
        let mut damaged = bytes.clone();
        for _ in 0..1 + rng.next() % 8 {
            // Mostly the structure near the start and the summary at the end, else anywhere.
            let at = match rng.next() % 3 {
                0 => rng.next() as usize % 200,
                1 => damaged.len() - 1 - rng.next() as usize % 400,
                _ => rng.next() as usize % damaged.len(),
            };
            damaged[at] ^= 1 << (rng.next() % 8);
        }
        let path = dir.path().join(format!("damaged-{round}.mcap"));
        std::fs::write(&path, &damaged).unwrap();
        let shown = path.display().to_string();
        match Recording::open(&path) {
            Err(e) => assert!(e.to_string().starts_with(&shown), "{e}"),
            Ok(reader) => {
                for m in reader.messages() {
                    if let Err(e) = m {
                        assert!(e.to_string().starts_with(&shown), "{e}");
                    }
                }
                let _ = reader.summary();
            }
        }
    }
}
