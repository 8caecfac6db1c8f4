//! MMAP streaming on a capture node, single- or multi-planar: the driver's buffers mapped
//! once, lent to the graph as `LoanedBuffer`s and queued to the driver again when the graph
//! drops them (from whichever thread drops them: QBUF is safe to call concurrently with the
//! capture thread's DQBUF).
//!
//! The ring outlives the stream if it must: when the device vanishes, buffers still in the
//! graph keep their mappings (the `Arc`) until they are dropped, and giving them back then is
//! a no-op.

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use v4l::device::Handle;

use super::ioctl::{self, BufferDesc, MAX_PLANES};
use crate::sources::buffer::{BufferRing, LoanedBuffer, StreamFormat};

struct Mapping {
    ptr: *mut u8,
    len: usize,
}

/// The mapped buffers of one stream.
pub struct MmapRing {
    handle: Arc<Handle>,
    buf_type: u32,
    planes: usize,
    format: StreamFormat,
    /// buffers[i][p]: plane p of buffer i.
    maps: Vec<Vec<Mapping>>,
    streaming: AtomicBool,
}

// SAFETY: the mappings are plain memory shared with the driver; a buffer's bytes are only
// read while it is dequeued (lent), when the driver does not write them.
unsafe impl Send for MmapRing {}
unsafe impl Sync for MmapRing {}

impl MmapRing {
    /// Requests `count` buffers, maps them, queues them all and starts streaming.
    pub fn start(
        handle: Arc<Handle>,
        buf_type: u32,
        planes: usize,
        count: u32,
        format: StreamFormat,
    ) -> io::Result<Arc<Self>> {
        let fd = handle.fd();
        let granted = ioctl::request_buffers(fd, buf_type, count)?;
        if granted == 0 {
            return Err(io::Error::other("the driver granted no capture buffers"));
        }
        let mut ring = MmapRing {
            handle,
            buf_type,
            planes: planes.clamp(1, MAX_PLANES),
            format,
            maps: Vec::with_capacity(granted as usize),
            streaming: AtomicBool::new(false),
        };
        for i in 0..granted {
            let d = ioctl::query_buffer(fd, buf_type, i, ring.planes)?;
            let mut maps = Vec::with_capacity(d.planes);
            for &(offset, len, _, _) in &d.plane[..d.planes] {
                // SAFETY: a shared read-only mapping of the driver's buffer at its offset.
                let ptr = unsafe {
                    libc::mmap(
                        std::ptr::null_mut(),
                        len as usize,
                        libc::PROT_READ,
                        libc::MAP_SHARED,
                        fd,
                        offset as libc::off_t,
                    )
                };
                if ptr == libc::MAP_FAILED {
                    return Err(io::Error::last_os_error());
                }
                maps.push(Mapping {
                    ptr: ptr as *mut u8,
                    len: len as usize,
                });
            }
            ring.maps.push(maps);
        }
        for i in 0..granted {
            ioctl::queue_buffer(fd, buf_type, i, ring.planes)?;
        }
        ioctl::stream_on(fd, buf_type)?;
        ring.streaming.store(true, Ordering::Release);
        Ok(Arc::new(ring))
    }

    pub fn buffers(&self) -> usize {
        self.maps.len()
    }

    pub fn fd(&self) -> i32 {
        self.handle.fd()
    }

    /// The next filled buffer, if one is ready (the fd is non-blocking; poll first).
    pub fn dequeue(&self) -> io::Result<Option<BufferDesc>> {
        ioctl::dequeue_buffer(self.handle.fd(), self.buf_type, self.planes)
    }

    /// Lends a dequeued buffer to the graph.
    pub fn lend(self: &Arc<Self>, d: &BufferDesc) -> LoanedBuffer {
        let mut used = [0usize; 2];
        for (p, u) in used.iter_mut().enumerate().take(d.planes.min(2)) {
            let (_, len, bytesused, _) = d.plane[p];
            // Some drivers leave bytesused 0 for fixed-size formats: the whole plane then.
            *u = if bytesused == 0 { len } else { bytesused } as usize;
        }
        let ring: Arc<dyn BufferRing> = self.clone();
        LoanedBuffer::new(ring, d.index, used)
    }

    /// Queues a buffer straight back (a frame the source throws away).
    pub fn requeue(&self, index: u32) {
        self.give_back(index);
    }

    /// Stops the stream; buffers still lent are not queued again.
    pub fn stop(&self) {
        if self.streaming.swap(false, Ordering::AcqRel) {
            let _ = ioctl::stream_off(self.handle.fd(), self.buf_type);
        }
    }
}

impl BufferRing for MmapRing {
    fn format(&self) -> &StreamFormat {
        &self.format
    }

    fn plane(&self, index: u32, plane: usize) -> &[u8] {
        match self.maps.get(index as usize).and_then(|b| b.get(plane)) {
            // SAFETY: mapped for the ring's lifetime; see the impl's Send/Sync note.
            Some(m) => unsafe { std::slice::from_raw_parts(m.ptr, m.len) },
            None => &[],
        }
    }

    fn give_back(&self, index: u32) {
        if self.streaming.load(Ordering::Acquire) {
            // A failure here means the device is going away; the capture thread sees it on
            // its next dequeue and reports it once.
            let _ = ioctl::queue_buffer(self.handle.fd(), self.buf_type, index, self.planes);
        }
    }
}

impl Drop for MmapRing {
    fn drop(&mut self) {
        self.stop();
        for b in &self.maps {
            for m in b {
                // SAFETY: each mapping was made by `start` with this length.
                unsafe {
                    libc::munmap(m.ptr as *mut libc::c_void, m.len);
                }
            }
        }
        // Free the driver's buffers so the node can be configured again.
        let _ = ioctl::request_buffers(self.handle.fd(), self.buf_type, 0);
    }
}
