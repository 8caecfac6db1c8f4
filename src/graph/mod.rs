//! The stage graph: bounded lock-free queues between stages, pooled buffers, row-band workers.
//! `pipeline` is the running graph; `source` replays recordings; `sinks` are the in-process
//! destinations; `sink` is the contract every destination (shared memory too) implements;
//! `recalibrate` hands a changed calibration file to a running graph.

pub mod bands;
pub mod link;
pub mod pipeline;
pub mod pool;
pub mod recalibrate;
pub mod sink;
pub mod sinks;
pub mod source;
pub mod stats;
