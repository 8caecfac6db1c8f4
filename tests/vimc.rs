//! Live capture through a media-controller pipeline: the kernel's `vimc` driver (the virtual
//! pipeline libcamera's own tests use), which `tools/vivid/vimc-test.sh` loads in a qemu VM
//! before running this binary there with `PINHOLE_VIMC=1`. Its "Sensor A" starts at RGB888,
//! so "Raw Capture 0" streams Bayer only after pinhole has set the sensor's pad: the same
//! work a Raspberry Pi's CSI camera needs. On a machine without vimc, every test says it was
//! not run and returns; `.ci/run` runs them in the VM, where they must pass.
#![cfg(feature = "v4l2")]

mod live_common;

use std::os::fd::AsRawFd;
use std::path::Path;

use live_common::{check_bars, check_bars_order, develop, next, quiet, settled};
use pinhole::config::{ControlValue, V4l2Config};
use pinhole::frame::SampleLayout;
use pinhole::sources::buffer::StreamFormat;
use pinhole::sources::fourcc::{self, PixelKind};
use pinhole::sources::mc;
use pinhole::sources::v4l2::media::{self, PadFormat};
use pinhole::sources::v4l2::{device, ioctl, V4l2Source};

const RAW0: &str = "/dev/video0";
const SENSOR_A: &str = "/dev/v4l-subdev0";

fn in_vm() -> bool {
    live_common::in_vm("PINHOLE_VIMC", "vimc", "tools/vivid/vimc-test.sh")
}

/// vimc's state after loading: the sensor at RGB888 and the node at RGB24, which cannot
/// stream raw (STREAMON gives EPIPE). Each test starts from it.
fn reset_to_default() {
    let sd = media::open_node(Path::new(SENSOR_A)).expect("Sensor A's sub-device");
    let rgb888 = mc::bus_code("RGB888_1X24").unwrap();
    media::set_pad_format(
        sd.as_raw_fd(),
        0,
        PadFormat {
            code: rgb888,
            width: 640,
            height: 480,
        },
    )
    .expect("resetting the sensor pad");
    let node = device::open(Path::new(RAW0)).unwrap();
    let rgb3 = fourcc::parse("RGB3").unwrap();
    ioctl::set_format(node.handle.fd(), node.info.caps.buf_type(), rgb3, 640, 480).unwrap();
}

fn config(format: Option<&str>, size: Option<&str>) -> V4l2Config {
    let mut c = V4l2Config {
        device: Some(RAW0.into()),
        format: format.map(Into::into),
        size: size.map(Into::into),
        ..V4l2Config::default()
    };
    for (k, v) in [
        ("horizontal_flip", ControlValue::Bool(false)),
        ("vertical_flip", ControlValue::Bool(false)),
        ("test_pattern", ControlValue::Name("75% Colorbar".into())),
        ("brightness", ControlValue::Int(128)),
        ("contrast", ControlValue::Int(128)),
        ("saturation", ControlValue::Int(128)),
        ("hue", ControlValue::Int(0)),
        // The text vimc draws over the picture would hide the bars.
        ("show_information", ControlValue::Name("None".into())),
    ] {
        c.controls.insert(k.into(), v);
    }
    c
}

fn sensor_code() -> PadFormat {
    let sd = media::open_node(Path::new(SENSOR_A)).unwrap();
    media::get_pad_format(sd.as_raw_fd(), 0).unwrap()
}

/// The Bayer formats the Raw Capture node lists that pinhole reads.
fn bayer_formats() -> Vec<u32> {
    let node = device::open(Path::new(RAW0)).unwrap();
    ioctl::enum_formats(node.handle.fd(), node.info.caps.buf_type())
        .unwrap()
        .into_iter()
        .map(|f| f.fourcc)
        .filter(|&c| {
            matches!(
                fourcc::classify(c),
                Some(PixelKind::Raw {
                    layout: SampleLayout::Cfa(_),
                    ..
                })
            )
        })
        .collect()
}

#[test]
fn every_bayer_format_streams_from_the_default_state_with_the_bars_in_order() {
    if !in_vm() {
        return;
    }
    let formats = bayer_formats();
    assert!(
        formats.len() >= 12,
        "vimc offers 4 orders at 8, 10 and 12 bits: {:?}",
        formats.iter().map(|&f| fourcc::name(f)).collect::<Vec<_>>()
    );
    for code in formats {
        let name = fourcc::name(code);
        reset_to_default();
        let mut src = V4l2Source::open(
            &config(Some(name.trim_end()), Some("640x480")),
            "vimc",
            quiet(),
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        // The sensor's pad now carries the bus code of the node's format.
        let pad = sensor_code();
        assert_eq!(
            Some(pad.code),
            mc::bus_code_for_pixel_format(code),
            "{name}: the sensor sends {}",
            mc::bus_name(pad.code)
        );
        assert_eq!((pad.width, pad.height), (640, 480));
        let c = settled(&mut src);
        check_bars(&develop(&src, &c), &format!("vimc {name}"));
    }
}

#[test]
fn without_a_format_the_deepest_raw_format_is_chosen_at_the_sensors_size() {
    if !in_vm() {
        return;
    }
    reset_to_default();
    let mut src = V4l2Source::open(&config(None, None), "vimc", quiet()).unwrap();
    let StreamFormat::Raw {
        width,
        height,
        meta,
        ..
    } = src.stream_format().clone()
    else {
        panic!("vimc's raw node gives RAW frames")
    };
    assert_eq!((width, height), (640, 480));
    assert_eq!(
        meta.bits_per_sample, 12,
        "vimc's deepest Bayer format is 12-bit"
    );
    let c = settled(&mut src);
    check_bars(&develop(&src, &c), "vimc default");
}

#[test]
fn sensor_controls_are_set_read_back_and_a_flip_mirrors_the_bars() {
    if !in_vm() {
        return;
    }
    reset_to_default();
    // Not vimc's default size: the debayer and scaler branch the sensor also feeds must be
    // given the new size, or STREAMON fails with EPIPE (vimc validates the whole graph).
    let mut cfg = config(Some("RGGB"), Some("320x240"));
    cfg.controls
        .insert("horizontal_flip".into(), ControlValue::Bool(true));
    cfg.controls
        .insert("saturation".into(), ControlValue::Int(140));
    let mut src = V4l2Source::open(&cfg, "vimc", quiet()).unwrap();
    let sd = media::open_node(Path::new(SENSOR_A)).unwrap();
    let controls = ioctl::query_controls(sd.as_raw_fd()).unwrap();
    let read = |key: &str| {
        let c = controls
            .iter()
            .find(|c| device::control_key(&c.name) == key)
            .unwrap_or_else(|| panic!("Sensor A has `{key}`"));
        ioctl::get_control(sd.as_raw_fd(), c.id, c.kind).unwrap()
    };
    assert_eq!(read("horizontal_flip"), 1);
    assert_eq!(read("saturation"), 140);
    // vimc's flips carry no MODIFY_LAYOUT flag: the colour filter order stays RGGB and the
    // picture is mirrored, so the bars come right to left.
    let StreamFormat::Raw { layout, .. } = src.stream_format() else {
        panic!("RAW")
    };
    assert_eq!(
        *layout,
        SampleLayout::Cfa(pinhole::frame::BayerPattern::Rggb)
    );
    let c = settled(&mut src);
    check_bars_order(&develop(&src, &c), "vimc hflip", true);
    // A change while streaming reaches the sub-device too.
    src.controls()
        .send(vec![("saturation".into(), ControlValue::Int(100))]);
    for _ in 0..3 {
        let _ = next(&mut src);
    }
    assert_eq!(read("saturation"), 100);
}

#[test]
fn a_mismatch_set_by_hand_is_repaired_and_an_impossible_format_is_refused() {
    if !in_vm() {
        return;
    }
    // The sensor at 8-bit GRBG 320x240, the node at 10-bit RGGB 640x480: STREAMON as it
    // stands would fail with EPIPE.
    let sd = media::open_node(Path::new(SENSOR_A)).unwrap();
    media::set_pad_format(
        sd.as_raw_fd(),
        0,
        PadFormat {
            code: mc::bus_code("SGRBG8_1X8").unwrap(),
            width: 320,
            height: 240,
        },
    )
    .unwrap();
    let node = device::open(Path::new(RAW0)).unwrap();
    let rg10 = fourcc::parse("RG10").unwrap();
    ioctl::set_format(node.handle.fd(), node.info.caps.buf_type(), rg10, 640, 480).unwrap();
    drop(node);
    let mut src = V4l2Source::open(&config(Some("RG10"), Some("640x480")), "vimc", quiet())
        .expect("pinhole sets the whole chain");
    assert_eq!(sensor_code().code, mc::bus_code("SRGGB10_1X10").unwrap());
    let c = next(&mut src);
    check_bars(&develop(&src, &c), "vimc repaired");
    drop(src);

    // vimc's node writes no MIPI-packed format, and no mode is 5000 wide.
    let e = V4l2Source::open(&config(Some("pRAA"), Some("640x480")), "vimc", quiet())
        .err()
        .expect("vimc cannot give pRAA");
    let m = e.to_string();
    assert!(
        m.contains("cannot give `pRAA`") && m.contains("SRGGB10_1X10"),
        "{m}"
    );
    let e = V4l2Source::open(&config(Some("RG10"), Some("5000x480")), "vimc", quiet())
        .err()
        .expect("no 5000x480 mode");
    let m = e.to_string();
    assert!(
        m.contains("no 5000x480 mode") && m.contains("16x16..4096x2160"),
        "{m}"
    );
}
