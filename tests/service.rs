//! `pinhole run` as a service, without systemd: the notify protocol is checked on a bound
//! datagram socket given as `NOTIFY_SOCKET` (what systemd does), with several cameras in one
//! daemon, a reload on SIGHUP and through `pinhole reload` (applied or refused, the camera going
//! on with its old config), one stalled camera restarted while the watchdog pings go on, a hung
//! band pool withholding them, a camera that cannot be opened failed in READY's STATUS without
//! holding up the others, and a clean exit on SIGTERM.
//! (`tools/systemd/vm-test.sh` runs the packaged unit under real systemd in a VM.)

use std::io::{BufRead, BufReader};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use pinhole::share::Subscriber;

const WAIT: Duration = Duration::from_secs(120);

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_pinhole")
}

fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pinhole-svc-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small synthetic recording (with a calibration, so undistortion runs too).
fn recording(dir: &Path) -> PathBuf {
    let out = dir.join("rec");
    let st = Command::new(bin())
        .args(["synth", "--size", "160x120", "--frames", "3", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    out
}

/// The daemon with its notify socket, its stderr lines and its datagrams as channels.
struct Service {
    child: Child,
    lines: mpsc::Receiver<String>,
    notes: mpsc::Receiver<String>,
    log: Vec<String>,
    _dir: PathBuf,
}

impl Drop for Service {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Service {
    fn start(dir: &Path, config: &Path, env: &[(&str, &str)]) -> Self {
        let sock_path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&sock_path);
        let sock = UnixDatagram::bind(&sock_path).unwrap();
        let mut cmd = Command::new(bin());
        cmd.arg("run")
            .arg("--config")
            .arg(config)
            .env("NOTIFY_SOCKET", &sock_path)
            .env("PINHOLE_RUNTIME_DIR", dir.join("run"))
            .env_remove("JOURNAL_STREAM")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().unwrap();
        let (tx, lines) = mpsc::channel();
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines().map_while(|l| l.ok()) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let (ntx, notes) = mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 4096];
            while let Ok(n) = sock.recv(&mut buf) {
                if ntx
                    .send(String::from_utf8_lossy(&buf[..n]).into_owned())
                    .is_err()
                {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            notes,
            log: Vec::new(),
            _dir: dir.to_owned(),
        }
    }

    /// The next datagram that satisfies `f` (earlier ones are skipped).
    fn note(&mut self, what: &str, f: impl Fn(&str) -> bool) -> String {
        let t0 = Instant::now();
        loop {
            self.drain_lines();
            match self.notes.recv_timeout(Duration::from_millis(200)) {
                Ok(n) if f(&n) => return n,
                Ok(_) => {}
                Err(_) => assert!(
                    t0.elapsed() < WAIT,
                    "no notification {what}; log:\n{}",
                    self.log.join("\n")
                ),
            }
        }
    }

    /// Waits for a stderr line containing `text`.
    fn line(&mut self, text: &str) -> String {
        let t0 = Instant::now();
        if let Some(l) = self.log.iter().find(|l| l.contains(text)) {
            return l.clone();
        }
        loop {
            match self.lines.recv_timeout(Duration::from_millis(200)) {
                Ok(l) => {
                    self.log.push(l.clone());
                    if l.contains(text) {
                        return l;
                    }
                }
                Err(_) => assert!(
                    t0.elapsed() < WAIT,
                    "no log line with `{text}`; log:\n{}",
                    self.log.join("\n")
                ),
            }
        }
    }

    fn drain_lines(&mut self) {
        while let Ok(l) = self.lines.try_recv() {
            self.log.push(l);
        }
    }

    /// `pinhole reload` for this daemon (its pid file in the test's runtime directory):
    /// whether it exited 0, and its stdout and stderr.
    fn reload(&mut self) -> (bool, String) {
        let out = Command::new(bin())
            .arg("reload")
            .env("PINHOLE_RUNTIME_DIR", self._dir.join("run"))
            .env_remove("MAINPID")
            .output()
            .unwrap();
        self.drain_lines();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        (out.status.success(), text)
    }

    fn signal(&self, sig: i32) {
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, sig) }, 0);
    }

    /// SIGTERM, then the exit status and the notifications sent meanwhile.
    fn stop(mut self) -> (std::process::ExitStatus, Vec<String>) {
        self.signal(libc::SIGTERM);
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(t0.elapsed() < WAIT, "daemon did not stop on SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        };
        std::thread::sleep(Duration::from_millis(100));
        let notes: Vec<String> = self.notes.try_iter().collect();
        (status, notes)
    }
}

fn connect(camera: &str) -> Subscriber {
    let t0 = Instant::now();
    loop {
        match Subscriber::connect(camera) {
            Ok(s) => return s,
            Err(e) if t0.elapsed() > WAIT => panic!("{camera} never came up: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

fn camera_table(name: &str, rec: &Path, extra: &str) -> String {
    format!(
        "[[camera]]\nname = \"{name}\"\n[camera.source]\npath = {:?}\n{extra}\n",
        rec.display().to_string()
    )
}

/// A camera name no other test process uses (the iceoryx2 services are machine-wide).
fn unique(tag: &str) -> String {
    format!("{tag}{}", std::process::id())
}

/// Writes `dir/pinhole.toml`: the defaults, `top` (more sections), then a `[[camera]]` table
/// per (name, recording, extra keys).
fn write_config(dir: &Path, top: &str, cameras: &[(&str, &Path, &str)]) -> PathBuf {
    let cfg = dir.join("pinhole.toml");
    let tables: String = cameras
        .iter()
        .map(|(name, rec, extra)| camera_table(name, rec, extra))
        .collect();
    std::fs::write(&cfg, format!("{DEFAULTS}{top}{tables}")).unwrap();
    cfg
}

const DEFAULTS: &str = "[source]\npacing = \"fixed\"\nrate = 30.0\nloop = true\n\
                        [isp]\ndemosaic = \"bilinear\"\n[graph]\nthreads = 1\n";

#[test]
fn two_cameras_notify_reload_and_stop() {
    let dir = tmpdir("multi");
    let rec = recording(&dir);
    let (a, b, c) = (unique("svca"), unique("svcb"), unique("svcc"));
    let cfg = dir.join("pinhole.toml");
    let wb = |gains: &str| format!("[camera.isp]\nwhite_balance = {gains}\n");
    std::fs::write(
        &cfg,
        format!(
            "{DEFAULTS}{}{}",
            camera_table(&a, &rec, &wb("[1.0, 1.0, 1.0]")),
            camera_table(&b, &rec, "")
        ),
    )
    .unwrap();
    let mut svc = Service::start(&dir, &cfg, &[("WATCHDOG_USEC", "2000000")]);

    // READY once both cameras publish, with both in STATUS.
    let ready = svc.note("READY=1", |n| n.contains("READY=1"));
    assert!(ready.contains(&a) && ready.contains(&b), "{ready}");
    svc.note("WATCHDOG=1", |n| n == "WATCHDOG=1");
    let mut sub_a = connect(&a);
    let _sub_b = connect(&b);
    let f = sub_a
        .next_frame(Duration::from_secs(30))
        .unwrap()
        .expect("camera a publishes");
    assert_eq!(f.header().wb_gains, [1.0, 1.0, 1.0]);
    drop(f);

    // Reload: a's white balance changes in its running graph, b goes, c comes.
    std::fs::write(
        &cfg,
        format!(
            "{DEFAULTS}{}{}",
            camera_table(&a, &rec, &wb("[2.0, 1.0, 1.5]")),
            camera_table(&c, &rec, "")
        ),
    )
    .unwrap();
    let sent = Instant::now();
    svc.signal(libc::SIGHUP);
    let reloading = svc.note("RELOADING=1", |n| n.starts_with("RELOADING=1"));
    assert!(reloading.contains("\nMONOTONIC_USEC="), "{reloading}");
    svc.note("READY=1 after the reload", |n| n.contains("READY=1"));
    let applied = svc.line("reload applied");
    assert!(applied.contains(&format!("{a}: ISP settings")), "{applied}");
    assert!(applied.contains(&format!("{b}: removed")), "{applied}");
    assert!(applied.contains(&format!("{c}: added")), "{applied}");
    // The first frame with the new gains; no frame is restarted (a's sequence goes on).
    let mut last_seq = 0;
    let latency = loop {
        let f = sub_a
            .next_frame(Duration::from_secs(30))
            .unwrap()
            .expect("a keeps publishing through the reload");
        let h = *f.header();
        assert!(h.sequence >= last_seq, "a's stream was not restarted");
        last_seq = h.sequence;
        if h.wb_gains == [2.0, 1.0, 1.5] {
            break sent.elapsed();
        }
    };
    eprintln!(
        "SIGHUP to the first frame with the new settings: {:.1} ms",
        latency.as_secs_f64() * 1e3
    );
    let mut sub_c = connect(&c);
    assert!(sub_c.next_frame(Duration::from_secs(30)).unwrap().is_some());

    // A config that does not parse is refused and the running one kept.
    std::fs::write(
        &cfg,
        "[[camera]]\nname = \"x\"\n[camera.isp]\ndemosaic = \"magic\"\n",
    )
    .unwrap();
    svc.signal(libc::SIGHUP);
    svc.note("READY=1 after a refused reload", |n| n.contains("READY=1"));
    let refused = svc.line("reload refused");
    assert!(refused.contains("demosaic"), "{refused}");
    assert!(sub_a.next_frame(Duration::from_secs(30)).unwrap().is_some());
    drop(sub_a);

    // A change that needs a new stream (here the source's rate) restarts that camera only:
    // c's stream goes on without a gap in its sequence.
    let before_c = sub_c
        .next_frame(Duration::from_secs(30))
        .unwrap()
        .expect("c publishes")
        .header()
        .sequence;
    std::fs::write(
        &cfg,
        format!(
            "{DEFAULTS}{}{}",
            camera_table(
                &a,
                &rec,
                &format!(
                    "rate = 20.0
{}",
                    wb("[2.0, 1.0, 1.5]")
                )
            ),
            camera_table(&c, &rec, "")
        ),
    )
    .unwrap();
    svc.signal(libc::SIGHUP);
    let restarted = svc.line("restarted ([source] changed");
    assert!(
        restarted.contains(&a) && !restarted.contains(&c),
        "{restarted}"
    );
    let mut sub_a = connect(&a);
    assert!(sub_a.next_frame(Duration::from_secs(30)).unwrap().is_some());
    let mut last_c = before_c;
    for _ in 0..5 {
        let h = *sub_c
            .next_frame(Duration::from_secs(30))
            .unwrap()
            .expect("c keeps publishing")
            .header();
        assert!(h.sequence > last_c, "c's stream was restarted");
        last_c = h.sequence;
    }

    let (status, notes) = svc.stop();
    assert!(status.success(), "exit {status:?}");
    assert!(notes.iter().any(|n| n == "STOPPING=1"), "{notes:?}");
}

#[test]
fn a_missing_recording_is_failed_in_ready_and_the_watchdog_goes_on() {
    let dir = tmpdir("missing");
    let rec = recording(&dir);
    let (ok, missing) = (unique("svcok"), unique("svcmiss"));
    let cfg = write_config(
        &dir,
        "",
        &[(&ok, &rec, ""), (&missing, &dir.join("not-there"), "")],
    );
    // The camera that cannot be opened is failed, with its reason, in READY's STATUS; it
    // does not hold READY up; the other publishes and the watchdog is pinged.
    let mut svc = Service::start(&dir, &cfg, &[("WATCHDOG_USEC", "1000000")]);
    let ready = svc.note("READY=1", |n| n.contains("READY=1"));
    assert!(ready.contains("STATUS=2 cameras: "), "{ready}");
    assert!(ready.contains(&format!("{ok} publishing")), "{ready}");
    assert!(ready.contains(&format!("{missing} failed: ")), "{ready}");
    assert!(
        ready.contains("not-there"),
        "the reason names the recording: {ready}"
    );
    svc.line("cannot open the source");
    let mut sub = connect(&ok);
    assert!(sub.next_frame(Duration::from_secs(30)).unwrap().is_some());
    for _ in 0..3 {
        svc.note("WATCHDOG=1", |n| n == "WATCHDOG=1");
    }
    let (status, _) = svc.stop();
    assert!(status.success());
}

#[test]
fn one_stalled_camera_is_restarted_while_the_watchdog_and_the_others_go_on() {
    let dir = tmpdir("stall");
    let rec = recording(&dir);
    let (ok, stuck) = (unique("svcgo"), unique("svcstuck"));
    let cfg = write_config(&dir, "", &[(&ok, &rec, ""), (&stuck, &rec, "")]);
    // The hook stalls only `stuck`'s first graph, after 5 frames.
    let mut svc = Service::start(
        &dir,
        &cfg,
        &[
            ("WATCHDOG_USEC", "1000000"),
            ("PINHOLE_TEST_STALL_AFTER_FRAMES", "5"),
            ("PINHOLE_TEST_STALL_CAMERAS", &stuck),
        ],
    );
    svc.note("READY=1", |n| n.contains("READY=1"));
    let mut sub_ok = connect(&ok);
    let stalled = svc.line("stalled: no frame published");
    assert!(
        stalled.contains(&stuck) && !stalled.contains(&ok),
        "{stalled}"
    );
    assert!(
        stalled.contains("restarting this camera's graph"),
        "{stalled}"
    );
    // Datagrams sent before the stall was seen may still be queued: drop them. From here on
    // the pings must go on, the other camera's frames too.
    std::thread::sleep(Duration::from_millis(300));
    while svc.notes.try_recv().is_ok() {}
    let mut last = 0;
    for _ in 0..3 {
        svc.note("WATCHDOG=1 after the stall", |n| n == "WATCHDOG=1");
        let h = *sub_ok
            .next_frame(Duration::from_secs(30))
            .unwrap()
            .expect("the other camera keeps publishing")
            .header();
        assert!(h.sequence > last || last == 0, "its stream went on");
        last = h.sequence;
    }
    // The stalled camera's thread opened its graph again, and it publishes.
    let again = svc.line("publishing again");
    assert!(again.contains(&stuck), "{again}");
    let mut sub_stuck = connect(&stuck);
    assert!(sub_stuck
        .next_frame(Duration::from_secs(30))
        .unwrap()
        .is_some());
    let (status, _) = svc.stop();
    assert!(status.success(), "{status:?}");
}

#[test]
fn a_hung_band_pool_withholds_the_watchdog() {
    let dir = tmpdir("hang");
    let rec = recording(&dir);
    let cam = unique("svchang");
    let cfg = dir.join("pinhole.toml");
    std::fs::write(&cfg, format!("{DEFAULTS}{}", camera_table(&cam, &rec, ""))).unwrap();
    let mut svc = Service::start(
        &dir,
        &cfg,
        &[
            ("WATCHDOG_USEC", "1000000"),
            ("PINHOLE_TEST_HANG_BANDS_AFTER_FRAMES", "5"),
        ],
    );
    svc.note("READY=1", |n| n.contains("READY=1"));
    svc.note("WATCHDOG=1 before the hang", |n| n == "WATCHDOG=1");
    let hung = svc.line("the band workers have not answered");
    assert!(hung.contains("withholding the watchdog"), "{hung}");
    std::thread::sleep(Duration::from_millis(300));
    while svc.notes.try_recv().is_ok() {}
    // The supervisor is alive (STATUS goes on) but does not ping.
    for _ in 0..4 {
        let n = svc.note("STATUS=", |n| n.starts_with("STATUS=") || n == "WATCHDOG=1");
        assert_ne!(
            n, "WATCHDOG=1",
            "a daemon with hung band workers pinged the watchdog"
        );
    }
    // Its camera's graph is blocked in the pool: asked to stop, it does not, and is failed.
    let failed = svc.line("hung: its graph did not stop");
    assert!(failed.contains(&cam), "{failed}");
    // SIGTERM still ends the daemon, leaving the hung camera behind.
    let (status, _) = svc.stop();
    assert!(status.success(), "{status:?}");
}

#[test]
fn pinhole_reload_answers_applied_and_refused_and_the_camera_goes_on() {
    let dir = tmpdir("reload");
    let rec = recording(&dir);
    let cam = unique("svcrl");
    let cfg = dir.join("pinhole.toml");
    let write = |extra: &str, path: &Path| {
        std::fs::write(
            &cfg,
            format!("{DEFAULTS}{}", camera_table(&cam, path, extra)),
        )
        .unwrap()
    };
    write("", &rec);
    let mut svc = Service::start(&dir, &cfg, &[("WATCHDOG_USEC", "2000000")]);
    svc.note("READY=1", |n| n.contains("READY=1"));
    let mut sub = connect(&cam);
    let seq = |sub: &mut Subscriber| {
        sub.next_frame(Duration::from_secs(30))
            .unwrap()
            .expect("the camera publishes")
            .header()
            .sequence
    };

    // Nothing changed: applied.
    let (ok, text) = svc.reload();
    assert!(ok, "{text}");
    assert!(text.contains("applied"), "{text}");
    svc.note("READY=1 after the first reload", |n| n.contains("READY=1"));

    // A recording that is not there: opened beside the running graph, refused, and the old
    // stream never stopped (its sequence goes on).
    let before = seq(&mut sub);
    write("", &dir.join("gone"));
    let (ok, text) = svc.reload();
    assert!(
        !ok,
        "a reload to a missing recording was not refused: {text}"
    );
    assert!(
        text.contains("refused") && text.contains("cannot open the new source"),
        "{text}"
    );
    assert!(text.contains(&cam), "{text}");
    svc.note("READY=1 after the refusal", |n| n.contains("READY=1"));
    let after = seq(&mut sub);
    assert!(
        after > before,
        "the old stream went on: {before} then {after}"
    );

    // A size that cannot be published (shared memory for 10^8 frames of history): the new
    // graph fails before its first frame, and the camera goes back to its old config.
    write("[camera.publish]\nhistory = 100000000\n", &rec);
    let (ok, text) = svc.reload();
    assert!(!ok, "an impossible size was not refused: {text}");
    assert!(text.contains("failed before its first frame"), "{text}");
    svc.line("going back to its running config");
    let mut sub = connect(&cam);
    assert!(sub.next_frame(Duration::from_secs(30)).unwrap().is_some());

    // A config that does not load.
    std::fs::write(&cfg, "[isp]\ndemosaic = \"magic\"\n").unwrap();
    let (ok, text) = svc.reload();
    assert!(!ok && text.contains("demosaic"), "{text}");

    // A good change that needs a new stream: applied once the new stream publishes.
    write("rate = 20.0\n", &rec);
    let (ok, text) = svc.reload();
    assert!(ok, "{text}");
    assert!(text.contains("restarted ([source] changed"), "{text}");
    let mut sub = connect(&cam);
    assert!(sub.next_frame(Duration::from_secs(30)).unwrap().is_some());

    let (status, _) = svc.stop();
    assert!(status.success());
}

/// GET `path` from `addr` over real HTTP; the body.
fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").expect("an HTTP answer");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    body.to_string()
}

/// The value of the sample line `name{labels}` (exact label text) in a scrape.
fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.trim().parse().ok())
}

#[test]
fn metrics_and_cameras_show_both_cameras_while_frames_flow() {
    let dir = tmpdir("metrics");
    let rec = recording(&dir);
    let (a, b) = (unique("svcma"), unique("svcmb"));
    let cfg = write_config(
        &dir,
        "[metrics]\nlisten = \"127.0.0.1:0\"\n",
        &[(&a, &rec, ""), (&b, &rec, "")],
    );
    let mut svc = Service::start(&dir, &cfg, &[]);
    let line = svc.line("metrics on http://");
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|r| r.strip_suffix("/metrics"))
        .expect("the bound address")
        .to_string();
    svc.note("READY=1", |n| n.contains("READY=1"));
    let mut sub = connect(&a);
    let published = |text: &str, cam: &str| {
        sample(
            text,
            &format!("pinhole_frames_published_total{{camera=\"{cam}\"}}"),
        )
    };
    let first = http_get(&addr, "/metrics");
    // Frames flow between two scrapes: the counters grow.
    let t0 = Instant::now();
    let second = loop {
        assert!(sub.next_frame(Duration::from_secs(30)).unwrap().is_some());
        let s = http_get(&addr, "/metrics");
        let up = |cam: &str| sample(&s, &format!("pinhole_camera_up{{camera=\"{cam}\"}}"));
        if published(&s, &a) > published(&first, &a)
            && published(&s, &b) > published(&first, &b)
            && up(&a) == Some(1.0)
            && up(&b) == Some(1.0)
            && sample(&s, &format!("pinhole_subscribers{{camera=\"{a}\"}}")) >= Some(1.0)
        {
            break s;
        }
        assert!(t0.elapsed() < WAIT, "counters never grew:\n{s}");
    };
    for cam in [&a, &b] {
        assert_eq!(
            sample(&second, &format!("pinhole_camera_up{{camera=\"{cam}\"}}")),
            Some(1.0),
            "{second}"
        );
        let n = sample(
            &second,
            &format!("pinhole_capture_to_publish_seconds_count{{camera=\"{cam}\"}}"),
        )
        .unwrap_or(0.0);
        assert!(n >= 1.0, "{second}");
    }
    assert!(second.contains("pinhole_build_info{"), "{second}");
    if std::env::var_os("PINHOLE_PRINT_SCRAPE").is_some() {
        println!("{second}");
    }
    // Prometheus' own parser, when CI installed it.
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tools/metrics/check_exposition.py"
    );
    let require = std::env::var_os("PINHOLE_REQUIRE_PROMETHEUS_PARSER").is_some_and(|v| v == "1");
    let mut cmd = Command::new("python3");
    cmd.arg(script).arg("--cameras").arg(format!("{a},{b}"));
    if require {
        cmd.arg("--require");
    }
    if let Ok(mut child) = cmd.stdin(Stdio::piped()).stderr(Stdio::piped()).spawn() {
        use std::io::Write;
        child
            .stdin
            .take()
            .unwrap()
            .write_all(second.as_bytes())
            .unwrap();
        let out = child.wait_with_output().unwrap();
        match out.status.code() {
            Some(0) => {}
            Some(77) if !require => eprintln!("skipped the Prometheus parser check"),
            other => panic!(
                "check_exposition.py: {other:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            ),
        }
    } else {
        assert!(!require, "cannot run python3");
    }

    // `pinhole cameras` shows each camera's state, rate and subscribers from the daemon.
    let t0 = Instant::now();
    loop {
        let out = Command::new(bin()).arg("cameras").output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        let row = |cam: &str| text.lines().find(|l| l.starts_with(cam)).map(str::to_owned);
        if let (Some(ra), Some(rb)) = (row(&a), row(&b)) {
            if ra.contains("streaming") && rb.contains("streaming") {
                // a has our subscriber.
                let subs: Vec<&str> = ra.split_whitespace().collect();
                assert!(subs.len() >= 7, "{ra}");
                break;
            }
        }
        assert!(
            t0.elapsed() < WAIT,
            "pinhole cameras never showed both:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let (status, _) = svc.stop();
    assert!(status.success());
}
