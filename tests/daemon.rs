//! The daemon end to end, as two real processes: `pinhole run` replays a recording and
//! publishes; this test subscribes and checks every frame's header and that its pixels hash the
//! same as `pinhole develop` gives for that frame. A SIGTERM then ends the daemon cleanly.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pinhole::config::Config;
use pinhole::graph::sinks::fnv1a64;
use pinhole::share::Subscriber;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start_daemon(camera: &str, dir: &Path) -> Daemon {
    let rec = root().join("recordings/synth-720p-rggb12");
    let cfg = dir.join("daemon.toml");
    let mut f = std::fs::File::create(&cfg).unwrap();
    write!(
        f,
        "[source]\npath = {:?}\npacing = \"fixed\"\nrate = 20.0\nloop = true\n\n\
         [publish]\nenabled = true\ncamera = \"{camera}\"\nhistory = 2\n",
        rec.display().to_string()
    )
    .unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_pinhole"))
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    Daemon(child)
}

fn connect(camera: &str) -> Subscriber {
    let t0 = Instant::now();
    loop {
        match Subscriber::connect(camera) {
            Ok(s) => return s,
            Err(e) if t0.elapsed() > Duration::from_secs(60) => panic!("daemon never came up: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

/// What `pinhole develop` gives for each frame of the recording, with the recording's
/// calibration (as the daemon uses it).
fn expected_hashes() -> Vec<u64> {
    let rec = root().join("recordings/synth-720p-rggb12");
    let mut cfg = Config::default();
    cfg.isp.undistort.calibration = Some(rec.join("camera_info.yaml"));
    (0..3)
        .map(|i| {
            let f = pinhole::app::develop_file(&cfg, &rec.join(format!("frame_{i:03}.dng")), 2)
                .unwrap();
            fnv1a64(&f.data)
        })
        .collect()
}

#[test]
fn subscriber_gets_what_develop_gives() {
    let camera = format!("e2e{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("pinhole-e2e-{camera}"));
    std::fs::create_dir_all(&dir).unwrap();
    let expected = expected_hashes();
    let mut daemon = start_daemon(&camera, &dir);
    let mut sub = connect(&camera);

    let info = sub
        .wait_camera_info(Duration::from_secs(10))
        .unwrap()
        .expect("camera_info is there as soon as we connect");
    assert_eq!((info.width, info.height), (1280, 720));
    assert_eq!(info.distortion_model, "plumb_bob");
    assert_ne!(info.calibration_id, 0);

    let mut seen = 0;
    let mut last_seq = None;
    while seen < 8 {
        let frame = sub
            .next_frame(Duration::from_secs(10))
            .unwrap()
            .expect("frames keep flowing");
        let h = *frame.header();
        assert_eq!((h.width, h.height, h.stride), (1280, 720, 1280 * 3));
        assert_eq!(h.calibration_id, info.calibration_id);
        // The header's intrinsics are the rectified camera's: P's fx, fy, cx, cy.
        assert_eq!(h.intrinsics, [info.p[0], info.p[5], info.p[2], info.p[6]]);
        assert!(h.capture_monotonic_ns > 0 && h.wb_gains[1] > 0.0);
        if let Some(prev) = last_seq {
            assert!(h.sequence > prev);
        }
        last_seq = Some(h.sequence);
        let want = expected[(h.sequence % 3) as usize];
        assert_eq!(
            fnv1a64(frame.pixels()),
            want,
            "frame {}: pixels differ from `pinhole develop`",
            h.sequence
        );
        seen += 1;
    }

    // SIGTERM ends it cleanly (exit 0).
    let pid = daemon.0.id() as i32;
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = daemon.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "daemon did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    if let Some(mut e) = daemon.0.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    assert!(status.success(), "daemon exit {status:?}: {err}");
    assert!(err.contains("stopped by signal"), "{err}");
}
