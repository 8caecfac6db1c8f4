//! The Prometheus endpoint on its own: two cameras record a few frames, the example scrapes
//! itself over HTTP and prints what a Prometheus server would get.
//!
//! `cargo run --example metrics [-- [IP:PORT] [--openmetrics]]` (default `127.0.0.1:0`, a free
//! port). The output feeds `tools/metrics/check_exposition.py` directly:
//! `cargo run -q --example metrics | python3 tools/metrics/check_exposition.py --cameras front,replay0`

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use pinhole::metrics::{serve, CameraState, DropReason, Metrics, Stage};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let openmetrics = args.iter().any(|a| a == "--openmetrics");
    let listen = args
        .iter()
        .find(|a| !a.starts_with("--"))
        .map_or("127.0.0.1:0", String::as_str);

    let metrics = Arc::new(Metrics::new());
    let stop = Arc::new(AtomicBool::new(false));
    let (addr, server) = serve(listen, Arc::clone(&metrics), Arc::clone(&stop))?;
    eprintln!("serving http://{addr}/metrics");

    let front = metrics.camera("front");
    front.set_state(CameraState::Streaming);
    front.set_subscribers(2);
    for i in 0..30u64 {
        front.frame_captured();
        front.stage_time(Stage::Source, Duration::from_micros(300));
        front.stage_time(Stage::Develop, Duration::from_micros(9_000 + 100 * i));
        front.stage_time(Stage::Undistort, Duration::from_micros(4_000));
        front.stage_time(Stage::Publish, Duration::from_micros(150));
        front.frame_published(Duration::from_micros(16_000 + 200 * i));
    }
    front.driver_dropped(3);
    front.dropped(DropReason::Pipeline);

    let replay = metrics.camera("replay0");
    replay.set_state(CameraState::Waiting);
    replay.reconnect();
    replay.frame_captured();
    replay.dropped(DropReason::Bad);

    let mut conn = TcpStream::connect(addr)?;
    let accept = if openmetrics {
        "application/openmetrics-text; version=1.0.0"
    } else {
        "text/plain; version=0.0.4"
    };
    write!(
        conn,
        "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nAccept: {accept}\r\n\r\n"
    )?;
    let mut answer = String::new();
    conn.read_to_string(&mut answer)?;
    let (head, body) = answer.split_once("\r\n\r\n").unwrap_or((&answer, ""));
    eprintln!("{}", head.lines().next().unwrap_or(""));
    print!("{body}");

    stop.store(true, Ordering::Release);
    server
        .join()
        .map_err(|_| "the metrics server thread panicked")?;
    Ok(())
}
