//! `pinhole bench`: times the full chain (black level, WB, demosaic, colour matrix, gamma,
//! [denoise], undistort) on a synthetic 12-bit frame or a recorded one, and, when the OpenCV
//! peer script is at hand, runs it in the same command so the two are compared side by side.
//!
//! Two numbers: `median_ms` is one frame through every stage in turn, each stage split into
//! bands over `--threads` (the latency, and what the peer measures); `fps` is the steady-state
//! throughput of the pipelined graph, where stages of consecutive frames overlap (between the
//! first and the last frame out; `fps_whole_run` also counts the graph's start-up). `--rounds` alternates
//! pinhole's frames with a run of the peer, so a host whose speed drifts (a shared VM's second
//! core comes and goes) slows both alike; each round's ratio is printed.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};

use pinhole::graph::bands::BandPool;
use pinhole::graph::pipeline::{self, GraphOptions};
use pinhole::graph::sinks::LocalSink;
use pinhole::isp::plan::IspPlan;
use pinhole::sources::replay::RepeatSource;

use super::isp_flags::{load_config, IspFlags};

#[derive(clap::Args)]
pub struct Args {
    /// Frame size of the synthetic input.
    #[arg(long, default_value = "1920x1080")]
    pub size: String,
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Timed frames (after one warm-up frame).
    #[arg(long, default_value_t = 30)]
    pub frames: u64,
    /// Time a recorded frame (a DNG or the first frame of a recording) instead.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// TOML config (flags override it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The peer script to run in the same command (default: ../shared/bench/opencv_isp.py when
    /// it exists); `none` to skip.
    #[arg(long)]
    pub peer: Option<String>,
    /// Rounds of (pinhole's frames, then the peer's): alternating them lets both see the same
    /// machine when its speed drifts (shared hosts do); medians are over all rounds.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// One JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub isp: IspFlags,
}

pub fn run(a: Args) -> Result<()> {
    let (w, h) = parse_size(&a.size)?;
    let mut cfg = load_config(a.config.as_deref())?;
    a.isp.apply(&mut cfg)?;
    let (frame, calibration, label) = match &a.input {
        Some(p) => {
            let rec = pinhole::recording::Recording::open(p)?;
            let first = rec.frames.first().context("the recording has no frames")?;
            let f = pinhole::raw::decode_file(&first.path)?;
            let cal = pinhole::app::calibration_for(&cfg, rec.calibration.as_deref())?;
            (f, cal, p.display().to_string())
        }
        None => {
            let f = pinhole::bench_input::bench_frame(w, h);
            let cal = if cfg.isp.undistort.enabled {
                Some(pinhole::bench_input::bench_calibration(w, h))
            } else {
                None
            };
            (f, cal, format!("synthetic {w}x{h} RGGB 12-bit"))
        }
    };
    let threads = a.threads.clamp(1, 64);
    let plan = Arc::new(IspPlan::new(
        &cfg.isp,
        &frame.image(),
        calibration,
        threads,
    )?);
    let frame = Arc::new(frame);

    // Latency: every stage in turn on this thread's runner, buffers allocated up front.
    let pool = Arc::new(BandPool::new(threads));
    let runner = pool.runner();
    let params = plan.frame_params(&frame.image())?;
    let mut plane = vec![0f32; plan.plane_len()];
    let mut dev_scratch: Vec<_> = (0..plan.bands).map(|_| plan.develop_scratch()).collect();
    let mut den_scratch: Vec<_> = (0..plan.bands).map(|_| plan.denoise_scratch()).collect();
    let mut rgb = vec![0u8; plan.width * plan.height * 3];
    let mut rgb2 = rgb.clone();
    let mut out = vec![0u8; plan.output_len()];
    let mut totals = Vec::new();
    let mut per_stage: Vec<(&str, Vec<f64>)> = vec![("develop", vec![])];
    if plan.denoise_enabled() {
        per_stage.push(("denoise", vec![]));
    }
    if plan.rectification.is_some() {
        per_stage.push(("undistort", vec![]));
    }
    let rounds = a.rounds.clamp(1, 100);
    let mut round_ms: Vec<(f64, Option<f64>)> = Vec::new();
    let mut peer = None;
    for _round in 0..rounds {
        let first = totals.len();
        for i in 0..=a.frames {
            let t0 = Instant::now();
            plan.develop(
                &runner,
                &frame.image(),
                &params,
                &mut plane,
                &mut rgb,
                &mut dev_scratch,
            );
            let t1 = Instant::now();
            let mut src = &rgb;
            let mut marks = vec![t1 - t0];
            if let Some(sigma) = params.sigma {
                plan.denoise(&runner, &rgb, sigma, &mut rgb2, &mut den_scratch);
                src = &rgb2;
                marks.push(t1.elapsed());
            }
            let t2 = Instant::now();
            if plan.rectification.is_some() {
                plan.undistort(&runner, src, &mut out);
                marks.push(t2.elapsed());
            }
            if i == 0 {
                continue; // warm-up: page faults, caches
            }
            totals.push(t0.elapsed().as_secs_f64() * 1e3);
            for (slot, d) in per_stage.iter_mut().zip(marks) {
                slot.1.push(d.as_secs_f64() * 1e3);
            }
        }
        let ours = median(&mut totals[first..].to_vec());
        let p = run_peer(
            a.peer.as_deref(),
            w,
            h,
            threads,
            a.frames,
            &cfg,
            a.input.is_some(),
        );
        let peer_ms = p
            .as_ref()
            .and_then(|p| p.get("median_ms"))
            .and_then(|v| v.as_f64());
        round_ms.push((ours, peer_ms));
        if p.is_some() {
            peer = p;
        }
    }
    drop(runner);
    drop(pool);
    let median_ms = median(&mut totals);

    // Throughput: the pipelined graph on the same frame. Steady state is measured between the
    // first and the last frame out: the run's start also allocates the graph's buffer pools and
    // scratch, which the first frames touch for the first time, and pays one full latency
    // before any frame overlaps another.
    let sink_len = plan.output_len();
    // Nanoseconds from `graph_start` to the first and the last frame out, and the count: the
    // sink's callback runs on the last stage's thread, so it only stores, no lock.
    let commits: Arc<[AtomicU64; 3]> = Arc::new(Default::default());
    let on_commit = Arc::clone(&commits);
    let graph_start = Instant::now();
    let report = pipeline::run(
        Arc::clone(&plan),
        Box::new(RepeatSource::new(Arc::clone(&frame), a.frames.max(1))),
        Box::new(move || {
            Ok(Box::new(LocalSink::discard(sink_len).with_callback(
                move |_, _| {
                    let ns = graph_start.elapsed().as_nanos() as u64;
                    let [first, last, count] = &*on_commit;
                    if count.fetch_add(1, Ordering::Relaxed) == 0 {
                        first.store(ns, Ordering::Relaxed);
                    }
                    last.store(ns, Ordering::Relaxed);
                },
            )))
        }),
        &GraphOptions {
            queue_depth: cfg.graph.queue_depth,
            ..GraphOptions::default()
        },
        Arc::new(AtomicBool::new(false)),
    )?;

    // The graph's threads are joined: their stores are visible here.
    let [first, last, count] = commits
        .as_ref()
        .each_ref()
        .map(|a| a.load(Ordering::Relaxed));
    let steady_fps = if count >= 3 && last > first {
        (count - 1) as f64 / ((last - first) as f64 * 1e-9)
    } else {
        // Too few frames for a steady state: the whole run's figure.
        report.fps()
    };
    let first_out_ms = (count > 0).then_some(first as f64 * 1e-6);

    let stages: Vec<serde_json::Value> = per_stage
        .iter_mut()
        .map(|(n, v)| serde_json::json!({"stage": n, "median_ms": round3(median(v))}))
        .collect();
    let mut result = serde_json::json!({
        "tool": "pinhole",
        "input": label,
        "size": format!("{}x{}", frame.width, frame.height),
        "threads": threads,
        "frames": a.frames,
        "demosaic": plan.demosaic.name(),
        "denoise": plan.denoise_enabled(),
        "undistort": plan.rectification.is_some(),
        "median_ms": round3(median_ms),
        "fps": round3(steady_fps),
        "fps_whole_run": round3(report.fps()),
        "first_frame_out_ms": first_out_ms.map(round3),
        "latency_fps": round3(1000.0 / median_ms),
        "stages": stages,
        "pipelined": report.to_json(),
    });
    result["rounds"] = serde_json::json!(round_ms
        .iter()
        .map(|(o, p)| serde_json::json!({
            "pinhole_ms": round3(*o),
            "peer_ms": p.map(round3),
            "speedup": p.map(|p| round3(p / o)),
        }))
        .collect::<Vec<_>>());
    let mut peer_all: Vec<f64> = round_ms.iter().filter_map(|r| r.1).collect();
    if let Some(p) = &mut peer {
        let pm = median(&mut peer_all);
        // The peer's median over all rounds (the last round's own JSON is kept beside it).
        p["median_ms"] = serde_json::json!(round3(pm));
        p["fps"] = serde_json::json!(round3(1000.0 / pm));
        result["peer"] = p.clone();
        result["speedup_vs_peer"] = serde_json::json!(round3(pm / median_ms));
    }
    if a.json {
        println!("{result}");
        return Ok(());
    }
    println!(
        "{label}, {threads} threads, demosaic {}: median {:.3} ms/frame ({:.1} fps latency-bound), \
         pipelined {:.1} fps steady ({:.1} over the whole run, first frame out after {:.0} ms)",
        plan.demosaic.name(),
        median_ms,
        1000.0 / median_ms,
        steady_fps,
        report.fps(),
        first_out_ms.unwrap_or(f64::NAN)
    );
    for (n, v) in &mut per_stage {
        println!("  {:<10} {:>8.3} ms", n, median(v));
    }
    for (i, (o, p)) in round_ms.iter().enumerate() {
        match p {
            Some(p) => println!(
                "  round {}: pinhole {o:.3} ms, peer {p:.3} ms ({:.2}x)",
                i + 1,
                p / o
            ),
            None => println!("  round {}: pinhole {o:.3} ms", i + 1),
        }
    }
    match &peer {
        Some(p) => println!(
            "peer {}: median {} ms/frame over the rounds -> pinhole is {}x the peer's speed",
            p.get("peer").and_then(|v| v.as_str()).unwrap_or("?"),
            p.get("median_ms")
                .map(|v| v.to_string())
                .unwrap_or("?".into()),
            result
                .get("speedup_vs_peer")
                .map(|v| v.to_string())
                .unwrap_or("?".into())
        ),
        None => println!("peer: not run (no peer script found, or --peer none)"),
    }
    Ok(())
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (w, h) = s
        .to_ascii_lowercase()
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<usize>().ok()?, h.parse::<usize>().ok()?)))
        .with_context(|| format!("--size `{s}`: write it as WIDTHxHEIGHT, e.g. 1920x1080"))?;
    if !(16..=16384).contains(&w) || !(16..=16384).contains(&h) || w % 2 != 0 || h % 2 != 0 {
        anyhow::bail!("--size {w}x{h}: each side must be even and in 16..=16384");
    }
    Ok((w, h))
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// Runs the OpenCV chain with the same size, threads and options; None when it is not there
/// or fails (the reason goes to stderr).
fn run_peer(
    peer: Option<&str>,
    w: usize,
    h: usize,
    threads: usize,
    frames: u64,
    cfg: &pinhole::config::Config,
    recorded: bool,
) -> Option<serde_json::Value> {
    let script = match peer {
        Some("none") => return None,
        Some(p) => PathBuf::from(p),
        None => {
            let p = PathBuf::from("../shared/bench/opencv_isp.py");
            if !p.exists() {
                return None;
            }
            p
        }
    };
    if recorded {
        eprintln!("pinhole: note: the peer always times its own synthetic frame of --size");
    }
    let mut cmd = std::process::Command::new("python3");
    cmd.arg(&script)
        .arg("--size")
        .arg(format!("{w}x{h}"))
        .arg("--threads")
        .arg(threads.to_string())
        .arg("--frames")
        .arg(frames.to_string());
    if cfg.isp.denoise != pinhole::config::Denoise::Off {
        cmd.arg("--denoise");
    }
    let out = match cmd.output() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("pinhole: peer {}: {e}", script.display());
            return None;
        }
    };
    if !out.status.success() {
        eprintln!(
            "pinhole: peer {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
}
