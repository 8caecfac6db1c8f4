//! `pinhole develop`: one file through the ISP. RAW (DNG) input gets every stage; 8-bit RGB
//! input (PNG, TIFF, JPEG) gets only the RGB-domain stages (denoise, undistort), so the
//! denoiser and the rectification can be measured on standard images.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};

use pinhole::config::Encoding;
use pinhole::graph::bands::BandPool;
use pinhole::graph::sinks::encode;
use pinhole::isp::plan::IspPlan;

use super::isp_flags::{load_config, IspFlags};

#[derive(clap::Args)]
pub struct Args {
    /// A DNG, or an 8-bit RGB PNG/TIFF/JPEG.
    pub input: PathBuf,
    /// Output image; the extension picks PNG or JPEG.
    #[arg(short, long)]
    pub output: PathBuf,
    /// TOML config (flags override it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Band threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// JPEG quality (1-100).
    #[arg(long, default_value_t = 90)]
    pub quality: u8,
    #[command(flatten)]
    pub isp: IspFlags,
}

pub fn run(a: Args) -> Result<()> {
    let mut cfg = load_config(a.config.as_deref())?;
    a.isp.apply(&mut cfg)?;
    let frame = pinhole::app::load_input(&a.input, &mut cfg)?;
    let calibration = pinhole::app::calibration_for(&cfg, None)?;
    let plan = IspPlan::new(&cfg.isp, &frame.image(), calibration, a.threads)?;
    for n in &plan.notes {
        eprintln!("pinhole: note: {n}");
    }
    if cfg.isp.denoise == pinhole::config::Denoise::Auto {
        if let Some(sigma) = plan.frame_params(&frame.image())?.sigma {
            eprintln!(
                "pinhole: denoise auto: sigma {sigma:.1} (8-bit output units, from the noise in \
                 the input data)"
            );
        }
    }
    let pool = Arc::new(BandPool::new(a.threads));
    let rgb = plan.develop_frame(&pool.runner(), &frame)?;
    let enc = match a.output.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg") => {
            Encoding::Jpeg
        }
        Some(e) if e.eq_ignore_ascii_case("png") => Encoding::Png,
        _ => anyhow::bail!(
            "{}: name the output .png, .jpg or .jpeg",
            a.output.display()
        ),
    };
    let bytes = encode(
        &rgb.data,
        rgb.width as u32,
        rgb.height as u32,
        enc,
        a.quality,
    )?;
    std::fs::write(&a.output, bytes).with_context(|| format!("writing {}", a.output.display()))?;
    eprintln!(
        "pinhole: {} -> {} ({}x{})",
        a.input.display(),
        a.output.display(),
        rgb.width,
        rgb.height
    );
    Ok(())
}
