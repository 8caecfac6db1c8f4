//! The wire structs as C sees them: `pinhole_header` is `share::FrameHeader` and
//! `pinhole_camera_model` is `share::CameraInfoWire`, field for field (notes/wire-format.md).
//! They are declared again here because cbindgen reads this crate only; the asserts below stop
//! the build if a field's offset or the size differs from the library's, and the C header
//! repeats the same numbers with `_Static_assert` (checked against `LAYOUT` by the tests).

use std::mem::{align_of, offset_of, size_of};

use pinhole_core::share::{CameraInfoWire, FrameHeader};

/// The header of one frame, exactly as the daemon wrote it into shared memory.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct pinhole_header {
    /// `PINHOLE_LAYOUT_VERSION` of the publisher.
    pub layout_version: u32,
    /// `PINHOLE_FORMAT_RGB8` (JPEG/PNG on the encoded streams).
    pub format: u32,
    /// Source frame counter; a jump of more than one means frames were dropped.
    pub sequence: u64,
    /// CLOCK_MONOTONIC (ns) at capture.
    pub capture_monotonic_ns: u64,
    /// Wall clock (ns since the Unix epoch) at capture.
    pub capture_wall_ns: u64,
    /// CLOCK_MONOTONIC (ns) when the daemon sent the frame.
    pub publish_monotonic_ns: u64,
    /// The recording's timestamp of this frame (ns); UINT64_MAX when there is none.
    pub recorded_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: u32,
    /// `PINHOLE_FLAG_*` bits.
    pub flags: u32,
    /// Exposure time (s); NaN when unknown.
    pub exposure_s: f32,
    /// Analogue gain; NaN when unknown.
    pub gain: f32,
    /// White-balance gains applied (R, G, B).
    pub wb_gains: [f32; 3],
    /// Written as 0.
    pub reserved: u32,
    /// The calibration the pixels were rectified with (0: not rectified).
    pub calibration_id: u64,
    /// fx, fy, cx, cy (pixels) valid for these pixels; all NaN when unknown.
    pub intrinsics: [f64; 4],
    /// The camera driver's frame counter; UINT64_MAX when the source has none (replay).
    pub driver_sequence: u64,
    /// Frames the driver dropped since its stream started.
    pub driver_dropped: u64,
    /// Frames the daemon's pipeline dropped since it started.
    pub pipeline_dropped: u64,
}

/// A camera model in ROS `sensor_msgs/CameraInfo` terms, exactly as the daemon publishes it.
/// All matrices row-major.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct pinhole_camera_model {
    /// `PINHOLE_LAYOUT_VERSION` of the publisher.
    pub layout_version: u32,
    /// Image size the model is for (pixels).
    pub width: u32,
    pub height: u32,
    /// Bytes of `model` used.
    pub model_len: u32,
    /// Distortion model name ("plumb_bob", "rational_polynomial", "equidistant"), UTF-8,
    /// `model_len` bytes, NUL-padded (no NUL when all 64 are used).
    pub model: [u8; 64],
    /// Coefficients of `d` used.
    pub d_len: u32,
    /// Written as 0.
    pub reserved: u32,
    /// Matches `pinhole_header.calibration_id` of frames rectified with this model.
    pub calibration_id: u64,
    /// Distortion coefficients, `d_len` of them, the rest 0.
    pub d: [f64; 16],
    /// Intrinsic matrix of the raw image.
    pub k: [f64; 9],
    /// Rectification rotation.
    pub r: [f64; 9],
    /// Projection matrix (3x4) of the rectified image.
    pub p: [f64; 12],
}

impl From<CameraInfoWire> for pinhole_camera_model {
    fn from(w: CameraInfoWire) -> Self {
        Self {
            layout_version: w.layout_version,
            width: w.width,
            height: w.height,
            model_len: w.model_len,
            model: w.model,
            d_len: w.d_len,
            reserved: w.reserved,
            calibration_id: w.calibration_id,
            d: w.d,
            k: w.k,
            r: w.r,
            p: w.p,
        }
    }
}

/// Same offset of each field in both structs, same size and alignment, at compile time.
macro_rules! same_layout {
    ($c:ty, $rust:ty, $($field:ident),+ $(,)?) => {
        const _: () = {
            assert!(size_of::<$c>() == size_of::<$rust>());
            assert!(align_of::<$c>() == align_of::<$rust>());
            $(assert!(offset_of!($c, $field) == offset_of!($rust, $field));)+
        };
    };
}

same_layout!(
    pinhole_header,
    FrameHeader,
    layout_version,
    format,
    sequence,
    capture_monotonic_ns,
    capture_wall_ns,
    publish_monotonic_ns,
    recorded_ns,
    width,
    height,
    stride,
    flags,
    exposure_s,
    gain,
    wb_gains,
    reserved,
    calibration_id,
    intrinsics,
    driver_sequence,
    driver_dropped,
    pipeline_dropped,
);

same_layout!(
    pinhole_camera_model,
    CameraInfoWire,
    layout_version,
    width,
    height,
    model_len,
    model,
    d_len,
    reserved,
    calibration_id,
    d,
    k,
    r,
    p,
);

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// (field, offset, size) of the frame header: the numbers notes/wire-format.md documents
    /// and include/pinhole.h asserts.
    pub(crate) const FRAME_HEADER: (usize, &[(&str, usize, usize)]) = (
        152,
        &[
            ("layout_version", 0, 4),
            ("format", 4, 4),
            ("sequence", 8, 8),
            ("capture_monotonic_ns", 16, 8),
            ("capture_wall_ns", 24, 8),
            ("publish_monotonic_ns", 32, 8),
            ("recorded_ns", 40, 8),
            ("width", 48, 4),
            ("height", 52, 4),
            ("stride", 56, 4),
            ("flags", 60, 4),
            ("exposure_s", 64, 4),
            ("gain", 68, 4),
            ("wb_gains", 72, 12),
            ("reserved", 84, 4),
            ("calibration_id", 88, 8),
            ("intrinsics", 96, 32),
            ("driver_sequence", 128, 8),
            ("driver_dropped", 136, 8),
            ("pipeline_dropped", 144, 8),
        ],
    );

    pub(crate) const CAMERA_MODEL: (usize, &[(&str, usize, usize)]) = (
        464,
        &[
            ("layout_version", 0, 4),
            ("width", 4, 4),
            ("height", 8, 4),
            ("model_len", 12, 4),
            ("model", 16, 64),
            ("d_len", 80, 4),
            ("reserved", 84, 4),
            ("calibration_id", 88, 8),
            ("d", 96, 128),
            ("k", 224, 72),
            ("r", 296, 72),
            ("p", 368, 96),
        ],
    );

    /// offset_of! / size_of of every field of the library's struct, by name.
    macro_rules! measured {
        ($t:ty, $($field:ident),+ $(,)?) => {{
            let zero = std::mem::MaybeUninit::<$t>::uninit();
            let base = zero.as_ptr();
            vec![$((
                stringify!($field),
                offset_of!($t, $field),
                {
                    // SAFETY: addr_of! on a field of an uninitialised value only computes an
                    // address; nothing is read. The size comes from the pointer's type.
                    let p = unsafe { std::ptr::addr_of!((*base).$field) };
                    size_of_pointee(p)
                },
            )),+]
        }};
    }

    fn size_of_pointee<T>(_: *const T) -> usize {
        size_of::<T>()
    }

    #[test]
    fn the_documented_numbers_are_the_library_structs() {
        let frame = measured!(
            FrameHeader,
            layout_version,
            format,
            sequence,
            capture_monotonic_ns,
            capture_wall_ns,
            publish_monotonic_ns,
            recorded_ns,
            width,
            height,
            stride,
            flags,
            exposure_s,
            gain,
            wb_gains,
            reserved,
            calibration_id,
            intrinsics,
            driver_sequence,
            driver_dropped,
            pipeline_dropped,
        );
        assert_eq!(frame, FRAME_HEADER.1);
        assert_eq!(size_of::<FrameHeader>(), FRAME_HEADER.0);
        let model = measured!(
            CameraInfoWire,
            layout_version,
            width,
            height,
            model_len,
            model,
            d_len,
            reserved,
            calibration_id,
            d,
            k,
            r,
            p,
        );
        assert_eq!(model, CAMERA_MODEL.1);
        assert_eq!(size_of::<CameraInfoWire>(), CAMERA_MODEL.0);
        // No padding: the fields tile the struct.
        for (size, fields) in [FRAME_HEADER, CAMERA_MODEL] {
            let mut end = 0;
            for &(name, offset, len) in fields {
                assert_eq!(offset, end, "{name} does not follow the field before it");
                end = offset + len;
            }
            assert_eq!(end, size);
        }
    }
}
