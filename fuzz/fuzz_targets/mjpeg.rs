//! The MJPEG path on arbitrary frames: the marker scan, the Annex K table insertion and
//! zune-jpeg's decode, for a stream size taken from the input (small, so that size mismatches
//! and real decodes both happen). Anything but a clean `Result` is a bug.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pinhole::isp::mjpeg::MjpegDecoder;

fuzz_target!(|data: &[u8]| {
    if data.len() < 2 {
        return;
    }
    // The stream's size: the first two bytes, or (when they are 0) the frame's own SOF size so
    // that seeds decode fully; at most 255x255.
    let (w, h, frame) = (usize::from(data[0]), usize::from(data[1]), &data[2..]);
    let (w, h) = if w == 0 || h == 0 {
        sof_size(frame).unwrap_or((1, 1))
    } else {
        (w, h)
    };
    if w == 0 || h == 0 || w > 1024 || h > 1024 {
        return;
    }
    let mut out = vec![0u8; w * h * 3];
    let mut dec = MjpegDecoder::new();
    let _ = dec.decode_into(frame, w, h, &mut out);
    // The decoder is reused for a stream's frames: a second frame after any first one.
    let _ = dec.decode_into(frame, w, h, &mut out);
});

/// The size in the first SOF0/1/2 segment, found by a plain search (not the code under test).
fn sof_size(d: &[u8]) -> Option<(usize, usize)> {
    let at = d
        .windows(2)
        .position(|m| m[0] == 0xFF && matches!(m[1], 0xC0..=0xC2))?;
    let f = d.get(at + 5..at + 9)?;
    Some((
        usize::from(u16::from_be_bytes([f[2], f[3]])),
        usize::from(u16::from_be_bytes([f[0], f[1]])),
    ))
}
