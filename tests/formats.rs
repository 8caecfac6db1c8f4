//! RAW row packings (`frame::Packing`) against an unpacker written here from the MIPI CSI-2 /
//! V4L2 byte layout, and `RawImage` views over packed, padded driver buffers.
//!
//! The reference reads the layout the way the specification states it: a group of `k`
//! samples of `d` bits is `k` bytes of high bits (`sample >> (d - 8)`, in sample order),
//! followed by the `k * (d - 8)` low bits as one little-endian bit stream, sample 0's bits
//! first. It reads that stream one bit at a time.

use pinhole::frame::{BayerPattern, Packing, RawImage, RawMeta, SampleLayout, Samples};
use pinhole::synth::prng::Rng;

const MIPI: [(Packing, u32); 3] = [
    (Packing::Mipi10, 10),
    (Packing::Mipi12, 12),
    (Packing::Mipi14, 14),
];

/// Samples per group for `bits`-bit MIPI packing: the low bits of a group fill whole bytes.
fn group_samples(bits: u32) -> usize {
    match bits {
        10 | 14 => 4,
        12 => 2,
        _ => unreachable!(),
    }
}

/// Reference unpacker: sample `i` of a `bits`-bit MIPI row.
fn reference_sample(row: &[u8], bits: u32, i: usize) -> u16 {
    let k = group_samples(bits);
    let low = bits - 8;
    let group_bytes = k + k * low as usize / 8;
    let g = &row[i / k * group_bytes..];
    let j = i % k;
    let high = u16::from(g[j]) << low;
    let stream = &g[k..group_bytes];
    let mut lo = 0u16;
    for b in 0..low as usize {
        let pos = j * low as usize + b;
        let bit = stream[pos / 8] >> (pos % 8) & 1;
        lo |= u16::from(bit) << b;
    }
    high | lo
}

fn reference_row(row: &[u8], bits: u32, n: usize) -> Vec<u16> {
    (0..n).map(|i| reference_sample(row, bits, i)).collect()
}

/// Reference packer, the same layout written bit by bit; a partial last group is padded with
/// zero samples.
fn reference_pack(samples: &[u16], bits: u32) -> Vec<u8> {
    let k = group_samples(bits);
    let low = (bits - 8) as usize;
    let mut out = Vec::new();
    for group in samples.chunks(k) {
        let mut g = [0u16; 4];
        g[..group.len()].copy_from_slice(group);
        for &s in &g[..k] {
            out.push((s >> low) as u8);
        }
        let mut stream = vec![0u8; k * low / 8];
        for (j, &s) in g[..k].iter().enumerate() {
            for b in 0..low {
                let pos = j * low + b;
                stream[pos / 8] |= ((s >> b & 1) as u8) << (pos % 8);
            }
        }
        out.extend_from_slice(&stream);
    }
    out
}

fn unpack(p: Packing, src: &[u8], n: usize) -> Vec<u16> {
    let mut out = vec![0xDEAD; n];
    p.unpack_row(src, &mut out);
    out
}

#[test]
fn row_bytes_counts_whole_groups() {
    for (p, bits) in MIPI {
        let k = group_samples(bits);
        let gb = k * bits as usize / 8;
        assert_eq!(p.row_bytes(0), 0);
        for n in 1..40 {
            assert_eq!(p.row_bytes(n), n.div_ceil(k) * gb, "{} n={n}", p.name());
        }
    }
    assert_eq!(Packing::U8.row_bytes(7), 7);
    assert_eq!(Packing::U16Le.row_bytes(7), 14);
    assert_eq!(Packing::Mipi10.row_bytes(1920), 2400);
    assert_eq!(Packing::Mipi12.row_bytes(1920), 2880);
    assert_eq!(Packing::Mipi14.row_bytes(1920), 3360);
}

#[test]
fn all_ones_and_all_zeros() {
    for (p, bits) in MIPI {
        let max = ((1u32 << bits) - 1) as u16;
        for n in [1, 2, 3, 4, 5, 7, 8, 13] {
            let bytes = vec![0xFF; p.row_bytes(n)];
            assert_eq!(unpack(p, &bytes, n), vec![max; n], "{}", p.name());
            let bytes = vec![0; p.row_bytes(n)];
            assert_eq!(unpack(p, &bytes, n), vec![0; n], "{}", p.name());
        }
    }
}

#[test]
fn a_single_bit_walks_through_every_position_of_a_group() {
    for (p, bits) in MIPI {
        let k = group_samples(bits);
        let gb = p.row_bytes(k);
        // Set each bit of the group's bytes in turn: exactly one sample gets exactly one bit.
        for byte in 0..gb {
            for bit in 0..8 {
                let mut g = vec![0u8; gb];
                g[byte] = 1 << bit;
                let got = unpack(p, &g, k);
                assert_eq!(
                    got,
                    reference_row(&g, bits, k),
                    "{} byte {byte} bit {bit}",
                    p.name()
                );
                assert_eq!(got.iter().map(|v| v.count_ones()).sum::<u32>(), 1);
            }
        }
        // And each bit of each sample in turn lands in the right byte through the packer.
        for j in 0..k {
            for b in 0..bits {
                let mut s = vec![0u16; k];
                s[j] = 1 << b;
                let packed = reference_pack(&s, bits);
                assert_eq!(unpack(p, &packed, k), s, "{} sample {j} bit {b}", p.name());
            }
        }
    }
}

#[test]
fn ramps_and_random_rows_with_tails() {
    let mut rng = Rng::new(42, 0, 0);
    for (p, bits) in MIPI {
        let max = (1u32 << bits) as u64;
        for n in (1..=37).chain([640, 641, 642, 643, 1919]) {
            let ramp: Vec<u16> = (0..n).map(|i| (i * 37 % max as usize) as u16).collect();
            let random: Vec<u16> = (0..n).map(|_| (rng.next_u64() % max) as u16).collect();
            for samples in [ramp, random] {
                let packed = reference_pack(&samples, bits);
                assert_eq!(packed.len(), p.row_bytes(n));
                assert_eq!(unpack(p, &packed, n), samples, "{} n={n}", p.name());
            }
            // Random bytes (as a driver might leave in a tail group's padding) read the same.
            let bytes: Vec<u8> = (0..p.row_bytes(n)).map(|_| rng.next_u64() as u8).collect();
            assert_eq!(unpack(p, &bytes, n), reference_row(&bytes, bits, n));
        }
    }
}

#[test]
fn sample_agrees_with_unpack_row_at_every_index() {
    let mut rng = Rng::new(7, 1, 0);
    for p in [
        Packing::U8,
        Packing::U16Le,
        Packing::Mipi10,
        Packing::Mipi12,
        Packing::Mipi14,
    ] {
        for n in [1, 3, 4, 5, 6, 9, 64, 67] {
            let bytes: Vec<u8> = (0..p.row_bytes(n)).map(|_| rng.next_u64() as u8).collect();
            let row = unpack(p, &bytes, n);
            for (i, &v) in row.iter().enumerate() {
                assert_eq!(p.sample(&bytes, i), v, "{} n={n} i={i}", p.name());
            }
        }
    }
}

#[test]
fn u8_and_u16le_rows() {
    assert_eq!(unpack(Packing::U8, &[0, 1, 255], 3), [0, 1, 255]);
    assert_eq!(
        unpack(Packing::U16Le, &[0x34, 0x12, 0xFF, 0x03, 0, 0x80], 3),
        [0x1234, 0x03FF, 0x8000]
    );
}

/// Byte layouts as V4L2's pixel format pages draw them.
#[test]
fn v4l2_documented_layouts() {
    // V4L2_PIX_FMT_SRGGB10P ('pRAA'): bytes 0..4 hold bits 9..2 of pixels 0..3; byte 4 holds
    // their bits 1..0, pixel 0 in bits 1..0, pixel 3 in bits 7..6.
    // Pixels 0x3FF, 0x001, 0x200, 0x002: low pairs 11, 01, 00, 10 -> 0b10_00_01_11.
    assert_eq!(
        unpack(Packing::Mipi10, &[0xFF, 0x00, 0x80, 0x00, 0x87], 4),
        [0x3FF, 0x001, 0x200, 0x002]
    );
    assert_eq!(
        unpack(Packing::Mipi10, &[0x12, 0x34, 0x56, 0x78, 0xE4], 4),
        [0x12 << 2, 0x34 << 2 | 1, 0x56 << 2 | 2, 0x78 << 2 | 3]
    );
    // V4L2_PIX_FMT_SRGGB12P ('pRCC'): bytes 0 and 1 hold bits 11..4 of pixels 0 and 1; byte 2
    // holds pixel 1's bits 3..0 in its bits 7..4 and pixel 0's in bits 3..0.
    assert_eq!(
        unpack(Packing::Mipi12, &[0xAB, 0x12, 0x3C, 0xFF, 0x00, 0x0F], 4),
        [0xABC, 0x123, 0xFFF, 0x000]
    );
    // V4L2_PIX_FMT_SRGGB14P ('pREE'): bytes 0..4 hold bits 13..6; then
    //   byte 4 = P1[1:0] (bits 7..6), P0[5:0] (bits 5..0)
    //   byte 5 = P2[3:0] (bits 7..4), P1[5:2] (bits 3..0)
    //   byte 6 = P3[5:0] (bits 7..2), P2[5:4] (bits 1..0)
    // Group 1: 0x3FFF, 0x0001, 0x2030, 0x0042; group 2: 0, 0x2C, 0x07, 0.
    assert_eq!(
        unpack(
            Packing::Mipi14,
            &[0xFF, 0x00, 0x80, 0x01, 0x7F, 0x00, 0x0B, 0, 0, 0, 0, 0x00, 0x7B, 0x00],
            8
        ),
        [0x3FFF, 0x0001, 0x2030, 0x0042, 0, 0x2C, 0x07, 0]
    );
    // A partial last group: a 6-pixel RAW10 row is 10 bytes, the last two samples read from
    // the second group.
    assert_eq!(
        unpack(
            Packing::Mipi10,
            &[1, 2, 3, 4, 0, 5, 6, 0xAA, 0xBB, 0b0000_1001],
            6
        ),
        [4, 8, 12, 16, 5 << 2 | 1, 6 << 2 | 2]
    );
}

#[test]
fn packed_views_with_padded_strides_read_like_unpacked_data() {
    let mut rng = Rng::new(5, 2, 0);
    let meta = RawMeta::new("test", 12);
    for (p, bits) in MIPI {
        for (w, h, pad) in [(16, 5, 0), (22, 4, 3), (37, 3, 17), (8, 1, 1)] {
            let max = 1u64 << bits;
            let truth: Vec<u16> = (0..w * h).map(|_| (rng.next_u64() % max) as u16).collect();
            let row_bytes = p.row_bytes(w);
            let stride = row_bytes + pad;
            let mut data = vec![0u8; stride * h];
            for (y, row) in truth.chunks_exact(w).enumerate() {
                data[y * stride..y * stride + row_bytes]
                    .copy_from_slice(&reference_pack(row, bits));
                // Padding bytes the driver did not clear.
                for b in &mut data[y * stride + row_bytes..(y + 1) * stride] {
                    *b = rng.next_u64() as u8;
                }
            }
            let img = RawImage {
                width: w,
                height: h,
                layout: SampleLayout::Cfa(BayerPattern::Rggb),
                samples: Samples::Packed {
                    data: &data,
                    stride,
                    packing: p,
                },
                meta: &meta,
            };
            img.check().unwrap();
            assert!(img.decoded_rows(0, 1).is_none());
            let mut row = vec![0u16; w];
            for y in 0..h {
                img.row_into(y, &mut row);
                assert_eq!(
                    row,
                    truth[y * w..(y + 1) * w],
                    "{} {w}x{h} row {y}",
                    p.name()
                );
                for x in 0..w {
                    assert_eq!(img.sample(x, y, 0), truth[y * w + x]);
                }
                // Parts starting at multiples of 4, to the end of the row and shorter.
                for x0 in (0..w).step_by(4) {
                    for n in [w - x0, (w - x0).min(5), 1] {
                        let mut part = vec![0u16; n];
                        img.row_part_into(y, x0, &mut part);
                        assert_eq!(part, truth[y * w + x0..y * w + x0 + n]);
                    }
                }
            }
            // One byte short of the last row, or a stride below a row: refused.
            let short = RawImage {
                samples: Samples::Packed {
                    data: &data[..stride * (h - 1) + row_bytes - 1],
                    stride,
                    packing: p,
                },
                ..img
            };
            assert!(short.check().is_err());
            let narrow = RawImage {
                samples: Samples::Packed {
                    data: &data,
                    stride: row_bytes - 1,
                    packing: p,
                },
                ..img
            };
            assert!(narrow.check().is_err());
        }
    }
}
