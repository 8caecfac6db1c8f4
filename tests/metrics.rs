//! The Prometheus endpoint over real HTTP: scrapes while another thread records frames, the
//! values, labels and types they carry, histogram consistency, the Prometheus project's own
//! parser (`tools/metrics/check_exposition.py`), requests that are garbage, too big, slow or
//! wrong, `stop`, and that recording a frame allocates nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};
use std::thread;
use std::time::Duration;

use pinhole::metrics::{serve, CameraMetrics, CameraState, DropReason, Metrics, Stage};

// ---- allocation counting, per thread (the other tests run in parallel) ----

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_one() {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|a| a.set(a.get() + 1));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

// ---- a tiny client and a parser of the text format, enough to check values ----

struct Answer {
    status: u16,
    headers: Vec<(String, String)>,
    body: String,
}

impl Answer {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
}

fn request(addr: SocketAddr, raw: &[u8]) -> Answer {
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(raw).unwrap();
    let mut out = Vec::new();
    s.read_to_end(&mut out).unwrap();
    let text = String::from_utf8(out).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").expect("an HTTP answer");
    let mut lines = head.lines();
    let status = lines.next().unwrap();
    assert!(status.starts_with("HTTP/1.1 "), "{status}");
    let status = status[9..12].parse().unwrap();
    let headers: Vec<(String, String)> = lines
        .map(|l| {
            let (k, v) = l.split_once(':').unwrap();
            (k.trim().to_string(), v.trim().to_string())
        })
        .collect();
    let answer = Answer {
        status,
        headers,
        body: body.to_string(),
    };
    if let Some(len) = answer.header("content-length") {
        if !raw.starts_with(b"HEAD ") {
            assert_eq!(len.parse::<usize>().unwrap(), answer.body.len());
        }
    }
    answer
}

fn scrape(addr: SocketAddr) -> String {
    let a = request(addr, b"GET /metrics HTTP/1.1\r\nHost: test\r\n\r\n");
    assert_eq!(a.status, 200, "{}", a.body);
    assert_eq!(
        a.header("content-type"),
        Some("text/plain; version=0.0.4; charset=utf-8")
    );
    a.body
}

type Labels = Vec<(String, String)>;

/// `name{k="v",...}` -> value, labels sorted; plus `# TYPE` per name.
#[derive(Default)]
struct Exposition {
    samples: BTreeMap<(String, Labels), f64>,
    types: BTreeMap<String, String>,
}

impl Exposition {
    fn parse(text: &str) -> Self {
        let mut e = Exposition::default();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let (name, typ) = rest.split_once(' ').unwrap();
                e.types.insert(name.to_string(), typ.to_string());
                continue;
            }
            if line.starts_with('#') || line.is_empty() {
                continue;
            }
            let (series, value) = line.rsplit_once(' ').unwrap();
            let value: f64 = value.parse().unwrap_or_else(|_| panic!("value in {line}"));
            let (name, labels) = match series.split_once('{') {
                Some((name, rest)) => {
                    let inner = rest.strip_suffix('}').unwrap();
                    let mut labels: Vec<(String, String)> = inner
                        .split("\",")
                        .filter(|p| !p.is_empty())
                        .map(|p| {
                            let (k, v) = p.split_once("=\"").unwrap();
                            (k.to_string(), v.trim_end_matches('"').to_string())
                        })
                        .collect();
                    labels.sort();
                    (name.to_string(), labels)
                }
                None => (series.to_string(), Vec::new()),
            };
            let old = e.samples.insert((name, labels), value);
            assert!(old.is_none(), "duplicate series: {line}");
        }
        e
    }

    fn get(&self, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
        let mut l: Vec<(String, String)> = labels
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        l.sort();
        self.samples.get(&(name.to_string(), l)).copied()
    }

    fn value(&self, name: &str, labels: &[(&str, &str)]) -> f64 {
        self.get(name, labels)
            .unwrap_or_else(|| panic!("no {name} {labels:?}"))
    }

    /// Every histogram series: buckets cumulative, `+Inf` last and equal to `_count`, `_sum`
    /// there. Returns how many series it checked.
    fn check_histograms(&self) -> usize {
        let mut checked = 0;
        for (name, typ) in &self.types {
            if typ != "histogram" {
                continue;
            }
            let bucket = format!("{name}_bucket");
            let mut series: BTreeMap<Labels, Vec<(f64, f64)>> = BTreeMap::new();
            for ((n, labels), v) in &self.samples {
                if *n != bucket {
                    continue;
                }
                let le = labels.iter().find(|(k, _)| k == "le").unwrap().1.clone();
                let le: f64 = if le == "+Inf" {
                    f64::INFINITY
                } else {
                    le.parse().unwrap()
                };
                let rest: Vec<_> = labels.iter().filter(|(k, _)| k != "le").cloned().collect();
                series.entry(rest).or_default().push((le, *v));
            }
            for (labels, mut buckets) in series {
                buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
                assert!(buckets.len() > 2, "{name} {labels:?}");
                assert_eq!(
                    buckets.last().unwrap().0,
                    f64::INFINITY,
                    "{name} {labels:?}"
                );
                for w in buckets.windows(2) {
                    assert!(w[0].1 <= w[1].1, "{name} {labels:?}: {buckets:?}");
                }
                let key = |suffix: &str| (format!("{name}{suffix}"), labels.clone());
                let count = self.samples[&key("_count")];
                let sum = self.samples[&key("_sum")];
                assert_eq!(count, buckets.last().unwrap().1, "{name} {labels:?}");
                assert!(
                    sum >= 0.0 && (count > 0.0 || sum == 0.0),
                    "{name} {labels:?}"
                );
                checked += 1;
            }
        }
        checked
    }
}

fn start(metrics: &Arc<Metrics>) -> (SocketAddr, Arc<AtomicBool>, thread::JoinHandle<()>) {
    let stop = Arc::new(AtomicBool::new(false));
    let (addr, handle) = serve("127.0.0.1:0", Arc::clone(metrics), Arc::clone(&stop)).unwrap();
    assert!(addr.ip().is_loopback() && addr.port() != 0);
    (addr, stop, handle)
}

fn finish(stop: Arc<AtomicBool>, handle: thread::JoinHandle<()>) {
    stop.store(true, Ordering::Release);
    handle.join().unwrap();
}

/// Latency of frame `i`: one per bucket region, so the bucket counts are known.
const LATENCIES_US: [u64; 4] = [1_500, 12_000, 40_000, 300_000];

fn record_frame(c: &CameraMetrics, i: u64) {
    c.frame_captured();
    c.stage_time(Stage::Source, Duration::from_micros(200));
    c.stage_time(Stage::Develop, Duration::from_micros(8_000));
    c.stage_time(Stage::Undistort, Duration::from_micros(3_000));
    c.stage_time(Stage::Publish, Duration::from_micros(100));
    if i % 10 == 9 {
        c.dropped(DropReason::Pipeline);
    } else {
        c.frame_published(Duration::from_micros(LATENCIES_US[(i % 4) as usize]));
    }
}

fn published_below(n: u64, limit_us: u64) -> u64 {
    (0..n)
        .filter(|i| i % 10 != 9 && LATENCIES_US[(i % 4) as usize] <= limit_us)
        .count() as u64
}

// ---- the tests ----

#[test]
fn scrape_while_frames_flow() {
    // At least this many frames, and more until the scrapes below are done.
    const FRAMES: u64 = 4_000;
    const SCRAPES: usize = 3;
    let metrics = Arc::new(Metrics::new());
    let (addr, stop, server) = start(&metrics);
    let (half_tx, half_rx) = mpsc::channel();
    let scraped = Arc::new(AtomicUsize::new(0));
    let recorder = {
        let metrics = Arc::clone(&metrics);
        let scraped = Arc::clone(&scraped);
        thread::spawn(move || {
            let front = metrics.camera("front");
            let rear = metrics.camera("rear");
            front.set_state(CameraState::Streaming);
            rear.set_state(CameraState::Waiting);
            let mut i = 0;
            let mut after_first_scrape = 0;
            // Bounded even if the scraping side fails.
            while i < 20_000_000 {
                if i == FRAMES / 2 {
                    half_tx.send(()).unwrap();
                }
                record_frame(&front, i);
                if i % 4 == 0 {
                    record_frame(&rear, i / 4);
                }
                i += 1;
                let s = scraped.load(Ordering::Acquire);
                after_first_scrape += u64::from(s >= 1);
                if i >= FRAMES && s >= SCRAPES && after_first_scrape >= 100 {
                    break;
                }
            }
            front.driver_dropped(7);
            front.set_subscribers(3);
            rear.reconnect();
            rear.reconnect();
            rear.dropped(DropReason::Bad);
            rear.dropped(DropReason::Failed);
            i
        })
    };

    // Scrapes while the recorder runs (it goes on until they are done): counters only grow,
    // every histogram is consistent in every scrape.
    half_rx.recv().unwrap();
    let mut seen = Vec::new();
    for _ in 0..SCRAPES {
        let e = Exposition::parse(&scrape(addr));
        let captured = e.value("pinhole_frames_captured_total", &[("camera", "front")]);
        assert!(captured >= (FRAMES / 2) as f64, "{captured}");
        assert!(
            seen.last().is_none_or(|&last| captured >= last),
            "{captured} {seen:?}"
        );
        seen.push(captured);
        assert_eq!(e.check_histograms(), 12);
        scraped.fetch_add(1, Ordering::Release);
    }
    let frames = recorder.join().unwrap();
    assert!(seen[0] < frames as f64, "{seen:?} then {frames}");
    eprintln!("captured counts seen while recording: {seen:?}, then {frames}");

    let text = scrape(addr);
    let e = Exposition::parse(&text);
    for (name, typ) in [
        ("pinhole_build_info", "gauge"),
        ("pinhole_frames_captured_total", "counter"),
        ("pinhole_frames_published_total", "counter"),
        ("pinhole_frames_dropped_total", "counter"),
        ("pinhole_driver_dropped_frames_total", "counter"),
        ("pinhole_stage_duration_seconds", "histogram"),
        ("pinhole_capture_to_publish_seconds", "histogram"),
        ("pinhole_subscribers", "gauge"),
        ("pinhole_reconnects_total", "counter"),
        ("pinhole_stream_restarts_total", "counter"),
        ("pinhole_camera_up", "gauge"),
        ("pinhole_camera_state", "gauge"),
    ] {
        assert_eq!(e.types.get(name).map(String::as_str), Some(typ), "{name}");
    }
    // Two cameras x (5 stages + 1 latency).
    assert_eq!(e.check_histograms(), 12);
    let version = env!("CARGO_PKG_VERSION");
    assert_eq!(e.value("pinhole_build_info", &[("version", version)]), 1.0);

    let front = [("camera", "front")];
    let drops = frames / 10;
    let published = frames - drops;
    assert_eq!(
        e.value("pinhole_frames_captured_total", &front),
        frames as f64
    );
    assert_eq!(
        e.value("pinhole_frames_published_total", &front),
        published as f64
    );
    let dropped = |camera, reason| {
        e.value(
            "pinhole_frames_dropped_total",
            &[("camera", camera), ("reason", reason)],
        )
    };
    assert_eq!(dropped("front", "pipeline"), drops as f64);
    assert_eq!(dropped("front", "bad"), 0.0);
    assert_eq!(dropped("rear", "bad"), 1.0);
    assert_eq!(dropped("rear", "failed"), 1.0);
    assert_eq!(e.value("pinhole_driver_dropped_frames_total", &front), 7.0);
    assert_eq!(e.value("pinhole_subscribers", &front), 3.0);
    assert_eq!(
        e.value("pinhole_reconnects_total", &[("camera", "rear")]),
        2.0
    );
    assert_eq!(e.value("pinhole_camera_up", &front), 1.0);
    assert_eq!(e.value("pinhole_camera_up", &[("camera", "rear")]), 0.0);
    let state = |camera, state| {
        e.value(
            "pinhole_camera_state",
            &[("camera", camera), ("state", state)],
        )
    };
    assert_eq!(state("rear", "waiting"), 1.0);
    assert_eq!(state("rear", "streaming"), 0.0);

    // Latency histogram: exact bucket counts, count and sum.
    let lat = |suffix: &str, le: Option<&str>| {
        let mut l = vec![("camera", "front")];
        if let Some(le) = le {
            l.push(("le", le));
        }
        e.value(&format!("pinhole_capture_to_publish_seconds{suffix}"), &l)
    };
    assert_eq!(lat("_count", None), published as f64);
    for (le, limit_us) in [
        ("0.002", 2_000),
        ("0.015", 15_000),
        ("0.05", 50_000),
        ("0.3", 300_000),
    ] {
        assert_eq!(
            lat("_bucket", Some(le)),
            published_below(frames, limit_us) as f64,
            "le={le}"
        );
    }
    assert_eq!(lat("_bucket", Some("+Inf")), published as f64);
    let want_sum: f64 = (0..frames)
        .filter(|i| i % 10 != 9)
        .map(|i| LATENCIES_US[(i % 4) as usize] as f64 * 1e-6)
        .sum();
    assert!(
        (lat("_sum", None) - want_sum).abs() < 1e-9 * want_sum,
        "{}",
        lat("_sum", None)
    );
    // A stage that never ran is there, empty; one that ran counted every frame.
    let stage_count = |stage| {
        e.value(
            "pinhole_stage_duration_seconds_count",
            &[("camera", "front"), ("stage", stage)],
        )
    };
    assert_eq!(stage_count("denoise"), 0.0);
    assert_eq!(stage_count("develop"), frames as f64);

    check_with_prometheus_parser(&text, false, &["front", "rear"]);
    finish(stop, server);
}

#[test]
fn openmetrics_when_the_scraper_asks_for_it() {
    let metrics = Arc::new(Metrics::new());
    let (addr, stop, server) = start(&metrics);
    let c = metrics.camera("cam0");
    for i in 0..20 {
        record_frame(&c, i);
    }
    // What Prometheus sends by default (after protobuf, which we do not speak).
    let a = request(
        addr,
        b"GET /metrics HTTP/1.1\r\nHost: t\r\nAccept: application/openmetrics-text;version=1.0.0;q=0.5,\
          application/openmetrics-text;version=0.0.1;q=0.4,text/plain;version=0.0.4;q=0.3,*/*;q=0.2\r\n\r\n",
    );
    assert_eq!(a.status, 200);
    assert_eq!(
        a.header("content-type"),
        Some("application/openmetrics-text; version=1.0.0; charset=utf-8")
    );
    assert!(a.body.ends_with("# EOF\n"), "{}", a.body);
    assert!(a.body.contains("# TYPE pinhole_build info\n"));
    assert!(a
        .body
        .contains("# UNIT pinhole_stage_duration_seconds seconds\n"));
    assert!(a
        .body
        .contains("pinhole_frames_captured_total{camera=\"cam0\"} 20\n"));
    check_with_prometheus_parser(&a.body, true, &["cam0"]);
    finish(stop, server);
}

#[test]
fn removed_camera_disappears_from_the_scrape() {
    let metrics = Arc::new(Metrics::new());
    let (addr, stop, server) = start(&metrics);
    let gone = metrics.camera("gone");
    metrics.camera("kept").frame_captured();
    gone.frame_captured();
    assert!(scrape(addr).contains("camera=\"gone\""));
    metrics.remove_camera("gone");
    // The graph may still hold the handle for a moment: it records into nothing.
    gone.frame_captured();
    let text = scrape(addr);
    assert!(!text.contains("gone"), "{text}");
    let e = Exposition::parse(&text);
    assert_eq!(
        e.value("pinhole_frames_captured_total", &[("camera", "kept")]),
        1.0
    );
    assert_eq!(e.check_histograms(), 6);
    finish(stop, server);
}

#[test]
fn wrong_requests_get_clear_answers_and_do_not_break_the_server() {
    let metrics = Arc::new(Metrics::new());
    metrics.camera("cam0");
    let (addr, stop, server) = start(&metrics);

    let a = request(addr, b"\x00\x01\x02garbage\xff\xfe\r\n\r\n");
    assert_eq!(a.status, 400, "{}", a.body);
    assert!(a.body.contains("GET /metrics"), "{}", a.body);

    let a = request(addr, b"POST /metrics HTTP/1.1\r\nContent-Length: 0\r\n\r\n");
    assert_eq!(a.status, 405);
    assert_eq!(a.header("allow"), Some("GET, HEAD"));

    let a = request(addr, b"GET /nope HTTP/1.1\r\n\r\n");
    assert_eq!(a.status, 404);
    assert!(a.body.contains("/metrics"));

    let a = request(addr, b"GET / HTTP/1.1\r\n\r\n");
    assert_eq!(a.status, 200);
    assert_eq!(a.body, "pinhole metrics: scrape /metrics\n");

    let a = request(addr, b"GET /metrics?x=1 HTTP/1.0\r\n\r\n");
    assert_eq!(a.status, 200);
    assert!(a.body.contains("pinhole_camera_up{camera=\"cam0\"} 0"));

    let a = request(addr, b"HEAD /metrics HTTP/1.1\r\n\r\n");
    assert_eq!(a.status, 200);
    assert!(a.body.is_empty());
    assert!(
        a.header("content-length")
            .unwrap()
            .parse::<usize>()
            .unwrap()
            > 100
    );

    // A head bigger than the server reads: refused without reading it all.
    let mut big = b"GET /metrics HTTP/1.1\r\nX-Filler: ".to_vec();
    big.extend(std::iter::repeat_n(b'a', 64 * 1024));
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(&big).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    assert!(out.starts_with("HTTP/1.1 431 "), "{out}");

    // Too many header lines.
    let mut many = b"GET /metrics HTTP/1.1\r\n".to_vec();
    for i in 0..100 {
        many.extend(format!("X-{i}: y\r\n").as_bytes());
    }
    many.extend(b"\r\n");
    assert_eq!(request(addr, &many).status, 431);

    // A client that connects and closes without a word.
    drop(TcpStream::connect(addr).unwrap());

    // Still serving.
    assert!(scrape(addr).contains("pinhole_build_info"));
    finish(stop, server);
}

#[test]
fn slow_clients_do_not_hold_the_server() {
    let metrics = Arc::new(Metrics::new());
    let (addr, stop, server) = start(&metrics);
    let mut slow = Vec::new();
    for _ in 0..3 {
        let mut s = TcpStream::connect(addr).unwrap();
        s.write_all(b"GET /metrics HTTP/1.1\r\nHost: sl").unwrap();
        slow.push(s);
    }
    let silent = TcpStream::connect(addr).unwrap();
    for _ in 0..5 {
        assert!(scrape(addr).contains("pinhole_build_info"));
    }
    // One of them finishes its request late and still gets its answer.
    slow[0].write_all(b"ow\r\n\r\n").unwrap();
    let mut out = String::new();
    slow[0].read_to_string(&mut out).unwrap();
    assert!(out.starts_with("HTTP/1.1 200 "), "{out}");
    // Stopping does not wait for the others to finish.
    finish(stop, server);
    drop(silent);
}

#[test]
fn stop_stops_the_server() {
    let metrics = Arc::new(Metrics::new());
    let (addr, stop, server) = start(&metrics);
    assert!(scrape(addr).contains("pinhole_build_info"));
    finish(stop, server);
    let e = TcpStream::connect(addr).unwrap_err();
    assert_eq!(e.kind(), std::io::ErrorKind::ConnectionRefused, "{e}");
}

#[test]
fn a_taken_port_or_a_bad_address_is_a_clear_error() {
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let listen = taken.local_addr().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let e = serve(&listen, Arc::new(Metrics::new()), stop.clone())
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("config `metrics.listen`: cannot listen on"),
        "{e}"
    );
    assert!(!e.contains('\n'), "{e}");
    let e = serve("localhost:9464", Arc::new(Metrics::new()), stop)
        .unwrap_err()
        .to_string();
    assert!(e.contains("127.0.0.1:9464"), "{e}");
}

#[test]
fn recording_a_frame_does_not_allocate() {
    let metrics = Metrics::new();
    let c = metrics.camera("cam0");
    // Outside the counted stretch, as the graph does at start-up.
    record_frame(&c, 0);
    COUNTING.with(|on| on.set(true));
    for i in 0..10_000 {
        record_frame(&c, i);
        c.driver_dropped(1);
        c.dropped(DropReason::Bad);
        c.set_subscribers(2);
        c.reconnect();
        c.set_state(CameraState::Streaming);
        c.stage_time(Stage::Denoise, Duration::from_millis(3));
    }
    COUNTING.with(|on| on.set(false));
    let allocations = ALLOCATIONS.with(Cell::get);
    // The counter does count: rendering allocates.
    COUNTING.with(|on| on.set(true));
    let text = metrics.render();
    COUNTING.with(|on| on.set(false));
    assert_eq!(
        allocations, 0,
        "recording calls allocated {allocations} times"
    );
    assert!(ALLOCATIONS.with(Cell::get) > 0);
    assert!(text.contains("pinhole_frames_captured_total{camera=\"cam0\"} 10001"));
}

/// The checker itself: it must refuse a broken exposition, or its pass means nothing.
#[test]
fn the_checker_refuses_broken_expositions() {
    let metrics = Metrics::new();
    let c = metrics.camera("cam0");
    record_frame(&c, 0);
    let text = metrics.render();
    let Some(ok) = run_checker(&text, false, &["cam0"]) else {
        return;
    };
    assert!(ok);
    let no_family: String = text
        .lines()
        .filter(|l| !l.contains("pinhole_reconnects"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(run_checker(&no_family, false, &["cam0"]), Some(false));
    assert_eq!(run_checker(&text, false, &["cam1"]), Some(false));
    let bad_bucket = text.replace(
        "pinhole_capture_to_publish_seconds_bucket{camera=\"cam0\",le=\"+Inf\"} 1",
        "pinhole_capture_to_publish_seconds_bucket{camera=\"cam0\",le=\"+Inf\"} 0",
    );
    assert_ne!(bad_bucket, text);
    assert_eq!(run_checker(&bad_bucket, false, &["cam0"]), Some(false));
    let unparsable = text.replace(
        "pinhole_camera_up{camera=\"cam0\"} 0",
        "pinhole_camera_up{camera=cam0} zero",
    );
    assert_ne!(unparsable, text);
    assert_eq!(run_checker(&unparsable, false, &["cam0"]), Some(false));
}

fn check_with_prometheus_parser(text: &str, openmetrics: bool, cameras: &[&str]) {
    if let Some(ok) = run_checker(text, openmetrics, cameras) {
        assert!(ok, "tools/metrics/check_exposition.py refused:\n{text}");
    }
}

/// Runs `tools/metrics/check_exposition.py`; `None` (with a message) when python3 or its
/// `prometheus_client` is missing, which `PINHOLE_REQUIRE_PROMETHEUS_PARSER=1` (set by CI)
/// turns into a failure.
fn run_checker(text: &str, openmetrics: bool, cameras: &[&str]) -> Option<bool> {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tools/metrics/check_exposition.py"
    );
    let require = std::env::var_os("PINHOLE_REQUIRE_PROMETHEUS_PARSER").is_some_and(|v| v == "1");
    let mut cmd = Command::new("python3");
    cmd.arg(script).arg("--cameras").arg(cameras.join(","));
    if openmetrics {
        cmd.arg("--openmetrics");
    }
    if require {
        cmd.arg("--require");
    }
    let child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) => {
            assert!(!require, "cannot run python3: {e}");
            eprintln!("skipped the Prometheus parser check: cannot run python3 ({e})");
            return None;
        }
    };
    child
        .stdin
        .take()
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    match out.status.code() {
        Some(0) => Some(true),
        Some(77) => {
            eprintln!("skipped the Prometheus parser check: {}", stderr.trim());
            None
        }
        Some(1) => {
            eprintln!("{stderr}");
            Some(false)
        }
        other => panic!("check_exposition.py ended with {other:?}: {stderr}"),
    }
}
