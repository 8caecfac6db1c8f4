//! Reads a camera's H.264 stream (`output.encode = "h264"` in the daemon's config) and writes
//! it as one Annex B file that players open (`ffplay CAMERA.h264`), starting at the first IDR,
//! plus `CAMERA.index`: one line `sequence capture_monotonic_ns offset length idr` per access
//! unit, which is how a reader pairs decoded pictures with the raw frames they came from.
//!
//! `cargo run --features h264 --example h264_subscriber -- CAMERA COUNT DIR`
use std::io::Write as _;
use std::time::Duration;

use pinhole::share::h264::starts_stream;
use pinhole::share::{Codec, EncodedSubscriber};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: h264_subscriber CAMERA COUNT DIR";
    let camera = args.next().ok_or(usage)?;
    let count: u64 = args.next().ok_or(usage)?.parse()?;
    let dir = std::path::PathBuf::from(args.next().ok_or(usage)?);
    std::fs::create_dir_all(&dir)?;
    let mut video =
        std::io::BufWriter::new(std::fs::File::create(dir.join(format!("{camera}.h264")))?);
    let mut index =
        std::io::BufWriter::new(std::fs::File::create(dir.join(format!("{camera}.index")))?);

    let mut sub = EncodedSubscriber::connect(&camera, Codec::H264)?;
    let (mut written, mut offset, mut started) = (0u64, 0u64, false);
    while written < count {
        let Some(frame) = sub.next_frame(Duration::from_secs(10))? else {
            return Err(format!("no access unit for 10 s after {written}").into());
        };
        // A gap (this reader fell behind) leaves P-frames without their reference: wait
        // for the next IDR.
        if frame.gap() > 0 {
            started = false;
        }
        let idr = starts_stream(frame.bytes());
        started |= idr;
        if !started {
            continue;
        }
        let h = frame.header();
        video.write_all(frame.bytes())?;
        writeln!(
            index,
            "{} {} {offset} {} {}",
            h.sequence,
            h.capture_monotonic_ns,
            frame.bytes().len(),
            u8::from(idr)
        )?;
        offset += frame.bytes().len() as u64;
        written += 1;
    }
    video.flush()?;
    index.flush()?;
    println!(
        "{written} access units in {}",
        dir.join(format!("{camera}.h264")).display()
    );
    Ok(())
}
