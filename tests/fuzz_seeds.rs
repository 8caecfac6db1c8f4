//! Writes the fuzzers' seed inputs (`fuzz/corpus/<target>/`) that are not files of the
//! repository already: tiny DNGs of every storage our reader and the decoders take (packed
//! 8..16-bit strips, tiles, an ActiveArea margin, lossless-JPEG strips and tiles for rawler and
//! rawloader) and small MJPEG frames. Run once by hand, with the corpus directory to fill:
//! `PINHOLE_FUZZ_SEEDS=fuzz/seeds cargo test --test fuzz_seeds -- --ignored`. The test also
//! checks that each DNG seed decodes, so the seeds start the fuzzer on the working paths.

use pinhole::frame::{BayerPattern, RawFrame, RawMeta, SampleLayout};
use pinhole::raw::{encode_dng, DngWriteOptions, Margins};
use std::path::{Path, PathBuf};

fn frame(w: usize, h: usize, bits: u8, layout: SampleLayout) -> RawFrame {
    let max = (1u32 << bits) - 1;
    let spp = layout.samples_per_pixel();
    let data = (0..w * h * spp)
        .map(|i| ((i as u32).wrapping_mul(2654435761) >> 7 & max) as u16)
        .collect();
    RawFrame {
        width: w,
        height: h,
        layout,
        data,
        meta: RawMeta::new("fuzz seed", bits),
    }
}

/// A little-endian TIFF with one directory, the raw image: tags sorted, values after the IFD.
fn tiff(tags: &mut [(u16, u16, Vec<u8>)], data: &[u8]) -> Vec<u8> {
    tags.sort_by_key(|t| t.0);
    let n = tags.len();
    let ifd_len = 2 + n * 12 + 4;
    let mut values: Vec<u8> = Vec::new();
    let mut ifd: Vec<u8> = (n as u16).to_le_bytes().to_vec();
    let data_at = 8 + ifd_len;
    // Values longer than 4 bytes follow the data.
    let extra_at = data_at + data.len();
    for (tag, typ, v) in tags.iter() {
        let size = match typ {
            1 | 2 | 7 => 1,
            3 => 2,
            _ => 4,
        } * if *typ == 5 || *typ == 10 { 2 } else { 1 };
        let count = v.len() / size;
        ifd.extend_from_slice(&tag.to_le_bytes());
        ifd.extend_from_slice(&typ.to_le_bytes());
        ifd.extend_from_slice(&(count as u32).to_le_bytes());
        if v.len() <= 4 {
            let mut b = v.clone();
            b.resize(4, 0);
            ifd.extend_from_slice(&b);
        } else {
            ifd.extend_from_slice(&((extra_at + values.len()) as u32).to_le_bytes());
            values.extend_from_slice(v);
            if values.len() % 2 == 1 {
                values.push(0);
            }
        }
    }
    ifd.extend_from_slice(&0u32.to_le_bytes());
    let mut out = b"II*\0".to_vec();
    out.extend_from_slice(&8u32.to_le_bytes());
    out.extend_from_slice(&ifd);
    out.extend_from_slice(data);
    out.extend_from_slice(&values);
    out
}

fn shorts(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn longs(v: &[u32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// JPEG entropy-coded bytes: MSB first, 0xFF stuffed with 0x00, padded with 1 bits.
#[derive(Default)]
struct BitWriter {
    out: Vec<u8>,
    acc: u32,
    n: u32,
}

impl BitWriter {
    fn put(&mut self, value: u32, len: u32) {
        for i in (0..len).rev() {
            self.acc = self.acc << 1 | (value >> i & 1);
            self.n += 1;
            if self.n == 8 {
                self.out.push(self.acc as u8);
                if self.acc as u8 == 0xFF {
                    self.out.push(0);
                }
                self.acc = 0;
                self.n = 0;
            }
        }
    }
    fn finish(mut self) -> Vec<u8> {
        while self.n != 0 {
            self.put(1, 1);
        }
        self.out
    }
}

/// Lossless JPEG (ITU T.81 process 14, predictor 1) of `comps` interleaved components, all
/// differences coded with one table of seventeen 5-bit codes (category k has code k).
fn lj92(samples: &[u16], w: usize, h: usize, comps: usize, bits: u8) -> Vec<u8> {
    let mut out = vec![0xFF, 0xD8];
    // DHT: class 0, id 0, seventeen codes of length 5.
    out.extend_from_slice(&[0xFF, 0xC4, 0, 2 + 17 + 17, 0x00]);
    let mut counts = [0u8; 16];
    counts[4] = 17;
    out.extend_from_slice(&counts);
    out.extend(0..=16u8);
    // SOF3.
    let len = 8 + 3 * comps;
    out.extend_from_slice(&[0xFF, 0xC3, 0, len as u8, bits]);
    out.extend_from_slice(&(h as u16).to_be_bytes());
    out.extend_from_slice(&(w as u16).to_be_bytes());
    out.push(comps as u8);
    for c in 0..comps {
        out.extend_from_slice(&[c as u8 + 1, 0x11, 0]);
    }
    // SOS: predictor 1, no point transform.
    out.extend_from_slice(&[0xFF, 0xDA, 0, (6 + 2 * comps) as u8, comps as u8]);
    for c in 0..comps {
        out.extend_from_slice(&[c as u8 + 1, 0x00]);
    }
    out.extend_from_slice(&[1, 0, 0]);
    let mut bits_out = BitWriter::default();
    let row = w * comps;
    for y in 0..h {
        for x in 0..w {
            for c in 0..comps {
                let i = y * row + x * comps + c;
                let pred = if x == 0 && y == 0 {
                    1i32 << (bits - 1)
                } else if x == 0 {
                    i32::from(samples[i - row])
                } else {
                    i32::from(samples[i - comps])
                };
                let diff = (i32::from(samples[i]) - pred) as i16 as i32;
                let cat = 32 - diff.unsigned_abs().leading_zeros();
                bits_out.put(cat, 5);
                if cat > 0 && cat < 16 {
                    let extra = if diff > 0 { diff } else { diff - 1 };
                    bits_out.put((extra as u32) & ((1 << cat) - 1), cat);
                }
            }
        }
    }
    out.extend_from_slice(&bits_out.finish());
    out.extend_from_slice(&[0xFF, 0xD9]);
    out
}

/// A CFA DNG whose raw image is lossless-JPEG coded, in one strip or in `tile`-sized tiles.
fn lj92_dng(w: usize, h: usize, bits: u8, tile: Option<(usize, usize)>) -> Vec<u8> {
    let f = frame(w, h, bits, SampleLayout::Cfa(BayerPattern::Rggb));
    let (tw, th) = tile.unwrap_or((w, h));
    let mut data = Vec::new();
    let mut offsets = Vec::new();
    let mut counts = Vec::new();
    for ty in 0..h.div_ceil(th) {
        for tx in 0..w.div_ceil(tw) {
            let mut t = vec![0u16; tw * th];
            for y in 0..th {
                for x in 0..tw {
                    let (sx, sy) = ((tx * tw + x).min(w - 1), (ty * th + y).min(h - 1));
                    t[y * tw + x] = f.data[sy * w + sx];
                }
            }
            let j = lj92(&t, tw / 2, th, 2, bits);
            offsets.push(data.len() as u32);
            counts.push(j.len() as u32);
            data.extend_from_slice(&j);
        }
    }
    let ifd_tags = 14 + if tile.is_some() { 4 } else { 3 };
    let header = 8 + 2 + ifd_tags * 12 + 4;
    let offsets: Vec<u32> = offsets.iter().map(|o| o + header as u32).collect();
    let mut tags = vec![
        (254, 4, longs(&[0])),
        (256, 4, longs(&[w as u32])),
        (257, 4, longs(&[h as u32])),
        (258, 3, shorts(&[u16::from(bits)])),
        (259, 3, shorts(&[7])),
        (262, 3, shorts(&[32803])),
        // Make and Model: rawloader needs both to take a DNG.
        (271, 2, b"Fuzz\0".to_vec()),
        (272, 2, b"Seed\0".to_vec()),
        (277, 3, shorts(&[1])),
        (33421, 3, shorts(&[2, 2])),
        (33422, 1, vec![0, 1, 1, 2]),
        (50706, 1, vec![1, 4, 0, 0]),
        (50708, 2, b"fuzz seed\0".to_vec()),
        (50717, 4, longs(&[(1 << bits) - 1])),
    ];
    match tile {
        None => {
            tags.push((273, 4, longs(&offsets)));
            tags.push((278, 4, longs(&[h as u32])));
            tags.push((279, 4, longs(&counts)));
        }
        Some((tw, th)) => {
            tags.push((322, 4, longs(&[tw as u32])));
            tags.push((323, 4, longs(&[th as u32])));
            tags.push((324, 4, longs(&offsets)));
            tags.push((325, 4, longs(&counts)));
        }
    }
    assert_eq!(
        tags.len(),
        ifd_tags,
        "header size computed for the right tag count"
    );
    tiff(&mut tags, &data)
}

fn write(dir: &Path, target: &str, name: &str, bytes: &[u8]) {
    let d = dir.join(target);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join(name), bytes).unwrap();
}

fn mjpeg(w: u32, h: u32, grey: bool) -> Vec<u8> {
    let px: Vec<u8> = (0..w * h * if grey { 1 } else { 3 })
        .map(|i| (i * 37 % 251) as u8)
        .collect();
    let mut v = Vec::new();
    let color = if grey {
        image::ExtendedColorType::L8
    } else {
        image::ExtendedColorType::Rgb8
    };
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut v, 75)
        .encode(&px, w, h, color)
        .unwrap();
    v
}

#[test]
#[ignore = "writes seed files; run by hand with PINHOLE_FUZZ_SEEDS=DIR"]
fn write_fuzz_seeds() {
    let dir = PathBuf::from(std::env::var("PINHOLE_FUZZ_SEEDS").expect("PINHOLE_FUZZ_SEEDS=DIR"));
    let mut dngs: Vec<(String, Vec<u8>)> = Vec::new();
    for bits in [8u8, 10, 12, 14, 16] {
        let f = frame(8, 6, bits, SampleLayout::Cfa(BayerPattern::Grbg));
        dngs.push((
            format!("cfa{bits}.dng"),
            encode_dng(&f, &DngWriteOptions::default()).unwrap(),
        ));
    }
    let mono = frame(6, 4, 12, SampleLayout::Mono);
    dngs.push((
        "mono12.dng".into(),
        encode_dng(&mono, &DngWriteOptions::default()).unwrap(),
    ));
    let margins = DngWriteOptions {
        margins: Some(Margins {
            top: 1,
            left: 3,
            bottom: 2,
            right: 1,
            fill: 64,
        }),
        default_crop: Some([0, 0, 6, 4]),
        ..DngWriteOptions::default()
    };
    let f = frame(8, 6, 10, SampleLayout::Cfa(BayerPattern::Bggr));
    dngs.push(("margins10.dng".into(), encode_dng(&f, &margins).unwrap()));
    dngs.push(("lj92-strip12.dng".into(), lj92_dng(8, 6, 12, None)));
    dngs.push(("lj92-tiles14.dng".into(), lj92_dng(12, 8, 14, Some((8, 4)))));
    for (name, bytes) in &dngs {
        let decoded = pinhole::raw::decode_bytes(bytes, Path::new(name));
        assert!(decoded.is_ok(), "{name}: {decoded:?}");
        write(&dir, "dng", name, bytes);
    }
    for (w, h, grey) in [(16, 8, false), (8, 8, true), (24, 16, false)] {
        let mut input = vec![0u8, 0];
        input.extend_from_slice(&mjpeg(w, h, grey));
        write(
            &dir,
            "mjpeg",
            &format!("{w}x{h}{}.bin", if grey { "g" } else { "" }),
            &input,
        );
    }
}
