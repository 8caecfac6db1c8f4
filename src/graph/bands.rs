//! Row-band parallelism for heavy stages: a frame's output rows are split into bands and each
//! band runs on a persistent worker. Workers are started once; a call hands them jobs through a
//! bounded lock-free queue and waits for their completions, so running a frame allocates nothing.
//!
//! The kernels are pure over rows, so the bytes a frame gets do not depend on how it was split:
//! replay stays deterministic whatever the thread count.

use std::ops::Range;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use crossbeam::channel::{bounded, Receiver, Sender, TryRecvError};

/// Most bands one call may split into.
pub const MAX_BANDS: usize = 64;

/// One band of one call. Raw pointers because the job crosses threads while the caller's stack
/// frame owns what they point to; `run_bands` does not return before every job has reported done.
struct Job {
    run: unsafe fn(*const (), usize) -> bool,
    ctx: *const (),
    band: usize,
    done: *const Done,
}

/// Completion of one call's bands. The caller parks until `remaining` reaches zero; workers
/// unpark it. Parking allocates nothing, unlike a channel's first blocking receive.
struct Done {
    remaining: AtomicUsize,
    failed: AtomicBool,
    waiter: std::thread::Thread,
}

// SAFETY: the pointers refer to data the calling thread keeps alive and does not touch until all
// jobs of the call have signalled completion; what they point to is `Sync` (see `run_bands`).
unsafe impl Send for Job {}

impl Job {
    fn execute(self) {
        // SAFETY: see `Job`; `run` is the trampoline for the `ctx` type it was made with.
        let ok = unsafe { (self.run)(self.ctx, self.band) };
        self.finish(ok);
    }

    fn finish(self, ok: bool) {
        // SAFETY: `done` lives on the caller's stack until `remaining` is zero; after our
        // decrement it may be gone, so everything needed afterwards is taken first.
        let done = unsafe { &*self.done };
        if !ok {
            done.failed.store(true, Ordering::Relaxed);
        }
        let waiter = done.waiter.clone();
        done.remaining.fetch_sub(1, Ordering::AcqRel);
        waiter.unpark();
    }
}

struct Shared {
    stop: AtomicBool,
}

/// The workers. Cheap to share: stages hold a `BandRunner` each.
pub struct BandPool {
    jobs: Sender<Job>,
    job_rx: Receiver<Job>,
    workers: Vec<JoinHandle<()>>,
    /// The workers' handles, to wake them when jobs are queued.
    wake: Vec<std::thread::Thread>,
    shared: Arc<Shared>,
    threads: usize,
    /// Whether a caller runs its first band itself and helps with queued ones while it waits
    /// (one caller at a time), or only queues and waits (stages of a running graph).
    caller_runs: bool,
}

impl BandPool {
    /// For one caller at a time: `threads` is the parallelism of a call, the caller runs a band
    /// itself, so `threads - 1` workers are started.
    pub fn new(threads: usize) -> Self {
        Self::start(threads, true)
    }

    /// For several callers at once, the stage threads of a graph: `threads` workers run every
    /// band and callers only wait, so no more than `threads` bands ever compute at once.
    /// Callers that computed too (as [`BandPool::new`] has them do) would put up to a band per
    /// stage on top of the workers: on 2 cores, four compute threads for three stages, whose
    /// time slicing cost the pipelined 1080p chain an eighth of its throughput.
    pub fn for_stages(threads: usize) -> Self {
        Self::start(threads, false)
    }

    fn start(threads: usize, caller_runs: bool) -> Self {
        let threads = threads.clamp(1, MAX_BANDS);
        let (jobs, job_rx) = bounded::<Job>(MAX_BANDS * 4);
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
        });
        let workers = (usize::from(caller_runs)..threads)
            .map(|i| {
                let rx = job_rx.clone();
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("pinhole-band-{i}"))
                    .spawn(move || loop {
                        // Only non-blocking receives: a channel's first blocking receive on a
                        // thread allocates its waker, and a worker that first runs out of work
                        // late (a loaded machine) would do that in the steady state. Waiting
                        // is parking, woken by `run_bands`.
                        match rx.try_recv() {
                            Ok(job) if shared.stop.load(Ordering::Relaxed) => {
                                // Still signal, so a caller never waits forever.
                                job.finish(false);
                            }
                            Ok(job) => job.execute(),
                            Err(TryRecvError::Disconnected) => break,
                            Err(TryRecvError::Empty) => {
                                if shared.stop.load(Ordering::Relaxed) {
                                    break;
                                }
                                std::thread::park_timeout(std::time::Duration::from_millis(2));
                            }
                        }
                    })
                    .expect("spawning a band worker")
            })
            .collect::<Vec<_>>();
        let wake = workers.iter().map(|w| w.thread().clone()).collect();
        Self {
            jobs,
            job_rx,
            workers,
            wake,
            shared,
            threads,
            caller_runs,
        }
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// A handle for one stage to run bands with.
    pub fn runner(self: &Arc<Self>) -> BandRunner {
        BandRunner {
            pool: Arc::clone(self),
        }
    }
}

impl std::fmt::Debug for BandPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "BandPool({} threads)", self.threads())
    }
}

impl Drop for BandPool {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        // Closing the queue ends the workers' loops once it is drained.
        let (dead, _) = bounded(1);
        let jobs = std::mem::replace(&mut self.jobs, dead);
        drop(jobs);
        for t in &self.wake {
            t.unpark();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

/// Splits `rows` into `bands` contiguous ranges, as even as possible, each starting on an even
/// row so that Bayer kernels see the same CFA phase at every band start.
pub fn split_rows(rows: usize, bands: usize) -> impl Iterator<Item = Range<usize>> {
    let bands = bands.clamp(1, MAX_BANDS);
    let pairs = rows.div_ceil(2);
    (0..bands).filter_map(move |b| {
        let start = (pairs * b / bands * 2).min(rows);
        let end = (pairs * (b + 1) / bands * 2).min(rows);
        (end > start).then_some(start..end)
    })
}

/// A stage's handle on the band workers.
pub struct BandRunner {
    pool: Arc<BandPool>,
}

struct Ctx<'a, T, S, F> {
    f: &'a F,
    out: *mut T,
    row_len: usize,
    scratch: *mut S,
    ranges: [Range<usize>; MAX_BANDS],
}

unsafe fn trampoline<T, S, F>(ctx: *const (), band: usize) -> bool
where
    F: Fn(Range<usize>, &mut [T], &mut S) + Sync,
{
    // SAFETY: `ctx` is the `Ctx` made in `run_bands` for these types; each band index is handed
    // out once per call, so the output rows and the scratch slot it touches are disjoint from
    // every other band's.
    let ctx = unsafe { &*(ctx as *const Ctx<'_, T, S, F>) };
    let rows = ctx.ranges[band].clone();
    let out = unsafe {
        std::slice::from_raw_parts_mut(
            ctx.out.add(rows.start * ctx.row_len),
            rows.len() * ctx.row_len,
        )
    };
    let scratch = unsafe { &mut *ctx.scratch.add(band) };
    catch_unwind(AssertUnwindSafe(|| (ctx.f)(rows, out, scratch))).is_ok()
}

impl BandRunner {
    pub fn threads(&self) -> usize {
        self.pool.threads
    }

    /// Runs `f(rows, out_rows, scratch)` for each band of `out` (which holds `row_len` elements
    /// per row) in parallel. There are as many bands as `scratch` slots (at most `MAX_BANDS`).
    /// Panics in `f` are caught in the worker and re-raised here, after every band has finished.
    pub fn run_bands<T, S, F>(&self, out: &mut [T], row_len: usize, scratch: &mut [S], f: &F)
    where
        T: Send,
        S: Send,
        F: Fn(Range<usize>, &mut [T], &mut S) + Sync,
    {
        assert!(
            row_len > 0 && out.len().is_multiple_of(row_len),
            "output is whole rows"
        );
        let rows = out.len() / row_len;
        let bands = scratch.len().clamp(1, MAX_BANDS);
        let mut ranges: [Range<usize>; MAX_BANDS] = std::array::from_fn(|_| 0..0);
        let mut n = 0;
        for r in split_rows(rows, bands) {
            ranges[n] = r;
            n += 1;
        }
        if n == 0 {
            return;
        }
        let ctx = Ctx {
            f,
            out: out.as_mut_ptr(),
            row_len,
            scratch: scratch.as_mut_ptr(),
            ranges,
        };
        let ctx_ptr = &ctx as *const Ctx<'_, T, S, F> as *const ();
        let run = trampoline::<T, S, F> as unsafe fn(*const (), usize) -> bool;
        let caller_runs = self.pool.caller_runs;
        let first_queued = usize::from(caller_runs);
        let done = Done {
            remaining: AtomicUsize::new(n - first_queued),
            failed: AtomicBool::new(false),
            waiter: std::thread::current(),
        };
        for band in first_queued..n {
            let job = Job {
                run,
                ctx: ctx_ptr,
                band,
                done: &done,
            };
            // Queue full or no workers: run it here. Either way it reports on `done`.
            if let Err(e) = self.pool.jobs.try_send(job) {
                e.into_inner().execute();
            }
        }
        for t in &self.pool.wake {
            t.unpark();
        }
        // SAFETY: band 0 is not queued when the caller runs it.
        let mut ok = !caller_runs || unsafe { run(ctx_ptr, 0) };
        // Help with queued bands while waiting (a lone caller), then park until the last of
        // ours reports.
        while done.remaining.load(Ordering::Acquire) > 0 {
            if caller_runs {
                if let Ok(job) = self.pool.job_rx.try_recv() {
                    job.execute();
                    continue;
                }
            }
            std::thread::park_timeout(std::time::Duration::from_millis(2));
        }
        ok &= !done.failed.load(Ordering::Relaxed);
        if !ok {
            panic!("a band of a stage panicked (see the message above)");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_covers_all_rows_on_even_starts() {
        for rows in [0, 1, 2, 7, 8, 1080, 1081] {
            for bands in [1, 2, 3, 8] {
                let r: Vec<_> = split_rows(rows, bands).collect();
                let total: usize = r.iter().map(|x| x.len()).sum();
                assert_eq!(total, rows);
                assert!(r.iter().all(|x| x.start % 2 == 0));
                assert!(r.windows(2).all(|w| w[0].end == w[1].start));
            }
        }
    }

    #[test]
    fn bands_write_their_rows() {
        let pool = Arc::new(BandPool::new(3));
        let runner = pool.runner();
        let mut out = vec![0u32; 101 * 5];
        let mut scratch = vec![0usize; 4];
        for _ in 0..50 {
            runner.run_bands(&mut out, 5, &mut scratch, &|rows, o, s: &mut usize| {
                *s += 1;
                for (i, row) in o.chunks_exact_mut(5).enumerate() {
                    row.fill((rows.start + i) as u32);
                }
            });
        }
        for (y, row) in out.chunks_exact(5).enumerate() {
            assert!(row.iter().all(|&v| v == y as u32));
        }
        assert_eq!(scratch.iter().sum::<usize>(), 200);
    }

    /// Stage pools never compute more bands at once than they have threads, however many
    /// callers queue at the same time, and every band still runs.
    #[test]
    fn stage_pools_bound_the_bands_computing_at_once() {
        let pool = Arc::new(BandPool::for_stages(2));
        let active = Arc::new(AtomicUsize::new(0));
        let most = Arc::new(AtomicUsize::new(0));
        let handles: Vec<_> = (0..3)
            .map(|k| {
                let runner = pool.runner();
                let (active, most) = (Arc::clone(&active), Arc::clone(&most));
                std::thread::spawn(move || {
                    let mut out = vec![0u64; 32 * 3];
                    let mut scratch = [(); 2];
                    for _ in 0..100 {
                        runner.run_bands(&mut out, 3, &mut scratch, &|rows, o, _| {
                            let now = active.fetch_add(1, Ordering::SeqCst) + 1;
                            most.fetch_max(now, Ordering::SeqCst);
                            for (i, v) in o.iter_mut().enumerate() {
                                *v = (rows.start * 3 + i) as u64 + k;
                            }
                            std::thread::yield_now();
                            active.fetch_sub(1, Ordering::SeqCst);
                        });
                    }
                    out.iter().enumerate().all(|(i, &v)| v == i as u64 + k)
                })
            })
            .collect();
        for h in handles {
            assert!(h.join().unwrap());
        }
        assert!(
            most.load(Ordering::SeqCst) <= 2,
            "{} bands at once",
            most.load(Ordering::SeqCst)
        );
    }

    #[test]
    fn two_stages_share_workers() {
        let pool = Arc::new(BandPool::new(2));
        let handles: Vec<_> = (0..2)
            .map(|k| {
                let runner = pool.runner();
                std::thread::spawn(move || {
                    let mut out = vec![0u64; 64 * 3];
                    let mut scratch = [(); 2];
                    for _ in 0..200 {
                        runner.run_bands(&mut out, 3, &mut scratch, &|rows, o, _| {
                            for (i, v) in o.iter_mut().enumerate() {
                                *v = (rows.start * 3 + i) as u64 + k;
                            }
                        });
                    }
                    out.iter().enumerate().all(|(i, &v)| v == i as u64 + k)
                })
            })
            .collect();
        for h in handles {
            assert!(h.join().unwrap());
        }
    }

    #[test]
    #[should_panic(expected = "band")]
    fn a_panicking_band_is_reported() {
        let pool = Arc::new(BandPool::new(2));
        let runner = pool.runner();
        let mut out = vec![0u8; 8];
        let mut scratch = [(); 2];
        runner.run_bands(&mut out, 1, &mut scratch, &|rows, _, _| {
            if rows.start > 0 {
                panic!("boom");
            }
        });
    }
}
