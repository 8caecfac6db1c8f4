//! `pinhole quality`: image-quality reports against references. Each report prints a table,
//! or one JSON object with `--json`. The Kodak set is read from a directory you name (it is
//! not bundled); `../shared/data/kodak24` in this project's workspace.

use std::path::PathBuf;

use anyhow::Result;

use pinhole::isp::demosaic::Method;
use pinhole::isp::denoise::DenoiseMode;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub report: Report,
    /// One JSON object instead of a table.
    #[arg(long, global = true)]
    pub json: bool,
}

#[derive(clap::Subcommand)]
pub enum Report {
    /// Demosaic CPSNR on Kodak24 (RGGB mosaic of the 8-bit images, 10 px crop, mean of 24).
    Demosaic {
        /// Directory of kodim01..24.png.
        #[arg(long, default_value = "../shared/data/kodak24")]
        kodak: PathBuf,
        /// Methods to score (default: all).
        #[arg(long, value_delimiter = ',')]
        methods: Vec<String>,
    },
    /// Denoise PSNR on Kodak24 with seeded additive white Gaussian noise.
    Denoise {
        #[arg(long, default_value = "../shared/data/kodak24")]
        kodak: PathBuf,
        /// Noise sigmas in 8-bit units.
        #[arg(long, value_delimiter = ',', default_value = "10,25")]
        sigmas: Vec<f32>,
        /// Denoiser mode (see `pinhole::isp::denoise::DenoiseMode`).
        #[arg(long, default_value = "fast")]
        mode: String,
    },
    /// ColorChecker Delta E 2000 and auto-white-balance angular error on synthetic renders.
    Colour,
}

pub fn run(a: Args) -> Result<()> {
    match a.report {
        Report::Demosaic { kodak, methods } => {
            let methods: Vec<Method> = if methods.is_empty() {
                Method::ALL.to_vec()
            } else {
                methods
                    .iter()
                    .map(|m| {
                        Method::parse(m)
                            .ok_or_else(|| anyhow::anyhow!("--methods: `{m}` is not a method"))
                    })
                    .collect::<Result<_>>()?
            };
            let r = pinhole::quality::demosaic::kodak_cpsnr(&kodak, &methods)?;
            if a.json {
                println!("{}", r.to_json());
            } else {
                print!("{}", r.table());
            }
        }
        Report::Denoise {
            kodak,
            sigmas,
            mode,
        } => {
            let mode = DenoiseMode::parse(&mode)
                .ok_or_else(|| anyhow::anyhow!("--mode `{mode}` is not a denoiser mode"))?;
            let r = pinhole::quality::denoise::kodak_report(&kodak, &sigmas, mode)?;
            if a.json {
                println!("{}", serde_json::to_value(&r)?);
            } else {
                print!("{}", r.table());
            }
        }
        Report::Colour => {
            let r = pinhole::quality::colour::colour_report()?;
            if a.json {
                println!("{}", serde_json::to_value(&r)?);
            } else {
                print!("{}", r.table());
            }
        }
    }
    Ok(())
}
