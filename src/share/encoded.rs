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

use super::header::{
    sequence_gap, FrameHeader, FORMAT_H264, FORMAT_JPEG, FORMAT_PNG, LAYOUT_VERSION,
};
use super::{create_node, service_name, validate_camera_name, Ipc};
use crate::error::{Error, Result};

/// An encoded stream's codec.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Codec {
    Jpeg,
    Png,
    /// H.264 access units (Annex B), one per frame; see `FORMAT_H264`.
    H264,
}

impl Codec {
    /// The last part of the service name, and `pinhole subscribe --encoded`'s value.
    pub fn name(self) -> &'static str {
        match self {
            Codec::Jpeg => "jpeg",
            Codec::Png => "png",
            Codec::H264 => "h264",
        }
    }

    pub fn parse(s: &str) -> Option<Codec> {
        match s {
            "jpeg" | "jpg" => Some(Codec::Jpeg),
            "png" => Some(Codec::Png),
            "h264" | "h.264" => Some(Codec::H264),
            _ => None,
        }
    }

    /// The `FrameHeader::format` code of its samples.
    pub fn format(self) -> u32 {
        match self {
            Codec::Jpeg => FORMAT_JPEG,
            Codec::Png => FORMAT_PNG,
            Codec::H264 => FORMAT_H264,
        }
    }

    /// File extension for saved frames.
    pub fn extension(self) -> &'static str {
        match self {
            Codec::Jpeg => "jpg",
            Codec::Png => "png",
            Codec::H264 => "h264",
        }
    }
}

/// `pinhole/<camera>/jpeg`, `/png` or `/h264`.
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
    /// H.264: the last access-unit number (`FrameHeader::reserved`).
    last_unit: Option<u32>,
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

    /// The encoded bytes: a complete JPEG or PNG file, or one H.264 access unit.
    pub fn bytes(&self) -> &[u8] {
        self.sample.payload()
    }

    /// Encoded frames missed just before this one (the encoder or this reader fell behind).
    /// For H.264, access units this reader missed (the encoder's skipped raw frames do not
    /// count): after one, P-frames cannot be decoded until the next IDR.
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
            last_unit: None,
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
                let mut gap = sequence_gap(&mut self.last_sequence, h.sequence);
                if self.codec == Codec::H264 {
                    // Raw frames the encoder skipped leave the stream intact; what matters to a
                    // decoder is a missed access unit.
                    gap = match self.last_unit {
                        Some(last) => h.reserved.wrapping_sub(last).wrapping_sub(1) as u64,
                        None => 0,
                    };
                    self.last_unit = Some(h.reserved);
                }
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
    use crate::share::h264::H264Options;
    use crate::share::header::FrameHeader;
    use crate::share::{create_publisher_node, monotonic_ns, service_name, Subscriber};

    /// What turns a frame into a sample's bytes.
    enum FrameEncoder {
        Image(Encoding),
        /// Made at the first frame (its size is the header's) and again if the size changes.
        #[cfg(feature = "h264")]
        H264(Option<Box<H264State>>),
    }

    #[cfg(feature = "h264")]
    struct H264State {
        enc: crate::share::h264::H264Encoder,
        /// Access units since the last IDR.
        since_idr: u32,
        /// Subscribers of the h264 stream at the last frame: a rise means a reader that needs
        /// an IDR to start decoding.
        subscribers: usize,
        /// The last access unit was not sent: the references after it are broken, so the
        /// next one is an IDR.
        need_idr: bool,
    }

    impl FrameEncoder {
        /// The frame just encoded was not sent.
        fn skipped(&mut self) {
            #[cfg(feature = "h264")]
            if let FrameEncoder::H264(Some(s)) = self {
                s.need_idr = true;
            }
        }
    }

    /// What the daemon's encoder thread does.
    #[derive(Clone, Debug)]
    pub struct EncoderOptions {
        pub camera: String,
        pub codec: Codec,
        pub jpeg_quality: u8,
        /// The H.264 encoder's settings (`Codec::H264`).
        pub h264: H264Options,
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
            // A late H.264 reader could not decode an old P-frame; it waits for the IDR its
            // arrival causes instead.
            .history_size(if opts.codec == Codec::H264 { 0 } else { 1 })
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
        let mut encoder = match opts.codec {
            Codec::Jpeg => FrameEncoder::Image(Encoding::Jpeg),
            Codec::Png => FrameEncoder::Image(Encoding::Png),
            #[cfg(feature = "h264")]
            Codec::H264 => FrameEncoder::H264(None),
            #[cfg(not(feature = "h264"))]
            Codec::H264 => {
                return Err(Error::Invalid(
                    "output.encode = \"h264\": this pinhole was built without the H.264 \
                     encoder; build it with `--features h264`"
                        .into(),
                ))
            }
        };
        // H.264 access units sent (`FrameHeader::reserved` of each).
        let mut units: u32 = 0;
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
            let encoded = match &mut encoder {
                FrameEncoder::Image(encoding) => encode_into(
                    frame.pixels(),
                    header.width,
                    header.height,
                    *encoding,
                    opts.jpeg_quality,
                    &mut buf,
                ),
                #[cfg(feature = "h264")]
                FrameEncoder::H264(state) => {
                    let subscribers = service.dynamic_config().number_of_subscribers();
                    encode_h264(opts, state, &header, frame.pixels(), subscribers, &mut buf)
                }
            };
            drop(frame);
            if let Err(e) = &encoded {
                // A frame size openh264 refuses will not change by itself: stop with the reason
                // in the log rather than skip every frame silently.
                if opts.codec == Codec::H264 && report.frames_encoded == 0 {
                    return Err(Error::Invalid(e.to_string()));
                }
            }
            if encoded.is_err() || buf.len() > opts.max_bytes {
                report.frames_skipped += 1;
                encoder.skipped();
                continue;
            }
            header.format = opts.codec.format();
            header.stride = 0;
            if opts.codec == Codec::H264 {
                header.reserved = units;
                units = units.wrapping_add(1);
            }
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

    /// One frame through the H.264 encoder into `buf`: an IDR at the first frame, every
    /// `keyframe_interval` frames, when a subscriber has connected since the last frame, and
    /// after an access unit that was not sent (`H264State::need_idr`).
    #[cfg(feature = "h264")]
    fn encode_h264(
        opts: &EncoderOptions,
        state: &mut Option<Box<H264State>>,
        header: &FrameHeader,
        pixels: &[u8],
        subscribers: usize,
        buf: &mut Vec<u8>,
    ) -> Result<()> {
        use crate::share::h264::H264Encoder;
        if state
            .as_ref()
            .is_none_or(|s| s.enc.size() != (header.width, header.height))
        {
            *state = None;
            *state = Some(Box::new(H264State {
                enc: H264Encoder::new(header.width, header.height, &opts.h264)?,
                since_idr: 0,
                subscribers,
                need_idr: false,
            }));
        }
        let Some(s) = state.as_mut() else {
            return Ok(());
        };
        let force = s.need_idr
            || subscribers > s.subscribers
            || s.since_idr + 1 >= opts.h264.keyframe_interval;
        s.subscribers = subscribers;
        let idr = s.enc.encode(pixels, force, buf)?;
        s.since_idr = if idr { 0 } else { s.since_idr + 1 };
        s.need_idr = false;
        Ok(())
    }
}
