//! The live view's image tap, shared by the status page ([`super::http`]) and any other
//! viewer: the measured AOP with the fitted solar meridian, the sun and the neutral points
//! over it, the DOP and the fit's residual as PNG images, the raw mosaic on request, and the
//! last minute of headings.
//!
//! It costs nothing while nobody watches. A viewer asks ([`LiveState::want`]) by moving an
//! atomic deadline [`WANTED_FOR`] ahead; the processing thread reads it once a frame
//! ([`LiveTap::due`]) and captures nothing unless the deadline lies ahead, and then at most
//! [`MAX_RATE_HZ`] times a second (the raw mosaic at most [`RAW_RATE_HZ`], only while asked
//! for). A capture ([`SkyView::capture`]: at most [`crate::figures::live::MAX_CELLS`]² units
//! read, and a copy of the raw bytes when asked) goes to the renderer thread through a slot
//! of one ([`LiveTap::offer`] never blocks: a capture that finds the renderer busy is
//! dropped), which draws and encodes the images and publishes them for the viewers.
//! `skycompass_live_captures_total` and `skycompass_live_renders_total` count both sides.

use super::json_out::Att;
use super::HeadingReport;
use crate::figures::live::{raw_mosaic_of, SkyView};
use crate::pixel::{PixelFormat, RawFrame};
use crate::service::metrics::{Metrics, SourceState};
use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use hyper::body::Bytes;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::ImageEncoder;
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long one request from a viewer keeps the images coming.
pub const WANTED_FOR: Duration = Duration::from_secs(3);
/// Most captures per second while someone watches: the status page asks for `/live.json`
/// every 400 ms and loads the images when they are new, so two sets a second is all a viewer
/// sees (each capture costs the processing thread its grid's units and the renderer three
/// images).
pub const MAX_RATE_HZ: f64 = 2.0;
/// Most raw-mosaic captures per second while someone asks for it.
pub const RAW_RATE_HZ: f64 = 1.0;
/// Largest side of a sky image, pixels.
pub const IMAGE_SIDE: u32 = 360;
/// Largest raw mosaic served, pixels (the PHX050S-P has 5 million); a larger frame's mosaic
/// is not captured.
pub const MAX_RAW_PIXELS: u64 = 16 * 1024 * 1024;
/// The heading history kept, seconds.
pub const HISTORY_S: f64 = 60.0;
/// Most reports in the history (a minute at 68 frames per second).
pub const HISTORY_LEN: usize = 4096;

/// The images of one capture, PNG-encoded.
#[derive(Debug, Clone)]
pub struct LiveImages {
    /// Increases with every render.
    pub seq: u64,
    /// The frame pictured.
    pub frame_index: u64,
    /// Its capture time.
    pub capture_time: chrono::DateTime<chrono::Utc>,
    /// Measured AOP with the fitted solar meridian, the sun and the neutral points.
    pub aop: Bytes,
    /// Degree of linear polarization.
    pub dop: Bytes,
    /// The fit's AOP residual (None: the frame had no fit).
    pub residual: Option<Bytes>,
    /// The residual's colour range, ± degrees.
    pub residual_range_deg: f64,
    /// The newest raw mosaic captured while asked for, and its frame.
    pub raw: Option<(u64, Bytes)>,
    /// Width and height of the sky images, pixels.
    pub size: (u32, u32),
}

/// A raw mosaic's bytes, copied off the frame.
#[derive(Debug, Clone)]
pub struct RawCopy {
    /// Width, raw pixels.
    pub width: u32,
    /// Height, raw pixels.
    pub height: u32,
    /// Pixel format of `data`.
    pub format: PixelFormat,
    /// The frame's bytes.
    pub data: Vec<u8>,
}

impl RawCopy {
    /// A copy of `frame` (None when it is larger than [`MAX_RAW_PIXELS`]).
    pub fn of(frame: &RawFrame<'_>) -> Option<Self> {
        (u64::from(frame.width()) * u64::from(frame.height()) <= MAX_RAW_PIXELS).then(|| Self {
            width: frame.width(),
            height: frame.height(),
            format: frame.format(),
            data: frame.data().to_vec(),
        })
    }
}

/// One capture, on its way to the renderer.
#[derive(Debug, Clone)]
pub struct Capture {
    /// The frame.
    pub frame_index: u64,
    /// Its capture time.
    pub capture_time: chrono::DateTime<chrono::Utc>,
    /// The sky as the engine measured it.
    pub view: SkyView,
    /// The raw mosaic, when asked for.
    pub raw: Option<RawCopy>,
}

/// What a capture should hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wants {
    /// The raw mosaic too.
    pub raw: bool,
}

/// One entry of the heading history.
#[derive(Debug, Clone, Copy)]
struct Sample {
    at: Instant,
    heading: Option<f64>,
}

/// What viewers and the processing thread share.
#[derive(Debug)]
pub struct LiveState {
    epoch: Instant,
    /// Milliseconds after `epoch` until which a viewer wants images (0: never asked).
    wanted_until_ms: AtomicU64,
    /// The same for the raw mosaic.
    raw_wanted_until_ms: AtomicU64,
    images: Mutex<Option<Arc<LiveImages>>>,
    history: Mutex<VecDeque<Sample>>,
    metrics: Arc<Metrics>,
}

impl LiveState {
    /// Nobody watching yet.
    pub fn new(metrics: Arc<Metrics>) -> Self {
        Self {
            epoch: Instant::now(),
            wanted_until_ms: AtomicU64::new(0),
            raw_wanted_until_ms: AtomicU64::new(0),
            images: Mutex::new(None),
            history: Mutex::new(VecDeque::with_capacity(HISTORY_LEN)),
            metrics,
        }
    }

    fn now_ms(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX)
    }

    /// A viewer wants the images (and the raw mosaic when `raw`) for the next
    /// [`WANTED_FOR`].
    pub fn want(&self, raw: bool) {
        let until = self.now_ms() + WANTED_FOR.as_millis() as u64;
        self.wanted_until_ms.fetch_max(until, Relaxed);
        if raw {
            self.raw_wanted_until_ms.fetch_max(until, Relaxed);
        }
    }

    /// Whether images, and the raw mosaic, are wanted now.
    pub fn wanted(&self) -> (bool, bool) {
        let now = self.now_ms();
        (
            self.wanted_until_ms.load(Relaxed) > now,
            self.raw_wanted_until_ms.load(Relaxed) > now,
        )
    }

    /// The newest images.
    pub fn images(&self) -> Option<Arc<LiveImages>> {
        self.images
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Notes a report in the heading history (every report, watched or not: a push into a
    /// ring of at most [`HISTORY_LEN`]).
    pub fn note_report(&self, r: &HeadingReport) {
        if r.solution().is_none() {
            return;
        }
        let now = Instant::now();
        let mut h = self.history.lock().unwrap_or_else(|e| e.into_inner());
        while h.len() >= HISTORY_LEN
            || h.front()
                .is_some_and(|s| now.duration_since(s.at).as_secs_f64() > HISTORY_S)
        {
            h.pop_front();
        }
        h.push_back(Sample {
            at: now,
            heading: r.valid_heading(),
        });
    }

    /// The status page's JSON: the newest report as the gpsd JSON output has it (`att`), the
    /// source, the frame rate, the last minute of headings and what images there are.
    pub fn status_json(&self, latest: Option<&HeadingReport>, source: SourceState) -> String {
        let now = Instant::now();
        let (t, heading, fps) = {
            let h = self.history.lock().unwrap_or_else(|e| e.into_inner());
            let keep = |s: &&Sample| now.duration_since(s.at).as_secs_f64() <= HISTORY_S;
            let t: Vec<f64> = h
                .iter()
                .filter(keep)
                .map(|s| -(now.duration_since(s.at).as_secs_f64() * 100.0).round() / 100.0)
                .collect();
            let heading: Vec<Option<f64>> = h
                .iter()
                .filter(keep)
                .map(|s| s.heading.map(|v| (v * 100.0).round() / 100.0))
                .collect();
            // Frames of the last 5 s (or since the first).
            let recent: Vec<&Sample> = h
                .iter()
                .filter(|s| now.duration_since(s.at).as_secs_f64() <= 5.0)
                .collect();
            let fps = match (recent.first(), recent.last()) {
                (Some(a), Some(b)) if recent.len() >= 2 => {
                    let span = b.at.duration_since(a.at).as_secs_f64();
                    (span > 0.0).then(|| (recent.len() - 1) as f64 / span)
                }
                _ => None,
            };
            (t, heading, fps)
        };
        let images = self.images().map(|i| StatusImages {
            seq: i.seq,
            frame: i.frame_index,
            time: i
                .capture_time
                .to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            residual: i.residual.is_some(),
            residual_range_deg: i.residual_range_deg,
            raw_frame: i.raw.as_ref().map(|r| r.0),
            width: i.size.0,
            height: i.size.1,
        });
        let status = Status {
            att: latest.map(Att::of),
            source_state: source.label(),
            fps: fps.map(|f| (f * 100.0).round() / 100.0),
            history: History {
                span_s: HISTORY_S,
                t,
                heading,
            },
            images,
        };
        let mut s = serde_json::to_string(&status).unwrap_or_else(|_| "{}".into());
        s.push('\n');
        s
    }
}

#[derive(Serialize)]
struct Status {
    att: Option<Att>,
    source_state: &'static str,
    fps: Option<f64>,
    history: History,
    images: Option<StatusImages>,
}

#[derive(Serialize)]
struct History {
    span_s: f64,
    /// Seconds before now.
    t: Vec<f64>,
    heading: Vec<Option<f64>>,
}

#[derive(Serialize)]
struct StatusImages {
    seq: u64,
    frame: u64,
    time: String,
    residual: bool,
    residual_range_deg: f64,
    raw_frame: Option<u64>,
    width: u32,
    height: u32,
}

/// The processing thread's end of the tap.
#[derive(Debug)]
pub struct LiveTap {
    state: Arc<LiveState>,
    tx: Sender<Capture>,
    next: Instant,
    next_raw: Instant,
}

impl LiveTap {
    /// The tap and its renderer thread, which ends when the tap is dropped.
    pub fn start(state: Arc<LiveState>) -> std::io::Result<(Self, std::thread::JoinHandle<()>)> {
        let (tx, rx) = bounded(1);
        let renderer = state.clone();
        let handle = std::thread::Builder::new()
            .name("live-render".into())
            .spawn(move || render_loop(&renderer, &rx))?;
        let now = Instant::now();
        Ok((
            Self {
                state,
                tx,
                next: now,
                next_raw: now,
            },
            handle,
        ))
    }

    /// The state viewers read.
    pub fn state(&self) -> &Arc<LiveState> {
        &self.state
    }

    /// Whether this frame is to be captured, and with what: None unless a viewer asked within
    /// [`WANTED_FOR`], the last capture is [`MAX_RATE_HZ`] old and the renderer has taken the
    /// last one (a capture it could not take would be dropped). Two atomic loads when nobody
    /// watches.
    pub fn due(&mut self) -> Option<Wants> {
        let (images, raw) = self.state.wanted();
        if !images {
            return None;
        }
        let now = Instant::now();
        if now < self.next || self.tx.is_full() {
            return None;
        }
        self.next = now + Duration::from_secs_f64(1.0 / MAX_RATE_HZ);
        let raw = raw && now >= self.next_raw;
        if raw {
            self.next_raw = now + Duration::from_secs_f64(1.0 / RAW_RATE_HZ);
        }
        Some(Wants { raw })
    }

    /// Hands a capture to the renderer; never blocks (a capture that finds the renderer
    /// busy is dropped).
    pub fn offer(&self, capture: Capture) {
        self.state.metrics.inc_live_captures();
        match self.tx.try_send(capture) {
            Ok(()) | Err(TrySendError::Full(_)) => {}
            Err(TrySendError::Disconnected(_)) => {
                tracing::warn!("the live view's renderer has stopped");
            }
        }
    }
}

/// PNG bytes of an image (fast compression: these are for viewing).
fn png<P: image::PixelWithColorType>(
    img: &image::ImageBuffer<P, Vec<P::Subpixel>>,
) -> Result<Bytes, image::ImageError>
where
    [P::Subpixel]: image::EncodableLayout,
{
    use image::EncodableLayout;
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub).write_image(
        img.as_raw().as_bytes(),
        img.width(),
        img.height(),
        P::COLOR_TYPE,
    )?;
    Ok(Bytes::from(out))
}

fn render(
    capture: &Capture,
    seq: u64,
    previous: Option<&LiveImages>,
) -> Result<LiveImages, String> {
    let images = capture.view.render(IMAGE_SIDE).map_err(|e| e.to_string())?;
    let raw = match &capture.raw {
        Some(r) => {
            let img =
                raw_mosaic_of(r.width, r.height, r.format, &r.data).map_err(|e| e.to_string())?;
            Some((capture.frame_index, png(&img).map_err(|e| e.to_string())?))
        }
        None => previous.and_then(|p| p.raw.clone()),
    };
    Ok(LiveImages {
        seq,
        frame_index: capture.frame_index,
        capture_time: capture.capture_time,
        aop: png(&images.aop).map_err(|e| e.to_string())?,
        dop: png(&images.dop).map_err(|e| e.to_string())?,
        residual: images
            .residual
            .as_ref()
            .map(png)
            .transpose()
            .map_err(|e| e.to_string())?,
        residual_range_deg: images.residual_range_deg,
        raw,
        size: images.aop.dimensions(),
    })
}

fn render_loop(state: &LiveState, rx: &Receiver<Capture>) {
    let mut seq = 0u64;
    for capture in rx {
        let previous = state.images();
        match render(&capture, seq + 1, previous.as_deref()) {
            Ok(images) => {
                seq += 1;
                state.metrics.inc_live_renders();
                *state.images.lock().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(images));
            }
            Err(e) => {
                tracing::warn!(frame = capture.frame_index, error = %e, "live view: frame not rendered")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tap_captures_only_while_asked_and_at_most_at_its_rate() {
        let state = Arc::new(LiveState::new(Arc::new(Metrics::new())));
        let (mut tap, renderer) = LiveTap::start(state.clone()).unwrap();
        // Nobody asked: never due.
        for _ in 0..100 {
            assert_eq!(tap.due(), None);
        }
        state.want(false);
        assert_eq!(tap.due(), Some(Wants { raw: false }));
        // Asked, but the last capture is younger than 1 / MAX_RATE_HZ.
        assert_eq!(tap.due(), None);
        std::thread::sleep(Duration::from_secs_f64(1.1 / MAX_RATE_HZ));
        state.want(true);
        assert_eq!(tap.due(), Some(Wants { raw: true }));
        std::thread::sleep(Duration::from_secs_f64(1.1 / MAX_RATE_HZ));
        // The raw mosaic at its own, slower rate.
        assert_eq!(tap.due(), Some(Wants { raw: false }));
        assert_eq!(state.wanted(), (true, true));
        drop(tap);
        renderer.join().unwrap();
        assert_eq!(state.metrics.live_renders(), 0);
    }

    #[test]
    fn the_history_keeps_a_bounded_minute() {
        let state = LiveState::new(Arc::new(Metrics::new()));
        for i in 0..(HISTORY_LEN as u64 + 100) {
            state.note_report(&crate::publish::testutil::report(i, Some(10.0)));
        }
        let v: serde_json::Value =
            serde_json::from_str(&state.status_json(None, SourceState::Streaming)).unwrap();
        assert_eq!(
            v["history"]["heading"].as_array().unwrap().len(),
            HISTORY_LEN
        );
        assert_eq!(v["history"]["heading"][0], 10.0);
        assert!(v["att"].is_null() && v["images"].is_null());
    }
}
