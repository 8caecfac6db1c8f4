//! A queue between two stage threads: a bounded lock-free ring (`ArrayQueue`) plus thread
//! parking for the waits. Unlike a channel, waiting here never allocates (a channel's first
//! blocking wait on a thread registers a waker), so the graph's steady state stays free of
//! allocation whatever order the stages first block in. Each side parks with a short timeout as
//! well, so a wake-up that races a registration costs at most that timeout.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;
use std::thread::Thread;
use std::time::Duration;

use crossbeam::queue::ArrayQueue;

/// The longest a side sleeps without being woken before it looks again.
const PARK: Duration = Duration::from_millis(2);

pub struct Link<T> {
    queue: ArrayQueue<T>,
    consumer: OnceLock<Thread>,
    producer: OnceLock<Thread>,
    closed: AtomicBool,
}

impl<T> Link<T> {
    pub fn new(capacity: usize) -> Self {
        Self {
            queue: ArrayQueue::new(capacity.max(1)),
            consumer: OnceLock::new(),
            producer: OnceLock::new(),
            closed: AtomicBool::new(false),
        }
    }

    /// Messages waiting.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// The calling thread is the one that sends (call once, before sending).
    pub fn register_producer(&self) {
        let _ = self.producer.set(std::thread::current());
    }

    /// The calling thread is the one that receives (call once, before receiving).
    pub fn register_consumer(&self) {
        let _ = self.consumer.set(std::thread::current());
    }

    fn wake(side: &OnceLock<Thread>) {
        if let Some(t) = side.get() {
            t.unpark();
        }
    }

    /// Sends, waiting while the queue is full; false when `stop` was set or the other side
    /// closed.
    pub fn send(&self, mut msg: T, stop: &AtomicBool) -> bool {
        loop {
            match self.queue.push(msg) {
                Ok(()) => {
                    Self::wake(&self.consumer);
                    return true;
                }
                Err(m) => {
                    if stop.load(Ordering::Relaxed) || self.closed.load(Ordering::Acquire) {
                        return false;
                    }
                    msg = m;
                    std::thread::park_timeout(PARK);
                }
            }
        }
    }

    /// Sends without waiting; when full, the oldest message makes room and is returned (what a
    /// live camera does when the graph falls behind).
    pub fn send_dropping_oldest(&self, msg: T) -> Option<T> {
        let old = self.queue.force_push(msg);
        Self::wake(&self.consumer);
        old
    }

    /// Receives, waiting while the queue is empty. None once the producer has closed and the
    /// queue is drained, or when `stop` is set and nothing is queued.
    pub fn recv(&self, stop: &AtomicBool) -> Option<T> {
        self.recv_idle(stop, &mut || {})
    }

    /// `recv` that calls `idle` each time it wakes with nothing to take (every `PARK` at
    /// most), so the waiting thread can do housekeeping while frames are slow to come.
    pub fn recv_idle(&self, stop: &AtomicBool, idle: &mut dyn FnMut()) -> Option<T> {
        let mut first = true;
        loop {
            if let Some(m) = self.queue.pop() {
                Self::wake(&self.producer);
                return Some(m);
            }
            if self.closed.load(Ordering::Acquire) {
                // A message pushed just before the close is still there.
                return self.queue.pop();
            }
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            if !first {
                idle();
            }
            first = false;
            std::thread::park_timeout(PARK);
        }
    }

    /// No more messages will come (the producer is done), or none will be taken (the
    /// consumer is done): either way the other side stops waiting.
    pub fn close(&self) {
        self.closed.store(true, Ordering::Release);
        Self::wake(&self.consumer);
        Self::wake(&self.producer);
    }
}

/// Closes a link when dropped, so every way out of a stage thread closes its links.
pub struct CloseOnDrop<'a, T>(pub &'a Link<T>);

impl<T> Drop for CloseOnDrop<'_, T> {
    fn drop(&mut self) {
        self.0.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn passes_everything_in_order_then_ends() {
        let link = Arc::new(Link::new(2));
        let stop = Arc::new(AtomicBool::new(false));
        let (l2, s2) = (Arc::clone(&link), Arc::clone(&stop));
        let producer = std::thread::spawn(move || {
            l2.register_producer();
            let _close = CloseOnDrop(&*l2);
            for i in 0..1000u32 {
                assert!(l2.send(i, &s2));
            }
        });
        link.register_consumer();
        let mut got = Vec::new();
        while let Some(v) = link.recv(&stop) {
            got.push(v);
        }
        producer.join().unwrap();
        assert_eq!(got, (0..1000).collect::<Vec<_>>());
    }

    #[test]
    fn dropping_oldest_keeps_the_newest() {
        let link = Link::new(2);
        assert!(link.send_dropping_oldest(1).is_none());
        assert!(link.send_dropping_oldest(2).is_none());
        assert_eq!(link.send_dropping_oldest(3), Some(1));
        link.close();
        let stop = AtomicBool::new(false);
        assert_eq!(link.recv(&stop), Some(2));
        assert_eq!(link.recv(&stop), Some(3));
        assert_eq!(link.recv(&stop), None);
    }

    #[test]
    fn waiting_receiver_idles_until_a_message_comes() {
        let link = Arc::new(Link::new(1));
        let stop = AtomicBool::new(false);
        link.register_consumer();
        let l2 = Arc::clone(&link);
        let sender = std::thread::spawn(move || {
            l2.register_producer();
            std::thread::sleep(Duration::from_millis(200));
            assert!(l2.send(7u32, &AtomicBool::new(false)));
        });
        let mut idles = 0;
        assert_eq!(link.recv_idle(&stop, &mut || idles += 1), Some(7));
        sender.join().unwrap();
        // 200 ms of waiting, waking every 2 ms at most: idled, and more than once.
        assert!(idles >= 2, "idled {idles} times");
    }

    #[test]
    fn stop_ends_a_blocked_send() {
        let link = Link::new(1);
        let stop = AtomicBool::new(false);
        assert!(link.send(1, &stop));
        stop.store(true, Ordering::Relaxed);
        assert!(!link.send(2, &stop));
    }
}
