//! What travels next to the pixels, as `#[repr(C)]` plain data so that a subscriber built from a
//! different compiler (or a C++ reader of the same segment) sees the same bytes.
//!
//! Field order is chosen so that `repr(C)` inserts no padding: every byte of the header is
//! written by the publisher, so a reader never sees stale or uninitialised padding, and the
//! layout is the same on every 64-bit target. Optional values use sentinels (NaN, `u64::MAX`)
//! instead of Rust enums, whose layout is not a stable wire format.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{Error, Result};

/// Version of the header and camera-info layouts. Bump on any change to either struct; the
/// subscriber refuses to read a service published with another version.
pub const LAYOUT_VERSION: u32 = 2;

/// Pixel format code for 8-bit R, G, B interleaved (equals the daemon's `PixelFormat::Rgb8`).
pub const FORMAT_RGB8: u32 = 1;

/// Format code of a JPEG-encoded frame (on `pinhole/<camera>/jpeg`).
pub const FORMAT_JPEG: u32 = 2;
/// Format code of a PNG-encoded frame (on `pinhole/<camera>/png`).
pub const FORMAT_PNG: u32 = 3;
/// Format code of an H.264 access unit (on `pinhole/<camera>/h264`): Annex B byte stream, one
/// frame per sample, SPS and PPS in front of every IDR, no B-frames (decode order is display
/// order), colour BT.601 limited range (signalled in the SPS's VUI).
pub const FORMAT_H264: u32 = 4;

/// `FrameHeader::flags`: the first frame after the camera came back (it vanished or failed);
/// the gap in `sequence` before it is the time it was away.
pub const FLAG_RESUMED: u32 = 1;

/// Bytes per pixel of a format code, `None` for codes this library does not know (and for
/// encoded formats, which have no fixed size per pixel).
pub fn bytes_per_pixel(format: u32) -> Option<usize> {
    match format {
        FORMAT_RGB8 => Some(3),
        _ => None,
    }
}

/// Header of one frame sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pinhole::FrameHeaderV2")]
pub struct FrameHeader {
    /// `LAYOUT_VERSION` of the publisher.
    pub layout_version: u32,
    /// Pixel format code (`FORMAT_RGB8`).
    pub format: u32,
    /// Source frame counter; a jump of more than one means frames were dropped.
    pub sequence: u64,
    /// CLOCK_MONOTONIC (ns) at capture.
    pub capture_monotonic_ns: u64,
    /// Wall clock (ns since the Unix epoch) at capture.
    pub capture_wall_ns: u64,
    /// CLOCK_MONOTONIC (ns) when the publisher sent the sample.
    pub publish_monotonic_ns: u64,
    /// Timestamp the recording gives for this frame; `u64::MAX` when there is none.
    pub recorded_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Exposure time in seconds; NaN when unknown.
    pub exposure_s: f32,
    /// Analogue gain; NaN when unknown.
    pub gain: f32,
    /// White-balance gains applied (R, G, B).
    pub wb_gains: [f32; 3],
    /// Keeps `calibration_id` 8-byte aligned without implicit padding; written as 0, except
    /// on `FORMAT_H264` samples: the stream's access-unit number (wrapping), so that a reader
    /// tells a unit it missed (the references after it are broken until the next IDR) from a
    /// raw frame the encoder skipped (the stream is intact; `sequence` jumps).
    pub reserved: u32,
    /// Calibration the pixels were rectified with (0 = not rectified).
    pub calibration_id: u64,
    /// fx, fy, cx, cy valid for these pixels; all NaN when unknown.
    pub intrinsics: [f64; 4],
    /// The camera driver's frame counter; `u64::MAX` when the source has none (replay).
    pub driver_sequence: u64,
    /// Frames the driver dropped since its stream started (jumps in `driver_sequence`).
    pub driver_dropped: u64,
    /// Frames the daemon's pipeline dropped since it started (it fell behind a live camera).
    pub pipeline_dropped: u64,
}

impl Default for FrameHeader {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            format: FORMAT_RGB8,
            sequence: 0,
            capture_monotonic_ns: 0,
            capture_wall_ns: 0,
            publish_monotonic_ns: 0,
            recorded_ns: u64::MAX,
            width: 0,
            height: 0,
            stride: 0,
            flags: 0,
            exposure_s: f32::NAN,
            gain: f32::NAN,
            wb_gains: [1.0; 3],
            reserved: 0,
            calibration_id: 0,
            intrinsics: [f64::NAN; 4],
            driver_sequence: u64::MAX,
            driver_dropped: 0,
            pipeline_dropped: 0,
        }
    }
}

impl FrameHeader {
    pub fn exposure(&self) -> Option<f32> {
        (!self.exposure_s.is_nan()).then_some(self.exposure_s)
    }

    pub fn analog_gain(&self) -> Option<f32> {
        (!self.gain.is_nan()).then_some(self.gain)
    }

    pub fn driver_frame(&self) -> Option<u64> {
        (self.driver_sequence != u64::MAX).then_some(self.driver_sequence)
    }

    pub fn recorded(&self) -> Option<u64> {
        (self.recorded_ns != u64::MAX).then_some(self.recorded_ns)
    }

    pub fn rectified_intrinsics(&self) -> Option<[f64; 4]> {
        (!self.intrinsics.iter().any(|v| v.is_nan())).then_some(self.intrinsics)
    }

    /// Bytes of pixel data this header describes (`stride * height`).
    pub fn frame_bytes(&self) -> usize {
        self.stride as usize * self.height as usize
    }

    /// Checks the header of an encoded frame (`FORMAT_JPEG`, `FORMAT_PNG`, `FORMAT_H264`): the code, a
    /// non-empty payload, stride 0 (rows do not exist in the payload).
    pub fn validate_encoded(&self, format: u32, payload_len: usize) -> Result<()> {
        if self.format != format {
            return Err(Error::Share(format!(
                "frame {}: format code {} on a stream of code {format}",
                self.sequence, self.format
            )));
        }
        if payload_len == 0 || self.stride != 0 || self.width == 0 || self.height == 0 {
            return Err(Error::Share(format!(
                "frame {}: encoded frame of {payload_len} bytes, {}x{} stride {}: malformed",
                self.sequence, self.width, self.height, self.stride
            )));
        }
        Ok(())
    }

    /// Checks that the header describes a frame of exactly `payload_len` packed bytes in a
    /// format this library knows. Both sides run it: the publisher before sending, the
    /// subscriber before handing out an image view.
    pub fn validate(&self, payload_len: usize) -> Result<()> {
        let bpp = bytes_per_pixel(self.format).ok_or_else(|| {
            Error::Share(format!(
                "frame {}: unknown pixel format code {}",
                self.sequence, self.format
            ))
        })?;
        if self.width == 0 || self.height == 0 {
            return Err(Error::Share(format!(
                "frame {}: empty {}x{} frame",
                self.sequence, self.width, self.height
            )));
        }
        let packed = self.width as usize * bpp;
        if self.stride as usize != packed {
            return Err(Error::Share(format!(
                "frame {}: row stride {} is not width {} x {bpp} bytes; only packed rows are shared",
                self.sequence, self.stride, self.width
            )));
        }
        if self.frame_bytes() != payload_len {
            return Err(Error::Share(format!(
                "frame {}: {}x{} at stride {} needs {} bytes, the sample holds {payload_len}",
                self.sequence,
                self.width,
                self.height,
                self.stride,
                self.frame_bytes()
            )));
        }
        Ok(())
    }
}

/// Frames missed between the previous sequence number a subscriber saw and `sequence`, and
/// `sequence` remembered as the previous one. The first frame, or a source that restarted its
/// count, is no gap.
pub(crate) fn sequence_gap(last: &mut Option<u64>, sequence: u64) -> u64 {
    let gap = match *last {
        Some(prev) if sequence > prev => sequence - prev - 1,
        _ => 0,
    };
    *last = Some(sequence);
    gap
}

/// Longest distortion vector carried (OpenCV's rational + thin prism + tilted model has 14).
pub const MAX_DISTORTION_COEFFS: usize = 16;
/// Longest distortion model name, in bytes.
pub const MAX_MODEL_NAME: usize = 64;

/// Camera model in ROS `sensor_msgs/CameraInfo` terms: K is the intrinsic matrix of the raw
/// image, D its distortion, R the rectification rotation, P the projection matrix of the
/// rectified image (all row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfoMsg {
    pub width: u32,
    pub height: u32,
    /// "plumb_bob", "rational_polynomial", "equidistant", ...
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    /// Matches `FrameHeader::calibration_id` of the frames rectified with this model.
    pub calibration_id: u64,
}

/// Fixed-size form of `CameraInfoMsg` for the camera_info service.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("pinhole::CameraInfoV1")]
pub struct CameraInfoWire {
    pub layout_version: u32,
    pub width: u32,
    pub height: u32,
    pub model_len: u32,
    pub model: [u8; MAX_MODEL_NAME],
    pub d_len: u32,
    pub reserved: u32,
    pub calibration_id: u64,
    pub d: [f64; MAX_DISTORTION_COEFFS],
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
}

impl Default for CameraInfoWire {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            width: 0,
            height: 0,
            model_len: 0,
            model: [0; MAX_MODEL_NAME],
            d_len: 0,
            reserved: 0,
            calibration_id: 0,
            d: [0.0; MAX_DISTORTION_COEFFS],
            k: [0.0; 9],
            r: [0.0; 9],
            p: [0.0; 12],
        }
    }
}

impl CameraInfoWire {
    pub fn from_msg(msg: &CameraInfoMsg) -> Result<Self> {
        let name = msg.distortion_model.as_bytes();
        if name.len() > MAX_MODEL_NAME {
            return Err(Error::Invalid(format!(
                "camera_info: distortion model name `{}` is {} bytes, at most {MAX_MODEL_NAME} fit",
                msg.distortion_model,
                name.len()
            )));
        }
        if msg.d.len() > MAX_DISTORTION_COEFFS {
            return Err(Error::Invalid(format!(
                "camera_info: {} distortion coefficients, at most {MAX_DISTORTION_COEFFS} fit",
                msg.d.len()
            )));
        }
        let mut wire = Self {
            width: msg.width,
            height: msg.height,
            model_len: name.len() as u32,
            d_len: msg.d.len() as u32,
            calibration_id: msg.calibration_id,
            k: msg.k,
            r: msg.r,
            p: msg.p,
            ..Self::default()
        };
        wire.model[..name.len()].copy_from_slice(name);
        wire.d[..msg.d.len()].copy_from_slice(&msg.d);
        Ok(wire)
    }

    pub fn to_msg(&self) -> Result<CameraInfoMsg> {
        let model_len = self.model_len as usize;
        let d_len = self.d_len as usize;
        if model_len > MAX_MODEL_NAME || d_len > MAX_DISTORTION_COEFFS {
            return Err(Error::Share(format!(
                "camera_info: corrupt lengths (model {model_len}, D {d_len})"
            )));
        }
        let distortion_model = std::str::from_utf8(&self.model[..model_len])
            .map_err(|_| Error::Share("camera_info: distortion model name is not UTF-8".into()))?
            .to_owned();
        Ok(CameraInfoMsg {
            width: self.width,
            height: self.height,
            distortion_model,
            d: self.d[..d_len].to_vec(),
            k: self.k,
            r: self.r,
            p: self.p,
            calibration_id: self.calibration_id,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_has_no_padding() {
        // 2 x u32, 5 x u64, 4 x u32, 2 x f32, 3 x f32, u32, u64, 4 x f64, 3 x u64
        let fields = 2 * 4 + 5 * 8 + 4 * 4 + 2 * 4 + 3 * 4 + 4 + 8 + 4 * 8 + 3 * 8;
        assert_eq!(std::mem::size_of::<FrameHeader>(), fields);
        assert_eq!(std::mem::align_of::<FrameHeader>(), 8);
        let wire = 4 * 4 + MAX_MODEL_NAME + 2 * 4 + 8 + (MAX_DISTORTION_COEFFS + 9 + 9 + 12) * 8;
        assert_eq!(std::mem::size_of::<CameraInfoWire>(), wire);
    }

    #[test]
    fn empty_frames_are_refused() {
        // A hostile publisher's 0-wide frame with any height: 0 bytes match 0 x height.
        for (width, height) in [(0, 1 << 30), (4, 0), (0, 0)] {
            let h = FrameHeader {
                width,
                height,
                stride: width * 3,
                ..FrameHeader::default()
            };
            assert!(h.validate(0).is_err(), "{width}x{height}");
        }
        let ok = FrameHeader {
            width: 4,
            height: 2,
            stride: 12,
            ..FrameHeader::default()
        };
        assert!(ok.validate(24).is_ok());
    }

    #[test]
    fn optional_fields_round_trip() {
        let mut h = FrameHeader::default();
        assert_eq!(h.exposure(), None);
        assert_eq!(h.analog_gain(), None);
        assert_eq!(h.recorded(), None);
        assert_eq!(h.driver_frame(), None);
        assert_eq!(h.rectified_intrinsics(), None);
        h.exposure_s = 0.01;
        h.gain = 2.0;
        h.recorded_ns = 0;
        h.intrinsics = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(h.exposure(), Some(0.01));
        assert_eq!(h.analog_gain(), Some(2.0));
        assert_eq!(h.recorded(), Some(0));
        assert_eq!(h.rectified_intrinsics(), Some([1.0, 2.0, 3.0, 4.0]));
    }

    #[test]
    fn validate_rejects_inconsistent_sizes() {
        let h = FrameHeader {
            width: 4,
            height: 2,
            stride: 12,
            ..FrameHeader::default()
        };
        assert!(h.validate(24).is_ok());
        assert!(h.validate(23).is_err());
        assert!(FrameHeader { stride: 16, ..h }.validate(32).is_err());
        assert!(FrameHeader { format: 9, ..h }.validate(24).is_err());
    }

    #[test]
    fn camera_info_round_trip_and_limits() {
        let msg = CameraInfoMsg {
            width: 640,
            height: 480,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.001, 0.002, 0.05],
            k: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                480.0, 0.0, 318.0, 0.0, 0.0, 480.0, 242.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            calibration_id: 0xdead_beef,
        };
        let wire = CameraInfoWire::from_msg(&msg).unwrap();
        assert_eq!(wire.to_msg().unwrap(), msg);

        let long = CameraInfoMsg {
            d: vec![0.0; MAX_DISTORTION_COEFFS + 1],
            ..msg.clone()
        };
        assert!(CameraInfoWire::from_msg(&long).is_err());
        let name = CameraInfoMsg {
            distortion_model: "x".repeat(MAX_MODEL_NAME + 1),
            ..msg
        };
        assert!(CameraInfoWire::from_msg(&name).is_err());

        let corrupt = CameraInfoWire { d_len: 99, ..wire };
        assert!(corrupt.to_msg().is_err());
    }
}
