//! What a subscriber does with a sample from a hostile publisher: the `FrameHeader` and the
//! `CameraInfoWire` are arbitrary bytes (any bit pattern is a valid value of these plain-data
//! structs), the payload is the rest of the input. Whatever the header says, a header the
//! subscriber accepts must describe pixels that lie inside the payload it came with.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pinhole::share::{
    CameraInfoWire, FrameHeader, FORMAT_JPEG, FORMAT_PNG, LAYOUT_VERSION, MAX_DISTORTION_COEFFS,
    MAX_MODEL_NAME,
};

/// A plain-data struct from the first bytes of `data`, or `None` when there are too few.
fn read<T: Copy>(data: &[u8]) -> Option<T> {
    if data.len() < std::mem::size_of::<T>() {
        return None;
    }
    // SAFETY: only called for FrameHeader and CameraInfoWire, `#[repr(C)]` structs of integers,
    // floats and byte arrays without padding, for which every bit pattern is a valid value;
    // the length is checked above and the read is unaligned.
    Some(unsafe { std::ptr::read_unaligned(data.as_ptr().cast::<T>()) })
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, data)) = data.split_first() else {
        return;
    };
    if which & 1 == 0 {
        frame(data);
    } else {
        camera_info(data);
    }
});

fn frame(data: &[u8]) {
    let Some(mut header) = read::<FrameHeader>(data) else {
        return;
    };
    let payload = &data[std::mem::size_of::<FrameHeader>()..];
    // The version check comes first in the subscriber; most inputs should get past it.
    header.layout_version = LAYOUT_VERSION;
    if header.validate(payload.len()).is_ok() {
        let (w, h, stride) = (
            u128::from(header.width),
            u128::from(header.height),
            u128::from(header.stride),
        );
        assert!(w > 0 && h > 0, "accepted an empty {w}x{h} frame");
        let row = w * 3;
        assert!(
            stride >= row,
            "accepted rows {stride} apart for {row}-byte rows"
        );
        let end = (h - 1) * stride + row;
        assert!(
            end <= payload.len() as u128,
            "accepted {w}x{h} stride {stride} (pixels up to byte {end}) in a {}-byte payload",
            payload.len()
        );
        // What `Frame::image` does with it (it expects this to succeed).
        let img = image::ImageBuffer::<image::Rgb<u8>, &[u8]>::from_raw(
            header.width,
            header.height,
            payload,
        )
        .expect("an accepted header fits an image view");
        let _ = img.get_pixel(header.width - 1, header.height - 1);
    }
    for format in [FORMAT_JPEG, FORMAT_PNG] {
        if header.validate_encoded(format, payload.len()).is_ok() {
            assert!(!payload.is_empty(), "accepted an empty encoded frame");
        }
    }
}

fn camera_info(data: &[u8]) {
    let Some(wire) = read::<CameraInfoWire>(data) else {
        return;
    };
    if let Ok(msg) = wire.to_msg() {
        assert!(msg.d.len() <= MAX_DISTORTION_COEFFS);
        assert!(msg.distortion_model.len() <= MAX_MODEL_NAME);
        let back = CameraInfoWire::from_msg(&msg).expect("an accepted camera_info writes back");
        assert_eq!((back.model_len, back.d_len), (wire.model_len, wire.d_len));
    }
}
