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
    /// Demosaic CPSNR on Kodak24 (RGGB mosaic of the 8-bit images, 10 px crop, mean of 24),
    /// on the synthetic saturated-colour set (the McMaster stand-in), and colour error near
    /// the edges of the synthetic edge scene.
    Demosaic {
        /// Directory of kodim01..24.png.
        #[arg(long, default_value = "../shared/data/kodak24")]
        kodak: PathBuf,
        /// Methods to score (default: all).
        #[arg(long, value_delimiter = ',')]
        methods: Vec<String>,
        /// Which reports: any of `kodak`, `saturated`, `edges`.
        #[arg(long, value_delimiter = ',', default_value = "kodak,saturated,edges")]
        sets: Vec<String>,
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
        Report::Demosaic {
            kodak,
            methods,
            sets,
        } => {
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
            demosaic_reports(&kodak, &methods, &sets, a.json)?;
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

fn demosaic_reports(
    kodak: &std::path::Path,
    methods: &[Method],
    sets: &[String],
    json: bool,
) -> Result<()> {
    use pinhole::quality::demosaic as q;
    for s in sets {
        if !["kodak", "saturated", "edges"].contains(&s.as_str()) {
            anyhow::bail!("--sets: `{s}` is not one of kodak, saturated, edges");
        }
    }
    let want = |n: &str| sets.iter().any(|s| s == n);
    let mut obj = serde_json::Map::new();
    if want("kodak") {
        let r = q::kodak_cpsnr(kodak, methods)?;
        if json {
            obj.insert("kodak".into(), r.to_json());
        } else {
            print!("{}", r.table());
        }
    }
    if want("saturated") {
        let r = q::score_set(
            "saturated stand-in (synthetic)",
            &q::saturated_set(),
            methods,
        );
        if json {
            obj.insert("saturated".into(), r.to_json());
        } else {
            println!();
            print!("{}", r.table());
            if let Some(mal) = r.mean(Method::Malvar) {
                print!("{:<16}", "vs malvar");
                for m in &r.methods {
                    print!(" {:>+10.2}", m.mean_cpsnr - mal);
                }
                println!();
            }
        }
    }
    if want("edges") {
        let scores = q::edge_artifact_score(&q::edge_scene(), methods);
        if json {
            obj.insert("edges".into(), serde_json::to_value(&scores)?);
        } else {
            println!("\nedge scene (chessboard + colour patches), within 2 px of edges:");
            for s in &scores {
                println!(
                    "{:<14} mean dE76 {:6.2}  p99 {:6.2}  mean chroma err {:6.2}",
                    s.method, s.mean_delta_e, s.p99_delta_e, s.mean_chroma_error
                );
            }
        }
    }
    if json {
        println!("{}", serde_json::Value::Object(obj));
    }
    Ok(())
}
