//! A bounds-checked TIFF directory reader, just enough to interpret DNG files.
//!
//! Why our own: we need to look at a file (is it a DNG, what compression, how big) before any
//! third-party decoder touches it, so that absurd or truncated headers are refused with a clear
//! message and nothing is ever allocated from an unchecked header count. Every value this
//! reader returns is a view into the input slice, so its size is bounded by the file's size.

use crate::{Error, Result};
use std::path::Path;

/// Hard cap on directories visited (IFD0 chains plus SubIFDs); real DNGs have a handful, and
/// the cap also stops offset loops in corrupt files.
const MAX_IFDS: usize = 64;
/// A directory with more entries than this is corrupt (DNGs have well under 100).
const MAX_ENTRIES: usize = 1024;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ByteOrder {
    Little,
    Big,
}

/// One tag of a directory, with its value bytes located (and already bounds-checked).
#[derive(Clone, Copy, Debug)]
pub struct Entry {
    pub tag: u16,
    pub typ: u16,
    pub count: usize,
    /// Byte range of the value inside the file.
    pub start: usize,
    pub len: usize,
}

#[derive(Clone, Debug, Default)]
pub struct Ifd {
    pub entries: Vec<Entry>,
    /// Where the directory starts in the file (how a pointer tag such as ExifIFD names it).
    pub offset: usize,
}

impl Ifd {
    pub fn get(&self, tag: u16) -> Option<&Entry> {
        self.entries.iter().find(|e| e.tag == tag)
    }
}

/// A parsed TIFF: byte order and every directory reachable from the header (IFD0 chain and
/// SubIFDs), in discovery order.
pub struct Tiff<'a> {
    pub bytes: &'a [u8],
    pub order: ByteOrder,
    pub ifds: Vec<Ifd>,
    pub name: &'a Path,
}

/// Bytes per value of a TIFF field type; `None` for a type TIFF does not define.
pub(crate) fn type_size(typ: u16) -> Option<usize> {
    Some(match typ {
        1 | 2 | 6 | 7 => 1,
        3 | 8 => 2,
        4 | 9 | 11 | 13 => 4,
        5 | 10 | 12 => 8,
        _ => return None,
    })
}

pub const TAG_SUB_IFDS: u16 = 330;
pub const TAG_EXIF_IFD: u16 = 34665;

impl<'a> Tiff<'a> {
    pub fn parse(bytes: &'a [u8], name: &'a Path) -> Result<Self> {
        let fail = |m: &str| Error::format(name, m.to_string());
        if bytes.len() < 8 {
            return Err(fail(
                "file is too short to be a DNG (fewer than 8 bytes); is it truncated?",
            ));
        }
        let order = match &bytes[0..4] {
            b"II*\0" => ByteOrder::Little,
            b"MM\0*" => ByteOrder::Big,
            _ => {
                return Err(fail(
                    "not a DNG: the file does not start with a TIFF header (II*\\0 or MM\\0*)",
                ))
            }
        };
        let mut tiff = Tiff {
            bytes,
            order,
            ifds: Vec::new(),
            name,
        };
        let first = tiff.u32_at(4)? as usize;
        // (offset, reached through a next-directory pointer)
        let mut queue: Vec<(usize, bool)> = vec![(first, true)];
        let mut seen: Vec<usize> = Vec::new();
        while let Some((off, chained)) = queue.pop() {
            if off == 0 {
                continue;
            }
            if seen.contains(&off) {
                // rawler follows next-directory pointers without a limit, so a chain that
                // loops would make it read the same directory until memory runs out.
                if chained {
                    return Err(fail("corrupt TIFF: the chain of image directories loops"));
                }
                continue;
            }
            if seen.len() >= MAX_IFDS {
                return Err(fail(
                    "corrupt TIFF: too many image directories (offset loop?)",
                ));
            }
            seen.push(off);
            let (ifd, next) = tiff.read_ifd(off)?;
            // SubIFDs are visited before the next IFD0-chain entry so the raw image of a
            // preview-first DNG is found in discovery order.
            // The EXIF directory too: we read nothing from it, but the decoders do, so its
            // entries are bounds-checked like the others.
            let mut subs: Vec<usize> = Vec::new();
            for tag in [TAG_SUB_IFDS, TAG_EXIF_IFD] {
                if let Some(e) = ifd.get(tag) {
                    // rawler parses every listed offset, repeats included: a list of
                    // thousands of copies of one directory would make it hold that many.
                    if e.count > MAX_IFDS {
                        return Err(fail(&format!(
                            "corrupt TIFF: a directory lists {} sub-directories",
                            e.count
                        )));
                    }
                    subs.extend(tiff.uints(e)?.into_iter().map(|v| v as usize));
                }
            }
            tiff.ifds.push(ifd);
            if next != 0 {
                queue.push((next, true));
            }
            for s in subs.into_iter().rev() {
                queue.push((s, false));
            }
        }
        Ok(tiff)
    }

    fn fail(&self, m: impl Into<String>) -> Error {
        Error::format(self.name, m)
    }

    fn slice(&self, start: usize, len: usize) -> Result<&'a [u8]> {
        let end = start
            .checked_add(len)
            .ok_or_else(|| self.fail("corrupt TIFF offset"))?;
        self.bytes.get(start..end).ok_or_else(|| {
            self.fail(format!(
                "file is truncated: needs bytes {start}..{end} but has {} bytes",
                self.bytes.len()
            ))
        })
    }

    pub fn u16_at(&self, at: usize) -> Result<u16> {
        let b = self.slice(at, 2)?;
        let b = [b[0], b[1]];
        Ok(match self.order {
            ByteOrder::Little => u16::from_le_bytes(b),
            ByteOrder::Big => u16::from_be_bytes(b),
        })
    }

    pub fn u32_at(&self, at: usize) -> Result<u32> {
        let b = self.slice(at, 4)?;
        let b = [b[0], b[1], b[2], b[3]];
        Ok(match self.order {
            ByteOrder::Little => u32::from_le_bytes(b),
            ByteOrder::Big => u32::from_be_bytes(b),
        })
    }

    fn read_ifd(&self, off: usize) -> Result<(Ifd, usize)> {
        let n = self.u16_at(off)? as usize;
        if n > MAX_ENTRIES {
            return Err(self.fail(format!(
                "corrupt TIFF: directory at offset {off} claims {n} entries"
            )));
        }
        let mut entries = Vec::with_capacity(n);
        for i in 0..n {
            let at = off + 2 + i * 12;
            let tag = self.u16_at(at)?;
            let typ = self.u16_at(at + 2)?;
            let count = self.u32_at(at + 4)? as usize;
            let Some(size) = type_size(typ) else {
                // Unknown types are legal TIFF (readers must skip them), but rawler reads
                // their `count` bytes into a buffer it allocates first: refuse a count that
                // no file this size can hold.
                if count > self.bytes.len() {
                    return Err(self.fail(format!(
                        "corrupt TIFF: tag {tag} of unknown type {typ} claims {count} bytes in a                          file of {}",
                        self.bytes.len()
                    )));
                }
                continue;
            };
            let len = count.checked_mul(size).ok_or_else(|| {
                self.fail(format!(
                    "corrupt TIFF: tag {tag} has an absurd count {count}"
                ))
            })?;
            let start = if len <= 4 {
                at + 8
            } else {
                self.u32_at(at + 8)? as usize
            };
            // Bounds-check now so every later read of this entry is a plain slice.
            self.slice(start, len).map_err(|_| {
                self.fail(format!(
                    "file is truncated or corrupt: tag {tag} points past the end of the file \
                     ({} bytes)",
                    self.bytes.len()
                ))
            })?;
            entries.push(Entry {
                tag,
                typ,
                count,
                start,
                len,
            });
        }
        let next = self.u32_at(off + 2 + n * 12)? as usize;
        Ok((
            Ifd {
                entries,
                offset: off,
            },
            next,
        ))
    }

    fn value_bytes(&self, e: &Entry) -> &'a [u8] {
        &self.bytes[e.start..e.start + e.len]
    }

    /// Integer values (BYTE, SHORT, LONG and their signed forms, IFD); error for other types.
    pub fn uints(&self, e: &Entry) -> Result<Vec<u64>> {
        let b = self.value_bytes(e);
        let r16 = |c: &[u8]| match self.order {
            ByteOrder::Little => u16::from_le_bytes([c[0], c[1]]),
            ByteOrder::Big => u16::from_be_bytes([c[0], c[1]]),
        };
        let r32 = |c: &[u8]| match self.order {
            ByteOrder::Little => u32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            ByteOrder::Big => u32::from_be_bytes([c[0], c[1], c[2], c[3]]),
        };
        Ok(match e.typ {
            1 | 7 => b.iter().map(|&v| v as u64).collect(),
            6 => b.iter().map(|&v| (v as i8).max(0) as u64).collect(),
            3 => b.chunks_exact(2).map(|c| r16(c) as u64).collect(),
            8 => b
                .chunks_exact(2)
                .map(|c| (r16(c) as i16).max(0) as u64)
                .collect(),
            4 | 13 => b.chunks_exact(4).map(|c| r32(c) as u64).collect(),
            9 => b
                .chunks_exact(4)
                .map(|c| (r32(c) as i32).max(0) as u64)
                .collect(),
            _ => {
                return Err(self.fail(format!(
                    "tag {} has type {} where an integer was expected",
                    e.tag, e.typ
                )))
            }
        })
    }

    /// Numeric values of any numeric type as f64 (rationals divided out; 0/0 reads as 0).
    pub fn reals(&self, e: &Entry) -> Result<Vec<f64>> {
        let b = self.value_bytes(e);
        let r32 = |c: &[u8]| match self.order {
            ByteOrder::Little => u32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            ByteOrder::Big => u32::from_be_bytes([c[0], c[1], c[2], c[3]]),
        };
        let ratio = |n: f64, d: f64| if d == 0.0 { 0.0 } else { n / d };
        Ok(match e.typ {
            5 => b
                .chunks_exact(8)
                .map(|c| ratio(r32(&c[0..4]) as f64, r32(&c[4..8]) as f64))
                .collect(),
            10 => b
                .chunks_exact(8)
                .map(|c| ratio(r32(&c[0..4]) as i32 as f64, r32(&c[4..8]) as i32 as f64))
                .collect(),
            11 => b
                .chunks_exact(4)
                .map(|c| f32::from_bits(r32(c)) as f64)
                .collect(),
            12 => b
                .chunks_exact(8)
                .map(|c| {
                    let v = match self.order {
                        ByteOrder::Little => u64::from_le_bytes(c.try_into().unwrap_or([0; 8])),
                        ByteOrder::Big => u64::from_be_bytes(c.try_into().unwrap_or([0; 8])),
                    };
                    f64::from_bits(v)
                })
                .collect(),
            8 | 9 => {
                // Signed integers keep their sign here (reals are used for levels/matrices).
                let b16 = |c: &[u8]| match self.order {
                    ByteOrder::Little => i16::from_le_bytes([c[0], c[1]]),
                    ByteOrder::Big => i16::from_be_bytes([c[0], c[1]]),
                };
                if e.typ == 8 {
                    b.chunks_exact(2).map(|c| b16(c) as f64).collect()
                } else {
                    b.chunks_exact(4).map(|c| r32(c) as i32 as f64).collect()
                }
            }
            _ => self.uints(e)?.into_iter().map(|v| v as f64).collect(),
        })
    }

    /// ASCII value up to the first NUL, lossily decoded.
    pub fn ascii(&self, e: &Entry) -> String {
        let b = self.value_bytes(e);
        let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
        String::from_utf8_lossy(&b[..end]).trim().to_string()
    }
}
