//! Recordings: a directory of DNG frames with a `recording.toml` index.
