//! Running third-party decoders that may panic on bad input, without the panic reaching the
//! user as a message and backtrace.
//!
//! Why: rawler and rawloader panic on some corrupt files (an index out of bounds deep in a
//! bitstream decoder). `catch_unwind` turns that into our clean one-line error, but Rust's panic
//! hook runs before unwinding starts, so without this module the user would also see
//! `thread '...' panicked at ...` (and a backtrace with `RUST_BACKTRACE=1`) for what is only a
//! bad file. A panic elsewhere is a bug in pinhole and must still print.
//!
//! How: one process-wide panic hook, installed on first use, that stays silent for panics raised
//! on a thread marked quiet and defers to the previous hook (the default one, or whatever was
//! installed before) otherwise. A thread is quiet while it runs [`catch_quiet`]; the decoders
//! split their work over rayon threads, so the closure runs inside a rayon pool of our own
//! whose worker threads are quiet for their whole life (they run nothing but guarded decoder
//! work), and rayon carries a worker's panic back to the caller, where `catch_unwind` ends it.
//!
//! A hook installed with `std::panic::set_hook` after the first `catch_quiet` replaces this
//! one; install such hooks before decoding anything, and this one will defer to them.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Once, OnceLock};

thread_local! {
    /// Guards active on this thread (nested `catch_quiet` calls count up).
    static QUIET: Cell<u32> = const { Cell::new(0) };
}

static INSTALL: Once = Once::new();

fn install_hook() {
    INSTALL.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if QUIET.with(|q| q.get()) == 0 {
                previous(info);
            }
        }));
    });
}

/// Marks the current thread quiet until dropped, also when the guarded call unwinds.
struct Quiet;

impl Quiet {
    fn enter() -> Self {
        QUIET.with(|q| q.set(q.get() + 1));
        Quiet
    }
}

impl Drop for Quiet {
    fn drop(&mut self) {
        QUIET.with(|q| q.set(q.get().saturating_sub(1)));
    }
}

/// The decoders' rayon threads: quiet from start to end. `None` when the pool cannot be
/// started (then the work runs on the calling thread, which is quiet too, and rayon's global
/// pool, whose panics would print).
fn pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(std::thread::available_parallelism().map_or(1, |n| n.get()))
            .thread_name(|i| format!("pinhole-decode-{i}"))
            .start_handler(|_| QUIET.with(|q| q.set(1)))
            .build()
            .ok()
    })
    .as_ref()
}

/// Runs `f` (third-party code that may panic on bad input) and returns its panic as
/// `Err(message)` without printing anything. Only for calls whose panics mean "bad input":
/// the message is meant to end up inside a one-line error.
pub fn catch_quiet<R: Send>(f: impl FnOnce() -> R + Send) -> Result<R, String> {
    install_hook();
    let _quiet = Quiet::enter();
    let run = AssertUnwindSafe(|| match pool() {
        Some(pool) => pool.install(f),
        None => f(),
    });
    catch_unwind(run).map_err(|payload| {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".to_string())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_the_value_or_the_message() {
        assert_eq!(catch_quiet(|| 7), Ok(7));
        let e = catch_quiet(|| -> u8 { panic!("bad bitstream at {}", 3) }).unwrap_err();
        assert_eq!(e, "bad bitstream at 3");
        // A panic from a rayon worker comes back as an error too.
        let e = catch_quiet(|| {
            use rayon::prelude::*;
            (0..64u32)
                .into_par_iter()
                .for_each(|i| assert!(i != 40, "index {i}"));
        })
        .unwrap_err();
        assert_eq!(e, "index 40");
    }

    #[test]
    fn the_thread_is_loud_again_afterwards() {
        let _ = catch_quiet(|| -> u8 { panic!("quiet") });
        assert_eq!(QUIET.with(|q| q.get()), 0);
    }
}
