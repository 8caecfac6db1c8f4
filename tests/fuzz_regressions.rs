//! Inputs the fuzzers (`fuzz/`, `tools/fuzz.sh`) found that crashed, panicked, hung or
//! allocated without bound, kept in `tests/data/fuzz/` and checked to be refused with a clean
//! one-line error. The file name's prefix names the parser: `dng-*` (the DNG decode path),
//! `share-header-*` (a subscriber's check of a frame header), `yaml-*` (calibration files).
//! Also: a corrupt DNG on which a fallback decoder panics gives the command line one error
//! line and nothing else on stderr, even with `RUST_BACKTRACE=1`.

use pinhole::share::{FrameHeader, FORMAT_RGB8};
use std::path::{Path, PathBuf};
use std::process::Command;

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz")
}

fn inputs(prefix: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(data())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(prefix))
        })
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no {prefix}* inputs in tests/data/fuzz");
    v
}

/// The error decoding one of the kept DNG inputs gives.
fn refusal(name: &str) -> (PathBuf, String) {
    let path = data().join(name);
    let bytes = std::fs::read(&path).unwrap();
    let e = pinhole::raw::decode_bytes(&bytes, &path)
        .unwrap_err()
        .to_string();
    (path, e)
}

/// A one-line message that names the file.
fn check_message(path: &Path, message: &str) {
    assert!(
        !message.contains('\n'),
        "{}: multi-line error {message:?}",
        path.display()
    );
    assert!(!message.is_empty());
}

#[test]
fn dng_inputs_are_refused_cleanly() {
    for path in inputs("dng-") {
        let bytes = std::fs::read(&path).unwrap();
        match pinhole::raw::decode_bytes(&bytes, &path) {
            Ok(f) => panic!(
                "{}: decoded a {}x{} frame",
                path.display(),
                f.width,
                f.height
            ),
            Err(e) => check_message(&path, &e.to_string()),
        }
    }
}

/// The fields a subscriber checks, from a fuzz input (a selector byte, then the header's bytes
/// in the publisher's `repr(C)` layout) and the payload after it.
fn header_and_payload(bytes: &[u8]) -> (FrameHeader, usize) {
    let b = &bytes[1..];
    let u32_at = |at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    let header = FrameHeader {
        layout_version: u32_at(0),
        format: u32_at(4),
        width: u32_at(48),
        height: u32_at(52),
        stride: u32_at(56),
        ..FrameHeader::default()
    };
    (header, b.len() - std::mem::size_of::<FrameHeader>())
}

#[test]
fn share_header_inputs_are_refused() {
    for path in inputs("share-header-") {
        let (header, payload) = header_and_payload(&std::fs::read(&path).unwrap());
        assert_eq!(header.format, FORMAT_RGB8, "{}", path.display());
        let r = header.validate(payload);
        assert!(
            r.is_err(),
            "{}: {header:?} accepted for {payload} bytes",
            path.display()
        );
    }
}

#[test]
fn yaml_inputs_are_refused_cleanly() {
    for path in inputs("yaml-") {
        let text = std::fs::read_to_string(&path).unwrap();
        match pinhole::geometry::CameraInfo::parse(&text, &path) {
            Ok(_) => panic!("{}: accepted", path.display()),
            Err(e) => check_message(&path, &e.to_string()),
        }
    }
}

/// `develop` and `replay` on a DNG on which rawler panics (PhotometricInterpretation 0 reaches
/// a `todo!()` in its DNG decoder; rawloader then refuses the file): one error line, no panic
/// message, no backtrace, a failing exit status.
#[test]
fn a_decoder_panic_is_one_error_line() {
    let (dng, e) = refusal("dng-rawler-panic.dng");
    // rawler catches its own panic and says so; without a panic this test tests nothing.
    assert!(
        e.contains("Caught a panic"),
        "the input no longer makes rawler panic: {e}"
    );
    check_message(&dng, &e);
    let out_dir = std::env::temp_dir().join(format!("pinhole-fuzz-cli-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();
    let runs: [(&str, Vec<String>); 2] = [
        (
            "develop",
            vec![
                "develop".into(),
                dng.display().to_string(),
                "-o".into(),
                out_dir.join("out.png").display().to_string(),
            ],
        ),
        (
            "replay",
            vec![
                "replay".into(),
                dng.display().to_string(),
                "--pacing".into(),
                "fast".into(),
            ],
        ),
    ];
    for (what, args) in runs {
        let out = Command::new(env!("CARGO_BIN_EXE_pinhole"))
            .args(&args)
            .env("RUST_BACKTRACE", "1")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{what} succeeded on a corrupt DNG");
        assert!(!stderr.contains("panicked at"), "{what}: {stderr}");
        assert!(
            !stderr.to_lowercase().contains("backtrace"),
            "{what}: {stderr}"
        );
        assert_eq!(stderr.lines().count(), 1, "{what}: not one line: {stderr}");
        assert!(
            stderr.starts_with("pinhole: error:") && stderr.contains("dng-rawler-panic.dng"),
            "{what}: {stderr}"
        );
        if what == "develop" {
            assert!(stderr.contains("rawler:"), "{what}: {stderr}");
        }
    }
    let _ = std::fs::remove_dir_all(&out_dir);
}

/// rawloader re-reads a directory once per pointer to it, to depth 10, so a 1 KB file whose
/// KdcIFD entry points 245 times back into its own directories kept it busy for 11 s. Such a
/// file is refused with rawler's reason and rawloader is not run on it.
#[test]
fn a_directory_walk_that_fans_out_is_not_handed_to_rawloader() {
    let (path, e) = refusal("dng-rawloader-kdc-ifd-fanout-slow.dng");
    check_message(&path, &e);
    assert!(e.contains("rawler: "), "{e}");
    assert!(e.contains("rawloader: not tried"), "{e}");
}
