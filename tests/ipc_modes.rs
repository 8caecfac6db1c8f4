//! Linking pinhole's library does not change how a program's *other* iceoryx2 services are
//! made: a stock `ipc::Service` in the same binary as a pinhole publisher and subscriber keeps
//! stock iceoryx2's owner-only files, while pinhole's own files get the modes of its shared
//! directory (share::storage). This is what dropping iceoryx2's `dev_permissions` build feature
//! (which cargo would have unified into every dependent) bought.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::prelude::*;
use pinhole::share::{monotonic_ns, FrameHeader, PublishOptions, Publisher, Subscriber};

fn files(dir: &Path, out: &mut Vec<(PathBuf, u32, bool)>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let meta = e.path().symlink_metadata().unwrap();
        out.push((e.path(), meta.permissions().mode() & 0o7777, meta.is_dir()));
        if meta.is_dir() {
            files(&e.path(), out);
        }
    }
}

#[test]
fn stock_services_stay_owner_only_beside_pinhole() {
    let pid = std::process::id();
    let stock_root = std::env::temp_dir().join(format!("pinhole-stock-iox2-{pid}"));
    let _ = std::fs::remove_dir_all(&stock_root);
    let pinhole_root = std::env::temp_dir().join(format!("pinhole-modes-{pid}"));
    let _ = std::fs::remove_dir_all(&pinhole_root);
    std::fs::create_dir(&pinhole_root).unwrap();
    std::fs::set_permissions(&pinhole_root, std::fs::Permissions::from_mode(0o2770)).unwrap();
    // SAFETY (set_var): this test binary has this one test, so no other thread reads the
    // environment while it is written.
    unsafe { std::env::set_var("PINHOLE_IPC_ROOT", &pinhole_root) };

    // pinhole's side: a publisher and a subscriber, with a frame between them.
    let camera = format!("modes{pid}");
    let mut publisher = Publisher::new(&camera, &PublishOptions::for_frame(8, 4)).unwrap();
    let mut subscriber = Subscriber::connect(&camera).unwrap();
    let buf = publisher.loan_frame(8 * 4 * 3).unwrap();
    buf.fill(9);
    publisher
        .commit_frame(FrameHeader {
            sequence: 1,
            capture_monotonic_ns: monotonic_ns(),
            width: 8,
            height: 4,
            stride: 24,
            ..FrameHeader::default()
        })
        .unwrap();
    let frame = subscriber
        .next_frame(Duration::from_secs(10))
        .unwrap()
        .unwrap();
    assert_eq!(frame.pixels(), &[9u8; 96][..]);

    // The program's own stock service, in its own place: publisher, subscriber and an event
    // listener, so every kind of file stock iceoryx2 makes exists.
    let mut config = Config::default();
    let mut root = stock_root.as_os_str().as_encoded_bytes().to_vec();
    root.push(b'/');
    config
        .global
        .set_root_path(&iceoryx2::prelude::Path::new(&root).unwrap());
    let prefix = format!("phmodes{pid}_");
    config.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let name = ServiceName::new("app/stock/topic").unwrap();
    let service = node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .create()
        .unwrap();
    let stock_pub = service.publisher_builder().create().unwrap();
    let stock_sub = service.subscriber_builder().create().unwrap();
    stock_pub.send_copy(42).unwrap();
    assert_eq!(*stock_sub.receive().unwrap().unwrap().payload(), 42);
    let event = node.service_builder(&name).event().create().unwrap();
    let _listener = event.listener_builder().create().unwrap();
    let _notifier = event.notifier_builder().create().unwrap();

    let mut stock = Vec::new();
    files(&stock_root, &mut stock);
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) {
            let meta = e.path().symlink_metadata().unwrap();
            stock.push((e.path(), meta.permissions().mode() & 0o7777, meta.is_dir()));
        }
    }
    assert!(
        stock.iter().filter(|(_, _, dir)| !dir).count() >= 6,
        "stock iceoryx2 made too few files to be judged: {stock:?}"
    );
    for (path, mode, dir) in &stock {
        if path.to_string_lossy().ends_with(".global_mgmt") {
            // Stock iceoryx2's one shared counter (the next node number), which it makes 0666
            // on purpose (`enable_global_access`), with or without `dev_permissions`.
            continue;
        }
        if *dir {
            // Stock directories: the owner's, at most readable for the group.
            assert_eq!(mode & 0o027, 0, "{} is {mode:04o}", path.display());
        } else {
            assert_eq!(mode & 0o077, 0, "{} is {mode:04o}", path.display());
        }
    }

    // pinhole's files: payload group-readable, nothing world-accessible, nothing of stock's
    // modes leaked the other way.
    let mut ours = Vec::new();
    files(&pinhole_root, &mut ours);
    let data: Vec<_> = ours
        .iter()
        .filter(|(p, _, _)| p.extension().is_some_and(|e| e == "data"))
        .collect();
    assert!(!data.is_empty(), "{ours:?}");
    for (path, mode, _) in &data {
        assert_eq!(*mode, 0o640, "{}", path.display());
    }
    for (path, mode, _) in &ours {
        assert_eq!(mode & 0o007, 0, "{} is {mode:04o}", path.display());
    }
    assert!(ours
        .iter()
        .any(|(p, m, _)| p.extension().is_some_and(|e| e == "dynamic") && *m == 0o660));

    drop(frame);
    drop((subscriber, publisher));
    drop((
        stock_pub, stock_sub, _listener, _notifier, event, service, node,
    ));
    let _ = std::fs::remove_dir_all(&stock_root);
    let _ = std::fs::remove_dir_all(&pinhole_root);
}
