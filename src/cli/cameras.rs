//! `pinhole cameras`: the cameras published on this machine.

use pinhole::share::list_cameras;

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    let cameras = list_cameras()?;
    if cameras.is_empty() {
        println!("no cameras are published on this machine");
        return Ok(());
    }
    println!(
        "{:<24} {:>8} {:>11} {:>7}",
        "CAMERA", "STATE", "SUBSCRIBERS", "LAYOUT"
    );
    for c in cameras {
        let state = if c.publishers > 0 { "live" } else { "gone" };
        println!(
            "{:<24} {:>8} {:>11} {:>7}",
            c.camera, state, c.subscribers, c.layout_version
        );
    }
    Ok(())
}
