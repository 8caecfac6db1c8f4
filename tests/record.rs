//! The recorder as the `record` command uses it: DNG metadata that survives the round trip,
//! frames from `Vec<u16>` and driver-like packed buffers recorded and replayed, drops counted
//! when the queue is full, a full disk (a 2 MB tmpfs, five times, filling at different points)
//! ending the recording with every listed frame readable, and the index replaced atomically
//! even when the writer is killed midway.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use pinhole::config::{Config, Pacing};
use pinhole::frame::{
    BayerPattern, ColorMatrix, Packing, RawFrame, RawImage, RawMeta, SampleLayout, Samples,
};
use pinhole::recording::{
    write_atomic, FrameStamp, Pushed, Recorder, RecorderOptions, Recording, INDEX_FILE,
    STATUS_COMPLETE,
};

// Allocations made on threads that asked to be counted (the pushing thread only).
struct Counting;
thread_local! {
    static COUNT_HERE: Cell<bool> = const { Cell::new(false) };
}
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

fn counted() -> bool {
    COUNT_HERE.try_with(|c| c.get()).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counted() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counted() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// A fresh, absent scratch path under the target dir.
fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("record-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn meta(bits: u8) -> RawMeta {
    let mut m = RawMeta::new("test cam", bits);
    m.black_level = [64.0, 65.0, 66.0, 67.0];
    m.white_level = [((1u32 << bits) - 1) as f32; 4];
    m.as_shot_neutral = Some([0.5, 1.0, 0.75]);
    m.color_matrices = vec![ColorMatrix {
        illuminant: 21,
        xyz_to_camera: [[0.9, -0.25, -0.05], [-0.4, 1.25, 0.1], [-0.1, 0.2, 0.6]],
    }];
    m
}

/// Samples of frame `k`: every value reachable, different per frame.
fn samples(w: usize, h: usize, bits: u8, k: u64) -> Vec<u16> {
    let max = (1u32 << bits) - 1;
    (0..w * h)
        .map(|i| ((i as u64 * 7919 + k * 104_729) % (max as u64 + 1)) as u16)
        .collect()
}

/// MIPI CSI-2 RAW10 / RAW12 packing of one row (the inverse of `Packing::unpack_row`).
fn pack_mipi(row: &[u16], packing: Packing, out: &mut Vec<u8>) {
    match packing {
        Packing::Mipi10 => {
            for g in row.chunks(4) {
                let mut lo = 0u8;
                for i in 0..4 {
                    let s = g.get(i).copied().unwrap_or(0);
                    out.push((s >> 2) as u8);
                    lo |= ((s & 3) as u8) << (2 * i);
                }
                out.push(lo);
            }
        }
        Packing::Mipi12 => {
            for g in row.chunks(2) {
                let (a, b) = (g[0], g.get(1).copied().unwrap_or(0));
                out.extend([
                    (a >> 4) as u8,
                    (b >> 4) as u8,
                    (a & 15) as u8 | ((b & 15) << 4) as u8,
                ]);
            }
        }
        _ => unreachable!(),
    }
}

/// A driver-like buffer: rows packed, `pad` bytes of junk after each.
fn packed_buffer(data: &[u16], w: usize, packing: Packing, pad: usize) -> (Vec<u8>, usize) {
    let stride = packing.row_bytes(w) + pad;
    let mut buf = Vec::new();
    for row in data.chunks_exact(w) {
        pack_mipi(row, packing, &mut buf);
        buf.extend(std::iter::repeat_n(0xA5, pad));
    }
    assert_eq!(buf.len(), stride * (data.len() / w));
    (buf, stride)
}

fn stamp(k: u64) -> FrameStamp {
    FrameStamp {
        // CLOCK_MONOTONIC-like: far from zero, 33.3 ms apart.
        timestamp_ns: 5_000_000_000_000 + k * 33_333_333,
        sequence: 1000 + k,
        exposure_s: Some(0.001 * (k + 1) as f32 + 1e-5),
        gain: Some(1.0 + 0.137 * k as f32),
        ..FrameStamp::default()
    }
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs())
}

#[test]
fn dng_metadata_round_trips() {
    let d = scratch("dng");
    std::fs::create_dir_all(&d).unwrap();
    for (bits, layout) in [
        (10, SampleLayout::Cfa(BayerPattern::Rggb)),
        (12, SampleLayout::Cfa(BayerPattern::Gbrg)),
        (16, SampleLayout::Cfa(BayerPattern::Bggr)),
        (12, SampleLayout::Mono),
        (8, SampleLayout::Mono),
    ] {
        let (w, h) = (38, 22);
        let mut m = meta(bits);
        m.exposure_s = Some(1.0 / 30.0);
        m.gain = Some(1.234);
        if layout == SampleLayout::Mono {
            m.as_shot_neutral = None;
            m.color_matrices.clear();
        }
        let f = RawFrame {
            width: w,
            height: h,
            layout,
            data: samples(w, h, bits, 3),
            meta: m.clone(),
        };
        let p = d.join(format!("{bits}-{layout:?}.dng"));
        pinhole::raw::write_dng(&p, &f, &Default::default()).unwrap();
        let back = pinhole::raw::decode_file(&p).unwrap();
        let what = format!("{bits}-bit {layout:?}");
        assert_eq!(
            (back.width, back.height, back.layout),
            (w, h, layout),
            "{what}"
        );
        assert_eq!(back.data, f.data, "{what}");
        let b = &back.meta;
        assert_eq!(b.camera, "test cam", "{what}");
        assert_eq!(b.bits_per_sample, bits, "{what}");
        assert_eq!(b.black_level, m.black_level, "{what}");
        assert_eq!(b.white_level, m.white_level, "{what}");
        assert_eq!(b.exposure_s, Some(1.0 / 30.0), "{what}");
        assert!(close(b.gain.unwrap(), 1.234), "{what}: gain {:?}", b.gain);
        match layout {
            SampleLayout::Mono => {
                assert_eq!(b.as_shot_neutral, None, "{what}");
                assert!(b.color_matrices.is_empty(), "{what}");
            }
            _ => {
                let n = b.as_shot_neutral.unwrap();
                assert!(n.iter().zip([0.5, 1.0, 0.75]).all(|(&a, e)| close(a, e)));
                assert_eq!(b.color_matrices.len(), 1);
                assert_eq!(b.color_matrices[0].illuminant, 21);
                let got = b.color_matrices[0].xyz_to_camera.as_flattened().to_vec();
                let want = m.color_matrices[0].xyz_to_camera.as_flattened().to_vec();
                assert!(got.iter().zip(&want).all(|(a, e)| (a - e).abs() < 1e-4));
            }
        }
    }
    // LinearRgb is refused with a message, not written wrongly.
    let rgb = RawFrame {
        width: 2,
        height: 2,
        layout: SampleLayout::LinearRgb,
        data: vec![0; 12],
        meta: RawMeta::new("c", 8),
    };
    let e = pinhole::raw::encode_dng(&rgb, &Default::default()).unwrap_err();
    assert!(e.to_string().contains("LinearRgb"), "{e}");
}

fn options(camera: &str) -> RecorderOptions {
    RecorderOptions {
        camera: camera.into(),
        source: Some("/dev/video9 (test, platform:test-000)".into()),
        format: Some("pRAA".into()),
        fps: Some(30.0),
        ..RecorderOptions::default()
    }
}

/// Checks that `dir` is a complete recording of `frames` (expected samples and stamps).
fn check_recording(dir: &Path, frames: &[(Vec<u16>, FrameStamp)], bits: u8, layout: SampleLayout) {
    let r = Recording::open(dir).unwrap();
    assert_eq!(r.frames.len(), frames.len());
    for (entry, (data, st)) in r.frames.iter().zip(frames) {
        assert_eq!(entry.timestamp_ns, st.timestamp_ns);
        assert_eq!(entry.sequence, Some(st.sequence));
        assert_eq!(entry.exposure_s, st.exposure_s);
        assert_eq!(entry.gain, st.gain);
        let f = pinhole::raw::decode_file(&entry.path).unwrap();
        assert_eq!(f.layout, layout, "{}", entry.path.display());
        assert_eq!(f.meta.bits_per_sample, bits);
        assert!(&f.data == data, "{}: samples differ", entry.path.display());
        assert_eq!(f.meta.exposure_s, st.exposure_s, "{}", entry.path.display());
        assert!(close(f.meta.gain.unwrap(), st.gain.unwrap()));
    }
    for e in std::fs::read_dir(dir).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        assert!(
            !name.ends_with(".tmp"),
            "{name} left behind in {}",
            dir.display()
        );
    }
}

#[test]
fn records_u16_and_packed_frames_and_replays_them() {
    let (w, h) = (64, 40);
    type Case = (&'static str, u8, Option<Packing>, SampleLayout);
    let cases: [Case; 4] = [
        (
            "u16-rggb10",
            10,
            None,
            SampleLayout::Cfa(BayerPattern::Rggb),
        ),
        (
            "mipi10-bggr",
            10,
            Some(Packing::Mipi10),
            SampleLayout::Cfa(BayerPattern::Bggr),
        ),
        (
            "mipi12-grbg",
            12,
            Some(Packing::Mipi12),
            SampleLayout::Cfa(BayerPattern::Grbg),
        ),
        ("u16-mono12", 12, Some(Packing::U16Le), SampleLayout::Mono),
    ];
    for (name, bits, packing, layout) in cases {
        let dir = scratch(name);
        let cal = scratch(&format!("{name}-cal.yaml"));
        std::fs::write(&cal, "image_width: 64\n").unwrap();
        let mut opts = options("rec cam");
        opts.calibration = Some(cal.clone());
        let mut rec = Recorder::create(&dir, opts).unwrap();
        let m = meta(bits);
        let mut written = Vec::new();
        // Sequence gaps (the driver dropped frames 3, 4 and 9) must not matter to replay.
        for k in [0u64, 1, 2, 5, 6, 7, 8, 10] {
            let data = samples(w, h, bits, k);
            let st = stamp(k);
            let pushed = match packing {
                None => {
                    // Padded u16 rows, as a decoded frame with a stride would be.
                    let stride = w + 6;
                    let mut buf = vec![0xFFFF; stride * h];
                    for (y, row) in data.chunks_exact(w).enumerate() {
                        buf[y * stride..y * stride + w].copy_from_slice(row);
                    }
                    let img = RawImage {
                        width: w,
                        height: h,
                        layout,
                        samples: Samples::U16 { data: &buf, stride },
                        meta: &m,
                    };
                    rec.push(&img, st).unwrap()
                }
                Some(Packing::U16Le) => {
                    let stride = w * 2 + 16;
                    let mut buf = vec![0u8; stride * h];
                    for (y, row) in data.chunks_exact(w).enumerate() {
                        for (x, v) in row.iter().enumerate() {
                            buf[y * stride + 2 * x..][..2].copy_from_slice(&v.to_le_bytes());
                        }
                    }
                    let img = RawImage {
                        width: w,
                        height: h,
                        layout,
                        samples: Samples::Packed {
                            data: &buf,
                            stride,
                            packing: Packing::U16Le,
                        },
                        meta: &m,
                    };
                    rec.push(&img, st).unwrap()
                }
                Some(p) => {
                    let (buf, stride) = packed_buffer(&data, w, p, 12);
                    let img = RawImage {
                        width: w,
                        height: h,
                        layout,
                        samples: Samples::Packed {
                            data: &buf,
                            stride,
                            packing: p,
                        },
                        meta: &m,
                    };
                    rec.push(&img, st).unwrap()
                }
            };
            if pushed == Pushed::Queued {
                written.push((data, st));
            }
        }
        let report = rec.finish().unwrap();
        assert_eq!(report.error, None, "{name}");
        assert_eq!(report.frames_written, written.len() as u64, "{name}");
        assert_eq!(report.frames_written + report.frames_dropped, 8, "{name}");
        assert!(report.bytes_written > 0);
        check_recording(&dir, &written, bits, layout);

        let r = Recording::open(&dir).unwrap();
        assert_eq!(r.camera, "rec cam");
        assert_eq!(
            r.source.as_deref(),
            Some("/dev/video9 (test, platform:test-000)")
        );
        assert_eq!(r.format.as_deref(), Some("pRAA"));
        assert_eq!(r.fps, Some(30.0));
        assert_eq!(r.status.as_deref(), Some(STATUS_COMPLETE));
        assert_eq!(r.frames_dropped, Some(report.frames_dropped));
        let copied = r.calibration.clone().unwrap();
        assert_eq!(copied.parent(), Some(dir.as_path()));
        assert_eq!(std::fs::read(&copied).unwrap(), b"image_width: 64\n");
        let f = pinhole::raw::decode_file(&r.frames[0].path).unwrap();
        assert_eq!(f.meta.camera, "rec cam");
        assert_eq!(f.meta.black_level, m.black_level);

        if layout != SampleLayout::Mono {
            // Replay, as `pinhole replay` runs it, paced by the recorded timestamps.
            let mut cfg = Config::default();
            cfg.isp.undistort.enabled = false;
            cfg.source.pacing = Pacing::Recorded;
            let out = pinhole::app::replay(&cfg, &dir, None).unwrap();
            assert_eq!(out.report.error, None, "{name}");
            assert_eq!(out.report.frames_out, written.len() as u64, "{name}");
        }
    }
}

#[test]
fn refuses_a_non_empty_directory_and_frames_that_change() {
    let dir = scratch("refuse");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("old.dng"), b"x").unwrap();
    let e = Recorder::create(&dir, RecorderOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("not empty") && e.contains("record-refuse"),
        "{e}"
    );

    let dir = scratch("change");
    let mut rec = Recorder::create(&dir, RecorderOptions::default()).unwrap();
    let m = meta(10);
    let a = samples(16, 8, 10, 0);
    fn img<'a>(
        data: &'a [u16],
        w: usize,
        h: usize,
        layout: SampleLayout,
        m: &'a RawMeta,
    ) -> RawImage<'a> {
        RawImage {
            width: w,
            height: h,
            layout,
            samples: Samples::U16 { data, stride: w },
            meta: m,
        }
    }
    let rggb = SampleLayout::Cfa(BayerPattern::Rggb);
    assert_eq!(
        rec.push(&img(&a, 16, 8, rggb, &m), stamp(0)).unwrap(),
        Pushed::Queued
    );
    let e = rec
        .push(&img(&a, 8, 8, rggb, &m), stamp(1))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("16x8 RGGB 10-bit") && e.contains("8x8 RGGB 10-bit"),
        "{e}"
    );
    let e = rec
        .push(&img(&a, 16, 8, SampleLayout::Mono, &m), stamp(1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("mono"), "{e}");
    let e = rec
        .push(&img(&a, 16, 8, rggb, &meta(12)), stamp(1))
        .unwrap_err();
    assert!(e.to_string().contains("12-bit"), "{e}");
    // Time must move forward; the refused frame costs nothing and recording goes on.
    let e = rec.push(&img(&a, 16, 8, rggb, &m), stamp(0)).unwrap_err();
    assert!(e.to_string().contains("timestamps must increase"), "{e}");
    // A driver's 0 exposure or NaN gain is "unknown", not a value that breaks the index.
    let unknown = FrameStamp {
        exposure_s: Some(0.0),
        gain: Some(f32::NAN),
        ..stamp(1)
    };
    assert_eq!(
        rec.push(&img(&a, 16, 8, rggb, &m), unknown).unwrap(),
        Pushed::Queued
    );
    let report = rec.finish().unwrap();
    assert_eq!((report.frames_written, report.error), (2, None));
    let r = Recording::open(&dir).unwrap();
    assert_eq!(r.frames.len(), 2);
    assert_eq!((r.frames[1].exposure_s, r.frames[1].gain), (None, None));
}

#[test]
fn a_full_queue_drops_and_counts_and_loses_nothing_queued() {
    let dir = scratch("queue");
    let (w, h) = (512, 512);
    let opts = RecorderOptions {
        buffers: 2,
        frame_size: Some((w, h)),
        ..RecorderOptions::default()
    };
    let mut rec = Recorder::create(&dir, opts).unwrap();
    let m = meta(12);
    let frames: Vec<Vec<u16>> = (0..4).map(|k| samples(w, h, 12, k)).collect();
    let mut queued = Vec::new();
    let mut dropped = 0;
    let mut allocs = 0;
    let mut k = 0u64;
    // Pushing as fast as memcpy goes outruns an encoder that also fsyncs; stop after a few
    // drops (bounded, in case the disk is unexpectedly fast).
    while dropped < 5 && k < 5000 {
        let data = &frames[(k % 4) as usize];
        let img = RawImage {
            width: w,
            height: h,
            layout: SampleLayout::Cfa(BayerPattern::Grbg),
            samples: Samples::U16 { data, stride: w },
            meta: &m,
        };
        let st = FrameStamp {
            timestamp_ns: 1_000 + k * 1_000,
            sequence: k,
            ..FrameStamp::default()
        };
        // Count the pushing thread's allocations after the first push (the pool is made from
        // options here, so the first frame only sends the recording's metadata).
        COUNT_HERE.with(|c| c.set(k > 0));
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let pushed = rec.push(&img, st).unwrap();
        allocs += ALLOCATIONS.load(Ordering::Relaxed) - before;
        COUNT_HERE.with(|c| c.set(false));
        match pushed {
            Pushed::Queued => queued.push(k),
            Pushed::Dropped => dropped += 1,
        }
        k += 1;
    }
    assert_eq!(allocs, 0, "push allocated in steady state");
    assert!(dropped > 0, "no frame was dropped in {k} pushes");
    assert_eq!(rec.dropped(), dropped);
    let report = rec.finish().unwrap();
    assert_eq!(report.error, None);
    assert_eq!(report.frames_dropped, dropped);
    assert_eq!(report.frames_written, queued.len() as u64);
    assert_eq!(report.frames_written + report.frames_dropped, k);
    let r = Recording::open(&dir).unwrap();
    assert_eq!(r.frames_dropped, Some(dropped));
    let seqs: Vec<u64> = r.frames.iter().map(|f| f.sequence.unwrap()).collect();
    assert_eq!(
        seqs, queued,
        "the index lists exactly the queued frames, in order"
    );
    for f in &r.frames {
        let s = f.sequence.unwrap();
        let got = pinhole::raw::decode_file(&f.path).unwrap();
        assert!(got.data == frames[(s % 4) as usize], "frame {s} differs");
    }
    // Every skipped sequence number between written frames is a drop here (those after the
    // last written frame are not gaps).
    let trailing = k - 1 - queued[queued.len() - 1];
    assert_eq!(report.sequence_gaps, dropped - trailing);
}

/// Unmounts (and removes) the tmpfs when the test ends, passed or not.
struct Mounted(PathBuf);
impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

#[test]
fn a_full_disk_stops_the_recording_and_keeps_every_finished_frame() {
    // Five fresh 2 MB disks, each filled by frames of another size with the index rewritten at
    // another interval, so the disk runs out at different points (inside a frame, inside an
    // index rewrite, with more or fewer frames listed): every time a clean stop, and every
    // listed frame reads back.
    let runs = [
        (256, 192, 4),
        (200, 150, 1),
        (320, 240, 7),
        (128, 96, 16),
        (240, 176, 3),
    ];
    for (run, &(w, h, index_every)) in runs.iter().enumerate() {
        if !fill_a_tmpfs(run, w, h, index_every) {
            return;
        }
    }
}

/// Records into a fresh 2 MB tmpfs until the disk is full and checks what is left; false when
/// skipped (not root).
fn fill_a_tmpfs(run: usize, w: usize, h: usize, index_every: u64) -> bool {
    let mnt = scratch(&format!("tmpfs{run}"));
    std::fs::create_dir_all(&mnt).unwrap();
    let out = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
        .arg(&mnt)
        .output();
    let mounted = match out {
        Ok(o) if o.status.success() => Mounted(mnt.clone()),
        other => {
            let why = match other {
                Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_string(),
                Err(e) => e.to_string(),
            };
            if is_root() {
                panic!("cannot mount a tmpfs at {} as root: {why}", mnt.display());
            }
            eprintln!(
                "SKIPPED a_full_disk_stops_the_recording...: mounting a tmpfs needs root ({why}); \
                 CI runs this test as root"
            );
            return false;
        }
    };
    let dir = mounted.0.join("rec");
    // 12-bit at 256x192: 73.7 kB a frame, about 27 fit.
    let opts = RecorderOptions {
        index_every,
        ..options("full disk cam")
    };
    let mut rec = Recorder::create(&dir, opts).unwrap();
    let m = meta(12);
    let frames: Vec<Vec<u16>> = (0..3).map(|k| samples(w, h, 12, k)).collect();
    let mut error = None;
    let mut queued = 0u64;
    for k in 0..1000u64 {
        let img = RawImage {
            width: w,
            height: h,
            layout: SampleLayout::Cfa(BayerPattern::Rggb),
            samples: Samples::U16 {
                data: &frames[(k % 3) as usize],
                stride: w,
            },
            meta: &m,
        };
        match rec.push(&img, stamp(k)) {
            Ok(Pushed::Queued) => queued += 1,
            Ok(Pushed::Dropped) => std::thread::sleep(Duration::from_millis(2)),
            Err(e) => {
                error = Some(e);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let error = error.expect("push never reported the full disk");
    let msg = error.to_string();
    match &error {
        pinhole::Error::Io { source, .. } => {
            assert_eq!(source.kind(), std::io::ErrorKind::StorageFull, "{msg}")
        }
        e => panic!("not an I/O error: {e}"),
    }
    assert!(
        msg.contains("No space left") && msg.contains("complete frames"),
        "{msg}"
    );
    let report = rec.finish().unwrap();
    eprintln!("full disk: push said: {msg}\nreport: {report:?}");
    let reported = report.error.clone().expect("finish reports the error");
    assert!(reported.contains("No space left"), "{reported}");
    assert!(report.frames_written > 5, "{report:?}");
    assert!(report.frames_written < queued, "{report:?}");
    assert_eq!(
        report.frames_written + report.frames_lost + 1,
        queued,
        "{report:?}"
    );

    // No temp or partial files; the index opens and lists only frames that decode.
    let mut dngs = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        assert!(!name.ends_with(".tmp"), "{name} left behind");
        if name.ends_with(".dng") {
            dngs.push(name);
        }
    }
    let r = Recording::open(&dir).unwrap();
    let final_index = !reported.contains("final index could not be written");
    if final_index {
        assert_eq!(r.frames.len() as u64, report.frames_written);
        assert!(
            r.status.as_deref().unwrap().starts_with("failed: "),
            "{:?}",
            r.status
        );
        assert_eq!(dngs.len(), r.frames.len(), "every frame file is listed");
    } else {
        eprintln!("note: the final index did not fit; the previous one is checked");
        assert!(!r.frames.is_empty() && r.frames.len() as u64 <= report.frames_written);
    }
    for f in &r.frames {
        // Frame k was pushed with sequence 1000 + k and samples frames[k % 3].
        let k = f.sequence.unwrap() - 1000;
        assert_eq!(f.timestamp_ns, stamp(k).timestamp_ns);
        let got = pinhole::raw::decode_file(&f.path).unwrap();
        assert!(
            got.data == frames[(k % 3) as usize],
            "{} differs",
            f.path.display()
        );
    }
    let mut cfg = Config::default();
    cfg.isp.undistort.enabled = false;
    cfg.source.pacing = Pacing::Fast;
    let out = pinhole::app::replay(&cfg, &dir, None).unwrap();
    assert_eq!(out.report.frames_out, r.frames.len() as u64);
    eprintln!(
        "full disk run {run} ({w}x{h}, index every {index_every}): {} frames written, {} listed",
        report.frames_written,
        r.frames.len()
    );
    drop(mounted);
    true
}

#[test]
fn a_failed_index_rewrite_leaves_the_previous_index() {
    let dir = scratch("atomic");
    let mut rec = Recorder::create(&dir, RecorderOptions::default()).unwrap();
    let m = meta(10);
    let data = samples(8, 4, 10, 0);
    let img = RawImage {
        width: 8,
        height: 4,
        layout: SampleLayout::Cfa(BayerPattern::Rggb),
        samples: Samples::U16 {
            data: &data,
            stride: 8,
        },
        meta: &m,
    };
    for k in 0..3 {
        rec.push(&img, stamp(k)).unwrap();
    }
    rec.finish().unwrap();
    let index = dir.join(INDEX_FILE);
    let before = std::fs::read(&index).unwrap();

    // A write that fails halfway: the temp file goes, the index is untouched.
    let e = write_atomic(&index, true, |f| {
        use std::io::Write;
        f.write_all(&before[..before.len() / 2])?;
        Err(std::io::Error::other("simulated failure"))
    })
    .unwrap_err();
    assert!(e.to_string().contains("simulated failure"), "{e}");
    assert_eq!(std::fs::read(&index).unwrap(), before);
    assert!(!dir.join("recording.toml.tmp").exists());

    // A writer killed midway: a child process writes half an index and is killed.
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "killed_index_writer",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("PINHOLE_KILL_INDEX", &index)
        .spawn()
        .unwrap();
    let tmp = dir.join("recording.toml.tmp");
    let mut waited = 0;
    while !std::fs::metadata(&tmp).is_ok_and(|m| m.len() > 0) && waited < 2000 {
        std::thread::sleep(Duration::from_millis(5));
        waited += 1;
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(tmp.exists(), "the child never started writing");
    assert_eq!(std::fs::read(&index).unwrap(), before);
    let r = Recording::open(&dir).unwrap();
    assert_eq!(r.frames.len(), 3);
    assert_eq!(r.status.as_deref(), Some(STATUS_COMPLETE));
}

/// The child of the test above: writes half an index and waits to be killed.
#[test]
fn killed_index_writer() {
    let Some(index) = std::env::var_os("PINHOLE_KILL_INDEX") else {
        return;
    };
    let index = PathBuf::from(index);
    let _ = write_atomic(&index, false, |f| {
        use std::io::Write;
        f.write_all(b"camera = \"half\"\n[[frames]]\nfile = \"fr")?;
        f.flush()?;
        std::thread::sleep(Duration::from_secs(60));
        Ok(())
    });
    panic!("should have been killed");
}

/// The value of `tag` in a directory of a DNG we wrote (little-endian), as text or numbers.
fn tag_text(t: &pinhole::raw::tiff::Tiff<'_>, dir: usize, tag: u16) -> String {
    let e = t.ifds[dir]
        .get(tag)
        .unwrap_or_else(|| panic!("tag {tag} missing from directory {dir}"));
    t.ascii(e)
}
fn tag_reals(t: &pinhole::raw::tiff::Tiff<'_>, dir: usize, tag: u16) -> Vec<f64> {
    let e = t.ifds[dir]
        .get(tag)
        .unwrap_or_else(|| panic!("tag {tag} missing from directory {dir}"));
    t.reals(e).unwrap()
}

/// What a raw developer needs, as the recorder is told it: sensor name, colour matrix and its
/// illuminant, levels, per-frame and recording-wide white balance, wall-clock dates (given and
/// derived), the monotonic stamp in XMP; and our reader reads the frame back unchanged.
#[test]
fn recorded_dngs_carry_the_sensor_the_balance_and_the_time() {
    use pinhole::raw::dng::*;
    let dir = scratch("dng-tags");
    let matrix = [0.8, -0.2, -0.1, -0.4, 1.3, 0.1, -0.05, 0.2, 0.55];
    let opts = RecorderOptions {
        sensor: Some("imx999".into()),
        color_matrix: Some(matrix),
        illuminant: 17,
        black_level: Some([60.0, 61.0, 62.0, 63.0]),
        white_level: Some(1000.0),
        wb_gains: Some([1.5, 1.0, 2.5]),
        ..options("tag cam")
    };
    let mut rec = Recorder::create(&dir, opts).unwrap();
    let (w, h, bits) = (20, 10, 10);
    // The frame's own levels and matrix are overridden by the options.
    let m = meta(bits);
    let data: Vec<u16> = samples(w, h, bits, 1)
        .iter()
        .map(|&v| v.min(1000))
        .collect();
    let img = RawImage {
        width: w,
        height: h,
        layout: SampleLayout::Cfa(BayerPattern::Gbrg),
        samples: Samples::U16 {
            data: &data,
            stride: w,
        },
        meta: &m,
    };
    let given = FrameStamp {
        wb_gains: Some([2.0, 1.0, 4.0]),
        wall_ns: Some(1_709_251_198_123_456_789),
        ..stamp(0)
    };
    let before = pinhole::clock::wall_ns();
    assert_eq!(rec.push(&img, given).unwrap(), Pushed::Queued);
    assert_eq!(rec.push(&img, stamp(1)).unwrap(), Pushed::Queued);
    let after = pinhole::clock::wall_ns();
    assert!(rec.notes().is_empty(), "{:?}", rec.notes());
    let report = rec.finish().unwrap();
    assert_eq!((report.frames_written, report.error), (2, None));
    assert!(report.notes.is_empty(), "{:?}", report.notes);

    let r = Recording::open(&dir).unwrap();
    for (k, entry) in r.frames.iter().enumerate() {
        let st = if k == 0 { given } else { stamp(1) };
        let bytes = std::fs::read(&entry.path).unwrap();
        let t = pinhole::raw::tiff::Tiff::parse(&bytes, &entry.path).unwrap();
        assert_eq!(t.ifds.len(), 2, "IFD0 and EXIF");
        assert_eq!(tag_text(&t, 0, MAKE), "pinhole");
        assert_eq!(tag_text(&t, 0, MODEL), "imx999");
        assert_eq!(tag_text(&t, 0, UNIQUE_CAMERA_MODEL), "tag cam");
        assert_eq!(tag_text(&t, 0, SOFTWARE), "pinhole record");
        assert_eq!(tag_reals(&t, 0, DNG_VERSION), [1.0, 4.0, 0.0, 0.0]);
        assert_eq!(tag_reals(&t, 0, ORIENTATION), [1.0]);
        assert_eq!(tag_reals(&t, 0, CFA_PATTERN), [1.0, 2.0, 0.0, 1.0], "GBRG");
        assert_eq!(tag_reals(&t, 0, BLACK_LEVEL), [60.0, 61.0, 62.0, 63.0]);
        assert_eq!(tag_reals(&t, 0, BLACK_LEVEL_REPEAT_DIM), [2.0, 2.0]);
        assert_eq!(tag_reals(&t, 0, WHITE_LEVEL), [1000.0]);
        assert_eq!(tag_reals(&t, 0, CALIBRATION_ILLUMINANT_1), [17.0]);
        let cm = tag_reals(&t, 0, COLOR_MATRIX_1);
        assert!(cm
            .iter()
            .zip(matrix)
            .all(|(a, b)| (a - b as f64).abs() < 1e-4));
        // Frame 0 its own gains, frame 1 the recording's: AsShotNeutral = G / gains.
        let neutral = if k == 0 {
            [0.5, 1.0, 0.25]
        } else {
            [1.0 / 1.5, 1.0, 0.4]
        };
        let n = tag_reals(&t, 0, AS_SHOT_NEUTRAL);
        assert!(
            n.iter().zip(neutral).all(|(a, b)| (a - b).abs() < 1e-6),
            "{n:?}"
        );
        let exposure = tag_reals(&t, 1, EXPOSURE_TIME)[0];
        assert_eq!(exposure as f32, st.exposure_s.unwrap());
        let iso = tag_reals(&t, 1, ISO)[0];
        assert_eq!(iso, (st.gain.unwrap() * 100.0).round() as f64);
        // Dates: the given instant, or push time less the frame's age (a test stamp is not
        // CLOCK_MONOTONIC, so push time), in UTC.
        let date = tag_text(&t, 1, DATE_TIME_ORIGINAL);
        assert_eq!(tag_text(&t, 0, DATE_TIME), date);
        assert_eq!(tag_text(&t, 1, OFFSET_TIME_ORIGINAL), "+00:00");
        let sub = tag_text(&t, 1, SUB_SEC_TIME_ORIGINAL);
        if k == 0 {
            assert_eq!(
                (date.as_str(), sub.as_str()),
                ("2024:02:29 23:59:58", "123456")
            );
        } else {
            let secs = |ns: u64| ns / 1_000_000_000;
            let written = unix_seconds(&date);
            assert!(
                (secs(before)..=secs(after)).contains(&written),
                "{date} is not between {before} and {after}"
            );
            assert_eq!(sub.len(), 6);
        }
        let xmp = t.ifds[0].get(XMP).unwrap();
        let xmp = String::from_utf8_lossy(&bytes[xmp.start..xmp.start + xmp.len]).into_owned();
        assert!(
            xmp.contains(&format!("pinhole:MonotonicNs=\"{}\"", st.timestamp_ns))
                && xmp.contains(&format!("pinhole:Sequence=\"{}\"", st.sequence)),
            "{xmp}"
        );

        let f = pinhole::raw::decode_file(&entry.path).unwrap();
        assert!(f.data == data, "samples differ");
        assert_eq!(f.layout, SampleLayout::Cfa(BayerPattern::Gbrg));
        assert_eq!(f.meta.camera, "tag cam");
        assert_eq!(f.meta.black_level, [60.0, 61.0, 62.0, 63.0]);
        assert_eq!(f.meta.white_level, [1000.0; 4]);
        assert_eq!(f.meta.exposure_s, st.exposure_s);
        assert!(close(f.meta.gain.unwrap(), st.gain.unwrap()));
        let n = f.meta.as_shot_neutral.unwrap();
        assert!(n
            .iter()
            .zip(neutral)
            .all(|(a, b)| (*a as f64 - b).abs() < 1e-6));
        assert_eq!(f.meta.color_matrices.len(), 1);
        assert_eq!(f.meta.color_matrices[0].illuminant, 17);
    }

    // Values no DNG could carry are refused up front, with the value named.
    for (opts, what) in [
        (
            RecorderOptions {
                color_matrix: Some([1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0]),
                ..RecorderOptions::default()
            },
            "singular",
        ),
        (
            RecorderOptions {
                wb_gains: Some([1.0, 0.0, 1.0]),
                ..RecorderOptions::default()
            },
            "positive",
        ),
        (
            RecorderOptions {
                white_level: Some(f32::NAN),
                ..RecorderOptions::default()
            },
            "white level",
        ),
    ] {
        let e = Recorder::create(&scratch("dng-bad"), opts).err().unwrap();
        assert!(e.to_string().contains(what), "{e}");
    }
    // A white level above the frame's bit depth is refused at the first frame.
    let mut rec = Recorder::create(
        &scratch("dng-white"),
        RecorderOptions {
            white_level: Some(4095.0),
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    let e = rec.push(&img, stamp(0)).unwrap_err();
    assert!(e.to_string().contains("10-bit"), "{e}");
}

/// Seconds since the Unix epoch of an EXIF `YYYY:MM:DD HH:MM:SS` in UTC (days from civil date
/// by counting, so the test does not share the writer's arithmetic).
fn unix_seconds(date: &str) -> u64 {
    let n: Vec<u64> = date.split([':', ' ']).map(|p| p.parse().unwrap()).collect();
    let leap = |y: u64| (y.is_multiple_of(4) && !y.is_multiple_of(100)) || y.is_multiple_of(400);
    let mut days: u64 = (1970..n[0]).map(|y| if leap(y) { 366 } else { 365 }).sum();
    let months = [31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31];
    for (i, d) in months.iter().enumerate().take(n[1] as usize - 1) {
        days += d + u64::from(i == 1 && leap(n[0]));
    }
    days += n[2] - 1;
    days * 86_400 + n[3] * 3600 + n[4] * 60 + n[5]
}

/// The colour bars of vivid's and vimc's test pattern (75%: white, yellow, cyan, green,
/// magenta, red, blue, black), as a sensor with unequal channel sensitivities sees them,
/// recorded with the white balance that undoes them. `.ci/run` then has LibRaw develop these
/// files (`tools/dng/check.py --bars 8 target/dng-check/*/*.dng`): a wrong CFA pattern, white
/// balance or level there shows as wrong bars. Here: the samples and the tags that make it so.
#[test]
fn colour_bar_recordings_for_the_dng_checker() {
    let target = Path::new(env!("CARGO_TARGET_TMPDIR")).parent().unwrap();
    let root = target.join("dng-check");
    // Sensor channel sensitivities (R, G, B) and the gains that balance them.
    let response = [0.5f32, 1.0, 0.7];
    let gains = response.map(|r| 1.0 / r);
    // Linear value of 75% bars (sRGB-encoded 0.75).
    let on = ((0.75f32 + 0.055) / 1.055).powf(2.4);
    let bars: [[f32; 3]; 8] = [
        [1.0, 1.0, 1.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 1.0],
        [0.0, 1.0, 0.0],
        [1.0, 0.0, 1.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0],
    ];
    for (name, pattern, bits, black, per_frame) in [
        ("bggr10", BayerPattern::Bggr, 10u8, 64.0f32, true),
        ("grbg12", BayerPattern::Grbg, 12, 256.0, false),
    ] {
        let dir = root.join(name);
        let _ = std::fs::remove_dir_all(&dir);
        let white = ((1u32 << bits) - 1) as f32;
        let (w, h) = (160, 48);
        let data: Vec<u16> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let c = pattern.color_at(x, y);
                let v = bars[x * 8 / w][c] * on * response[c];
                (black + v * (white - black)).round() as u16
            })
            .collect();
        let opts = RecorderOptions {
            sensor: Some("colour-bar sensor".into()),
            black_level: Some([black; 4]),
            white_level: Some(white),
            wb_gains: (!per_frame).then_some(gains),
            ..options("bars")
        };
        let mut rec = Recorder::create(&dir, opts).unwrap();
        let m = RawMeta::new("bars", bits);
        let img = RawImage {
            width: w,
            height: h,
            layout: SampleLayout::Cfa(pattern),
            samples: Samples::U16 {
                data: &data,
                stride: w,
            },
            meta: &m,
        };
        for k in 0..2 {
            let st = FrameStamp {
                wb_gains: per_frame.then_some(gains),
                ..stamp(k)
            };
            assert_eq!(rec.push(&img, st).unwrap(), Pushed::Queued);
        }
        let report = rec.finish().unwrap();
        assert_eq!((report.frames_written, report.error), (2, None));
        // No colour matrix was given: the fallback is used and said.
        assert_eq!(report.notes.len(), 1, "{:?}", report.notes);
        assert!(report.notes[0].contains("sRGB"), "{:?}", report.notes);
        let r = Recording::open(&dir).unwrap();
        let f = pinhole::raw::decode_file(&r.frames[1].path).unwrap();
        assert!(f.data == data);
        assert_eq!(f.layout, SampleLayout::Cfa(pattern));
        let n = f.meta.as_shot_neutral.unwrap();
        assert!(
            n.iter().zip(response).all(|(a, b)| (a - b).abs() < 1e-6),
            "{n:?}"
        );
        assert_eq!(f.meta.black_level, [black; 4]);
        assert_eq!(f.meta.white_level, [white; 4]);
    }
    // Without any white balance the note says none is in force.
    let mut rec = Recorder::create(&scratch("dng-nowb"), options("plain")).unwrap();
    let m = RawMeta::new("plain", 10);
    let data = vec![100u16; 16 * 8];
    let img = RawImage {
        width: 16,
        height: 8,
        layout: SampleLayout::Cfa(BayerPattern::Rggb),
        samples: Samples::U16 {
            data: &data,
            stride: 16,
        },
        meta: &m,
    };
    rec.push(&img, stamp(0)).unwrap();
    let report = rec.finish().unwrap();
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("1, 1, 1") && n.contains("no white balance in force")),
        "{:?}",
        report.notes
    );
    let r = Recording::open(&report.dir).unwrap();
    let f = pinhole::raw::decode_file(&r.frames[0].path).unwrap();
    assert_eq!(f.meta.as_shot_neutral, Some([1.0; 3]));
}
