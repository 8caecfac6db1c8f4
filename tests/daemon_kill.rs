//! The daemon SIGKILLed mid-stream and restarted, 20 times, under two reconnecting
//! subscribers (issue 19): every restart comes up (nothing the dead daemon left behind blocks
//! it), each subscriber sees exactly one `DaemonGone` per kill and then frames again, none of
//! them published before the kill, and the iceoryx2 directory holds as many files at the end as
//! at the start.
//!
//! The whole test runs in its own iceoryx2 directory (`PINHOLE_IPC_ROOT`, on the /dev/shm
//! tmpfs), so other tests and other daemons on the machine neither see nor disturb it. Half of
//! the restarts happen at once (the new daemon can meet the subscribers' old ports before they
//! noticed the death), half after the subscribers reported the daemon gone.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pinhole::share::{ipc, monotonic_ns, SubscribeOptions, Subscriber};
use pinhole::Error;

const CAMERA: &str = "killcam";
const KILLS: usize = 20;
/// Frames each subscriber must get from a daemon before it is killed.
const FRAMES_PER_DAEMON: usize = 3;
/// How long a condition may take before the test gives up (a hang, not a speed limit).
const PATIENCE: Duration = Duration::from_secs(120);

#[derive(Clone, Copy, Debug)]
enum Event {
    Frame {
        publish_ns: u64,
        first_after_reconnect: bool,
    },
    Gone,
}

struct Reader {
    events: Arc<Mutex<Vec<Event>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn start_reader(stop: Arc<AtomicBool>) -> Reader {
    let events = Arc::new(Mutex::new(Vec::new()));
    let log = Arc::clone(&events);
    let thread = std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut sub = loop {
            match Subscriber::connect_with(CAMERA, SubscribeOptions { reconnect: true }) {
                Ok(s) => break s,
                Err(e) if t0.elapsed() < PATIENCE => {
                    let _ = e;
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => panic!("subscriber never connected: {e}"),
            }
        };
        while !stop.load(Ordering::Relaxed) {
            let event = match sub.next_frame(Duration::from_millis(100)) {
                Ok(Some(f)) => Event::Frame {
                    publish_ns: f.header().publish_monotonic_ns,
                    first_after_reconnect: f.first_after_reconnect(),
                },
                Ok(None) => continue,
                Err(Error::DaemonGone { .. }) => Event::Gone,
                Err(e) => panic!("subscriber: {e}"),
            };
            log.lock().unwrap().push(event);
        }
    });
    Reader {
        events,
        thread: Some(thread),
    }
}

impl Reader {
    fn snapshot(&self) -> Vec<Event> {
        self.events.lock().unwrap().clone()
    }

    /// Frames received since the last `Gone`.
    fn frames_since_gone(&self) -> usize {
        let ev = self.events.lock().unwrap();
        ev.iter()
            .rev()
            .take_while(|e| matches!(e, Event::Frame { .. }))
            .count()
    }

    fn gones(&self) -> usize {
        let ev = self.events.lock().unwrap();
        ev.iter().filter(|e| matches!(e, Event::Gone)).count()
    }
}

/// Waits for `cond`; fails at once if `daemon` (when given) exits meanwhile.
fn wait_until(what: &str, mut daemon: Option<&mut Child>, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        let Some(daemon) = daemon.as_deref_mut() else {
            assert!(t0.elapsed() < PATIENCE, "gave up waiting for {what}");
            std::thread::sleep(Duration::from_millis(20));
            continue;
        };
        if let Some(status) = daemon.try_wait().unwrap() {
            let mut err = String::new();
            if let Some(mut e) = daemon.stderr.take() {
                let _ = e.read_to_string(&mut err);
            }
            panic!("daemon exited ({status}) while waiting for {what}: {err}");
        }
        assert!(t0.elapsed() < PATIENCE, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn start_daemon(config: &Path, root: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_pinhole"))
        .arg("run")
        .arg("--config")
        .arg(config)
        .env(ipc::ROOT_ENV, root)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Mappings of `pid` backed by files in /dev/shm outside `root`: where stock iceoryx2 would
/// keep its segments. Must be none.
fn foreign_shm_mappings(pid: u32, root: &Path) -> Vec<String> {
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).unwrap_or_default();
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with("/dev/shm/") && !Path::new(p).starts_with(root))
        .map(str::to_owned)
        .collect()
}

/// Removes the test's directories however the test ends.
struct Dirs(Vec<PathBuf>);

impl Drop for Dirs {
    fn drop(&mut self) {
        for d in &self.0 {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

/// The running daemon; killed if the test fails while it runs.
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn daemon_killed_and_restarted_twenty_times() {
    let root = PathBuf::from(format!("/dev/shm/pinhole-test-kill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    // Before any iceoryx2 use in this process, and the only test in this binary.
    std::env::set_var(ipc::ROOT_ENV, &root);
    let dir = std::env::temp_dir().join(format!("pinhole-kill-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let _dirs = Dirs(vec![root.clone(), dir.clone()]);
    let config = dir.join("daemon.toml");
    let rec = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("recordings/synth-720p-rggb12");
    let mut f = std::fs::File::create(&config).unwrap();
    write!(
        f,
        "[source]\npath = {:?}\npacing = \"fixed\"\nrate = 30.0\nloop = true\n\n\
         [publish]\nenabled = true\ncamera = \"{CAMERA}\"\nhistory = 2\n",
        rec.display().to_string()
    )
    .unwrap();
    drop(f);

    let stop = Arc::new(AtomicBool::new(false));
    let mut daemon = Daemon(start_daemon(&config, &root));
    let mut readers: Vec<Reader> = (0..2).map(|_| start_reader(Arc::clone(&stop))).collect();
    wait_until("first frames", Some(&mut daemon.0), || {
        readers
            .iter()
            .all(|r| r.frames_since_gone() >= FRAMES_PER_DAEMON)
    });
    assert!(
        foreign_shm_mappings(daemon.0.id(), &root).is_empty(),
        "daemon maps /dev/shm outside its directory: {:?}",
        foreign_shm_mappings(daemon.0.id(), &root)
    );
    let baseline = ipc::count_entries(&root);
    assert!(baseline > 0, "nothing in {}", root.display());

    let mut killed_at = Vec::new();
    for round in 0..KILLS {
        daemon.0.kill().unwrap(); // SIGKILL while frames flow
        daemon.0.wait().unwrap();
        killed_at.push(monotonic_ns());
        if round % 2 == 1 {
            wait_until("the subscribers to see the daemon gone", None, || {
                readers.iter().all(|r| r.gones() > round)
            });
        }
        daemon.0 = start_daemon(&config, &root);
        wait_until(
            &format!("frames after restart {}", round + 1),
            Some(&mut daemon.0),
            || {
                readers
                    .iter()
                    .all(|r| r.gones() > round && r.frames_since_gone() >= FRAMES_PER_DAEMON)
            },
        );
    }

    // Leftovers of 20 dead daemons are cleaned up: the directory is back at its size with
    // one daemon and two subscribers.
    let t0 = Instant::now();
    while ipc::count_entries(&root) != baseline && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let after = ipc::count_entries(&root);

    stop.store(true, Ordering::Relaxed);
    let logs: Vec<Vec<Event>> = readers.iter().map(Reader::snapshot).collect();
    for r in &mut readers {
        r.thread.take().unwrap().join().unwrap();
    }
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGTERM) };
    let status = daemon.0.wait().unwrap();
    assert_eq!(
        after,
        baseline,
        "{} holds {after} entries after {KILLS} kills, {baseline} before",
        root.display()
    );
    assert!(
        status.success(),
        "the last daemon did not stop cleanly: {status}"
    );

    for (i, log) in logs.iter().enumerate() {
        let frames = log
            .iter()
            .filter(|e| matches!(e, Event::Frame { .. }))
            .count();
        eprintln!(
            "subscriber {i}: {frames} frames over {} daemons; {} entries in {} before and after",
            KILLS + 1,
            baseline,
            root.display()
        );
        let gones = log.iter().filter(|e| matches!(e, Event::Gone)).count();
        assert_eq!(gones, KILLS, "subscriber {i}: one `gone` per kill");
        let mut round = 0usize;
        let mut after_gone = false;
        for e in log {
            match *e {
                Event::Gone => {
                    round += 1;
                    after_gone = true;
                }
                Event::Frame {
                    publish_ns,
                    first_after_reconnect,
                } => {
                    if round > 0 {
                        assert!(
                            publish_ns > killed_at[round - 1],
                            "subscriber {i}: a frame published before kill {round} delivered after it"
                        );
                        assert_eq!(
                            first_after_reconnect, after_gone,
                            "subscriber {i}, round {round}: first frame flag"
                        );
                    }
                    if round < KILLS {
                        assert!(
                            publish_ns < killed_at[round],
                            "subscriber {i}: frame of round {round} published after the kill"
                        );
                    }
                    after_gone = false;
                }
            }
        }
    }
}
