//! Tests of the reader: round trips through the writer, truncation at every offset, damaged
//! chunks, files from other tools, time ordering and pairing, attitude conventions.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::pixel::{PixelFormat, RawImage};
use chrono::{DateTime, TimeZone, Utc};
use mcap::records::MessageHeader;

use crate::formats::recording::cdr::{self, Header, ImageMsg, ImuMsg, Time};
use crate::formats::recording::writer::{
    CAMERA_INFO_SCHEMA, FRAME_METADATA_SCHEMA, HEADING_SCHEMA, IMAGE_SCHEMA,
};
use crate::formats::recording::{
    attitude_to_quaternion, FrameMeta, RecordedMessage, Recording, RecordingError,
    RecordingOptions, RecordingWriter, CAMERA_INFO_TOPIC, HEADING_TOPIC, IMAGE_TOPIC, IMU_TOPIC,
    METADATA_TOPIC,
};

/// Deterministic pseudo-random values.
pub(super) struct Lcg(pub(super) u64);

impl Lcg {
    pub(super) fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 33
    }
}

fn t0() -> DateTime<Utc> {
    Utc.with_ymd_and_hms(2025, 6, 21, 12, 0, 0).unwrap()
}

pub(super) fn at_ms(ms: i64) -> DateTime<Utc> {
    t0() + chrono::Duration::milliseconds(ms) + chrono::Duration::nanoseconds(ms * 7 + 3)
}

pub(super) fn image(format: PixelFormat, seed: u64) -> (RawImage, Vec<u16>) {
    let mut rng = Lcg(seed);
    let max = u64::from(format.max_value());
    let values: Vec<u16> = (0..64 * 48)
        .map(|_| (rng.next() % (max + 1)) as u16)
        .collect();
    (RawImage::from_u16(64, 48, format, &values).unwrap(), values)
}

pub(super) fn meta(n: u64) -> FrameMeta {
    FrameMeta {
        exposure_us: Some(100.0 + n as f64 * 0.5),
        gain_db: if n.is_multiple_of(2) { None } else { Some(1.5) },
        device_timestamp_ns: Some(1_000_000 * n),
        camera_serial: Some("223400123".into()),
        frame_id: Some(n),
        reverse_x: !n.is_multiple_of(2),
        reverse_y: false,
        sensor_width: Some(2448),
        sensor_height: Some(2048),
        offset_x: Some(200),
        offset_y: Some(0),
        device_temperature_c: if n.is_multiple_of(3) {
            None
        } else {
            Some(38.5 + n as f64 * 0.1)
        },
    }
}

/// A valid solution with `heading` and a few figures.
pub(super) fn solution(heading: f64) -> crate::engine::HeadingSolution {
    let mut s = crate::engine::HeadingSolution::failed_with(crate::engine::SolveFailure::Decode {
        message: String::new(),
    });
    s.error = None;
    s.heading_deg = Some(heading);
    s.heading_alt_deg = Some((heading + 180.0) % 360.0);
    s.heading_std_deg = Some(0.04);
    s.units_used = 4000;
    s.mode = Some(crate::engine::SolveMode::Tracking);
    s
}

pub(super) fn collect(path: &Path) -> (Vec<RecordedMessage>, Vec<RecordingError>) {
    let reader = Recording::open(path).unwrap();
    let mut ok = Vec::new();
    let mut errors = Vec::new();
    for m in reader.messages() {
        match m {
            Ok(m) => ok.push(m),
            Err(e) => errors.push(e),
        }
    }
    (ok, errors)
}

const FORMATS: [PixelFormat; 5] = [
    PixelFormat::Mono8,
    PixelFormat::Mono12p,
    PixelFormat::Mono16,
    PixelFormat::Mono12,
    PixelFormat::Mono12Packed,
];

#[test]
fn round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("round.mcap");
    let mut w = RecordingWriter::create(&path).unwrap();
    let mut images = Vec::new();
    let imu = [
        (350.25, 3.5, -2.25),
        (0.0, -10.0, 45.0),
        (123.456, 60.0, -170.0),
    ];
    for (i, format) in FORMATS.into_iter().enumerate() {
        let (img, values) = image(format, i as u64 + 1);
        w.write_frame(at_ms(100 * i as i64), &img, &meta(i as u64))
            .unwrap();
        if i < 3 {
            // Written after the frame, but 30 ms earlier.
            let (h, p, r) = imu[i];
            w.write_imu(at_ms(100 * i as i64 - 30), h, p, r).unwrap();
        }
        if i == 1 || i == 3 {
            w.write_heading(at_ms(100 * i as i64), &solution(12.5 + i as f64))
                .unwrap();
        }
        images.push((img, values));
    }
    let stats = w.finish().unwrap();
    assert_eq!(stats.count(IMAGE_TOPIC), 5);
    assert_eq!(stats.count(METADATA_TOPIC), 5);
    assert_eq!(stats.count(IMU_TOPIC), 3);
    assert_eq!(stats.count(HEADING_TOPIC), 2);
    assert_eq!(stats.start, Some(at_ms(-30)));
    assert_eq!(stats.end, Some(at_ms(400)));
    assert!(stats.chunks >= 1);
    assert_eq!(stats.bytes, std::fs::metadata(&path).unwrap().len());

    let reader = Recording::open(&path).unwrap();
    assert!(reader.is_complete());
    assert_eq!(reader.profile(), "ros2");
    let summary = reader.summary().unwrap();
    assert!(summary.complete && summary.has_attitude());
    assert_eq!(summary.frames(), 5);
    assert_eq!(summary.messages, 15);
    assert_eq!(summary.start, Some(at_ms(-30)));
    assert_eq!(summary.end, Some(at_ms(400)));

    let (msgs, errors) = collect(&path);
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(msgs.len(), 10);
    let times: Vec<_> = msgs.iter().map(|m| m.time()).collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
    let mut frames = 0;
    let mut imus = 0;
    let mut headings = 0;
    for m in &msgs {
        match m {
            RecordedMessage::Frame(f) => {
                let (orig, values) = &images[frames];
                assert_eq!(f.time, at_ms(100 * frames as i64));
                assert_eq!(f.meta.as_ref(), Some(&meta(frames as u64)));
                assert_eq!(f.camera_format, Some(orig.format));
                let expect_format = match orig.format {
                    PixelFormat::Mono12p | PixelFormat::Mono12Packed => PixelFormat::Mono12,
                    other => other,
                };
                assert_eq!(f.image.format, expect_format);
                assert_eq!((f.image.width, f.image.height), (64, 48));
                if orig.format.is_packed() {
                    assert_eq!(&f.image.as_frame().unwrap().to_u16(), values);
                } else {
                    assert_eq!(f.image, *orig);
                }
                frames += 1;
            }
            RecordedMessage::Imu(s) => {
                let (h, p, r) = imu[imus];
                assert_eq!(s.time, at_ms(100 * imus as i64 - 30));
                assert!((s.heading_deg - h).abs() < 1e-9, "{s:?}");
                assert!((s.pitch_deg - p).abs() < 1e-9, "{s:?}");
                assert!((s.roll_deg - r).abs() < 1e-9, "{s:?}");
                assert_eq!(s.orientation, attitude_to_quaternion(h, p, r));
                imus += 1;
            }
            RecordedMessage::Heading { time, value } => {
                let i = [1, 3][headings];
                assert_eq!(*time, at_ms(100 * i));
                assert_eq!(value["heading_deg"], 12.5 + i as f64);
                assert_eq!(value["heading_std_deg"], 0.04);
                assert_eq!(value["mode"], "tracking");
                assert!(value["error"].is_null() && value["sun_bearing_deg"].is_null());
                headings += 1;
            }
            RecordedMessage::Other { topic, .. } => panic!("unexpected topic {topic}"),
            RecordedMessage::ImuWithoutOrientation { .. } | RecordedMessage::CameraInfo(_) => {
                panic!("{m:?}")
            }
        }
    }
    assert_eq!((frames, imus, headings), (5, 3, 2));
}

#[test]
fn channels_follow_the_format() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("channels.mcap");
    let mut w = RecordingWriter::create(&path).unwrap();
    w.set_lens(crate::optics::Lens::Equidistant {
        f: 13.0,
        cx: 31.5,
        cy: 23.5,
    });
    let (img, _) = image(PixelFormat::Mono12p, 9);
    let time = at_ms(5);
    w.write_frame(time, &img, &FrameMeta::default()).unwrap();
    w.write_imu(time, 90.0, 0.0, 0.0).unwrap();
    w.write_heading(time, &solution(1.5)).unwrap();
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut seen = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        seen.insert(
            m.channel.topic.clone(),
            (
                schema.name.clone(),
                schema.encoding.clone(),
                m.channel.message_encoding.clone(),
            ),
        );
        assert_eq!(m.log_time, m.publish_time);
        assert_eq!(m.log_time, 1_750_507_200_005_000_038);
        match m.channel.topic.as_str() {
            IMAGE_TOPIC => {
                assert_eq!(&schema.data[..], IMAGE_SCHEMA.as_bytes());
                assert!(m.channel.metadata.contains_key("offered_qos_profiles"));
                let im = cdr::decode_image(&m.data).unwrap();
                assert_eq!(im.encoding, "mono16");
                assert_eq!((im.width, im.height, im.step), (64, 48, 128));
                assert_eq!(im.is_bigendian, 0);
                assert_eq!(im.header.frame_id, "camera");
                assert_eq!(im.header.stamp.sec, 1_750_507_200);
                assert_eq!(im.header.stamp.nanosec, 5_000_038);
                let values: Vec<u16> = im
                    .data
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                assert_eq!(values, img.as_frame().unwrap().to_u16());
            }
            METADATA_TOPIC => {
                assert_eq!(&schema.data[..], FRAME_METADATA_SCHEMA.as_bytes());
                let v = cdr::decode_frame_metadata(&m.data).unwrap();
                assert_eq!(v.pixel_format, "Mono12p");
                assert_eq!(v.bits, 12);
                assert!(v.exposure_us.is_nan());
                assert!(!v.reverse_x && !v.has_frame_counter);
                assert_eq!((v.offset_x, v.sensor_width), (-1, 0));
                assert_eq!(v.header.frame_id, "camera");
                assert_eq!(v.header.stamp.nanosec, 5_000_038);
            }
            HEADING_TOPIC => {
                assert_eq!(&schema.data[..], HEADING_SCHEMA.as_bytes());
                let h = cdr::decode_heading(&m.data).unwrap();
                assert!(h.valid);
                assert_eq!((h.heading_deg, h.heading_alt_deg), (1.5, 181.5));
                assert_eq!(h.header.frame_id, "base_link");
                assert_eq!(h.header.stamp.nanosec, 5_000_038);
            }
            CAMERA_INFO_TOPIC => {
                assert_eq!(&schema.data[..], CAMERA_INFO_SCHEMA.as_bytes());
                let c = cdr::decode_camera_info(&m.data).unwrap();
                assert_eq!(c.distortion_model, "equidistant");
                assert_eq!(c.d, [0.0; 4]);
                assert_eq!(c.k, [13.0, 0.0, 31.5, 0.0, 13.0, 23.5, 0.0, 0.0, 1.0]);
                assert_eq!((c.width, c.height), (64, 48));
            }
            IMU_TOPIC => {
                let imu = cdr::decode_imu(&m.data).unwrap();
                assert_eq!(imu.orientation, [0.0, 0.0, 0.0, 1.0]);
                assert_eq!(imu.orientation_covariance, [0.0; 9]);
                assert_eq!(imu.angular_velocity_covariance[0], -1.0);
                assert_eq!(imu.linear_acceleration_covariance[0], -1.0);
                assert_eq!(imu.header.frame_id, "base_link");
            }
            _ => {}
        }
    }
    let expect = |a: &str, b: &str, c: &str| (a.to_owned(), b.to_owned(), c.to_owned());
    assert_eq!(
        seen,
        BTreeMap::from([
            (
                IMAGE_TOPIC.to_owned(),
                expect("sensor_msgs/msg/Image", "ros2msg", "cdr")
            ),
            (
                METADATA_TOPIC.to_owned(),
                expect("skycompass_msgs/msg/FrameMetadata", "ros2msg", "cdr")
            ),
            (
                CAMERA_INFO_TOPIC.to_owned(),
                expect("sensor_msgs/msg/CameraInfo", "ros2msg", "cdr")
            ),
            (
                IMU_TOPIC.to_owned(),
                expect("sensor_msgs/msg/Imu", "ros2msg", "cdr")
            ),
            (
                HEADING_TOPIC.to_owned(),
                expect("skycompass_msgs/msg/HeadingSolution", "ros2msg", "cdr")
            ),
        ])
    );
    // The summary the MCAP library reads agrees.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.stats.unwrap().message_count, 5);
}

/// Writes `frames` noisy frames (and an IMU sample each) in small chunks.
pub(super) fn write_many(path: &Path, frames: usize) {
    let options = RecordingOptions {
        chunk_size: 8 * 1024,
        ..RecordingOptions::default()
    };
    let mut w = RecordingWriter::create_with_options(path, options).unwrap();
    for i in 0..frames {
        let format = FORMATS[i % FORMATS.len()];
        let (img, _) = image(format, 100 + i as u64);
        w.write_frame(at_ms(50 * i as i64), &img, &meta(i as u64))
            .unwrap();
        w.write_imu(at_ms(50 * i as i64 + 10), i as f64, 1.0, -1.0)
            .unwrap();
    }
    w.finish().unwrap();
}

/// A `sensor_msgs/msg/Image` as another tool might write it.
fn foreign_image(
    encoding: &str,
    big_endian: bool,
    width: u32,
    height: u32,
    pad: u32,
    values: &[u16],
) -> Vec<u8> {
    let bpp = if encoding.contains("16") { 2 } else { 1 };
    let step = width * bpp + pad;
    let mut data = Vec::new();
    for row in values.chunks(width as usize) {
        for &v in row {
            match (bpp, big_endian) {
                (1, _) => data.push(v as u8),
                (_, true) => data.extend_from_slice(&v.to_be_bytes()),
                (_, false) => data.extend_from_slice(&v.to_le_bytes()),
            }
        }
        data.extend((0..pad).map(|i| 0xE0 + i as u8));
    }
    cdr::encode_image(&ImageMsg {
        header: Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "cam_optical".into(),
        },
        height,
        width,
        encoding: encoding.into(),
        is_bigendian: u8::from(big_endian),
        step,
        data,
    })
}

fn write_foreign(path: &PathBuf, chunked: bool, messages: &[(&str, u64, Vec<u8>)]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .use_chunks(chunked)
        .create(file)
        .unwrap();
    let image_schema = w
        .add_schema(
            "sensor_msgs/msg/Image",
            "ros2msg",
            b"std_msgs/Header header\nuint32 height\n",
        )
        .unwrap();
    let mut channels = BTreeMap::new();
    for (seq, (topic, time, data)) in messages.iter().enumerate() {
        let id = *channels.entry(topic.to_string()).or_insert_with(|| {
            let (schema, encoding) = match *topic {
                IMAGE_TOPIC => (image_schema, "cdr"),
                METADATA_TOPIC => (0, "json"),
                _ => (0, "cdr"),
            };
            w.add_channel(schema, topic, encoding, &BTreeMap::new())
                .unwrap()
        });
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: id,
                sequence: seq as u32,
                log_time: *time,
                publish_time: *time,
            },
            data,
        )
        .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn files_from_other_tools() {
    let dir = tempfile::tempdir().unwrap();
    let values16: Vec<u16> = (0..6 * 4).map(|i| (i * 2731 + 17) as u16).collect();
    let values8: Vec<u16> = (0..4 * 2).map(|i| i * 31).collect();
    for chunked in [true, false] {
        let path = dir.path().join(format!("foreign-{chunked}.mcap"));
        write_foreign(
            &path,
            chunked,
            &[
                (
                    IMAGE_TOPIC,
                    1_000,
                    foreign_image("16UC1", true, 6, 4, 6, &values16),
                ),
                (
                    IMAGE_TOPIC,
                    2_000,
                    foreign_image("rgb8", false, 2, 2, 0, &[0; 12]),
                ),
                (
                    IMAGE_TOPIC,
                    3_000,
                    foreign_image("8UC1", false, 4, 2, 3, &values8),
                ),
                (
                    IMAGE_TOPIC,
                    4_000,
                    foreign_image("mono16", false, 6, 4, 0, &values16),
                ),
                ("/tf", 4_500, vec![0, 1, 0, 0]),
            ],
        );
        let reader = Recording::open(&path).unwrap();
        assert!(!reader.has_attitude().unwrap());
        let items: Vec<_> = reader.messages().collect();
        assert_eq!(items.len(), 5, "{items:?}");
        let Ok(RecordedMessage::Frame(f)) = &items[0] else {
            panic!("{:?}", items[0]);
        };
        assert_eq!(f.image.format, PixelFormat::Mono16);
        assert_eq!((f.image.width, f.image.height), (6, 4));
        assert_eq!(f.image.as_frame().unwrap().to_u16(), values16);
        assert_eq!(f.meta, None);
        // The capture time is the header stamp (1 s 2 ns), not the log time.
        assert_eq!(f.time, DateTime::from_timestamp_nanos(1_000_000_002));
        assert_eq!(f.time_source, crate::formats::recording::TimeSource::Stamp);
        assert_eq!(f.log_time, DateTime::from_timestamp_nanos(1_000));
        let Err(e) = &items[1] else {
            panic!("{:?}", items[1]);
        };
        let text = e.to_string();
        assert!(
            text.contains(IMAGE_TOPIC) && text.contains("2000") && text.contains("\"rgb8\""),
            "{text}"
        );
        let Ok(RecordedMessage::Frame(f)) = &items[2] else {
            panic!("{:?}", items[2]);
        };
        assert_eq!(f.image.format, PixelFormat::Mono8);
        assert_eq!(f.image.as_frame().unwrap().to_u16(), values8);
        let Ok(RecordedMessage::Frame(f)) = &items[3] else {
            panic!("{:?}", items[3]);
        };
        assert_eq!(f.image.format, PixelFormat::Mono16);
        assert_eq!(f.image.as_frame().unwrap().to_u16(), values16);
        assert!(matches!(&items[4], Ok(RecordedMessage::Other { topic, .. }) if topic == "/tf"));
    }
}

#[test]
fn metadata_pairs_by_log_time_in_either_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pairs.mcap");
    let small: Vec<u16> = (0..4).map(|i| i * 1000).collect();
    let big: Vec<u16> = vec![1, 2, 3, 40_000];
    let meta12 = br#"{"pixel_format": "Mono12", "bits": 12, "frame_id": 7}"#.to_vec();
    write_foreign(
        &path,
        true,
        &[
            // Image before its metadata.
            (
                IMAGE_TOPIC,
                10,
                foreign_image("mono16", false, 2, 2, 0, &small),
            ),
            (METADATA_TOPIC, 10, meta12.clone()),
            // Metadata before its image.
            (METADATA_TOPIC, 20, meta12.clone()),
            (
                IMAGE_TOPIC,
                20,
                foreign_image("mono16", false, 2, 2, 0, &small),
            ),
            // Metadata says 12 bits but a value does not fit: Mono16.
            (METADATA_TOPIC, 30, meta12.clone()),
            (
                IMAGE_TOPIC,
                30,
                foreign_image("mono16", false, 2, 2, 0, &big),
            ),
            // Metadata alone.
            (METADATA_TOPIC, 40, meta12),
            // Image alone.
            (
                IMAGE_TOPIC,
                50,
                foreign_image("mono16", false, 2, 2, 0, &small),
            ),
        ],
    );
    let items: Vec<_> = Recording::open(&path)
        .unwrap()
        .messages()
        .map(Result::unwrap)
        .collect();
    assert_eq!(items.len(), 5, "{items:?}");
    let frame = |i: usize| match &items[i] {
        RecordedMessage::Frame(f) => f.clone(),
        other => panic!("{other:?}"),
    };
    for i in [0, 1] {
        let f = frame(i);
        assert_eq!(f.image.format, PixelFormat::Mono12);
        assert_eq!(f.meta.as_ref().and_then(|m| m.frame_id), Some(7));
        assert_eq!(f.camera_format, Some(PixelFormat::Mono12));
    }
    assert_eq!(frame(2).image.format, PixelFormat::Mono16);
    assert_eq!(frame(2).image.as_frame().unwrap().to_u16(), big);
    assert!(matches!(&items[3], RecordedMessage::Other { topic, .. } if topic == METADATA_TOPIC));
    let f = frame(4);
    assert_eq!((f.image.format, f.meta), (PixelFormat::Mono16, None));
}

#[test]
fn out_of_order_chunks_come_back_sorted() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("order.mcap");
    let mut w = RecordingWriter::create(&path).unwrap();
    for i in (0..10).rev() {
        w.write_imu(at_ms(i * 10), i as f64, 0.0, 0.0).unwrap();
        if i % 3 == 0 {
            w.flush().unwrap();
        }
    }
    w.write_imu(at_ms(25), 25.0, 0.0, 0.0).unwrap();
    w.finish().unwrap();
    let headings: Vec<f64> = Recording::open(&path)
        .unwrap()
        .messages()
        .map(|m| match m.unwrap() {
            RecordedMessage::Imu(s) => s.heading_deg.round(),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        headings,
        [0.0, 1.0, 2.0, 25.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    );
}

#[test]
fn imu_from_other_tools() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("imu.mcap");
    let mut msg = ImuMsg {
        orientation: attitude_to_quaternion(45.0, 5.0, -5.0),
        ..ImuMsg::default()
    };
    let good = cdr::encode_imu(&msg);
    msg.orientation_covariance[0] = -1.0;
    let no_orientation = cdr::encode_imu(&msg);
    write_foreign(
        &path,
        true,
        &[
            (IMU_TOPIC, 1, good),
            (IMU_TOPIC, 2, no_orientation),
            (IMU_TOPIC, 3, vec![0, 1, 0, 0, 1, 2]),
        ],
    );
    let reader = Recording::open(&path).unwrap();
    assert!(reader.has_attitude().unwrap());
    let items: Vec<_> = reader.messages().collect();
    let Ok(RecordedMessage::Imu(s)) = &items[0] else {
        panic!("{:?}", items[0]);
    };
    assert!((s.heading_deg - 45.0).abs() < 1e-9);
    assert!((s.pitch_deg - 5.0).abs() < 1e-9);
    assert!((s.roll_deg + 5.0).abs() < 1e-9);
    // A zero stamp: the log time.
    assert_eq!(
        s.time_source,
        crate::formats::recording::TimeSource::LogTime
    );
    assert_eq!(s.time, DateTime::from_timestamp_nanos(1));
    // Without orientation: passed over, not an error.
    assert_eq!(
        items[1].as_ref().unwrap(),
        &RecordedMessage::ImuWithoutOrientation {
            time: DateTime::from_timestamp_nanos(2)
        }
    );
    let e = items[2].as_ref().unwrap_err().to_string();
    assert!(e.contains(IMU_TOPIC) && e.contains("CDR field"), "{e}");
}

/// The header stamp is the sample's time; a NED frame is converted to ENU.
#[test]
fn imu_stamps_and_ned_frames() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ned.mcap");
    let enu = ImuMsg {
        header: Header {
            stamp: Time {
                sec: 1_750_507_200,
                nanosec: 250_000_000,
            },
            frame_id: "base_link".into(),
        },
        orientation: attitude_to_quaternion(300.0, 8.0, 3.0),
        ..ImuMsg::default()
    };
    // The same attitude as a NED quaternion of a forward-right-down body.
    let mut ned = enu.clone();
    ned.header.frame_id = "imu_link_ned".into();
    let q = enu.orientation;
    // Inverse of ned_frd_to_enu_flu: both half turns are their own inverses.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let mul = |a: [f64; 4], b: [f64; 4]| {
        let [ax, ay, az, aw] = a;
        let [bx, by, bz, bw] = b;
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    };
    ned.orientation = mul(mul([-h, -h, 0.0, 0.0], q), [-1.0, 0.0, 0.0, 0.0]);
    let log = 1_750_507_260_000_000_000; // a minute after the stamp
    write_foreign(
        &path,
        true,
        &[
            (IMU_TOPIC, log, cdr::encode_imu(&enu)),
            (IMU_TOPIC, log + 1, cdr::encode_imu(&ned)),
        ],
    );
    let items: Vec<_> = Recording::open(&path).unwrap().messages().collect();
    for item in &items {
        let Ok(RecordedMessage::Imu(s)) = item else {
            panic!("{item:?}");
        };
        assert_eq!(s.time_source, crate::formats::recording::TimeSource::Stamp);
        assert_eq!(s.time.timestamp_millis(), 1_750_507_200_250);
        assert_eq!(s.log_time.timestamp(), 1_750_507_260);
        assert!((s.heading_deg - 300.0).abs() < 1e-9, "{s:?}");
        assert!((s.pitch_deg - 8.0).abs() < 1e-9, "{s:?}");
        assert!((s.roll_deg - 3.0).abs() < 1e-9, "{s:?}");
    }
}

#[test]
fn writer_refuses_bad_input_and_keeps_going() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("refuse.mcap");
    let mut w = RecordingWriter::create(&path).unwrap();
    let (mut img, _) = image(PixelFormat::Mono16, 1);
    img.data.pop();
    let e = w.write_frame(at_ms(0), &img, &FrameMeta::default());
    let e = e.unwrap_err().to_string();
    assert!(
        e.contains("refuse.mcap") && e.contains("cannot record frame"),
        "{e}"
    );
    let e = w.write_imu(at_ms(0), f64::NAN, 0.0, 0.0).unwrap_err();
    assert!(e.to_string().contains("finite"), "{e}");
    let before_1970 = Utc.with_ymd_and_hms(1969, 12, 31, 0, 0, 0).unwrap();
    let e = w.write_imu(before_1970, 0.0, 0.0, 0.0).unwrap_err();
    assert!(e.to_string().contains("Unix epoch"), "{e}");
    let after_2038 = Utc.with_ymd_and_hms(2038, 1, 19, 3, 14, 8).unwrap();
    let e = w.write_imu(after_2038, 0.0, 0.0, 0.0).unwrap_err();
    assert!(e.to_string().contains("int32 seconds"), "{e}");
    let e = w.write_heading(after_2038, &solution(1.0)).unwrap_err();
    assert!(e.to_string().contains("int32 seconds"), "{e}");
    let (img, _) = image(PixelFormat::Mono16, 2);
    w.write_frame(at_ms(1), &img, &FrameMeta::default())
        .unwrap();
    let stats = w.finish().unwrap();
    assert_eq!(stats.count(IMAGE_TOPIC), 1);
    assert_eq!(stats.count(IMU_TOPIC), 0);
    let (msgs, errors) = collect(&path);
    assert!(errors.is_empty());
    // The one frame: nothing refused was written.
    assert_eq!(msgs.len(), 1);
}
