//! The jobs behind the command line, as library functions so that tests, examples and the CLI
//! run the same code: develop one file, replay a recording, pick the calibration.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use crate::config::{ColorCorrection, Config, Gamma, WhiteBalance};
use crate::error::{Error, Result};
use crate::frame::{RawFrame, RawMeta, SampleLayout};
use crate::geometry::CameraInfo;
use crate::graph::bands::BandPool;
use crate::graph::pipeline::{self, GraphOptions, RunReport};
use crate::graph::sinks::{fnv1a64, FrameWriter, LocalSink};
use crate::isp::plan::IspPlan;
use crate::recording::Recording;
use crate::sources::replay::ReplaySource;

/// What a replay did: the graph's report, each frame's (sequence, FNV-1a 64 hash of its RGB
/// bytes), and the camera name.
pub struct ReplayOutcome {
    pub report: RunReport,
    pub hashes: Vec<(u64, u64)>,
    pub camera: String,
}

/// Reads a DNG as RAW, or an RGB image as an 8-bit linear frame that only the RGB-domain stages
/// change (the RAW stages are set to identity in `cfg`).
pub fn load_input(path: &Path, cfg: &mut Config) -> Result<RawFrame> {
    let is_dng = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("dng"));
    if is_dng {
        return crate::raw::decode_file(path);
    }
    let img = image::open(path).map_err(|e| {
        Error::format(
            path,
            format!("not a DNG and not a readable PNG/TIFF/JPEG image ({e})"),
        )
    })?;
    if img.color().has_alpha()
        || img.color().channel_count() != 3 && img.color() != image::ColorType::L8
    {
        // Alpha is dropped and 16-bit is reduced: say so rather than surprise.
        eprintln!(
            "pinhole: note: {}: {:?} input is converted to 8-bit RGB",
            path.display(),
            img.color()
        );
    }
    let rgb = img.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let mut meta = RawMeta::new(path.display().to_string(), 8);
    meta.white_level = [255.0; 4];
    cfg.isp.black_level = false;
    cfg.isp.white_balance = WhiteBalance::None;
    cfg.isp.color_matrix = ColorCorrection::None;
    cfg.isp.gamma = Gamma::Linear;
    Ok(RawFrame {
        width: w,
        height: h,
        layout: SampleLayout::LinearRgb,
        data: rgb.into_raw().into_iter().map(u16::from).collect(),
        meta,
    })
}

/// The calibration file to undistort with: the config's, else the recording's (None when
/// undistortion is off).
pub fn calibration_path<'a>(cfg: &'a Config, recording: Option<&'a Path>) -> Option<&'a Path> {
    if !cfg.isp.undistort.enabled {
        return None;
    }
    cfg.isp.undistort.calibration.as_deref().or(recording)
}

/// The calibration to undistort with: the config's, else the recording's.
pub fn calibration_for(cfg: &Config, recording: Option<&Path>) -> Result<Option<CameraInfo>> {
    calibration_path(cfg, recording)
        .map(CameraInfo::load)
        .transpose()
}

/// A replay ready to run: the source, the plan for its frames, and where they came from.
pub struct PreparedReplay {
    pub source: ReplaySource,
    pub plan: Arc<IspPlan>,
    /// The recording's camera name.
    pub camera: String,
    /// The calibration file the plan rectifies with, if any.
    pub calibration: Option<PathBuf>,
    /// The frame the plan was sized from (a reload plans again from it).
    pub first: Arc<RawFrame>,
    /// The recording's own calibration file, if it has one.
    pub recorded_calibration: Option<PathBuf>,
}

/// A replay source for `path` and the ISP plan for its frames, as `cfg` says: the recording
/// opened, its frames preloaded when they fit, the calibration chosen, the plan sized from the
/// first frame that decodes.
pub fn prepare_replay(cfg: &Config, path: &Path, frames: Option<u64>) -> Result<PreparedReplay> {
    let recording = match cfg.source.rate {
        Some(r) if !path.join("recording.toml").exists() => Recording::open_with_rate(path, r),
        _ => Recording::open(path),
    }?;
    let name = recording.camera.clone();
    let recorded_calibration = recording.calibration.clone();
    let calibration_file =
        calibration_path(cfg, recording.calibration.as_deref()).map(Path::to_owned);
    let calibration = calibration_file
        .as_deref()
        .map(CameraInfo::load)
        .transpose()?;
    let mut source = ReplaySource::new(
        recording,
        cfg.source.pacing,
        cfg.source.rate,
        cfg.source.looping,
    )
    .with_limit(frames);
    source.preload();
    let first = source.first_frame().ok_or_else(|| {
        Error::format(
            path,
            "no frame of the recording could be decoded (see `pinhole develop` on one frame)",
        )
    })?;
    let plan = Arc::new(IspPlan::new(
        &cfg.isp,
        &first.image(),
        calibration,
        cfg.graph.threads,
    )?);
    Ok(PreparedReplay {
        source,
        // Set only when undistorting; `IspPlan::new` refuses a calibration it cannot use.
        calibration: calibration_file,
        plan,
        camera: name,
        first,
        recorded_calibration,
    })
}

/// Runs a replay of `path` with `cfg`, at most `frames` frames.
pub fn replay(cfg: &Config, path: &Path, frames: Option<u64>) -> Result<ReplayOutcome> {
    let PreparedReplay {
        source,
        plan,
        camera: name,
        ..
    } = prepare_replay(cfg, path, frames)?;
    for n in &plan.notes {
        eprintln!("pinhole: note: {n}");
    }
    let frame_len = plan.output_len();
    let keep = frames.unwrap_or(100_000).min(100_000) as usize;
    let hashes = Arc::new(Mutex::new(Vec::new()));
    let out = Arc::clone(&hashes);
    let writer = match &cfg.output.dir {
        Some(d) => Some(FrameWriter::new(
            d.clone(),
            cfg.output.encode,
            cfg.output.jpeg_quality,
        )?),
        None => None,
    };
    let sink: pipeline::SinkFactory = Box::new(move || {
        let mut s = LocalSink::discard(frame_len).with_callback(move |info, px| {
            if let Ok(mut h) = out.lock() {
                if h.len() < keep {
                    h.push((info.sequence, fnv1a64(px)));
                }
            }
        });
        if let Some(w) = writer {
            s = s.with_writer(w);
        }
        Ok(Box::new(s))
    });
    let opts = GraphOptions {
        queue_depth: cfg.graph.queue_depth,
        on_bad_frame: cfg.source.on_bad_frame,
        ..GraphOptions::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let report = pipeline::run(plan, Box::new(source), sink, &opts, stop)?;
    let hashes = hashes.lock().map(|h| h.clone()).unwrap_or_default();
    Ok(ReplayOutcome {
        report,
        hashes,
        camera: name,
    })
}

/// Develops one file (DNG, or 8-bit RGB for the RGB-domain stages) with `cfg`.
pub fn develop_file(cfg: &Config, path: &Path, threads: usize) -> Result<crate::frame::Rgb8Frame> {
    let mut cfg = cfg.clone();
    let frame = load_input(path, &mut cfg)?;
    let calibration = calibration_for(&cfg, None)?;
    let plan = IspPlan::new(&cfg.isp, &frame.image(), calibration, threads)?;
    let pool = Arc::new(BandPool::new(threads));
    plan.develop_frame(&pool.runner(), &frame)
}

/// A live camera ready to run: the source streaming, and the plan for its frames.
#[cfg(feature = "v4l2")]
pub struct PreparedCamera {
    pub source: crate::sources::v4l2::V4l2Source,
    pub plan: Arc<IspPlan>,
    pub calibration: Option<PathBuf>,
}

/// Opens the camera `cfg.source.v4l2` names and plans the ISP for what it streams. `say`
/// receives the source's one-line news (camera lost, camera back).
#[cfg(feature = "v4l2")]
pub fn prepare_camera(
    cfg: &Config,
    camera: &str,
    say: Arc<dyn Fn(&str) + Send + Sync>,
) -> Result<PreparedCamera> {
    let v = cfg
        .source
        .v4l2
        .as_ref()
        .ok_or_else(|| Error::config("source.v4l2", "no camera is configured"))?;
    let source = crate::sources::v4l2::V4l2Source::open(v, camera, say)?;
    let calibration_file = calibration_path(cfg, None).map(Path::to_owned);
    let calibration = calibration_file
        .as_deref()
        .map(CameraInfo::load)
        .transpose()?;
    let plan = plan_for_stream(cfg, source.stream_format(), calibration)?;
    Ok(PreparedCamera {
        source,
        plan: Arc::new(plan),
        calibration: calibration_file,
    })
}

/// The ISP plan for a live stream of `format` with `cfg`'s settings.
pub fn plan_for_stream(
    cfg: &Config,
    format: &crate::sources::buffer::StreamFormat,
    calibration: Option<CameraInfo>,
) -> Result<IspPlan> {
    use crate::sources::buffer::StreamFormat;
    let threads = cfg.graph.threads;
    match format {
        StreamFormat::Raw {
            width,
            height,
            layout,
            meta,
            ..
        } => IspPlan::for_raw(
            &cfg.isp,
            *width,
            *height,
            *layout,
            meta,
            calibration,
            threads,
        ),
        StreamFormat::Video {
            format,
            width,
            height,
            ..
        } => IspPlan::for_video(&cfg.isp, *format, *width, *height, calibration, threads),
    }
}
