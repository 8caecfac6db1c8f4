//! The panic hook of `panic_guard`: silent for panics inside `catch_quiet` (on the calling
//! thread and on the decoders' rayon threads), and deferring to the hook installed before it
//! for every other panic, so that real bugs still print. One test: the hook is process-wide.

use pinhole::panic_guard::catch_quiet;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

#[test]
fn quiet_inside_the_guard_and_loud_outside() {
    let reported = Arc::new(AtomicUsize::new(0));
    let seen = Arc::clone(&reported);
    // Stands in for the default hook (which would print): counts what reaches it.
    std::panic::set_hook(Box::new(move |_| {
        seen.fetch_add(1, Ordering::SeqCst);
    }));

    let e = catch_quiet(|| -> u32 { panic!("corrupt bitstream") }).unwrap_err();
    assert_eq!(e, "corrupt bitstream");
    let e = catch_quiet(|| {
        use rayon::prelude::*;
        (0..1000u32)
            .into_par_iter()
            .for_each(|i| assert!(i % 500 != 499, "tile {i}"));
    })
    .unwrap_err();
    assert!(e.starts_with("tile "), "{e}");
    assert_eq!(
        reported.load(Ordering::SeqCst),
        0,
        "a guarded panic reached the hook"
    );

    // Outside the guard, on this thread and on another one: the previous hook runs.
    assert!(std::panic::catch_unwind(|| panic!("a bug")).is_err());
    assert_eq!(reported.load(Ordering::SeqCst), 1);
    assert!(std::thread::spawn(|| panic!("a bug on a thread"))
        .join()
        .is_err());
    assert_eq!(reported.load(Ordering::SeqCst), 2);
    // And on this thread again after a guarded call.
    assert_eq!(catch_quiet(|| 5), Ok(5));
    assert!(std::panic::catch_unwind(|| panic!("another bug")).is_err());
    assert_eq!(reported.load(Ordering::SeqCst), 3);
}
