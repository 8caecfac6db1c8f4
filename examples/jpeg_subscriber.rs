//! Save five JPEGs from a camera whose daemon encodes (`output.encode = "jpeg"` in its config).
//! `cargo run --example jpeg_subscriber -- CAMERA`
use std::time::Duration;

use pinhole::share::{Codec, EncodedSubscriber};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let camera = std::env::args().nth(1).unwrap_or_else(|| "cam0".into());
    let mut sub = EncodedSubscriber::connect(&camera, Codec::Jpeg)?;
    for _ in 0..5 {
        let Some(frame) = sub.next_frame(Duration::from_secs(5))? else {
            break;
        };
        let path = format!("{camera}_{:06}.jpg", frame.header().sequence);
        std::fs::write(&path, frame.bytes())?;
        println!("{path}: {} bytes, gap {}", frame.bytes().len(), frame.gap());
    }
    Ok(())
}
