//! The ISP plan: everything that can be decided once per stream (kernel choice, LUTs, the
//! undistortion map, scratch sizes) is decided here, so that developing a frame only runs
//! kernels over rows. The plan says *what* each stage computes; `crate::graph` says where and
//! when (which thread, which band).

use std::ops::Range;
use std::sync::Arc;

use crate::config::{ColorCorrection, Denoise, Gamma, IspConfig, WhiteBalance};
use crate::error::{Error, Result};
use crate::frame::{RawFrame, RawImage, Rgb8Frame, SampleLayout, VideoFormat};
use crate::geometry::{CameraInfo, Intrinsics};
use crate::graph::bands::BandRunner;

use super::color;
use super::demosaic::{self, Method};
use super::denoise::{DenoiseScratch, Denoiser};
use super::finish::Finish;
use super::gamma::ToneLut;
use super::levels::Levels;
use super::undistort::{remap_rows, UndistortMap};
use super::white_balance;

/// Largest frame the ISP accepts (a 200 MP sensor); beyond this a header is lying.
pub const MAX_PIXELS: usize = 200_000_000;

/// Rectification decided once per calibration.
pub struct Rectification {
    pub map: UndistortMap,
    pub width: usize,
    pub height: usize,
    /// The camera matrix that holds for the rectified pixels.
    pub new_intrinsics: Intrinsics,
    pub calibration_id: u64,
    pub camera_info: CameraInfo,
}

/// Parameters that may change from frame to frame (auto white balance, per-frame metadata).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameParams {
    pub gains: [f32; 3],
    pub levels: Levels,
    /// White-balanced camera RGB to linear sRGB.
    pub ccm: [[f32; 3]; 3],
    /// Denoise sigma in 8-bit output units (None: off).
    pub sigma: Option<f32>,
}

/// Per-band scratch of the develop stage.
pub struct DevelopScratch {
    demosaic: demosaic::Scratch,
    rgb: Vec<f32>,
}

pub struct IspPlan {
    pub config: IspConfig,
    pub width: usize,
    pub height: usize,
    pub layout: SampleLayout,
    /// Set when the stream's frames arrive developed (YUV, RGB, MJPEG): the RAW stages do not
    /// run, `develop` only converts.
    pub video: Option<VideoFormat>,
    pub demosaic: Method,
    tone: ToneLut,
    denoiser: Option<Denoiser>,
    noise_propagation: Option<super::noise::NoisePropagation>,
    /// Shared so that a running graph can swap in a new calibration (`rectification_for`)
    /// without rebuilding the plan.
    pub rectification: Option<Arc<Rectification>>,
    /// Bands per heavy stage.
    pub bands: usize,
    /// Things worth telling the user once (no colour matrix in the file, say).
    pub notes: Vec<String>,
}

impl IspPlan {
    /// A plan for frames shaped like `first`. `calibration` is used when undistortion is on.
    pub fn new(
        config: &IspConfig,
        first: &RawImage,
        calibration: Option<CameraInfo>,
        bands: usize,
    ) -> Result<Self> {
        check_frame_shape(first)?;
        Self::build(config, first, calibration, bands)
    }

    fn build(
        config: &IspConfig,
        first: &RawImage,
        calibration: Option<CameraInfo>,
        bands: usize,
    ) -> Result<Self> {
        let demosaic = Method::parse(&config.demosaic).ok_or_else(|| {
            let names: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
            Error::config(
                "isp.demosaic",
                format!(
                    "`{}` is not a demosaic method: use one of {}, or quality",
                    config.demosaic,
                    names.join(", ")
                ),
            )
        })?;
        let tone = match config.gamma {
            Gamma::Srgb => ToneLut::srgb(),
            Gamma::Linear => ToneLut::linear(),
        };
        let denoiser = match config.denoise {
            Denoise::Off => None,
            _ => Some(Denoiser::new(first.width, first.height, bands)),
        };
        // How the demosaic carries sensor noise, for `auto`: measured once per stream.
        let noise_propagation = (config.denoise == Denoise::Auto).then(|| match first.layout {
            SampleLayout::Cfa(p) => super::noise::NoisePropagation::measure(demosaic, p),
            _ => super::noise::NoisePropagation::identity(),
        });
        let mut notes = Vec::new();
        let rectification = match (config.undistort.enabled, calibration) {
            (true, Some(info)) => Some(Arc::new(Self::rectify(
                config,
                first.width,
                first.height,
                info,
            )?)),
            (true, None) => None,
            (false, _) => None,
        };
        if config.color_matrix == ColorCorrection::Camera
            && first.meta.color_matrices.is_empty()
            && first.layout != SampleLayout::Mono
        {
            notes.push(format!(
                "{}: no colour matrix is known (a DNG carries one, a V4L2 camera does not); colours stay camera-native",
                first.meta.camera
            ));
        }
        Ok(Self {
            config: config.clone(),
            width: first.width,
            height: first.height,
            layout: first.layout,
            video: None,
            demosaic,
            tone,
            denoiser,
            noise_propagation,
            rectification,
            bands: bands.clamp(1, crate::graph::bands::MAX_BANDS),
            notes,
        })
    }

    /// A plan for a live RAW stream whose frames will be `width` x `height` `layout` samples
    /// described by `meta` (the plan needs no frame's samples, only their shape).
    pub fn for_raw(
        config: &IspConfig,
        width: usize,
        height: usize,
        layout: SampleLayout,
        meta: &crate::frame::RawMeta,
        calibration: Option<CameraInfo>,
        bands: usize,
    ) -> Result<Self> {
        let px = width.saturating_mul(height);
        if width < 2 || height < 2 || px > MAX_PIXELS {
            return Err(Error::Invalid(format!(
                "frame size {width}x{height} is outside 2x2 ..= {MAX_PIXELS} pixels"
            )));
        }
        let shape = RawImage {
            width,
            height,
            layout,
            samples: crate::frame::Samples::U16 {
                data: &[],
                stride: width * layout.samples_per_pixel(),
            },
            meta,
        };
        Self::build(config, &shape, calibration, bands)
    }

    /// A plan for a stream of developed frames (a webcam's YUV or MJPEG): conversion to RGB8,
    /// then the RGB stages (denoise with a fixed sigma, undistortion) as for RAW input.
    pub fn for_video(
        config: &IspConfig,
        format: VideoFormat,
        width: usize,
        height: usize,
        calibration: Option<CameraInfo>,
        bands: usize,
    ) -> Result<Self> {
        let meta = crate::frame::RawMeta::new(format!("{format:?}"), 8);
        let probe = RawFrame {
            width,
            height,
            layout: SampleLayout::LinearRgb,
            data: Vec::new(),
            meta,
        };
        let shape = RawImage {
            samples: crate::frame::Samples::U16 {
                data: &[],
                stride: width * 3,
            },
            ..probe.image()
        };
        let px = width.saturating_mul(height);
        if width < 2 || height < 2 || px > MAX_PIXELS {
            return Err(Error::Invalid(format!(
                "frame size {width}x{height} is outside 2x2 ..= {MAX_PIXELS} pixels"
            )));
        }
        let mut config = config.clone();
        if config.denoise == Denoise::Auto {
            return Err(Error::config(
                "isp.denoise",
                "`auto` estimates noise from RAW samples; a YUV/MJPEG camera needs a sigma or off",
            ));
        }
        // Developed input: the RAW stages are identity.
        config.black_level = false;
        config.white_balance = WhiteBalance::None;
        config.color_matrix = ColorCorrection::None;
        let mut plan = Self::build(&config, &shape, calibration, bands)?;
        plan.video = Some(format);
        Ok(plan)
    }

    /// The rectification for another calibration of the same stream (same frame size), for a
    /// daemon whose calibration file changed while it runs.
    pub fn rectification_for(&self, info: CameraInfo) -> Result<Rectification> {
        Self::rectify(&self.config, self.width, self.height, info)
    }

    fn rectify(config: &IspConfig, w: usize, h: usize, info: CameraInfo) -> Result<Rectification> {
        let m = &info.model;
        if m.width as usize != w || m.height as usize != h {
            return Err(Error::Invalid(format!(
                "calibration `{}` is for {}x{} but frames are {w}x{h}: calibrate at this \
                 resolution or turn isp.undistort off",
                info.camera_name, m.width, m.height
            )));
        }
        let (new_k, coords) = crate::geometry::rectification_map(
            m,
            &info.rectification,
            config.undistort.balance,
            (w as u32, h as u32),
        );
        let map = UndistortMap::from_source_coords(&coords, w, h, w, h)?;
        Ok(Rectification {
            map,
            width: w,
            height: h,
            new_intrinsics: new_k,
            calibration_id: info.calibration_id(),
            camera_info: info,
        })
    }

    /// Size of the frames the plan produces.
    /// Whether `other` can take this plan's place in a running graph between two frames: the
    /// same input shape and kind, the same stages and the same output size, so every buffer,
    /// queue and stage thread made for this one fits it. Anything else needs a new graph.
    pub fn same_stages(&self, other: &IspPlan) -> bool {
        self.width == other.width
            && self.height == other.height
            && self.layout == other.layout
            && self.video == other.video
            && self.bands == other.bands
            && self.denoise_enabled() == other.denoise_enabled()
            && self.rectification.is_some() == other.rectification.is_some()
            && self.output_size() == other.output_size()
    }

    pub fn output_size(&self) -> (usize, usize) {
        match &self.rectification {
            Some(r) => (r.width, r.height),
            None => (self.width, self.height),
        }
    }

    pub fn output_len(&self) -> usize {
        let (w, h) = self.output_size();
        w * h * 3
    }

    pub fn denoise_enabled(&self) -> bool {
        self.denoiser.is_some()
    }

    /// Per-frame parameters. Refuses a frame whose shape differs from the plan's.
    /// A webcam's frame (YUV, RGB, MJPEG) to RGB8, band-parallel for the row formats.
    pub fn convert_video(
        &self,
        runner: &BandRunner,
        img: &crate::frame::VideoImage,
        out: &mut [u8],
        mjpeg: &mut super::mjpeg::MjpegDecoder,
    ) -> Result<()> {
        if img.width != self.width || img.height != self.height {
            return Err(Error::Invalid(format!(
                "frame is {}x{} but the stream started as {}x{}",
                img.width, img.height, self.width, self.height
            )));
        }
        if img.format == VideoFormat::Mjpeg {
            return mjpeg.decode_into(img.plane0, self.width, self.height, out);
        }
        super::yuv::check(img)?;
        let mut slots = [(); crate::graph::bands::MAX_BANDS];
        runner.run_bands(
            out,
            self.width * 3,
            &mut slots[..self.bands],
            &|rows: Range<usize>, o, _| {
                // Checked above: the rows are inside the planes.
                let _ = super::yuv::rows_to_rgb8(img, rows.start, rows.end, o);
            },
        );
        Ok(())
    }

    /// Parameters for a developed frame: nothing to balance or correct.
    pub fn video_params(&self) -> FrameParams {
        FrameParams {
            gains: [1.0; 3],
            levels: Levels {
                black: [0.0; 4],
                scale: [1.0; 4],
            },
            ccm: IDENTITY,
            sigma: match self.config.denoise {
                Denoise::Sigma(s) => Some(s),
                _ => None,
            },
        }
    }

    pub fn frame_params(&self, frame: &RawImage) -> Result<FrameParams> {
        self.frame_params_smoothed(frame, None)
    }

    /// As `frame_params`; an estimated white balance (grey-world and the like) goes through
    /// `smoother` first, so that live video does not change colour from frame to frame.
    pub fn frame_params_smoothed(
        &self,
        frame: &RawImage,
        smoother: Option<&mut super::wb_smoothing::GainSmoother>,
    ) -> Result<FrameParams> {
        if frame.width != self.width || frame.height != self.height || frame.layout != self.layout {
            return Err(Error::Invalid(format!(
                "frame is {}x{} {:?} but the stream started as {}x{} {:?}",
                frame.width, frame.height, frame.layout, self.width, self.height, self.layout
            )));
        }
        check_frame_shape(frame)?;
        let normalise = self.config.black_level;
        let gains = match white_balance::gains(&self.config.white_balance, frame) {
            Ok(g) => g,
            // A file without AsShotNeutral is still worth developing; say so once in `notes`.
            Err(_) if self.config.white_balance == WhiteBalance::AsShot => [1.0; 3],
            Err(e) => return Err(e),
        };
        let estimated = matches!(
            self.config.white_balance,
            WhiteBalance::GreyWorld | WhiteBalance::ShadesOfGrey | WhiteBalance::GreyEdge
        );
        let gains = match smoother {
            Some(s) if estimated => s.update(gains),
            _ => gains,
        };
        let ccm = match (self.config.color_matrix, frame.layout) {
            (ColorCorrection::None, _) | (_, SampleLayout::Mono) => IDENTITY,
            (ColorCorrection::Camera, _) if frame.meta.color_matrices.is_empty() => IDENTITY,
            (ColorCorrection::Camera, _) => color::camera_to_srgb(frame.meta, gains)?,
        };
        let sigma = match (&self.config.denoise, &self.noise_propagation) {
            (Denoise::Off, _) => None,
            (Denoise::Sigma(s), _) => Some(*s),
            (Denoise::Auto, Some(propagation)) => Some(super::noise::sigma_from_raw(
                frame,
                &super::noise::NoisePath {
                    wb_gains: gains,
                    ccm: &ccm,
                    propagation,
                    srgb_gamma: self.config.gamma == Gamma::Srgb,
                    demosaiced: matches!(frame.layout, SampleLayout::Cfa(_)),
                },
            )),
            (Denoise::Auto, None) => unreachable!("auto denoise measures its propagation at start"),
        };
        Ok(FrameParams {
            gains,
            levels: Levels::new(frame, gains, normalise),
            ccm,
            sigma,
        })
    }

    /// Rows a band develops at a time: small enough that the f32 RGB rows stay in cache between
    /// demosaic, colour and tone, large enough that the demosaic's margin rows are a small
    /// overhead.
    fn chunk_rows(&self) -> usize {
        demosaic::preferred_band_rows(self.demosaic).max(2)
    }

    /// Scratch for one band of the develop stage.
    pub fn develop_scratch(&self) -> DevelopScratch {
        let rows = self.chunk_rows();
        DevelopScratch {
            demosaic: demosaic::Scratch::new(self.demosaic, self.width, rows),
            // Bayer rows go from the demosaic's planes straight to RGB8 (`Finish`).
            rgb: match (self.layout, self.video) {
                (SampleLayout::Cfa(_), _) | (_, Some(_)) => Vec::new(),
                _ => vec![0.0; rows * self.width * 3],
            },
        }
    }

    pub fn denoise_scratch(&self) -> DenoiseScratch {
        match &self.denoiser {
            Some(d) => d.scratch(),
            None => DenoiseScratch::new(0, Default::default()),
        }
    }

    /// Length of the normalised plane `develop` needs (none for Bayer frames, which are
    /// normalised on their way into the demosaic).
    pub fn plane_len(&self) -> usize {
        match self.layout {
            _ if self.video.is_some() => 0,
            SampleLayout::Cfa(_) => 0,
            _ => self.width * self.height * self.layout.samples_per_pixel(),
        }
    }

    /// RAW to 8-bit RGB: levels and WB, demosaic, colour matrix, tone curve.
    /// `plane` is a stage-owned buffer of `plane_len()`, `out` holds `width * height * 3`.
    pub fn develop(
        &self,
        runner: &BandRunner,
        frame: &RawImage,
        params: &FrameParams,
        plane: &mut [f32],
        out: &mut [u8],
        scratch: &mut [DevelopScratch],
    ) {
        let (w, h) = (self.width, self.height);
        let spp = self.layout.samples_per_pixel();
        let row_len = w * spp;
        // Bayer frames are normalised as their rows enter the demosaic's tiles; the other
        // layouts have no demosaic and are normalised in a first band-parallel pass.
        if !matches!(self.layout, SampleLayout::Cfa(_)) {
            runner.run_bands(
                plane,
                row_len,
                scratch,
                &|rows: Range<usize>, out_rows, _| {
                    if let Some(src) = frame.decoded_rows(rows.start, rows.len()) {
                        match self.layout {
                            SampleLayout::LinearRgb => params.levels.apply_rgb_rows(src, out_rows),
                            _ => params.levels.apply_cfa_rows(src, w, rows.start, out_rows),
                        }
                        return;
                    }
                    // A driver's buffer: only mono comes packed (`check` refuses packed RGB).
                    for (y, out_row) in rows.zip(out_rows.chunks_exact_mut(row_len)) {
                        params.levels.apply_image_row(frame, y, out_row);
                    }
                },
            );
        }
        let plane: &[f32] = plane;
        let chunk = self.chunk_rows();
        let matrix = (params.ccm != IDENTITY).then_some(&params.ccm);
        runner.run_bands(out, w * 3, scratch, &|rows: Range<usize>, out_rows, s| {
            let mut y = rows.start;
            while y < rows.end {
                let y1 = (y + chunk).min(rows.end);
                let dst = &mut out_rows[(y - rows.start) * w * 3..(y1 - rows.start) * w * 3];
                // Bayer rows are finished (matrix, curve) on the demosaic's planes as they
                // come out; the other layouts go through interleaved f32 rows.
                if let SampleLayout::Cfa(pattern) = self.layout {
                    demosaic::demosaic_rows_into(
                        self.demosaic,
                        demosaic::Cfa::Raw {
                            image: frame,
                            levels: &params.levels,
                        },
                        w,
                        h,
                        pattern,
                        y,
                        y1,
                        &mut Finish::new(matrix, &self.tone, dst, w),
                        &mut s.demosaic,
                    );
                    y = y1;
                    continue;
                }
                let rgb = &mut s.rgb[..(y1 - y) * w * 3];
                match self.layout {
                    SampleLayout::Cfa(_) => unreachable!("finished above"),
                    SampleLayout::LinearRgb => {
                        rgb.copy_from_slice(&plane[y * w * 3..y1 * w * 3]);
                    }
                    SampleLayout::Mono => {
                        for (d, &v) in rgb.chunks_exact_mut(3).zip(&plane[y * w..y1 * w]) {
                            d.fill(v);
                        }
                    }
                }
                if let Some(m) = matrix {
                    color::apply_row(m, rgb);
                }
                self.tone.apply_row(rgb, dst);
                y = y1;
            }
        });
    }

    /// 8-bit RGB to 8-bit RGB, band-parallel.
    pub fn denoise(
        &self,
        runner: &BandRunner,
        src: &[u8],
        sigma: f32,
        out: &mut [u8],
        scratch: &mut [DenoiseScratch],
    ) {
        let Some(d) = &self.denoiser else {
            out.copy_from_slice(src);
            return;
        };
        let (w, h) = (self.width, self.height);
        runner.run_bands(out, w * 3, scratch, &|rows: Range<usize>, o, s| {
            // The plan sized every buffer from one frame: an error here is a bug, not input.
            if let Err(e) = d.denoise_rows(src, w, h, sigma, rows.start, rows.end, o, s) {
                panic!("denoise band {rows:?}: {e}");
            }
        });
    }

    /// Undistort and rectify, band-parallel; `out` is `output_len()`.
    pub fn undistort(&self, runner: &BandRunner, src: &[u8], out: &mut [u8]) {
        match &self.rectification {
            Some(r) => self.remap(runner, r, src, out),
            None => out.copy_from_slice(src),
        }
    }

    /// Undistorts `src` through `r`, which may be newer than the plan's own rectification.
    pub fn remap(&self, runner: &BandRunner, r: &Rectification, src: &[u8], out: &mut [u8]) {
        let mut slots = [(); crate::graph::bands::MAX_BANDS];
        runner.run_bands(
            out,
            r.width * 3,
            &mut slots[..self.bands],
            &|rows: Range<usize>, o, _| {
                remap_rows(&r.map, src, rows.start, rows.end, o);
            },
        );
    }

    /// Develops one frame start to finish on the calling thread's runner (for `develop`, tests
    /// and tools; allocates its buffers).
    pub fn develop_frame(&self, runner: &BandRunner, frame: &RawFrame) -> Result<Rgb8Frame> {
        self.develop_image(runner, &frame.image())
    }

    /// As `develop_frame`, for any view (a camera's buffer, say).
    pub fn develop_image(&self, runner: &BandRunner, frame: &RawImage) -> Result<Rgb8Frame> {
        let params = self.frame_params(frame)?;
        let mut scratch: Vec<DevelopScratch> =
            (0..self.bands).map(|_| self.develop_scratch()).collect();
        let mut plane = vec![0f32; self.plane_len()];
        let mut rgb = Rgb8Frame::new(self.width, self.height);
        self.develop(
            runner,
            frame,
            &params,
            &mut plane,
            &mut rgb.data,
            &mut scratch,
        );
        if let Some(sigma) = params.sigma {
            let mut ds: Vec<DenoiseScratch> =
                (0..self.bands).map(|_| self.denoise_scratch()).collect();
            let mut den = Rgb8Frame::new(self.width, self.height);
            self.denoise(runner, &rgb.data, sigma, &mut den.data, &mut ds);
            rgb = den;
        }
        if self.rectification.is_some() {
            let (w, h) = self.output_size();
            let mut out = Rgb8Frame::new(w, h);
            self.undistort(runner, &rgb.data, &mut out.data);
            rgb = out;
        }
        Ok(rgb)
    }
}

pub const IDENTITY: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Refuses frames whose sizes do not add up before any kernel indexes them.
pub fn check_frame_shape(f: &RawImage) -> Result<()> {
    let px = f.width.saturating_mul(f.height);
    if f.width < 2 || f.height < 2 || px > MAX_PIXELS {
        return Err(Error::Invalid(format!(
            "frame size {}x{} is outside 2x2 ..= {} pixels",
            f.width, f.height, MAX_PIXELS
        )));
    }
    f.check()?;
    if !(1..=16).contains(&f.meta.bits_per_sample) {
        return Err(Error::Invalid(format!(
            "{} bits per sample is outside 1..=16",
            f.meta.bits_per_sample
        )));
    }
    Ok(())
}
