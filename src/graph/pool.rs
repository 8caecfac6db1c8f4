//! Buffer pools: every frame-sized buffer is allocated when the graph starts and cycles between
//! stages; a buffer goes back to its pool when the last stage drops it. This is what keeps the
//! steady state free of allocation (checked by `tests/no_alloc.rs`).

use std::ops::{Deref, DerefMut};
use std::sync::Arc;

use crossbeam::queue::ArrayQueue;

/// A fixed set of buffers. Taking one blocks (spins, then parks briefly) while all are in use,
/// which is the backpressure a stage feels when the stages after it are slower.
pub struct Pool<T: Send> {
    free: Arc<ArrayQueue<T>>,
    capacity: usize,
}

impl<T: Send> Clone for Pool<T> {
    fn clone(&self) -> Self {
        Self {
            free: Arc::clone(&self.free),
            capacity: self.capacity,
        }
    }
}

impl<T: Send> Pool<T> {
    /// A pool of `count` buffers made by `make`.
    pub fn new(count: usize, mut make: impl FnMut() -> T) -> Self {
        let count = count.max(1);
        let free = ArrayQueue::new(count);
        for _ in 0..count {
            // Cannot fail: the queue holds exactly `count`.
            let _ = free.push(make());
        }
        Self {
            free: Arc::new(free),
            capacity: count,
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Buffers not in use right now.
    pub fn available(&self) -> usize {
        self.free.len()
    }

    /// A buffer, if one is free.
    pub fn try_take(&self) -> Option<Pooled<T>> {
        self.free.pop().map(|item| Pooled {
            item: Some(item),
            home: Arc::clone(&self.free),
        })
    }

    /// A buffer, waiting until one is free or `stop` says to give up.
    pub fn take(&self, stop: &dyn Fn() -> bool) -> Option<Pooled<T>> {
        let backoff = crossbeam::utils::Backoff::new();
        loop {
            if let Some(p) = self.try_take() {
                return Some(p);
            }
            if stop() {
                return None;
            }
            if backoff.is_completed() {
                std::thread::sleep(std::time::Duration::from_micros(200));
            } else {
                backoff.snooze();
            }
        }
    }
}

/// A buffer on loan from a pool; it goes home when dropped.
pub struct Pooled<T: Send> {
    item: Option<T>,
    home: Arc<ArrayQueue<T>>,
}

impl<T: Send> Deref for Pooled<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.item.as_ref().expect("present until drop")
    }
}

impl<T: Send> DerefMut for Pooled<T> {
    fn deref_mut(&mut self) -> &mut T {
        self.item.as_mut().expect("present until drop")
    }
}

impl<T: Send> Drop for Pooled<T> {
    fn drop(&mut self) {
        if let Some(item) = self.item.take() {
            // The queue has room for every buffer the pool made, so this cannot fail.
            let _ = self.home.push(item);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_come_home() {
        let pool = Pool::new(2, || vec![0u8; 4]);
        let a = pool.try_take().unwrap();
        let _b = pool.try_take().unwrap();
        assert!(pool.try_take().is_none());
        drop(a);
        assert_eq!(pool.available(), 1);
        let c = pool.take(&|| false).unwrap();
        assert_eq!(c.len(), 4);
        assert!(pool.take(&|| true).is_none());
    }
}
