//! How RAW samples sit in a buffer row: one byte, two little-endian bytes, or MIPI CSI-2's
//! packed groups (what most CSI receivers write to memory unless told to unpack). The ISP
//! unpacks a row as it enters the demosaic tile, so a packed frame is never expanded whole.
//!
//! MIPI CSI-2 packing (V4L2's `pBAA`, `pBCC`, `pBEE` families): a group starts with the high
//! eight bits of each of its samples, then the low bits of all of them, first sample in the
//! lowest bits.
//! - RAW10: 4 samples in 5 bytes, byte 4 = `s3[1:0] s2[1:0] s1[1:0] s0[1:0]` (high to low).
//! - RAW12: 2 samples in 3 bytes, byte 2 = `s1[3:0] s0[3:0]`.
//! - RAW14: 4 samples in 7 bytes; bytes 4..7 hold the four 6-bit remainders as one 24-bit
//!   little-endian word, `s0[5:0]` in its lowest bits.
//!
//! Some receivers (NVIDIA Jetson's VI) write RAW10/12 into 16-bit words with the sample in the
//! high bits and its top bits repeated below it; read as it stands such a word is up to 64 times
//! the sensor's white level. `U16LeMsb` shifts it down as the row is unpacked, so such a frame
//! costs no extra pass and reaches the ISP at the sensor's scale.

/// Storage of one row's samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Packing {
    /// One byte per sample (8-bit Bayer, `GREY`).
    U8,
    /// Two bytes per sample, little-endian, value in the low bits (V4L2's unpacked 10/12/14/16
    /// bit Bayer and `Y10`, `Y12`, `Y16`).
    U16Le,
    /// Two bytes per sample, little-endian, the sample's `bits` bits at the top of the word
    /// (the bits below are padding or a copy of the top bits, and are dropped).
    U16LeMsb { bits: u8 },
    /// MIPI CSI-2 RAW10: 4 samples in 5 bytes.
    Mipi10,
    /// MIPI CSI-2 RAW12: 2 samples in 3 bytes.
    Mipi12,
    /// MIPI CSI-2 RAW14: 4 samples in 7 bytes.
    Mipi14,
}

impl Packing {
    pub fn name(self) -> &'static str {
        match self {
            Self::U8 => "8-bit",
            Self::U16Le => "16-bit little-endian",
            Self::U16LeMsb { .. } => "16-bit little-endian, MSB-aligned",
            Self::Mipi10 => "MIPI RAW10",
            Self::Mipi12 => "MIPI RAW12",
            Self::Mipi14 => "MIPI RAW14",
        }
    }

    /// Samples per group and bytes per group.
    fn group(self) -> (usize, usize) {
        match self {
            Self::U8 => (1, 1),
            Self::U16Le | Self::U16LeMsb { .. } => (1, 2),
            Self::Mipi10 => (4, 5),
            Self::Mipi12 => (2, 3),
            Self::Mipi14 => (4, 7),
        }
    }

    /// `bits`-bit samples in the high bits of 16-bit words; `None` outside 1..=16 bits.
    pub fn msb_aligned(bits: u8) -> Option<Self> {
        (1..=16).contains(&bits).then_some(Self::U16LeMsb { bits })
    }

    /// Bytes that `n` samples occupy (a partial group takes a whole one).
    pub fn row_bytes(self, n: usize) -> usize {
        let (s, b) = self.group();
        n.div_ceil(s) * b
    }

    /// Unpacks `out.len()` samples from `src` (at least `row_bytes(out.len())` bytes).
    #[inline]
    pub fn unpack_row(self, src: &[u8], out: &mut [u16]) {
        match self {
            Self::U8 => {
                for (d, &s) in out.iter_mut().zip(src) {
                    *d = u16::from(s);
                }
            }
            Self::U16Le => {
                for (d, s) in out.iter_mut().zip(src.chunks_exact(2)) {
                    *d = u16::from_le_bytes([s[0], s[1]]);
                }
            }
            Self::U16LeMsb { bits } => {
                let shift = msb_shift(bits);
                for (d, s) in out.iter_mut().zip(src.chunks_exact(2)) {
                    *d = u16::from_le_bytes([s[0], s[1]]) >> shift;
                }
            }
            Self::Mipi10 => unpack_groups::<4, 5>(src, out, mipi10),
            Self::Mipi12 => unpack_groups::<2, 3>(src, out, mipi12),
            Self::Mipi14 => unpack_groups::<4, 7>(src, out, mipi14),
        }
    }

    /// Sample `i` of the row that starts at `row`.
    #[inline]
    pub fn sample(self, row: &[u8], i: usize) -> u16 {
        let (s, b) = self.group();
        let g = &row[i / s * b..i / s * b + b];
        match self {
            Self::U8 => u16::from(g[0]),
            Self::U16Le => u16::from_le_bytes([g[0], g[1]]),
            Self::U16LeMsb { bits } => u16::from_le_bytes([g[0], g[1]]) >> msb_shift(bits),
            Self::Mipi10 => mipi10(g.try_into().expect("group of 5"))[i % s],
            Self::Mipi12 => mipi12(g.try_into().expect("group of 3"))[i % s],
            Self::Mipi14 => mipi14(g.try_into().expect("group of 7"))[i % s],
        }
    }
}

/// How far an MSB-aligned word is shifted down; a width out of range is read as 16 bits (no
/// shift) rather than overflowing the shift.
#[inline(always)]
fn msb_shift(bits: u8) -> u32 {
    16 - u32::from(bits.clamp(1, 16))
}

#[inline(always)]
fn unpack_groups<const S: usize, const B: usize>(
    src: &[u8],
    out: &mut [u16],
    f: fn(&[u8; B]) -> [u16; S],
) {
    let mut groups = out.chunks_exact_mut(S);
    let mut bytes = src.chunks_exact(B);
    for (d, g) in (&mut groups).zip(&mut bytes) {
        d.copy_from_slice(&f(g.try_into().expect("chunks_exact")));
    }
    let tail = groups.into_remainder();
    if !tail.is_empty() {
        let n = tail.len();
        let g = bytes.next().expect("row_bytes covers a partial group");
        tail.copy_from_slice(&f(g.try_into().expect("chunks_exact"))[..n]);
    }
}

#[inline(always)]
fn mipi10(g: &[u8; 5]) -> [u16; 4] {
    let lo = u16::from(g[4]);
    [
        u16::from(g[0]) << 2 | (lo & 3),
        u16::from(g[1]) << 2 | (lo >> 2 & 3),
        u16::from(g[2]) << 2 | (lo >> 4 & 3),
        u16::from(g[3]) << 2 | (lo >> 6 & 3),
    ]
}

#[inline(always)]
fn mipi12(g: &[u8; 3]) -> [u16; 2] {
    let lo = u16::from(g[2]);
    [
        u16::from(g[0]) << 4 | (lo & 15),
        u16::from(g[1]) << 4 | (lo >> 4),
    ]
}

#[inline(always)]
fn mipi14(g: &[u8; 7]) -> [u16; 4] {
    let lo = u32::from(g[4]) | u32::from(g[5]) << 8 | u32::from(g[6]) << 16;
    [
        u16::from(g[0]) << 6 | (lo & 63) as u16,
        u16::from(g[1]) << 6 | (lo >> 6 & 63) as u16,
        u16::from(g[2]) << 6 | (lo >> 12 & 63) as u16,
        u16::from(g[3]) << 6 | (lo >> 18 & 63) as u16,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10-bit sample as Jetson's VI writes it: the 10 bits at the top, the top 6 repeated
    /// below.
    fn jetson10(v: u16) -> [u8; 2] {
        (v << 6 | v >> 4).to_le_bytes()
    }

    #[test]
    fn msb_aligned_words_read_back_at_the_sensor_scale() {
        let p = Packing::msb_aligned(10).unwrap();
        let samples = [0u16, 1, 512, 1000, 1023];
        let row: Vec<u8> = samples.iter().flat_map(|&v| jetson10(v)).collect();
        let mut out = [0u16; 5];
        p.unpack_row(&row, &mut out);
        assert_eq!(out, samples);
        assert!(out.iter().all(|&v| v <= 1023), "never above 10 bits");
        for (i, &v) in samples.iter().enumerate() {
            assert_eq!(p.sample(&row, i), v);
        }
        // Read as LSB-aligned the same words are far above the 10-bit white level.
        Packing::U16Le.unpack_row(&row, &mut out);
        assert!(out[4] > 1023);
        assert_eq!(p.row_bytes(5), 10);
        assert_eq!(Packing::msb_aligned(0), None);
        assert_eq!(Packing::msb_aligned(17), None);
        // 16 bits: no shift.
        let mut one = [0u16; 1];
        Packing::U16LeMsb { bits: 16 }.unpack_row(&[0x34, 0x12], &mut one);
        assert_eq!(one, [0x1234]);
    }
}
