//! The Rust side of the C bindings' overhead measurement (capi/tests/c_programs.rs, test
//! `bench_1080p_c_against_rust`): the same three numbers per frame as the C program's `bench`
//! mode, through the Rust subscriber. `overhead CAMERA COUNT`
use std::time::Duration;

use pinhole_core::share::{monotonic_ns, Subscriber};

fn median_us(v: &mut [u64]) -> f64 {
    v.sort_unstable();
    v[v.len() / 2] as f64 / 1000.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let camera = args.next().ok_or("usage: overhead CAMERA COUNT")?;
    let count: usize = args.next().ok_or("usage: overhead CAMERA COUNT")?.parse()?;
    let mut sub = Subscriber::connect(&camera)?;
    let (mut wake, mut call, mut read) = (Vec::new(), Vec::new(), Vec::new());
    let (mut sink, mut size) = (0u64, (0, 0));
    let mut attempts = 0;
    while call.len() < count && attempts < 20 * count {
        attempts += 1;
        while sub.try_next_held()?.is_some() {}
        let frame = sub
            .next_held(Duration::from_secs(10))?
            .ok_or("no frame in 10 s")?;
        let woke = monotonic_ns() - frame.header().publish_monotonic_ns;
        drop(frame);
        std::thread::sleep(Duration::from_millis(100));
        let t0 = monotonic_ns();
        let Some(frame) = sub.try_next_held()? else {
            continue;
        };
        let t1 = monotonic_ns();
        let pixels = frame.pixels();
        // The same read as the C program's: every 8-byte word.
        sink = pixels.chunks_exact(8).fold(sink, |s, w| {
            s.wrapping_add(u64::from_ne_bytes(w.try_into().unwrap()))
        });
        let t2 = monotonic_ns();
        size = (frame.header().width, frame.header().height);
        wake.push(woke);
        call.push(t1 - t0);
        read.push(t2 - t1);
    }
    if call.len() < count {
        return Err(format!("{} of {count} frames measured", call.len()).into());
    }
    println!(
        "BENCH rust {}x{} frames {count}: wake_us {:.1} next_us {:.2} read_us {:.1} (sink {})",
        size.0,
        size.1,
        median_us(&mut wake),
        median_us(&mut call),
        median_us(&mut read),
        sink & 1
    );
    Ok(())
}
