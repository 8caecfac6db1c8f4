//! `pinhole synth`: renders a synthetic recording with ground truth (see `pinhole::synth`).

use anyhow::Context;
use pinhole::frame::BayerPattern;
use pinhole::synth::{SceneKind, SynthParams};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output directory (created; existing frame files are overwritten).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Sensor size WIDTHxHEIGHT (even numbers).
    #[arg(long, default_value = "1280x720")]
    pub size: String,
    /// Bayer pattern: rggb, bggr, grbg or gbrg.
    #[arg(long, default_value = "rggb")]
    pub pattern: String,
    /// Bits per sample, 8..=16.
    #[arg(long, default_value_t = 12)]
    pub bits: u8,
    /// Number of frames.
    #[arg(long, default_value_t = 3)]
    pub frames: usize,
    /// Frame rate for the recorded timestamps.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Scene: chessboard, checker, texture or mixed.
    #[arg(long, default_value = "mixed")]
    pub scene: String,
    /// Scene illuminant: d65, d50, d55, d75, a, f2.
    #[arg(long, default_value = "d65")]
    pub illuminant: String,
    /// Conversion gain, DN per electron (shot noise grows with it).
    #[arg(long, default_value_t = 1.0)]
    pub gain: f64,
    /// Read noise, DN RMS.
    #[arg(long, default_value_t = 2.0)]
    pub read_noise: f64,
    /// Black level in DN (default: 64 at 12 bits, scaled with the bit depth).
    #[arg(long)]
    pub black_level: Option<u16>,
    /// Fraction of the black-to-white range a white surface reaches.
    #[arg(long, default_value_t = 0.85)]
    pub exposure: f64,
    /// Sub-samples per pixel side (anti-aliasing).
    #[arg(long, default_value_t = 4)]
    pub supersample: usize,
    /// Seed for pose and noise (same seed, same bytes).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Camera name written into the DNGs and the index.
    #[arg(long, default_value = "pinhole synth")]
    pub camera: String,
    /// Render threads (the output does not depend on it).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (w, h) = args
        .size
        .split_once(['x', 'X'])
        .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
        .with_context(|| {
            format!(
                "--size `{}`: expected WIDTHxHEIGHT, e.g. 1280x720",
                args.size
            )
        })?;
    let mut p = SynthParams::new(w, h);
    p.pattern = BayerPattern::parse(&args.pattern).with_context(|| {
        format!(
            "--pattern `{}`: expected rggb, bggr, grbg or gbrg",
            args.pattern
        )
    })?;
    p.scene = SceneKind::parse(&args.scene).with_context(|| {
        format!(
            "--scene `{}`: expected chessboard, checker, texture or mixed",
            args.scene
        )
    })?;
    p.bits = args.bits;
    p.frames = args.frames;
    p.fps = args.fps;
    p.illuminant = args.illuminant;
    p.gain = args.gain;
    p.read_noise = args.read_noise;
    p.black_level = args
        .black_level
        .unwrap_or_else(|| SynthParams::default_black(args.bits));
    p.exposure = args.exposure;
    p.supersample = args.supersample;
    p.seed = args.seed;
    p.camera_name = args.camera;
    p.threads = args.threads.max(1);
    pinhole::synth::write_recording(&args.out, &p)?;
    println!(
        "wrote {} frame(s) {}x{} {} {}-bit to {}",
        p.frames,
        w,
        h,
        p.pattern,
        p.bits,
        args.out.display()
    );
    Ok(())
}
