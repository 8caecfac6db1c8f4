//! Encoded outputs: `pinhole/<camera>/jpeg` (or `/png`) next to the raw frames, for consumers
//! that record or stream (a web view, a logger) rather than process pixels.
//!
//! Why a separate stream fed from the shared frames, not an encoder in the ISP graph: encoding
//! a 1080p JPEG costs as much as the whole ISP, and whoever needs compressed frames can live
//! with fewer of them. The daemon's encoder thread is an ordinary subscriber of the raw
//! frames (zero-copy, so it reads the very pixels the ISP wrote into shared memory); when it
//! falls behind it skips frames like any slow subscriber, and the ISP never waits for it. Each
//! encoded sample carries the raw frame's `FrameHeader` (same sequence, timestamps and
//! intrinsics), with the format code `FORMAT_JPEG` / `FORMAT_PNG` and stride 0.

use std::marker::PhantomData;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::header::{sequence_gap, FrameHeader, FORMAT_JPEG, FORMAT_PNG, LAYOUT_VERSION};
use super::{create_node, service_name, validate_camera_name, Ipc};
use crate::error::{Error, Result};

/// An encoded stream's codec.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Codec {
    Jpeg,
    Png,
}

impl Codec {
    /// The last part of the service name, and `pinhole subscribe --encoded`'s value.
    pub fn name(self) -> &'static str {
        match self {
            Codec::Jpeg => "jpeg",
            Codec::Png => "png",
        }
    }

    pub fn parse(s: &str) -> Option<Codec> {
        match s {
            "jpeg" | "jpg" => Some(Codec::Jpeg),
            "png" => Some(Codec::Png),
            _ => None,
        }
    }

    /// The `FrameHeader::format` code of its samples.
    pub fn format(self) -> u32 {
        match self {
            Codec::Jpeg => FORMAT_JPEG,
            Codec::Png => FORMAT_PNG,
        }
    }

    /// File extension for saved frames.
    pub fn extension(self) -> &'static str {
        match self {
            Codec::Jpeg => "jpg",
            Codec::Png => "png",
        }
    }
}

/// `pinhole/<camera>/jpeg` or `pinhole/<camera>/png`.
pub fn encoded_service_name(camera: &str, codec: Codec) -> String {
    format!("pinhole/{camera}/{}", codec.name())
}

/// Receives one camera's encoded stream.
pub struct EncodedSubscriber {
    port: IoxSubscriber<Ipc, [u8], FrameHeader>,
    listener: Listener<Ipc>,
    service: publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>,
    _event: event::PortFactory<Ipc>,
    node: Node<Ipc>,
    camera: String,
    codec: Codec,
    last_sequence: Option<u64>,
}

/// One encoded frame, read in place in shared memory.
pub struct EncodedFrame<'a> {
    sample: Sample<Ipc, [u8], FrameHeader>,
    gap: u64,
    _subscriber: PhantomData<&'a mut EncodedSubscriber>,
}

impl EncodedFrame<'_> {
    /// The raw frame's header, with the codec's format code and stride 0.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The encoded file bytes (a complete JPEG or PNG).
    pub fn bytes(&self) -> &[u8] {
        self.sample.payload()
    }

    /// Encoded frames missed just before this one (the encoder or this reader fell behind).
    pub fn gap(&self) -> u64 {
        self.gap
    }
}

impl EncodedSubscriber {
    /// Connects to `camera`'s `codec` stream. `NoSuchCamera`-style errors say that the daemon
    /// does not encode (the stream exists only with `output.encode` set).
    pub fn connect(camera: &str, codec: Codec) -> Result<Self> {
        validate_camera_name(camera)?;
        let node = create_node(&encoded_service_name(camera, codec))?;
        let name = service_name(&encoded_service_name(camera, codec))?;
        let service = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
            .map_err(|e| match e {
                PublishSubscribeOpenError::DoesNotExist => Error::Share(format!(
                    "camera `{camera}` has no {} stream: is it published, and does its config \
                     set output.encode = \"{}\"?",
                    codec.name(),
                    codec.name()
                )),
                e => Error::Share(format!(
                    "camera `{camera}`: cannot open the {} stream: {e:?}",
                    codec.name()
                )),
            })?;
        let fail = |what: &str, e: &dyn std::fmt::Debug| {
            Error::Share(format!(
                "camera `{camera}`: cannot {what} the {} stream: {e:?}",
                codec.name()
            ))
        };
        let port = service
            .subscriber_builder()
            .create()
            .map_err(|e| fail("subscribe to", &e))?;
        let ev = node
            .service_builder(&name)
            .event()
            .open()
            .map_err(|e| fail("open the event service of", &e))?;
        let listener = ev
            .listener_builder()
            .create()
            .map_err(|e| fail("listen on", &e))?;
        Ok(Self {
            port,
            listener,
            service,
            _event: ev,
            node,
            camera: camera.to_owned(),
            codec,
            last_sequence: None,
        })
    }

    /// Blocks until an encoded frame arrives or `timeout` passes (`Ok(None)`); `DaemonGone`
    /// when nobody publishes the stream any more.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Option<EncodedFrame<'_>>> {
        let deadline = Instant::now() + timeout;
        loop {
            let received = self.port.receive().map_err(|e| {
                Error::Share(format!(
                    "camera `{}`: cannot receive from the {} stream: {e:?}",
                    self.camera,
                    self.codec.name()
                ))
            })?;
            if let Some(sample) = received {
                let h = *sample.user_header();
                if h.layout_version != LAYOUT_VERSION {
                    return Err(Error::VersionMismatch {
                        camera: self.camera.clone(),
                        daemon: h.layout_version.to_string(),
                        library: LAYOUT_VERSION,
                    });
                }
                h.validate_encoded(self.codec.format(), sample.payload().len())?;
                let gap = sequence_gap(&mut self.last_sequence, h.sequence);
                return Ok(Some(EncodedFrame {
                    sample,
                    gap,
                    _subscriber: PhantomData,
                }));
            }
            let now = Instant::now();
            if now >= deadline {
                let _ = self.node.try_cleanup_dead_nodes();
                if self.service.dynamic_config().number_of_publishers() == 0 {
                    return Err(Error::DaemonGone {
                        camera: self.camera.clone(),
                    });
                }
                return Ok(None);
            }
            self.listener
                .timed_wait(|_| {}, deadline - now)
                .map_err(|e| Error::Share(format!("waiting for an encoded frame: {e:?}")))?;
        }
    }
}

#[cfg(feature = "daemon")]
pub use encoder::{spawn_encoder, EncoderOptions, EncoderReport};

#[cfg(feature = "daemon")]
mod encoder {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use std::thread::JoinHandle;
    use std::time::Duration;

    use iceoryx2::prelude::*;

    use super::{encoded_service_name, Codec};

    /// Samples of an encoded stream a subscriber may hold at once (`EncodedFrame` borrows
    /// its subscriber, so one).
    const MAX_BORROWED: usize = 1;
    use crate::config::Encoding;
    use crate::error::{Error, Result};
    use crate::graph::sinks::encode_into;
    use crate::share::header::FrameHeader;
    use crate::share::{create_publisher_node, monotonic_ns, service_name, Subscriber};

    /// What the daemon's encoder thread does.
    #[derive(Clone, Debug)]
    pub struct EncoderOptions {
        pub camera: String,
        pub codec: Codec,
        pub jpeg_quality: u8,
        /// Largest encoded frame accepted; a frame that encodes larger is skipped and counted.
        pub max_bytes: usize,
        /// Subscribers of the encoded stream.
        pub max_subscribers: usize,
    }

    /// What the encoder did, returned when it ends.
    #[derive(Clone, Debug, Default, PartialEq, Eq)]
    pub struct EncoderReport {
        pub frames_encoded: u64,
        /// Frames it did not get to (it was behind) or could not encode.
        pub frames_skipped: u64,
        pub error: Option<String>,
    }

    /// Starts the encoder thread: it subscribes to `camera`'s frames (waiting for the
    /// publisher to come up), encodes each frame it gets and publishes it on the codec's
    /// stream, until `stop` is set. `log` gets a line on errors.
    pub fn spawn_encoder(
        opts: EncoderOptions,
        stop: Arc<AtomicBool>,
        log: impl Fn(String) + Send + 'static,
    ) -> std::io::Result<JoinHandle<EncoderReport>> {
        std::thread::Builder::new()
            .name("pinhole-encode".into())
            .spawn(move || {
                let mut report = EncoderReport::default();
                if let Err(e) = run(&opts, &stop, &mut report) {
                    log(format!("{} encoder stopped: {e}", opts.codec.name()));
                    report.error = Some(e.to_string());
                }
                report
            })
    }

    fn share_err(what: &str, e: impl std::fmt::Debug) -> Error {
        Error::Share(format!("{what}: {e:?}"))
    }

    fn run(opts: &EncoderOptions, stop: &AtomicBool, report: &mut EncoderReport) -> Result<()> {
        // The frames service appears once the graph's last stage has made its publisher; until
        // all its services are made, `connect` says there is no such camera.
        let mut frames = loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            match Subscriber::connect(&opts.camera) {
                Ok(s) => break s,
                Err(Error::NoSuchCamera { .. }) | Err(Error::DaemonGone { .. }) => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(e) => return Err(e),
            }
        };
        let node = create_publisher_node(&encoded_service_name(&opts.camera, opts.codec))?;
        let name = service_name(&encoded_service_name(&opts.camera, opts.codec))?;
        let service = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(2)
            .subscriber_max_borrowed_samples(MAX_BORROWED)
            .max_subscribers(opts.max_subscribers)
            .max_publishers(1)
            .max_nodes(opts.max_subscribers + 4)
            .open_or_create()
            .map_err(|e| share_err("cannot open or create the encoded stream", e))?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(opts.max_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| share_err("cannot create the encoded publisher", e))?;
        let event = node
            .service_builder(&name)
            .event()
            .max_notifiers(1)
            .max_listeners(opts.max_subscribers)
            .max_nodes(opts.max_subscribers + 4)
            .open_or_create()
            .map_err(|e| share_err("cannot open or create the encoded event service", e))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| share_err("cannot create the encoded notifier", e))?;
        let encoding = match opts.codec {
            Codec::Jpeg => Encoding::Jpeg,
            Codec::Png => Encoding::Png,
        };
        let mut buf = Vec::with_capacity(opts.max_bytes);
        let mut last_cleanup = monotonic_ns();
        while !stop.load(Ordering::Relaxed) {
            let frame = match frames.next_frame(Duration::from_millis(100)) {
                Ok(Some(f)) => f,
                Ok(None) => continue,
                // The graph has ended (frame limit, error): nothing more will come.
                Err(Error::DaemonGone { .. }) => return Ok(()),
                Err(e) => return Err(e),
            };
            report.frames_skipped += frame.gap();
            let mut header = *frame.header();
            let encoded = encode_into(
                frame.pixels(),
                header.width,
                header.height,
                encoding,
                opts.jpeg_quality,
                &mut buf,
            );
            drop(frame);
            if encoded.is_err() || buf.len() > opts.max_bytes {
                report.frames_skipped += 1;
                continue;
            }
            header.format = opts.codec.format();
            header.stride = 0;
            header.publish_monotonic_ns = monotonic_ns();
            let mut sample = publisher
                .loan_slice_uninit(buf.len())
                .map_err(|e| share_err("cannot loan an encoded sample", e))?;
            *sample.user_header_mut() = header;
            let sample = sample.write_from_slice(&buf);
            sample
                .send()
                .map_err(|e| share_err("cannot send an encoded frame", e))?;
            let _ = notifier.notify();
            report.frames_encoded += 1;
            let now = monotonic_ns();
            if now.saturating_sub(last_cleanup) > 1_000_000_000 {
                last_cleanup = now;
                let _ = node.try_cleanup_dead_nodes();
            }
        }
        Ok(())
    }
}
