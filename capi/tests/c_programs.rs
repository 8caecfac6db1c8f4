//! The C and C++ test programs (capi/tests/c, capi/tests/cpp) compiled with `cc` and `c++`
//! against include/pinhole.h and the libpinhole this build made (the shared library, and the
//! static one once), run against a daemon of this test's own (a private PINHOLE_IPC_ROOT):
//! the same bytes and camera model as examples/dump_frames for the same sequences, a timeout
//! on a stopped daemon, FramesHeld on a third held frame, error codes and messages, the JPEG
//! stream, and reading on through a daemon killed with SIGKILL and started again.
//!
//! The daemon and dump_frames are the root package's; the test builds them first (`cargo
//! build --bin pinhole --example dump_frames`, a no-op when they are current).
//!
//! `cargo test -p pinhole-capi --test c_programs -- --ignored --nocapture bench` measures the
//! per-frame cost of next + reading the pixels at 1080p, C against the Rust subscriber.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

struct Env {
    repo: PathBuf,
    /// target/<profile>, where libpinhole.{so,a}, pinhole and examples/ are.
    out: PathBuf,
    work: PathBuf,
    ipc: PathBuf,
}

impl Env {
    fn new(name: &str) -> Env {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .canonicalize()
            .unwrap();
        // target/<profile>/deps/<this test> -> target/<profile>
        let exe = std::env::current_exe().unwrap();
        let out = exe.parent().unwrap().parent().unwrap().to_path_buf();
        // Short paths under /tmp: iceoryx2 puts Unix socket names (108 bytes at most) under
        // the IPC root.
        let work = std::env::temp_dir().join(format!("pinhole-capi-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work).unwrap();
        let ipc = work.join("ipc");
        std::fs::create_dir(&ipc).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&ipc, std::fs::Permissions::from_mode(0o700)).unwrap();
        let env = Env {
            repo,
            out,
            work,
            ipc,
        };
        env.build_daemon();
        env
    }

    fn build_daemon(&self) {
        let status = Command::new(env!("CARGO"))
            .args([
                "build",
                "-q",
                "--bin",
                "pinhole",
                "--example",
                "dump_frames",
            ])
            .current_dir(&self.repo)
            .status()
            .expect("run cargo");
        assert!(
            status.success(),
            "cargo build --bin pinhole --example dump_frames failed"
        );
        // `cargo test` builds this crate's test, not its cdylib and staticlib: on a fresh clone
        // they are not there yet.
        let status = Command::new(env!("CARGO"))
            .args(["build", "-q", "-p", "pinhole-capi", "--lib"])
            .current_dir(&self.repo)
            .status()
            .expect("run cargo");
        assert!(status.success(), "cargo build -p pinhole-capi --lib failed");
        for lib in ["libpinhole.so", "libpinhole.a"] {
            assert!(
                self.out.join(lib).exists(),
                "{} is missing: cargo builds it before this test",
                self.out.join(lib).display()
            );
        }
    }

    /// Compiles a test program; `cpp` picks c++ -std=c++17, `static_lib` links libpinhole.a.
    fn compile(&self, source: &str, name: &str, cpp: bool, static_lib: bool) -> PathBuf {
        let exe = self.work.join(name);
        let mut cmd = Command::new(if cpp { "c++" } else { "cc" });
        cmd.arg(if cpp { "-std=c++17" } else { "-std=c11" })
            .args(["-Wall", "-Wextra", "-Werror", "-O2"])
            .arg("-I")
            .arg(self.repo.join("include"))
            .arg(self.repo.join(source))
            .arg("-o")
            .arg(&exe);
        if static_lib {
            // What `cargo rustc --print native-static-libs` lists for libpinhole.a.
            cmd.arg(self.out.join("libpinhole.a")).args([
                "-lgcc_s",
                "-lutil",
                "-lrt",
                "-lpthread",
                "-lm",
                "-ldl",
                "-lc",
            ]);
        } else {
            cmd.arg("-L")
                .arg(&self.out)
                .arg("-lpinhole")
                .arg(format!("-Wl,-rpath,{}", self.out.display()))
                .arg("-lpthread");
        }
        let output = cmd.output().expect("run the C compiler");
        assert!(
            output.status.success(),
            "{cmd:?} failed:\n{}",
            String::from_utf8_lossy(&output.stderr)
        );
        exe
    }

    fn command(&self, program: &Path) -> Command {
        let mut cmd = Command::new(program);
        cmd.env("PINHOLE_IPC_ROOT", &self.ipc);
        cmd
    }

    /// Runs a program to its end; its output when it succeeded.
    fn run(&self, program: &Path, args: &[&str]) -> String {
        let output = self.command(program).args(args).output().unwrap();
        let text = String::from_utf8_lossy(&output.stdout).into_owned()
            + &String::from_utf8_lossy(&output.stderr);
        assert!(
            output.status.success(),
            "{} {args:?} failed:\n{text}",
            program.display()
        );
        text
    }

    /// Starts a program with its output in `work/<log>`.
    fn spawn(&self, program: &Path, args: &[&str], log: &str) -> Running {
        let path = self.work.join(log);
        let file = std::fs::File::create(&path).unwrap();
        let child = self
            .command(program)
            .args(args)
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        Running { child, log: path }
    }

    fn daemon(&self, recording: &str, encode: &str, log: &str) -> Running {
        let config = self.work.join("daemon.toml");
        std::fs::write(
            &config,
            format!(
                "[source]\npath = \"{}\"\npacing = \"fixed\"\nrate = 20.0\nloop = true\n\n\
                 [output]\nencode = \"{encode}\"\n\n[publish]\nenabled = true\ncamera = \"cam0\"\n",
                self.repo.join("recordings").join(recording).display()
            ),
        )
        .unwrap();
        let bin = self.out.join("pinhole");
        self.spawn(&bin, &["run", "--config", config.to_str().unwrap()], log)
    }

    /// Waits until cam0 delivers frames (the C program reads one).
    fn wait_for_frames(&self, c: &Path) {
        let probe = self.work.join("probe");
        for _ in 0..600 {
            let ok = self
                .command(c)
                .args(["dump", "cam0", "1", probe.to_str().unwrap()])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .unwrap()
                .success();
            if ok {
                return;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        panic!(
            "the daemon published no frame (log in {})",
            self.work.display()
        );
    }
}

impl Drop for Env {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.work);
        }
    }
}

/// A background process, killed when dropped.
struct Running {
    child: Child,
    log: PathBuf,
}

impl Running {
    fn text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits (at most two minutes) for `needle` in its output.
    fn wait_for(&self, needle: &str) {
        for _ in 0..1200 {
            if self.text().contains(needle) {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("no `{needle}` in {}:\n{}", self.log.display(), self.text());
    }

    /// Waits for it to end and expects success; its output.
    fn finish(mut self) -> String {
        let status = self.child.wait().unwrap();
        let text = self.text();
        assert!(status.success(), "{} failed:\n{text}", self.log.display());
        text
    }

    fn signal(&self, signal: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(self.child.id().to_string())
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -{signal}");
    }

    fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// Sequences of the `FRAME <seq> <ns>` lines.
fn frames(text: &str) -> Vec<u64> {
    text.lines()
        .filter_map(|l| l.strip_prefix("FRAME "))
        .map(|l| l.split_whitespace().next().unwrap().parse().unwrap())
        .collect()
}

/// camera_info.txt as key -> words.
fn camera_info(dir: &Path) -> BTreeMap<String, Vec<String>> {
    let text = std::fs::read_to_string(dir.join("camera_info.txt"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    text.lines()
        .map(|l| {
            let mut words = l.split_whitespace().map(str::to_owned);
            (words.next().unwrap(), words.collect())
        })
        .collect()
}

/// The camera models are equal: numbers compared as doubles (the writers format them
/// differently), the rest as text.
fn assert_same_camera_info(reference: &Path, other: &Path) {
    let (a, b) = (camera_info(reference), camera_info(other));
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "{}",
        other.display()
    );
    for (key, va) in &a {
        let vb = &b[key];
        if ["K", "D", "R", "P"].contains(&key.as_str()) {
            let parse = |v: &[String]| {
                v.iter()
                    .map(|x| x.parse::<f64>().unwrap().to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(parse(va), parse(vb), "{key} in {}", other.display());
        } else {
            assert_eq!(va, vb, "{key} in {}", other.display());
        }
    }
}

/// Every frame `other` wrote that the reference also received has the same bytes; returns
/// how many were compared.
fn assert_same_frames(
    reference: &Path,
    ref_seqs: &[u64],
    other: &Path,
    other_seqs: &[u64],
) -> usize {
    let known: BTreeSet<u64> = ref_seqs.iter().copied().collect();
    let first = *known.first().expect("the reference received frames");
    let mut compared = 0;
    for seq in other_seqs {
        if *seq < first {
            continue; // history the reference joined after
        }
        assert!(
            known.contains(seq),
            "{} got frame {seq}, the reference (which ran all along) did not: {ref_seqs:?}",
            other.display()
        );
        let name = format!("{seq}.rgb");
        let (a, b) = (
            std::fs::read(reference.join(&name)).unwrap(),
            std::fs::read(other.join(&name)).unwrap(),
        );
        assert_eq!(
            a.len(),
            b.len(),
            "frame {seq}: sizes in {}",
            other.display()
        );
        assert!(a == b, "frame {seq}: bytes differ in {}", other.display());
        compared += 1;
    }
    compared
}

#[test]
fn c_and_cpp_programs_against_a_daemon() {
    let env = Env::new("t");
    let c = env.compile("capi/tests/c/pinhole_test.c", "c_test", false, false);
    let cpp = env.compile("capi/tests/cpp/pinhole_test.cpp", "cpp_test", true, false);
    let c_static = env.compile("capi/tests/c/pinhole_test.c", "c_test_static", false, true);
    env.compile("examples/c/subscribe.c", "subscribe_c", false, false);
    env.compile("examples/cpp/subscribe.cpp", "subscribe_cpp", true, false);

    // No daemon yet: a clear NoSuchCamera.
    let out = env
        .command(&c)
        .args(["dump", "cam0", "1", "x"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        !out.status.success() && text.contains("no camera `cam0`"),
        "{text}"
    );

    let mut daemon = env.daemon("synth-720p-rggb12", "jpeg", "daemon1.log");
    env.wait_for_frames(&c);

    // The same bytes and camera model as the Rust reference reader, for the same sequences.
    let dir = |n: &str| env.work.join(n);
    let dump_frames = env.out.join("examples/dump_frames");
    let reference = env.spawn(
        &dump_frames,
        &["cam0", "100000", dir("rust").to_str().unwrap()],
        "rust.log",
    );
    reference.wait_for("FRAME ");
    let readers = [("c", &c), ("cpp", &cpp), ("c_static", &c_static)].map(|(name, exe)| {
        let running = env.spawn(
            exe,
            &["dump", "cam0", "5", dir(name).to_str().unwrap()],
            &format!("{name}.log"),
        );
        (name, running)
    });
    let outputs: Vec<(&str, String)> = readers.into_iter().map(|(n, r)| (n, r.finish())).collect();
    let mut reference = reference;
    reference.kill9();
    let ref_text = reference.text();
    for (name, text) in &outputs {
        if *name != "cpp" {
            // The C program read its pixels in place, in a read-only mapping of a file under
            // the IPC root.
            let shm = text
                .lines()
                .find(|l| l.starts_with("SHM "))
                .unwrap_or_default();
            let ipc = env.ipc.canonicalize().unwrap();
            assert!(
                shm.contains(ipc.to_str().unwrap()),
                "{name}: pixels not in shared memory: `{shm}`"
            );
            assert!(
                shm.starts_with("SHM r-"),
                "{name}: pixels in a writable mapping: `{shm}`"
            );
            println!("{name}: pixels read in place: {shm}");
        }
        let seqs = frames(text);
        assert_eq!(seqs.len(), 5, "{name}: {text}");
        let compared = assert_same_frames(&dir("rust"), &frames(&ref_text), &dir(name), &seqs);
        assert!(
            compared >= 3,
            "{name}: only {compared} frames in common with dump_frames"
        );
        assert_same_camera_info(&dir("rust"), &dir(name));
        println!("{name}: {compared} frames byte-equal to dump_frames', camera model equal");
    }

    // Errors, held frames, the JPEG stream.
    for exe in [&c, &cpp] {
        println!("{}", env.run(exe, &["errors", "cam0"]).trim_end());
        println!("{}", env.run(exe, &["held", "cam0"]).trim_end());
    }
    println!("{}", env.run(&c, &["jpeg", "cam0"]).trim_end());
    let example = env.work.join("subscribe_c");
    println!("{}", env.run(&example, &["cam0", "2"]).trim_end());
    let example = env.work.join("subscribe_cpp");
    println!("{}", env.run(&example, &["cam0", "2"]).trim_end());

    // A stopped daemon sends nothing: next() times out.
    daemon.signal("STOP");
    let timeouts = [
        env.run(&c, &["timeout", "cam0"]),
        env.run(&cpp, &["timeout", "cam0"]),
    ];
    daemon.signal("CONT");
    for t in timeouts {
        assert!(t.contains("TIMEOUT ok"), "{t}");
    }

    // SIGKILL and a restart under reading subscribers.
    let readers = [("c", &c), ("cpp", &cpp)].map(|(name, exe)| {
        env.spawn(
            exe,
            &["reconnect", "cam0", "3"],
            &format!("{name}-reconnect.log"),
        )
    });
    for r in &readers {
        r.wait_for("READY");
    }
    daemon.kill9();
    for r in &readers {
        r.wait_for("GONE");
    }
    let _daemon2 = env.daemon("synth-720p-rggb12", "none", "daemon2.log");
    for r in readers {
        let text = r.finish();
        assert!(
            text.contains("BACK ") && text.contains("RECONNECTED 1"),
            "{text}"
        );
        println!(
            "{}",
            text.lines()
                .filter(|l| !l.starts_with("FRAME"))
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
}

/// The per-frame cost of next + reading every pixel at 1080p, C against the Rust subscriber,
/// against one daemon in one run (alternating rounds). A measurement, not a test (no
/// threshold). PINHOLE_BENCH_FRAMES frames per round (default 60).
#[test]
#[ignore]
fn bench_1080p_c_against_rust() {
    let env = Env::new("b");
    let status = Command::new(env!("CARGO"))
        .args(["build", "-q", "-p", "pinhole-capi", "--example", "overhead"])
        .current_dir(&env.repo)
        .status()
        .unwrap();
    assert!(
        status.success(),
        "cargo build -p pinhole-capi --example overhead"
    );
    let c = env.compile("capi/tests/c/pinhole_test.c", "c_test", false, false);
    let _daemon = env.daemon("synth-1080p-bggr10", "none", "daemon.log");
    env.wait_for_frames(&c);
    let count = std::env::var("PINHOLE_BENCH_FRAMES").unwrap_or_else(|_| "60".into());
    let rust = env.out.join("examples/overhead");
    // Alternating rounds, one reader at a time, so that neither gets the quieter machine.
    for round in 0..2 {
        let c_run = env.spawn(
            &c,
            &["bench", "cam0", &count],
            &format!("c-bench{round}.log"),
        );
        println!("round {round}: {}", c_run.finish().trim_end());
        let rust_run = env.spawn(&rust, &["cam0", &count], &format!("rust-bench{round}.log"));
        println!("round {round}: {}", rust_run.finish().trim_end());
    }
}
