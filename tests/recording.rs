//! Recording index: opening every accepted form, and refusing broken indexes with a message
//! that names the file and the key.

use pinhole::recording::{Recording, INDEX_FILE};
use std::path::{Path, PathBuf};

fn rec(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(p)
}

/// A fresh scratch directory under the target dir (no extra dev-dependencies).
fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("recording-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn with_frames(name: &str, n: usize) -> PathBuf {
    let d = scratch(name);
    let src = rec("synth-720p-rggb12/frame_000.dng");
    for i in 0..n {
        std::fs::copy(&src, d.join(format!("f{i}.dng"))).unwrap();
    }
    d
}

#[test]
fn committed_recordings_open() {
    for (dir, n) in [
        ("synth-720p-rggb12", 3),
        ("synth-1080p-bggr10", 2),
        ("pidng-rggb10", 2),
    ] {
        let r = Recording::open(&rec(dir)).unwrap();
        assert_eq!(r.frames.len(), n, "{dir}");
        assert!(r.frames.iter().all(|f| f.path.is_file()));
        assert!(r
            .frames
            .windows(2)
            .all(|w| w[0].timestamp_ns < w[1].timestamp_ns));
        assert_eq!(r.calibration, Some(rec(dir).join("camera_info.yaml")));
        assert!(!r.camera.is_empty());
        // The index file itself is accepted too.
        assert_eq!(Recording::open(&rec(dir).join(INDEX_FILE)).unwrap(), r);
    }
}

#[test]
fn plain_directory_and_single_file_use_the_rate() {
    let d = with_frames("plain", 3);
    std::fs::write(d.join("notes.txt"), "not a frame").unwrap();
    let r = Recording::open_with_rate(&d, 20.0).unwrap();
    let names: Vec<_> = r
        .frames
        .iter()
        .map(|f| f.path.file_name().unwrap())
        .collect();
    assert_eq!(names, ["f0.dng", "f1.dng", "f2.dng"]);
    let ts: Vec<u64> = r.frames.iter().map(|f| f.timestamp_ns).collect();
    assert_eq!(ts, [0, 50_000_000, 100_000_000]);
    assert_eq!(r.calibration, None);
    let one = Recording::open(&d.join("f1.dng")).unwrap();
    assert_eq!(one.frames.len(), 1);
    assert!(Recording::open_with_rate(&d, 0.0).is_err());
    assert!(Recording::open_with_rate(&d, f64::NAN).is_err());
}

#[test]
fn write_index_round_trips() {
    let d = with_frames("write", 2);
    std::fs::write(d.join("cal.yaml"), "image_width: 1\n").unwrap();
    let frames = vec![("f0.dng".to_string(), 10), ("f1.dng".to_string(), 42)];
    Recording::write_index(&d, "cam A", &frames, Some("cal.yaml")).unwrap();
    let r = Recording::open(&d).unwrap();
    assert_eq!(r.camera, "cam A");
    assert_eq!(r.frames[1].timestamp_ns, 42);
    assert_eq!(r.frames[0].path, d.join("f0.dng"));
    assert_eq!(r.calibration, Some(d.join("cal.yaml")));
    // The writer refuses what the reader would refuse.
    assert!(Recording::write_index(&d, "c", &[], None).is_err());
    let back = vec![("f0.dng".to_string(), 10), ("f1.dng".to_string(), 10)];
    assert!(Recording::write_index(&d, "c", &back, None).is_err());
}

fn refused(name: &str, index: &str, want: &[&str]) {
    let d = with_frames(name, 2);
    std::fs::write(d.join(INDEX_FILE), index).unwrap();
    let e = Recording::open(&d).unwrap_err().to_string();
    assert!(
        e.contains(INDEX_FILE),
        "{name}: message does not name the index: {e}"
    );
    for w in want {
        assert!(e.contains(w), "{name}: `{w}` missing from: {e}");
    }
}

#[test]
fn broken_indexes_are_refused() {
    refused(
        "missing",
        "camera = \"c\"\n[[frames]]\nfile = \"f0.dng\"\ntimestamp_ns = 0\n[[frames]]\nfile = \"gone.dng\"\ntimestamp_ns = 1\n",
        &["frames[1]", "gone.dng", "does not exist"],
    );
    refused(
        "nonmono",
        "camera = \"c\"\n[[frames]]\nfile = \"f0.dng\"\ntimestamp_ns = 5\n[[frames]]\nfile = \"f1.dng\"\ntimestamp_ns = 5\n",
        &["frames[1].timestamp_ns", "increase"],
    );
    refused(
        "unknown-top",
        "camera = \"c\"\nrate = 30\n[[frames]]\nfile = \"f0.dng\"\ntimestamp_ns = 0\n",
        &["rate"],
    );
    refused(
        "unknown-frame",
        "camera = \"c\"\n[[frames]]\nfile = \"f0.dng\"\ntimestamp_ns = 0\nexposure = 1\n",
        &["exposure"],
    );
    refused("empty", "camera = \"c\"\nframes = []\n", &["no frames"]);
    refused("noframes", "camera = \"c\"\n", &["no frames"]);
    refused(
        "nocamera",
        "[[frames]]\nfile = \"f0.dng\"\ntimestamp_ns = 0\n",
        &["camera"],
    );
    refused(
        "calib",
        "camera = \"c\"\ncalibration = \"nope.yaml\"\n[[frames]]\nfile = \"f0.dng\"\ntimestamp_ns = 0\n",
        &["calibration", "nope.yaml"],
    );
    refused("syntax", "camera = \n", &["invalid"]);
    refused(
        "negative",
        "camera = \"c\"\n[[frames]]\nfile = \"f0.dng\"\ntimestamp_ns = -3\n",
        &["timestamp_ns"],
    );
}

#[test]
fn committed_bad_index_names_the_missing_frame() {
    let e = Recording::open(&rec("bad/missing-frame"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("frame_001.dng") && e.contains("does not exist"),
        "{e}"
    );
}

#[test]
fn empty_and_missing_directories_are_refused() {
    let d = scratch("emptydir");
    let e = Recording::open(&d).unwrap_err().to_string();
    assert!(e.contains("no .dng files"), "{e}");
    assert!(Recording::open(&d.join("absent")).is_err());
}
