//! Subcommands. Each module has an `Args` (clap) and a `run`.

pub mod bench;
pub mod calibrate;
pub mod cameras;
pub mod develop;
pub mod isp_flags;
pub mod quality;
pub mod record;
pub mod record_mcap;
pub mod reload;
pub mod replay;
pub mod run;
pub mod soak;
pub mod subscribe;
pub mod synth;
