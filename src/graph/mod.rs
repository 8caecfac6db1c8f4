//! The stage graph: bounded lock-free queues between stages, pooled buffers, row-band workers.
//! `pipeline` is the running graph (its sources are `crate::sources`); `sinks` are the in-process
//! destinations; `sink` is the contract every destination (shared memory too) implements;
//! `recalibrate` hands a changed calibration file to a running graph.

pub mod bands;
pub mod link;
pub mod pipeline;
pub mod pool;
pub mod recalibrate;
pub mod sink;
pub mod sinks;
pub mod stats;
