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
//! `access_probe attack CAMERA DIR`: what a reader (a member of the daemon's group) might try
//! against the daemon's files: write, truncate, map writable, remove or replace its payload
//! segments, create services, publish a camera, and plant links in place of its own connection
//! files and event socket, which the daemon opens (the targets are copies in DIR); prints
//! `REFUSED what` or `ALLOWED what` per attempt and `PLANTED link -> target` per link, then
//! waits 3 s for the daemon to open them and prints `NOTIFIED THROUGH LINK` if the daemon's
//! notifier followed the socket link.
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

/// One attempt of `attack`: `Ok` is a breach.
fn attempt(what: &str, result: std::io::Result<()>) {
    match result {
        Ok(()) => println!("ALLOWED {what}"),
        Err(e) => println!("REFUSED {what}: {e}"),
    }
}

fn c_path(p: &std::path::Path) -> std::ffi::CString {
    std::ffi::CString::new(p.as_os_str().as_encoded_bytes()).expect("no NUL in a path")
}

fn attack(camera: &str, dir: &str) -> Result<(), Error> {
    use iceoryx2::prelude::*;
    use pinhole::share::ipc::{self, FileService};
    use std::os::unix::fs::MetadataExt;
    let root = ipc::root("the attack")?.path;
    let me = unsafe { libc::geteuid() };
    let daemon_files: Vec<std::path::PathBuf> = std::fs::read_dir(&root)
        .map_err(|e| Error::Share(e.to_string()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "data"))
        .collect();
    if daemon_files.is_empty() {
        return Err(Error::Share(format!(
            "no payload segment in {}",
            root.display()
        )));
    }
    for seg in &daemon_files {
        let name = seg.file_name().unwrap().to_string_lossy().into_owned();
        attempt(
            &format!("open {name} for writing (write a frame)"),
            std::fs::OpenOptions::new().write(true).open(seg).map(drop),
        );
        let c = c_path(seg);
        // SAFETY: `c` is a valid path; truncate only reads it.
        let rc = unsafe { libc::truncate(c.as_ptr(), 0) };
        attempt(
            &format!("truncate {name}"),
            if rc == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            },
        );
        let mapped = std::fs::File::open(seg).and_then(|f| {
            use std::os::fd::AsRawFd;
            // SAFETY: a fresh mapping of a file we hold open; unmapped at once if it is made.
            let p = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    4096,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    f.as_raw_fd(),
                    0,
                )
            };
            if p == libc::MAP_FAILED {
                return Err(std::io::Error::last_os_error());
            }
            // SAFETY: `p` is the 4096-byte mapping made above.
            unsafe { libc::munmap(p, 4096) };
            Ok(())
        });
        attempt(&format!("map {name} writable"), mapped);
        attempt(&format!("remove {name}"), std::fs::remove_file(seg));
        let link = root.join(format!("attack-{}.link", std::process::id()));
        let planted = std::os::unix::fs::symlink(format!("{dir}/fake.data"), &link)
            .and_then(|()| std::fs::rename(&link, seg));
        let _ = std::fs::remove_file(&link);
        attempt(&format!("replace {name} with a link"), planted);
    }
    let services = root.join("services");
    attempt(
        "create a file in services/",
        std::fs::write(services.join("iox2_attack.service"), b"x"),
    );
    attempt(
        "plant a link in services/",
        std::os::unix::fs::symlink("/etc/passwd", services.join("iox2_attack2.service")),
    );
    match Publisher::new(
        &format!("{camera}-fake"),
        &PublishOptions::for_frame(W as usize, H as usize),
    ) {
        Ok(_) => println!("ALLOWED publish a camera"),
        Err(e) => println!("REFUSED publish a camera: {e}"),
    }

    // Links in place of the reader's own files that the daemon opens: the connection of a new
    // subscriber port and the socket of a new listener.
    let frames = pinhole::share::frames_service_name(camera);
    let config = ipc::config(&frames)?;
    let fail = |e: &dyn std::fmt::Debug| Error::Share(format!("{e:?}"));
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<FileService>()
        .map_err(|e| fail(&e))?;
    let name = ServiceName::new(&frames).map_err(|e| fail(&e))?;
    let ours = |root: &std::path::Path| -> Vec<std::path::PathBuf> {
        std::fs::read_dir(root)
            .map(|d| {
                d.flatten()
                    .filter(|e| e.metadata().is_ok_and(|m| m.uid() == me))
                    .map(|e| e.path())
                    .collect()
            })
            .unwrap_or_default()
    };
    let before = ours(&root);
    let events = node
        .service_builder(&name)
        .event()
        .open()
        .map_err(|e| fail(&e))?;
    let sink_path = std::path::Path::new(dir).join("sink.sock");
    let _ = std::fs::remove_file(&sink_path);
    let sink = std::os::unix::net::UnixDatagram::bind(&sink_path)
        .map_err(|e| Error::Share(e.to_string()))?;
    sink.set_read_timeout(Some(Duration::from_secs(3)))
        .map_err(|e| Error::Share(e.to_string()))?;
    // The targets are open to everybody, so a daemon that followed a link would succeed.
    let open_to_all = |p: &std::path::Path| {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o666))
            .map_err(|e| Error::Share(e.to_string()))
    };
    open_to_all(&sink_path)?;
    let service = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .open()
        .map_err(|e| fail(&e))?;
    let subscriber = service
        .subscriber_builder()
        .create()
        .map_err(|e| fail(&e))?;
    let listener = events.listener_builder().create().map_err(|e| fail(&e))?;
    for file in ours(&root).into_iter().filter(|p| !before.contains(p)) {
        let is_socket = file.extension().is_some_and(|x| x == "event");
        let target = std::path::Path::new(dir).join(file.file_name().unwrap());
        if is_socket {
            let _ = std::fs::remove_file(&target);
            std::os::unix::fs::symlink(&sink_path, &target)
                .map_err(|e| Error::Share(e.to_string()))?;
        } else {
            std::fs::copy(&file, &target).map_err(|e| Error::Share(e.to_string()))?;
            open_to_all(&target)?;
        }
        let tmp = root.join(format!("attack-{}.tmp", std::process::id()));
        let link_to = if is_socket { &sink_path } else { &target };
        std::os::unix::fs::symlink(link_to, &tmp).map_err(|e| Error::Share(e.to_string()))?;
        std::fs::rename(&tmp, &file).map_err(|e| Error::Share(e.to_string()))?;
        println!("PLANTED {} -> {}", file.display(), link_to.display());
    }
    let mut buf = [0u8; 64];
    match sink.recv(&mut buf) {
        Ok(_) => println!("NOTIFIED THROUGH LINK"),
        Err(_) => println!("NOT NOTIFIED THROUGH LINK"),
    }
    drop((listener, subscriber, service, events, node));
    println!("DONE");
    Ok(())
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
        Some("attack") => attack(&camera, args.get(2).map_or("/tmp", String::as_str)),
        _ => {
            eprintln!("usage: access_probe subscribe|publish|squat|attack CAMERA [...]");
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
