//! MMAP streaming on a capture node, single- or multi-planar: the driver's buffers mapped
//! once, lent to the graph as `LoanedBuffer`s and queued to the driver again when the graph
//! drops them (from whichever thread drops them: QBUF is safe to call concurrently with the
//! capture thread's DQBUF).
//!
//! A stream that stops delivering can be restarted in place (`restart`: STREAMOFF, every
//! buffer not lent queued again, STREAMON); buffers the graph still holds go back when it drops
//! them. A lock orders that against `give_back`, so no buffer is queued twice or lost.
//!
//! The ring outlives the stream if it must: when the device vanishes, buffers still in the
//! graph keep their mappings (the `Arc`) until they are dropped, and giving them back then is
//! a no-op.

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use v4l::device::Handle;

use super::ioctl::{self, BufferDesc, MAX_PLANES};
use crate::sources::buffer::{plane_payload, BufferRing, LoanedBuffer, Span, StreamFormat};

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
    /// Per buffer: lent to the graph (dequeued, not given back). Guarded by the lock so a
    /// restart and a give-back never both queue a buffer, and neither forgets one.
    lent: Mutex<Vec<bool>>,
}

// SAFETY: the raw pointers are mappings of driver memory that stay valid until `Drop`; the
// ring never writes through them, and a buffer's bytes are only read while it is dequeued
// (lent), when the driver does not write them (`BufferRing::plane`'s contract). Everything
// else is `Send + Sync` by itself.
unsafe impl Send for MmapRing {}
// SAFETY: as for `Send`: shared access only reads the mappings, and the mutable state is
// atomics and a mutex.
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
            lent: Mutex::new(vec![false; granted as usize]),
        };
        for i in 0..granted {
            let d = ioctl::query_buffer(fd, buf_type, i, ring.planes)?;
            let mut maps = Vec::with_capacity(d.planes);
            for &(offset, len, _, _) in &d.plane[..d.planes] {
                // SAFETY: mmap with a null hint creates a new mapping and touches no existing
                // memory; the offset and length are the driver's own for this plane, and the
                // result is checked against MAP_FAILED before use.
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

    /// Lends a buffer `dequeue` just returned to the graph, its payload where the driver says
    /// (each plane's `data_offset` and `bytesused`). A buffer whose numbers do not fit its
    /// planes, or hold less than a frame of the stream's format, is queued straight back and
    /// refused with what was wrong: a corrupt frame, not a read out of bounds.
    pub(crate) fn lend(self: &Arc<Self>, d: &BufferDesc) -> Result<LoanedBuffer, String> {
        let Some(mapped) = self.maps.get(d.index as usize) else {
            return Err(format!(
                "the driver returned buffer {}, not one of ours",
                d.index
            ));
        };
        let mut payload = [Span::default(); 2];
        let planes = d.planes.min(2).min(mapped.len());
        let checked = (0..planes)
            .try_for_each(|p| {
                let (_, len, bytesused, data_offset) = d.plane[p];
                // The mapping is what we read; a length beyond it would read past it.
                let len = len.min(u32::try_from(mapped[p].len).unwrap_or(u32::MAX));
                payload[p] = plane_payload(len, bytesused, data_offset)
                    .map_err(|e| format!("plane {p}: {e}"))?;
                Ok(())
            })
            .and_then(|()| self.format.check_payload(&payload));
        if let Err(e) = checked {
            self.requeue(d.index);
            return Err(e);
        }
        self.set_lent(d.index, true);
        let ring: Arc<dyn BufferRing> = self.clone();
        // SAFETY: `d` came from DQBUF, so the driver has let go of the buffer, and it is marked
        // lent: it is queued again only by the loan's `give_back`.
        Ok(unsafe { LoanedBuffer::new(ring, d.index, payload) })
    }

    /// Queues a dequeued buffer straight back (a frame the source throws away). Only for a
    /// buffer `dequeue` returned and that was not lent: queuing a lent one would let the driver
    /// write memory the graph is reading.
    pub(crate) fn requeue(&self, index: u32) {
        self.give_back(index);
    }

    fn set_lent(&self, index: u32, lent: bool) {
        let mut l = self.lent.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(x) = l.get_mut(index as usize) {
            *x = lent;
        }
    }

    /// Restarts a stream that stopped delivering: STREAMOFF (the driver lets go of every
    /// buffer), every buffer not lent queued again, STREAMON. The driver's numbering starts
    /// again at 0 afterwards, as after any STREAMON.
    pub fn restart(&self) -> io::Result<()> {
        let fd = self.handle.fd();
        let lent = self.lent.lock().unwrap_or_else(|p| p.into_inner());
        // Give-backs wait on the lock meanwhile, then queue their buffer into the new stream.
        self.streaming.store(false, Ordering::Release);
        ioctl::stream_off(fd, self.buf_type)?;
        for (i, &l) in lent.iter().enumerate() {
            if !l {
                ioctl::queue_buffer(fd, self.buf_type, i as u32, self.planes)?;
            }
        }
        ioctl::stream_on(fd, self.buf_type)?;
        self.streaming.store(true, Ordering::Release);
        Ok(())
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

    unsafe fn plane(&self, index: u32, plane: usize) -> &[u8] {
        match self.maps.get(index as usize).and_then(|b| b.get(plane)) {
            // SAFETY: `m` is a live mapping of `m.len` bytes until the ring drops, which the
            // returned borrow of `self` outlasts not; the caller guarantees the driver does not
            // write the buffer meanwhile (this function's contract).
            Some(m) => unsafe { std::slice::from_raw_parts(m.ptr, m.len) },
            None => &[],
        }
    }

    fn give_back(&self, index: u32) {
        let mut lent = self.lent.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(l) = lent.get_mut(index as usize) {
            *l = false;
        }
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
                // SAFETY: each mapping was made by `start` with this length, and no loan can
                // read it any more: every loan holds an `Arc` of the ring, which is dropping.
                unsafe {
                    libc::munmap(m.ptr as *mut libc::c_void, m.len);
                }
            }
        }
        // Free the driver's buffers so the node can be configured again.
        let _ = ioctl::request_buffers(self.handle.fd(), self.buf_type, 0);
    }
}
