//! Soak: the whole replay path (source, develop, undistort, the iceoryx2 publisher, a
//! subscriber in another process) run for a long time, checking that nothing is lost and that
//! nothing grows.
//!
//! Why flow control: the frames service overwrites the oldest queued sample when a
//! subscriber's buffer is full (`enable_safe_overflow`, so that no reader can ever block the
//! daemon). A replay at full speed outruns any subscriber, so "0 frames lost" would be luck.
//! The soak's subscriber therefore acknowledges every frame it takes over a pipe, and the
//! soak's sink lends the next sample only while that subscriber's queue has room
//! (`sent - received < subscriber buffer`). Overflow then cannot happen, and loss is measured,
//! not assumed: the subscriber counts the sequence numbers it never saw (gaps), its received
//! count is compared with the publisher's sent count, and every frame's bytes are compared
//! with the same recording frame's bytes in the first loop (replay is deterministic).
//!
//! Why a private ipc root: every pinhole participant keeps all its iceoryx2 state, shared
//! memory included, as files under one directory (`share::ipc::root`), shared by every daemon
//! and test of this user. The soak and its subscriber use a scratch directory of their own
//! (`use_private_ipc_root`: `$PINHOLE_IPC_ROOT`, which the subscriber process inherits), so the
//! files counted are exactly the soak's.
//!
//! What is sampled (every `every` frames): the soak process's RSS (`VmRSS`) and open file
//! descriptors, the subscriber process's, and the files and bytes (allocated blocks and
//! apparent size) under the private ipc root. After warm-up every one of them must
//! stay where it was: descriptors and shared memory exactly, RSS within a small slack (the
//! allocator may keep a page or two more at times).

use std::io::{BufRead, Read, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::config::{Config, Pacing};
use crate::error::{Error, Result};
use crate::graph::pipeline::{self, GraphOptions, RunReport};
use crate::graph::sink::{FrameInfo, FrameSink};
use crate::graph::sinks::fnv1a64;
use crate::isp::plan::Rectification;
use crate::share::ipc::ROOT_ENV;
use crate::share::{CameraInfoMsg, PublishOptions, Publisher, PublisherStats, Subscriber};

/// The camera name the soak publishes under (in its private ipc root).
pub const SOAK_CAMERA: &str = "soak";
/// Frames a soak subscriber may have queued; the soak's publisher never gets further ahead.
const SUBSCRIBER_BUFFER: usize = 4;
/// With no acknowledgement for this long, the subscriber is taken to be stuck.
const STALL_LIMIT: Duration = Duration::from_secs(60);
/// How long a subscriber child keeps trying to connect while the publisher starts.
const CONNECT_LIMIT: Duration = Duration::from_secs(60);
/// One acknowledgement record: frames received, frames missed (gaps), frames whose bytes
/// differed from the first loop's, as little-endian u64s.
const RECORD_BYTES: usize = 24;

/// How to soak.
#[derive(Clone, Debug)]
pub struct SoakOptions {
    /// Frames to publish.
    pub frames: u64,
    pub width: u32,
    pub height: u32,
    /// Frames in the synthetic recording that is looped.
    pub recording_frames: usize,
    /// Sample resource use every this many frames.
    pub every: u64,
    /// Frames before the baseline sample (not checked).
    pub warmup_frames: u64,
    /// RSS may grow this much over the baseline.
    pub rss_slack_bytes: u64,
    /// The `pinhole` executable to run as the subscriber process.
    pub program: PathBuf,
    /// Scratch directory (the recording); removed afterwards.
    pub work_dir: PathBuf,
    /// The private ipc root (`$PINHOLE_IPC_ROOT` of the soak and its subscriber), on a tmpfs
    /// like every ipc root; removed afterwards.
    pub ipc_root: PathBuf,
}

impl SoakOptions {
    /// `frames` frames of `width` x `height`, sampled 50 times, the first 5% as warm-up, 1 MiB
    /// of RSS slack, with this process's executable as the subscriber.
    pub fn new(frames: u64, width: u32, height: u32) -> Result<Self> {
        let program = std::env::current_exe()
            .map_err(|e| Error::Invalid(format!("cannot find the pinhole executable: {e}")))?;
        Ok(Self {
            frames,
            width,
            height,
            recording_frames: 4,
            every: (frames / 50).max(1),
            warmup_frames: frames / 20,
            rss_slack_bytes: 1 << 20,
            program,
            work_dir: std::env::temp_dir().join(format!("pinhole-soak-{}", std::process::id())),
            ipc_root: PathBuf::from(format!("/dev/shm/pinhole-soak-{}", std::process::id())),
        })
    }

    /// Refuses options the soak cannot run with, saying which.
    pub fn validate(&self) -> Result<()> {
        if self.frames == 0 || self.every == 0 {
            return Err(Error::Invalid(
                "soak: --frames and --every must be at least 1".into(),
            ));
        }
        if self.warmup_frames >= self.frames {
            return Err(Error::Invalid(format!(
                "soak: the warm-up ({} frames) must end before the last frame ({})",
                self.warmup_frames, self.frames
            )));
        }
        if !(16..=4096).contains(&self.width) || !(16..=4096).contains(&self.height) {
            return Err(Error::Invalid(format!(
                "soak: frame size {}x{}: use 16 to 4096 pixels a side (small frames soak fastest)",
                self.width, self.height
            )));
        }
        if !(1..=64).contains(&self.recording_frames) {
            return Err(Error::Invalid(
                "soak: the recording needs 1 to 64 frames".into(),
            ));
        }
        Ok(())
    }
}

/// Resource use at one point of the soak.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Usage {
    /// Frames published when the sample was taken.
    pub frames: u64,
    pub elapsed_s: f64,
    pub rss_bytes: u64,
    pub fds: u64,
    /// Files under the soak's private ipc root (shared memory and every other iceoryx2 file).
    pub shm_files: u64,
    /// Their allocated size (blocks in use).
    pub shm_bytes: u64,
    /// Their apparent size (what was reserved).
    pub shm_size_bytes: u64,
    pub subscriber_rss_bytes: u64,
    pub subscriber_fds: u64,
}

/// What a soak did.
#[derive(Clone, Serialize)]
pub struct SoakReport {
    pub frames: u64,
    pub width: u32,
    pub height: u32,
    pub published: u64,
    pub received: u64,
    /// Frames the subscriber never saw: gaps in the sequence plus frames sent but not received.
    pub lost: u64,
    /// Frames whose bytes differed from the same recording frame's in the first loop.
    pub corrupt: u64,
    pub wall_s: f64,
    pub fps: f64,
    pub warmup_frames: u64,
    pub rss_slack_bytes: u64,
    pub samples: Vec<Usage>,
    /// Files under the soak's ipc root once the publisher and subscriber are gone (iceoryx2's
    /// global management segment, which outlives nodes, not counted).
    pub shm_files_after: u64,
    /// Every check that failed, as a sentence; empty when the soak passed.
    pub failures: Vec<String>,
    #[serde(skip)]
    pub graph: Option<RunReport>,
}

impl SoakReport {
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

/// Checks that every sample from the first one at or after `warmup_frames` on equals it:
/// descriptors and shared memory exactly, RSS within `rss_slack_bytes`. Returns the failures.
pub fn check_flat(samples: &[Usage], warmup_frames: u64, rss_slack_bytes: u64) -> Vec<String> {
    let Some(base_at) = samples.iter().position(|s| s.frames >= warmup_frames) else {
        return vec![format!(
            "no resource sample after the warm-up of {warmup_frames} frames"
        )];
    };
    let base = samples[base_at];
    let later = &samples[base_at..];
    let mut failures = Vec::new();
    let mut exact = |what: &str, get: fn(&Usage) -> u64| {
        if let Some(s) = later.iter().find(|s| get(s) != get(&base)) {
            failures.push(format!(
                "{what} changed after warm-up: {} at frame {}, {} at frame {}",
                get(&base),
                base.frames,
                get(s),
                s.frames
            ));
        }
    };
    exact("open file descriptors", |s| s.fds);
    exact("subscriber's open file descriptors", |s| s.subscriber_fds);
    exact("ipc root files", |s| s.shm_files);
    exact("ipc root bytes reserved", |s| s.shm_size_bytes);
    // Pages of a segment are allocated when first written, so the bytes in use may still
    // creep up to what was reserved as chunks deep in the pool are first used; beyond it would
    // mean memory outside the reserved segments.
    if let Some(s) = later.iter().find(|s| s.shm_bytes > base.shm_size_bytes) {
        failures.push(format!(
            "ipc root bytes in use ({}) exceed the {} bytes reserved at frame {}",
            s.shm_bytes, base.shm_size_bytes, s.frames
        ));
    }
    let mut grown = |what: &str, get: fn(&Usage) -> u64| {
        let top = later.iter().max_by_key(|s| get(s)).unwrap_or(&base);
        let growth = get(top).saturating_sub(get(&base));
        if growth > rss_slack_bytes {
            failures.push(format!(
                "{what} grew {:.1} KiB after warm-up ({:.1} MiB at frame {}, {:.1} MiB at frame {}); allowed {:.1} KiB",
                growth as f64 / 1024.0,
                mib(get(&base)),
                base.frames,
                mib(get(top)),
                top.frames,
                rss_slack_bytes as f64 / 1024.0
            ));
        }
    };
    grown("RSS", |s| s.rss_bytes);
    grown("subscriber's RSS", |s| s.subscriber_rss_bytes);
    failures
}

fn mib(bytes: u64) -> f64 {
    bytes as f64 / (1 << 20) as f64
}

/// Makes this process, and every child it starts from now on, use `root` as the ipc root
/// (`$PINHOLE_IPC_ROOT`, created 0700). Must run before this process makes any iceoryx2 node
/// and while it has no other threads reading the environment.
pub fn use_private_ipc_root(root: &Path) -> Result<PathBuf> {
    let root = root.to_path_buf();
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&root)
        .map_err(|e| Error::io(&root, e))?;
    std::env::set_var(ROOT_ENV, &root);
    let got = crate::share::ipc::root("the soak")?;
    if got.path != root {
        return Err(Error::Invalid(format!(
            "{ROOT_ENV} did not move the ipc root to {} (got {})",
            root.display(),
            got.path.display()
        )));
    }
    Ok(root)
}

/// Resident set size of this process (`pid` None) or another, in bytes (0 if unreadable).
pub fn rss_bytes(pid: Option<u32>) -> u64 {
    let path = match pid {
        Some(p) => format!("/proc/{p}/status"),
        None => "/proc/self/status".into(),
    };
    let Ok(status) = std::fs::read_to_string(path) else {
        return 0;
    };
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kib| kib * 1024)
}

/// Open file descriptors of this process (`pid` None) or another (0 if unreadable); the
/// descriptor the count itself opens is not counted.
pub fn fd_count(pid: Option<u32>) -> u64 {
    let path = match pid {
        Some(p) => format!("/proc/{p}/fd"),
        None => "/proc/self/fd".into(),
    };
    let n = std::fs::read_dir(path).map_or(0, |d| d.count() as u64);
    if pid.is_none() {
        n.saturating_sub(1)
    } else {
        n
    }
}

/// Regular files under `root`, recursively: (count, allocated bytes, apparent bytes).
pub fn shm_use(root: &Path) -> (u64, u64, u64) {
    let mut out = (0, 0, 0);
    for f in files_under(root) {
        if let Ok(m) = std::fs::symlink_metadata(&f) {
            out.0 += 1;
            out.1 += m.blocks() * 512;
            out.2 += m.len();
        }
    }
    out
}

/// Regular files (and anything else that is not a directory) under `root`, recursively.
fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![root.to_path_buf()];
    while let Some(dir) = todo.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                todo.push(e.path());
            } else {
                out.push(e.path());
            }
        }
    }
    out
}

/// iceoryx2's global management segment outlives every node by design.
const GLOBAL_MGMT_SUFFIX: &str = ".global_mgmt";

/// Files under `root` other than iceoryx2's global management segment (relative paths): what
/// is left once every node using that root is gone should be nothing else. Empty directories
/// are not counted.
pub fn leftover_shm_files(root: &Path) -> Vec<String> {
    let mut names: Vec<String> = files_under(root)
        .iter()
        .map(|p| p.strip_prefix(root).unwrap_or(p).display().to_string())
        .filter(|n| !n.ends_with(GLOBAL_MGMT_SUFFIX))
        .collect();
    names.sort();
    names
}

/// Acknowledgements read from the subscriber process.
#[derive(Default)]
struct Acks {
    /// Records read; the first (all zero) says the subscriber is connected.
    records: u64,
    received: u64,
    gaps: u64,
    corrupt: u64,
    closed: bool,
}

type SharedAcks = Arc<(Mutex<Acks>, Condvar)>;

fn read_acks(mut from: impl Read, acks: SharedAcks) {
    let mut buf = [0u8; RECORD_BYTES];
    let word = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap_or_default());
    loop {
        let ok = from.read_exact(&mut buf).is_ok();
        let (lock, cv) = &*acks;
        let Ok(mut a) = lock.lock() else { return };
        if ok {
            a.records += 1;
            a.received = word(&buf[0..8]);
            a.gaps = word(&buf[8..16]);
            a.corrupt = word(&buf[16..24]);
        } else {
            a.closed = true;
        }
        cv.notify_all();
        if !ok {
            return;
        }
    }
}

/// The soak's sink: the real `Publisher`, lending a sample only while the subscriber has room,
/// and sampling resource use as frames go out.
struct FlowSink {
    publisher: Publisher,
    acks: SharedAcks,
    window: u64,
    sent: u64,
    monitor: Monitor,
    stats: Arc<Mutex<PublisherStats>>,
}

struct Monitor {
    every: u64,
    last: u64,
    started: Instant,
    ipc_root: PathBuf,
    subscriber: u32,
    samples: Arc<Mutex<Vec<Usage>>>,
    on_sample: Box<dyn FnMut(&Usage) + Send>,
}

impl Monitor {
    fn sample(&mut self, frames: u64) {
        let (shm_files, shm_bytes, shm_size_bytes) = shm_use(&self.ipc_root);
        let u = Usage {
            frames,
            elapsed_s: self.started.elapsed().as_secs_f64(),
            rss_bytes: rss_bytes(None),
            fds: fd_count(None),
            shm_files,
            shm_bytes,
            shm_size_bytes,
            subscriber_rss_bytes: rss_bytes(Some(self.subscriber)),
            subscriber_fds: fd_count(Some(self.subscriber)),
        };
        (self.on_sample)(&u);
        if let Ok(mut s) = self.samples.lock() {
            s.push(u);
        }
    }

    fn tick(&mut self, frames: u64) {
        // Not in the last few frames: the subscriber ends once it has them all, so its
        // descriptors would be sampled while it closes.
        let before_end = frames + SUBSCRIBER_BUFFER as u64 + 1 < self.last;
        if frames == 1 || frames.is_multiple_of(self.every) && before_end {
            self.sample(frames);
        }
    }
}

fn poisoned() -> Error {
    Error::Invalid("soak: a thread panicked while holding the acknowledgement state".into())
}

impl FlowSink {
    /// Waits until the subscriber is connected and has taken enough frames that one more fits
    /// its queue.
    fn wait_for_room(&mut self) -> Result<()> {
        let need = (self.sent + 1).saturating_sub(self.window);
        let acks = Arc::clone(&self.acks);
        let (lock, cv) = &*acks;
        let mut a = lock.lock().map_err(|_| poisoned())?;
        let mut progress = (Instant::now(), a.received);
        while !(a.records > 0 && a.received >= need) {
            if a.closed {
                return Err(Error::Share(format!(
                    "soak: the subscriber process exited after receiving {} of {} frames sent (see its message above)",
                    a.received, self.sent
                )));
            }
            if a.received != progress.1 {
                progress = (Instant::now(), a.received);
            } else if progress.0.elapsed() > STALL_LIMIT {
                return Err(Error::Share(format!(
                    "soak: the subscriber acknowledged nothing for {} s (at {} of {} frames sent)",
                    STALL_LIMIT.as_secs(),
                    a.received,
                    self.sent
                )));
            }
            // camera_info reaches a subscriber that is connecting only when the publisher
            // services its connections.
            self.publisher.service_connections();
            a = cv
                .wait_timeout(a, Duration::from_millis(2))
                .map_err(|_| poisoned())?
                .0;
        }
        Ok(())
    }
}

impl FrameSink for FlowSink {
    fn loan(&mut self, len: usize) -> Result<&mut [u8]> {
        self.wait_for_room()?;
        self.publisher.loan_frame(len)
    }

    fn commit(&mut self, info: &FrameInfo) -> Result<()> {
        FrameSink::commit(&mut self.publisher, info)?;
        self.sent += 1;
        if let Ok(mut s) = self.stats.lock() {
            *s = self.publisher.stats();
        }
        self.monitor.tick(self.sent);
        Ok(())
    }

    fn discard(&mut self) {
        self.publisher.discard_frame();
    }

    fn rectification_changed(&mut self, rect: &Rectification) -> Result<()> {
        self.publisher.rectification_changed(rect)
    }

    fn idle(&mut self) {
        FrameSink::idle(&mut self.publisher);
    }
}

/// Kills the subscriber process if the soak ends early.
struct ChildGuard(Option<std::process::Child>);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Runs the soak: writes a synthetic recording, starts the subscriber process, replays the
/// recording in a loop as fast as the subscriber takes frames, and checks the result.
/// `on_sample` sees each resource sample as it is taken (for progress output). Call it in a
/// process that has not used iceoryx2 yet.
pub fn run(opts: &SoakOptions, on_sample: Box<dyn FnMut(&Usage) + Send>) -> Result<SoakReport> {
    opts.validate()?;
    let _ = std::fs::remove_dir_all(&opts.work_dir);
    let _ = std::fs::remove_dir_all(&opts.ipc_root);
    std::fs::create_dir_all(&opts.work_dir).map_err(|e| Error::io(&opts.work_dir, e))?;
    let result = run_in(opts, on_sample);
    let _ = std::fs::remove_dir_all(&opts.work_dir);
    let _ = std::fs::remove_dir_all(&opts.ipc_root);
    result
}

fn run_in(opts: &SoakOptions, on_sample: Box<dyn FnMut(&Usage) + Send>) -> Result<SoakReport> {
    let ipc_root = use_private_ipc_root(&opts.ipc_root)?;
    let rec = opts.work_dir.join("recording");
    let mut params = crate::synth::SynthParams::new(opts.width, opts.height);
    params.frames = opts.recording_frames;
    params.supersample = 1;
    crate::synth::write_recording(&rec, &params)?;

    let mut cfg = Config::default();
    cfg.source.pacing = Pacing::Fast;
    cfg.source.looping = true;
    cfg.validate()?;
    let prepared = crate::app::prepare_replay(&cfg, &rec, Some(opts.frames))?;
    if prepared.plan.rectification.is_none() {
        return Err(Error::Invalid(
            "soak: the synthetic recording has no calibration, so undistort would not run".into(),
        ));
    }
    let (w, h) = prepared.plan.output_size();

    let mut child = Command::new(&opts.program)
        .args(["soak", "--subscriber", SOAK_CAMERA, "--frames"])
        .arg(opts.frames.to_string())
        .arg("--cycle")
        .arg(opts.recording_frames.to_string())
        .current_dir(&opts.work_dir)
        .env(ROOT_ENV, &ipc_root)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| Error::io(&opts.program, e))?;
    let subscriber_pid = child.id();
    let stdout = child.stdout.take();
    let mut guard = ChildGuard(Some(child));
    let acks: SharedAcks = Arc::default();
    let reader = {
        let acks = Arc::clone(&acks);
        let stdout =
            stdout.ok_or_else(|| Error::Invalid("soak: no pipe to the subscriber".into()))?;
        std::thread::spawn(move || read_acks(stdout, acks))
    };

    let samples = Arc::new(Mutex::new(Vec::new()));
    let stats = Arc::new(Mutex::new(PublisherStats::default()));
    let publish = PublishOptions {
        max_frame_bytes: prepared.plan.output_len(),
        history: 0,
        subscriber_buffer: SUBSCRIBER_BUFFER,
        ..PublishOptions::default()
    };
    let info = match &prepared.plan.rectification {
        Some(r) => CameraInfoMsg::rectified(r),
        None => CameraInfoMsg::uncalibrated(w, h),
    };
    let monitor = Monitor {
        every: opts.every,
        last: opts.frames,
        started: Instant::now(),
        ipc_root: ipc_root.clone(),
        subscriber: subscriber_pid,
        samples: Arc::clone(&samples),
        on_sample,
    };
    let sink: pipeline::SinkFactory = {
        let (acks, stats) = (Arc::clone(&acks), Arc::clone(&stats));
        Box::new(move || {
            let publisher = Publisher::new(SOAK_CAMERA, &publish)?;
            publisher.publish_camera_info(&info)?;
            Ok(Box::new(FlowSink {
                publisher,
                acks,
                window: SUBSCRIBER_BUFFER as u64,
                sent: 0,
                monitor,
                stats,
            }))
        })
    };
    let graph_opts = GraphOptions {
        queue_depth: cfg.graph.queue_depth,
        on_bad_frame: cfg.source.on_bad_frame,
        ..GraphOptions::default()
    };
    let started = Instant::now();
    let report = pipeline::run(
        prepared.plan,
        Box::new(prepared.source),
        sink,
        &graph_opts,
        Arc::new(AtomicBool::new(false)),
    );
    let wall = started.elapsed().as_secs_f64();
    if report.as_ref().map_or(true, |r| r.error.is_some()) {
        // The subscriber waits for frames that will not come.
        drop(guard.0.as_mut().map(|c| c.kill()));
    }
    let status = guard.0.take().map(|mut c| c.wait());
    let _ = reader.join();
    let report = report?;
    let (received, gaps, corrupt) = {
        let a = acks.0.lock().map_err(|_| poisoned())?;
        (a.received, a.gaps, a.corrupt)
    };
    let published = stats.lock().map_err(|_| poisoned())?.frames_sent;
    let samples = samples.lock().map_err(|_| poisoned())?.clone();

    let mut failures = Vec::new();
    if let Some(e) = &report.error {
        failures.push(format!("the graph stopped: {e}"));
    }
    match status {
        Some(Ok(s)) if s.success() => {}
        Some(Ok(s)) => failures.push(format!("the subscriber process failed ({s})")),
        Some(Err(e)) => failures.push(format!("cannot wait for the subscriber process: {e}")),
        None => failures.push("the subscriber process was not started".into()),
    }
    if published != opts.frames {
        failures.push(format!("published {published} frames of {}", opts.frames));
    }
    let lost = gaps + published.saturating_sub(received);
    if lost > 0 {
        failures.push(format!(
            "the subscriber lost {lost} frames ({gaps} in gaps, received {received} of {published})"
        ));
    }
    if corrupt > 0 {
        failures.push(format!(
            "{corrupt} frames arrived with other bytes than the same recording frame in the first loop"
        ));
    }
    failures.extend(check_flat(
        &samples,
        opts.warmup_frames,
        opts.rss_slack_bytes,
    ));
    let left = leftover_shm_files(&ipc_root);
    let shm_files_after = left.len() as u64;
    if !left.is_empty() {
        failures.push(format!(
            "iceoryx2 files of the soak were left in {} after it ended: {}",
            ipc_root.display(),
            left.join(", ")
        ));
    }
    Ok(SoakReport {
        frames: opts.frames,
        width: opts.width,
        height: opts.height,
        published,
        received,
        lost,
        corrupt,
        wall_s: wall,
        fps: if wall > 0.0 {
            published as f64 / wall
        } else {
            0.0
        },
        warmup_frames: opts.warmup_frames,
        rss_slack_bytes: opts.rss_slack_bytes,
        samples,
        shm_files_after,
        failures,
        graph: Some(report),
    })
}

/// Connects to `camera`, retrying while its publisher starts (up to a minute).
pub fn connect_when_up(camera: &str) -> Result<Subscriber> {
    let started = Instant::now();
    loop {
        match Subscriber::connect(camera) {
            Ok(s) => return Ok(s),
            Err(e @ (Error::NoSuchCamera { .. } | Error::DaemonGone { .. }))
                if started.elapsed() < CONNECT_LIMIT =>
            {
                let _ = e;
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => return Err(e),
        }
    }
}

fn write_record(out: &mut impl Write, received: u64, gaps: u64, corrupt: u64) -> Result<()> {
    let mut buf = [0u8; RECORD_BYTES];
    buf[0..8].copy_from_slice(&received.to_le_bytes());
    buf[8..16].copy_from_slice(&gaps.to_le_bytes());
    buf[16..24].copy_from_slice(&corrupt.to_le_bytes());
    out.write_all(&buf)
        .and_then(|()| out.flush())
        .map_err(|e| Error::Invalid(format!("soak subscriber: the soak went away ({e})")))
}

/// The soak's subscriber process: receives `frames` frames of `camera`, acknowledging each on
/// `out`, and checks each frame's bytes against the first loop over a recording of `cycle`
/// frames (frame `sequence % cycle`).
pub fn serve_subscriber(camera: &str, frames: u64, cycle: u64, out: &mut impl Write) -> Result<()> {
    let mut sub = connect_when_up(camera)?;
    write_record(out, 0, 0, 0)?;
    let cycle = cycle.clamp(1, 64) as usize;
    let mut first_loop: Vec<Option<u64>> = vec![None; cycle];
    let mut corrupt = 0;
    let mut idle = Instant::now();
    while sub.received() < frames {
        let Some(frame) = sub.next_frame(Duration::from_secs(1))? else {
            if idle.elapsed() > STALL_LIMIT {
                return Err(Error::Share(format!(
                    "soak subscriber: no frame for {} s after {} frames",
                    STALL_LIMIT.as_secs(),
                    sub.received()
                )));
            }
            continue;
        };
        idle = Instant::now();
        let hash = fnv1a64(frame.pixels());
        let slot = &mut first_loop[(frame.header().sequence % cycle as u64) as usize];
        match slot {
            Some(h) if *h != hash => corrupt += 1,
            Some(_) => {}
            None => *slot = Some(hash),
        }
        drop(frame);
        write_record(out, sub.received(), sub.dropped(), corrupt)?;
    }
    Ok(())
}

/// A subscriber that stops reading: connects, takes one frame and keeps it borrowed (the most
/// a subscriber may hold), and reports it on `out` with one record (1, its gap, its
/// sequence). Then for every line on `input` it hashes the held frame's pixels again and
/// answers (1, 1 if they changed since it took the frame else 0, its sequence): a publisher
/// that reused a borrowed sample would show here. When `input` ends it sleeps until killed.
/// For the fault tests (a reader that dies or stalls while holding samples).
pub fn hold_and_sleep(camera: &str, input: &mut impl BufRead, out: &mut impl Write) -> Result<()> {
    let mut sub = connect_when_up(camera)?;
    let started = Instant::now();
    loop {
        if let Some(frame) = sub.next_frame(Duration::from_secs(1))? {
            let sequence = frame.header().sequence;
            let taken = fnv1a64(frame.pixels());
            write_record(out, 1, frame.gap(), sequence)?;
            let mut line = String::new();
            while input.read_line(&mut line).is_ok_and(|n| n > 0) {
                line.clear();
                let changed = u64::from(fnv1a64(frame.pixels()) != taken);
                write_record(out, 1, changed, sequence)?;
            }
            loop {
                // The frame stays borrowed for as long as this process lives.
                std::thread::sleep(Duration::from_secs(3600));
                std::hint::black_box(&frame);
            }
        }
        if started.elapsed() > STALL_LIMIT {
            return Err(Error::Share(format!(
                "camera `{camera}`: no frame to hold within {} s",
                STALL_LIMIT.as_secs()
            )));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(n: u64) -> Vec<Usage> {
        (0..=n)
            .map(|k| Usage {
                frames: k * 100,
                rss_bytes: 50 << 20,
                fds: 20,
                shm_files: 12,
                shm_bytes: 1 << 20,
                shm_size_bytes: 4 << 20,
                subscriber_rss_bytes: 10 << 20,
                subscriber_fds: 9,
                ..Usage::default()
            })
            .collect()
    }

    #[test]
    fn flat_samples_pass_and_warm_up_is_ignored() {
        let mut s = flat(20);
        s[0].rss_bytes = 1 << 20;
        s[0].fds = 3;
        s[0].shm_files = 0;
        assert_eq!(check_flat(&s, 100, 1 << 20), Vec::<String>::new());
        // RSS within the slack is allowed.
        s[10].rss_bytes += 1 << 19;
        assert!(check_flat(&s, 100, 1 << 20).is_empty());
    }

    #[test]
    fn every_kind_of_growth_fails() {
        let cases: [fn(&mut Usage); 7] = [
            |u| u.rss_bytes += 2 << 20,
            |u| u.fds += 1,
            |u| u.shm_files += 1,
            |u| u.shm_bytes = u.shm_size_bytes + 4096,
            |u| u.shm_size_bytes -= 4096,
            |u| u.subscriber_rss_bytes += 2 << 20,
            |u| u.subscriber_fds += 1,
        ];
        for (i, change) in cases.iter().enumerate() {
            let mut s = flat(20);
            change(&mut s[15]);
            let f = check_flat(&s, 100, 1 << 20);
            assert_eq!(f.len(), 1, "case {i}: {f:?}");
            assert!(f[0].contains("frame 1500"), "case {i}: {}", f[0]);
        }
    }

    #[test]
    fn no_sample_after_warm_up_fails() {
        let f = check_flat(&flat(3), 1000, 1 << 20);
        assert!(f[0].contains("no resource sample"), "{f:?}");
    }

    #[test]
    fn bad_options_are_refused() {
        let mut o = SoakOptions::new(1000, 64, 48).unwrap();
        assert!(o.validate().is_ok());
        o.warmup_frames = 1000;
        assert!(o.validate().is_err());
        let mut o = SoakOptions::new(1000, 8, 48).unwrap();
        assert!(o.validate().is_err());
        o.width = 64;
        o.every = 0;
        assert!(o.validate().is_err());
    }

    #[test]
    fn this_process_has_rss_and_descriptors() {
        assert!(rss_bytes(None) > 0);
        assert!(fd_count(None) >= 3);
        assert_eq!(fd_count(None), fd_count(None));
    }
}
