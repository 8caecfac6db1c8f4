//! `pinhole record --mcap` end to end, read back with the PyPI `mcap` readers
//! (`tools/mcap/check.py`): a recording converted (log times = the recording's), a daemon's
//! camera as raw frames and as its JPEG stream (bytes equal to / decoding close to what the
//! reference reader `examples/dump_frames` received, calibration equal to its camera_info), a
//! daemon that goes away mid-file (clear error, file finished), a recorder killed with SIGKILL
//! and one that hits the file-size limit (EFBIG, as a full disk: clear error; both files read
//! by recovery up to the last complete chunk). Without python3 and the readers it is skipped
//! with a message, which `PINHOLE_REQUIRE_MCAP=1` (set by CI) turns into a failure.

use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_pinhole")
}

fn dump_frames() -> PathBuf {
    PathBuf::from(bin())
        .parent()
        .unwrap()
        .join("examples/dump_frames")
}

/// Whether the Python readers are there (else the test is skipped, or fails under CI).
fn have_readers() -> bool {
    let require = std::env::var_os("PINHOLE_REQUIRE_MCAP").is_some_and(|v| v == "1");
    let ok = Command::new("python3")
        .args(["-c", "import mcap, mcap_protobuf, numpy, PIL"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok || !require,
        "python3 with mcap, mcap-protobuf-support, numpy and pillow is needed"
    );
    if !ok {
        eprintln!("skipped: python3 with mcap, mcap-protobuf-support, numpy, pillow is not there");
    }
    ok
}

fn check(file: &Path, args: &[&str]) -> String {
    let out = Command::new("python3")
        .arg(root().join("tools/mcap/check.py"))
        .arg(file)
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "check.py {args:?}: {text}");
    println!("{text}");
    text
}

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A work directory and a private iceoryx2 root for one test.
struct Env {
    dir: PathBuf,
    ipc: PathBuf,
}

impl Env {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("pinhole-mcap-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let ipc = dir.join("ipc");
        std::fs::create_dir(&ipc).unwrap();
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&ipc, std::fs::Permissions::from_mode(0o700)).unwrap();
        Self { dir, ipc }
    }

    fn cmd(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new(program);
        c.env("PINHOLE_IPC_ROOT", &self.ipc);
        c
    }

    /// `pinhole run` replaying the 720p recording in a loop at 10 fps, with a JPEG stream.
    fn daemon(&self, camera: &str) -> Proc {
        let cfg = self.dir.join("daemon.toml");
        std::fs::write(
            &cfg,
            format!(
                "[source]\npath = {:?}\npacing = \"fixed\"\nrate = 10.0\nloop = true\n\n\
                 [output]\nencode = \"jpeg\"\n\n[publish]\nenabled = true\ncamera = \"{camera}\"\n",
                root()
                    .join("recordings/synth-720p-rggb12")
                    .display()
                    .to_string()
            ),
        )
        .unwrap();
        let log = std::fs::File::create(self.dir.join("daemon.log")).unwrap();
        Proc(
            self.cmd(bin())
                .args(["run", "--config"])
                .arg(&cfg)
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .unwrap(),
        )
    }

    /// examples/dump_frames into DIR/raw once the daemon's camera is up (it retries).
    fn dump(&self, camera: &str) -> (Proc, PathBuf) {
        let raw = self.dir.join("raw");
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let mut c = self
                .cmd(dump_frames())
                .arg(camera)
                .arg("1000")
                .arg(&raw)
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            let mut line = String::new();
            use std::io::BufRead as _;
            let mut out = std::io::BufReader::new(c.stdout.take().unwrap());
            if out.read_line(&mut line).is_ok() && line.starts_with("FRAME ") {
                // Keep reading its output so it never blocks on a full pipe.
                std::thread::spawn(move || {
                    let mut sink = String::new();
                    while out.read_line(&mut sink).is_ok_and(|n| n > 0) {
                        sink.clear();
                    }
                });
                return (Proc(c), raw);
            }
            let _ = c.wait();
            assert!(Instant::now() < deadline, "the daemon never came up");
            std::thread::sleep(Duration::from_millis(300));
        }
    }

    fn record(&self, args: &[&str]) -> Output {
        self.cmd(bin()).arg("record").args(args).output().unwrap()
    }
}

impl Drop for Env {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn recording_to_mcap() {
    if !have_readers() {
        return;
    }
    let env = Env::new("rec");
    let file = env.dir.join("rec.mcap");
    let rec = root().join("recordings/synth-720p-rggb12");
    let o = env.record(&[
        "--mcap",
        file.to_str().unwrap(),
        "--recording",
        rec.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    println!("{}", text(&o));
    check(
        &file,
        &[
            "--camera",
            "pinhole_synth",
            "--kind",
            "raw",
            "--count",
            "3",
            "--recording",
            rec.to_str().unwrap(),
        ],
    );
    // The file exists now: a second run refuses to overwrite it.
    let o = env.record(&[
        "--mcap",
        file.to_str().unwrap(),
        "--recording",
        rec.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("rec.mcap"), "{}", text(&o));
}

#[test]
fn daemon_camera_raw_and_jpeg() {
    if !have_readers() {
        return;
    }
    let env = Env::new("daemon");
    let camera = format!("mcap{}", std::process::id());
    let _daemon = env.daemon(&camera);
    let (dump, raw) = env.dump(&camera);
    let raw_file = env.dir.join("raw.mcap");
    let o = env.record(&[
        "--mcap",
        raw_file.to_str().unwrap(),
        "--camera",
        &camera,
        "--frames",
        "6",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let jpeg_file = env.dir.join("jpeg.mcap");
    let o = env.record(&[
        "--mcap",
        jpeg_file.to_str().unwrap(),
        "--camera",
        &camera,
        "--stream",
        "jpeg",
        "--frames",
        "4",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    drop(dump);
    let raw_dir = raw.to_str().unwrap();
    check(
        &raw_file,
        &[
            "--camera",
            &camera,
            "--kind",
            "raw",
            "--count",
            "6",
            "--raw-dir",
            raw_dir,
        ],
    );
    check(
        &jpeg_file,
        &[
            "--camera",
            &camera,
            "--kind",
            "jpeg",
            "--count",
            "4",
            "--raw-dir",
            raw_dir,
        ],
    );
}

/// Waits until `file` is at least `bytes` long.
fn wait_size(file: &Path, bytes: u64) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::metadata(file).map(|m| m.len()).unwrap_or(0) < bytes {
        assert!(
            Instant::now() < deadline,
            "{} never reached {bytes} bytes",
            file.display()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn daemon_gone_killed_recorder_and_size_limit() {
    if !have_readers() {
        return;
    }
    let env = Env::new("faults");
    let camera = format!("mcapf{}", std::process::id());
    let daemon = env.daemon(&camera);
    let (dump, _raw) = env.dump(&camera);
    drop(dump);

    // SIGKILL mid-file: the chunks before the kill read back.
    let killed = env.dir.join("killed.mcap");
    let mut rec = Proc(
        env.cmd(bin())
            .args(["record", "--mcap"])
            .arg(&killed)
            .args(["--camera", &camera])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    wait_size(&killed, 8 << 20);
    rec.0.kill().unwrap();
    rec.0.wait().unwrap();
    check(
        &killed,
        &[
            "--camera",
            &camera,
            "--kind",
            "raw",
            "--recover",
            "--min-count",
            "2",
        ],
    );

    // The file-size limit (EFBIG, SIGXFSZ ignored), as a full disk: a clear error, and the
    // chunks written before it read back.
    let limited = env.dir.join("limited.mcap");
    let mut c = env.cmd(bin());
    c.args(["record", "--mcap"])
        .arg(&limited)
        .args(["--camera", &camera]);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        c.pre_exec(|| {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let lim = libc::rlimit {
                rlim_cur: 6 << 20,
                rlim_max: 6 << 20,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let o = c.output().unwrap();
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("size limit"), "{}", text(&o));
    check(
        &limited,
        &[
            "--camera",
            &camera,
            "--kind",
            "raw",
            "--recover",
            "--min-count",
            "1",
        ],
    );

    // The daemon goes away mid-file: a clear error, and the file is finished (summary, index).
    let gone = env.dir.join("gone.mcap");
    let rec = env
        .cmd(bin())
        .args(["record", "--mcap"])
        .arg(&gone)
        .args(["--camera", &camera])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_size(&gone, 4 << 20);
    drop(daemon);
    let o = rec.wait_with_output().unwrap();
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("went away"), "{}", text(&o));
    check(
        &gone,
        &["--camera", &camera, "--kind", "raw", "--min-count", "1"],
    );
}
