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
    start_daemon_with(camera, dir, 20.0, 2, "")
}

/// A daemon replaying the 720p recording in a loop at `rate` fps; `extra` is appended to its
/// config.
fn start_daemon_with(camera: &str, dir: &Path, rate: f64, history: usize, extra: &str) -> Daemon {
    let rec = root().join("recordings/synth-720p-rggb12");
    let cfg = dir.join("daemon.toml");
    let mut f = std::fs::File::create(&cfg).unwrap();
    write!(
        f,
        "[source]\npath = {:?}\npacing = \"fixed\"\nrate = {rate:?}\nloop = true\n\n\
         [publish]\nenabled = true\ncamera = \"{camera}\"\nhistory = {history}\n{extra}",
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
    expected_hashes_with(&root().join("recordings/synth-720p-rggb12/camera_info.yaml"))
}

fn expected_hashes_with(calibration: &Path) -> Vec<u64> {
    expected_frames_with(calibration)
        .iter()
        .map(|f| fnv1a64(f))
        .collect()
}

fn expected_frames_with(calibration: &Path) -> Vec<Vec<u8>> {
    let rec = root().join("recordings/synth-720p-rggb12");
    let mut cfg = Config::default();
    cfg.isp.undistort.calibration = Some(calibration.to_owned());
    (0..3)
        .map(|i| {
            pinhole::app::develop_file(&cfg, &rec.join(format!("frame_{i:03}.dng")), 2)
                .unwrap()
                .data
        })
        .collect()
}

#[test]
fn subscriber_gets_what_develop_gives() {
    let camera = format!("e2e{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("pinhole-e2e-{camera}"));
    std::fs::create_dir_all(&dir).unwrap();
    let expected = expected_hashes();
    let daemon = start_daemon(&camera, &dir);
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
    let err = stop_daemon(daemon);
    assert!(err.contains("stopped by signal"), "{err}");
}

fn stop_daemon(mut daemon: Daemon) -> String {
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
    err
}

/// Waits for the first frame whose calibration differs from `old`.
fn frame_with_new_calibration(
    sub: &mut Subscriber,
    old: u64,
) -> (pinhole::share::FrameHeader, u64) {
    let t0 = Instant::now();
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the daemon never rectified with the new calibration"
        );
        if let Some(f) = sub.next_frame(Duration::from_secs(10)).unwrap() {
            if f.header().calibration_id != old {
                return (*f.header(), fnv1a64(f.pixels()));
            }
        }
    }
}

#[test]
fn late_subscriber_gets_camera_info_at_once_and_recalibration_is_republished() {
    let camera = format!("recal{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("pinhole-e2e-{camera}"));
    std::fs::create_dir_all(&dir).unwrap();
    let rec = root().join("recordings/synth-720p-rggb12");
    let calib = dir.join("camera.yaml");
    std::fs::copy(rec.join("camera_info.yaml"), &calib).unwrap();
    // One frame a second and no frame history: anything a late subscriber gets between two
    // frames came from the camera_info history alone.
    let extra = format!(
        "\n[isp.undistort]\ncalibration = {:?}\n",
        calib.display().to_string()
    );
    let daemon = start_daemon_with(&camera, &dir, 1.0, 0, &extra);
    let mut first = connect(&camera);
    let frame = first
        .next_frame(Duration::from_secs(30))
        .unwrap()
        .expect("a first frame");
    let old_id = frame.header().calibration_id;
    drop(frame);
    let info = first
        .camera_info()
        .unwrap()
        .expect("camera_info after connect");
    assert_eq!(info.calibration_id, old_id);

    // Late joiners, between two frames: camera_info is there as soon as `connect` returns, and
    // no frame brought it.
    let mut checked = false;
    for _ in 0..5 {
        let mut late = connect(&camera);
        let got = late.camera_info().unwrap();
        if late.has_frame().unwrap() {
            continue; // a frame came during connect: it proves nothing, try again
        }
        assert_eq!(
            got.as_ref(),
            Some(&info),
            "late subscriber has no camera_info"
        );
        checked = true;
        break;
    }
    assert!(checked, "every late subscriber raced a frame");

    // Recalibrate: a new focal length, written the way tools do (to a temporary, renamed).
    let mut new = pinhole::geometry::CameraInfo::load(&calib).unwrap();
    new.model.intrinsics.fx *= 1.01;
    new.model.intrinsics.fy *= 1.01;
    let tmp = dir.join("camera.yaml.tmp");
    new.save_ros_yaml(&tmp).unwrap();
    std::fs::rename(&tmp, &calib).unwrap();
    let (header, hash) = frame_with_new_calibration(&mut first, old_id);
    assert_eq!(header.calibration_id, new.calibration_id());
    let republished = first.camera_info().unwrap().expect("camera_info");
    assert_eq!(republished.calibration_id, new.calibration_id());
    assert_eq!(republished.k[0], new.model.intrinsics.fx);
    assert_eq!(
        header.intrinsics,
        [
            republished.p[0],
            republished.p[5],
            republished.p[2],
            republished.p[6]
        ]
    );
    let want = expected_hashes_with(&calib)[(header.sequence % 3) as usize];
    assert_eq!(
        hash, want,
        "pixels are not rectified with the new calibration"
    );

    // A broken file is refused and the daemon keeps the calibration it has.
    std::fs::write(&calib, "camera_matrix: [oops\n").unwrap();
    let t0 = Instant::now();
    let mut frames = 0;
    while t0.elapsed() < Duration::from_secs(4) {
        if let Some(f) = first.next_frame(Duration::from_secs(10)).unwrap() {
            assert_eq!(f.header().calibration_id, new.calibration_id());
            frames += 1;
        }
    }
    assert!(
        frames >= 2,
        "frames stopped after a broken calibration file"
    );
    let err = stop_daemon(daemon);
    assert!(err.contains("keeping calibration"), "{err}");
}

#[test]
fn encoded_stream_carries_the_same_frames_as_jpeg() {
    use pinhole::share::{Codec, EncodedSubscriber};
    let camera = format!("jpeg{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("pinhole-e2e-{camera}"));
    std::fs::create_dir_all(&dir).unwrap();
    let expected =
        expected_frames_with(&root().join("recordings/synth-720p-rggb12/camera_info.yaml"));
    let daemon = start_daemon_with(
        &camera,
        &dir,
        10.0,
        0,
        "\n[output]\nencode = \"jpeg\"\njpeg_quality = 95\n",
    );
    let t0 = Instant::now();
    let mut sub = loop {
        match EncodedSubscriber::connect(&camera, Codec::Jpeg) {
            Ok(s) => break s,
            Err(e) if t0.elapsed() > Duration::from_secs(60) => {
                panic!("no jpeg stream: {e}\ndaemon said:\n{}", stop_daemon(daemon))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    };
    let mut raw = connect(&camera);
    let info = raw.camera_info().unwrap().expect("camera_info");
    for _ in 0..4 {
        let f = sub
            .next_frame(Duration::from_secs(10))
            .unwrap()
            .expect("encoded frames keep flowing");
        let h = *f.header();
        assert_eq!(h.format, pinhole::share::FORMAT_JPEG);
        assert_eq!((h.width, h.height, h.stride), (1280, 720, 0));
        assert_eq!(h.calibration_id, info.calibration_id);
        assert_eq!(&f.bytes()[..2], &[0xff, 0xd8], "not a JPEG");
        let img = image::load_from_memory_with_format(f.bytes(), image::ImageFormat::Jpeg)
            .unwrap()
            .into_rgb8();
        assert_eq!(img.dimensions(), (1280, 720));
        let want = &expected[(h.sequence % 3) as usize];
        let psnr = pinhole::quality::denoise::psnr(img.as_raw(), want);
        assert!(
            psnr > 35.0,
            "frame {}: JPEG q95 at {psnr:.2} dB",
            h.sequence
        );
    }
    let err = stop_daemon(daemon);
    assert!(err.contains("frames encoded"), "{err}");
}
