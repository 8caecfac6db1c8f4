//! Whether rawloader's TIFF reader would finish its walk of a file's directories quickly.
//!
//! rawloader (the second fallback for compressed DNGs) parses a directory's SubIFDs, EXIF,
//! Kodak and makernote pointers recursively to depth 10, once per pointer and without
//! remembering what it has read: a 1 KB fuzz input whose KdcIFD entry lists 245 offsets back
//! into the same directory made it parse directories for 11 s (and would for far longer with
//! other counts). Our own reader reads each directory once and refuses a looping chain, and
//! rawler does not recurse, so rawler's result stands for such files and only rawloader needs a
//! guard.
//!
//! [`rawloader_walk_is_small`] repeats rawloader's walk (0.37: `TiffIFD::new_root` and
//! `TiffIFD::new`) counting directories, up to a budget a real DNG never comes near (IFD0, a
//! few SubIFDs, EXIF). Pointer tags a DNG's raw data never needs (makernotes, Kodak and Fuji
//! directories) make it answer no outright: modelling every makernote variant rawloader knows
//! would be a second parser for no decodable file.

/// Directories rawloader may parse; a DNG has about five.
const BUDGET: usize = 64;
/// rawloader's own limits: IFD0-chain length, recursion depth, entries in a directory.
const MAX_CHAIN: usize = 100;
const MAX_DEPTH: u32 = 10;
const MAX_ENTRIES: usize = 4000;

use super::tiff::{type_size, TAG_EXIF_IFD as EXIF_IFD, TAG_SUB_IFDS as SUB_IFDS};

/// Pointers rawloader follows that no DNG raw image needs.
const OTHER_POINTERS: [u16; 4] = [0x927C, 0x8290, 0xFE00, 0xF000];

struct Walk<'a> {
    buf: &'a [u8],
    big_endian: bool,
    parsed: usize,
}

/// Why the walk stops early.
enum Stop {
    /// More directories than the budget, or a pointer tag the model leaves out.
    TooMuch,
    /// rawloader would fail or panic here and read no further.
    Ends,
}

impl Walk<'_> {
    fn u16_at(&self, at: usize) -> Option<u16> {
        let b = self.buf.get(at..at.checked_add(2)?)?;
        Some(if self.big_endian {
            u16::from_be_bytes([b[0], b[1]])
        } else {
            u16::from_le_bytes([b[0], b[1]])
        })
    }

    fn u32_at(&self, at: usize) -> Option<u32> {
        let b = self.buf.get(at..at.checked_add(4)?)?;
        let b = [b[0], b[1], b[2], b[3]];
        Some(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    /// One directory at `offset`; returns its next-directory pointer.
    fn directory(&mut self, offset: usize, depth: u32) -> Result<usize, Stop> {
        self.parsed += 1;
        if self.parsed > BUDGET {
            return Err(Stop::TooMuch);
        }
        let count = usize::from(self.u16_at(offset).ok_or(Stop::Ends)?);
        if count > MAX_ENTRIES {
            return Err(Stop::Ends);
        }
        for i in 0..count {
            let entry = offset + 2 + 12 * i;
            let tag = self.u16_at(entry).ok_or(Stop::Ends)?;
            if OTHER_POINTERS.contains(&tag) && depth < MAX_DEPTH {
                return Err(Stop::TooMuch);
            }
            if !(tag == SUB_IFDS || tag == EXIF_IFD) || depth >= MAX_DEPTH {
                continue;
            }
            // rawloader takes a type it does not know for bytes.
            let typ = match self.u16_at(entry + 2).ok_or(Stop::Ends)? {
                0 | 14.. => 1,
                t => t,
            };
            let values = self.u32_at(entry + 4).ok_or(Stop::Ends)? as usize;
            let size = type_size(typ).unwrap_or(1);
            let bytes = values.checked_mul(size).ok_or(Stop::Ends)?;
            let data = if bytes <= 4 {
                entry + 8
            } else {
                self.u32_at(entry + 8).ok_or(Stop::Ends)? as usize
            };
            for v in 0..values {
                // rawloader's `get_u32`: a byte, a short, or four bytes (UNDEFINED included),
                // and a panic for any other type.
                let sub = match typ {
                    1 => usize::from(*self.buf.get(data + v).ok_or(Stop::Ends)?),
                    3 | 8 => usize::from(self.u16_at(data + 2 * v).ok_or(Stop::Ends)?),
                    4 | 7 | 9 | 13 => self.u32_at(data + 4 * v).ok_or(Stop::Ends)? as usize,
                    _ => return Err(Stop::Ends),
                };
                // A sub-directory that does not parse is skipped, not fatal.
                match self.directory(sub, depth + 1) {
                    Err(Stop::TooMuch) => return Err(Stop::TooMuch),
                    Ok(_) | Err(Stop::Ends) => {}
                }
            }
        }
        let next = offset + 2 + 12 * count;
        Ok(self.u32_at(next).ok_or(Stop::Ends)? as usize)
    }
}

/// True when rawloader's walk of `buf`'s directories stays within a small budget.
pub fn rawloader_walk_is_small(buf: &[u8]) -> bool {
    let big_endian = match buf.get(0..2) {
        Some(b"II") => false,
        Some(b"MM") => true,
        _ => return true,
    };
    let mut walk = Walk {
        buf,
        big_endian,
        parsed: 0,
    };
    let Some(mut next) = walk.u32_at(4).map(|n| n as usize) else {
        return true;
    };
    for _ in 0..MAX_CHAIN {
        match walk.directory(next, 0) {
            Ok(0) | Err(Stop::Ends) => return true,
            Ok(n) => next = n,
            Err(Stop::TooMuch) => return false,
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A little-endian TIFF with one directory at 8 holding `entries` (tag, type, count, value).
    fn tiff(entries: &[(u16, u16, u32, u32)], extra: &[u8]) -> Vec<u8> {
        let mut v = b"II*\0".to_vec();
        v.extend_from_slice(&8u32.to_le_bytes());
        v.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        for &(tag, typ, count, value) in entries {
            v.extend_from_slice(&tag.to_le_bytes());
            v.extend_from_slice(&typ.to_le_bytes());
            v.extend_from_slice(&count.to_le_bytes());
            v.extend_from_slice(&value.to_le_bytes());
        }
        v.extend_from_slice(&0u32.to_le_bytes());
        v.extend_from_slice(extra);
        v
    }

    #[test]
    fn a_plain_dng_layout_is_small() {
        // IFD0 with a SubIFD (at the end of the file, one empty directory) and a width.
        let sub_at = 8 + 2 + 2 * 12 + 4;
        let f = tiff(
            &[(0x100, 4, 1, 8), (SUB_IFDS, 4, 1, sub_at as u32)],
            &[0, 0, 0, 0, 0, 0],
        );
        assert!(rawloader_walk_is_small(&f));
        assert!(rawloader_walk_is_small(b"not a tiff"));
        assert!(
            rawloader_walk_is_small(b"II*\0\xff\xff\xff\xff"),
            "IFD0 outside the file"
        );
    }

    #[test]
    fn sub_directories_pointing_back_many_times_are_too_much() {
        // SubIFDs lists directory 8, its own, three times: 3^10 parses in rawloader.
        let f = tiff(
            &[(SUB_IFDS, 4, 3, 8 + 2 + 12 + 4)],
            &[8, 0, 0, 0, 8, 0, 0, 0, 8, 0, 0, 0],
        );
        assert!(!rawloader_walk_is_small(&f));
    }

    #[test]
    fn pointer_tags_a_dng_never_needs_are_too_much() {
        for tag in OTHER_POINTERS {
            assert!(
                !rawloader_walk_is_small(&tiff(&[(tag, 4, 1, 8)], &[])),
                "{tag:#x}"
            );
        }
    }
}
