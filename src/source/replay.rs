//! Replay of a recording (MCAP, `/camera/image_raw` with `/ins/imu`): at the recorded pace,
//! as fast as the pipeline takes frames, or at a fixed rate; optionally looping. A reader
//! thread decodes ahead of the pipeline; frames keep their recorded capture times
//! (`header.stamp`), so the sun position is the one of the recording.
//!
//! The recorded attitude of a frame is interpolated to its capture time between the
//! `/ins/imu` samples either side of it ([`AttitudeHistory`]): the reader holds a frame back
//! until a sample at or after its time has been read, the file has been read [`LOOKAHEAD`]
//! (log time) past it, [`MAX_HELD`] frames wait, or the file ends — so samples written after
//! their frame still count.

use super::{Attitude, Frame, FrameSource, Next, SourceError};
use crate::daemon_config::ReplaySpeed;
use crate::formats::recording::{RecordedFrame, RecordedMessage, Recording, RecordingError};
use crate::geometry::attitude::AttitudeHistory;
use crate::service::metrics::{Metrics, ReplayError};
use chrono::{DateTime, Utc};
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Settings of a replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySettings {
    /// The recording.
    pub path: PathBuf,
    /// Pacing.
    pub speed: ReplaySpeed,
    /// Frames per second for [`ReplaySpeed::Rate`].
    pub rate_hz: f64,
    /// Start again at the end.
    pub looping: bool,
    /// Give frames the recording's `/ins/imu` attitude.
    pub use_attitude: bool,
    /// The attitude gap limit, seconds (None or 0: from the sample rate).
    pub attitude_max_gap_s: Option<f64>,
}

/// How far (log time) the reader reads past a frame for its later attitude sample.
pub const LOOKAHEAD: std::time::Duration = std::time::Duration::from_millis(500);
/// Most frames held back for their later attitude sample.
pub const MAX_HELD: usize = 8;
/// Samples kept before the oldest held frame, seconds.
const HISTORY_S: i64 = 10;
/// Most samples kept.
const HISTORY_MAX: usize = 100_000;

/// A frame's recorded attitude, or why it has none (when the recording has an attitude
/// reference).
type FrameAttitude = Result<Option<Attitude>, String>;

/// What the reader thread hands over.
enum Item {
    Frame(Box<RecordedFrame>, FrameAttitude),
    /// Part of the recording that could not be read and was skipped.
    Skipped(ReplayError, u64, String),
    /// The end of one pass through the file.
    EndOfPass,
    Error(String),
}

/// Why a recording error was skipped, as a metric label.
fn classify(e: &RecordingError) -> Option<ReplayError> {
    match e {
        RecordingError::Message { .. } => Some(ReplayError::Message),
        RecordingError::Corrupt { .. } => Some(ReplayError::Chunk),
        RecordingError::Missing { .. } => Some(ReplayError::Missing),
        RecordingError::Truncated { .. } => Some(ReplayError::Truncated),
        _ => None,
    }
}

/// At most one warning per reason every [`LOG_INTERVAL`], with the count of those not logged.
#[derive(Debug, Default)]
struct LogLimit {
    last: [Option<Instant>; ReplayError::ALL.len()],
    quiet: [u64; ReplayError::ALL.len()],
}

/// See [`LogLimit`].
const LOG_INTERVAL: Duration = Duration::from_secs(10);

impl LogLimit {
    fn warn(&mut self, source: &str, reason: ReplayError, message: &str) {
        let i = reason as usize;
        if self.last[i].is_some_and(|t| t.elapsed() < LOG_INTERVAL) {
            self.quiet[i] += 1;
            return;
        }
        self.last[i] = Some(Instant::now());
        let also = std::mem::take(&mut self.quiet[i]);
        tracing::warn!(
            reason = reason.label(),
            not_logged_since = also,
            "{source}: skipped: {message}"
        );
    }
}

/// The replay source.
pub struct ReplaySource {
    settings: ReplaySettings,
    items: Option<Receiver<Item>>,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
    /// Pacing: the first frame's recorded time and host time of this pass.
    anchor: Option<(chrono::DateTime<chrono::Utc>, Instant)>,
    next_due: Option<Instant>,
    /// A frame read and waiting for its time.
    pending: Option<(Box<RecordedFrame>, FrameAttitude, Option<Instant>)>,
    metrics: Option<Arc<Metrics>>,
    log_limit: LogLimit,
    finished: bool,
}

impl ReplaySource {
    /// A replay of `settings.path`; the file is opened in `start`.
    pub fn new(settings: ReplaySettings) -> Self {
        Self {
            settings,
            items: None,
            stop: Arc::new(AtomicBool::new(false)),
            reader: None,
            anchor: None,
            next_due: None,
            pending: None,
            metrics: None,
            log_limit: LogLimit::default(),
            finished: false,
        }
    }

    fn name(&self) -> String {
        format!("replay of {}", self.settings.path.display())
    }
}

/// The reader thread's settings.
struct PassSettings {
    looping: bool,
    /// The recording has `/ins/imu` and the replay uses it.
    attitude: bool,
    max_gap_s: Option<f64>,
}

/// One pass's frames waiting for their attitude, and the samples.
struct Pass {
    history: AttitudeHistory,
    held: VecDeque<Box<RecordedFrame>>,
    /// The latest log time read.
    read_to: Option<DateTime<Utc>>,
}

impl Pass {
    /// Sends the held frames whose attitude is settled (all with `all`); false when the
    /// receiver is gone.
    fn release(&mut self, s: &PassSettings, tx: &Sender<Item>, all: bool) -> bool {
        while let Some(f) = self.held.front() {
            let read_past = self.read_to.is_some_and(|t| {
                t >= f.log_time + chrono::Duration::from_std(LOOKAHEAD).unwrap_or_default()
            });
            let settled = !s.attitude
                || all
                || self.history.reaches(f.time)
                || read_past
                || self.held.len() > MAX_HELD;
            if !settled {
                return true;
            }
            let Some(f) = self.held.pop_front() else {
                return true;
            };
            let attitude = if s.attitude {
                let gap = self.history.max_gap(s.max_gap_s);
                self.history
                    .at(f.time, gap)
                    .map(Some)
                    .map_err(|e| e.to_string())
            } else {
                Ok(None)
            };
            if let Some(next) = self.held.front() {
                self.history
                    .prune_before(next.time.min(f.time) - chrono::Duration::seconds(HISTORY_S));
            }
            self.history.truncate_front(HISTORY_MAX);
            if tx.send(Item::Frame(f, attitude)).is_err() {
                return false;
            }
        }
        true
    }
}

fn read_passes(
    reader: crate::formats::recording::RecordingReader,
    settings: PassSettings,
    tx: Sender<Item>,
    stop: Arc<AtomicBool>,
) {
    let mut first_pass = true;
    loop {
        let mut pass = Pass {
            history: AttitudeHistory::new(),
            held: VecDeque::new(),
            read_to: None,
        };
        let mut frames = 0u64;
        for msg in reader.messages() {
            if stop.load(Ordering::SeqCst) {
                return;
            }
            match msg {
                Ok(RecordedMessage::Imu(i)) => {
                    pass.history.push_quaternion(i.time, i.orientation);
                    pass.read_to = pass.read_to.max(Some(i.log_time));
                }
                Ok(RecordedMessage::Frame(f)) => {
                    if first_pass && frames == 0 {
                        tracing::info!(
                            time_source = f.time_source.label(),
                            "replay: frame times from {}",
                            f.time_source.label()
                        );
                    }
                    frames += 1;
                    pass.read_to = pass.read_to.max(Some(f.log_time));
                    pass.held.push_back(Box::new(f));
                }
                Ok(_) => continue,
                Err(e) => match classify(&e) {
                    // One bad message or damaged chunk costs only itself; a truncated file
                    // ends the pass after its last complete chunk.
                    Some(reason) => {
                        let item = Item::Skipped(reason, e.skipped_messages(), e.to_string());
                        if tx.send(item).is_err() {
                            return;
                        }
                    }
                    None => {
                        // Frames read before the error keep the samples known so far.
                        if pass.release(&settings, &tx, true) {
                            let _ = tx.send(Item::Error(e.to_string()));
                        }
                        return;
                    }
                },
            }
            if !pass.release(&settings, &tx, false) {
                return;
            }
        }
        if !pass.release(&settings, &tx, true) {
            return;
        }
        first_pass = false;
        if tx.send(Item::EndOfPass).is_err() || !settings.looping || frames == 0 {
            return;
        }
    }
}

impl ReplaySource {
    /// Takes the next item from the reader thread: a frame becomes `pending` with the time it
    /// is due (`None` returned); anything else is answered at once.
    fn receive(&mut self) -> Result<Option<Next>, SourceError> {
        if self.finished {
            return Ok(Some(Next::EndOfStream));
        }
        let Some(items) = &self.items else {
            return Err(SourceError::Stream {
                source_name: self.name(),
                message: "not started".into(),
            });
        };
        let item = match items.recv_timeout(Duration::from_millis(200)) {
            Ok(i) => i,
            Err(RecvTimeoutError::Timeout) => return Ok(Some(Next::Nothing)),
            Err(RecvTimeoutError::Disconnected) => {
                self.finished = true;
                return Ok(Some(Next::EndOfStream));
            }
        };
        let (rec, attitude) = match item {
            Item::Frame(f, a) => (f, a),
            Item::Skipped(reason, n, message) => {
                if let Some(m) = &self.metrics {
                    m.add_replay_errors(reason, n);
                }
                let name = self.name();
                self.log_limit.warn(&name, reason, &message);
                return Ok(Some(Next::Nothing));
            }
            Item::EndOfPass => {
                self.anchor = None;
                if self.settings.looping {
                    return Ok(Some(Next::Nothing));
                }
                self.finished = true;
                return Ok(Some(Next::EndOfStream));
            }
            Item::Error(message) => {
                self.finished = true;
                return Err(SourceError::Stream {
                    source_name: self.name(),
                    message,
                });
            }
        };
        let now = Instant::now();
        let due = match self.settings.speed {
            ReplaySpeed::Fast => None,
            ReplaySpeed::Recorded => {
                let (t0, h0) = *self.anchor.get_or_insert((rec.time, now));
                let offset = (rec.time - t0).to_std().unwrap_or_default();
                Some(h0.checked_add(offset).unwrap_or(now))
            }
            ReplaySpeed::Rate => {
                let period = Duration::from_secs_f64(1.0 / self.settings.rate_hz);
                let due = self.next_due.unwrap_or(now);
                self.next_due = Some(due.checked_add(period).unwrap_or(now).max(now));
                Some(due)
            }
        };
        self.pending = Some((rec, attitude, due));
        Ok(None)
    }
}

impl FrameSource for ReplaySource {
    fn describe(&self) -> String {
        self.name()
    }

    fn start(&mut self) -> Result<(), SourceError> {
        let reader = Recording::open(&self.settings.path).map_err(|e| SourceError::Open {
            source_name: self.name(),
            message: e.to_string(),
        })?;
        let has_attitude = self.settings.use_attitude
            && reader.has_attitude().map_err(|e| SourceError::Open {
                source_name: self.name(),
                message: e.to_string(),
            })?;
        let settings = PassSettings {
            looping: self.settings.looping,
            attitude: has_attitude,
            max_gap_s: self.settings.attitude_max_gap_s,
        };
        let (tx, rx) = bounded(2);
        self.stop.store(false, Ordering::SeqCst);
        let stop = self.stop.clone();
        let handle = std::thread::Builder::new()
            .name("replay-reader".into())
            .spawn(move || read_passes(reader, settings, tx, stop))
            .map_err(|e| SourceError::Open {
                source_name: self.name(),
                message: format!("reader thread: {e}"),
            })?;
        self.items = Some(rx);
        self.reader = Some(handle);
        self.finished = false;
        Ok(())
    }

    fn next(&mut self, frame: &mut Frame) -> Result<Next, SourceError> {
        if self.pending.is_none() {
            if let Some(next) = self.receive()? {
                return Ok(next);
            }
        }
        // Waits are short, so that the acquisition thread sees a stop request in time.
        if let Some((_, _, Some(due))) = &self.pending {
            if !super::wait_until(*due) {
                return Ok(Next::Nothing);
            }
        }
        let Some((rec, attitude, _)) = self.pending.take() else {
            return Ok(Next::Nothing);
        };
        // The reader decoded into a buffer of its own; trade it for the pool frame's instead of
        // copying 5 MB (the replaced buffer is freed with `rec`).
        let mut rec = rec;
        frame.width = rec.image.width;
        frame.height = rec.image.height;
        frame.format = rec.image.format;
        std::mem::swap(&mut frame.data, &mut rec.image.data);
        frame.capture_time = rec.time;
        frame.arrival = Instant::now();
        let meta = rec.meta.clone().unwrap_or_default();
        frame.exposure_us = meta.exposure_us;
        frame.gain_db = meta.gain_db;
        frame.device_timestamp_ns = meta.device_timestamp_ns;
        frame.device_frame_id = meta.frame_id;
        // A camera's ROI and mirroring, as recorded: the engine reads the frame back through it.
        frame.geometry = meta.geometry(frame.width, frame.height);
        (frame.attitude, frame.attitude_gap) = match attitude {
            Ok(a) => (a, None),
            Err(why) => (None, Some(why)),
        };
        Ok(Next::Frame)
    }

    fn is_live(&self) -> bool {
        self.settings.speed != ReplaySpeed::Fast
    }

    fn attach_metrics(&mut self, metrics: Arc<Metrics>) {
        self.metrics = Some(metrics);
    }

    fn stop(&mut self) {
        self.pending = None;
        self.stop.store(true, Ordering::SeqCst);
        // Dropping the receiver unblocks the reader thread.
        self.items = None;
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
    }
}
