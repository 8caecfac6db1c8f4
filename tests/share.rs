//! Sharing over iceoryx2 between real processes.
//!
//! Child processes are this test binary re-executed with `PINHOLE_SHARE_CHILD` naming their role
//! (see `child_role`); they talk to the parent through marker lines on stdout. Every test uses
//! camera names containing the pid, so parallel runs do not meet, and every pinhole node
//! removes the resources of dead processes when it starts, so killed children leave nothing
//! that breaks later runs.

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use pinhole::share::{
    monotonic_ns, shm_location, CameraInfoMsg, FrameHeader, PublishOptions, Publisher, ShmLocation,
    Subscriber,
};
use pinhole::Error;

const W: u32 = 64;
const H: u32 = 48;

fn camera(tag: &str) -> String {
    format!("test{}-{tag}", std::process::id())
}

/// Frame content is a function of the sequence number, so any process can check it.
fn fill(buf: &mut [u8], seq: u64) {
    for (i, b) in buf.iter_mut().enumerate() {
        *b = ((i as u64).wrapping_mul(31) ^ seq.wrapping_mul(0x9e37)) as u8;
    }
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

fn expected_hash(seq: u64) -> u64 {
    let mut buf = vec![0u8; (W * H * 3) as usize];
    fill(&mut buf, seq);
    fnv(&buf)
}

fn header(seq: u64) -> FrameHeader {
    FrameHeader {
        sequence: seq,
        capture_monotonic_ns: monotonic_ns(),
        width: W,
        height: H,
        stride: W * 3,
        calibration_id: 7,
        intrinsics: [50.0, 51.0, 32.0, 24.0],
        ..FrameHeader::default()
    }
}

/// Writes frame `seq` through the loan and sends it; returns where the loan lay.
fn publish(p: &mut Publisher, seq: u64) -> Option<ShmLocation> {
    let buf = p.loan_frame((W * H * 3) as usize).expect("loan");
    fill(buf, seq);
    let loc = shm_location(buf.as_ptr());
    p.commit_frame(header(seq)).expect("commit");
    loc
}

fn opts(buffer: usize, subscribers: usize) -> PublishOptions {
    PublishOptions {
        subscriber_buffer: buffer,
        max_subscribers: subscribers,
        ..PublishOptions::for_frame(W as usize, H as usize)
    }
}

fn camera_info() -> CameraInfoMsg {
    CameraInfoMsg {
        width: W,
        height: H,
        distortion_model: "plumb_bob".into(),
        d: vec![0.1, -0.05, 0.0, 0.0, 0.01],
        k: [50.0, 0.0, 32.0, 0.0, 51.0, 24.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            48.0, 0.0, 31.0, 0.0, 0.0, 49.0, 23.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        calibration_id: 7,
    }
}

// ---- child processes ----------------------------------------------------------------------

fn spawn(role: &str, camera: &str, count: u64) -> (Child, BufReader<ChildStdout>) {
    let mut child = Command::new(std::env::current_exe().expect("test binary path"))
        .args(["child_role", "--exact", "--nocapture", "--test-threads=1"])
        .env("PINHOLE_SHARE_CHILD", role)
        .env("PINHOLE_SHARE_CAMERA", camera)
        .env("PINHOLE_SHARE_COUNT", count.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn child");
    let out = BufReader::new(child.stdout.take().expect("child stdout"));
    (child, out)
}

/// Reads child output up to the first line containing `marker` and returns the line from the
/// marker on (the harness prints `test child_role ... ` without a newline before the child's
/// first line); panics at EOF.
fn wait_for(out: &mut BufReader<ChildStdout>, marker: &str) -> String {
    let mut line = String::new();
    loop {
        line.clear();
        let n = out.read_line(&mut line).expect("read child output");
        assert!(n > 0, "child exited before printing `{marker}`");
        if let Some(at) = line.find(marker) {
            return line[at..].trim_end().to_owned();
        }
    }
}

fn connect_retry(camera: &str) -> Subscriber {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        match Subscriber::connect(camera) {
            Ok(s) => return s,
            Err(e) if Instant::now() < deadline => {
                eprintln!("child: retrying connect: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("connect {camera}: {e}"),
        }
    }
}

/// Entry point of child processes; without `PINHOLE_SHARE_CHILD` it is not a child and returns.
#[test]
fn child_role() {
    let Ok(role) = std::env::var("PINHOLE_SHARE_CHILD") else {
        return;
    };
    let camera = std::env::var("PINHOLE_SHARE_CAMERA").expect("camera");
    let count: u64 = std::env::var("PINHOLE_SHARE_COUNT")
        .expect("count")
        .parse()
        .expect("count");
    match role.as_str() {
        // Receive one frame and keep it until killed.
        "hold" => {
            let mut sub = connect_retry(&camera);
            let frame = sub
                .next_frame(Duration::from_secs(30))
                .expect("frame")
                .expect("a frame within 30 s");
            println!("HOLDING {}", frame.header().sequence);
            std::thread::sleep(Duration::from_secs(120));
        }
        // Connect, never read.
        "stuck" => {
            let _sub = connect_retry(&camera);
            println!("CONNECTED");
            std::thread::sleep(Duration::from_secs(120));
        }
        // Receive `count` frames, check their content, report where they lay.
        "count" => {
            let mut sub = connect_retry(&camera);
            println!("CONNECTED");
            for _ in 0..count {
                let frame = sub
                    .next_frame(Duration::from_secs(30))
                    .expect("frame")
                    .expect("a frame within 30 s");
                let h = *frame.header();
                let hash = fnv(frame.pixels());
                assert_eq!(
                    hash,
                    expected_hash(h.sequence),
                    "content of frame {}",
                    h.sequence
                );
                assert_eq!((h.width, h.height, h.calibration_id), (W, H, 7));
                let loc = shm_location(frame.pixels().as_ptr()).expect("pixels in /dev/shm");
                println!(
                    "FRAME {} {hash} {} {}",
                    h.sequence,
                    loc.file.display(),
                    loc.offset
                );
            }
            println!("DONE");
        }
        // Publish until killed (bounded to 2 minutes).
        "publish" => {
            let mut p = Publisher::new(&camera, &opts(2, 4)).expect("publisher");
            let start = Instant::now();
            let mut seq = 0;
            while start.elapsed() < Duration::from_secs(120) {
                publish(&mut p, seq);
                if seq == 0 {
                    println!("PUBLISHING");
                }
                seq += 1;
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        other => panic!("unknown child role {other}"),
    }
}

/// Publishes frames from a thread until stopped; records every loan's location.
struct Feeder {
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<Publisher>>,
}

impl Feeder {
    fn start(mut p: Publisher) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let (s, n) = (Arc::clone(&stop), Arc::clone(&sent));
        let thread = std::thread::spawn(move || {
            let mut seq = 0;
            while !s.load(Ordering::Relaxed) {
                publish(&mut p, seq);
                seq += 1;
                n.store(seq, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(2));
            }
            p
        });
        Self {
            stop,
            sent,
            thread: Some(thread),
        }
    }

    fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    fn wait_sent(&self, n: u64) {
        let deadline = Instant::now() + Duration::from_secs(60);
        while self.sent() < n {
            assert!(
                Instant::now() < deadline,
                "publisher stalled at {}",
                self.sent()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn stop(mut self) -> Publisher {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .expect("running")
            .join()
            .expect("publisher thread panicked")
    }
}

// ---- tests --------------------------------------------------------------------------------

/// The subscriber reads the very bytes the publisher wrote through its loan: both pointers map
/// to the same offset of the same /dev/shm file, and the publisher copied nothing.
#[test]
fn zero_copy_and_bounded_segment() {
    let cam = camera("zerocopy");
    let mut p = Publisher::new(&cam, &opts(2, 2)).unwrap();
    let mut sub = Subscriber::connect(&cam).unwrap();

    let buf = p.loan_frame((W * H * 3) as usize).unwrap();
    let loan_ptr = buf.as_ptr();
    fill(buf, 0);
    let loan_loc = shm_location(loan_ptr).expect("loan lies in /dev/shm");
    assert_eq!(
        p.commit_frame(header(0)).unwrap(),
        1,
        "one subscriber reached"
    );

    let frame = sub.next_frame(Duration::from_secs(10)).unwrap().unwrap();
    let recv_loc = shm_location(frame.pixels().as_ptr()).expect("pixels lie in /dev/shm");
    assert_eq!(recv_loc, loan_loc, "same bytes of the same segment");
    assert_eq!(fnv(frame.pixels()), expected_hash(0));
    let img = frame.image();
    assert_eq!(
        img.as_raw().as_ptr(),
        frame.pixels().as_ptr(),
        "image view is not a copy"
    );
    assert_eq!((img.width(), img.height()), (W, H));
    let h = frame.header();
    assert_eq!(h.rectified_intrinsics(), Some([50.0, 51.0, 32.0, 24.0]));
    assert!(h.publish_monotonic_ns >= h.capture_monotonic_ns);
    drop(frame);
    assert_eq!(p.stats().bytes_copied, 0);
    assert_eq!(p.stats().frames_sent, 1);

    // The data segment is allocated once, inside the stated budget.
    let segment = std::fs::metadata(&loan_loc.file).unwrap().len() as usize;
    let frame_bytes = (W * H * 3) as usize;
    // 2 subscribers x (2 buffered + 2 borrowed) + 1 loan
    assert!(segment >= 9 * frame_bytes, "segment {segment} B");
    assert!(
        segment <= p.shm_budget_bytes(),
        "segment {segment} B > budget {}",
        p.shm_budget_bytes()
    );
}

#[cfg(feature = "daemon")]
#[test]
fn frame_sink_path_fills_the_header() {
    use pinhole::graph::sink::{FrameInfo, FrameSink, PixelFormat};
    let cam = camera("sink");
    let mut p = Publisher::new(&cam, &opts(2, 1)).unwrap();
    let mut sub = Subscriber::connect(&cam).unwrap();
    let sink: &mut dyn FrameSink = &mut p;
    let info = FrameInfo {
        sequence: 41,
        capture_monotonic_ns: monotonic_ns(),
        capture_wall_ns: 1_700_000_000_000_000_000,
        recorded_ns: Some(123),
        driver_sequence: Some(7),
        driver_dropped: 2,
        pipeline_dropped: 1,
        resumed: false,
        width: W,
        height: H,
        stride: W * 3,
        format: PixelFormat::Rgb8,
        exposure_s: Some(0.01),
        gain: None,
        wb_gains: [2.0, 1.0, 1.5],
        calibration_id: 9,
        intrinsics: None,
    };
    fill(sink.loan((W * H * 3) as usize).unwrap(), 41);
    sink.commit(&info).unwrap();
    // A frame whose header disagrees with its size is refused, not sent.
    sink.loan(10).unwrap();
    assert!(sink.commit(&info).is_err());
    sink.loan(10).unwrap();
    sink.discard();

    let frame = sub.next_frame(Duration::from_secs(10)).unwrap().unwrap();
    let h = *frame.header();
    assert_eq!(h.sequence, 41);
    assert_eq!(h.capture_wall_ns, 1_700_000_000_000_000_000);
    assert_eq!(h.recorded(), Some(123));
    assert_eq!(h.exposure(), Some(0.01));
    assert_eq!(h.analog_gain(), None);
    assert_eq!(h.wb_gains, [2.0, 1.0, 1.5]);
    assert_eq!(h.calibration_id, 9);
    assert_eq!(h.rectified_intrinsics(), None);
    assert_eq!(fnv(frame.pixels()), expected_hash(41));
    drop(frame);
    assert!(
        sub.try_next_frame().unwrap().is_none(),
        "refused frames were not sent"
    );
    assert_eq!(p.stats().frames_discarded, 2);
    assert_eq!(p.stats().bytes_copied, 0);
}

/// A subscriber that does not read loses the oldest frames, sees the gap, and never blocks
/// the publisher.
#[test]
fn slow_reader_sees_gaps_publisher_never_blocks() {
    let cam = camera("gaps");
    let mut p = Publisher::new(&cam, &opts(2, 1)).unwrap();
    let mut sub = Subscriber::connect(&cam).unwrap();
    for seq in 0..3 {
        publish(&mut p, seq);
    }
    let first = sub.next_frame(Duration::from_secs(10)).unwrap().unwrap();
    assert_eq!((first.header().sequence, first.gap()), (1, 0));
    drop(first);
    // Hundreds of frames while the reader sleeps: all sent, none blocks.
    for seq in 3..500 {
        publish(&mut p, seq);
    }
    let seqs: Vec<(u64, u64)> = std::iter::from_fn(|| {
        sub.try_next_frame()
            .unwrap()
            .map(|f| (f.header().sequence, f.gap()))
    })
    .collect();
    assert_eq!(seqs, vec![(498, 496), (499, 0)]);
    assert_eq!(
        sub.dropped(),
        496,
        "frame 0 was lost before the first read, uncounted"
    );
    assert_eq!(p.stats().frames_sent, 500);
}

/// The bindings' frames: two may be held at once, a third is refused with a clear error until
/// one is released, and a held frame stays readable after its subscriber is gone.
#[test]
fn held_frames_are_bounded_and_outlive_their_subscriber() {
    let cam = camera("held");
    let mut p = Publisher::new(&cam, &opts(4, 1)).unwrap();
    let mut sub = Subscriber::connect(&cam).unwrap();
    for seq in 0..4 {
        publish(&mut p, seq);
    }
    let a = sub.next_held(Duration::from_secs(10)).unwrap().unwrap();
    let b = sub.next_held(Duration::from_secs(10)).unwrap().unwrap();
    assert_eq!(sub.held_frames(), 2);
    match sub.next_held(Duration::from_secs(1)) {
        Err(Error::FramesHeld { held: 2, .. }) => {}
        other => panic!("a third held frame: {:?}", other.map(|f| f.is_some())),
    }
    assert!(matches!(
        sub.next_frame(Duration::ZERO),
        Err(Error::FramesHeld { .. })
    ));
    let msg = sub.try_next_held().err().unwrap().to_string();
    assert!(msg.contains("release one"), "{msg}");
    assert_eq!(
        (a.header().sequence, fnv(a.pixels())),
        (0, expected_hash(0))
    );
    drop(a);
    let c = sub.next_held(Duration::from_secs(10)).unwrap().unwrap();
    assert_eq!(c.header().sequence, 2);
    // The publisher goes on over held frames: they are the subscriber's, not overwritten.
    for seq in 4..40 {
        publish(&mut p, seq);
    }
    drop(sub);
    assert_eq!(fnv(b.pixels()), expected_hash(1));
    assert_eq!(fnv(c.pixels()), expected_hash(2));
}

#[test]
fn late_subscriber_gets_camera_info_and_updates() {
    let cam = camera("info");
    let mut p = Publisher::new(&cam, &opts(2, 2)).unwrap();
    p.publish_camera_info(&camera_info()).unwrap();
    publish(&mut p, 0);
    let mut late = Subscriber::connect(&cam).unwrap();
    // The daemon hands its history to new subscribers when it next publishes.
    publish(&mut p, 1);
    assert_eq!(late.camera_info().unwrap(), Some(camera_info()));
    let changed = CameraInfoMsg {
        calibration_id: 8,
        ..camera_info()
    };
    p.publish_camera_info(&changed).unwrap();
    assert_eq!(late.camera_info().unwrap(), Some(changed));
}

#[test]
fn errors_name_the_problem() {
    let missing = camera("missing");
    match Subscriber::connect(&missing) {
        Err(Error::NoSuchCamera { camera, .. }) => assert_eq!(camera, missing),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("connected to a camera nobody publishes"),
    }
    assert!(Subscriber::connect("bad/name").is_err());

    // A daemon of another layout version.
    use iceoryx2::prelude::*;
    let cam = camera("version");
    let node = NodeBuilder::new()
        .config(&pinhole::share::ipc::config("test").unwrap())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<pinhole::share::ipc::FileService>()
        .unwrap();
    let name = ServiceName::new(&format!("pinhole/{cam}/frames")).unwrap();
    let _service = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .create_with_attributes(
            &AttributeSpecifier::new()
                .define(
                    &"pinhole.layout_version".try_into().unwrap(),
                    &"999".try_into().unwrap(),
                )
                .unwrap()
                .define(
                    &"pinhole.camera".try_into().unwrap(),
                    &cam.as_str().try_into().unwrap(),
                )
                .unwrap(),
        )
        .unwrap();
    match Subscriber::connect(&cam) {
        Err(Error::VersionMismatch {
            daemon, library, ..
        }) => {
            assert_eq!(daemon, "999");
            assert_eq!(library, pinhole::share::LAYOUT_VERSION);
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("connected across layout versions"),
    }

    // The daemon stops while a subscriber is connected.
    let cam = camera("gone");
    let mut p = Publisher::new(&cam, &opts(2, 1)).unwrap();
    let mut sub = Subscriber::connect(&cam).unwrap();
    publish(&mut p, 0);
    drop(p);
    assert!(
        sub.next_frame(Duration::from_secs(5)).unwrap().is_some(),
        "sent frame still readable"
    );
    match sub.next_frame(Duration::from_millis(50)) {
        Err(Error::DaemonGone { camera }) => assert_eq!(camera, cam),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("no error after the daemon stopped"),
    }
}

/// Two subscriber processes get the same frames, read in place from the publisher's segment.
#[test]
fn two_subscriber_processes_get_the_same_frames() {
    let cam = camera("two");
    let mut p = Publisher::new(&cam, &opts(16, 2)).unwrap();
    let (mut a, mut a_out) = spawn("count", &cam, 10);
    let (mut b, mut b_out) = spawn("count", &cam, 10);
    wait_for(&mut a_out, "CONNECTED");
    wait_for(&mut b_out, "CONNECTED");
    let locations: Vec<ShmLocation> = (0..10)
        .map(|seq| {
            let loc = publish(&mut p, seq).expect("loan in /dev/shm");
            std::thread::sleep(Duration::from_millis(5));
            loc
        })
        .collect();
    for (child, out) in [(&mut a, &mut a_out), (&mut b, &mut b_out)] {
        let mut seen = Vec::new();
        loop {
            let line = wait_for(out, "");
            if line.starts_with("DONE") {
                break;
            }
            let Some(at) = line.find("FRAME ") else {
                continue;
            };
            let rest = &line[at + "FRAME ".len()..];
            let f: Vec<&str> = rest.split(' ').collect();
            let seq: u64 = f[0].parse().unwrap();
            let hash: u64 = f[1].parse().unwrap();
            assert_eq!(hash, expected_hash(seq));
            let loc = &locations[seq as usize];
            assert_eq!(
                f[2],
                loc.file.to_str().unwrap(),
                "frame {seq} read from another file"
            );
            assert_eq!(
                f[3].parse::<u64>().unwrap(),
                loc.offset,
                "frame {seq} read elsewhere"
            );
            seen.push(seq);
        }
        assert_eq!(seen, (0..10).collect::<Vec<_>>());
        assert!(child.wait().unwrap().success());
    }
}

/// A subscriber killed while holding a sample and one that never reads do not stop the
/// publisher, and a new subscriber still works (it takes the dead one's slot).
#[test]
fn killed_and_stuck_subscribers_do_not_block_the_publisher() {
    let cam = camera("kill");
    let p = Publisher::new(&cam, &opts(2, 2)).unwrap();
    let feeder = Feeder::start(p);
    let (mut holder, mut holder_out) = spawn("hold", &cam, 0);
    let (mut stuck, mut stuck_out) = spawn("stuck", &cam, 0);
    wait_for(&mut holder_out, "HOLDING");
    wait_for(&mut stuck_out, "CONNECTED");
    holder.kill().unwrap(); // SIGKILL, sample still borrowed
    holder.wait().unwrap();
    let before = feeder.sent();
    feeder.wait_sent(before + 300);

    // Both subscriber slots were taken (dead holder + stuck); the new one needs the holder's.
    let (mut next, mut next_out) = spawn("count", &cam, 5);
    wait_for(&mut next_out, "DONE");
    assert!(next.wait().unwrap().success());
    let before = feeder.sent();
    feeder.wait_sent(before + 100);

    stuck.kill().unwrap();
    stuck.wait().unwrap();
    let p = feeder.stop();
    assert_eq!(p.stats().bytes_copied, 0);
}

/// A crashed daemon is reported as gone.
#[test]
fn killed_daemon_is_reported_gone() {
    let cam = camera("daemon");
    let (mut daemon, mut out) = spawn("publish", &cam, 0);
    wait_for(&mut out, "PUBLISHING");
    let mut sub = Subscriber::connect(&cam).unwrap();
    assert!(sub.next_frame(Duration::from_secs(30)).unwrap().is_some());
    daemon.kill().unwrap();
    daemon.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let err = loop {
        match sub.next_frame(Duration::from_millis(100)) {
            Err(e) => break e,
            Ok(_) => assert!(Instant::now() < deadline, "daemon death not noticed"),
        }
    };
    assert!(matches!(err, Error::DaemonGone { .. }), "{err}");
    // The camera's services go away once the dead daemon is cleaned up and we leave.
    drop(sub);
    let leftover: Vec<_> = pinhole::share::list_cameras()
        .unwrap()
        .into_iter()
        .filter(|c| c.camera == cam)
        .collect();
    assert!(leftover.is_empty(), "stale services: {leftover:?}");
}

/// A 12 MP RGB frame (36.5 MB) goes through the same zero-copy path as a small one.
#[test]
fn twelve_megapixel_frames() {
    let (w, h) = (4056u32, 3040u32);
    let len = (w * h * 3) as usize;
    let cam = camera("12mp");
    let mut p = Publisher::new(
        &cam,
        &PublishOptions {
            subscriber_buffer: 1,
            max_subscribers: 1,
            ..PublishOptions::for_frame(w as usize, h as usize)
        },
    )
    .unwrap();
    let mut sub = Subscriber::connect(&cam).unwrap();
    for seq in 0..3u64 {
        let buf = p.loan_frame(len).unwrap();
        for (i, b) in buf.iter_mut().enumerate().step_by(4099) {
            *b = (i as u64 ^ seq) as u8;
        }
        buf[len - 1] = seq as u8;
        let loan = shm_location(buf.as_ptr()).expect("loan in /dev/shm");
        let mut hd = header(seq);
        hd.width = w;
        hd.height = h;
        hd.stride = w * 3;
        p.commit_frame(hd).unwrap();
        let f = sub.next_frame(Duration::from_secs(10)).unwrap().unwrap();
        assert_eq!((f.header().width, f.header().height), (w, h));
        assert_eq!(f.pixels().len(), len);
        assert_eq!(f.pixels()[len - 1], seq as u8);
        assert_eq!(f.pixels()[4099 * 7], ((4099 * 7) as u64 ^ seq) as u8);
        assert_eq!(
            shm_location(f.pixels().as_ptr()),
            Some(loan),
            "not the same bytes"
        );
        assert_eq!(f.image().dimensions(), (w, h));
    }
    assert_eq!(p.stats().bytes_copied, 0);
}
