//! `RawImage::check` and every way the ISP reads rows and samples, over arbitrary width,
//! height, stride, packing and buffer: a view that passes `check` must be readable everywhere
//! without a panic, and a sample read alone must equal the same sample in its unpacked row.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pinhole::frame::{BayerPattern, Packing, RawImage, RawMeta, SampleLayout, Samples};

const PACKINGS: [Packing; 8] = [
    Packing::U8,
    Packing::U16Le,
    Packing::Mipi10,
    Packing::Mipi12,
    Packing::Mipi14,
    // 16-bit words with the sample in the high bits (Jetson VI's RAW10/12).
    Packing::U16LeMsb { bits: 10 },
    Packing::U16LeMsb { bits: 12 },
    Packing::U16LeMsb { bits: 14 },
];

/// Samples read one by one per input (the rest is covered by whole rows).
const MAX_SAMPLE_READS: usize = 4096;

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 {
        return;
    }
    let (head, buf) = data.split_at(8);
    let width = usize::from(u16::from_le_bytes([head[0], head[1]]) >> 4);
    let height = usize::from(head[2]);
    // The stride is the packed row's size plus a signed slack, so that both padded rows and
    // rows too short for their samples occur often.
    let slack = i64::from(head[3] as i8);
    let layout = match head[4] % 3 {
        0 => SampleLayout::Cfa(BayerPattern::ALL[usize::from(head[4] / 3) % 4]),
        1 => SampleLayout::LinearRgb,
        _ => SampleLayout::Mono,
    };
    let packed = head[5] & 1 == 0;
    let packing = PACKINGS[usize::from(head[5] >> 1) % PACKINGS.len()];
    let x0 = usize::from(head[6]) * 4;
    let meta = RawMeta::new("fuzz", 8 + head[7] % 9);
    let row_len = width * layout.samples_per_pixel();

    // Decoded samples (the U16 view) come from the same bytes, two per sample.
    let words: Vec<u16> = buf
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    let samples = if packed {
        let stride = (packing.row_bytes(row_len) as i64 + slack).max(0) as usize;
        Samples::Packed {
            data: buf,
            stride,
            packing,
        }
    } else {
        let stride = (row_len as i64 + slack).max(0) as usize;
        Samples::U16 {
            data: &words,
            stride,
        }
    };
    let img = RawImage {
        width,
        height,
        layout,
        samples,
        meta: &meta,
    };
    if img.check().is_err() {
        return;
    }
    let mut row = vec![0u16; row_len];
    let mut reads = 0;
    for y in 0..height {
        img.row_into(y, &mut row);
        if x0 < row_len {
            let mut part = vec![0u16; row_len - x0];
            img.row_part_into(y, x0, &mut part);
            assert_eq!(part, row[x0..], "row_part_into differs from row_into");
        }
        if let Some(rows) = img.decoded_rows(y, 1) {
            assert_eq!(rows, &row[..], "decoded_rows differs from row_into");
        }
        let spp = layout.samples_per_pixel();
        for x in 0..width {
            for c in 0..spp {
                if reads == MAX_SAMPLE_READS {
                    return;
                }
                reads += 1;
                assert_eq!(
                    img.sample(x, y, c),
                    row[x * spp + c],
                    "sample({x}, {y}, {c}) differs from its row"
                );
            }
        }
    }
    // The packer alone, over exactly the bytes it says a row needs.
    let n = buf.len().min(1 << 12);
    let need = packing.row_bytes(n);
    if need <= buf.len() {
        let mut out = vec![0u16; n];
        packing.unpack_row(&buf[..need], &mut out);
        for (i, &v) in out.iter().enumerate().take(MAX_SAMPLE_READS) {
            assert_eq!(
                packing.sample(buf, i),
                v,
                "Packing::sample({i}) differs from its row"
            );
        }
    }
});
