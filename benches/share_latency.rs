//! Publish-to-receive latency of frames over iceoryx2 (subscriber blocking on the frame event,
//! and busy polling) against sending the same bytes over a Unix socket, for 1080p and 12 MP
//! RGB8 frames, in one run.
//!
//! Publisher and receiver are two threads of this process; iceoryx2 does not special-case
//! that, the samples still travel through the shared-memory segment. Each frame waits for the
//! receiver's report before the next is sent, so every measurement starts with an idle
//! receiver. Latency is `receiver clock - publisher clock` on CLOCK_MONOTONIC, from just before
//! the send (for iceoryx2: the header's `publish_monotonic_ns`) to the frame being readable
//! by the receiver. Prints p50/p99 tables, then runs the same as criterion benchmarks (mean).
//!
//! `cargo bench --bench share_latency` (add `-- --quick` for a short criterion pass).

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion};
use pinhole::share::{monotonic_ns, FrameHeader, PublishOptions, Publisher, Subscriber};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    IoxEvent,
    IoxPoll,
    UnixSocket,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::IoxEvent => "iceoryx2 event wait",
            Kind::IoxPoll => "iceoryx2 busy poll",
            Kind::UnixSocket => "unix socket",
        }
    }
}

enum Sender {
    Iox(Box<Publisher>),
    Socket(UnixStream, Vec<u8>),
}

struct Link {
    sender: Sender,
    width: u32,
    height: u32,
    seq: u64,
    latencies: mpsc::Receiver<u64>,
    receiver: Option<JoinHandle<()>>,
}

const STOP: u64 = u64::MAX;

impl Link {
    fn new(kind: Kind, width: u32, height: u32, tag: &str) -> Self {
        let len = width as usize * height as usize * 3;
        let (tx, rx) = mpsc::channel();
        let (sender, receiver) = match kind {
            Kind::IoxEvent | Kind::IoxPoll => {
                let camera = format!("bench{}-{tag}", std::process::id());
                let opts = PublishOptions {
                    max_subscribers: 1,
                    ..PublishOptions::for_frame(width as usize, height as usize)
                };
                let publisher = Publisher::new(&camera, &opts).expect("publisher");
                let poll = kind == Kind::IoxPoll;
                let handle = std::thread::spawn(move || {
                    let mut sub = Subscriber::connect(&camera).expect("subscriber");
                    loop {
                        let frame = if poll {
                            while !sub.has_frame().expect("poll") {
                                std::hint::spin_loop();
                            }
                            sub.try_next_frame()
                                .expect("receive")
                                .expect("queued frame")
                        } else {
                            match sub.next_frame(Duration::from_secs(10)).expect("receive") {
                                Some(f) => f,
                                None => panic!("no frame for 10 s"),
                            }
                        };
                        let px = frame.pixels();
                        // Touch both ends: the frame is readable, not just announced.
                        std::hint::black_box((px[0], px[px.len() - 1]));
                        let now = monotonic_ns();
                        if frame.header().sequence == STOP {
                            return;
                        }
                        let _ = tx.send(now - frame.header().publish_monotonic_ns);
                    }
                });
                // Frames sent before the subscriber exists are not for it.
                let deadline = std::time::Instant::now() + Duration::from_secs(30);
                while publisher.subscriber_count() == 0 {
                    assert!(
                        std::time::Instant::now() < deadline,
                        "subscriber never connected"
                    );
                    std::thread::sleep(Duration::from_millis(1));
                }
                (Sender::Iox(Box::new(publisher)), handle)
            }
            Kind::UnixSocket => {
                let (a, mut b) = UnixStream::pair().expect("socketpair");
                let handle = std::thread::spawn(move || {
                    let mut buf = vec![0u8; len];
                    let mut head = [0u8; 16];
                    loop {
                        b.read_exact(&mut head).expect("read header");
                        let t0 = u64::from_le_bytes(head[..8].try_into().unwrap());
                        let n = u64::from_le_bytes(head[8..].try_into().unwrap()) as usize;
                        if n == 0 {
                            return;
                        }
                        b.read_exact(&mut buf[..n]).expect("read frame");
                        std::hint::black_box((buf[0], buf[n - 1]));
                        let _ = tx.send(monotonic_ns() - t0);
                    }
                });
                let frame: Vec<u8> = (0..len).map(|i| i as u8).collect();
                (Sender::Socket(a, frame), handle)
            }
        };
        Self {
            sender,
            width,
            height,
            seq: 0,
            latencies: rx,
            receiver: Some(receiver),
        }
    }

    fn send(&mut self, seq: u64) {
        match &mut self.sender {
            Sender::Iox(p) => {
                let len = self.width as usize * self.height as usize * 3;
                let buf = p.loan_frame(len).expect("loan");
                // The ISP writes the pixels in place; the transport does not touch them.
                buf[0] = seq as u8;
                buf[len - 1] = seq as u8;
                p.commit_frame(FrameHeader {
                    sequence: seq,
                    width: self.width,
                    height: self.height,
                    stride: self.width * 3,
                    ..FrameHeader::default()
                })
                .expect("commit");
            }
            Sender::Socket(s, frame) => {
                let n = if seq == STOP { 0 } else { frame.len() as u64 };
                let mut head = [0u8; 16];
                head[..8].copy_from_slice(&monotonic_ns().to_le_bytes());
                head[8..].copy_from_slice(&n.to_le_bytes());
                s.write_all(&head).expect("write header");
                if n > 0 {
                    s.write_all(frame).expect("write frame");
                }
            }
        }
    }

    /// Sends one frame and returns its latency in ns.
    fn one(&mut self) -> u64 {
        self.send(self.seq);
        self.seq += 1;
        self.latencies.recv().expect("receiver alive")
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.send(STOP);
        if let Some(h) = self.receiver.take() {
            let _ = h.join();
        }
    }
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize] as f64 / 1e3
}

fn main() {
    let sizes = [
        ("1080p", 1920u32, 1080u32, 300usize),
        ("12MP", 4000, 3000, 100),
    ];
    let kinds = [Kind::IoxEvent, Kind::IoxPoll, Kind::UnixSocket];
    println!(
        "{:<8} {:<22} {:>8} {:>11} {:>11} {:>11}",
        "frame", "transport", "frames", "p50 us", "p99 us", "max us"
    );
    for &(label, w, h, n) in &sizes {
        for &kind in &kinds {
            let mut link = Link::new(kind, w, h, &format!("pct-{label}-{kind:?}"));
            // Warm-up: fault in every chunk of the segment and the socket buffers.
            for _ in 0..10 {
                link.one();
            }
            let mut lat: Vec<u64> = (0..n).map(|_| link.one()).collect();
            lat.sort_unstable();
            println!(
                "{:<8} {:<22} {:>8} {:>11.1} {:>11.1} {:>11.1}",
                label,
                kind.name(),
                n,
                percentile(&lat, 0.5),
                percentile(&lat, 0.99),
                percentile(&lat, 1.0)
            );
        }
    }

    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args();
    let mut group = c.benchmark_group("share_latency");
    for &(label, w, h, _) in &sizes {
        for &kind in &kinds {
            let mut link = Link::new(kind, w, h, &format!("crit-{label}-{kind:?}"));
            group.bench_function(BenchmarkId::new(kind.name(), label), |b| {
                b.iter_custom(|iters| Duration::from_nanos((0..iters).map(|_| link.one()).sum()))
            });
        }
    }
    group.finish();
    c.final_summary();
}
