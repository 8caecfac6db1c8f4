//! The three sensor_msgs messages pinhole sends, in CDR (XCDR1, little-endian) as rmw_zenoh
//! carries them: the 4-byte encapsulation header `00 01 00 00`, then each field aligned to its
//! size counted from the end of that header.
//!
//! Hand-written rather than through a serde CDR crate because an image message is a few dozen
//! bytes of header before megabytes of pixels: the writers here produce only the part before
//! the pixels (`image_prefix`, `compressed_image_prefix`), and the pixels go on the wire
//! straight from the shared-memory frame, never copied into a message buffer. The tests
//! compare with bytes worked out by hand; `tools/ros2/test_ros2.py` reads what the daemon sends
//! with PyPI `rosbags`' own deserialiser.

use crate::share::CameraInfoMsg;

/// The encapsulation header: CDR, little-endian, no options.
pub const ENCAPSULATION: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `std_msgs/Header`: the stamp and the coordinate frame.
#[derive(Clone, Copy, Debug)]
pub struct Header<'a> {
    /// Nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    pub frame_id: &'a str,
}

/// Appends CDR fields to a buffer that starts with the encapsulation header.
struct Writer<'a> {
    out: &'a mut Vec<u8>,
    /// Where the header ends: alignment counts from here.
    origin: usize,
}

impl<'a> Writer<'a> {
    fn start(out: &'a mut Vec<u8>) -> Self {
        out.clear();
        out.extend_from_slice(&ENCAPSULATION);
        Writer {
            origin: out.len(),
            out,
        }
    }

    fn align(&mut self, n: usize) {
        let pad = (n - (self.out.len() - self.origin) % n) % n;
        self.out.resize(self.out.len() + pad, 0);
    }

    fn u8(&mut self, v: u8) {
        self.out.push(v);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// A CDR string: length including the terminating NUL, the bytes, the NUL.
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }

    fn header(&mut self, h: &Header) {
        // builtin_interfaces/Time: int32 sec, uint32 nanosec. A stamp past 2038 saturates
        // rather than wrapping to a date in 1901.
        let sec = (h.stamp_ns / 1_000_000_000).min(i32::MAX as u64) as i32;
        self.i32(sec);
        self.u32((h.stamp_ns % 1_000_000_000) as u32);
        self.string(h.frame_id);
    }

    /// The length of a `uint8[]` whose bytes follow.
    fn byte_sequence_len(&mut self, len: usize) {
        self.u32(len as u32);
    }
}

/// `sensor_msgs/Image` up to and including the length of `data`; the `data_len` pixel bytes
/// follow it directly (a `uint8[]` needs no further alignment).
pub fn image_prefix(
    out: &mut Vec<u8>,
    header: &Header,
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    data_len: usize,
) {
    let mut w = Writer::start(out);
    w.header(header);
    w.u32(height);
    w.u32(width);
    w.string(encoding);
    w.u8(0); // is_bigendian
    w.u32(step);
    w.byte_sequence_len(data_len);
}

/// `sensor_msgs/CompressedImage` up to and including the length of `data`.
pub fn compressed_image_prefix(out: &mut Vec<u8>, header: &Header, format: &str, data_len: usize) {
    let mut w = Writer::start(out);
    w.header(header);
    w.string(format);
    w.byte_sequence_len(data_len);
}

/// The whole `sensor_msgs/CameraInfo` for `info`, no binning and an empty region of interest
/// (the full image), as a camera that publishes what it rectified.
pub fn camera_info(out: &mut Vec<u8>, header: &Header, info: &CameraInfoMsg) {
    let mut w = Writer::start(out);
    w.header(header);
    w.u32(info.height);
    w.u32(info.width);
    w.string(&info.distortion_model);
    w.u32(info.d.len() as u32);
    for &v in &info.d {
        w.f64(v);
    }
    for &v in info.k.iter().chain(&info.r).chain(&info.p) {
        w.f64(v);
    }
    w.u32(0); // binning_x
    w.u32(0); // binning_y
    for _ in 0..4 {
        w.u32(0); // roi: x_offset, y_offset, height, width
    }
    w.u8(0); // roi.do_rectify
}

/// Bytes of a `sensor_msgs/Image` whose data is `data_len` long (for sizing buffers and
/// reports).
pub fn image_len(header: &Header, encoding: &str, data_len: usize) -> usize {
    let mut v = Vec::new();
    image_prefix(&mut v, header, 0, 0, encoding, 0, data_len);
    v.len() + data_len
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header<'static> {
        Header {
            stamp_ns: 1_700_000_000_250_000_000,
            frame_id: "cam",
        }
    }

    #[test]
    fn image_prefix_by_hand() {
        let mut out = Vec::new();
        image_prefix(&mut out, &header(), 4, 2, "rgb8", 12, 24);
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1_700_000_000i32.to_le_bytes()); // sec
        want.extend_from_slice(&250_000_000u32.to_le_bytes()); // nanosec
        want.extend_from_slice(&4u32.to_le_bytes()); // "cam\0"
        want.extend_from_slice(b"cam\0");
        want.extend_from_slice(&2u32.to_le_bytes()); // height at offset 16
        want.extend_from_slice(&4u32.to_le_bytes()); // width
        want.extend_from_slice(&5u32.to_le_bytes()); // "rgb8\0"
        want.extend_from_slice(b"rgb8\0");
        want.push(0); // is_bigendian, offset 33
        want.extend_from_slice(&[0, 0]); // pad to 36
        want.extend_from_slice(&12u32.to_le_bytes()); // step
        want.extend_from_slice(&24u32.to_le_bytes()); // data length
        assert_eq!(out, want);
        assert_eq!(image_len(&header(), "rgb8", 24), want.len() + 24);
    }

    #[test]
    fn compressed_prefix_by_hand() {
        let mut out = Vec::new();
        compressed_image_prefix(&mut out, &header(), "jpeg", 1000);
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1_700_000_000i32.to_le_bytes());
        want.extend_from_slice(&250_000_000u32.to_le_bytes());
        want.extend_from_slice(&4u32.to_le_bytes());
        want.extend_from_slice(b"cam\0");
        want.extend_from_slice(&5u32.to_le_bytes());
        want.extend_from_slice(b"jpeg\0");
        want.extend_from_slice(&[0, 0, 0]); // offset 25 to 28
        want.extend_from_slice(&1000u32.to_le_bytes());
        assert_eq!(out, want);
    }

    #[test]
    fn camera_info_aligns_doubles_to_eight() {
        let info = CameraInfoMsg {
            width: 640,
            height: 480,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.05],
            k: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                500.0, 0.0, 320.0, 0.0, 0.0, 500.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            calibration_id: 1,
        };
        let mut out = Vec::new();
        camera_info(&mut out, &header(), &info);
        // The header is 16 bytes (stamp 8, "cam\0" 4 + 4): height, width (24), "plumb_bob\0"
        // (28 + 10 = 38), pad to 40, d's length (44), pad to 48 for the first double.
        let body = &out[4..];
        assert_eq!(&body[16..20], &480u32.to_le_bytes());
        assert_eq!(&body[24..28], &10u32.to_le_bytes());
        assert_eq!(&body[28..38], b"plumb_bob\0");
        assert_eq!(&body[38..40], &[0, 0]);
        assert_eq!(&body[40..44], &5u32.to_le_bytes());
        assert_eq!(&body[44..48], &[0, 0, 0, 0]);
        assert_eq!(&body[48..56], &0.1f64.to_le_bytes());
        // 5 + 9 + 9 + 12 doubles, then binning (2) and roi (4) u32s and do_rectify.
        let doubles_end = 48 + 35 * 8;
        assert_eq!(&body[doubles_end - 8..doubles_end], &0.0f64.to_le_bytes());
        assert_eq!(body.len(), doubles_end + 6 * 4 + 1);
    }

    #[test]
    fn doubles_pad_to_eight_after_an_odd_header() {
        let info = CameraInfoMsg {
            width: 8,
            height: 6,
            distortion_model: "x".into(),
            d: vec![0.5],
            k: [1.0; 9],
            r: [2.0; 9],
            p: [3.0; 12],
            calibration_id: 0,
        };
        let h = Header {
            stamp_ns: 0,
            frame_id: "ab",
        };
        let mut out = Vec::new();
        camera_info(&mut out, &h, &info);
        let body = &out[4..];
        // The header ends at 8 + 4 + 3 = 15, padded to 16: height, width (24), "x\0" (28 + 2
        // = 30), pad to 32, d's length (36), pad to 40 for the first double.
        assert_eq!(&body[16..20], &6u32.to_le_bytes());
        assert_eq!(&body[24..28], &2u32.to_le_bytes());
        assert_eq!(&body[32..36], &1u32.to_le_bytes());
        assert_eq!(&body[36..40], &[0, 0, 0, 0]);
        assert_eq!(&body[40..48], &0.5f64.to_le_bytes());
        assert_eq!(&body[48..56], &1.0f64.to_le_bytes());
    }
}
