//! Live V4L2 capture (the `v4l2` feature).
