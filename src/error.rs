//! One error type for the library. Every message names the thing that is wrong (a file, a
//! config key, a camera) and, where it can, what to do about it.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that is not what it claims to be, or that this tool cannot read.
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    /// A config key or command-line value that is out of range or malformed.
    #[error("config `{key}`: {message}")]
    Config { key: String, message: String },
    /// Input (image, sizes, points) that cannot be processed.
    #[error("{0}")]
    Invalid(String),
    /// A well-formed input this build does not handle.
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// Calibration or geometry that cannot be solved.
    #[error("geometry: {0}")]
    Geometry(String),
    /// A tag or field the operation needs is absent from the input's metadata (for example
    /// AsShotNeutral for as-shot white balance); callers may fall back.
    #[error("missing {tag}: {what}")]
    MissingMetadata { tag: &'static str, what: String },
    /// Shared-memory transport (iceoryx2) failures.
    #[error("sharing: {0}")]
    Share(String),
    /// A subscriber asked for a camera nobody publishes.
    #[error("no camera `{camera}` is being published on this machine ({available}); start `pinhole run` or check `pinhole cameras`")]
    NoSuchCamera { camera: String, available: String },
    /// This user may not open the daemon's shared memory (not in the daemon's group); the
    /// message says which group to join.
    #[error("{0}")]
    AccessDenied(String),
    /// The publisher of a camera went away (stopped or crashed).
    #[error(
        "camera `{camera}`: the publishing daemon is gone; restart `pinhole run` and reconnect"
    )]
    DaemonGone { camera: String },
    /// A binding's caller keeps as many frames as a subscriber may hold (`HeldFrame`).
    #[error("camera `{camera}`: {held} frames are still held, the most a subscriber may keep; release one before taking the next (pinhole_frame_release in C, dropping the Frame in C++ and Rust, frame.release() or the end of its `with` block in Python, where arrays taken from it hold it too)")]
    FramesHeld { camera: String, held: usize },

    /// Daemon and library disagree on the shared-memory layout.
    #[error("camera `{camera}`: the daemon publishes layout version {daemon}, this library reads version {library}; rebuild the subscriber against the daemon's pinhole version")]
    VersionMismatch {
        camera: String,
        daemon: String,
        library: u32,
    },
}

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Format {
            path: path.into(),
            message: message.into(),
        }
    }

    pub fn config(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Config {
            key: key.into(),
            message: message.into(),
        }
    }
}
