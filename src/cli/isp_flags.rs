//! ISP flags shared by `develop`, `replay` and `bench`: each overrides one config key.

use std::path::PathBuf;

use anyhow::{anyhow, Result};

use pinhole::config::{ColorCorrection, Config, Denoise, Gamma, WhiteBalance};

#[derive(clap::Args, Clone, Debug, Default)]
pub struct IspFlags {
    /// Demosaic method: bilinear, malvar, or quality (the best this build has).
    #[arg(long, value_name = "NAME")]
    pub demosaic: Option<String>,
    /// none | as-shot | grey-world | shades-of-grey | grey-edge | R,G,B
    #[arg(long, value_name = "MODE")]
    pub white_balance: Option<String>,
    /// none | camera (camera to sRGB through the DNG colour matrices)
    #[arg(long, value_name = "MODE")]
    pub color_matrix: Option<String>,
    /// linear | srgb
    #[arg(long, value_name = "CURVE")]
    pub gamma: Option<String>,
    /// off | auto | SIGMA (noise standard deviation in 8-bit units)
    #[arg(long, value_name = "MODE")]
    pub denoise: Option<String>,
    /// Undistort and rectify with this ROS camera_info or OpenCV YAML.
    #[arg(long, value_name = "FILE")]
    pub calibration: Option<PathBuf>,
    /// Do not undistort even when a calibration is known.
    #[arg(long)]
    pub no_undistort: bool,
    /// Rectified view: 0 keeps only valid pixels, 1 keeps every source pixel.
    #[arg(long, value_name = "0..1")]
    pub balance: Option<f64>,
    /// Skip black-level subtraction (samples keep their integer scale).
    #[arg(long)]
    pub no_black_level: bool,
}

impl IspFlags {
    /// Applies the flags over `cfg` and re-validates.
    pub fn apply(&self, cfg: &mut Config) -> Result<()> {
        let isp = &mut cfg.isp;
        if let Some(d) = &self.demosaic {
            isp.demosaic = d.clone();
        }
        if let Some(w) = &self.white_balance {
            isp.white_balance = WhiteBalance::parse(w).ok_or_else(|| {
                anyhow!(
                    "--white-balance `{w}`: use none, as-shot, grey-world, shades-of-grey, \
                     grey-edge or R,G,B"
                )
            })?;
        }
        if let Some(c) = &self.color_matrix {
            isp.color_matrix = match c.as_str() {
                "none" => ColorCorrection::None,
                "camera" => ColorCorrection::Camera,
                _ => return Err(anyhow!("--color-matrix `{c}`: use none or camera")),
            };
        }
        if let Some(g) = &self.gamma {
            isp.gamma = match g.as_str() {
                "linear" => Gamma::Linear,
                "srgb" => Gamma::Srgb,
                _ => return Err(anyhow!("--gamma `{g}`: use linear or srgb")),
            };
        }
        if let Some(d) = &self.denoise {
            isp.denoise = Denoise::parse(d)
                .ok_or_else(|| anyhow!("--denoise `{d}`: use off, auto, or a sigma (0-255)"))?;
        }
        if let Some(c) = &self.calibration {
            isp.undistort.calibration = Some(c.clone());
            isp.undistort.enabled = true;
        }
        if self.no_undistort {
            isp.undistort.enabled = false;
        }
        if let Some(b) = self.balance {
            isp.undistort.balance = b;
        }
        if self.no_black_level {
            isp.black_level = false;
        }
        cfg.validate()?;
        Ok(())
    }
}

/// The config from `--config`, or the defaults.
pub fn load_config(path: Option<&std::path::Path>) -> Result<Config> {
    Ok(match path {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    })
}
