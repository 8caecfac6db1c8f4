//! The daemon's viewers on their own, for a camera somebody else publishes: the live Foxglove
//! view and the preview page.
//!
//! `cargo run --example foxglove_view -- [CAMERA] [WS_ADDR] [HTTP_ADDR]` (defaults `cam0`,
//! `127.0.0.1:8765`, `127.0.0.1:9464`), e.g. beside `cargo run --example publisher -- cam0
//! 640 480 15`; then open ws://127.0.0.1:8765 in Foxglove, or http://127.0.0.1:9464/ in a
//! browser. Ctrl-C ends it.
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use pinhole::view::foxglove::FoxgloveServer;
use pinhole::view::Hub;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let camera = args.next().unwrap_or_else(|| "cam0".into());
    let ws = args.next().unwrap_or_else(|| "127.0.0.1:8765".into());
    let http = args.next().unwrap_or_else(|| "127.0.0.1:9464".into());

    let server = FoxgloveServer::start(ws.parse()?)?;
    let hub = Arc::new(Hub::new(Some(server.context()), |camera: &str, line| {
        eprintln!("{camera}: {line}")
    }));
    // One bridge: it subscribes to the camera (waiting for it to appear) and feeds both views.
    hub.sync([camera.as_str()]);
    let stop = Arc::new(AtomicBool::new(false));
    let (addr, _page) = pinhole::metrics::serve_with_view(
        &http,
        Arc::new(pinhole::metrics::Metrics::new()),
        Some(Arc::clone(&hub)),
        stop,
    )?;
    println!(
        "Foxglove view on ws://{}, preview page on http://{addr}/ (camera `{camera}`)",
        server.addr()
    );
    loop {
        std::thread::sleep(Duration::from_secs(5));
        let feed = hub.feed(&camera);
        let latest = feed.as_ref().and_then(|f| f.latest());
        println!(
            "{} Foxglove client(s); preview {}",
            server.client_count(),
            match (&feed, latest) {
                (Some(f), Some(p)) => format!(
                    "frame {} ({}x{}, {} bytes, {})",
                    p.sequence,
                    p.width,
                    p.height,
                    p.jpeg.len(),
                    f.source().name()
                ),
                _ => "none yet".into(),
            }
        );
    }
}
