//! The live Foxglove view: the Foxglove SDK's WebSocket server (subprotocol `foxglove.sdk.v1`)
//! on a context of the daemon's own, and per camera three channels:
//! - `/pinhole/<camera>/image`, `foxglove.CompressedImage` (JPEG), `frame_id` the camera's name;
//! - `/pinhole/<camera>/calibration`, `foxglove.CameraCalibration` from the camera_info in
//!   force, once a second (Foxglove has no latched topics; a client that joins gets it within a
//!   second), same `frame_id`, so the Image panel pairs them;
//! - `/pinhole/<camera>/status`, JSON (`pinhole.CameraStatus`): state, fps, drops, subscribers.
//!
//! Backpressure is the SDK's: every client has a bounded data queue
//! (`message_backlog_size`, here [`super::WS_BACKLOG`]) that drops its oldest message when
//! full, so a client that stops reading costs at most that many messages and slows nobody;
//! the same bound on its control queue disconnects it when that fills. Logging to a channel
//! only puts the encoded message into those queues, so the bridge never waits for a client.

use std::net::SocketAddr;
use std::sync::Arc;

use ::foxglove::schemas::{CameraCalibration, CompressedImage, Timestamp};
use ::foxglove::{Channel, ChannelBuilder, Context, RawChannel, Schema, WebSocketServer};

use super::{Preview, PreviewSource};
use crate::error::{Error, Result};
use crate::share::{CameraInfoMsg, CameraStatus};

/// The status channel's JSON schema.
const STATUS_SCHEMA: &str = r#"{
  "title": "pinhole.CameraStatus",
  "type": "object",
  "properties": {
    "camera": {"type": "string"},
    "state": {"type": "string"},
    "reason": {"type": "string"},
    "fps": {"type": "number"},
    "subscribers": {"type": "integer"},
    "frames_published": {"type": "integer"},
    "frames_dropped": {"type": "integer"},
    "driver_dropped": {"type": "integer"},
    "frames_bad": {"type": "integer"},
    "reconnects": {"type": "integer"},
    "restarts": {"type": "integer"},
    "preview_source": {"type": "string"}
  }
}"#;

/// The running server.
pub struct FoxgloveServer {
    context: Arc<Context>,
    handle: Option<::foxglove::WebSocketServerHandle>,
    addr: SocketAddr,
}

impl FoxgloveServer {
    /// Binds `addr` (port 0 picks one) on a new context. The loopback check is the config's
    /// ([`super::FoxgloveConfig::validate`]).
    pub fn start(addr: SocketAddr) -> Result<Self> {
        let context = Context::new();
        let handle = WebSocketServer::new()
            .name(format!("pinhole {}", env!("CARGO_PKG_VERSION")))
            .context(&context)
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(super::WS_BACKLOG)
            .start_blocking()
            .map_err(|e| {
                Error::config(
                    "foxglove.listen",
                    format!(
                        "cannot serve the Foxglove view on {addr}: {e}; if another process \
                         holds the port, stop it or pick another port"
                    ),
                )
            })?;
        let addr = SocketAddr::new(addr.ip(), handle.port());
        Ok(Self {
            context,
            handle: Some(handle),
            addr,
        })
    }

    /// The context the bridges log to.
    pub fn context(&self) -> Arc<Context> {
        Arc::clone(&self.context)
    }

    /// Where it listens (the port chosen when 0 was asked).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn client_count(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Closes every connection and waits for the server's tasks.
    pub fn stop(mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}

/// One camera's channels.
pub struct CameraChannels {
    camera: String,
    image: Channel<CompressedImage>,
    calibration: Channel<CameraCalibration>,
    status: Arc<RawChannel>,
}

fn timestamp(wall_ns: u64) -> Timestamp {
    if wall_ns == 0 {
        return Timestamp::now();
    }
    // u32 seconds last until 2106; a clock past that is clamped rather than wrapped.
    let sec = u32::try_from(wall_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (wall_ns % 1_000_000_000) as u32)
}

impl CameraChannels {
    pub fn new(ctx: &Arc<Context>, camera: &str) -> Result<Self> {
        let topic = |what: &str| format!("/pinhole/{camera}/{what}");
        let image = ChannelBuilder::new(topic("image"))
            .context(ctx)
            .build::<CompressedImage>();
        let calibration = ChannelBuilder::new(topic("calibration"))
            .context(ctx)
            .build::<CameraCalibration>();
        let status = ChannelBuilder::new(topic("status"))
            .context(ctx)
            .message_encoding("json")
            .schema(Schema::new(
                "pinhole.CameraStatus",
                "jsonschema",
                STATUS_SCHEMA.as_bytes(),
            ))
            .build_raw()
            .map_err(|e| Error::Invalid(format!("the status channel: {e}")))?;
        Ok(Self {
            camera: camera.to_owned(),
            image,
            calibration,
            status,
        })
    }

    /// Whether a client is subscribed to the image (the bridge encodes raw frames only then).
    pub fn image_watched(&self) -> bool {
        self.image.has_sinks()
    }

    pub fn log_image(&self, p: &Preview) {
        if !self.image.has_sinks() {
            return;
        }
        self.image.log(&CompressedImage {
            timestamp: Some(timestamp(p.capture_wall_ns)),
            frame_id: self.camera.clone(),
            // `Bytes` is shared, not copied: the feed's preview and this message are one buffer.
            data: p.jpeg.clone(),
            format: "jpeg".into(),
        });
    }

    pub fn log_calibration(&self, c: &CameraInfoMsg) {
        if !self.calibration.has_sinks() {
            return;
        }
        self.calibration.log(&CameraCalibration {
            timestamp: Some(Timestamp::now()),
            frame_id: self.camera.clone(),
            width: c.width,
            height: c.height,
            distortion_model: c.distortion_model.clone(),
            d: c.d.clone(),
            k: c.k.to_vec(),
            r: c.r.to_vec(),
            p: c.p.to_vec(),
        });
    }

    pub fn log_status(&self, s: &CameraStatus, source: PreviewSource) {
        if !self.status.has_sinks() {
            return;
        }
        let msg = serde_json::json!({
            "camera": self.camera,
            "state": s.state,
            "reason": s.reason,
            "fps": if s.fps.is_finite() { s.fps } else { 0.0 },
            "subscribers": s.subscribers,
            "frames_published": s.frames_published,
            "frames_dropped": s.frames_dropped,
            "driver_dropped": s.driver_dropped,
            "frames_bad": s.frames_bad,
            "reconnects": s.reconnects,
            "restarts": s.restarts,
            "preview_source": source.name(),
        });
        self.status.log(msg.to_string().as_bytes());
    }

    /// Unadvertises the channels (the camera was removed by a reload).
    pub fn close(&self) {
        self.image.close();
        self.calibration.close();
        self.status.close();
    }
}
