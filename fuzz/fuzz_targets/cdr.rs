//! ROS 2 CDR messages of a recording (`sensor_msgs/msg/Image`, `Imu`, `CameraInfo`,
//! `skycompass_msgs/msg/FrameMetadata`, `HeadingSolution`): decoding never panics, and what
//! decodes encodes back to a message that decodes the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::recording::cdr;

fuzz_target!(|data: &[u8]| {
    if let Ok(img) = cdr::decode_image(data) {
        let again = cdr::decode_image(&cdr::encode_image(&img)).expect("re-encoded image");
        assert_eq!(again, img);
    }
    let _ = cdr::decode_image_owned(data.to_vec());
    // NaN never compares equal: the others compare as bytes.
    if let Ok(imu) = cdr::decode_imu(data) {
        let again = cdr::decode_imu(&cdr::encode_imu(&imu)).expect("re-encoded IMU");
        assert_eq!(cdr::encode_imu(&again), cdr::encode_imu(&imu));
    }
    if let Ok(info) = cdr::decode_camera_info(data) {
        let bytes = cdr::encode_camera_info(&info);
        let again = cdr::decode_camera_info(&bytes).expect("re-encoded camera info");
        assert_eq!(cdr::encode_camera_info(&again), bytes);
    }
    if let Ok(meta) = cdr::decode_frame_metadata(data) {
        let bytes = cdr::encode_frame_metadata(&meta);
        let again = cdr::decode_frame_metadata(&bytes).expect("re-encoded metadata");
        assert_eq!(cdr::encode_frame_metadata(&again), bytes);
    }
    if let Ok(heading) = cdr::decode_heading(data) {
        let bytes = cdr::encode_heading(&heading);
        let again = cdr::decode_heading(&bytes).expect("re-encoded heading");
        assert_eq!(cdr::encode_heading(&again), bytes);
        let _ = heading.to_json();
    }
});
