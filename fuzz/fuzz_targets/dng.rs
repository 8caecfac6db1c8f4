//! The whole DNG decode path on arbitrary bytes: the TIFF reader, the DNG interpretation, our
//! unpacker, the rawler and rawloader fallbacks for compressed data, then (for small frames)
//! the ISP plan and a full develop, so that hostile metadata (levels, matrices, neutral) meets
//! the kernels too. Anything but a clean `Result` is a bug.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pinhole::config::IspConfig;
use pinhole::graph::bands::BandPool;
use pinhole::isp::plan::IspPlan;
use std::path::Path;
use std::sync::{Arc, OnceLock};

/// Frames up to this many pixels are developed as well as decoded (bigger ones would only
/// slow the fuzzer down without reaching new code).
const DEVELOP_PIXELS: usize = 64 * 64;

fn pool() -> &'static Arc<BandPool> {
    static POOL: OnceLock<Arc<BandPool>> = OnceLock::new();
    POOL.get_or_init(|| Arc::new(BandPool::new(1)))
}

fuzz_target!(|data: &[u8]| {
    let Ok(frame) = pinhole::raw::decode_bytes(data, Path::new("fuzz.dng")) else {
        return;
    };
    assert_eq!(
        frame.data.len(),
        frame.width * frame.height * frame.layout.samples_per_pixel(),
        "decoded sample count does not match the frame size"
    );
    if frame.width * frame.height > DEVELOP_PIXELS {
        return;
    }
    let Ok(plan) = IspPlan::new(&IspConfig::default(), &frame.image(), None, 1) else {
        return;
    };
    if let Ok(rgb) = plan.develop_frame(&pool().runner(), &frame) {
        assert_eq!(rgb.data.len(), rgb.width * rgb.height * 3);
    }
});
