//! One camera's bridge thread: reads the shared streams as an ordinary subscriber and fills
//! the camera's [`Feed`] (and, with a Foxglove server, its channels).
//!
//! It holds a reconnecting raw-frame subscriber for the camera model (and for the frames when
//! there is no JPEG stream) and, when the camera has one, a subscriber of
//! `pinhole/<camera>/jpeg`, looked for again every [`ENCODED_RETRY`] while absent (a reload may
//! switch `output.encode` on). Every wait is at most [`SLICE`], so `stop` ends it promptly.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ::foxglove::bytes::Bytes;

use super::foxglove::CameraChannels;
use super::{Feed, PreviewSource, FALLBACK_FPS, FALLBACK_QUALITY};
use crate::config::Encoding;
use crate::error::Error;
use crate::graph::sinks::encode_into;
use crate::share::{Codec, EncodedSubscriber, SubscribeOptions, Subscriber};

/// Longest wait of the loop between looks at `stop` and the once-a-second work.
const SLICE: Duration = Duration::from_millis(100);
/// How often a missing camera is looked for.
const CONNECT_RETRY: Duration = Duration::from_millis(500);
/// How often a missing JPEG stream is looked for.
const ENCODED_RETRY: Duration = Duration::from_secs(2);
/// Calibration and status go to Foxglove this often (a client that joins gets them within
/// a second; both are a few hundred bytes).
const META_INTERVAL: Duration = Duration::from_secs(1);

/// Starts `feed`'s bridge; it runs until `stop` is set.
pub fn spawn(
    feed: Arc<Feed>,
    foxglove: Option<Arc<::foxglove::Context>>,
    stop: Arc<AtomicBool>,
    log: impl Fn(String) + Send + 'static,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("pinhole-view".into())
        .spawn(move || {
            let channels = foxglove.map(|ctx| CameraChannels::new(&ctx, feed.name()));
            let channels = match channels.transpose() {
                Ok(c) => c,
                Err(e) => {
                    log(format!("no Foxglove channels for this camera: {e}"));
                    None
                }
            };
            Bridge {
                feed: &feed,
                channels: channels.as_ref(),
                log: &log,
                last_error: String::new(),
                buf: Vec::new(),
                last_encode: None,
            }
            .run(&stop);
            if let Some(c) = channels {
                c.close();
            }
        })
}

struct Bridge<'a> {
    feed: &'a Feed,
    channels: Option<&'a CameraChannels>,
    log: &'a dyn Fn(String),
    /// The last error logged, so that a camera that keeps failing the same way logs it once.
    last_error: String,
    /// The fallback encoder's output, reused.
    buf: Vec<u8>,
    last_encode: Option<Instant>,
}

impl Bridge<'_> {
    fn error(&mut self, what: &str, e: &Error) {
        let line = format!("{what}: {e}");
        if line != self.last_error {
            (self.log)(line.clone());
            self.last_error = line;
        }
    }

    /// Hands a picture to the feed (the page) and, with a Foxglove server, to its channel.
    fn show(&self, h: &crate::share::FrameHeader, jpeg: Bytes) {
        let p = self
            .feed
            .set_preview(h.sequence, h.width, h.height, h.capture_wall_ns, jpeg);
        if let Some(c) = self.channels {
            c.log_image(&p);
        }
    }

    fn watched(&self) -> bool {
        self.feed.watchers() > 0 || self.channels.is_some_and(|c| c.image_watched())
    }

    fn run(&mut self, stop: &AtomicBool) {
        let name = self.feed.name().to_owned();
        let mut raw: Option<Subscriber> = None;
        let mut encoded: Option<EncodedSubscriber> = None;
        let mut next_connect = Instant::now();
        let mut next_encoded = Instant::now();
        let mut next_meta = Instant::now();
        while !stop.load(Ordering::Acquire) {
            let now = Instant::now();
            if raw.is_none() && now >= next_connect {
                next_connect = now + CONNECT_RETRY;
                match Subscriber::connect_with(&name, SubscribeOptions { reconnect: true }) {
                    Ok(s) => raw = Some(s),
                    // Not published yet (starting, waiting for its device): quietly again.
                    Err(Error::NoSuchCamera { .. }) | Err(Error::DaemonGone { .. }) => {}
                    Err(e) => self.error("cannot subscribe to the frames", &e),
                }
            }
            if now >= next_meta {
                next_meta = now + META_INTERVAL;
                if let Some(r) = raw.as_mut() {
                    if let Ok(info) = r.camera_info() {
                        self.feed.set_calibration(info);
                    }
                }
                if let Some(c) = self.channels {
                    if let Some(info) = self.feed.calibration() {
                        c.log_calibration(&info);
                    }
                    if let Some(s) = self.feed.status() {
                        c.log_status(&s, self.feed.source());
                    }
                }
            }
            let Some(r) = raw.as_mut() else {
                self.feed.set_source(PreviewSource::None);
                std::thread::sleep(SLICE);
                continue;
            };
            if encoded.is_none() && now >= next_encoded {
                next_encoded = now + ENCODED_RETRY;
                encoded = EncodedSubscriber::connect(&name, Codec::Jpeg).ok();
            }
            if let Some(e) = encoded.as_mut() {
                self.feed.set_source(PreviewSource::JpegStream);
                // The raw frames are not looked at here, but taking them keeps the reconnecting
                // subscriber's liveness check (and so the camera model) current.
                while let Ok(Some(_)) = r.try_next_frame() {}
                match e.next_frame(SLICE) {
                    Ok(Some(f)) => {
                        // Kept even when nobody watches: a copy of a few hundred KiB per frame
                        // makes `/cameras/<name>/jpeg` and the page's first picture current.
                        let h = *f.header();
                        let jpeg = Bytes::copy_from_slice(f.bytes());
                        drop(f);
                        self.show(&h, jpeg);
                    }
                    Ok(None) => {}
                    // Gone (the camera's graph restarted, encode switched off): look again.
                    Err(_) => encoded = None,
                }
                continue;
            }
            self.feed.set_source(PreviewSource::Bridge);
            let watched = self.watched();
            let due = self
                .last_encode
                .is_none_or(|t| t.elapsed().as_secs_f64() >= 1.0 / FALLBACK_FPS);
            match r.next_frame(SLICE) {
                Ok(Some(f)) if watched && due => {
                    self.last_encode = Some(Instant::now());
                    let h = *f.header();
                    let ok = encode_into(
                        f.pixels(),
                        h.width,
                        h.height,
                        Encoding::Jpeg,
                        FALLBACK_QUALITY,
                        &mut self.buf,
                    );
                    // The sample goes back before the preview is handed on.
                    drop(f);
                    if let Err(e) = ok {
                        self.error("cannot encode a preview", &e);
                        continue;
                    }
                    let jpeg = Bytes::copy_from_slice(&self.buf);
                    self.show(&h, jpeg);
                }
                Ok(_) => {}
                // The reconnecting subscriber says so once and then waits for the camera.
                Err(Error::DaemonGone { .. }) => {}
                Err(e) => {
                    self.error("lost the frames", &e);
                    raw = None;
                    encoded = None;
                }
            }
        }
    }
}
