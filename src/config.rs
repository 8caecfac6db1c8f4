//! The TOML configuration (`config/pinhole.toml` documents every key). Unknown keys and bad
//! values are refused with a message that names the key, because a silently ignored typo in a
//! daemon's config is a bug report a week later.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{Error, Result};

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub source: SourceConfig,
    pub isp: IspConfig,
    pub graph: GraphConfig,
    pub output: OutputConfig,
    pub publish: PublishConfig,
}

/// Reads the config file at `path` and parses it with `parse`; a config error names the file.
pub fn parse_file<T>(path: &Path, parse: impl FnOnce(&str) -> Result<T>) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse(&text).map_err(|e| match e {
        Error::Config { key, message } => Error::Config {
            key,
            message: format!("{message} (in {})", path.display()),
        },
        other => other,
    })
}

/// A TOML or schema error as a config error naming the key serde quotes.
fn toml_error(e: &toml::de::Error) -> Error {
    let key = e
        .message()
        .split('`')
        .nth(1)
        .unwrap_or("(document)")
        .to_string();
    Error::config(key, e.to_string().trim_end().to_string())
}

impl Config {
    pub fn load(path: &Path) -> Result<Self> {
        let mut cfg = parse_file(path, Self::parse)?;
        // Relative paths in a config file are relative to the file, not to the working directory.
        if let Some(dir) = path.parent() {
            cfg.resolve_paths(dir);
        }
        Ok(cfg)
    }

    /// A config from an already parsed TOML table (the daemon's per-camera tables), checked as
    /// `parse` checks text.
    pub fn from_table(table: toml::Table) -> Result<Self> {
        use serde::Deserialize as _;
        let cfg = Config::deserialize(toml::Value::Table(table)).map_err(|e| toml_error(&e))?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn parse(text: &str) -> Result<Self> {
        let cfg: Config = toml::from_str(text).map_err(|e| toml_error(&e))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Makes relative paths relative to `dir` (the config file's directory).
    pub fn resolve_paths(&mut self, dir: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() && !p.as_os_str().is_empty() {
                *p = dir.join(&*p);
            }
        };
        if let Some(p) = self.source.path.as_mut() {
            fix(p)
        }
        if let Some(p) = self.isp.undistort.calibration.as_mut() {
            fix(p)
        }
        if let Some(p) = self.output.dir.as_mut() {
            fix(p)
        }
    }

    /// The H.264 keys' ranges, and that this build has the encoder when it is asked for.
    fn validate_h264(&self) -> Result<()> {
        let o = &self.output;
        if o.encode == Encoding::H264 && !cfg!(feature = "h264") {
            return Err(Error::config(
                "output.encode",
                "\"h264\" needs a pinhole built with the H.264 encoder: \
                 `cargo build --release --features h264`",
            ));
        }
        if !(1..=3600).contains(&o.keyframe_interval) {
            return Err(Error::config(
                "output.keyframe_interval",
                "must be in 1..=3600 frames",
            ));
        }
        if !(50..=200_000).contains(&o.bitrate_kbps) {
            return Err(Error::config(
                "output.bitrate_kbps",
                "must be in 50..=200000 kbit/s",
            ));
        }
        if !(o.h264_frame_rate.is_finite() && (0.0..=240.0).contains(&o.h264_frame_rate)) {
            return Err(Error::config(
                "output.h264_frame_rate",
                "must be 0 (the source's rate) or up to 240 fps",
            ));
        }
        Ok(())
    }

    /// Range checks serde cannot express.
    pub fn validate(&self) -> Result<()> {
        if let Some(v) = &self.source.v4l2 {
            v.validate()?;
            if self.source.path.is_some() {
                return Err(Error::config(
                    "source.path",
                    "a source is a recording (`path`) or a camera (`[source.v4l2]`), not both",
                ));
            }
        }
        if let Some(r) = self.source.rate {
            if !(r.is_finite() && r > 0.0 && r <= 10_000.0) {
                return Err(Error::config(
                    "source.rate",
                    "must be between 0 and 10000 fps",
                ));
            }
        }
        if self.source.pacing == Pacing::Fixed && self.source.rate.is_none() {
            return Err(Error::config(
                "source.rate",
                "pacing = \"fixed\" needs a rate in frames per second",
            ));
        }
        if let WhiteBalance::Manual(g) = &self.isp.white_balance {
            if g.iter().any(|v| !(v.is_finite() && *v > 0.0 && *v < 64.0)) {
                return Err(Error::config(
                    "isp.white_balance",
                    "manual gains must be three numbers in (0, 64)",
                ));
            }
        }
        if let Denoise::Sigma(s) = self.isp.denoise {
            if !(s.is_finite() && (0.0..=255.0).contains(&s)) {
                return Err(Error::config("isp.denoise", "sigma must be in 0..=255"));
            }
        }
        let b = self.isp.undistort.balance;
        if !(0.0..=1.0).contains(&b) {
            return Err(Error::config("isp.undistort.balance", "must be in 0..=1"));
        }
        if !(1..=100).contains(&self.output.jpeg_quality) {
            return Err(Error::config("output.jpeg_quality", "must be in 1..=100"));
        }
        self.validate_h264()?;
        if !(1..=64).contains(&self.graph.threads) {
            return Err(Error::config("graph.threads", "must be in 1..=64"));
        }
        if !(1..=64).contains(&self.graph.queue_depth) {
            return Err(Error::config("graph.queue_depth", "must be in 1..=64"));
        }
        if self.publish.enabled {
            let name = &self.publish.camera;
            let ok = !name.is_empty()
                && name.len() <= 64
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
            if !ok {
                return Err(Error::config(
                    "publish.camera",
                    "1 to 64 characters of [A-Za-z0-9_-]",
                ));
            }
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Pacing {
    /// At the timestamps in the recording's index.
    #[default]
    Recorded,
    /// At `rate` frames per second.
    Fixed,
    /// As fast as the graph can take frames.
    Fast,
}

#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum OnBadFrame {
    /// Count the frame, log it, go on with the next.
    #[default]
    Skip,
    /// End the run with the error.
    Stop,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SourceConfig {
    /// A recording directory, one DNG, or a directory of DNGs.
    pub path: Option<PathBuf>,
    pub pacing: Pacing,
    /// Frames per second for `pacing = "fixed"`, and for directories without an index.
    pub rate: Option<f64>,
    #[serde(rename = "loop")]
    pub looping: bool,
    pub on_bad_frame: OnBadFrame,
    /// A live V4L2 camera instead of a recording (`[source.v4l2]`).
    pub v4l2: Option<V4l2Config>,
}

/// A V4L2 capture node and how to run it. Parsed in every build, so that a config for a camera
/// is checked even where the `v4l2` feature is off (it is refused when run there).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct V4l2Config {
    /// The node, `/dev/videoN`. Either this or `id`.
    pub device: Option<PathBuf>,
    /// The camera's stable id as `pinhole cameras --devices` prints it (bus and node name);
    /// survives renumbering of `/dev/videoN` on replug. Wins over `device` when both are set.
    pub id: Option<String>,
    /// Pixel format fourcc (`RG10`, `pRAA`, `YUYV`, `MJPG`, ...); default: the best the node
    /// offers (RAW before YUV before MJPEG, deeper first).
    pub format: Option<String>,
    /// Frame size `WIDTHxHEIGHT`; default: the node's current size.
    pub size: Option<String>,
    /// Frames per second (VIDIOC_S_PARM); default: the node's current rate.
    pub fps: Option<f64>,
    /// Driver buffers to stream with.
    pub buffers: u32,
    /// RAW sensors: black level in sensor units (V4L2 does not report it).
    pub black_level: f32,
    /// Controls set at start and on reload: the control's name as `pinhole cameras --devices`
    /// shows it (lower case, words joined by `_`), to an integer, a boolean or a menu entry.
    pub controls: std::collections::BTreeMap<String, ControlValue>,
    /// Frames between writing a control and the first frame it applies to (the sensor's
    /// control delay; exposure and gain in frame headers follow it).
    pub control_delay: u32,
    /// Seconds per unit of the `exposure` control (driver-specific units); the standard
    /// `exposure_time_absolute` control is in 100 us units and needs none.
    pub exposure_unit_s: Option<f64>,
    /// The `gain`/`analogue_gain` control value that means a gain of 1 (driver-specific);
    /// unset: headers carry no gain.
    pub gain_unity: Option<f64>,
    /// RAW sensors: run auto exposure through the exposure and gain controls (those whose
    /// units are known). Setting either control in `controls` fixes that one.
    pub auto_exposure: bool,
    /// Media-controller pipelines: the sensor entity to stream from when links could lead to
    /// several (`"Sensor B"`, `"imx219 10-0010"`; a prefix of the name is enough). Default: the
    /// one the enabled links lead to, else the first found.
    pub sensor: Option<String>,
    /// The sensor's colour matrix, XYZ (D65) to camera RGB, nine numbers row by row (DNG's
    /// ColorMatrix1): overrides the sensor table's, and gives an unknown sensor one.
    pub color_matrix: Option<Vec<f32>>,
    /// RAW sensors with 16-bit containers (RG10, RG12, Y10, ...): where the sample sits in
    /// the word. `lsb` is V4L2's definition; `msb` is what NVIDIA Jetson's VI writes (sample in
    /// the high bits, low bits a copy), read shifted down to the sensor's bit depth.
    pub sample_alignment: SampleAlignment,
    /// Frame intervals without a frame (at least 1 s) after which the source restarts its
    /// stream itself, and reopens the camera if that does not help; 0: never.
    pub stall_frames: u32,
}

/// Where a RAW sample sits in its 16-bit container.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum SampleAlignment {
    /// In the low bits (V4L2's definition of RG10, Y12, ...).
    #[default]
    Lsb,
    /// In the high bits.
    Msb,
}

impl Default for V4l2Config {
    fn default() -> Self {
        Self {
            device: None,
            id: None,
            format: None,
            size: None,
            fps: None,
            buffers: 4,
            black_level: 0.0,
            controls: Default::default(),
            control_delay: 2,
            exposure_unit_s: None,
            gain_unity: None,
            auto_exposure: true,
            sensor: None,
            color_matrix: None,
            sample_alignment: SampleAlignment::Lsb,
            stall_frames: 10,
        }
    }
}

/// A control's value in the config.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum ControlValue {
    Bool(bool),
    Int(i64),
    /// A menu entry by its name.
    Name(String),
}

impl V4l2Config {
    /// `size` as (width, height).
    pub fn size(&self) -> Result<Option<(u32, u32)>> {
        let Some(s) = &self.size else {
            return Ok(None);
        };
        parse_size(s)
            .map(Some)
            .ok_or_else(|| Error::config("source.v4l2.size", format!("`{s}` is not WIDTHxHEIGHT")))
    }

    fn validate(&self) -> Result<()> {
        if self.device.is_none() && self.id.is_none() {
            return Err(Error::config(
                "source.v4l2",
                "name the camera with `device = \"/dev/videoN\"` or `id = \"...\"` (see `pinhole cameras --devices`)",
            ));
        }
        if let Some(d) = &self.device {
            if d.as_os_str().is_empty() || d.to_string_lossy().contains('\0') {
                return Err(Error::config("source.v4l2.device", "must be a device path"));
            }
        }
        if let Some(f) = &self.format {
            if f.is_empty() || f.len() > 4 || !f.bytes().all(|c| c.is_ascii_graphic()) {
                return Err(Error::config(
                    "source.v4l2.format",
                    format!("`{f}` is not a fourcc (up to 4 characters, like RG10 or YUYV)"),
                ));
            }
        }
        self.size()?;
        if let Some(fps) = self.fps {
            if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
                return Err(Error::config("source.v4l2.fps", "must be in (0, 1000]"));
            }
        }
        if !(2..=32).contains(&self.buffers) {
            return Err(Error::config("source.v4l2.buffers", "must be in 2..=32"));
        }
        if !(self.black_level.is_finite() && (0.0..65535.0).contains(&self.black_level)) {
            return Err(Error::config(
                "source.v4l2.black_level",
                "must be in 0..65535",
            ));
        }
        if self.control_delay > 16 {
            return Err(Error::config(
                "source.v4l2.control_delay",
                "must be in 0..=16 frames",
            ));
        }
        if let Some(u) = self.exposure_unit_s {
            if !(u.is_finite() && u > 0.0 && u < 1.0) {
                return Err(Error::config(
                    "source.v4l2.exposure_unit_s",
                    "must be in (0, 1) seconds",
                ));
            }
        }
        if let Some(g) = self.gain_unity {
            if !(g.is_finite() && g > 0.0) {
                return Err(Error::config("source.v4l2.gain_unity", "must be positive"));
            }
        }
        if let Some(m) = &self.color_matrix {
            if m.len() != 9 || !m.iter().all(|v| v.is_finite()) {
                return Err(Error::config(
                    "source.v4l2.color_matrix",
                    "give nine numbers, XYZ (D65) to camera row by row (DNG's ColorMatrix1)",
                ));
            }
        }
        if self.stall_frames > 10_000 {
            return Err(Error::config(
                "source.v4l2.stall_frames",
                "must be in 0..=10000 frame intervals (0: never restart a stalled stream)",
            ));
        }
        for k in self.controls.keys() {
            if k.is_empty()
                || !k
                    .bytes()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == b'_')
            {
                return Err(Error::config(
                    format!("source.v4l2.controls.{k}"),
                    "control names are lower case with `_` between words, as `pinhole cameras --devices` prints them",
                ));
            }
        }
        Ok(())
    }
}

/// `WIDTHxHEIGHT` with both in 1..=65536.
pub fn parse_size(s: &str) -> Option<(u32, u32)> {
    let (w, h) = s.trim().split_once(['x', 'X'])?;
    let (w, h) = (w.trim().parse::<u32>().ok()?, h.trim().parse::<u32>().ok()?);
    ((1..=65536).contains(&w) && (1..=65536).contains(&h)).then_some((w, h))
}

#[derive(Clone, Debug, PartialEq)]
pub enum WhiteBalance {
    None,
    AsShot,
    GreyWorld,
    /// Shades of grey (Minkowski p-norm) or grey-edge family estimators.
    ShadesOfGrey,
    GreyEdge,
    Manual([f32; 3]),
}

impl WhiteBalance {
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "none" => Self::None,
            "as-shot" => Self::AsShot,
            "grey-world" | "gray-world" => Self::GreyWorld,
            "shades-of-grey" | "shades-of-gray" => Self::ShadesOfGrey,
            "grey-edge" | "gray-edge" => Self::GreyEdge,
            _ => {
                let v: Vec<f32> = s
                    .split(',')
                    .map(|t| t.trim().parse::<f32>())
                    .collect::<std::result::Result<_, _>>()
                    .ok()?;
                Self::Manual(v.try_into().ok()?)
            }
        })
    }
}

impl<'de> Deserialize<'de> for WhiteBalance {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Name(String),
            Gains([f32; 3]),
        }
        match Raw::deserialize(d)? {
            Raw::Gains(g) => Ok(Self::Manual(g)),
            Raw::Name(s) => Self::parse(&s).ok_or_else(|| {
                serde::de::Error::custom(format!(
                    "`{s}` is not a white balance: use none, as-shot, grey-world, \
                     shades-of-grey, grey-edge, or gains [r, g, b]"
                ))
            }),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Denoise {
    Off,
    /// Estimate the noise from the image (on RAW input: from the sensor data).
    Auto,
    /// Noise standard deviation in 8-bit output units.
    Sigma(f32),
}

impl Denoise {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "off" | "none" => Some(Self::Off),
            "auto" => Some(Self::Auto),
            _ => s.parse::<f32>().ok().map(Self::Sigma),
        }
    }
}

impl<'de> Deserialize<'de> for Denoise {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Name(String),
            Sigma(f32),
        }
        match Raw::deserialize(d)? {
            Raw::Sigma(s) => Ok(Self::Sigma(s)),
            Raw::Name(s) => Self::parse(&s).ok_or_else(|| {
                serde::de::Error::custom(format!(
                    "`{s}` is not a denoise setting: use off, auto, or a sigma"
                ))
            }),
        }
    }
}

#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum ColorCorrection {
    /// Camera-native to sRGB through the DNG colour matrices.
    #[default]
    Camera,
    None,
}

#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Gamma {
    #[default]
    Srgb,
    Linear,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct IspConfig {
    /// Subtract the black level and scale by the white level.
    pub black_level: bool,
    pub white_balance: WhiteBalance,
    /// `bilinear`, `malvar`, or `quality` (the best this build has).
    pub demosaic: String,
    pub denoise: Denoise,
    pub color_matrix: ColorCorrection,
    pub gamma: Gamma,
    pub undistort: UndistortConfig,
}

impl Default for IspConfig {
    fn default() -> Self {
        Self {
            black_level: true,
            white_balance: WhiteBalance::AsShot,
            demosaic: "malvar".into(),
            denoise: Denoise::Off,
            color_matrix: ColorCorrection::Camera,
            gamma: Gamma::Srgb,
            undistort: UndistortConfig::default(),
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct UndistortConfig {
    /// Undistort and rectify when a calibration is known (from here or from the recording).
    pub enabled: bool,
    /// A ROS camera_info or OpenCV YAML file; overrides the recording's.
    pub calibration: Option<PathBuf>,
    /// 0 keeps only valid pixels, 1 keeps every source pixel; in between, a blend.
    pub balance: f64,
}

impl Default for UndistortConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            calibration: None,
            balance: 0.0,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GraphConfig {
    /// Worker threads for row bands of heavy stages.
    pub threads: usize,
    /// Capacity of each queue between stages (frames in flight per edge).
    pub queue_depth: usize,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            threads: 2,
            queue_depth: 2,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Encoding {
    #[default]
    None,
    Png,
    Jpeg,
    /// A video stream (`pinhole run` only; needs the `h264` build feature).
    H264,
}

/// How hard the H.264 encoder searches (`output.h264_complexity`, openh264's complexity mode).
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum H264Complexity {
    #[default]
    Low,
    Medium,
    High,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    pub encode: Encoding,
    pub jpeg_quality: u8,
    /// Write each developed frame here (encoded as `encode`, PNG when `none`).
    pub dir: Option<PathBuf>,
    /// H.264: frames from one IDR to the next (also one whenever a subscriber connects).
    pub keyframe_interval: u32,
    /// H.264: target bitrate in kbit/s (openh264's bitrate rate control).
    pub bitrate_kbps: u32,
    /// H.264: the frame rate the bitrate is spread over; 0 takes `source.rate`, else 30.
    pub h264_frame_rate: f64,
    pub h264_complexity: H264Complexity,
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            encode: Encoding::None,
            jpeg_quality: 90,
            dir: None,
            keyframe_interval: 30,
            bitrate_kbps: 8000,
            h264_frame_rate: 0.0,
            h264_complexity: H264Complexity::Low,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PublishConfig {
    /// Publish frames and camera_info over iceoryx2 (`pinhole run`).
    pub enabled: bool,
    /// Services are `pinhole/<camera>/frames` and `pinhole/<camera>/camera_info`.
    pub camera: String,
    /// Frames a late or slow subscriber can still get (publisher history / subscriber buffer).
    pub history: usize,
    /// Also publish this camera to ROS 2 when the daemon's `[ros2]` is enabled.
    pub ros2: bool,
    /// `header.frame_id` of its ROS 2 messages; default `<camera>_optical_frame`.
    pub frame_id: Option<String>,
}

impl Default for PublishConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            camera: "cam0".into(),
            history: 2,
            ros2: true,
            frame_id: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `output.encode = "h264"` parses in every build; without the encoder it is refused by
    /// name, saying how to build one with it.
    #[test]
    fn h264_needs_its_feature() {
        let cfg = Config::from_table(toml::from_str("[output]\nencode = \"h264\"\n").unwrap());
        if cfg!(feature = "h264") {
            assert!(cfg.is_ok(), "{cfg:?}");
        } else {
            let e = cfg.unwrap_err().to_string();
            assert!(
                e.contains("output.encode") && e.contains("--features h264"),
                "{e}"
            );
        }
    }

    #[test]
    fn empty_config_is_the_default() {
        assert_eq!(Config::parse("").unwrap(), Config::default());
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Config::parse("[isp]\ndemosiac = \"malvar\"\n").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("demosiac"), "{msg}");
    }

    #[test]
    fn bad_value_is_named() {
        let e = Config::parse("[isp]\nwhite_balance = \"purple\"\n").unwrap_err();
        assert!(e.to_string().contains("purple"), "{e}");
        let e = Config::parse("[isp.undistort]\nbalance = 3.0\n").unwrap_err();
        assert!(e.to_string().contains("isp.undistort.balance"), "{e}");
    }

    #[test]
    fn white_balance_forms() {
        let c = Config::parse("[isp]\nwhite_balance = [2.0, 1.0, 1.5]\n").unwrap();
        assert_eq!(c.isp.white_balance, WhiteBalance::Manual([2.0, 1.0, 1.5]));
        let c = Config::parse("[isp]\nwhite_balance = \"grey-world\"\ndenoise = 4\n").unwrap();
        assert_eq!(c.isp.white_balance, WhiteBalance::GreyWorld);
        assert_eq!(c.isp.denoise, Denoise::Sigma(4.0));
    }

    #[test]
    fn sample_alignment_and_stall_frames() {
        let base = "[source.v4l2]\ndevice = \"/dev/video0\"\n";
        let v = |extra: &str| Config::parse(&format!("{base}{extra}"));
        let c = v("").unwrap();
        let d = c.source.v4l2.unwrap();
        assert_eq!(d.sample_alignment, SampleAlignment::Lsb);
        assert_eq!(d.stall_frames, 10);
        let c = v("sample_alignment = \"msb\"\nstall_frames = 0\n").unwrap();
        let d = c.source.v4l2.unwrap();
        assert_eq!(d.sample_alignment, SampleAlignment::Msb);
        assert_eq!(d.stall_frames, 0);
        let e = v("sample_alignment = \"middle\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("middle"), "{e}");
        let e = v("stall_frames = 20000\n").unwrap_err().to_string();
        assert!(e.contains("source.v4l2.stall_frames"), "{e}");
    }
}
