//! Receive ten frames of a camera published by `pinhole run` and print what they hold.
//! `cargo run --example subscriber -- CAMERA`
use std::time::Duration;

use pinhole::share::Subscriber;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let camera = std::env::args().nth(1).unwrap_or_else(|| "cam0".into());
    let mut sub = Subscriber::connect(&camera)?;
    println!(
        "camera_info: {:?}",
        sub.wait_camera_info(Duration::from_secs(1))?
    );
    for _ in 0..10 {
        let Some(frame) = sub.next_frame(Duration::from_secs(5))? else {
            break;
        };
        let (h, img) = (frame.header(), frame.image());
        let centre = img.get_pixel(h.width / 2, h.height / 2);
        println!(
            "frame {} {}x{}: {} us after capture, gap {}, centre {centre:?}",
            h.sequence,
            h.width,
            h.height,
            frame.latency_ns() / 1000,
            frame.gap()
        );
    }
    Ok(())
}
