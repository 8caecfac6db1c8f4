//! The `pinhole` command line: one subcommand per job, each in its own module under `cli/`.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "pinhole",
    version,
    about = "Camera capture with an on-device ISP"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replay a recording (directory with recording.toml, one DNG, or a directory of DNGs)
    /// through the ISP and report frames, fps and per-stage timing.
    Replay(cli::replay::Args),
    /// Develop one RAW (or 8-bit RGB) file through the ISP into a PNG/JPEG.
    Develop(cli::develop::Args),
    /// Time the full ISP chain on a synthetic or recorded frame.
    Bench(cli::bench::Args),
    /// Render a synthetic recording with ground truth.
    Synth(cli::synth::Args),
    /// Calibrate a camera from chessboard images.
    Calibrate(cli::calibrate::Args),
    /// Image-quality report: demosaic CPSNR, denoise PSNR, colour error, AWB error.
    Quality(cli::quality::Args),
    /// Record a V4L2 camera's RAW frames to a recording (DNG frames + recording.toml).
    Record(cli::record::Args),
    /// Run a configured pipeline and publish frames over iceoryx2 until stopped.
    Run(cli::run::Args),
    /// Reload the running daemon's config and wait for its answer (the unit's ExecReload=):
    /// exit 0 when applied, non-zero with the reason when refused or unanswered.
    Reload(cli::reload::Args),
    /// Receive frames published by `pinhole run`.
    Subscribe(cli::subscribe::Args),
    /// List the cameras being published on this machine.
    Cameras(cli::cameras::Args),
    /// Replay at full speed into the publisher and a subscriber process for a long time;
    /// fail if a frame is lost or RSS, descriptors or shared memory grow.
    Soak(cli::soak::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // iceoryx2 warns that it runs on its default config, which is what we want; keep its
    // errors, and let IOX2_LOG_LEVEL override for debugging.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let result = match cli.command {
        Command::Replay(a) => cli::replay::run(a),
        Command::Develop(a) => cli::develop::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Synth(a) => cli::synth::run(a),
        Command::Calibrate(a) => cli::calibrate::run(a),
        Command::Quality(a) => cli::quality::run(a),
        Command::Record(a) => cli::record::run(a),
        Command::Run(a) => cli::run::run(a),
        Command::Reload(a) => cli::reload::run(a),
        Command::Subscribe(a) => cli::subscribe::run(a),
        Command::Cameras(a) => cli::cameras::run(a),
        Command::Soak(a) => cli::soak::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pinhole: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
