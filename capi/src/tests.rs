//! The committed header is what cbindgen makes of this crate, and it asserts the documented
//! layout numbers; the entry points refuse NULLs with a message.

use std::path::{Path, PathBuf};

use super::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn generated_header() -> String {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config =
        cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("capi/cbindgen.toml");
    let mut text = Vec::new();
    cbindgen::Builder::new()
        .with_config(config)
        .with_src(dir.join("src/lib.rs"))
        .with_src(dir.join("src/header.rs"))
        .generate()
        .expect("cbindgen could not read capi/src")
        .write(&mut text);
    String::from_utf8(text).expect("UTF-8 header")
}

#[test]
fn include_pinhole_h_is_current() {
    let path = repo().join("include/pinhole.h");
    let fresh = generated_header();
    if std::env::var_os("PINHOLE_BLESS").is_some() {
        std::fs::write(&path, &fresh).expect("write include/pinhole.h");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == fresh,
        "include/pinhole.h is stale (or missing): it is not what cbindgen makes of capi/src. \
         Refresh it with `PINHOLE_BLESS=1 cargo test -p pinhole-capi --lib` and commit it."
    );
}

#[test]
fn the_header_asserts_the_documented_layout() {
    let header = generated_header();
    let doc =
        std::fs::read_to_string(repo().join("notes/wire-format.md")).expect("notes/wire-format.md");
    for (name, (size, fields)) in [
        ("pinhole_header", header::tests::FRAME_HEADER),
        ("pinhole_camera_model", header::tests::CAMERA_MODEL),
    ] {
        let line = format!("PINHOLE_STATIC_ASSERT(sizeof({name}) == {size},");
        assert!(header.contains(&line), "the header lacks `{line}`");
        for &(field, offset, len) in fields {
            let line = format!(
                "PINHOLE_STATIC_ASSERT(offsetof({name}, {field}) == {offset} && sizeof((({name} *)0)->{field}) == {len},"
            );
            assert!(header.contains(&line), "the header lacks `{line}`");
            let row = format!("| `{field}` | {offset} | {len} |");
            assert!(
                doc.contains(&row),
                "notes/wire-format.md: no row starting `{row}` for {name}"
            );
        }
    }
}

fn last_error() -> String {
    // SAFETY: pinhole_last_error never returns NULL, and the string lives until our next call.
    unsafe { CStr::from_ptr(pinhole_last_error()) }
        .to_string_lossy()
        .into_owned()
}

#[test]
fn nulls_and_bad_names_are_refused_with_a_message() {
    let mut sub: *mut pinhole_subscriber = std::ptr::dangling_mut();
    // SAFETY: NULL camera, valid out-pointer.
    let rc = unsafe { pinhole_subscriber_open(std::ptr::null(), &mut sub) };
    assert_eq!(rc, PINHOLE_ERR_INVALID_ARGUMENT as c_int);
    assert!(sub.is_null(), "a failed open leaves *out NULL");
    assert_eq!(last_error(), "camera is NULL");
    // SAFETY: a valid name, NULL out-pointer.
    let rc = unsafe { pinhole_subscriber_open(c"cam0".as_ptr(), std::ptr::null_mut()) };
    assert_eq!(rc, PINHOLE_ERR_INVALID_ARGUMENT as c_int);
    assert_eq!(last_error(), "out is NULL");
    // SAFETY: valid pointers.
    let rc = unsafe { pinhole_subscriber_open(c"a/b".as_ptr(), &mut sub) };
    assert_eq!(rc, PINHOLE_ERR_INVALID_ARGUMENT as c_int);
    assert!(
        last_error().contains("camera name `a/b`"),
        "{}",
        last_error()
    );
    // SAFETY: valid pointers.
    let rc = unsafe { pinhole_subscriber_open_with(c"cam0".as_ptr(), 6, &mut sub) };
    assert_eq!(rc, PINHOLE_ERR_INVALID_ARGUMENT as c_int);
    assert!(
        last_error().contains("unknown flags 0x6"),
        "{}",
        last_error()
    );

    let mut frame: *mut pinhole_frame = std::ptr::null_mut();
    // SAFETY: NULL subscriber.
    let rc = unsafe { pinhole_subscriber_next(std::ptr::null_mut(), 0, &mut frame) };
    assert_eq!(rc, PINHOLE_ERR_INVALID_ARGUMENT as c_int);
    assert_eq!(last_error(), "subscriber is NULL");
    let mut enc: *mut pinhole_encoded_subscriber = std::ptr::null_mut();
    // SAFETY: valid pointers; a codec number C may pass but no pinhole_codec names.
    let rc = unsafe { pinhole_encoded_open(c"cam0".as_ptr(), 7, &mut enc) };
    assert_eq!(rc, PINHOLE_ERR_INVALID_ARGUMENT as c_int);
    assert!(last_error().starts_with("codec 7:"), "{}", last_error());
    // SAFETY: NULL frame: accessors answer 0 and say why.
    assert_eq!(unsafe { pinhole_frame_width(std::ptr::null()) }, 0);
    assert_eq!(last_error(), "frame is NULL");
    // SAFETY: NULL handles are allowed and do nothing.
    unsafe {
        pinhole_frame_release(std::ptr::null_mut());
        pinhole_subscriber_close(std::ptr::null_mut());
    }
    // The message is per thread: another thread has none.
    let other = std::thread::spawn(last_error).join().unwrap();
    assert_eq!(other, "");
}

#[test]
fn a_panic_is_a_status_not_an_unwind() {
    let rc = guard(|| panic!("boom"));
    assert_eq!(rc, PINHOLE_ERR_INTERNAL as c_int);
    assert!(last_error().contains("boom"), "{}", last_error());
    assert_eq!(guard_value(7u32, || panic!("bang")), 7);
    assert!(last_error().contains("bang"));
}

#[test]
fn status_names_and_versions() {
    for code in -10..=1 {
        // SAFETY: static NUL-terminated strings.
        let name = unsafe { CStr::from_ptr(pinhole_status_name(code)) };
        assert!(name.to_str().unwrap().starts_with("PINHOLE_"), "{code}");
        assert_ne!(name.to_str().unwrap(), "PINHOLE_UNKNOWN_STATUS", "{code}");
    }
    assert_eq!(pinhole_layout_version(), PINHOLE_LAYOUT_VERSION);
    // SAFETY: a static NUL-terminated string.
    let v = unsafe { CStr::from_ptr(pinhole_library_version()) };
    assert_eq!(v.to_str().unwrap(), env!("CARGO_PKG_VERSION"));
}

#[test]
fn the_pkg_config_file_has_this_version() {
    let pc =
        std::fs::read_to_string(repo().join("packaging/pinhole.pc")).expect("packaging/pinhole.pc");
    let version = pc.lines().find_map(|l| l.strip_prefix("Version: "));
    assert_eq!(
        version,
        Some(env!("CARGO_PKG_VERSION")),
        "packaging/pinhole.pc: Version"
    );
    assert!(
        pc.contains("Libs: -L${libdir} -lpinhole"),
        "packaging/pinhole.pc: Libs"
    );
}
