//! The command line as a user meets it: the README's replay command, `develop` flags, and clear
//! errors (naming the file or key) for bad input, with a non-zero exit and no panic.

use std::path::{Path, PathBuf};
use std::process::Command;

fn pinhole() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pinhole"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pinhole-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn fails_with(cmd: &mut Command, needles: &[&str]) {
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {err}");
    assert_eq!(
        out.status.code(),
        Some(1),
        "a clean error exit, not a crash: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "expected `{n}` in: {err}");
    }
}

#[test]
fn readme_replay_command_works() {
    let out = pinhole()
        .args([
            "replay",
            "recordings/synth-720p-rggb12",
            "--pacing",
            "fast",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames_out"], v["frames_in"]);
    assert!(v["frames_out"].as_u64().unwrap() >= 3);
    let stages: Vec<&str> = v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(stages, ["source", "develop", "undistort"]);
}

#[test]
fn develop_writes_png_and_jpeg() {
    let d = tmp("develop");
    let dng = first_frame("recordings/synth-720p-rggb12");
    for out in ["a.png", "b.jpg"] {
        let o = d.join(out);
        let st = pinhole()
            .args(["develop"])
            .arg(&dng)
            .arg("-o")
            .arg(&o)
            .args(["--demosaic", "bilinear", "--white-balance", "grey-world"])
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        let img = image::open(&o).unwrap();
        assert_eq!((img.width(), img.height()), (1280, 720));
    }
}

fn first_frame(rec: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(rec);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "dng"))
        .collect();
    v.sort();
    v.remove(0)
}

#[test]
fn truncated_dng_is_named() {
    let d = tmp("trunc");
    let bytes = std::fs::read(first_frame("recordings/synth-720p-rggb12")).unwrap();
    let p = d.join("cut.dng");
    std::fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
    fails_with(
        pinhole()
            .arg("develop")
            .arg(&p)
            .arg("-o")
            .arg(d.join("x.png")),
        &["cut.dng"],
    );
}

#[test]
fn non_image_input_is_named() {
    let d = tmp("nonimg");
    let p = d.join("notes.txt");
    std::fs::write(&p, "hello").unwrap();
    fails_with(
        pinhole()
            .arg("develop")
            .arg(&p)
            .arg("-o")
            .arg(d.join("x.png")),
        &["notes.txt"],
    );
}

#[test]
fn unknown_config_key_is_named() {
    let d = tmp("cfg");
    let c = d.join("bad.toml");
    std::fs::write(&c, "[isp]\ndemosiac = \"malvar\"\n").unwrap();
    fails_with(
        pinhole()
            .args(["replay", "recordings/synth-720p-rggb12", "--config"])
            .arg(&c),
        &["demosiac", "bad.toml"],
    );
}

#[test]
fn bad_flag_values_are_named() {
    fails_with(
        pinhole().args([
            "replay",
            "recordings/synth-720p-rggb12",
            "--demosaic",
            "nearest",
        ]),
        &["nearest", "isp.demosaic"],
    );
    fails_with(
        pinhole().args([
            "replay",
            "recordings/synth-720p-rggb12",
            "--white-balance",
            "blue",
        ]),
        &["--white-balance"],
    );
    fails_with(
        pinhole().args(["bench", "--size", "0x0", "--frames", "1"]),
        &["--size"],
    );
}

#[test]
fn missing_recording_is_named() {
    fails_with(
        pinhole().args(["replay", "recordings/no-such-recording"]),
        &["no-such-recording"],
    );
}

#[test]
fn shipped_config_is_valid() {
    pinhole::config::Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config/pinhole.toml"),
    )
    .unwrap();
}
