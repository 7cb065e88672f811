//! Process metrics in the Prometheus text exposition format 0.0.4, without a metrics crate.
//!
//! [`Metrics`] is a bag of atomics shared as `Arc<Metrics>`: updating it is a relaxed atomic
//! operation and allocates nothing; [`Metrics::render`] writes the text for `GET /metrics`.
//! f64 gauges are stored as the bits of the float in an `AtomicU64`; NaN means "no value yet".

use crate::engine::{HeadingSolution, SolveFailure, SunDiscStatus};
use std::fmt::Write as _;
use std::sync::atomic::{AtomicI64, AtomicU64, AtomicU8, Ordering::Relaxed};

/// Upper bounds of the stage-duration histogram buckets, seconds (`+Inf` is implicit).
pub const STAGE_BUCKETS: [f64; 12] = [
    0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.5,
];

/// Why a frame has no heading, as a label of `skycompass_frames_failed_total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailReason {
    /// [`SolveFailure::FrameSize`].
    FrameSize,
    /// [`SolveFailure::TooFewUnits`].
    TooFewUnits,
    /// [`SolveFailure::ResidualTooLarge`].
    ResidualTooLarge,
    /// [`SolveFailure::SunPosition`].
    SunPosition,
    /// [`SolveFailure::SunElevation`]: an integrity failure.
    SunElevation,
    /// [`SolveFailure::Geometry`]: an integrity failure.
    Geometry,
    /// [`SolveFailure::Similarity`]: an integrity failure.
    Similarity,
    /// [`SolveFailure::ResidualStructure`]: an integrity failure.
    ResidualStructure,
    /// [`SolveFailure::Decode`]: the frame's pixels could not be decoded.
    Decode,
    /// A status report while no frames arrive ([`crate::publish::Outcome::NoFrame`]): not a
    /// frame, so never counted; the series stays at 0.
    NoFrame,
    /// [`SolveFailure::Position`]: the live position was refused.
    Position,
    /// [`SolveFailure::Attitude`]: tilt configured, no attitude at the frame's time, or the
    /// live attitude was refused.
    Attitude,
    /// [`SolveFailure::Clouds`]: too little usable sky, cloud covers it.
    Clouds,
    /// [`SolveFailure::Obstructed`]: too little usable sky, obstructions hide it.
    Obstructed,
    /// [`SolveFailure::SunDisc`]: the sun disc disagrees with the solution, an integrity
    /// failure.
    SunDisc,
    /// [`SolveFailure::Lost`]: the track is lost and the next cold search not yet due.
    Lost,
    /// [`SolveFailure::Undetermined`]: the heading rests on one patch of sky, an integrity
    /// failure.
    Undetermined,
}

impl FailReason {
    /// Every reason, in label order.
    pub const ALL: [FailReason; 17] = [
        FailReason::FrameSize,
        FailReason::TooFewUnits,
        FailReason::ResidualTooLarge,
        FailReason::SunPosition,
        FailReason::SunElevation,
        FailReason::Geometry,
        FailReason::Similarity,
        FailReason::ResidualStructure,
        FailReason::Decode,
        FailReason::NoFrame,
        FailReason::Position,
        FailReason::Attitude,
        FailReason::SunDisc,
        FailReason::Clouds,
        FailReason::Obstructed,
        FailReason::Lost,
        FailReason::Undetermined,
    ];

    /// The label value.
    pub fn label(self) -> &'static str {
        match self {
            FailReason::FrameSize => "frame_size",
            FailReason::TooFewUnits => "too_few_units",
            FailReason::ResidualTooLarge => "residual_too_large",
            FailReason::SunPosition => "sun_position",
            FailReason::SunElevation => "sun_elevation",
            FailReason::Geometry => "geometry",
            FailReason::Similarity => "similarity",
            FailReason::ResidualStructure => "residual_structure",
            FailReason::Decode => "decode",
            FailReason::NoFrame => "no_frame",
            FailReason::Position => "position",
            FailReason::Attitude => "attitude",
            FailReason::SunDisc => "sun_disc",
            FailReason::Clouds => "clouds",
            FailReason::Obstructed => "obstructed",
            FailReason::Lost => "lost",
            FailReason::Undetermined => "undetermined",
        }
    }

    /// The reason of an engine failure.
    pub fn of(failure: &SolveFailure) -> Self {
        match failure {
            SolveFailure::FrameSize { .. } => FailReason::FrameSize,
            SolveFailure::TooFewUnits { .. } => FailReason::TooFewUnits,
            SolveFailure::ResidualTooLarge { .. } => FailReason::ResidualTooLarge,
            SolveFailure::SunPosition { .. } => FailReason::SunPosition,
            SolveFailure::SunElevation { .. } => FailReason::SunElevation,
            SolveFailure::Geometry { .. } => FailReason::Geometry,
            SolveFailure::Similarity { .. } => FailReason::Similarity,
            SolveFailure::ResidualStructure { .. } => FailReason::ResidualStructure,
            SolveFailure::Decode { .. } => FailReason::Decode,
            SolveFailure::Position { .. } => FailReason::Position,
            SolveFailure::Attitude { .. } => FailReason::Attitude,
            SolveFailure::SunDisc { .. } => FailReason::SunDisc,
            SolveFailure::Clouds { .. } => FailReason::Clouds,
            SolveFailure::Obstructed { .. } => FailReason::Obstructed,
            SolveFailure::Lost { .. } => FailReason::Lost,
            SolveFailure::Undetermined => FailReason::Undetermined,
        }
    }

    /// Why a solution is not valid ([`HeadingSolution::is_valid`]); None when it is. A
    /// solution with neither a heading nor an error had no time or place for the sun.
    pub fn of_solution(s: &HeadingSolution) -> Option<Self> {
        if s.is_valid() {
            return None;
        }
        Some(
            s.error
                .as_ref()
                .map_or(FailReason::SunPosition, FailReason::of),
        )
    }
}

/// The sun disc's statuses, in label order of `skycompass_sun_disc_total`.
const SUN_DISC_STATUSES: [SunDiscStatus; 4] = [
    SunDiscStatus::Used,
    SunDiscStatus::NotVisible,
    SunDiscStatus::Rejected,
    SunDiscStatus::Disabled,
];

/// A live input, as a label of `skycompass_input_errors_total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputSource {
    /// GGA/RMC position input.
    Position,
    /// `$PASHR` attitude input.
    Attitude,
}

impl InputSource {
    /// Every source, in label order.
    pub const ALL: [InputSource; 2] = [InputSource::Position, InputSource::Attitude];

    /// The label value.
    pub fn label(self) -> &'static str {
        match self {
            InputSource::Position => "position",
            InputSource::Attitude => "attitude",
        }
    }
}

/// Why a replay skipped part of its recording, as the `reason` label of
/// `skycompass_input_errors_total{source="replay"}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayError {
    /// A message that does not decode: wrong encoding or schema, truncated CDR, bad metadata
    /// JSON, an image whose data does not match its size, a NaN orientation.
    Message,
    /// A chunk that does not decompress or fails its CRC, or a damaged record; reading went on
    /// at the next chunk.
    Chunk,
    /// Messages the recording's summary counts that could not be found in its data.
    Missing,
    /// The recording ends early (no footer, a record cut off).
    Truncated,
}

impl ReplayError {
    /// Every reason, in label order.
    pub const ALL: [ReplayError; 4] = [
        ReplayError::Message,
        ReplayError::Chunk,
        ReplayError::Missing,
        ReplayError::Truncated,
    ];

    /// The label value.
    pub fn label(self) -> &'static str {
        match self {
            ReplayError::Message => "message",
            ReplayError::Chunk => "chunk",
            ReplayError::Missing => "missing",
            ReplayError::Truncated => "truncated",
        }
    }
}

/// A publisher, as a label of `skycompass_publish_errors_total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sink {
    /// NMEA datagrams.
    Udp,
    /// NMEA TCP clients.
    TcpNmea,
    /// JSON-lines TCP clients.
    TcpJson,
    /// ROS 2 topics over DDS.
    Ros2,
}

impl Sink {
    /// Every sink, in label order.
    pub const ALL: [Sink; 4] = [Sink::Udp, Sink::TcpNmea, Sink::TcpJson, Sink::Ros2];

    /// The label value.
    pub fn label(self) -> &'static str {
        match self {
            Sink::Udp => "udp",
            Sink::TcpNmea => "tcp_nmea",
            Sink::TcpJson => "tcp_json",
            Sink::Ros2 => "ros2",
        }
    }
}

/// A timed stage, as a label of `skycompass_stage_seconds`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Waiting in the pipeline queue.
    Queue,
    /// Measurement and fit of one frame.
    MeasureFit,
    /// Sending one report to the UDP targets.
    Publish,
    /// Capture time to the hand-over to the publishers (wall clock).
    CaptureToPublish,
}

impl Stage {
    /// Every stage, in label order.
    pub const ALL: [Stage; 4] = [
        Stage::Queue,
        Stage::MeasureFit,
        Stage::Publish,
        Stage::CaptureToPublish,
    ];

    /// The label value.
    pub fn label(self) -> &'static str {
        match self {
            Stage::Queue => "queue",
            Stage::MeasureFit => "measure_fit",
            Stage::Publish => "publish",
            Stage::CaptureToPublish => "capture_to_publish",
        }
    }
}

/// What the frame source is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceState {
    /// Opening, not yet delivering frames.
    #[default]
    Starting,
    /// Delivering frames.
    Streaming,
    /// Open but no frame for a while.
    Stalled,
    /// Gone; being reopened.
    Lost,
    /// Ended (a replay reached its end).
    Finished,
}

impl SourceState {
    /// Every state, in label order.
    pub const ALL: [SourceState; 5] = [
        SourceState::Starting,
        SourceState::Streaming,
        SourceState::Stalled,
        SourceState::Lost,
        SourceState::Finished,
    ];

    /// The label value.
    pub fn label(self) -> &'static str {
        match self {
            SourceState::Starting => "starting",
            SourceState::Streaming => "streaming",
            SourceState::Stalled => "stalled",
            SourceState::Lost => "lost",
            SourceState::Finished => "finished",
        }
    }

    fn from_u8(v: u8) -> Self {
        Self::ALL.get(usize::from(v)).copied().unwrap_or_default()
    }
}

/// An f64 gauge stored as bits.
#[derive(Debug)]
struct Gauge(AtomicU64);

impl Gauge {
    fn new() -> Self {
        Self(AtomicU64::new(f64::NAN.to_bits()))
    }
    fn set(&self, v: f64) {
        self.0.store(v.to_bits(), Relaxed);
    }
    fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Relaxed))
    }
}

/// A fixed-bucket histogram: per-bucket (non-cumulative) counts, a count and a sum.
#[derive(Debug)]
struct Histogram {
    buckets: [AtomicU64; STAGE_BUCKETS.len()],
    count: AtomicU64,
    sum: AtomicU64,
}

impl Histogram {
    fn new() -> Self {
        Self {
            buckets: std::array::from_fn(|_| AtomicU64::new(0)),
            count: AtomicU64::new(0),
            sum: AtomicU64::new(0f64.to_bits()),
        }
    }

    fn observe(&self, secs: f64) {
        if secs.is_nan() {
            return;
        }
        let v = secs.max(0.0);
        if let Some(i) = STAGE_BUCKETS.iter().position(|&le| v <= le) {
            self.buckets[i].fetch_add(1, Relaxed);
        }
        self.count.fetch_add(1, Relaxed);
        let _ = self.sum.fetch_update(Relaxed, Relaxed, |b| {
            Some((f64::from_bits(b) + v).to_bits())
        });
    }
}

/// The process's metrics. All updates are relaxed atomic operations.
#[derive(Debug)]
pub struct Metrics {
    frames_in: AtomicU64,
    frames_dropped: AtomicU64,
    frames_incomplete: AtomicU64,
    frames_solved: AtomicU64,
    frames_failed: [AtomicU64; FailReason::ALL.len()],
    sun_disc: [AtomicU64; SUN_DISC_STATUSES.len()],
    position_updates: AtomicU64,
    attitude_updates: AtomicU64,
    input_errors: [AtomicU64; InputSource::ALL.len()],
    replay_errors: [AtomicU64; ReplayError::ALL.len()],
    publish_errors: [AtomicU64; Sink::ALL.len()],
    tcp_clients_dropped: [AtomicU64; Sink::ALL.len()],
    tcp_clients_refused: [AtomicU64; Sink::ALL.len()],
    http_refused: AtomicU64,
    live_captures: AtomicU64,
    live_renders: AtomicU64,
    source_restarts: AtomicU64,
    heading_deg: Gauge,
    heading_std_deg: Gauge,
    residual_rms_deg: Gauge,
    similarity: Gauge,
    usable_sky_fraction: Gauge,
    camera_temperature_c: Gauge,
    units_used: AtomicU64,
    source_state: AtomicU8,
    queue_depth: AtomicI64,
    tcp_clients: AtomicI64,
    stages: [Histogram; Stage::ALL.len()],
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

fn counters<const N: usize>() -> [AtomicU64; N] {
    std::array::from_fn(|_| AtomicU64::new(0))
}

impl Metrics {
    /// All counters zero, gauges unset (NaN), source starting.
    pub fn new() -> Self {
        Self {
            frames_in: AtomicU64::new(0),
            frames_dropped: AtomicU64::new(0),
            frames_incomplete: AtomicU64::new(0),
            frames_solved: AtomicU64::new(0),
            frames_failed: counters(),
            sun_disc: counters(),
            position_updates: AtomicU64::new(0),
            attitude_updates: AtomicU64::new(0),
            input_errors: counters(),
            replay_errors: counters(),
            publish_errors: counters(),
            tcp_clients_dropped: counters(),
            tcp_clients_refused: counters(),
            http_refused: AtomicU64::new(0),
            live_captures: AtomicU64::new(0),
            live_renders: AtomicU64::new(0),
            source_restarts: AtomicU64::new(0),
            heading_deg: Gauge::new(),
            heading_std_deg: Gauge::new(),
            residual_rms_deg: Gauge::new(),
            similarity: Gauge::new(),
            usable_sky_fraction: Gauge::new(),
            camera_temperature_c: Gauge::new(),
            units_used: AtomicU64::new(0),
            source_state: AtomicU8::new(0),
            queue_depth: AtomicI64::new(0),
            tcp_clients: AtomicI64::new(0),
            stages: std::array::from_fn(|_| Histogram::new()),
        }
    }

    /// A frame arrived from the source.
    pub fn inc_frames_in(&self) {
        self.frames_in.fetch_add(1, Relaxed);
    }
    /// A frame was dropped because the pipeline queue was full.
    pub fn inc_frames_dropped(&self) {
        self.frames_dropped.fetch_add(1, Relaxed);
    }

    /// Frames dropped so far.
    pub fn frames_dropped(&self) -> u64 {
        self.frames_dropped.load(Relaxed)
    }
    /// A camera frame arrived with missing packets.
    pub fn inc_frames_incomplete(&self) {
        self.frames_incomplete.fetch_add(1, Relaxed);
    }
    /// A frame gave a heading.
    pub fn inc_frames_solved(&self) {
        self.frames_solved.fetch_add(1, Relaxed);
    }
    /// A frame gave no heading.
    pub fn inc_frames_failed(&self, reason: FailReason) {
        self.frames_failed[reason as usize].fetch_add(1, Relaxed);
    }
    /// A live position was accepted.
    pub fn inc_position_updates(&self) {
        self.position_updates.fetch_add(1, Relaxed);
    }
    /// A live attitude was accepted.
    pub fn inc_attitude_updates(&self) {
        self.attitude_updates.fetch_add(1, Relaxed);
    }
    /// A live input sentence was refused.
    pub fn inc_input_errors(&self, source: InputSource) {
        self.input_errors[source as usize].fetch_add(1, Relaxed);
    }
    /// A replay skipped `n` messages (or one damaged part of its recording) for `reason`.
    pub fn add_replay_errors(&self, reason: ReplayError, n: u64) {
        self.replay_errors[reason as usize].fetch_add(n, Relaxed);
    }
    /// What the replay skipped for `reason` so far.
    pub fn replay_errors(&self, reason: ReplayError) -> u64 {
        self.replay_errors[reason as usize].load(Relaxed)
    }
    /// A publisher failed to deliver (a send error, a dropped client).
    pub fn inc_publish_errors(&self, sink: Sink) {
        self.publish_errors[sink as usize].fetch_add(1, Relaxed);
    }
    /// A TCP client was dropped because its outgoing queue stayed full (it does not read).
    pub fn inc_tcp_clients_dropped(&self, sink: Sink) {
        self.tcp_clients_dropped[sink as usize].fetch_add(1, Relaxed);
    }
    /// A TCP client was refused because the listener had its most clients.
    pub fn inc_tcp_clients_refused(&self, sink: Sink) {
        self.tcp_clients_refused[sink as usize].fetch_add(1, Relaxed);
    }
    /// An HTTP connection was refused (too many in all or from its address).
    pub fn inc_http_refused(&self) {
        self.http_refused.fetch_add(1, Relaxed);
    }
    /// The counter `tcp_clients_dropped{sink}`.
    pub fn tcp_clients_dropped(&self, sink: Sink) -> u64 {
        self.tcp_clients_dropped[sink as usize].load(Relaxed)
    }
    /// The counter `tcp_clients_refused{sink}`.
    pub fn tcp_clients_refused(&self, sink: Sink) -> u64 {
        self.tcp_clients_refused[sink as usize].load(Relaxed)
    }
    /// The counter `http_refused`.
    pub fn http_refused(&self) -> u64 {
        self.http_refused.load(Relaxed)
    }
    /// The processing thread captured a frame for the live view.
    pub fn inc_live_captures(&self) {
        self.live_captures.fetch_add(1, Relaxed);
    }
    /// The counter `live_captures`.
    pub fn live_captures(&self) -> u64 {
        self.live_captures.load(Relaxed)
    }
    /// The live view's renderer turned a capture into images.
    pub fn inc_live_renders(&self) {
        self.live_renders.fetch_add(1, Relaxed);
    }
    /// The counter `live_renders`.
    pub fn live_renders(&self) -> u64 {
        self.live_renders.load(Relaxed)
    }
    /// The frame source was reopened.
    pub fn inc_source_restarts(&self) {
        self.source_restarts.fetch_add(1, Relaxed);
    }

    /// Counts a solution as solved or failed and sets the solution gauges (NaN for what the
    /// solution does not have). A solution with a heading and an error counts as failed.
    pub fn record_solution(&self, s: &HeadingSolution) {
        match FailReason::of_solution(s) {
            None => self.inc_frames_solved(),
            Some(reason) => self.inc_frames_failed(reason),
        }
        if let Some(i) = SUN_DISC_STATUSES
            .iter()
            .position(|st| *st == s.sun_disc.status)
        {
            self.sun_disc[i].fetch_add(1, Relaxed);
        }
        // The fit's gauges also for a fit without a sun position (no heading, no error).
        let fitted = s.error.is_none();
        let g = |v: Option<f64>| v.filter(|_| fitted).unwrap_or(f64::NAN);
        self.heading_deg.set(g(s.heading_deg));
        self.heading_std_deg.set(g(s.heading_std_deg));
        self.residual_rms_deg.set(g(s.residual_rms_deg));
        self.similarity.set(g(s.similarity));
        // Also for a frame without a fit: how much sky was left is what tells why.
        self.usable_sky_fraction.set(s.usable_sky_fraction);
        self.units_used.store(s.units_used as u64, Relaxed);
    }

    /// Sets the heading gauge, degrees (NaN: none).
    pub fn set_heading_deg(&self, v: f64) {
        self.heading_deg.set(v);
    }
    /// Sets the heading uncertainty gauge, degrees.
    pub fn set_heading_std_deg(&self, v: f64) {
        self.heading_std_deg.set(v);
    }
    /// Sets the RMS AOP residual gauge, degrees.
    pub fn set_residual_rms_deg(&self, v: f64) {
        self.residual_rms_deg.set(v);
    }
    /// Sets the similarity gauge.
    pub fn set_similarity(&self, v: f64) {
        self.similarity.set(v);
    }
    /// Sets the camera's reported device temperature, °C (NaN: not known).
    pub fn set_camera_temperature_c(&self, v: f64) {
        self.camera_temperature_c.set(v);
    }

    /// The camera temperature gauge, °C (NaN: not known).
    pub fn camera_temperature_c(&self) -> f64 {
        self.camera_temperature_c.get()
    }

    /// Sets the units-used gauge.
    pub fn set_units_used(&self, v: usize) {
        self.units_used.store(v as u64, Relaxed);
    }
    /// Sets the source state (and with it `skycompass_source_up`, 1 while streaming).
    pub fn set_source_state(&self, state: SourceState) {
        self.source_state.store(state as u8, Relaxed);
    }
    /// The source state.
    pub fn source_state(&self) -> SourceState {
        SourceState::from_u8(self.source_state.load(Relaxed))
    }
    /// Sets the pipeline queue depth gauge.
    pub fn set_queue_depth(&self, v: usize) {
        self.queue_depth.store(v as i64, Relaxed);
    }
    /// One more TCP client connected.
    pub fn inc_tcp_clients(&self) {
        self.tcp_clients.fetch_add(1, Relaxed);
    }
    /// One TCP client fewer.
    pub fn dec_tcp_clients(&self) {
        self.tcp_clients.fetch_sub(1, Relaxed);
    }
    /// Connected TCP clients (NMEA and JSON).
    pub fn tcp_clients(&self) -> i64 {
        self.tcp_clients.load(Relaxed)
    }
    /// Records a stage duration, seconds (negative clamps to 0, NaN is ignored).
    pub fn observe_stage(&self, stage: Stage, secs: f64) {
        self.stages[stage as usize].observe(secs);
    }

    /// The counter `publish_errors{sink}`.
    pub fn publish_errors(&self, sink: Sink) -> u64 {
        self.publish_errors[sink as usize].load(Relaxed)
    }
    /// The counter `input_errors{source}`.
    pub fn input_errors(&self, source: InputSource) -> u64 {
        self.input_errors[source as usize].load(Relaxed)
    }
    /// The counter `position_updates`.
    pub fn position_updates(&self) -> u64 {
        self.position_updates.load(Relaxed)
    }
    /// The counter `attitude_updates`.
    pub fn attitude_updates(&self) -> u64 {
        self.attitude_updates.load(Relaxed)
    }

    /// The text exposition (format 0.0.4).
    pub fn render(&self) -> String {
        let mut o = String::with_capacity(8192);
        let head = |o: &mut String, name: &str, kind: &str, help: &str| {
            let _ = writeln!(o, "# HELP skycompass_{name} {help}");
            let _ = writeln!(o, "# TYPE skycompass_{name} {kind}");
        };
        let counter = |o: &mut String, name: &str, help: &str, v: &AtomicU64| {
            head(o, name, "counter", help);
            let _ = writeln!(o, "skycompass_{name} {}", v.load(Relaxed));
        };
        let gauge = |o: &mut String, name: &str, help: &str, v: f64| {
            head(o, name, "gauge", help);
            let _ = writeln!(o, "skycompass_{name} {}", fmt_f64(v));
        };
        let labelled = |o: &mut String,
                        name: &str,
                        help: &str,
                        label: &str,
                        values: &[AtomicU64],
                        names: &mut dyn Iterator<Item = &'static str>| {
            head(o, name, "counter", help);
            for (v, l) in values.iter().zip(names) {
                let _ = writeln!(
                    o,
                    "skycompass_{name}{{{label}=\"{l}\"}} {}",
                    v.load(Relaxed)
                );
            }
        };

        counter(
            &mut o,
            "frames_in_total",
            "Frames received from the source.",
            &self.frames_in,
        );
        counter(
            &mut o,
            "frames_dropped_total",
            "Frames dropped because the pipeline queue was full.",
            &self.frames_dropped,
        );
        counter(
            &mut o,
            "frames_incomplete_total",
            "Camera frames with missing packets.",
            &self.frames_incomplete,
        );
        counter(
            &mut o,
            "frames_solved_total",
            "Frames that gave a heading.",
            &self.frames_solved,
        );
        labelled(
            &mut o,
            "frames_failed_total",
            "Frames that gave no heading, by reason.",
            "reason",
            &self.frames_failed,
            &mut FailReason::ALL.iter().map(|r| r.label()),
        );
        labelled(
            &mut o,
            "sun_disc_total",
            "Frames by what became of the sun disc: used (fused, half-turn settled), not_visible, rejected (not a usable disc, or one that disagrees: then the frame is invalid with reason sun_disc), disabled.",
            "status",
            &self.sun_disc,
            &mut SUN_DISC_STATUSES.iter().map(|st| st.name()),
        );
        counter(
            &mut o,
            "position_updates_total",
            "Live positions accepted.",
            &self.position_updates,
        );
        counter(
            &mut o,
            "attitude_updates_total",
            "Live attitudes accepted.",
            &self.attitude_updates,
        );
        labelled(
            &mut o,
            "input_errors_total",
            "Live input sentences refused, by input; replayed messages skipped, by reason.",
            "source",
            &self.input_errors,
            &mut InputSource::ALL.iter().map(|s| s.label()),
        );
        for (r, v) in ReplayError::ALL.iter().zip(&self.replay_errors) {
            let _ = writeln!(
                o,
                "skycompass_input_errors_total{{source=\"replay\",reason=\"{}\"}} {}",
                r.label(),
                v.load(Relaxed)
            );
        }
        labelled(
            &mut o,
            "publish_errors_total",
            "Publisher send failures and dropped clients, by sink.",
            "sink",
            &self.publish_errors,
            &mut Sink::ALL.iter().map(|s| s.label()),
        );
        labelled(
            &mut o,
            "tcp_clients_dropped_total",
            "TCP clients dropped because their outgoing queue stayed full, by sink.",
            "sink",
            &self.tcp_clients_dropped,
            &mut Sink::ALL.iter().map(|s| s.label()),
        );
        labelled(
            &mut o,
            "tcp_clients_refused_total",
            "TCP clients refused because the listener was full, by sink.",
            "sink",
            &self.tcp_clients_refused,
            &mut Sink::ALL.iter().map(|s| s.label()),
        );
        counter(
            &mut o,
            "http_refused_total",
            "HTTP connections refused: too many in all or from one address.",
            &self.http_refused,
        );
        counter(
            &mut o,
            "live_captures_total",
            "Frames the processing thread captured for the live view (only while a viewer asks).",
            &self.live_captures,
        );
        counter(
            &mut o,
            "live_renders_total",
            "Live view captures rendered into images.",
            &self.live_renders,
        );
        counter(
            &mut o,
            "source_restarts_total",
            "Times the frame source was reopened.",
            &self.source_restarts,
        );
        gauge(
            &mut o,
            "heading_deg",
            "Last true heading, degrees (NaN: none).",
            self.heading_deg.get(),
        );
        gauge(
            &mut o,
            "heading_std_deg",
            "1-sigma uncertainty of the last heading, degrees.",
            self.heading_std_deg.get(),
        );
        gauge(
            &mut o,
            "residual_rms_deg",
            "RMS angle-of-polarization residual of the last fit, degrees.",
            self.residual_rms_deg.get(),
        );
        gauge(
            &mut o,
            "similarity",
            "Fraction of units within 10 degrees of the model in the last fit.",
            self.similarity.get(),
        );
        gauge(
            &mut o,
            "usable_sky_fraction",
            "Share of the FOV's units that entered the last frame's fit (clouds, obstructions and the static mask take the rest).",
            self.usable_sky_fraction.get(),
        );
        gauge(
            &mut o,
            "camera_temperature_celsius",
            "The camera's DeviceTemperature, degrees Celsius (NaN: not offered or not read).",
            self.camera_temperature_c.get(),
        );
        gauge(
            &mut o,
            "units_used",
            "Units in the last fit.",
            self.units_used.load(Relaxed) as f64,
        );
        let state = self.source_state();
        gauge(
            &mut o,
            "source_up",
            "1 while the frame source is streaming.",
            if state == SourceState::Streaming {
                1.0
            } else {
                0.0
            },
        );
        head(
            &mut o,
            "source_state",
            "gauge",
            "Frame source state (state set).",
        );
        for s in SourceState::ALL {
            let _ = writeln!(
                o,
                "skycompass_source_state{{state=\"{}\"}} {}",
                s.label(),
                u8::from(s == state)
            );
        }
        gauge(
            &mut o,
            "queue_depth",
            "Frames waiting in the pipeline queue.",
            self.queue_depth.load(Relaxed) as f64,
        );
        gauge(
            &mut o,
            "tcp_clients",
            "Connected NMEA and JSON TCP clients.",
            self.tcp_clients.load(Relaxed) as f64,
        );
        head(
            &mut o,
            "stage_seconds",
            "histogram",
            "Duration of processing stages, seconds.",
        );
        for (stage, h) in Stage::ALL.iter().zip(&self.stages) {
            let l = stage.label();
            let mut cum = 0u64;
            for (le, b) in STAGE_BUCKETS.iter().zip(&h.buckets) {
                cum += b.load(Relaxed);
                let _ = writeln!(
                    o,
                    "skycompass_stage_seconds_bucket{{stage=\"{l}\",le=\"{le}\"}} {cum}"
                );
            }
            // Read the count after the buckets so that +Inf never falls below them.
            let count = h.count.load(Relaxed).max(cum);
            let _ = writeln!(
                o,
                "skycompass_stage_seconds_bucket{{stage=\"{l}\",le=\"+Inf\"}} {count}"
            );
            let _ = writeln!(
                o,
                "skycompass_stage_seconds_sum{{stage=\"{l}\"}} {}",
                fmt_f64(f64::from_bits(h.sum.load(Relaxed)))
            );
            let _ = writeln!(o, "skycompass_stage_seconds_count{{stage=\"{l}\"}} {count}");
        }
        o
    }
}

/// A float as Prometheus writes it (`NaN`, `+Inf`, `-Inf`, else the shortest round trip).
fn fmt_f64(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == f64::INFINITY {
        "+Inf".into()
    } else if v == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        format!("{v}")
    }
}

#[cfg(test)]
mod tests;
