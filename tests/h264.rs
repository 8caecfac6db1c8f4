//! The H.264 stream end to end: `tools/h264/check.py` runs `pinhole run` with
//! `output.encode = "h264"` on the bundled 720p recording, reads the stream
//! (`examples/h264_subscriber`) and the raw frames (`examples/dump_frames`) side by side, and
//! decodes every access unit with FFmpeg (PyPI `av`): SPS/PPS and an IDR first, IDRs at the
//! interval, one picture per unit, sequences and timestamps equal to the raw frames', and a
//! PSNR floor against them. Without python3 and `av` it is skipped with a message, which
//! `PINHOLE_REQUIRE_AV=1` (set by CI) turns into a failure.
#![cfg(feature = "h264")]

use std::path::PathBuf;
use std::process::Command;

use pinhole::config::Config;
use pinhole::daemon::config::DaemonConfig;

fn examples_dir() -> PathBuf {
    // target/<profile>/pinhole → target/<profile>/examples (cargo test builds the examples).
    PathBuf::from(env!("CARGO_BIN_EXE_pinhole"))
        .parent()
        .unwrap()
        .join("examples")
}

#[test]
fn h264_stream_decodes_in_ffmpeg() {
    let require = std::env::var_os("PINHOLE_REQUIRE_AV").is_some_and(|v| v == "1");
    let probe = Command::new("python3")
        .args(["-c", "import av, numpy"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        other => {
            assert!(!require, "python3 with av and numpy is needed: {other:?}");
            eprintln!("skipped: python3 with the PyPI packages av and numpy is not there");
            return;
        }
    }
    // The MCAP part (record --mcap --stream h264) when the PyPI MCAP readers are there too.
    let require_mcap = std::env::var_os("PINHOLE_REQUIRE_MCAP").is_some_and(|v| v == "1");
    let have_mcap = Command::new("python3")
        .args(["-c", "import mcap, mcap_protobuf, PIL"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        have_mcap || !require_mcap,
        "python3 with mcap and mcap-protobuf-support is needed"
    );
    if !have_mcap {
        eprintln!("the MCAP part is skipped: PyPI mcap, mcap-protobuf-support are not there");
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/h264/check.py");
    let mut cmd = Command::new("python3");
    if have_mcap {
        cmd.arg(script).arg("--mcap");
    } else {
        cmd.arg(script);
    }
    let out = cmd
        .arg("--pinhole")
        .arg(env!("CARGO_BIN_EXE_pinhole"))
        .arg("--dump-frames")
        .arg(examples_dir().join("dump_frames"))
        .arg("--h264-reader")
        .arg(examples_dir().join("h264_subscriber"))
        .output()
        .expect("running tools/h264/check.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    assert!(out.status.success(), "check.py failed:\n{stdout}\n{stderr}");
}

#[test]
fn h264_keys_are_checked_by_name() {
    let base = "[source]\npath = \"rec\"\n[output]\nencode = \"h264\"\n";
    for (key, value) in [
        ("keyframe_interval", "0"),
        ("keyframe_interval", "100000"),
        ("bitrate_kbps", "1"),
        ("h264_frame_rate", "-1.0"),
        ("h264_frame_rate", "nan"),
        ("h264_complexity", "\"extreme\""),
    ] {
        let text = format!("{base}{key} = {value}\n");
        let err = DaemonConfig::parse(&text).unwrap_err().to_string();
        assert!(
            err.contains(&format!("output.{key}")),
            "{key} = {value}: {err}"
        );
    }
    let ok = DaemonConfig::parse(&format!("{base}keyframe_interval = 1\nbitrate_kbps = 50\n"));
    assert!(ok.is_ok(), "{ok:?}");
    // A file of frames cannot be a video stream.
    let cfg = Config {
        output: pinhole::config::OutputConfig {
            encode: pinhole::config::Encoding::H264,
            ..Default::default()
        },
        ..Default::default()
    };
    let err = pinhole::graph::sinks::FrameWriter::new(
        std::env::temp_dir().join("pinhole-h264-writer"),
        cfg.output.encode,
        90,
    );
    assert!(err.is_err());
}
