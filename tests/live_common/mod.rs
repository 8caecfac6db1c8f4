//! What the live-driver tests (vivid, vimc) share: both drivers draw the kernel's test
//! pattern generator's 75% colour bars, so one check tells a wrong Bayer order (red and blue
//! swapped) or a wrong bit depth (the 75% level moved) on either.
#![allow(dead_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use pinhole::config::IspConfig;
use pinhole::config::WhiteBalance;
use pinhole::frame::Rgb8Frame;
use pinhole::graph::bands::BandPool;
use pinhole::isp::plan::IspPlan;
use pinhole::sources::buffer::StreamFormat;
use pinhole::sources::v4l2::V4l2Source;
use pinhole::sources::{Captured, FrameSource, Pixels, SourceFrame};

/// Whether the VM script that loads `driver` runs this binary (it sets `var`); elsewhere the
/// tests say they were not run and return.
pub fn in_vm(var: &str, driver: &str, script: &str) -> bool {
    if std::env::var_os(var).is_some() {
        return true;
    }
    eprintln!("not run: needs the {driver} driver ({script} runs it in a VM)");
    false
}

pub fn quiet() -> Arc<dyn Fn(&str) + Send + Sync> {
    Arc::new(|line: &str| eprintln!("source: {line}"))
}

/// A stop flag that a timer thread turns on at a deadline: `next_frame` then returns `None`
/// wherever it waits (polling, or looking for a lost camera), so the test fails, not hangs.
pub struct Deadline {
    pub stop: Arc<AtomicBool>,
    done: Arc<AtomicBool>,
    pub after: Duration,
    timer: Option<std::thread::JoinHandle<()>>,
}

impl Deadline {
    pub fn new(after: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let done = Arc::new(AtomicBool::new(false));
        let (s, d) = (Arc::clone(&stop), Arc::clone(&done));
        let timer = std::thread::spawn(move || {
            let end = Instant::now() + after;
            while !d.load(Ordering::Relaxed) {
                if Instant::now() >= end {
                    s.store(true, Ordering::Relaxed);
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        Self {
            stop,
            done,
            after,
            timer: Some(timer),
        }
    }
}

impl Drop for Deadline {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(t) = self.timer.take() {
            let _ = t.join();
        }
    }
}

/// The next good frame, failing the test with `what` if none comes before the deadline.
pub fn next_by(src: &mut V4l2Source, deadline: &Deadline, what: &str) -> Captured {
    loop {
        match src.next_frame(&deadline.stop) {
            Some(SourceFrame::Frame(c)) => return c,
            Some(SourceFrame::Bad(e)) => eprintln!("bad frame: {e}"),
            None => panic!(
                "{what}: no frame within {:?} (source state {:?}: {})",
                deadline.after,
                src.status().unwrap().state(),
                src.status().unwrap().reason()
            ),
        }
    }
}

/// The next good frame of a stream that is running: 30 s is a hundred times vivid's slowest
/// frame in a loaded VM, so only a stream that stopped trips it.
pub fn next(src: &mut V4l2Source) -> Captured {
    next_by(
        src,
        &Deadline::new(Duration::from_secs(30)),
        "a running stream",
    )
}

/// The third frame of a stream just started: the first ones may predate the format change in
/// some drivers.
pub fn settled(src: &mut V4l2Source) -> Captured {
    let _ = next(src);
    let _ = next(src);
    next(src)
}

/// The ISP with every colour stage off: demosaiced values at the sensor's scale, 8-bit out.
pub fn plain_isp() -> IspConfig {
    let mut isp = IspConfig {
        white_balance: WhiteBalance::None,
        color_matrix: pinhole::config::ColorCorrection::None,
        gamma: pinhole::config::Gamma::Linear,
        ..IspConfig::default()
    };
    isp.undistort.enabled = false;
    isp
}

/// The 75% colour bars, left to right, as which of R, G, B are on.
pub const BARS: [[bool; 3]; 8] = [
    [true, true, true],    // white
    [true, true, false],   // yellow
    [false, true, true],   // cyan
    [false, true, false],  // green
    [true, false, true],   // magenta
    [true, false, false],  // red
    [false, false, true],  // blue
    [false, false, false], // black
];

/// Checks the bars on the middle row, in order or (`mirrored`) right to left: each lit
/// channel at 75% (191 of 255), each dark one near 0.
pub fn check_bars_order(rgb: &Rgb8Frame, what: &str, mirrored: bool) {
    if let Some(dir) = std::env::var_os("PINHOLE_VIVID_DUMP") {
        let name: String = what
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        let _ = rgb
            .to_image()
            .save(std::path::Path::new(&dir).join(format!("{name}.png")));
    }
    let y = rgb.height / 2;
    for (i, want) in BARS.iter().enumerate() {
        let bar = if mirrored { 7 - i } else { i };
        let x = (2 * bar + 1) * rgb.width / 16;
        let p = &rgb.data[(y * rgb.width + x) * 3..][..3];
        for c in 0..3 {
            let v = p[c];
            let ok = if want[c] {
                (171..=211).contains(&v)
            } else {
                v <= 24
            };
            assert!(
                ok,
                "{what}: bar {i} at x {x}: RGB {p:?}, expected {want:?} at 75%"
            );
        }
    }
}

pub fn check_bars(rgb: &Rgb8Frame, what: &str) {
    check_bars_order(rgb, what, false)
}

/// Develops a captured RAW buffer in place with [`plain_isp`].
pub fn develop(src: &V4l2Source, c: &Captured) -> Rgb8Frame {
    let StreamFormat::Raw {
        width,
        height,
        layout,
        meta,
        ..
    } = src.stream_format()
    else {
        panic!("a RAW stream");
    };
    let plan = IspPlan::for_raw(&plain_isp(), *width, *height, *layout, meta, None, 1).unwrap();
    let Pixels::Buffer(b) = &c.pixels else {
        panic!("a driver buffer")
    };
    let image = b.raw_image().expect("a RAW buffer");
    let pool = Arc::new(BandPool::new(1));
    plan.develop_image(&pool.runner(), &image).unwrap()
}
