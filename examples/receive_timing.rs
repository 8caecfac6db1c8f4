//! The Rust side of `python/bench.py`: what receiving a frame costs a Rust reader, measured
//! the way the Python benchmark measures `sub.next()` + `frame.image`, so the two medians
//! compare directly on the same daemon.
//!
//! Two measurements of COUNT frames each:
//! - `call`: a frame is already queued (polled for with `has_frame`), and the time of
//!   `try_next_frame` + `pixels()` alone is taken: the per-frame overhead of the library;
//! - `publish_to_pixels`: blocking `next_frame`, from the daemon's `publish_monotonic_ns` to
//!   the pixels in hand (CLOCK_MONOTONIC in both processes): wake-up included.
//!
//! Prints one line per measurement: `NAME median_us p90_us n`.
//!
//! `cargo run --example receive_timing -- CAMERA COUNT`
use std::time::{Duration, Instant};

use pinhole::share::{monotonic_ns, Subscriber};

fn summary(name: &str, mut us: Vec<f64>) {
    us.sort_by(f64::total_cmp);
    let at = |q: f64| us[((us.len() - 1) as f64 * q).round() as usize];
    println!("{name} {:.2} {:.2} {}", at(0.5), at(0.9), us.len());
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: receive_timing CAMERA COUNT";
    let camera = args.next().ok_or(usage)?;
    let count: usize = args.next().ok_or(usage)?.parse()?;
    if count == 0 {
        return Err("COUNT: give at least 1".into());
    }
    let mut sub = Subscriber::connect(&camera)?;
    // Whatever the history holds is old: start from a fresh frame.
    while sub.try_next_frame()?.is_some() {}

    let mut call = Vec::with_capacity(count);
    while call.len() < count {
        let deadline = Instant::now() + Duration::from_secs(10);
        while !sub.has_frame()? {
            if Instant::now() > deadline {
                return Err("no frame for 10 s".into());
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        let t0 = Instant::now();
        let frame = sub
            .try_next_frame()?
            .ok_or("has_frame said a frame was queued")?;
        let pixels = frame.pixels();
        std::hint::black_box(pixels.as_ptr());
        call.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    summary("call", call);

    let mut latency = Vec::with_capacity(count);
    while latency.len() < count {
        let frame = sub
            .next_frame(Duration::from_secs(10))?
            .ok_or("no frame for 10 s")?;
        let pixels = frame.pixels();
        std::hint::black_box(pixels.as_ptr());
        let now = monotonic_ns();
        latency.push(now.saturating_sub(frame.header().publish_monotonic_ns) as f64 / 1e3);
    }
    summary("publish_to_pixels", latency);
    Ok(())
}
