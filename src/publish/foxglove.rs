//! The live view over the Foxglove WebSocket protocol (subprotocol `foxglove.sdk.v1`, the
//! protocol once named `foxglove.websocket.v1`), served by the
//! `foxglove` crate's WebSocket server on its own [`foxglove::Context`]:
//!
//! - `/skycompass/heading`: every report's gpsd ATT object ([`super::json_out::Att`]) as JSON
//!   (schema `skycompass.Heading`, JSON Schema);
//! - `/skycompass/aop`, `/skycompass/dop`, `/skycompass/residual`: the live view's images
//!   ([`super::live`]) as `foxglove.CompressedImage` (PNG), rendered only while a client
//!   subscribes to one of them;
//! - `/skycompass/raw_mosaic`: the raw polarizer mosaic (8 bits, PNG, `foxglove.CompressedImage`)
//!   at most [`super::live::RAW_RATE_HZ`], captured only while a client subscribes to it.
//!
//! A subscription counts as a viewer of [`super::live::LiveState`]: it keeps the captures
//! coming, and without one nothing is captured for Foxglove. Each client's queue holds
//! `publish.foxglove.message_backlog` messages; a client that falls further behind loses the
//! oldest.

use super::json_out::Att;
use super::live::LiveState;
use super::{FoxgloveConfig, HeadingReport, PublishError, Shared};
use foxglove::messages::{CompressedImage, Timestamp};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast;

/// How often the task looks for subscriptions and new images.
const POLL: Duration = Duration::from_millis(100);

/// The JSON Schema of `/skycompass/heading`.
const HEADING_SCHEMA: &str = r#"{
  "title": "skycompass.Heading",
  "description": "One frame's heading solution, as the gpsd JSON output's ATT object",
  "type": "object",
  "properties": {
    "class": {"type": "string"},
    "device": {"type": "string"},
    "heading": {"type": "number", "description": "true heading, degrees; absent unless valid"},
    "time": {"type": "string", "description": "capture time, RFC 3339"},
    "heading_std": {"type": ["number", "null"], "description": "1-sigma, degrees"},
    "heading_alt": {"type": ["number", "null"]},
    "status": {"type": "string", "enum": ["valid", "invalid"]},
    "mode": {"type": ["string", "null"]},
    "ambiguity_resolved": {"type": "boolean"},
    "sun_bearing": {"type": ["number", "null"]},
    "sun_elevation": {"type": ["number", "null"]},
    "sun_azimuth": {"type": ["number", "null"]},
    "residual_rms": {"type": ["number", "null"]},
    "similarity": {"type": ["number", "null"]},
    "units_used": {"type": "integer"},
    "usable_sky_fraction": {"type": ["number", "null"], "description": "share of the FOV's units in the fit, 0..1"},
    "error": {"type": ["string", "null"]},
    "frame": {"type": "integer"},
    "latency": {"type": "number"}
  }
}"#;

/// The server and its channels.
pub(crate) struct FoxgloveServer {
    /// The server and the channels hold it weakly: it lives as long as this.
    _context: Arc<Context>,
    handle: foxglove::WebSocketServerHandle,
    heading: Arc<RawChannel>,
    aop: foxglove::Channel<CompressedImage>,
    dop: foxglove::Channel<CompressedImage>,
    residual: foxglove::Channel<CompressedImage>,
    raw: foxglove::Channel<CompressedImage>,
}

impl FoxgloveServer {
    /// Binds the listener and advertises the channels.
    pub(crate) async fn start(cfg: &FoxgloveConfig) -> Result<(Self, SocketAddr), PublishError> {
        let ctx = Context::new();
        let bad = |e: foxglove::FoxgloveError| PublishError::Bind {
            what: "Foxglove WebSocket listener",
            addr: cfg.address,
            reason: e.to_string(),
            source: std::io::Error::other(e.to_string()),
        };
        let heading = ChannelBuilder::new("/skycompass/heading")
            .context(&ctx)
            .message_encoding("json")
            .schema(Schema::new(
                "skycompass.Heading",
                "jsonschema",
                HEADING_SCHEMA.as_bytes(),
            ))
            .build_raw()
            .map_err(bad)?;
        let image = |topic: &str| {
            ChannelBuilder::new(topic)
                .context(&ctx)
                .build::<CompressedImage>()
        };
        let (aop, dop, residual, raw) = (
            image("/skycompass/aop"),
            image("/skycompass/dop"),
            image("/skycompass/residual"),
            image("/skycompass/raw_mosaic"),
        );
        let handle = foxglove::WebSocketServer::new()
            .name("skycompass")
            .context(&ctx)
            .bind(cfg.address.ip().to_string(), cfg.address.port())
            .message_backlog_size(cfg.message_backlog)
            .start()
            .await
            .map_err(bad)?;
        let local = SocketAddr::new(cfg.address.ip(), handle.port());
        Ok((
            Self {
                _context: ctx,
                handle,
                heading,
                aop,
                dop,
                residual,
                raw,
            },
            local,
        ))
    }
}

fn nanos(t: chrono::DateTime<chrono::Utc>) -> u64 {
    t.timestamp_nanos_opt()
        .and_then(|n| u64::try_from(n).ok())
        .unwrap_or(0)
}

fn compressed(t: chrono::DateTime<chrono::Utc>, frame_id: &str, png: &[u8]) -> CompressedImage {
    CompressedImage {
        timestamp: Some(Timestamp::new(
            u32::try_from(t.timestamp()).unwrap_or(0),
            t.timestamp_subsec_nanos(),
        )),
        frame_id: frame_id.to_string(),
        data: foxglove::bytes::Bytes::copy_from_slice(png),
        format: "png".into(),
    }
}

/// Publishes reports and, while subscribed, the live view's images until shutdown; then
/// stops the server.
pub(crate) async fn run(
    server: FoxgloveServer,
    mut rx: broadcast::Receiver<Arc<HeadingReport>>,
    shared: Shared,
    live: Option<Arc<LiveState>>,
) {
    let stop = Shared::stopped(shared.shutdown.clone());
    tokio::pin!(stop);
    let mut tick = tokio::time::interval(POLL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let (mut last_seq, mut last_raw) = (0u64, None::<u64>);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            r = rx.recv() => match r {
                Ok(report) => {
                    if report.solution().is_some() && server.heading.has_sinks() {
                        let text = serde_json::to_vec(&Att::of(&report)).unwrap_or_default();
                        server.heading.log_with_meta(&text, PartialMetadata {
                            log_time: Some(nanos(report.capture_time)),
                        });
                    }
                }
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => break,
            },
            _ = tick.tick() => {
                let Some(live) = &live else { continue };
                let images = [&server.aop, &server.dop, &server.residual];
                let want_images = images.iter().any(|c| c.has_sinks());
                let want_raw = server.raw.has_sinks();
                if !(want_images || want_raw) {
                    continue;
                }
                live.want(want_raw);
                let Some(img) = live.images() else { continue };
                let meta = PartialMetadata { log_time: Some(nanos(img.capture_time)) };
                if img.seq != last_seq {
                    last_seq = img.seq;
                    server.aop.log_with_meta(&compressed(img.capture_time, "sky", &img.aop), meta);
                    server.dop.log_with_meta(&compressed(img.capture_time, "sky", &img.dop), meta);
                    if let Some(r) = &img.residual {
                        server.residual.log_with_meta(&compressed(img.capture_time, "sky", r), meta);
                    }
                }
                if let Some((frame, png)) = img.raw.as_ref().filter(|_| want_raw) {
                    if last_raw != Some(*frame) {
                        last_raw = Some(*frame);
                        server.raw.log_with_meta(&compressed(img.capture_time, "camera", png), meta);
                    }
                }
            }
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(1), server.handle.stop().wait()).await;
}
