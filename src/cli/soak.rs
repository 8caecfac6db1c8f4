//! `pinhole soak`: replay a small synthetic recording in a loop, as fast as a subscriber in
//! another process takes the frames, through develop, undistort and the iceoryx2 publisher;
//! print RSS, descriptors and shared memory over time; fail (exit 1) if a frame was lost or
//! corrupted, or if any of them grew after warm-up. The job is `pinhole::soak`.
//!
//! The hidden `--subscriber CAMERA` mode is that subscriber process (acknowledging each frame
//! on stdout); with `--hold` it instead takes one frame, keeps it, and sleeps until killed
//! (the fault tests' reader that dies or stalls holding samples).

use anyhow::{bail, Context, Result};

use pinhole::soak::{self, SoakOptions, SoakReport, Usage};

#[derive(clap::Args)]
pub struct Args {
    /// Frames to publish.
    #[arg(long, default_value_t = 1_000_000)]
    pub frames: u64,
    /// Frame size (small frames soak the machinery, not the arithmetic).
    #[arg(long, default_value = "64x48")]
    pub size: String,
    /// Sample resource use every N frames (default: 50 samples over the run).
    #[arg(long)]
    pub every: Option<u64>,
    /// Leading share of the run not checked (allocator and caches settle), in percent.
    #[arg(long, default_value_t = 5.0)]
    pub warmup_percent: f64,
    /// RSS growth allowed after warm-up, in KiB.
    #[arg(long, default_value_t = 1024)]
    pub rss_slack_kib: u64,
    /// One JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// (internal) Be the soak's subscriber process for this camera.
    #[arg(long, hide = true)]
    pub subscriber: Option<String>,
    /// (internal) As the subscriber: hold one frame, answer a line on stdin with whether its
    /// bytes changed, sleep until killed.
    #[arg(long, hide = true)]
    pub hold: bool,
    /// (internal) Frames in the looped recording (the subscriber checks each loop's bytes).
    #[arg(long, hide = true, default_value_t = 1)]
    pub cycle: u64,
}

pub fn run(a: Args) -> Result<()> {
    if let Some(camera) = &a.subscriber {
        let mut out = std::io::stdout().lock();
        if a.hold {
            return Ok(soak::hold_and_sleep(
                camera,
                &mut std::io::stdin().lock(),
                &mut out,
            )?);
        }
        return Ok(soak::serve_subscriber(camera, a.frames, a.cycle, &mut out)?);
    }
    let (w, h) = a
        .size
        .split_once(['x', 'X'])
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .with_context(|| format!("--size `{}`: expected WIDTHxHEIGHT, e.g. 64x48", a.size))?;
    if !(0.0..100.0).contains(&a.warmup_percent) {
        bail!(
            "--warmup-percent {}: give a share in [0, 100)",
            a.warmup_percent
        );
    }
    let mut opts = SoakOptions::new(a.frames, w, h)?;
    if let Some(e) = a.every {
        opts.every = e;
    }
    opts.warmup_frames = (a.frames as f64 * a.warmup_percent / 100.0) as u64;
    opts.rss_slack_bytes = a.rss_slack_kib.saturating_mul(1024);
    opts.validate()?;

    let table = !a.json;
    if table {
        eprintln!(
            "soak: {} frames of {w}x{h} (develop, undistort, publish, a subscriber process), \
             sampled every {} frames, first {} frames warm-up",
            opts.frames, opts.every, opts.warmup_frames
        );
        println!("{}", header());
    }
    let report = soak::run(
        &opts,
        Box::new(move |u: &Usage| {
            if table {
                println!("{}", row(u));
            }
        }),
    )?;
    if a.json {
        let mut v = serde_json::to_value(&report)?;
        if let Some(g) = &report.graph {
            v["graph"] = g.to_json();
        }
        v["passed"] = serde_json::json!(report.passed());
        println!("{v}");
    } else {
        print_summary(&report);
    }
    if !report.passed() {
        bail!("soak failed: {}", report.failures.join("; "));
    }
    Ok(())
}

fn header() -> String {
    format!(
        "{:>10} {:>9} {:>10} {:>5} {:>9} {:>10} {:>10} {:>12} {:>8}",
        "frames",
        "time s",
        "RSS KiB",
        "fds",
        "shm files",
        "shm KiB",
        "shm rsv KiB",
        "sub RSS KiB",
        "sub fds"
    )
}

fn row(u: &Usage) -> String {
    format!(
        "{:>10} {:>9.1} {:>10} {:>5} {:>9} {:>10} {:>10} {:>12} {:>8}",
        u.frames,
        u.elapsed_s,
        u.rss_bytes / 1024,
        u.fds,
        u.shm_files,
        u.shm_bytes / 1024,
        u.shm_size_bytes / 1024,
        u.subscriber_rss_bytes / 1024,
        u.subscriber_fds
    )
}

fn print_summary(r: &SoakReport) {
    println!(
        "soak: {} frames {}x{} published in {:.1} s ({:.0} fps); subscriber received {}, lost {}, corrupt {}; \
         {} shared-memory files left after the end",
        r.published, r.width, r.height, r.wall_s, r.fps, r.received, r.lost, r.corrupt, r.shm_files_after
    );
    if let Some(g) = &r.graph {
        super::replay::print_report("soak graph", g);
    }
    if r.passed() {
        println!(
            "soak: passed: nothing lost; after warm-up fds and the ipc root unchanged, RSS within {} KiB",
            r.rss_slack_bytes / 1024
        );
    }
}
