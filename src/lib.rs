//! pinhole: a camera-capture daemon with an on-device ISP.
//!
//! Start at `ARCHITECTURE.md` for the map. With `default-features = false, features =
//! ["subscriber"]` only the subscriber library (`share::subscriber`) is built.

#[cfg(feature = "subscriber")]
pub mod clock;
pub mod error;
#[cfg(feature = "subscriber")]
pub mod share;

#[cfg(feature = "daemon")]
pub mod app;
#[cfg(feature = "daemon")]
pub mod bench_input;
#[cfg(feature = "daemon")]
pub mod calib;
#[cfg(feature = "daemon")]
pub mod config;
#[cfg(feature = "daemon")]
pub mod daemon;
#[cfg(feature = "daemon")]
pub mod frame;
#[cfg(feature = "daemon")]
pub mod geometry;
#[cfg(feature = "daemon")]
pub mod graph;
#[cfg(feature = "daemon")]
pub mod isp;
#[cfg(feature = "daemon")]
pub mod mcap_file;
#[cfg(feature = "daemon")]
pub mod metrics;
#[cfg(feature = "daemon")]
pub mod panic_guard;
#[cfg(feature = "daemon")]
pub mod quality;
#[cfg(feature = "daemon")]
pub mod raw;
#[cfg(feature = "daemon")]
pub mod recording;
#[cfg(feature = "daemon")]
pub mod ros2;
#[cfg(feature = "daemon")]
pub mod soak;
#[cfg(feature = "daemon")]
pub mod sources;
#[cfg(feature = "daemon")]
pub mod synth;
#[cfg(feature = "daemon")]
pub mod view;

pub use error::{Error, Result};
