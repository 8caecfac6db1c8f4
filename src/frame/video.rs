//! Frames that arrive already developed: webcams' YUV and MJPEG, and plain RGB. They skip the
//! RAW stages; the develop stage only converts them to RGB8.

/// A developed pixel format a camera can deliver.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum VideoFormat {
    /// 4:2:2, bytes Y0 Cb Y1 Cr.
    Yuyv,
    /// 4:2:2, bytes Cb Y0 Cr Y1.
    Uyvy,
    /// 4:2:0, a Y plane then one plane of interleaved Cb Cr (V4L2 `NV12`, or `NV12M` with the
    /// planes in two buffers).
    Nv12,
    /// 8-bit R, G, B.
    Rgb24,
    /// Motion JPEG: each buffer is one JPEG image (its DHT segment may be missing, as UVC
    /// allows).
    Mjpeg,
}

/// Which matrix turns Y'CbCr into R'G'B', and over what range the codes run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum YcbcrEncoding {
    /// ITU-R BT.601, Y' in 16..=235 and Cb/Cr in 16..=240 (V4L2's default for SMPTE 170M and
    /// sRGB, what UVC webcams send).
    #[default]
    Bt601Limited,
    /// BT.601 over the full 0..=255 (JPEG's JFIF convention).
    Bt601Full,
    /// ITU-R BT.709, limited range (HD video).
    Bt709Limited,
    /// BT.709 over the full range.
    Bt709Full,
}

/// A developed frame's memory: up to two planes, each with its own stride in bytes.
#[derive(Clone, Copy, Debug)]
pub struct VideoImage<'a> {
    pub format: VideoFormat,
    pub width: usize,
    pub height: usize,
    /// Plane 0 (packed formats and Y); for MJPEG the compressed bytes actually used.
    pub plane0: &'a [u8],
    pub stride0: usize,
    /// The CbCr plane of NV12 (empty otherwise).
    pub plane1: &'a [u8],
    pub stride1: usize,
    pub encoding: YcbcrEncoding,
}
