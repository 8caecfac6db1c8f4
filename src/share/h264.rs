//! H.264 for the encoded stream `pinhole/<camera>/h264`: the RGB8 → YUV 4:2:0 conversion, the
//! openh264 encoder behind the `h264` build feature, and the Annex B helpers a reader needs
//! (which NAL units an access unit holds, whether it starts a decodable stream).
//!
//! Colour: BT.601 limited range (Y 16..=235, Cb/Cr 16..=240), signalled in the SPS's VUI, so a
//! decoder that ignores the VUI (most default to BT.601 for SD-less streams) still gets it
//! right. Chroma is the mean of each 2x2 block (centred siting, as MPEG-2/H.264 decoders that
//! upsample bilinearly expect closely enough).

use crate::config::H264Complexity;

/// The encoder's settings, from `[output]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct H264Options {
    /// Frames from one IDR to the next.
    pub keyframe_interval: u32,
    pub bitrate_kbps: u32,
    /// Frames per second the bitrate is spread over.
    pub frame_rate: f64,
    pub complexity: H264Complexity,
}

impl Default for H264Options {
    fn default() -> Self {
        Self {
            keyframe_interval: 30,
            bitrate_kbps: 8000,
            frame_rate: 30.0,
            complexity: H264Complexity::Low,
        }
    }
}

/// NAL unit type of an IDR slice.
pub const NAL_IDR: u8 = 5;
/// NAL unit type of a sequence parameter set.
pub const NAL_SPS: u8 = 7;
/// NAL unit type of a picture parameter set.
pub const NAL_PPS: u8 = 8;

/// The NAL unit types of an Annex B byte stream, in order (the low five bits of the byte after
/// each `00 00 01` start code; a four-byte start code is the same with a leading zero).
pub fn nal_types(au: &[u8]) -> impl Iterator<Item = u8> + '_ {
    let mut i = 0;
    std::iter::from_fn(move || {
        while i + 3 < au.len() {
            if au[i] == 0 && au[i + 1] == 0 && au[i + 2] == 1 {
                let t = au[i + 3] & 0x1f;
                i += 4;
                return Some(t);
            }
            i += 1;
        }
        None
    })
}

/// An access unit a decoder can start at: an IDR slice with SPS and PPS before it.
pub fn starts_stream(au: &[u8]) -> bool {
    let (mut sps, mut pps) = (false, false);
    for t in nal_types(au) {
        match t {
            NAL_SPS => sps = true,
            NAL_PPS => pps = true,
            NAL_IDR => return sps && pps,
            _ => {}
        }
    }
    false
}

// BT.601 limited-range coefficients scaled by 2^14 (rounded so that each chroma row sums to 0
// and the luma row to 219/255 of full scale, so grey stays exactly grey).
const YR: i32 = 4207;
const YG: i32 = 8260;
const YB: i32 = 1604;
const UR: i32 = -2428;
const UG: i32 = -4768;
const UB: i32 = 7196;
const VR: i32 = 7196;
const VG: i32 = -6026;
const VB: i32 = -1170;

/// Converts packed RGB8 (`width * 3` bytes a row) to I420 planes: `y` is `width * height`,
/// `u` and `v` are `(width / 2) * (height / 2)`. Width and height must be even (checked by the
/// caller once per stream; odd sizes are refused there rather than cropped here).
pub fn rgb_to_i420(
    rgb: &[u8],
    width: usize,
    height: usize,
    y: &mut [u8],
    u: &mut [u8],
    v: &mut [u8],
) {
    let cw = width / 2;
    debug_assert!(width.is_multiple_of(2) && height.is_multiple_of(2));
    debug_assert!(rgb.len() >= width * height * 3 && y.len() >= width * height);
    debug_assert!(u.len() >= cw * (height / 2) && v.len() >= cw * (height / 2));
    let luma = |r: i32, g: i32, b: i32| (((YR * r + YG * g + YB * b + (1 << 13)) >> 14) + 16) as u8;
    for cy in 0..height / 2 {
        let top = &rgb[2 * cy * width * 3..][..width * 3];
        let bottom = &rgb[(2 * cy + 1) * width * 3..][..width * 3];
        let (y0, y1) = y[2 * cy * width..][..2 * width].split_at_mut(width);
        let u_row = &mut u[cy * cw..][..cw];
        let v_row = &mut v[cy * cw..][..cw];
        for cx in 0..cw {
            let (mut sr, mut sg, mut sb) = (0i32, 0i32, 0i32);
            for (row, out) in [(top, &mut *y0), (bottom, &mut *y1)] {
                for k in 0..2 {
                    let p = &row[(2 * cx + k) * 3..][..3];
                    let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
                    out[2 * cx + k] = luma(r, g, b);
                    sr += r;
                    sg += g;
                    sb += b;
                }
            }
            // Sums of four pixels: 2^14 scale times 4 is a shift by 16.
            u_row[cx] = (((UR * sr + UG * sg + UB * sb + (1 << 15)) >> 16) + 128) as u8;
            v_row[cx] = (((VR * sr + VG * sg + VB * sb + (1 << 15)) >> 16) + 128) as u8;
        }
    }
}

#[cfg(feature = "h264")]
pub use encoder::H264Encoder;

#[cfg(feature = "h264")]
mod encoder {
    use openh264::encoder::{
        BitRate, Complexity, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod,
        RateControlMode, UsageType, VuiConfig,
    };
    use openh264::formats::YUVSlices;
    use openh264::OpenH264API;

    use super::{rgb_to_i420, H264Options};
    use crate::config::H264Complexity;
    use crate::error::{Error, Result};

    /// Largest frame side openh264 encodes (its level 5.2 limit).
    const MAX_SIDE: u32 = 3840;

    /// One stream's encoder with its reusable YUV planes (no allocation per frame).
    pub struct H264Encoder {
        enc: Encoder,
        y: Vec<u8>,
        u: Vec<u8>,
        v: Vec<u8>,
        width: usize,
        height: usize,
    }

    fn err(e: impl std::fmt::Display) -> Error {
        Error::Invalid(format!("H.264 encoder: {e}"))
    }

    impl H264Encoder {
        pub fn new(width: u32, height: u32, opts: &H264Options) -> Result<Self> {
            if width == 0 || height == 0 || !width.is_multiple_of(2) || !height.is_multiple_of(2) {
                return Err(Error::Invalid(format!(
                    "H.264 needs an even, non-zero width and height (4:2:0), not {width}x{height}"
                )));
            }
            if width.max(height) > MAX_SIDE || width.min(height) > 2160 {
                return Err(Error::Invalid(format!(
                    "H.264: {width}x{height} is larger than openh264 encodes (3840x2160)"
                )));
            }
            let complexity = match opts.complexity {
                H264Complexity::Low => Complexity::Low,
                H264Complexity::Medium => Complexity::Medium,
                H264Complexity::High => Complexity::High,
            };
            let config = EncoderConfig::new()
                .usage_type(UsageType::CameraVideoRealTime)
                .rate_control_mode(RateControlMode::Bitrate)
                .bitrate(BitRate::from_bps(opts.bitrate_kbps.saturating_mul(1000)))
                .max_frame_rate(FrameRate::from_hz(opts.frame_rate as f32))
                // Every frame gets an access unit: a skipped frame would leave a sample whose
                // header names a frame that is not in the stream.
                .skip_frames(false)
                // IDRs are ours alone (interval and new subscribers): no periodic intra frames
                // of openh264's own, no scene-change IDRs that would shift the cadence.
                .intra_frame_period(IntraFramePeriod::from_num_frames(0))
                .scene_change_detect(false)
                // One thread: the crate configures one slice per frame, which leaves
                // openh264's threads nothing to share (measured: 2 threads, same rate).
                .num_threads(1)
                .complexity(complexity)
                .vui(VuiConfig::bt601());
            let enc = Encoder::with_api_config(OpenH264API::from_source(), config).map_err(err)?;
            let (w, h) = (width as usize, height as usize);
            Ok(Self {
                enc,
                y: vec![0; w * h],
                u: vec![0; (w / 2) * (h / 2)],
                v: vec![0; (w / 2) * (h / 2)],
                width: w,
                height: h,
            })
        }

        pub fn size(&self) -> (u32, u32) {
            (self.width as u32, self.height as u32)
        }

        /// Encodes one packed RGB8 frame into `out` (cleared first) as one Annex B access
        /// unit; an IDR (with SPS and PPS) when `force_idr` or the first frame. Returns whether
        /// it is an IDR.
        pub fn encode(&mut self, rgb: &[u8], force_idr: bool, out: &mut Vec<u8>) -> Result<bool> {
            let (w, h) = (self.width, self.height);
            if rgb.len() < w * h * 3 {
                return Err(Error::Invalid(format!(
                    "H.264: a {w}x{h} frame of {} bytes",
                    rgb.len()
                )));
            }
            rgb_to_i420(rgb, w, h, &mut self.y, &mut self.u, &mut self.v);
            if force_idr {
                self.enc.force_intra_frame();
            }
            let yuv = YUVSlices::new((&self.y, &self.u, &self.v), (w, h), (w, w / 2, w / 2));
            let bs = self.enc.encode(&yuv).map_err(err)?;
            out.clear();
            bs.write_vec(out);
            if out.is_empty() || bs.frame_type() == FrameType::Skip {
                return Err(Error::Invalid("H.264: the encoder skipped a frame".into()));
            }
            Ok(bs.frame_type() == FrameType::IDR)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nal_types_and_stream_start() {
        let au = [
            0, 0, 0, 1, 0x67, 1, 2, 0, 0, 1, 0x68, 3, 0, 0, 0, 1, 0x65, 9, 9,
        ];
        assert_eq!(nal_types(&au).collect::<Vec<_>>(), vec![7, 8, 5]);
        assert!(starts_stream(&au));
        let p = [0, 0, 0, 1, 0x41, 1, 2, 3];
        assert!(!starts_stream(&p));
        assert!(!starts_stream(&[]));
        assert!(!starts_stream(&[0, 0, 1]));
        // An IDR without parameter sets in front cannot start a stream.
        assert!(!starts_stream(&[0, 0, 1, 0x65, 1]));
    }

    /// The integer conversion against the BT.601 limited-range formulas in floating point.
    #[test]
    fn i420_matches_bt601_limited() {
        let (w, h) = (6usize, 4usize);
        let rgb: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i * 73 + 11) % 256) as u8)
            .collect();
        let (mut y, mut u, mut v) = (vec![0; w * h], vec![0; 6], vec![0; 6]);
        rgb_to_i420(&rgb, w, h, &mut y, &mut u, &mut v);
        let px = |x: usize, yy: usize| {
            let p = &rgb[(yy * w + x) * 3..][..3];
            (p[0] as f64, p[1] as f64, p[2] as f64)
        };
        for yy in 0..h {
            for x in 0..w {
                let (r, g, b) = px(x, yy);
                let want = 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
                assert!((y[yy * w + x] as f64 - want).abs() <= 0.51, "Y at {x},{yy}");
            }
        }
        for cy in 0..h / 2 {
            for cx in 0..w / 2 {
                let (mut r, mut g, mut b) = (0.0, 0.0, 0.0);
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let p = px(2 * cx + dx, 2 * cy + dy);
                    r += p.0 / 4.0;
                    g += p.1 / 4.0;
                    b += p.2 / 4.0;
                }
                let cb = 128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
                let cr = 128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
                assert!(
                    (u[cy * 3 + cx] as f64 - cb).abs() <= 0.51,
                    "Cb at {cx},{cy}"
                );
                assert!(
                    (v[cy * 3 + cx] as f64 - cr).abs() <= 0.51,
                    "Cr at {cx},{cy}"
                );
            }
        }
        // Black, white and grey stay on the neutral axis.
        for (c, want_y) in [(0u8, 16u8), (255, 235), (128, 126)] {
            let rgb = vec![c; 2 * 2 * 3];
            let (mut y, mut u, mut v) = (vec![0; 4], vec![0; 1], vec![0; 1]);
            rgb_to_i420(&rgb, 2, 2, &mut y, &mut u, &mut v);
            assert_eq!((y[0], u[0], v[0]), (want_y, 128, 128));
        }
    }

    #[cfg(feature = "h264")]
    #[test]
    fn encoder_idr_then_p_and_forced_idr() {
        let (w, h) = (64u32, 48u32);
        let mut enc = H264Encoder::new(w, h, &H264Options::default()).unwrap();
        let mut out = Vec::new();
        let frame: Vec<u8> = (0..(w * h * 3) as usize).map(|i| (i % 251) as u8).collect();
        assert!(enc.encode(&frame, false, &mut out).unwrap());
        assert!(
            starts_stream(&out),
            "{:?}",
            nal_types(&out).collect::<Vec<_>>()
        );
        assert!(!enc.encode(&frame, false, &mut out).unwrap());
        assert!(enc.encode(&frame, true, &mut out).unwrap());
        assert!(starts_stream(&out));
        assert!(H264Encoder::new(63, 48, &H264Options::default()).is_err());
        assert!(H264Encoder::new(8000, 48, &H264Options::default()).is_err());
        assert!(enc.encode(&frame[..10], false, &mut out).is_err());
    }
}
