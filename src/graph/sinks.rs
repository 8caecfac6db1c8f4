//! Sinks that stay in the process: discard (benchmarks), hash (tests and `replay --hashes`),
//! and write files (PNG or JPEG per frame). The shared-memory sink is `crate::share::Publisher`.

use std::path::PathBuf;

use crate::config::Encoding;
use crate::error::{Error, Result};

use super::sink::{FrameInfo, FrameSink};

/// FNV-1a, 64 bit: a stable hash for golden tests (std's hasher may change between releases).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// One frame-sized buffer, reused; optionally hands each frame to a callback and writes it.
pub struct LocalSink {
    buf: Vec<u8>,
    loaned: usize,
    writer: Option<FrameWriter>,
    on_commit: Option<CommitFn>,
}

/// What `LocalSink::with_callback` calls with each committed frame.
type CommitFn = Box<dyn FnMut(&FrameInfo, &[u8]) + Send>;

impl LocalSink {
    /// A sink that keeps nothing: what a benchmark wants.
    pub fn discard(frame_len: usize) -> Self {
        Self {
            buf: vec![0; frame_len],
            loaned: 0,
            writer: None,
            on_commit: None,
        }
    }

    pub fn with_writer(mut self, w: FrameWriter) -> Self {
        self.writer = Some(w);
        self
    }

    /// Calls `f` with each committed frame (runs on the last stage's thread).
    pub fn with_callback(mut self, f: impl FnMut(&FrameInfo, &[u8]) + Send + 'static) -> Self {
        self.on_commit = Some(Box::new(f));
        self
    }
}

impl FrameSink for LocalSink {
    fn loan(&mut self, len: usize) -> Result<&mut [u8]> {
        if self.buf.len() < len {
            // Only when the output size changes (a new calibration); never per frame.
            self.buf.resize(len, 0);
        }
        self.loaned = len;
        Ok(&mut self.buf[..len])
    }

    fn commit(&mut self, info: &FrameInfo) -> Result<()> {
        let px = &self.buf[..self.loaned];
        if let Some(f) = self.on_commit.as_mut() {
            f(info, px);
        }
        if let Some(w) = &self.writer {
            w.write(info, px)?;
        }
        Ok(())
    }

    fn discard(&mut self) {
        self.loaned = 0;
    }
}

/// Writes frames as `frame_<sequence>.png|jpg` into a directory.
pub struct FrameWriter {
    pub dir: PathBuf,
    pub encoding: Encoding,
    pub jpeg_quality: u8,
}

impl FrameWriter {
    pub fn new(dir: PathBuf, encoding: Encoding, jpeg_quality: u8) -> Result<Self> {
        if encoding == Encoding::H264 {
            // A video stream is not a file per frame; the daemon publishes it.
            return Err(Error::config(
                "output.encode",
                "\"h264\" is the daemon's stream (`pinhole run`); frames written to \
                 output.dir are \"png\" or \"jpeg\"",
            ));
        }
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        Ok(Self {
            dir,
            encoding,
            jpeg_quality,
        })
    }

    pub fn write(&self, info: &FrameInfo, rgb: &[u8]) -> Result<()> {
        let ext = match self.encoding {
            Encoding::Jpeg => "jpg",
            _ => "png",
        };
        let path = self.dir.join(format!("frame_{:06}.{ext}", info.sequence));
        let bytes = encode(
            rgb,
            info.width,
            info.height,
            self.encoding,
            self.jpeg_quality,
        )?;
        std::fs::write(&path, bytes).map_err(|e| Error::io(&path, e))
    }
}

/// Encodes packed RGB8 as PNG (also for `Encoding::None`) or JPEG.
pub fn encode(rgb: &[u8], width: u32, height: u32, enc: Encoding, quality: u8) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    encode_into(rgb, width, height, enc, quality, &mut out)?;
    Ok(out)
}

/// [`encode`] into `out` (cleared first), so a long-running encoder reuses one buffer.
pub fn encode_into(
    rgb: &[u8],
    width: u32,
    height: u32,
    enc: Encoding,
    quality: u8,
    out: &mut Vec<u8>,
) -> Result<()> {
    use image::ImageEncoder;
    out.clear();
    let res = match enc {
        Encoding::Jpeg => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut *out, quality)
            .write_image(rgb, width, height, image::ExtendedColorType::Rgb8),
        _ => image::codecs::png::PngEncoder::new(&mut *out).write_image(
            rgb,
            width,
            height,
            image::ExtendedColorType::Rgb8,
        ),
    };
    res.map_err(|e| Error::Invalid(format!("encoding a {width}x{height} frame: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv_reference_values() {
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }
}
