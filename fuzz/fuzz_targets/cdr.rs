//! ROS 2 CDR messages (`sensor_msgs/msg/Image`, `sensor_msgs/msg/Imu`): decoding never panics,
//! and what decodes encodes back to a message that decodes the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::recording::cdr;

fuzz_target!(|data: &[u8]| {
    if let Ok(img) = cdr::decode_image(data) {
        let again = cdr::decode_image(&cdr::encode_image(&img)).expect("re-encoded image");
        assert_eq!(again, img);
    }
    let _ = cdr::decode_image_owned(data.to_vec());
    if let Ok(imu) = cdr::decode_imu(data) {
        let again = cdr::decode_imu(&cdr::encode_imu(&imu)).expect("re-encoded IMU");
        // NaN never compares equal: compare the bytes.
        assert_eq!(cdr::encode_imu(&again), cdr::encode_imu(&imu));
    }
});
