//! Live capture against a real V4L2 driver: the kernel's virtual camera `vivid`, which
//! `tools/vivid/test.sh` loads in a qemu VM (instance 0 single-planar on `/dev/video0`,
//! instance 1 multi-planar on `/dev/video1`) before running this binary there with
//! `PINHOLE_VIVID=1`. On a machine without that, every test says it was not run and returns:
//! `.ci/run` runs them in the VM, where they must pass.
//!
//! Checks compare pinhole with what the driver itself says (its raw `sequence` numbers, its
//! controls read back on a file handle of the test's own), never pinhole with its own
//! counters, and every wait for a frame has a deadline: a source that never delivers again
//! fails the test instead of hanging it. The deadlines are far above any recovery time seen,
//! and only a recovery that does not happen at all trips them.
#![cfg(feature = "v4l2")]

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use pinhole::config::{ControlValue, V4l2Config};
use pinhole::frame::{Rgb8Frame, SampleLayout};
use pinhole::graph::bands::BandPool;
use pinhole::isp::plan::IspPlan;
use pinhole::sources::buffer::StreamFormat;
use pinhole::sources::fourcc::{self, PixelKind};
use pinhole::sources::v4l2::{device, ioctl, V4l2Source};
use pinhole::sources::{Captured, FrameSource, Pixels};

mod live_common;
use live_common::{check_bars, develop, next, next_by, plain_isp, quiet, settled, Deadline};

const SINGLE: &str = "platform:vivid-000/vivid-000-vid-cap";
const MULTI: &str = "platform:vivid-001/vivid-001-vid-cap";

fn in_vm() -> bool {
    live_common::in_vm("PINHOLE_VIVID", "vivid", "tools/vivid/test.sh")
}

/// A camera config that also puts back every control a test changes (vivid keeps them).
fn config(id: &str, format: &str, size: &str, fps: f64) -> V4l2Config {
    let mut c = V4l2Config {
        id: Some(id.into()),
        format: Some(format.into()),
        size: Some(size.into()),
        fps: Some(fps),
        ..V4l2Config::default()
    };
    for (k, v) in [
        ("brightness", ControlValue::Int(128)),
        ("contrast", ControlValue::Int(128)),
        ("saturation", ControlValue::Int(128)),
        ("hue", ControlValue::Int(0)),
        ("horizontal_flip", ControlValue::Bool(false)),
        ("vertical_flip", ControlValue::Bool(false)),
        ("test_pattern", ControlValue::Name("75% Colorbar".into())),
        ("percentage_of_dropped_buffers", ControlValue::Int(0)),
        // The counters vivid prints over the picture would hide the bars.
        ("osd_text_mode", ControlValue::Name("None".into())),
    ] {
        c.controls.insert(k.into(), v);
    }
    c
}

/// The driver's own sequence number of the frame `next` just returned.
fn raw(src: &V4l2Source) -> u32 {
    src.last_driver_sequence()
        .expect("the source records the driver's sequence")
}

/// What pinhole must make of two consecutive driver numbers within one stream, worked out from
/// the driver's numbers alone: (step in pinhole's sequence, frames counted as dropped). A gap
/// of n is n - 1 drops; a number repeated or going back (vivid does both when its thread runs
/// late) is a new frame that moves on by one and drops nothing.
fn expected_step(prev: u32, now: u32) -> (u64, u64) {
    let delta = now.wrapping_sub(prev);
    if delta == 0 || delta > u32::MAX / 2 {
        (1, 0)
    } else {
        (u64::from(delta), u64::from(delta) - 1)
    }
}

#[test]
fn every_bayer_depth_and_order_develops_to_the_colour_bars_on_both_node_kinds() {
    if !in_vm() {
        return;
    }
    for id in [SINGLE, MULTI] {
        let node = device::find_by_id(id).expect("vivid node");
        let formats = ioctl::enum_formats(node.handle.fd(), node.info.caps.buf_type()).unwrap();
        drop(node);
        let bayer: Vec<u32> = formats
            .iter()
            .map(|f| f.fourcc)
            .filter(|&c| {
                matches!(
                    fourcc::classify(c),
                    Some(PixelKind::Raw {
                        layout: SampleLayout::Cfa(_),
                        ..
                    })
                )
            })
            .collect();
        assert!(
            bayer.len() >= 16,
            "{id}: vivid offers 4 orders x 4 depths, saw {bayer:?}"
        );
        for code in bayer {
            let name = fourcc::name(code);
            let mut src = V4l2Source::open(
                &config(id, name.trim_end(), "320x180", 30.0),
                "vivid",
                quiet(),
            )
            .unwrap_or_else(|e| panic!("{id} {name}: {e}"));
            let c = settled(&mut src);
            check_bars(&develop(&src, &c), &format!("{id} {name}"));
        }
    }
}

#[test]
fn grey_develops_to_the_bars_luma() {
    if !in_vm() {
        return;
    }
    for f in ["GREY", "Y10", "Y12", "Y16"] {
        let mut src =
            V4l2Source::open(&config(SINGLE, f, "320x180", 30.0), "vivid", quiet()).unwrap();
        let c = next(&mut src);
        let rgb = develop(&src, &c);
        // White bar brighter than yellow brighter than ... black, as luma goes.
        let y = rgb.height / 2;
        let luma: Vec<u8> = (0..8)
            .map(|i| rgb.data[(y * rgb.width + (2 * i + 1) * rgb.width / 16) * 3])
            .collect();
        for w in luma.windows(2) {
            assert!(
                w[0] > w[1],
                "{f}: bar luma {luma:?} should fall left to right"
            );
        }
    }
}

#[test]
fn timestamps_and_sequences_come_from_the_driver_and_increase() {
    if !in_vm() {
        return;
    }
    let mut src =
        V4l2Source::open(&config(SINGLE, "RG10", "320x180", 30.0), "vivid", quiet()).unwrap();
    let mut last: Option<(u64, u64)> = None;
    let mut prev_raw: Option<u32> = None;
    for i in 0..30 {
        let c = next(&mut src);
        let ts = c.monotonic_ns.expect("vivid stamps CLOCK_MONOTONIC");
        let seq = c.driver_sequence.expect("a driver sequence");
        let r = raw(&src);
        match (prev_raw, last) {
            // The first frame of a source keeps the driver's own number.
            (None, _) => assert_eq!(seq, u64::from(r), "frame {i}: the first frame's number"),
            (Some(p), Some((_, s0))) => assert_eq!(
                seq - s0,
                expected_step(p, r).0,
                "frame {i}: driver went {p} -> {r}, pinhole {s0} -> {seq}"
            ),
            (Some(_), None) => unreachable!(),
        }
        prev_raw = Some(r);
        let now = pinhole::share::monotonic_ns();
        // vivid stamps the end of the frame it is producing, which may be a little ahead.
        assert!(
            ts.abs_diff(now) < 1_000_000_000,
            "timestamp {ts} is not CLOCK_MONOTONIC near {now}"
        );
        if let Some((t0, s0)) = last {
            assert!(ts > t0, "timestamps increase");
            assert!(seq > s0, "sequences increase");
        }
        last = Some((ts, seq));
    }
}

#[test]
fn dropped_buffers_are_counted_exactly() {
    if !in_vm() {
        return;
    }
    let mut cfg = config(SINGLE, "RG10", "320x180", 30.0);
    cfg.controls.insert(
        "percentage_of_dropped_buffers".into(),
        ControlValue::Int(50),
    );
    let mut src = V4l2Source::open(&cfg, "vivid", quiet()).unwrap();
    // (driver's raw sequence, pinhole's sequence, pinhole's running drop count, missed).
    let mut frames = Vec::new();
    for _ in 0..61 {
        let c = next(&mut src);
        frames.push((
            raw(&src),
            c.driver_sequence.unwrap(),
            c.driver_dropped,
            c.missed,
        ));
    }
    // Frame by frame, pinhole's numbers and drops against the gaps in the driver's numbers.
    let (mut gaps, mut quirks) = (0u64, 0u64);
    for (i, w) in frames.windows(2).enumerate() {
        let ((r0, s0, d0, _), (r1, s1, d1, missed)) = (w[0], w[1]);
        let (step, dropped) = expected_step(r0, r1);
        quirks += u64::from(r1.wrapping_sub(r0) == 0 || r1.wrapping_sub(r0) > u32::MAX / 2);
        assert_eq!(
            s1 - s0,
            step,
            "frame {i}: driver {r0} -> {r1}, pinhole {s0} -> {s1}"
        );
        assert_eq!(
            d1 - d0,
            dropped,
            "frame {i}: driver {r0} -> {r1}, drops counted"
        );
        assert_eq!(missed, dropped, "frame {i}: driver {r0} -> {r1}, missed");
        gaps += dropped;
    }
    let (first, last) = (frames[0], frames[60]);
    eprintln!(
        "driver numbers {}..={}: 60 frames received, {gaps} in the driver's gaps, {quirks} repeats or steps back",
        first.0, last.0
    );
    assert_eq!(
        last.2 - first.2,
        gaps,
        "pinhole's drop count against the driver's gaps"
    );
    // The test means something only if vivid really dropped: about half at 50%.
    let share = gaps as f64 / (gaps + 60) as f64;
    assert!(
        (0.3..=0.7).contains(&share),
        "vivid drops about half at 50%: {gaps} of {}",
        gaps + 60
    );
    let status = src.status().unwrap();
    assert_eq!(status.driver_dropped.load(Ordering::Relaxed), last.2);
}

#[test]
fn controls_are_set_at_start_and_while_streaming_and_read_back() {
    if !in_vm() {
        return;
    }
    let mut cfg = config(SINGLE, "RG10", "320x180", 30.0);
    cfg.controls
        .insert("brightness".into(), ControlValue::Int(200));
    cfg.controls
        .insert("horizontal_flip".into(), ControlValue::Bool(true));
    cfg.controls.insert(
        "test_pattern".into(),
        ControlValue::Name("100% Colorbar".into()),
    );
    let mut src = V4l2Source::open(&cfg, "vivid", quiet()).unwrap();
    let read = |key: &str| control(SINGLE, key, None);
    drop(next(&mut src));
    assert_eq!(read("brightness"), 200);
    assert_eq!(read("horizontal_flip"), 1);
    assert_eq!(read("test_pattern"), 1);
    // A reload while streaming: applied between two frames, no restart.
    src.controls()
        .send(vec![("brightness".into(), ControlValue::Int(64))]);
    let before = src.status().unwrap().reconnects.load(Ordering::Relaxed);
    drop(next(&mut src));
    assert_eq!(read("brightness"), 64);
    assert_eq!(
        src.status().unwrap().reconnects.load(Ordering::Relaxed),
        before
    );
    // A control the camera does not have is refused with the names it has.
    let mut bad = config(SINGLE, "RG10", "320x180", 30.0);
    bad.controls
        .insert("exposure_time_absolute".into(), ControlValue::Int(5));
    drop(src);
    let e = V4l2Source::open(&bad, "vivid", quiet())
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("no such control") && e.contains("brightness"),
        "{e}"
    );
}

/// Reads (or with `Some`, first sets) a control on a file handle of the test's own.
fn control(id: &str, key: &str, set: Option<i64>) -> i64 {
    let node = device::find_by_id(id).unwrap();
    let cs = ioctl::query_controls(node.handle.fd()).unwrap();
    let c = cs
        .iter()
        .find(|c| device::control_key(&c.name) == key)
        .unwrap();
    if let Some(v) = set {
        ioctl::set_control(node.handle.fd(), c.id, c.kind, v).unwrap();
        if c.kind == ioctl::ControlKind::Button {
            return v;
        }
    }
    ioctl::get_control(node.handle.fd(), c.id, c.kind).unwrap()
}

/// Presses one of vivid's fault buttons.
fn press(id: &str, key: &str) {
    control(id, key, Some(1));
}

/// Streams while `fault` runs on another thread, until the source has lost and found its
/// camera; returns the time from the fault's start to the first frame after it, and that frame.
/// A recovery that does not happen within 60 s fails the test (the source would go on looking
/// for its camera forever; the deadline's stop flag ends its `next_frame`).
fn recover(src: &mut V4l2Source, fault: impl FnOnce() + Send + 'static) -> (Duration, Captured) {
    drop(next(src));
    let t = Instant::now();
    let faulting = std::thread::spawn(fault);
    let deadline = Deadline::new(Duration::from_secs(60));
    loop {
        let c = next_by(src, &deadline, "recovery after a fault");
        if c.resumed {
            faulting.join().unwrap();
            return (t.elapsed(), c);
        }
    }
}

/// A real unplug: the driver unbound for half a second, then bound again (new nodes).
/// Returns the time from the unbind to the first frame, from the bind to it, and that frame.
fn unplug(src: &mut V4l2Source) -> (Duration, Duration, Captured) {
    let bound_at = Arc::new(std::sync::Mutex::new(None));
    let bound = Arc::clone(&bound_at);
    let (t, c) = recover(src, move || {
        std::fs::write("/sys/bus/platform/drivers/vivid/unbind", "vivid.0").unwrap();
        std::thread::sleep(Duration::from_millis(500));
        std::fs::write("/sys/bus/platform/drivers/vivid/bind", "vivid.0").unwrap();
        *bound.lock().unwrap() = Some(Instant::now());
    });
    let since_bind = bound_at.lock().unwrap().expect("bound").elapsed();
    (t, since_bind, c)
}

/// The frame after a fault has a higher sequence number than the last one before it.
fn goes_on(seq: &mut u64, c: &Captured, round: u64, fault: &str) {
    let s = c.driver_sequence.unwrap();
    assert!(
        s > *seq,
        "round {round}: sequence goes on across the {fault}"
    );
    *seq = s;
}

fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").unwrap().count()
}

/// Each of vivid's faults, and an unplug, in a loop: every one recovered, the sequence going on
/// across every gap, the frames still the bars, and no file descriptor left behind. Recovery
/// times are printed, not asserted (the VM's speed is the host's).
#[test]
fn disconnect_fatal_error_and_unbind_are_each_recovered() {
    if !in_vm() {
        return;
    }
    const ROUNDS: u64 = 10;
    let mut src =
        V4l2Source::open(&config(SINGLE, "RG10", "320x180", 30.0), "vivid", quiet()).unwrap();
    let mut seq = next(&mut src).driver_sequence.unwrap();
    let fds_before = open_fds();
    let mut times: [Vec<f64>; 3] = Default::default();
    for round in 0..ROUNDS {
        let (t, c) = recover(&mut src, || press(SINGLE, "disconnect"));
        times[0].push(t.as_secs_f64());
        goes_on(&mut seq, &c, round, "disconnect");
        if round == 0 {
            check_bars(&develop(&src, &c), "after disconnect");
        }
        // A buffer kept would keep the old stream's queue busy (as a graph never does).
        drop(c);

        let (t, c) = recover(&mut src, || press(SINGLE, "inject_fatal_streaming_error"));
        times[1].push(t.as_secs_f64());
        goes_on(&mut seq, &c, round, "streaming error");
        drop(c);

        let (t, since_bind, c) = unplug(&mut src);
        times[2].push(t.as_secs_f64());
        if round == 0 {
            eprintln!(
                "unbind/bind: first frame {:.3} s after the unbind, {:.3} s after the bind, on {:?}",
                t.as_secs_f64(),
                since_bind.as_secs_f64(),
                src.node().map(|n| n.0.to_owned())
            );
            check_bars(&develop(&src, &c), "after unbind/bind");
        }
        assert!(
            c.missed > 0,
            "round {round}: the time away shows as a gap in the sequence"
        );
        goes_on(&mut seq, &c, round, "unplug");
        drop(c);
    }
    for (what, t) in ["disconnect", "fatal streaming error", "unbind/bind"]
        .iter()
        .zip(&times)
    {
        let max = t.iter().copied().fold(0.0, f64::max);
        let mean = t.iter().sum::<f64>() / t.len() as f64;
        eprintln!("{what}: {ROUNDS} recovered, first frame after {mean:.3} s mean, {max:.3} s max");
    }
    assert_eq!(
        src.status().unwrap().reconnects.load(Ordering::Relaxed),
        3 * ROUNDS
    );
    // Still streaming, and every descriptor of the lost streams closed.
    drop(next(&mut src));
    assert_eq!(
        open_fds(),
        fds_before,
        "file descriptors after {ROUNDS} rounds"
    );
}

/// vivid at 100% dropped buffers delivers nothing and reports no error: the source must notice,
/// restart its stream (in place, then by reopening the camera), and when the driver delivers
/// again, frames flow with the time away counted as missed.
#[test]
fn a_stream_that_stops_delivering_is_restarted_by_its_source() {
    if !in_vm() {
        return;
    }
    let mut src =
        V4l2Source::open(&config(SINGLE, "RG10", "320x180", 30.0), "vivid", quiet()).unwrap();
    let status = src.status().unwrap();
    let before = next(&mut src);
    let seq0 = before.driver_sequence.unwrap();
    drop(before);
    let (restarts0, reconnects0) = (
        status.restarts.load(Ordering::Relaxed),
        status.reconnects.load(Ordering::Relaxed),
    );
    // Through the source's own mailbox, so a reopened camera gets 100% again from the config.
    src.controls().send(vec![(
        "percentage_of_dropped_buffers".into(),
        ControlValue::Int(100),
    )]);
    // Once the source has restarted in place and reopened the camera, let frames through again.
    let (mailbox, st) = (src.controls(), Arc::clone(&status));
    let watcher = std::thread::spawn(move || {
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(60) {
            if st.restarts.load(Ordering::Relaxed) >= restarts0 + 2 {
                // The driver, read on a handle of our own, really delivers nothing.
                let perc = control(SINGLE, "percentage_of_dropped_buffers", None);
                mailbox.send(vec![(
                    "percentage_of_dropped_buffers".into(),
                    ControlValue::Int(0),
                )]);
                return Some(perc);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    });
    // Frames the driver filled before 100% took effect may still come: read on to the first
    // frame after the stall.
    let deadline = Deadline::new(Duration::from_secs(90));
    let c = loop {
        let c = next_by(&mut src, &deadline, "frames after the stall");
        if c.resumed {
            break c;
        }
    };
    let perc = watcher.join().unwrap();
    assert_eq!(
        perc,
        Some(100),
        "the source restarted (in place and by reopening) within 60 s of a stream that delivered nothing"
    );
    assert!(status.restarts.load(Ordering::Relaxed) >= restarts0 + 2);
    assert!(
        status.reconnects.load(Ordering::Relaxed) > reconnects0,
        "the second restart reopened the camera"
    );
    assert!(
        c.missed > 0,
        "the time without frames shows as missed frames"
    );
    assert!(
        c.driver_sequence.unwrap() > seq0 + c.missed,
        "pinhole's numbers go on across the stall"
    );
    check_bars(&develop(&src, &c), "after a stall");
    drop(c);
    // Still streaming, with no more restarts.
    let restarts = status.restarts.load(Ordering::Relaxed);
    for _ in 0..10 {
        drop(next(&mut src));
    }
    assert_eq!(status.restarts.load(Ordering::Relaxed), restarts);
    assert_eq!(
        status.state(),
        pinhole::sources::status::SourceState::Streaming
    );
}

#[test]
fn auto_exposure_drives_the_gain_control_from_the_frames_statistics() {
    if !in_vm() {
        return;
    }
    // vivid has a gain control (0..=255) but no exposure one; say 16 is unity so the loop
    // can use it. Its 75% colour bars average far above the metering target, so the loop
    // darkens: the gain goes down to its minimum, step by damped step.
    let mut cfg = config(SINGLE, "RG10", "320x180", 30.0);
    cfg.controls
        .insert("gain_automatic".into(), ControlValue::Bool(false));
    cfg.gain_unity = Some(16.0);
    let gain_control = || control(SINGLE, "gain", None);
    let mut src = V4l2Source::open(&cfg, "vivid", quiet()).unwrap();
    assert!(
        src.auto_exposure_on(),
        "a gain control with known units runs auto exposure"
    );
    let feedback = src.exposure_feedback();
    let mut gains = Vec::new();
    for _ in 0..60 {
        let c = next(&mut src);
        let Pixels::Buffer(b) = &c.pixels else {
            panic!("a driver buffer")
        };
        // What the develop stage measures and hands back in a running graph.
        feedback.offer(
            pinhole::isp::exposure::ExposureStats::measure(&b.raw_image().unwrap()).unwrap(),
        );
        gains.push(c.gain.unwrap_or(f32::NAN));
    }
    eprintln!("gain in the headers: {:?}", &gains[..]);
    assert!(gains[0] > 0.2, "starts where the camera was: {gains:?}");
    assert_eq!(
        *gains.last().unwrap(),
        1.0 / 16.0,
        "ends at the minimum: {gains:?}"
    );
    assert!(
        gains.windows(2).all(|w| w[1] <= w[0]),
        "darkens monotonically: {gains:?}"
    );
    // The control itself, read back from the driver, is where the headers say.
    assert_eq!(gain_control(), 1);
    // A fixed gain in the config turns it off.
    cfg.controls.insert("gain".into(), ControlValue::Int(16));
    drop(src);
    let src = V4l2Source::open(&cfg, "vivid", quiet()).unwrap();
    assert!(!src.auto_exposure_on());
}

#[test]
fn webcam_formats_convert_to_the_colour_bars() {
    if !in_vm() {
        return;
    }
    use pinhole::isp::mjpeg::MjpegDecoder;
    // YUYV, UYVY and NV12 on the single-planar node; YUYV and NV12M (NM12, two planes in two
    // buffers) on the multi-planar one.
    for (id, f) in [
        (SINGLE, "YUYV"),
        (SINGLE, "UYVY"),
        (SINGLE, "NV12"),
        (SINGLE, "RGB3"),
        (MULTI, "YUYV"),
        (MULTI, "NM12"),
    ] {
        let mut src = V4l2Source::open(&config(id, f, "320x180", 30.0), "vivid", quiet())
            .unwrap_or_else(|e| panic!("{id} {f}: {e}"));
        let StreamFormat::Video {
            format,
            width,
            height,
            ..
        } = *src.stream_format()
        else {
            panic!("{f} is a developed format");
        };
        let plan = IspPlan::for_video(&plain_isp(), format, width, height, None, 1).unwrap();
        let pool = Arc::new(BandPool::new(1));
        let c = next(&mut src);
        let Pixels::Buffer(b) = &c.pixels else {
            panic!("a driver buffer")
        };
        let mut rgb = Rgb8Frame::new(width, height);
        plan.convert_video(
            &pool.runner(),
            &b.video_image().unwrap(),
            &mut rgb.data,
            &mut MjpegDecoder::new(),
        )
        .unwrap_or_else(|e| panic!("{id} {f}: {e}"));
        check_bars(&rgb, &format!("{id} {f}"));
    }
}
