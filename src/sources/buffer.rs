//! A capture buffer lent to the graph. The driver (or any ring of buffers) fills a buffer, the
//! source hands it to the graph as a [`LoanedBuffer`], the develop stage reads its pixels in
//! place, and dropping it gives it back to the ring, which queues it to the driver again. So a
//! live frame is never copied between the driver and the ISP, and nothing is allocated per
//! frame (the ring's `Arc` is cloned, not made).
//!
//! Reading a buffer the driver may be writing is a data race the type system cannot see, so the
//! calls that make such a read possible (`BufferRing::plane`, `LoanedBuffer::new`) are `unsafe`
//! and say what their caller must hold; a `LoanedBuffer` once made is safe to read.

use std::sync::Arc;

use crossbeam::queue::ArrayQueue;

use crate::frame::{
    Packing, RawImage, RawMeta, SampleLayout, Samples, VideoFormat, VideoImage, YcbcrEncoding,
};

/// What every buffer of a stream holds, fixed when the stream starts.
#[derive(Clone, Debug, PartialEq)]
pub enum StreamFormat {
    /// RAW sensor samples (Bayer or mono).
    Raw {
        width: usize,
        height: usize,
        layout: SampleLayout,
        packing: Packing,
        /// Bytes from one row to the next (`bytesperline`).
        stride: usize,
        meta: RawMeta,
    },
    /// Developed pixels (YUV, RGB, MJPEG).
    Video {
        format: VideoFormat,
        width: usize,
        height: usize,
        /// Row strides of plane 0 and plane 1 (NV12's CbCr), in bytes.
        strides: [usize; 2],
        /// NV12 in one buffer: where the CbCr plane starts.
        chroma_offset: Option<usize>,
        encoding: YcbcrEncoding,
    },
}

impl StreamFormat {
    pub fn size(&self) -> (usize, usize) {
        match *self {
            Self::Raw { width, height, .. } | Self::Video { width, height, .. } => (width, height),
        }
    }

    /// Bytes each plane's payload must hold for a whole frame of this format (0: a plane the
    /// format does not use, or MJPEG, whose size varies and whose decoder checks it).
    pub fn min_payload(&self) -> [usize; 2] {
        // Rows `rows` apart by `stride`, the last one `last` bytes long.
        let rows = |n: usize, stride: usize, last: usize| {
            n.checked_sub(1)
                .and_then(|r| r.checked_mul(stride))
                .and_then(|b| b.checked_add(last))
                .unwrap_or(if n == 0 { 0 } else { usize::MAX })
        };
        match *self {
            Self::Raw {
                width,
                height,
                layout,
                packing,
                stride,
                ..
            } => [
                rows(
                    height,
                    stride,
                    packing.row_bytes(width * layout.samples_per_pixel()),
                ),
                0,
            ],
            Self::Video {
                format,
                width,
                height,
                strides,
                chroma_offset,
                ..
            } => {
                let chroma = rows(height.div_ceil(2), strides[1], width.div_ceil(2) * 2);
                match (format, chroma_offset) {
                    (VideoFormat::Yuyv | VideoFormat::Uyvy, _) => {
                        [rows(height, strides[0], width.div_ceil(2) * 4), 0]
                    }
                    (VideoFormat::Rgb24, _) => [rows(height, strides[0], width * 3), 0],
                    (VideoFormat::Nv12, Some(off)) => [off.saturating_add(chroma), 0],
                    (VideoFormat::Nv12, None) => [rows(height, strides[0], width), chroma],
                    (VideoFormat::Mjpeg, _) => [0, 0],
                }
            }
        }
    }

    /// Whether payloads at `payload` (per plane) hold a whole frame; what is short if not.
    pub fn check_payload(&self, payload: &[Span; 2]) -> Result<(), String> {
        for (p, (need, have)) in self.min_payload().iter().zip(payload).enumerate() {
            if have.len < *need {
                return Err(format!(
                    "plane {p} holds {} bytes, a {}x{} frame needs {need}",
                    have.len,
                    self.size().0,
                    self.size().1
                ));
            }
        }
        Ok(())
    }
}

/// A set of buffers frames arrive in.
pub trait BufferRing: Send + Sync {
    fn format(&self) -> &StreamFormat;
    /// Plane `plane` of buffer `index`, all of its mapped bytes.
    ///
    /// # Safety
    /// Buffer `index` must be out of the driver's hands (dequeued and not queued again) for as
    /// long as the slice lives: a driver writing it while it is read is a data race.
    unsafe fn plane(&self, index: u32, plane: usize) -> &[u8];
    /// Buffer `index` is free again.
    fn give_back(&self, index: u32);
}

/// Where a plane's payload lies in its mapping: `start` bytes in, `len` bytes long.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Span {
    pub start: usize,
    pub len: usize,
}

/// The payload of one plane as V4L2 describes it: `bytesused` counts from the start of the
/// plane and includes `data_offset` bytes before the payload (a header some drivers put there),
/// so the payload is `bytesused - data_offset` bytes at `data_offset`. A `bytesused` of 0 is
/// what some drivers report for fixed-size formats: the whole plane then. Refused (with what
/// was wrong) when the numbers do not fit inside the plane's `length`.
pub fn plane_payload(length: u32, bytesused: u32, data_offset: u32) -> Result<Span, String> {
    let used = if bytesused == 0 { length } else { bytesused };
    if used > length {
        return Err(format!(
            "the driver says it filled {used} bytes of a {length}-byte plane"
        ));
    }
    if data_offset > used {
        return Err(format!(
            "the payload starts at byte {data_offset}, past the {used} bytes filled"
        ));
    }
    Ok(Span {
        start: data_offset as usize,
        len: (used - data_offset) as usize,
    })
}

/// A filled buffer lent to the graph; dropping it gives it back.
pub struct LoanedBuffer {
    ring: Arc<dyn BufferRing>,
    index: u32,
    /// Where the driver's payload is, per plane.
    payload: [Span; 2],
}

impl LoanedBuffer {
    /// Lends buffer `index` of `ring`, whose payload is at `payload` in each plane (clamped to
    /// the mapping when read).
    ///
    /// # Safety
    /// Buffer `index` must be out of the driver's hands until the loan is dropped (then
    /// `give_back` returns it), as [`BufferRing::plane`] requires, and lent once at a time.
    pub unsafe fn new(ring: Arc<dyn BufferRing>, index: u32, payload: [Span; 2]) -> Self {
        Self {
            ring,
            index,
            payload,
        }
    }

    pub fn format(&self) -> &StreamFormat {
        self.ring.format()
    }

    pub fn index(&self) -> u32 {
        self.index
    }

    /// The payload bytes of plane `p` (empty for a plane the buffer does not have).
    pub fn bytes(&self, p: usize) -> &[u8] {
        // SAFETY: the buffer is lent to us until `self` drops (`new`'s contract), so the driver
        // does not write it while the slice, which borrows `self`, lives.
        let all = unsafe { self.ring.plane(self.index, p) };
        let Some(span) = self.payload.get(p) else {
            return &[];
        };
        let start = span.start.min(all.len());
        let end = start.saturating_add(span.len).min(all.len());
        &all[start..end]
    }

    /// The RAW view of the buffer, for RAW streams. Unpacked 16-bit samples in an aligned
    /// buffer are read as `u16` directly (the replay path's speed); others are unpacked row by
    /// row as the ISP reads them. The view is not checked: the ISP's `check` does that.
    pub fn raw_image(&self) -> Option<RawImage<'_>> {
        let StreamFormat::Raw {
            width,
            height,
            layout,
            packing,
            stride,
            ref meta,
        } = *self.format()
        else {
            return None;
        };
        let data = self.bytes(0);
        let samples = match packing {
            // MSB-aligned words go through the unpacking path, which shifts them down.
            Packing::U16Le if cfg!(target_endian = "little") && stride % 2 == 0 => {
                // SAFETY: every bit pattern is a valid u16, and the split keeps alignment.
                let (head, words, _) = unsafe { data.align_to::<u16>() };
                if head.is_empty() {
                    Samples::U16 {
                        data: words,
                        stride: stride / 2,
                    }
                } else {
                    Samples::Packed {
                        data,
                        stride,
                        packing,
                    }
                }
            }
            _ => Samples::Packed {
                data,
                stride,
                packing,
            },
        };
        Some(RawImage {
            width,
            height,
            layout,
            samples,
            meta,
        })
    }

    /// The developed view of the buffer, for YUV/RGB/MJPEG streams.
    pub fn video_image(&self) -> Option<VideoImage<'_>> {
        let StreamFormat::Video {
            format,
            width,
            height,
            strides,
            chroma_offset,
            encoding,
        } = *self.format()
        else {
            return None;
        };
        let (plane0, plane1) = match (format, chroma_offset) {
            (VideoFormat::Nv12, Some(off)) => {
                let all = self.bytes(0);
                let off = off.min(all.len());
                (&all[..off], &all[off..])
            }
            (VideoFormat::Nv12, None) => (self.bytes(0), self.bytes(1)),
            _ => (self.bytes(0), &[][..]),
        };
        Some(VideoImage {
            format,
            width,
            height,
            plane0,
            stride0: strides[0],
            plane1,
            stride1: strides[1],
            encoding,
        })
    }
}

impl Drop for LoanedBuffer {
    fn drop(&mut self) {
        self.ring.give_back(self.index);
    }
}

/// Buffers in memory with a free list: a camera without a driver, for tests and benchmarks
/// of the live path (drop-oldest, buffers given back, no allocation per frame).
pub struct MemoryRing {
    format: StreamFormat,
    buffers: Vec<Box<[u8]>>,
    free: ArrayQueue<u32>,
}

impl MemoryRing {
    /// `count` buffers of `len` bytes, filled by `fill(index, bytes)` once.
    pub fn new(
        format: StreamFormat,
        count: usize,
        len: usize,
        mut fill: impl FnMut(usize, &mut [u8]),
    ) -> Arc<Self> {
        let buffers: Vec<Box<[u8]>> = (0..count)
            .map(|i| {
                let mut b = vec![0u8; len].into_boxed_slice();
                fill(i, &mut b);
                b
            })
            .collect();
        let free = ArrayQueue::new(count.max(1));
        for i in 0..count {
            let _ = free.push(i as u32);
        }
        Arc::new(Self {
            format,
            buffers,
            free,
        })
    }

    /// A free buffer, lent out whole, if any is free.
    pub fn lend(self: &Arc<Self>) -> Option<LoanedBuffer> {
        let i = self.free.pop()?;
        let len = self.buffers[i as usize].len();
        let ring: Arc<dyn BufferRing> = self.clone();
        let whole = Span { start: 0, len };
        // SAFETY: nothing writes a memory ring's buffers after `new`, and `i` came off the
        // free list, so no other loan of it exists.
        Some(unsafe { LoanedBuffer::new(ring, i, [whole, Span::default()]) })
    }

    /// Buffers not lent out.
    pub fn free(&self) -> usize {
        self.free.len()
    }
}

impl BufferRing for MemoryRing {
    fn format(&self) -> &StreamFormat {
        &self.format
    }

    unsafe fn plane(&self, index: u32, plane: usize) -> &[u8] {
        match (plane, self.buffers.get(index as usize)) {
            (0, Some(b)) => b,
            _ => &[],
        }
    }

    fn give_back(&self, index: u32) {
        let _ = self.free.push(index);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One multi-planar-style buffer: a driver header of `header` bytes, then the payload.
    struct FakeRing {
        format: StreamFormat,
        bytes: Vec<u8>,
    }

    impl BufferRing for FakeRing {
        fn format(&self) -> &StreamFormat {
            &self.format
        }
        unsafe fn plane(&self, index: u32, plane: usize) -> &[u8] {
            match (index, plane) {
                (0, 0) => &self.bytes,
                _ => &[],
            }
        }
        fn give_back(&self, _: u32) {}
    }

    fn raw_format(width: usize, height: usize, packing: Packing) -> StreamFormat {
        StreamFormat::Raw {
            width,
            height,
            layout: SampleLayout::Mono,
            packing,
            stride: packing.row_bytes(width),
            meta: RawMeta::new("fake", 10),
        }
    }

    #[test]
    fn bytesused_counts_from_the_plane_start_and_the_payload_starts_at_data_offset() {
        assert_eq!(plane_payload(100, 80, 16), Ok(Span { start: 16, len: 64 }));
        // bytesused 0: the whole plane.
        assert_eq!(plane_payload(100, 0, 4), Ok(Span { start: 4, len: 96 }));
        assert_eq!(
            plane_payload(100, 100, 100),
            Ok(Span { start: 100, len: 0 })
        );
        let e = plane_payload(100, 120, 0).unwrap_err();
        assert!(e.contains("120 bytes of a 100-byte plane"), "{e}");
        let e = plane_payload(100, 50, 60).unwrap_err();
        assert!(e.contains("starts at byte 60"), "{e}");
    }

    #[test]
    fn a_buffer_with_a_header_is_read_from_its_data_offset() {
        let (w, h, header) = (4usize, 2usize, 16usize);
        let mut bytes = vec![0xEE; header];
        let samples: Vec<u16> = (0..(w * h) as u16).map(|v| v * 100 + 1).collect();
        bytes.extend(samples.iter().flat_map(|v| v.to_le_bytes()));
        // Room the driver did not fill after the payload.
        bytes.extend([0xAA; 8]);
        let format = raw_format(w, h, Packing::U16Le);
        let length = bytes.len() as u32;
        let used = (header + 2 * w * h) as u32;
        let ring: Arc<dyn BufferRing> = Arc::new(FakeRing {
            format: format.clone(),
            bytes,
        });
        let span = plane_payload(length, used, header as u32).unwrap();
        let payload = [span, Span::default()];
        assert_eq!(format.check_payload(&payload), Ok(()));
        // SAFETY: nothing writes the fake ring.
        let b = unsafe { LoanedBuffer::new(ring, 0, payload) };
        assert_eq!(b.bytes(0).len(), 2 * w * h);
        let img = b.raw_image().unwrap();
        img.check().unwrap();
        let mut row = vec![0u16; w];
        for y in 0..h {
            img.row_into(y, &mut row);
            assert_eq!(row, samples[y * w..(y + 1) * w], "row {y}");
        }
    }

    #[test]
    fn a_payload_too_short_for_the_format_is_refused() {
        let format = raw_format(4, 2, Packing::U16Le);
        let short = [Span { start: 16, len: 15 }, Span::default()];
        let e = format.check_payload(&short).unwrap_err();
        assert!(
            e.contains("holds 15 bytes") && e.contains("needs 16"),
            "{e}"
        );
        let nv12 = StreamFormat::Video {
            format: VideoFormat::Nv12,
            width: 4,
            height: 2,
            strides: [4, 4],
            chroma_offset: None,
            encoding: YcbcrEncoding::default(),
        };
        assert_eq!(nv12.min_payload(), [8, 4]);
        let e = nv12
            .check_payload(&[Span { start: 0, len: 8 }, Span { start: 0, len: 3 }])
            .unwrap_err();
        assert!(e.starts_with("plane 1"), "{e}");
    }
}
