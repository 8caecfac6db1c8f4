//! A capture buffer lent to the graph. The driver (or any ring of buffers) fills a buffer, the
//! source hands it to the graph as a [`LoanedBuffer`], the develop stage reads its pixels in
//! place, and dropping it gives it back to the ring, which queues it to the driver again. So a
//! live frame is never copied between the driver and the ISP, and nothing is allocated per
//! frame (the ring's `Arc` is cloned, not made).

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
}

/// A set of buffers frames arrive in.
pub trait BufferRing: Send + Sync {
    fn format(&self) -> &StreamFormat;
    /// Plane `plane` of buffer `index`, all of its mapped bytes. Only called while the buffer
    /// is lent out (the driver does not write to it then).
    fn plane(&self, index: u32, plane: usize) -> &[u8];
    /// Buffer `index` is free again.
    fn give_back(&self, index: u32);
}

/// A filled buffer lent to the graph; dropping it gives it back.
pub struct LoanedBuffer {
    ring: Arc<dyn BufferRing>,
    index: u32,
    /// Bytes the driver filled, per plane.
    used: [usize; 2],
}

impl LoanedBuffer {
    /// Lends buffer `index` of `ring`, of which the driver filled `used` bytes per plane.
    pub fn new(ring: Arc<dyn BufferRing>, index: u32, used: [usize; 2]) -> Self {
        Self { ring, index, used }
    }

    pub fn format(&self) -> &StreamFormat {
        self.ring.format()
    }

    pub fn index(&self) -> u32 {
        self.index
    }

    /// The filled bytes of plane `p`.
    pub fn bytes(&self, p: usize) -> &[u8] {
        let all = self.ring.plane(self.index, p);
        &all[..self.used[p].min(all.len())]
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
        Some(LoanedBuffer::new(ring, i, [len, 0]))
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

    fn plane(&self, index: u32, plane: usize) -> &[u8] {
        match plane {
            0 => &self.buffers[index as usize],
            _ => &[],
        }
    }

    fn give_back(&self, index: u32) {
        let _ = self.free.push(index);
    }
}
