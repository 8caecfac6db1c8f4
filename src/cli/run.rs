//! `pinhole run`: the daemon (`pinhole::daemon`). Runs every configured camera and publishes
//! its frames and camera model over iceoryx2 until SIGINT or SIGTERM, then stops cleanly:
//! queued frames are finished, services are removed. SIGHUP reloads the config (ISP settings,
//! controls and calibration from the next frame; new stream settings restart that camera
//! only). Under systemd it speaks the notify protocol and logs to the journal.

use std::path::PathBuf;

use anyhow::Result;

#[derive(clap::Args)]
pub struct Args {
    /// TOML config; `config/pinhole.toml` replays a bundled recording in a loop.
    #[arg(long, default_value = "config/pinhole.toml")]
    pub config: PathBuf,
    /// Rename the camera (a config with one camera only).
    #[arg(long)]
    pub camera: Option<String>,
    /// Stop each camera after this many frames (default: until stopped).
    #[arg(long)]
    pub frames: Option<u64>,
}

pub fn run(a: Args) -> Result<()> {
    let outcome = pinhole::daemon::run(pinhole::daemon::RunOptions {
        config: a.config,
        camera: a.camera,
        frames: a.frames,
    })?;
    if outcome.stopped_by_signal {
        eprintln!("pinhole: stopped by signal");
    }
    Ok(())
}
