//! What a local user can do with a camera's services; `tools/access/test.sh` runs it as users
//! inside and outside the daemon's group.
//!
//! `access_probe subscribe CAMERA FRAMES [WAIT_S]`: connect (waiting up to WAIT_S for the
//! daemon), read camera_info and FRAMES frames; prints `INFO WxH` and `FRAMES n SEQ..SEQ`.
//! `access_probe publish CAMERA`: try to publish fake frames on the camera's services; prints
//! `PUBLISHING` and keeps sending until killed.
//! `access_probe squat CAMERA [DIR...]`: make whatever the daemon would need first: the
//! camera's services in pinhole's iceoryx2 directory, the same service names in stock
//! iceoryx2's default place (`/tmp/iceoryx2`, `/dev/shm`), and each DIR (say another user's
//! `/dev/shm/pinhole-<uid>`); prints `SQUATTED what` per success and `SQUATTING` at the end,
//! then holds everything until killed.
//!
//! Exit status: 0 done, 3 refused (the message on stderr starts with `REFUSED:`), 1 other.
use std::time::{Duration, Instant};

use pinhole::error::Error;
use pinhole::share::{
    camera_info_service_name, frames_service_name, monotonic_ns, wall_ns, FrameHeader,
    PublishOptions, Publisher, Subscriber,
};

const W: u32 = 64;
const H: u32 = 48;

fn refused(e: &Error) -> ! {
    eprintln!("REFUSED: {e}");
    std::process::exit(3)
}

fn subscribe(camera: &str, frames: u64, wait: Duration) -> Result<(), Error> {
    let t0 = Instant::now();
    let mut sub = loop {
        match Subscriber::connect(camera) {
            Ok(s) => break s,
            Err(Error::AccessDenied(m)) => refused(&Error::AccessDenied(m)),
            Err(e @ (Error::NoSuchCamera { .. } | Error::DaemonGone { .. }))
                if t0.elapsed() < wait =>
            {
                let _ = e;
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => return Err(e),
        }
    };
    let info = sub.wait_camera_info(Duration::from_secs(10))?;
    match info {
        Some(i) => println!("INFO {}x{}", i.width, i.height),
        None => println!("INFO none"),
    }
    let mut seqs = Vec::new();
    while (seqs.len() as u64) < frames {
        let Some(f) = sub.next_frame(Duration::from_secs(20))? else {
            return Err(Error::Share(format!(
                "camera `{camera}`: no frame for 20 s"
            )));
        };
        seqs.push(f.header().sequence);
    }
    println!(
        "FRAMES {} {}..{}",
        seqs.len(),
        seqs.first().copied().unwrap_or(0),
        seqs.last().copied().unwrap_or(0)
    );
    Ok(())
}

fn publish(camera: &str) -> Result<(), Error> {
    let mut p = match Publisher::new(camera, &PublishOptions::for_frame(W as usize, H as usize)) {
        Ok(p) => p,
        Err(e) => refused(&e),
    };
    println!("PUBLISHING");
    for seq in 0.. {
        let buf = p.loan_frame((W * H * 3) as usize)?;
        buf.fill(0xEE);
        p.commit_frame(FrameHeader {
            sequence: seq,
            capture_monotonic_ns: monotonic_ns(),
            capture_wall_ns: wall_ns(),
            width: W,
            height: H,
            stride: W * 3,
            ..FrameHeader::default()
        })?;
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

/// Holds what it made until the process is killed.
fn squat(camera: &str, dirs: &[String]) -> ! {
    use iceoryx2::prelude::*;
    let mut held: Vec<Box<dyn std::any::Any>> = Vec::new();
    match Publisher::new(camera, &PublishOptions::for_frame(W as usize, H as usize)) {
        Ok(p) => {
            println!("SQUATTED pinhole services of `{camera}`");
            held.push(Box::new(p));
        }
        Err(e) => println!("NOT SQUATTED pinhole services: {e}"),
    }
    // The same names in stock iceoryx2's default domain (/tmp/iceoryx2 and /dev/shm).
    if let Ok(node) = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
    {
        for name in [
            frames_service_name(camera),
            camera_info_service_name(camera),
        ] {
            let Ok(sn) = ServiceName::new(&name) else {
                continue;
            };
            match node
                .service_builder(&sn)
                .publish_subscribe::<[u8]>()
                .open_or_create()
            {
                Ok(s) => {
                    println!("SQUATTED stock iceoryx2 service {name}");
                    held.push(Box::new(s));
                }
                Err(e) => println!("NOT SQUATTED stock iceoryx2 service {name}: {e:?}"),
            }
        }
        held.push(Box::new(node));
    }
    for dir in dirs {
        match std::fs::create_dir(dir) {
            Ok(()) => println!("SQUATTED {dir}"),
            Err(e) => println!("NOT SQUATTED {dir}: {e}"),
        }
    }
    println!("SQUATTING");
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let camera = args.get(1).cloned().unwrap_or_else(|| "cam0".into());
    let result = match args.first().map(String::as_str) {
        Some("subscribe") => {
            let frames = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
            let wait = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(60.0);
            subscribe(&camera, frames, Duration::from_secs_f64(wait))
        }
        Some("publish") => publish(&camera),
        Some("squat") => squat(&camera, &args[2..]),
        _ => {
            eprintln!("usage: access_probe subscribe|publish|squat CAMERA [...]");
            std::process::exit(2)
        }
    };
    if let Err(e) = result {
        if matches!(e, Error::AccessDenied(_)) {
            refused(&e);
        }
        eprintln!("{e}");
        std::process::exit(1);
    }
}
