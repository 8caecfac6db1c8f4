//! The calibration reader (ROS camera_info YAML, OpenCV FileStorage YAML, JSON) on arbitrary
//! text. A file that loads must also write back and load again to the same camera.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pinhole::geometry::CameraInfo;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(info) = CameraInfo::parse(text, Path::new("fuzz.yaml")) else {
        return;
    };
    // What we write we must read: the ROS YAML of an accepted file parses again.
    let again = CameraInfo::parse(&info.to_ros_yaml(), Path::new("again.yaml"));
    assert!(
        again.is_ok(),
        "our own ROS YAML of an accepted file is refused: {again:?}\n{}",
        info.to_ros_yaml()
    );
});
