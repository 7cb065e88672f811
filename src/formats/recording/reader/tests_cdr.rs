//! The CDR channels of the current format: camera information written when it changes, and
//! a bad message on any channel (truncated, of another type, with a nonsense length) costing
//! only itself, with the topic, the log time and the reason.

use std::collections::BTreeMap;

use crate::formats::recording::cdr::{
    self, CameraInfoMsg, FrameMetadataMsg, Header, HeadingMsg, Time,
};
use crate::formats::recording::writer::{
    CAMERA_INFO_SCHEMA, FRAME_METADATA_SCHEMA, HEADING_SCHEMA, IMAGE_SCHEMA, IMU_SCHEMA,
};
use crate::formats::recording::{
    FrameMeta, MetadataRecord, RecordedMessage, RecordingError, RecordingWriter, CAMERA_INFO_TOPIC,
    HEADING_TOPIC, IMAGE_TOPIC, IMU_TOPIC, METADATA_TOPIC,
};
use crate::optics::Lens;
use crate::pixel::PixelFormat;

use super::tests::{at_ms, collect, image, solution};

#[test]
fn camera_info_is_written_before_the_first_frame_and_when_it_changes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("info.mcap");
    let mut w = RecordingWriter::create(&path).unwrap();
    let lens = Lens::Fisheye {
        fx: 520.5,
        fy: 521.25,
        cx: 1223.5,
        cy: 1023.5,
        k: [0.01, -0.002, 0.0003, -0.00004],
    };
    w.set_lens(lens);
    let roi = FrameMeta {
        sensor_width: Some(2448),
        sensor_height: Some(2048),
        offset_x: Some(200),
        offset_y: Some(100),
        ..FrameMeta::default()
    };
    // Full-sensor-sized frames twice, then a region of interest twice, then full again.
    let metas = [
        FrameMeta::default(),
        FrameMeta::default(),
        roi.clone(),
        roi,
        FrameMeta::default(),
    ];
    for (i, meta) in metas.iter().enumerate() {
        let (img, _) = image(PixelFormat::Mono8, i as u64);
        w.write_frame(at_ms(100 * i as i64), &img, meta).unwrap();
    }
    let stats = w.finish().unwrap();
    assert_eq!(stats.count(CAMERA_INFO_TOPIC), 3);
    let (msgs, errors) = collect(&path);
    assert!(errors.is_empty(), "{errors:?}");
    let infos: Vec<_> = msgs
        .iter()
        .filter_map(|m| match m {
            RecordedMessage::CameraInfo(c) => Some(c),
            _ => None,
        })
        .collect();
    assert_eq!(
        infos.iter().map(|c| c.time).collect::<Vec<_>>(),
        [at_ms(0), at_ms(200), at_ms(400)]
    );
    let full = &infos[0].info;
    assert_eq!((full.width, full.height), (64, 48));
    assert_eq!(full.distortion_model, "equidistant");
    assert_eq!(full.d, [0.01, -0.002, 0.0003, -0.00004]);
    assert_eq!(
        full.k,
        [520.5, 0.0, 1223.5, 0.0, 521.25, 1023.5, 0.0, 0.0, 1.0]
    );
    assert_eq!(full.roi, cdr::RegionOfInterest::default());
    let part = &infos[1].info;
    assert_eq!((part.width, part.height), (2448, 2048));
    assert_eq!(
        (
            part.roi.x_offset,
            part.roi.y_offset,
            part.roi.width,
            part.roi.height
        ),
        (200, 100, 64, 48)
    );
    assert_eq!(part.header.frame_id, "camera");
}

/// A file of raw messages `(topic, schema name, log time, bytes)`, all CDR.
fn write_raw(path: &std::path::Path, messages: &[(&str, &str, u64, Vec<u8>)]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(file)
        .unwrap();
    let mut channels = BTreeMap::new();
    for (seq, (topic, schema, time, data)) in messages.iter().enumerate() {
        let text = match *schema {
            "skycompass_msgs/msg/FrameMetadata" => FRAME_METADATA_SCHEMA,
            "skycompass_msgs/msg/HeadingSolution" => HEADING_SCHEMA,
            "sensor_msgs/msg/CameraInfo" => CAMERA_INFO_SCHEMA,
            "sensor_msgs/msg/Image" => IMAGE_SCHEMA,
            "sensor_msgs/msg/Imu" => IMU_SCHEMA,
            _ => "string data\n",
        };
        let id = *channels
            .entry((topic.to_string(), schema.to_string()))
            .or_insert_with(|| {
                let schema_id = w.add_schema(schema, "ros2msg", text.as_bytes()).unwrap();
                w.add_channel(schema_id, topic, "cdr", &BTreeMap::new())
                    .unwrap()
            });
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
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

/// A 2×2 `mono8` image.
fn tiny_image() -> Vec<u8> {
    cdr::encode_image(&cdr::ImageMsg {
        header: header(),
        height: 2,
        width: 2,
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: 2,
        data: vec![1, 2, 3, 4],
    })
}

fn header() -> Header {
    Header {
        stamp: Time { sec: 0, nanosec: 0 },
        frame_id: "camera".into(),
    }
}

#[test]
fn a_bad_cdr_message_on_any_channel_costs_only_itself() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.mcap");
    let heading = cdr::encode_heading(&HeadingMsg::from_solution(header(), &solution(42.0)));
    let metadata = cdr::encode_frame_metadata(&FrameMetadataMsg::from_record(
        header(),
        &MetadataRecord {
            pixel_format: Some("Mono8".into()),
            bits: Some(8),
            meta: FrameMeta::default(),
        },
    ));
    let info = CameraInfoMsg::from_lens(header(), &Lens::default_phx050s_fe185(), None, 2448, 2048);
    let mut info_bytes = cdr::encode_camera_info(&info);
    // The distortion count (at body offset 44) claims a billion coefficients.
    info_bytes[4 + 44..4 + 48].copy_from_slice(&1_000_000_000u32.to_le_bytes());
    // The message as it was before the sun disc's fields and `usable_sky_fraction` were
    // appended: the shortest prefix that reads (cut 3 bytes short of it below, inside
    // `error_message`).
    let old_len = (0..heading.len())
        .find(|&c| cdr::decode_heading(&heading[..c]).is_ok())
        .unwrap();
    let mut bad_bool = heading.clone();
    bad_bool[4 + 19] = 7; // `valid`, right after the header's "camera\0"
    const H: &str = "skycompass_msgs/msg/HeadingSolution";
    write_raw(
        &path,
        &[
            (HEADING_TOPIC, H, 10, heading[..old_len - 3].to_vec()),
            (HEADING_TOPIC, "std_msgs/msg/String", 20, heading.clone()),
            (
                CAMERA_INFO_TOPIC,
                "sensor_msgs/msg/CameraInfo",
                30,
                info_bytes,
            ),
            (HEADING_TOPIC, H, 40, bad_bool),
            (
                METADATA_TOPIC,
                "skycompass_msgs/msg/FrameMetadata",
                50,
                metadata[..13].to_vec(),
            ),
            (IMAGE_TOPIC, "sensor_msgs/msg/Image", 50, tiny_image()),
            (HEADING_TOPIC, H, 60, heading),
        ],
    );
    let (msgs, errors) = collect(&path);
    let reasons: Vec<String> = errors
        .iter()
        .map(|e| match e {
            RecordingError::Message {
                topic,
                log_time_ns,
                reason,
                ..
            } => format!("{topic} @{log_time_ns}: {reason}"),
            other => panic!("{other}"),
        })
        .collect();
    assert_eq!(
        reasons,
        [
            "/skycompass/heading @10: CDR field `error_message` needs 7 bytes at offset 205, but the message body has only 5".to_owned(),
            "/skycompass/heading @20: message type \"std_msgs/msg/String\" is not supported (expected \"skycompass_msgs/msg/HeadingSolution\")".to_owned(),
            "/camera/camera_info @30: CDR field `d` needs 8000000000 bytes at offset 48, but the message body has only 297".to_owned(),
            "/skycompass/heading @40: CDR bool `valid` is 7, neither 0 nor 1".to_owned(),
            "/camera/metadata @50: metadata is not valid: CDR field `header.frame_id` needs 4 bytes at offset 8, but the message body has only 1".to_owned(),
        ],
        "{reasons:#?}"
    );
    assert!(errors.iter().all(RecordingError::is_skippable));
    // The frame whose metadata is bad reads without it; the good heading after them reads,
    // its time the log time (a zero stamp).
    assert_eq!(msgs.len(), 2, "{msgs:?}");
    let RecordedMessage::Frame(f) = &msgs[0] else {
        panic!("{msgs:?}");
    };
    assert!(f.meta.is_none());
    let RecordedMessage::Heading { value, time } = &msgs[1] else {
        panic!("{msgs:?}");
    };
    assert_eq!(value["heading_deg"], 42.0);
    assert_eq!(time.timestamp_nanos_opt(), Some(60));
}

#[test]
fn an_imu_sample_with_a_zero_or_non_finite_quaternion_costs_only_itself() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("imu.mcap");
    let imu = |orientation: [f64; 4], sec: i32| {
        let mut cov = [0.0; 9];
        cov[0] = 1e-4;
        let mut unused = [0.0; 9];
        unused[0] = -1.0;
        cdr::encode_imu(&cdr::ImuMsg {
            header: Header {
                stamp: Time { sec, nanosec: 0 },
                frame_id: "base_link".into(),
            },
            orientation,
            orientation_covariance: cov,
            angular_velocity: [0.0; 3],
            angular_velocity_covariance: unused,
            linear_acceleration: [0.0; 3],
            linear_acceleration_covariance: unused,
        })
    };
    const I: &str = "sensor_msgs/msg/Imu";
    let level = [0.0, 0.0, 0.0, 1.0];
    write_raw(
        &path,
        &[
            (IMU_TOPIC, I, 10, imu(level, 1)),
            (IMU_TOPIC, I, 20, imu([f64::NAN, 0.0, 0.0, 1.0], 2)),
            (IMU_TOPIC, I, 30, imu([0.0; 4], 3)),
            (IMU_TOPIC, I, 40, imu([0.0, 0.0, f64::INFINITY, 1.0], 4)),
            (IMU_TOPIC, I, 50, imu(level, 5)),
        ],
    );
    let (msgs, errors) = collect(&path);
    let good: Vec<i64> = msgs
        .iter()
        .map(|m| match m {
            RecordedMessage::Imu(i) => i.time.timestamp(),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(good, [1, 5]);
    assert_eq!(errors.len(), 3, "{errors:?}");
    for (e, t) in errors.iter().zip([20u64, 30, 40]) {
        match e {
            RecordingError::Message {
                topic,
                log_time_ns,
                reason,
                ..
            } => {
                assert_eq!((topic.as_str(), *log_time_ns), (IMU_TOPIC, t));
                assert!(reason.contains("is zero or not finite"), "{reason}");
            }
            other => panic!("{other}"),
        }
    }
}
