//! The stage graph: bounded lock-free queues between stages, pooled buffers, row-band workers.

pub mod sink;
