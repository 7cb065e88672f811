//! Replay of a recording (MCAP, `/camera/image_raw` with `/ins/imu`): at the recorded pace,
//! as fast as the pipeline takes frames, or at a fixed rate; optionally looping. A reader
//! thread decodes ahead of the pipeline; frames keep their recorded capture times, so the sun
//! position is the one of the recording.

use super::{Attitude, Frame, FrameSource, Next, SourceError};
use crate::daemon_config::ReplaySpeed;
use crate::metrics::{Metrics, ReplayError};
use crate::recording::{RecordedFrame, RecordedMessage, Recording, RecordingError};
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError};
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
}

/// What the reader thread hands over.
enum Item {
    Frame(Box<RecordedFrame>, Option<Attitude>),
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
    pending: Option<(Box<RecordedFrame>, Option<Attitude>, Option<Instant>)>,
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

fn read_passes(
    reader: crate::recording::RecordingReader,
    looping: bool,
    tx: crossbeam_channel::Sender<Item>,
    stop: Arc<AtomicBool>,
) {
    loop {
        let mut attitude: Option<Attitude> = None;
        let mut frames = 0u64;
        for msg in reader.messages() {
            if stop.load(Ordering::SeqCst) {
                return;
            }
            let item = match msg {
                Ok(RecordedMessage::Imu(i)) => {
                    attitude = Some(Attitude {
                        heading_deg: i.heading_deg,
                        pitch_deg: i.pitch_deg,
                        roll_deg: i.roll_deg,
                    });
                    continue;
                }
                Ok(RecordedMessage::Frame(f)) => {
                    frames += 1;
                    Item::Frame(Box::new(f), attitude)
                }
                Ok(_) => continue,
                // One bad message or damaged chunk costs only itself; a truncated file ends
                // the pass after its last complete chunk.
                Err(e) => match classify(&e) {
                    Some(reason) => Item::Skipped(reason, e.skipped_messages(), e.to_string()),
                    None => Item::Error(e.to_string()),
                },
            };
            let is_error = matches!(item, Item::Error(_));
            if tx.send(item).is_err() || is_error {
                return;
            }
        }
        if tx.send(Item::EndOfPass).is_err() || !looping || frames == 0 {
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
        let (tx, rx) = bounded(2);
        self.stop.store(false, Ordering::SeqCst);
        let stop = self.stop.clone();
        let looping = self.settings.looping;
        let handle = std::thread::Builder::new()
            .name("replay-reader".into())
            .spawn(move || read_passes(reader, looping, tx, stop))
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
        frame.attitude = attitude;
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
