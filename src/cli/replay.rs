//! `pinhole replay`: a recording through the stage graph, reporting frames, fps and per-stage
//! timing. Deterministic: the same recording and config give the same frame hashes.

use std::path::PathBuf;

use anyhow::Result;

use pinhole::config::Pacing;
use pinhole::graph::pipeline::RunReport;

use super::isp_flags::{load_config, IspFlags};

#[derive(clap::Args)]
pub struct Args {
    /// A recording directory (with recording.toml), one DNG, or a directory of DNGs.
    pub recording: PathBuf,
    /// TOML config (flags override it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// recorded | fixed | fast (default: the config's, which defaults to recorded).
    #[arg(long)]
    pub pacing: Option<String>,
    /// Frames per second for `--pacing fixed` and for directories without an index.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Start again after the last frame.
    #[arg(long = "loop")]
    pub looping: bool,
    /// Stop after this many frames.
    #[arg(long)]
    pub frames: Option<u64>,
    /// Write each frame here (PNG, or JPEG with the config's output.encode = "jpeg").
    #[arg(long)]
    pub output: Option<PathBuf>,
    /// Print each frame's FNV-1a 64 hash of its RGB bytes.
    #[arg(long)]
    pub hashes: bool,
    /// Band threads (default: the config's graph.threads).
    #[arg(long)]
    pub threads: Option<usize>,
    /// One JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub isp: IspFlags,
}

pub fn run(a: Args) -> Result<()> {
    let mut cfg = load_config(a.config.as_deref())?;
    a.isp.apply(&mut cfg)?;
    if let Some(p) = &a.pacing {
        cfg.source.pacing = match p.as_str() {
            "recorded" => Pacing::Recorded,
            "fixed" => Pacing::Fixed,
            "fast" => Pacing::Fast,
            _ => anyhow::bail!("--pacing `{p}`: use recorded, fixed or fast"),
        };
    }
    if a.rate.is_some() {
        cfg.source.rate = a.rate;
    }
    if a.looping {
        cfg.source.looping = true;
    }
    if let Some(t) = a.threads {
        cfg.graph.threads = t;
    }
    if let Some(o) = &a.output {
        cfg.output.dir = Some(o.clone());
    }
    cfg.validate()?;
    let out = pinhole::app::replay(&cfg, &a.recording, a.frames)?;
    let (report, hashes, recording) = (out.report, out.hashes, out.camera);
    if a.json {
        let mut v = report.to_json();
        v["recording"] = serde_json::json!(recording);
        if a.hashes {
            v["hashes"] = serde_json::json!(hashes
                .iter()
                .map(|(s, h)| serde_json::json!({"sequence": s, "fnv1a64": format!("{h:016x}")}))
                .collect::<Vec<_>>());
        }
        println!("{v}");
    } else {
        print_report(&recording, &report);
        if a.hashes {
            for (s, h) in &hashes {
                println!("frame {s:6}  fnv1a64 {h:016x}");
            }
        }
    }
    for w in &report.warnings {
        eprintln!("pinhole: skipped: {w}");
    }
    if let Some(e) = &report.error {
        anyhow::bail!("replay stopped: {e}");
    }
    Ok(())
}

pub fn print_report(name: &str, r: &RunReport) {
    println!(
        "{name}: {} frames out of {} in {:.3} s ({:.1} fps); {} bad, {} dropped, {} failed{}",
        r.frames_out,
        r.frames_in,
        r.wall.as_secs_f64(),
        r.fps(),
        r.frames_bad,
        r.frames_dropped,
        r.frames_failed,
        if r.driver_dropped > 0 {
            format!("; the camera's driver dropped {}", r.driver_dropped)
        } else {
            String::new()
        }
    );
    println!(
        "  {:<10} {:>8} {:>10} {:>10} {:>10} {:>8}",
        "stage", "frames", "median ms", "mean ms", "max ms", "queue"
    );
    for s in &r.stages {
        println!(
            "  {:<10} {:>8} {:>10.3} {:>10.3} {:>10.3} {:>8.2}",
            s.name,
            s.frames(),
            s.median_ms(),
            s.mean_ms(),
            s.max_ms(),
            s.mean_queue_depth()
        );
    }
}
