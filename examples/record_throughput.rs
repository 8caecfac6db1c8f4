//! Recorder throughput for 1920x1080 10-bit Bayer frames (V4L2 `RG10`: 10-bit samples in
//! 16-bit little-endian words), the one-off measurement behind the recorder's "30 fps without
//! drops" goal. No thresholds: it prints what it measured.
//!
//! `cargo run --example record_throughput -- DIR [FRAMES [BUFFERS]]` (DIR must not exist or be
//! empty; it is removed afterwards; BUFFERS is `RecorderOptions::buffers`, default 8). Three runs per directory:
//! - `flat out, sync`: push as fast as the writer takes frames (retrying a dropped push),
//!   with the default fsync per frame; frames/s and MB/s of DNG data written;
//! - `flat out, no sync`: the same without fsync;
//! - `paced 30 fps`: FRAMES frames at 30 fps (sync on), counting drops.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pinhole::frame::{BayerPattern, Packing, RawImage, RawMeta, SampleLayout, Samples};
use pinhole::recording::{FrameStamp, Pushed, Recorder, RecorderOptions};

const W: usize = 1920;
const H: usize = 1080;

struct Run<'a> {
    dir: &'a Path,
    frames: u64,
    buffers: usize,
    buf: &'a [u8],
    meta: &'a RawMeta,
}

fn run(r: &Run<'_>, sync: bool, paced: Option<f64>) {
    let Run {
        dir,
        frames,
        buffers,
        buf,
        meta,
    } = *r;
    let _ = std::fs::remove_dir_all(dir);
    let opts = RecorderOptions {
        camera: "throughput".into(),
        sync,
        buffers,
        ..RecorderOptions::default()
    };
    let mut rec = Recorder::create(dir, opts).expect("create");
    let img = RawImage {
        width: W,
        height: H,
        layout: SampleLayout::Cfa(BayerPattern::Rggb),
        samples: Samples::Packed {
            data: buf,
            stride: W * 2,
            packing: Packing::U16Le,
        },
        meta,
    };
    let start = Instant::now();
    let mut push_time = Duration::ZERO;
    let mut retries = 0u64;
    for k in 0..frames {
        if let Some(fps) = paced {
            let due = start + Duration::from_secs_f64(k as f64 / fps);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let stamp = FrameStamp {
            timestamp_ns: 1_000_000 + k * 33_333_333,
            sequence: k,
            exposure_s: Some(0.01),
            gain: Some(2.0),
            ..FrameStamp::default()
        };
        loop {
            let t = Instant::now();
            let pushed = rec.push(&img, stamp).expect("push");
            push_time += t.elapsed();
            if pushed == Pushed::Queued || paced.is_some() {
                break;
            }
            retries += 1;
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    let report = rec.finish().expect("finish");
    let wall = start.elapsed().as_secs_f64();
    assert_eq!(report.error, None);
    let mode = match (paced, sync) {
        (Some(f), _) => format!("paced {f} fps"),
        (None, true) => "flat out, sync".into(),
        (None, false) => "flat out, no sync".into(),
    };
    println!(
        "{:<40} {mode:<18} {:>4} frames in {wall:6.2} s: {:6.1} frames/s, {:6.1} MB/s written, \
         {} dropped, push {:.2} ms/frame{}",
        dir.display(),
        report.frames_written,
        report.frames_written as f64 / wall,
        report.bytes_written as f64 / wall / 1e6,
        report.frames_dropped,
        push_time.as_secs_f64() * 1e3 / frames as f64,
        if paced.is_none() {
            format!(", {retries} pushes retried")
        } else {
            String::new()
        }
    );
    let _ = std::fs::remove_dir_all(dir);
}

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().expect("usage: record_throughput DIR [FRAMES]"));
    let frames: u64 = args.next().map_or(150, |s| s.parse().expect("FRAMES"));
    let buffers: usize = args.next().map_or(8, |s| s.parse().expect("BUFFERS"));
    let meta = RawMeta::new("throughput", 10);
    // A driver's RG10 buffer: 10-bit values in little-endian u16s, not constant.
    let buf: Vec<u8> = (0..W * H)
        .flat_map(|i| (((i * 2_654_435_761) >> 7) as u16 & 0x3FF).to_le_bytes())
        .collect();
    let r = Run {
        dir: &dir,
        frames,
        buffers,
        buf: &buf,
        meta: &meta,
    };
    run(&r, true, None);
    run(&r, false, None);
    run(&r, true, Some(30.0));
}
