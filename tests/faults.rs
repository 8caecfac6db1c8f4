//! Faults around the daemon, each with real `pinhole` processes: subscribers SIGKILLed while
//! they hold samples (100 times), a subscriber that stops reading, `/dev/shm` too small for a
//! camera, and a short soak.
//!
//! Every test runs its processes with an ipc root of its own (`PINHOLE_IPC_ROOT`, a scratch
//! directory on the /dev/shm tmpfs, where every iceoryx2 file of pinhole lives, shared memory
//! included), so the files and nodes counted are exactly this test's, whatever else runs on
//! the machine. The subscribers are
//! `pinhole soak --subscriber` processes: they acknowledge every frame on stdout with the
//! counts received, missed (sequence gaps) and corrupt (bytes unlike the same recording frame's
//! in the first loop); with `--hold` one takes a frame, keeps it, and sleeps.
//!
//! No timing thresholds: progress is counted in frames, and the only clock is a generous
//! deadline that turns a hang into a failure.

use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use pinhole::share::ipc::ROOT_ENV;
use pinhole::soak::{fd_count, leftover_shm_files, shm_use};

/// Turns a hang into a failure; never reached when things work.
const HANG: Duration = Duration::from_secs(120);

fn pinhole() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pinhole"))
}

/// A test's private namespace: a scratch directory (configs, a recording) and an ipc root.
struct Space {
    dir: PathBuf,
    root: PathBuf,
}

impl Space {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("pinhole-faults-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // Not created here: every pinhole process makes it (0700) on first use.
        let root = PathBuf::from(format!(
            "/dev/shm/pinhole-faults-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&root);
        Space { dir, root }
    }

    /// A small looped recording with a calibration (develop and undistort both run).
    fn recording(&self, frames: usize) -> PathBuf {
        let rec = self.dir.join("rec");
        let mut p = pinhole::synth::SynthParams::new(160, 120);
        p.frames = frames;
        p.supersample = 1;
        pinhole::synth::write_recording(&rec, &p).unwrap();
        rec
    }

    fn command(&self) -> Command {
        let mut c = pinhole();
        c.current_dir(&self.dir).env(ROOT_ENV, &self.root);
        c
    }

    /// Nodes registered in the namespace (a directory each, next to its monitor files; all
    /// removed when the node is dropped or, for a dead process, cleaned up).
    fn nodes(&self) -> usize {
        std::fs::read_dir(self.root.join("nodes")).map_or(0, |d| {
            d.flatten()
                .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
                .count()
        })
    }

    /// Nodes that are not process `pid`'s (the daemon has more than one: frames, status).
    fn nodes_not_of(&self, pid: u32) -> usize {
        let mine = format!("process = {pid}\n");
        std::fs::read_dir(self.root.join("nodes")).map_or(0, |d| {
            d.flatten()
                .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
                .filter(|e| {
                    std::fs::read_to_string(e.path().join("iox2_node.details"))
                        .map_or(true, |t| !t.contains(&mine))
                })
                .count()
        })
    }

    /// Every file and directory under the ipc root (nodes, their ports, services, segments).
    fn node_entries(&self) -> usize {
        fn walk(p: &Path) -> usize {
            std::fs::read_dir(p).map_or(0, |d| {
                d.flatten()
                    .map(|e| {
                        1 + if e.path().is_dir() {
                            walk(&e.path())
                        } else {
                            0
                        }
                    })
                    .sum()
            })
        }
        walk(&self.root)
    }

    fn shm_files(&self) -> u64 {
        shm_use(&self.root).0
    }
}

impl Drop for Space {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A child process killed when dropped.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    /// SIGTERM, then waits: the daemon's clean stop.
    fn terminate(mut self) {
        // SAFETY: kill has no memory preconditions; the pid is our child's, not yet reaped.
        unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM) };
        let status = self.0.wait().unwrap();
        assert!(
            status.success(),
            "the daemon did not stop cleanly: {status}"
        );
    }
}

/// `pinhole run` replaying `rec` in a loop at `rate` fps as `camera`, no history.
fn daemon(space: &Space, rec: &Path, camera: &str, rate: f64) -> Proc {
    let cfg = space.dir.join(format!("{camera}.toml"));
    std::fs::write(
        &cfg,
        format!(
            "[source]\npath = {:?}\npacing = \"fixed\"\nrate = {rate:?}\nloop = true\n\n\
             [publish]\nenabled = true\ncamera = \"{camera}\"\nhistory = 0\n",
            rec.display().to_string()
        ),
    )
    .unwrap();
    let child = space
        .command()
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    Proc(child)
}

/// One acknowledgement: (received, missed, corrupt) for a soak subscriber; (1, gap or
/// changed, sequence) for a holder.
fn record(out: &mut impl Read) -> Option<[u64; 3]> {
    let mut b = [0u8; 24];
    out.read_exact(&mut b).ok()?;
    let w = |i: usize| u64::from_le_bytes(b[i * 8..i * 8 + 8].try_into().unwrap());
    Some([w(0), w(1), w(2)])
}

/// A subscriber that reads every frame as it comes and checks it.
struct Reader {
    /// Killed when the reader is dropped.
    _proc: Proc,
    out: BufReader<ChildStdout>,
    last: [u64; 3],
}

impl Reader {
    fn start(space: &Space, camera: &str, cycle: usize) -> Self {
        let mut child = space
            .command()
            .args(["soak", "--subscriber", camera, "--frames"])
            .arg(u64::MAX.to_string())
            .arg("--cycle")
            .arg(cycle.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = BufReader::new(child.stdout.take().unwrap());
        let mut r = Reader {
            _proc: Proc(child),
            out,
            last: [0; 3],
        };
        r.next(); // connected
        r
    }

    fn next(&mut self) -> [u64; 3] {
        self.last = record(&mut self.out).expect("the reader process ended");
        assert_eq!(self.last[2], 0, "frames arrived corrupt: {:?}", self.last);
        self.last
    }

    /// Reads until `n` frames in a row came with no gap between them; returns how many frames
    /// that took.
    fn gapless_run(&mut self, n: u64) -> u64 {
        let t0 = Instant::now();
        let (start, mut run) = (self.last[0], 0);
        while run < n {
            let missed = self.last[1];
            let now = self.next();
            run = if now[1] == missed { run + 1 } else { 0 };
            assert!(t0.elapsed() < HANG, "no {n} frames in a row without a gap");
        }
        self.last[0] - start
    }
}

/// A subscriber that takes one frame, keeps it, and stops reading.
struct Holder {
    proc: Proc,
    stdin: Option<ChildStdin>,
    out: BufReader<ChildStdout>,
    sequence: u64,
}

impl Holder {
    /// `ask`: keep stdin open to ask later whether the held bytes changed.
    fn start(space: &Space, camera: &str, ask: bool) -> Self {
        let mut child = space
            .command()
            .args(["soak", "--subscriber", camera, "--hold"])
            .stdin(if ask { Stdio::piped() } else { Stdio::null() })
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdin = child.stdin.take();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let held = record(&mut out).expect("the holder ended before holding a frame");
        Holder {
            proc: Proc(child),
            stdin,
            out,
            sequence: held[2],
        }
    }

    /// Whether the held frame's pixels are still the ones it took.
    fn unchanged(&mut self) -> bool {
        let stdin = self.stdin.as_mut().expect("started with ask");
        writeln!(stdin, "check").unwrap();
        stdin.flush().unwrap();
        let r = record(&mut self.out).expect("the holder ended");
        assert_eq!(r[2], self.sequence);
        r[1] == 0
    }

    fn kill(mut self) {
        self.proc.0.kill().unwrap();
        self.proc.0.wait().unwrap();
    }
}

/// Waits until `cond` holds (a hang is a failure).
fn eventually(what: &str, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(t0.elapsed() < HANG, "{what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn subscribers_killed_while_holding_samples_leak_nothing_and_stall_no_one() {
    let space = Space::new("kill");
    let rec = space.recording(3);
    let d = daemon(&space, &rec, "kill", 60.0);
    let pid = d.0.id();
    let mut reader = Reader::start(&space, "kill", 3);

    let mut baseline = None;
    let rounds = 100;
    for round in 0..rounds {
        let holder = Holder::start(&space, "kill", false);
        // The other subscriber goes on while one holds a sample...
        let before = reader.last[0];
        while reader.last[0] < before + 2 {
            reader.next();
        }
        holder.kill();
        // ... and after it died with the sample borrowed.
        let before = reader.last[0];
        while reader.last[0] < before + 2 {
            reader.next();
        }
        if round == 4 {
            // Warm-up done: the dead holders' nodes gone (the daemon removes dead nodes every
            // second, every new subscriber when it starts).
            eventually("dead nodes never cleaned up after warm-up", || {
                reader.next();
                space.nodes_not_of(pid) == 1
            });
            // The daemon drops its connection to a removed subscriber on its next send. The
            // reader's queue holds 2 frames, so the third it takes from now was sent after.
            for _ in 0..3 {
                reader.next();
            }
            baseline = Some((fd_count(Some(pid)), space.shm_files(), space.node_entries()));
        }
    }
    let (fds, shm, entries) = baseline.unwrap();
    // Both processes alive: the daemon's nodes and the reader's.
    eventually("dead holders' nodes were never cleaned up", || {
        reader.next();
        space.nodes_not_of(pid) == 1
    });
    let now = || (fd_count(Some(pid)), space.shm_files(), space.node_entries());
    // A leak is growth: the baseline may still have held a connection to a holder that died
    // just before it was taken, so fewer now is fine, more is not.
    let grown = |n: (u64, u64, usize)| n.0 > fds || n.1 > shm || n.2 > entries;
    let t0 = Instant::now();
    while grown(now()) {
        assert!(
            t0.elapsed() < HANG,
            "daemon fds, ipc root files, node files: {:?} now, {:?} after warm-up",
            now(),
            (fds, shm, entries)
        );
        reader.next();
    }
    // The reader never lost a frame for good: it still gets long runs with no gap.
    reader.gapless_run(30);
    eprintln!(
        "{rounds} holders killed: daemon {fds} fds, {shm} ipc root files, {entries} node \
         files before and after; \
         the reader received {} frames, missed {}",
        reader.last[0], reader.last[1]
    );
    // The reader dies too; the daemon removes its node like the holders'.
    drop(reader);
    eventually("the daemon never removed the dead reader's node", || {
        space.nodes_not_of(pid) == 0
    });
    // A daemon stopped by SIGTERM leaves no file in the ipc root but iceoryx2's global
    // segment.
    d.terminate();
    let left = leftover_shm_files(&space.root);
    assert!(
        left.is_empty(),
        "left in {}: {left:?}",
        space.root.display()
    );
    assert_eq!(space.nodes(), 0);
}

#[test]
fn a_subscriber_that_stops_reading_slows_no_one() {
    let space = Space::new("stall");
    let rec = space.recording(3);
    let _d = daemon(&space, &rec, "stall", 60.0);
    let mut reader = Reader::start(&space, "stall", 3);
    let mut holder = Holder::start(&space, "stall", true);
    // While the holder sits on its frame with its queue full, the other subscriber receives
    // frame after frame, every sequence number, and the publisher never writes into the
    // sample the holder still borrows.
    let start = reader.last[0];
    let took = reader.gapless_run(60);
    assert!(reader.last[0] >= start + 60);
    assert!(
        holder.unchanged(),
        "the publisher overwrote a borrowed sample"
    );
    assert!(
        holder.proc.0.try_wait().unwrap().is_none(),
        "the holder is still there"
    );
    let cameras = space.command().arg("cameras").output().unwrap();
    let listing = String::from_utf8_lossy(&cameras.stdout);
    eprintln!(
        "stalled holder on frame {}: the reader got 60 in a row without a gap within {took} \
         frames; cameras: {listing}",
        holder.sequence
    );
    holder.kill();
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

#[test]
fn a_dev_shm_too_small_for_the_camera_is_a_clear_error_at_start() {
    if !is_root() {
        eprintln!(
            "SKIPPED a_dev_shm_too_small...: a private /dev/shm of 1 MiB needs a mount \
             namespace, which needs root; CI runs this test as root"
        );
        return;
    }
    let space = Space::new("shm");
    let rec = space.recording(2);
    let cfg = space.dir.join("small.toml");
    std::fs::write(
        &cfg,
        format!(
            "[source]\npath = {:?}\npacing = \"fast\"\nloop = true\n\n\
             [publish]\nenabled = true\ncamera = \"small\"\nhistory = 2\n",
            rec.display().to_string()
        ),
    )
    .unwrap();
    // The ipc root is under /dev/shm, so a 1 MiB tmpfs on /dev/shm is where the segments
    // would go; the daemon creates the root in it.
    let script = format!(
        "mount -t tmpfs -o size=1m tmpfs /dev/shm && exec {} run --config {} --frames 50",
        env!("CARGO_BIN_EXE_pinhole"),
        cfg.display()
    );
    // The daemon keeps a failed camera and starts it again every second (multi-camera
    // supervisor), so read its log until the refusal, then stop it.
    let mut child = Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .current_dir(&space.dir)
        .env(ROOT_ENV, &space.root)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for l in std::io::BufReader::new(stderr)
            .lines()
            .map_while(|l| l.ok())
        {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    let mut err = String::new();
    let t0 = Instant::now();
    let mut found = None;
    while found.is_none() && t0.elapsed() < HANG {
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(l) => {
                err.push_str(&l);
                err.push('\n');
                if l.contains("of shared memory") {
                    found = Some(l);
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if child.try_wait().unwrap().is_some() {
                    break;
                }
            }
            Err(_) => break,
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    eprintln!("{err}");
    assert!(
        !err.contains("mount:") && !err.contains("unshare:"),
        "cannot make a private /dev/shm as root: {err}"
    );
    let line = found.unwrap_or_else(|| panic!("no budget message: {err}"));
    assert!(line.starts_with("pinhole: small: error:"), "{line}");
    assert!(line.contains("camera `small` needs"), "{line}");
    assert!(
        line.contains(&format!(
            "the iceoryx2 directory {} is on a filesystem with 1.0 MiB free of 1.0 MiB",
            space.root.display()
        )),
        "{line}"
    );
    assert!(line.contains("history 2"), "{line}");
    assert!(line.contains("remount,size="), "{line}");
    assert!(
        !err.contains("panicked") && !err.contains("SIGBUS"),
        "{err}"
    );
}

#[test]
fn a_short_soak_loses_nothing_and_grows_nothing() {
    // The soak makes its own ipc root (and passes it to its subscriber); it runs in its own
    // process.
    let out = pinhole()
        .args(["soak", "--frames", "3000", "--every", "100", "--json"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["passed"], true, "{v}");
    assert_eq!(v["published"], 3000, "{v}");
    assert_eq!(v["received"], 3000, "{v}");
    assert_eq!(v["lost"], 0, "{v}");
    assert_eq!(v["corrupt"], 0, "{v}");
    assert_eq!(v["graph"]["frames_out"], 3000, "{v}");
    let samples = v["samples"].as_array().unwrap();
    assert!(samples.len() >= 25, "{v}");
    let stages: Vec<&str> = v["graph"]["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert!(
        stages.contains(&"develop") && stages.contains(&"undistort"),
        "{stages:?}"
    );
}

#[test]
fn soak_refuses_bad_arguments_with_one_line() {
    for (args, says) in [
        (vec!["--size", "64by48"], "--size"),
        (vec!["--frames", "0"], "at least 1"),
        (vec!["--size", "8x8"], "16 to 4096"),
        (vec!["--warmup-percent", "100"], "--warmup-percent"),
    ] {
        let out = pinhole().arg("soak").args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}
