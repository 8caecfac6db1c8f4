//! A subscriber that outlives its daemon: it prints "daemon gone" when `pinhole run` stops or
//! crashes and carries on with the new daemon's frames when it is back (never a frame of the
//! old one). `cargo run --example reconnecting_subscriber -- CAMERA [FRAMES]`
use std::time::Duration;

use pinhole::error::Error;
use pinhole::share::{SubscribeOptions, Subscriber};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let camera = std::env::args().nth(1).unwrap_or_else(|| "cam0".into());
    let frames: u64 = std::env::args().nth(2).map_or(Ok(100), |s| s.parse())?;
    let mut sub = Subscriber::connect_with(&camera, SubscribeOptions { reconnect: true })?;
    while sub.received() < frames {
        match sub.next_frame(Duration::from_secs(1)) {
            Ok(Some(frame)) => println!("frame {}", frame.header().sequence),
            Ok(None) => {}
            Err(Error::DaemonGone { .. }) => println!("daemon gone; waiting for it"),
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}
