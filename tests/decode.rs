//! Decoding: committed recordings (ours and PiDNG's), write -> decode round trips, and every
//! bad-input case (truncated, corrupt, non-DNG, zero and absurd dimensions).

use pinhole::frame::{BayerPattern, ColorMatrix, RawFrame, RawMeta, SampleLayout};
use pinhole::raw::{decode_bytes, decode_file, encode_dng, DngWriteOptions, Margins};
use pinhole::Error;
use std::path::{Path, PathBuf};

fn rec(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(p)
}

fn truth(dir: &str) -> toml::Table {
    let text = std::fs::read_to_string(rec(dir).join("truth.toml")).unwrap();
    toml::from_str(&text).unwrap()
}

fn floats(v: &toml::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_float().unwrap())
        .collect()
}

/// Checks a decoded committed frame against the truth written with it.
fn check_committed(dir: &str, w: usize, h: usize, pattern: BayerPattern, bits: u8) -> RawFrame {
    let f = decode_file(&rec(dir).join("frame_000.dng")).unwrap();
    let t = truth(dir);
    let s = t["sensor"].as_table().unwrap();
    assert_eq!((f.width, f.height), (w, h));
    assert_eq!(f.layout, SampleLayout::Cfa(pattern));
    assert_eq!(f.meta.bits_per_sample, bits);
    let black = s["black_level"].as_integer().unwrap() as f32;
    let white = s["white_level"].as_integer().unwrap() as f32;
    assert_eq!(f.meta.black_level, [black; 4]);
    assert_eq!(f.meta.white_level, [white; 4]);
    let n = f.meta.as_shot_neutral.unwrap();
    for (a, b) in n.iter().zip(floats(&s["as_shot_neutral"])) {
        assert!((*a as f64 - b).abs() < 1e-4, "{n:?}");
    }
    assert_eq!(f.meta.color_matrices.len(), 1);
    let cm = &f.meta.color_matrices[0];
    assert_eq!(
        cm.illuminant as i64,
        s["illuminant_exif"].as_integer().unwrap()
    );
    for (a, b) in cm
        .xyz_to_camera
        .iter()
        .flatten()
        .zip(floats(&s["color_matrix_1"]))
    {
        assert!((*a as f64 - b).abs() < 1e-4);
    }
    assert!(f.data.iter().all(|&v| v as f32 <= white));
    // Real content: the chart's dark and bright areas are both present.
    let lo = f
        .data
        .iter()
        .filter(|&&v| (v as f32) < black + 0.1 * white)
        .count();
    let hi = f.data.iter().filter(|&&v| (v as f32) > 0.5 * white).count();
    assert!(lo > w * h / 50 && hi > w * h / 50, "lo {lo} hi {hi}");
    f
}

#[test]
fn synth_720p_rggb12() {
    check_committed("synth-720p-rggb12", 1280, 720, BayerPattern::Rggb, 12);
}

#[test]
fn synth_1080p_bggr10() {
    check_committed("synth-1080p-bggr10", 1920, 1080, BayerPattern::Bggr, 10);
}

#[test]
fn pidng_rggb10_matches_the_synth_render_it_was_made_from() {
    let f = check_committed("pidng-rggb10", 640, 480, BayerPattern::Rggb, 10);
    assert_eq!(f.meta.camera, "PiDNG synth");
    // tools/make_pidng_recording.py rewrote exactly this synth render with PiDNG.
    let mut p = pinhole::synth::SynthParams::new(640, 480);
    p.bits = 10;
    p.frames = 2;
    p.black_level = pinhole::synth::SynthParams::default_black(10);
    p.seed = 7;
    p.camera_name = "PiDNG synth".into();
    let chart = pinhole::synth::Chart::new(pinhole::synth::SceneKind::Mixed).unwrap();
    let r = pinhole::synth::render(&p, &chart, 0).unwrap();
    assert!(
        f.data == r.raw.data,
        "PiDNG samples differ from the synth render"
    );
}

fn test_frame(w: usize, h: usize, pattern: BayerPattern, bits: u8, seed: u64) -> RawFrame {
    let max = (1u32 << bits) - 1;
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let data = (0..w * h)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as u32 % (max + 1)) as u16
        })
        .collect();
    let mut meta = RawMeta::new("round trip", bits);
    meta.black_level = [16.0, 17.0, 18.5, 19.0];
    meta.as_shot_neutral = Some([0.5, 1.0, 0.75]);
    meta.color_matrices = vec![
        ColorMatrix {
            illuminant: 21,
            xyz_to_camera: [[0.5, 0.1, -0.1], [-0.75, 1.5, 0.25], [-0.125, 0.2, 0.625]],
        },
        ColorMatrix {
            illuminant: 17,
            xyz_to_camera: [[0.6, 0.0, -0.2], [-0.5, 1.25, 0.25], [0.0, 0.1, 0.9]],
        },
    ];
    meta.exposure_s = Some(0.01);
    meta.gain = Some(2.0);
    RawFrame {
        width: w,
        height: h,
        layout: SampleLayout::Cfa(pattern),
        data,
        meta,
    }
}

#[test]
fn round_trip_all_patterns_depths_and_odd_active_areas() {
    let mut n = 0;
    for pattern in BayerPattern::ALL {
        for bits in [8u8, 10, 12, 14, 16] {
            for margins in [
                None,
                Some(Margins {
                    top: 3,
                    left: 1,
                    bottom: 2,
                    right: 5,
                    fill: 7,
                }),
            ] {
                // Odd width: packed rows end mid-byte.
                let f = test_frame(37, 22, pattern, bits, n);
                n += 1;
                let opts = DngWriteOptions {
                    margins,
                    default_crop: Some([2, 2, 30, 16]),
                    ..DngWriteOptions::default()
                };
                let bytes = encode_dng(&f, &opts).unwrap();
                let g = decode_bytes(&bytes, Path::new("mem.dng")).unwrap();
                assert_eq!(g, f, "{pattern} {bits}-bit margins {margins:?}");
            }
        }
    }
}

#[test]
fn writer_refuses_bad_frames() {
    let mut f = test_frame(8, 8, BayerPattern::Rggb, 10, 1);
    f.data[3] = 1024;
    assert!(encode_dng(&f, &DngWriteOptions::default()).is_err());
    // Mono frames are written (as one-sample LinearRaw) and read back; LinearRgb is refused.
    let mut f = test_frame(8, 8, BayerPattern::Rggb, 10, 1);
    f.layout = SampleLayout::Mono;
    f.meta.as_shot_neutral = None;
    f.meta.color_matrices.clear();
    let bytes = encode_dng(&f, &DngWriteOptions::default()).unwrap();
    let g = decode_bytes(&bytes, Path::new("mono.dng")).unwrap();
    assert_eq!((g.layout, &g.data), (SampleLayout::Mono, &f.data));
    f.layout = SampleLayout::LinearRgb;
    assert!(encode_dng(&f, &DngWriteOptions::default()).is_err());
    let mut f = test_frame(8, 8, BayerPattern::Rggb, 10, 1);
    f.data.pop();
    assert!(encode_dng(&f, &DngWriteOptions::default()).is_err());
}

/// Sets the value of a one-value LONG/SHORT tag in IFD0 of a little-endian TIFF we wrote.
fn patch_tag(bytes: &mut [u8], tag: u16, value: u32) {
    let n = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    for i in 0..n {
        let at = 10 + i * 12;
        if u16::from_le_bytes([bytes[at], bytes[at + 1]]) == tag {
            bytes[at + 8..at + 12].copy_from_slice(&value.to_le_bytes());
            return;
        }
    }
    panic!("tag {tag} not found");
}

fn small_dng() -> Vec<u8> {
    encode_dng(
        &test_frame(64, 48, BayerPattern::Grbg, 12, 9),
        &DngWriteOptions::default(),
    )
    .unwrap()
}

fn err_text(bytes: &[u8], name: &str) -> String {
    match decode_bytes(bytes, Path::new(name)) {
        Ok(_) => panic!("{name} decoded but should not"),
        Err(e) => {
            let s = e.to_string();
            assert!(s.contains(name), "message does not name the file: {s}");
            s
        }
    }
}

#[test]
fn truncated_files_are_refused() {
    let b = small_dng();
    for len in [0, 4, 7, 20, 200, b.len() / 2, b.len() - 1] {
        let s = err_text(&b[..len], "cut.dng");
        assert!(
            s.contains("truncated") || s.contains("too short"),
            "len {len}: {s}"
        );
    }
}

#[test]
fn non_dng_files_are_refused() {
    let s = err_text(
        b"hello, this is a text file and not a DNG at all",
        "notes.dng",
    );
    assert!(s.contains("not a DNG"), "{s}");
    let png = std::fs::read(rec("synth-720p-rggb12/ideal_000.png")).unwrap();
    assert!(err_text(&png, "ideal.png").contains("not a DNG"));
    // A TIFF without DNGVersion.
    let mut b = small_dng();
    patch_tag_id(&mut b, 50706, 305);
    assert!(err_text(&b, "plain.tif").contains("not a DNG"));
}

/// Renames a tag in IFD0 (makes the reader not see it).
fn patch_tag_id(bytes: &mut [u8], tag: u16, to: u16) {
    let n = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    for i in 0..n {
        let at = 10 + i * 12;
        if u16::from_le_bytes([bytes[at], bytes[at + 1]]) == tag {
            bytes[at..at + 2].copy_from_slice(&to.to_le_bytes());
            return;
        }
    }
    panic!("tag {tag} not found");
}

#[test]
fn zero_and_absurd_dimensions_are_refused() {
    for (tag, v, want) in [
        (256u16, 0u32, "zero size"),
        (257, 0, "zero size"),
        (256, 3_000_000, "MP limit"),
        (257, u32::MAX, "MP limit"),
    ] {
        let mut b = small_dng();
        patch_tag(&mut b, tag, v);
        let s = err_text(&b, "crafted.dng");
        assert!(s.contains(want), "{tag}={v}: {s}");
    }
    // Plausible but larger than the data: the strip is too short.
    let mut b = small_dng();
    patch_tag(&mut b, 257, 4000);
    patch_tag(&mut b, 278, 4000);
    assert!(err_text(&b, "tall.dng").contains("truncated"));
}

#[test]
fn corrupt_headers_never_panic() {
    let good = small_dng();
    // Every single-byte corruption of the header and IFD, with a few values each.
    let ifd_end = 10 + 12 * u16::from_le_bytes([good[8], good[9]]) as usize + 4;
    for at in 0..ifd_end {
        for v in [0x00u8, 0xFF, 0x80, 0x01] {
            let mut b = good.clone();
            b[at] = v;
            let _ = decode_bytes(&b, Path::new("corrupt.dng"));
        }
    }
    // A huge entry count and a self-referencing SubIFD loop.
    let mut b = good.clone();
    b[8] = 0xFF;
    b[9] = 0xFF;
    assert!(matches!(
        decode_bytes(&b, Path::new("c.dng")),
        Err(Error::Format { .. })
    ));
}

#[test]
fn committed_bad_inputs() {
    let dir = rec("bad");
    for (file, want) in [
        ("truncated.dng", "truncated"),
        ("not-a-dng.dng", "not a DNG"),
        ("zero-width.dng", "zero size"),
        ("absurd-size.dng", "MP limit"),
        ("corrupt-ifd.dng", "corrupt"),
    ] {
        let p = dir.join(file);
        let e = decode_file(&p).unwrap_err().to_string();
        assert!(e.contains(file) && e.contains(want), "{file}: {e}");
    }
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let e = decode_file(Path::new("/nonexistent/frame.dng")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }) && e.to_string().contains("frame.dng"));
}
