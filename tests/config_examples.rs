//! The commented example configs in `config/` parse and validate as shipped (a typo there is
//! the first thing a new user meets).

use pinhole::config::Config;

fn load(name: &str) -> Config {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name);
    Config::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn the_camera_examples_name_a_v4l2_source() {
    for name in ["v4l2-raw.toml", "v4l2-webcam.toml"] {
        let cfg = load(name);
        let v = cfg.source.v4l2.as_ref().expect("a [source.v4l2] section");
        assert!(v.device.is_some() || v.id.is_some(), "{name}");
        assert!(v.format.is_some() && v.size().unwrap().is_some(), "{name}");
        assert!(cfg.source.path.is_none(), "{name}");
    }
    load("pinhole.toml");
}

#[test]
fn a_camera_config_with_mistakes_is_refused_by_key() {
    let bad = [
        ("[source.v4l2]\nformat = \"RG10\"\n", "source.v4l2"),
        ("[source.v4l2]\ndevice = \"/dev/video0\"\nsize = \"big\"\n", "source.v4l2.size"),
        ("[source.v4l2]\ndevice = \"/dev/video0\"\nfps = -3\n", "source.v4l2.fps"),
        ("[source.v4l2]\ndevice = \"/dev/video0\"\nbuffers = 1\n", "source.v4l2.buffers"),
        ("[source.v4l2]\ndevice = \"/dev/video0\"\nformat = \"TOOLONG\"\n", "source.v4l2.format"),
        ("[source.v4l2]\ndevice = \"/dev/video0\"\n[source.v4l2.controls]\n\"Exposure Time\" = 3\n", "source.v4l2.controls"),
        ("[source]\npath = \"rec\"\n[source.v4l2]\ndevice = \"/dev/video0\"\n", "source.path"),
        ("[source.v4l2]\ndevice = \"/dev/video0\"\nexposure = 3\n", "exposure"),
    ];
    for (text, key) in bad {
        let e = Config::parse(text)
            .err()
            .unwrap_or_else(|| panic!("accepted: {text}"))
            .to_string();
        assert!(e.contains(key), "{text}: {e}");
    }
}

#[test]
fn the_packaged_config_is_a_valid_daemon_config() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/packaging/pinhole.toml");
    let cfg = pinhole::daemon::config::DaemonConfig::load(std::path::Path::new(path)).unwrap();
    assert_eq!(cfg.cameras.len(), 1);
    let cam = &cfg.cameras[0];
    assert_eq!(cam.name, "replay0");
    assert!(cam.config.publish.enabled);
    assert_eq!(
        cam.config.source.path.as_deref(),
        Some(std::path::Path::new(
            "/usr/share/pinhole/recordings/synth-720p-rggb12"
        ))
    );
    // The config of the repository's quick start is a one-camera daemon config too.
    let quick = concat!(env!("CARGO_MANIFEST_DIR"), "/config/pinhole.toml");
    let cfg = pinhole::daemon::config::DaemonConfig::load(std::path::Path::new(quick)).unwrap();
    assert_eq!(cfg.cameras[0].name, "cam0");
}

#[test]
fn the_ros2_example_loads_with_the_feature_and_says_which_without() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/ros2.toml");
    let loaded = pinhole::daemon::config::DaemonConfig::load(std::path::Path::new(path));
    if cfg!(feature = "ros2") {
        let cfg = loaded.unwrap();
        assert!(cfg.ros2.enabled);
        assert_eq!(cfg.cameras[0].name, "front");
        assert_eq!(
            cfg.cameras[0].config.publish.frame_id.as_deref(),
            Some("front_optical_frame")
        );
        assert!(cfg.cameras[0].config.source.path.as_ref().unwrap().is_dir());
    } else {
        let e = loaded.unwrap_err().to_string();
        assert!(
            e.contains("ros2.enabled") && e.contains("--features ros2"),
            "{e}"
        );
    }
}

#[test]
fn ros2_camera_names_must_be_ros_names() {
    let text = "[publish]\ncamera = \"front-left\"\n[ros2]\nenabled = true\n";
    let e = pinhole::daemon::config::DaemonConfig::parse(text)
        .unwrap_err()
        .to_string();
    if cfg!(feature = "ros2") {
        assert!(
            e.contains("camera.name") && e.contains("publish.ros2 = false"),
            "{e}"
        );
        let ok = "[publish]\ncamera = \"front-left\"\nros2 = false\n[ros2]\nenabled = true\n";
        pinhole::daemon::config::DaemonConfig::parse(ok).unwrap();
    } else {
        assert!(e.contains("--features ros2"), "{e}");
    }
    let e = pinhole::daemon::config::DaemonConfig::parse("[ros2]\nenabld = true\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("ros2"), "{e}");
}
