//! Zero-copy sharing over iceoryx2: the publisher the daemon uses, and the subscriber library.
