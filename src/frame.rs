//! Image types every stage speaks: the RAW frame as it comes off a sensor or out of a DNG, and
//! the 8-bit RGB frame the ISP hands to sinks.
//!
//! Conventions: row-major, (0,0) is the top-left pixel. A decoded `RawFrame` has no padding
//! (stride = width * samples); a `RawImage` is a view that may also describe a driver's buffer
//! as the sensor sent it (a stride with padding, 8-bit or MIPI-packed samples), so the ISP can
//! read a live camera's memory in place.

use std::fmt;

mod image_view;
pub mod packing;
pub mod video;

pub use image_view::{RawImage, Samples};
pub use packing::Packing;
pub use video::{VideoFormat, VideoImage, YcbcrEncoding};

/// Colour of a CFA site: indices into an RGB triple.
pub const RED: usize = 0;
pub const GREEN: usize = 1;
pub const BLUE: usize = 2;

/// The 2x2 colour filter array tile, named by its top-left, top-right, bottom-left, bottom-right
/// colours, as DNG's CFAPattern and V4L2's fourccs name them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BayerPattern {
    Rggb,
    Bggr,
    Grbg,
    Gbrg,
}

impl BayerPattern {
    pub const ALL: [BayerPattern; 4] = [Self::Rggb, Self::Bggr, Self::Grbg, Self::Gbrg];

    /// The 2x2 tile, row-major, as RGB indices.
    pub fn tile(self) -> [usize; 4] {
        match self {
            Self::Rggb => [RED, GREEN, GREEN, BLUE],
            Self::Bggr => [BLUE, GREEN, GREEN, RED],
            Self::Grbg => [GREEN, RED, BLUE, GREEN],
            Self::Gbrg => [GREEN, BLUE, RED, GREEN],
        }
    }

    /// Colour of the site at pixel (x, y).
    #[inline]
    pub fn color_at(self, x: usize, y: usize) -> usize {
        self.tile()[(y & 1) * 2 + (x & 1)]
    }

    /// From DNG's CFAPattern values (0 = red, 1 = green, 2 = blue) for a 2x2 repeat.
    pub fn from_cfa_colors(tile: [u8; 4]) -> Option<Self> {
        let t = tile.map(usize::from);
        Self::ALL.into_iter().find(|p| p.tile() == t)
    }

    /// The pattern seen by a window that starts at (dx, dy) of this one: active-area crops and
    /// odd offsets change the phase.
    pub fn shifted(self, dx: usize, dy: usize) -> Self {
        let t = self.tile();
        let at = |x: usize, y: usize| t[((y + dy) & 1) * 2 + ((x + dx) & 1)];
        let tile = [at(0, 0), at(1, 0), at(0, 1), at(1, 1)].map(|c| c as u8);
        Self::from_cfa_colors(tile).expect("a shifted Bayer tile is a Bayer tile")
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Rggb => "RGGB",
            Self::Bggr => "BGGR",
            Self::Grbg => "GRBG",
            Self::Gbrg => "GBRG",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|p| p.name().eq_ignore_ascii_case(s))
    }
}

impl fmt::Display for BayerPattern {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How the samples of a RAW frame are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleLayout {
    /// One sample per pixel behind a Bayer colour filter array.
    Cfa(BayerPattern),
    /// Three interleaved samples per pixel (DNG LinearRaw: already demosaiced, still linear).
    LinearRgb,
    /// One sample per pixel, no colour filter.
    Mono,
}

impl SampleLayout {
    pub fn samples_per_pixel(self) -> usize {
        match self {
            Self::LinearRgb => 3,
            _ => 1,
        }
    }
}

/// A DNG colour matrix: XYZ (D50-adapted per DNG spec) to camera-native, for one illuminant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorMatrix {
    /// EXIF LightSource code of the calibration illuminant (17 = Standard A, 21 = D65, ...).
    pub illuminant: u16,
    /// Row-major 3x3, XYZ -> camera.
    pub xyz_to_camera: [[f32; 3]; 3],
}

/// What the sensor or file says about a RAW frame besides its samples.
#[derive(Clone, Debug, PartialEq)]
pub struct RawMeta {
    /// Camera make and model, or the recording's camera name.
    pub camera: String,
    /// Bits the sensor delivers (8..=16); samples are at most `2^bits - 1`.
    pub bits_per_sample: u8,
    /// Black level per 2x2 CFA position, row-major (index `(y & 1) * 2 + (x & 1)`). For
    /// LinearRgb the first three are R, G, B.
    pub black_level: [f32; 4],
    /// White (saturation) level, same indexing as `black_level`.
    pub white_level: [f32; 4],
    /// AsShotNeutral: the camera-native value of a neutral surface under the scene illuminant.
    pub as_shot_neutral: Option<[f32; 3]>,
    /// ColorMatrix1 / ColorMatrix2, in file order.
    pub color_matrices: Vec<ColorMatrix>,
    /// Exposure time in seconds, when known.
    pub exposure_s: Option<f32>,
    /// Analogue gain (ISO / 100 where only ISO is known), when known.
    pub gain: Option<f32>,
}

impl RawMeta {
    /// Per-site `black` and `1 / (white - black)` (CFA positions, or R, G, B for LinearRgb),
    /// which map samples to 0..1; `Err(i)` names a position whose white is not above its black.
    pub fn level_scales(&self) -> std::result::Result<([f32; 4], [f32; 4]), usize> {
        let mut inv = [0f32; 4];
        for (i, v) in inv.iter_mut().enumerate() {
            let range = self.white_level[i] - self.black_level[i];
            if !(range.is_finite() && range > 0.0) {
                return Err(i);
            }
            *v = 1.0 / range;
        }
        Ok((self.black_level, inv))
    }

    pub fn new(camera: impl Into<String>, bits_per_sample: u8) -> Self {
        let white = ((1u32 << bits_per_sample) - 1) as f32;
        Self {
            camera: camera.into(),
            bits_per_sample,
            black_level: [0.0; 4],
            white_level: [white; 4],
            as_shot_neutral: None,
            color_matrices: Vec::new(),
            exposure_s: None,
            gain: None,
        }
    }
}

/// A RAW frame: samples as integers at the sensor's scale, active area already cropped.
#[derive(Clone, Debug, PartialEq)]
pub struct RawFrame {
    pub width: usize,
    pub height: usize,
    pub layout: SampleLayout,
    /// `width * height * layout.samples_per_pixel()` samples, row-major.
    pub data: Vec<u16>,
    pub meta: RawMeta,
}

impl RawFrame {
    /// The Bayer pattern, when this is a CFA frame.
    pub fn pattern(&self) -> Option<BayerPattern> {
        match self.layout {
            SampleLayout::Cfa(p) => Some(p),
            _ => None,
        }
    }

    pub fn samples_per_row(&self) -> usize {
        self.width * self.layout.samples_per_pixel()
    }

    /// The frame as the view the ISP reads.
    pub fn image(&self) -> RawImage<'_> {
        RawImage {
            width: self.width,
            height: self.height,
            layout: self.layout,
            samples: Samples::U16 {
                data: &self.data,
                stride: self.samples_per_row(),
            },
            meta: &self.meta,
        }
    }
}

/// An 8-bit RGB frame, rows packed (stride = 3 * width).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rgb8Frame {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl Rgb8Frame {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    pub fn stride(&self) -> usize {
        self.width * 3
    }

    /// Copies into an `image::RgbImage` (for encoding and tests; not on the frame path).
    pub fn to_image(&self) -> image::RgbImage {
        image::RgbImage::from_raw(self.width as u32, self.height as u32, self.data.clone())
            .expect("buffer length matches dimensions")
    }

    pub fn from_image(img: &image::RgbImage) -> Self {
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img.as_raw().clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifted_patterns() {
        assert_eq!(BayerPattern::Rggb.shifted(1, 0), BayerPattern::Grbg);
        assert_eq!(BayerPattern::Rggb.shifted(0, 1), BayerPattern::Gbrg);
        assert_eq!(BayerPattern::Rggb.shifted(1, 1), BayerPattern::Bggr);
        for p in BayerPattern::ALL {
            assert_eq!(p.shifted(2, 2), p);
            for (x, y) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                assert_eq!(p.shifted(1, 1).color_at(x, y), p.color_at(x + 1, y + 1));
            }
        }
    }
}
