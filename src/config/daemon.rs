//! The daemon's sections of the configuration file: the frame source, the pipeline, the
//! publishers, the live position and attitude inputs, and logging. Every listener binds to
//! localhost unless the file says otherwise. Addresses, the simulated time, the camera's pixel
//! format and the NMEA talker are parsed into their types as the file is read ([`typed`]).

use super::{invalid, typed, Config, ConfigError};
use crate::formats::nmea::Talker;
use crate::formats::nmea::ThsMode;
use crate::pixel::{FormatName, PixelFormat};
use crate::publish::PublishConfig;
use chrono::{DateTime, Utc};
use serde::{Deserialize, Serialize};
use std::net::{Ipv4Addr, SocketAddr};
use std::path::PathBuf;

/// Which source feeds the daemon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SourceKind {
    /// Play a recording (`[source.replay]`).
    Replay,
    /// Frames rendered by the simulator (`[source.simulator]`).
    Simulator,
    /// The GigE Vision camera (`[source.camera]`), the default.
    #[default]
    Camera,
}

/// The THS mode indicator of valid headings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NmeaMode {
    /// `A` for the camera, `S` (simulator) for the simulator and replays.
    #[default]
    Auto,
    /// `A` whatever the source.
    Autonomous,
    /// `S` whatever the source.
    Simulator,
}

/// `[source]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SourceSection {
    /// `camera`, `replay` or `simulator`.
    pub kind: SourceKind,
    /// `[source.replay]`.
    pub replay: ReplaySection,
    /// `[source.simulator]`.
    pub simulator: SimulatorSection,
    /// `[source.camera]`.
    pub camera: CameraSection,
}

/// How the camera's exposure is set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ExposureMode {
    /// The daemon's own auto-exposure: the sky's brightest part just below saturation.
    #[default]
    Auto,
    /// `exposure_us`, unchanged.
    Fixed,
}

/// `[source.camera]`: the GigE Vision polarization camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSection {
    /// Which camera: its serial number, user-defined name, IP address or MAC address; ""
    /// opens the first PHX050S-P found.
    pub device: String,
    /// `Mono8`, `Mono12Packed`, `Mono12p` or `Mono16`, or LUCID's `Polarize…` name for one
    /// of them; the camera is set by whichever name it offers.
    #[serde(deserialize_with = "typed::camera_pixel_format")]
    pub pixel_format: FormatName,
    /// Region of interest `[offset_x, offset_y, width, height]` in full-sensor raw pixels;
    /// empty for the full sensor.
    pub roi: Vec<u32>,
    /// `auto` or `fixed`.
    pub exposure_mode: ExposureMode,
    /// Exposure time, µs: the fixed value, or where auto-exposure starts.
    pub exposure_us: f64,
    /// Auto-exposure range, µs.
    pub exposure_range_us: [f64; 2],
    /// Auto-exposure target: the brightest sky (99.5th percentile of pixels, the sun disc
    /// excluded) as a fraction of full scale.
    pub auto_exposure_target: f64,
    /// Analog gain, dB.
    pub gain_db: f64,
    /// Acquisition frame rate, frames per second.
    pub frame_rate_hz: f64,
    /// GigE Vision stream packet size (GevSCPSPacketSize), bytes; 0 negotiates the largest
    /// the path carries (jumbo frames where the NIC allows).
    pub packet_size: u32,
    /// Inter-packet delay (GevSCPD), ns, for cameras that share a link: spreads each
    /// frame's packets so that several cameras do not overrun the switch port; 0 leaves the
    /// camera's setting.
    pub packet_delay_ns: u32,
    /// Ask the camera to resend missing packets.
    pub packet_resend: bool,
    /// Receive socket buffer, bytes; 0 sizes it automatically from the frame size (raise
    /// `net.core.rmem_max` with the sysctl file shipped beside the unit).
    pub socket_buffer_bytes: u32,
    /// Buffers queued on the stream.
    pub stream_buffers: usize,
    /// Without a complete frame for this long the camera counts as lost and is reopened,
    /// seconds.
    pub frame_timeout_s: f64,
    /// Reconnection backoff: first and longest wait between attempts, seconds.
    pub reconnect_backoff_s: [f64; 2],
}

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            device: String::new(),
            pixel_format: PixelFormat::Mono8.into(),
            roi: Vec::new(),
            exposure_mode: ExposureMode::Auto,
            exposure_us: 2000.0,
            exposure_range_us: [20.0, 50_000.0],
            auto_exposure_target: 0.8,
            gain_db: 0.0,
            frame_rate_hz: 22.0,
            packet_size: 0,
            packet_delay_ns: 0,
            packet_resend: true,
            socket_buffer_bytes: 0,
            stream_buffers: 8,
            frame_timeout_s: 2.0,
            reconnect_backoff_s: [0.5, 10.0],
        }
    }
}

/// Replay pacing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ReplaySpeed {
    /// At the recorded frame times.
    #[default]
    Recorded,
    /// As fast as the pipeline takes frames.
    Fast,
    /// At `rate_hz`.
    Rate,
}

/// `[source.replay]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplaySection {
    /// The MCAP recording (relative paths are resolved against the configuration file).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// `recorded`, `fast` or `rate`.
    pub speed: ReplaySpeed,
    /// Frames per second with `speed = "rate"`.
    pub rate_hz: f64,
    /// Start again at the end.
    #[serde(rename = "loop")]
    pub looping: bool,
    /// Use the recording's `/ins/imu` roll and pitch for tilt compensation.
    pub use_recorded_attitude: bool,
}

impl Default for ReplaySection {
    fn default() -> Self {
        Self {
            path: None,
            speed: ReplaySpeed::Recorded,
            rate_hz: 22.0,
            looping: false,
            use_recorded_attitude: true,
        }
    }
}

/// `[source.simulator]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulatorSection {
    /// Delivery rate, frames per second.
    pub rate_hz: f64,
    /// Frames rendered at start (delivery cycles through them).
    pub frames: usize,
    /// Binning factor of the simulated PHX050S-P (1 = full 2448×2048).
    pub scale: u32,
    /// Heading of the first frame, degrees.
    pub heading_deg: f64,
    /// Heading change between rendered frames, degrees.
    pub heading_step_deg: f64,
    /// Simulated UTC time (RFC 3339); the sun comes from SPA at `[location]`.
    #[serde(deserialize_with = "typed::simulator_time")]
    pub time: DateTime<Utc>,
    /// Noise seed.
    pub seed: u64,
}

impl Default for SimulatorSection {
    fn default() -> Self {
        Self {
            rate_hz: 22.0,
            frames: 8,
            scale: 1,
            heading_deg: 0.0,
            heading_step_deg: 1.0,
            // 2026-06-21T09:00:00Z.
            time: DateTime::from_timestamp(1_782_032_400, 0).unwrap_or_default(),
            seed: 1,
        }
    }
}

/// `[pipeline]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineSection {
    /// Frames that may wait for processing; beyond it the oldest is dropped.
    pub queue_depth: usize,
}

impl Default for PipelineSection {
    fn default() -> Self {
        Self { queue_depth: 4 }
    }
}

/// `[publish]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PublishSection {
    /// Where the THS/HDT datagrams go.
    #[serde(deserialize_with = "typed::nmea_udp")]
    pub nmea_udp: Vec<SocketAddr>,
    /// Talker of the NMEA sentences (two upper-case letters or digits).
    #[serde(deserialize_with = "typed::nmea_talker")]
    pub nmea_talker: Talker,
    /// THS mode indicator of valid headings.
    pub nmea_mode: NmeaMode,
    /// NMEA TCP listener ("" disables).
    #[serde(
        deserialize_with = "typed::nmea_tcp",
        serialize_with = "typed::write_optional_addr"
    )]
    pub nmea_tcp: Option<SocketAddr>,
    /// gpsd JSON protocol TCP listener ("" disables).
    #[serde(
        deserialize_with = "typed::json_tcp",
        serialize_with = "typed::write_optional_addr"
    )]
    pub json_tcp: Option<SocketAddr>,
    /// Prometheus metrics and health HTTP listener ("" disables).
    #[serde(
        deserialize_with = "typed::http",
        serialize_with = "typed::write_optional_addr"
    )]
    pub http: Option<SocketAddr>,
    /// A heading older than this makes `/health` report it stale, seconds.
    pub stale_after_s: f64,
    /// Also print every frame's JSON line (class ATT) on standard output.
    pub stdout: bool,
    /// `[publish.ros2]`: the heading on ROS 2 topics.
    pub ros2: super::Ros2Section,
    /// `[publish.foxglove]`: the live view over the Foxglove WebSocket protocol.
    pub foxglove: FoxgloveSection,
}

/// `[publish.foxglove]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FoxgloveSection {
    /// Serve the Foxglove WebSocket protocol (needs the `foxglove` cargo feature).
    pub enabled: bool,
    /// Listener address.
    #[serde(deserialize_with = "typed::foxglove_address")]
    pub address: SocketAddr,
    /// Messages queued per client before the oldest are dropped, in [1, 1024].
    pub message_backlog: usize,
}

impl Default for FoxgloveSection {
    fn default() -> Self {
        Self {
            enabled: false,
            address: SocketAddr::from((Ipv4Addr::LOCALHOST, 8765)),
            message_backlog: 64,
        }
    }
}

impl Default for PublishSection {
    fn default() -> Self {
        let local = |port| SocketAddr::from((Ipv4Addr::LOCALHOST, port));
        Self {
            nmea_udp: vec![local(10110)],
            nmea_talker: Talker::DEFAULT,
            nmea_mode: NmeaMode::Auto,
            nmea_tcp: Some(local(10110)),
            json_tcp: Some(local(2948)),
            http: Some(local(9735)),
            stale_after_s: 2.0,
            stdout: false,
            ros2: super::Ros2Section::default(),
            foxglove: FoxgloveSection::default(),
        }
    }
}

/// `[inputs]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputsSection {
    /// UDP address receiving NMEA GGA/RMC from a GNSS receiver or the navigation system ("":
    /// static `[location]` only).
    #[serde(
        deserialize_with = "typed::position_udp",
        serialize_with = "typed::write_optional_addr"
    )]
    pub position_udp: Option<SocketAddr>,
    /// UDP address receiving `$PASHR` attitude from an INS ("" disables).
    #[serde(
        deserialize_with = "typed::attitude_udp",
        serialize_with = "typed::write_optional_addr"
    )]
    pub attitude_udp: Option<SocketAddr>,
    /// Live inputs older than this are ignored, seconds.
    pub max_age_s: f64,
    /// Use the live attitude's roll and pitch for tilt compensation.
    pub use_attitude_for_tilt: bool,
    /// Longest time between a frame and the attitude samples either side of it, seconds, for
    /// every attitude reference (live `$PASHR`, a recording's `/ins/imu`, an attitude CSV);
    /// 0: 1.5 sample intervals, at most 0.1 s.
    pub attitude_max_gap_s: f64,
}

impl Default for InputsSection {
    fn default() -> Self {
        Self {
            position_udp: None,
            attitude_udp: None,
            max_age_s: 5.0,
            use_attitude_for_tilt: true,
            attitude_max_gap_s: 0.0,
        }
    }
}

/// Log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LogFormat {
    /// Human-readable lines (journald adds the time).
    #[default]
    Text,
    /// One JSON object per line.
    Json,
}

/// `[logging]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoggingSection {
    /// `text` or `json`.
    pub format: LogFormat,
}

/// Slowest replay or simulator rate, frames per second (one frame in 1000 s).
pub const MIN_RATE_HZ: f64 = 0.001;
/// Longest age or staleness limit, seconds (`publish.stale_after_s`, `inputs.max_age_s`).
pub const MAX_AGE_S: f64 = 3600.0;
/// Largest inter-packet delay, ns (`source.camera.packet_delay_ns`): 1 ms between packets
/// already holds a full-resolution frame for seconds.
pub const MAX_PACKET_DELAY_NS: u32 = 1_000_000;

/// Largest stream socket buffer, bytes (`source.camera.socket_buffer_bytes`).
pub const MAX_SOCKET_BUFFER_BYTES: u32 = 1 << 30;

/// Checks the daemon sections, naming the first bad key.
pub(super) fn validate(
    source: &SourceSection,
    pipeline: &PipelineSection,
    publish: &PublishSection,
    inputs: &InputsSection,
) -> Result<(), ConfigError> {
    let bad = |key: &str, detail: String| Err(invalid(key, detail));
    if !(1..=64).contains(&pipeline.queue_depth) {
        return bad(
            "pipeline.queue_depth",
            format!(
                "pipeline.queue_depth = {}: must be in [1, 64]",
                pipeline.queue_depth
            ),
        );
    }
    let r = &source.replay;
    if !(r.rate_hz.is_finite() && r.rate_hz >= MIN_RATE_HZ && r.rate_hz <= 10_000.0) {
        return bad(
            "source.replay.rate_hz",
            format!(
                "source.replay.rate_hz = {}: must be in [{MIN_RATE_HZ}, 10000]",
                r.rate_hz
            ),
        );
    }
    validate_camera(&source.camera)?;
    let s = &source.simulator;
    if !(s.rate_hz.is_finite()
        && (s.rate_hz == 0.0 || s.rate_hz >= MIN_RATE_HZ)
        && s.rate_hz <= 1000.0)
    {
        return bad(
            "source.simulator.rate_hz",
            format!(
                "source.simulator.rate_hz = {}: must be 0 (as fast as possible) or in \
                 [{MIN_RATE_HZ}, 1000]",
                s.rate_hz
            ),
        );
    }
    for (key, v, limit) in [
        ("source.simulator.heading_deg", s.heading_deg, 360.0),
        (
            "source.simulator.heading_step_deg",
            s.heading_step_deg,
            180.0,
        ),
    ] {
        if !(v.is_finite() && v.abs() <= limit) {
            return bad(key, format!("{key} = {v}: must be in [-{limit}, {limit}]"));
        }
    }
    if !(1..=1000).contains(&s.frames) {
        return bad(
            "source.simulator.frames",
            format!(
                "source.simulator.frames = {}: must be in [1, 1000]",
                s.frames
            ),
        );
    }
    if !(1..=16).contains(&s.scale) {
        return bad(
            "source.simulator.scale",
            format!("source.simulator.scale = {}: must be in [1, 16]", s.scale),
        );
    }
    for (i, a) in publish.nmea_udp.iter().enumerate() {
        if a.port() == 0 {
            let key = format!("publish.nmea_udp[{i}]");
            return bad(
                &key,
                format!("{key} = \"{a}\": port 0 is not a destination; give the port to send to"),
            );
        }
    }
    let fox = &publish.foxglove;
    if !(1..=1024).contains(&fox.message_backlog) {
        return bad(
            "publish.foxglove.message_backlog",
            format!(
                "publish.foxglove.message_backlog = {}: must be in [1, 1024]",
                fox.message_backlog
            ),
        );
    }
    if fox.enabled && !cfg!(feature = "foxglove") {
        return bad(
            "publish.foxglove.enabled",
            "publish.foxglove.enabled = true: this build has no Foxglove support (build with \
             the cargo feature foxglove)"
                .to_string(),
        );
    }
    for (key, v) in [
        ("publish.stale_after_s", publish.stale_after_s),
        ("inputs.max_age_s", inputs.max_age_s),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= MAX_AGE_S) {
            return bad(
                key,
                format!("{key} = {v}: must be in (0, {MAX_AGE_S}] seconds"),
            );
        }
    }
    super::ros2::validate(&publish.ros2)?;
    let gap = inputs.attitude_max_gap_s;
    if !(gap.is_finite() && (0.0..=10.0).contains(&gap)) {
        return bad(
            "inputs.attitude_max_gap_s",
            format!(
                "inputs.attitude_max_gap_s = {gap}: must be in [0, 10] seconds (0: from the \
                 sample rate)"
            ),
        );
    }
    Ok(())
}

fn validate_camera(c: &CameraSection) -> Result<(), ConfigError> {
    let bad = |key: &str, detail: String| Err(invalid(&format!("source.camera.{key}"), detail));
    if !c.roi.is_empty() {
        if c.roi.len() != 4 {
            return bad(
                "roi",
                format!(
                    "roi has {} numbers: give [offset_x, offset_y, width, height] or []",
                    c.roi.len()
                ),
            );
        }
        if c.roi.iter().any(|&v| v > crate::optics::MAX_SENSOR_SIDE_PX) {
            return bad(
                "roi",
                format!(
                    "roi = {:?}: every number must be at most {} raw pixels",
                    c.roi,
                    crate::optics::MAX_SENSOR_SIDE_PX
                ),
            );
        }
        if c.roi.iter().any(|v| v % 2 != 0) || c.roi[2] == 0 || c.roi[3] == 0 {
            return bad(
                "roi",
                format!(
                    "roi = {:?}: offsets and sizes must be even (whole 2×2 polarizer blocks) and sizes non-zero",
                    c.roi
                ),
            );
        }
    }
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !positive(c.exposure_us) || c.exposure_us > 10_000_000.0 {
        return bad(
            "exposure_us",
            format!("exposure_us = {}: must be in (0, 1e7] µs", c.exposure_us),
        );
    }
    let [lo, hi] = c.exposure_range_us;
    if !(positive(lo) && positive(hi) && lo < hi && hi <= 10_000_000.0) {
        return bad(
            "exposure_range_us",
            format!("exposure_range_us = [{lo}, {hi}]: needs 0 < min < max <= 1e7 µs"),
        );
    }
    if !(c.auto_exposure_target > 0.05 && c.auto_exposure_target < 1.0) {
        return bad(
            "auto_exposure_target",
            format!(
                "auto_exposure_target = {}: must be in (0.05, 1) of full scale",
                c.auto_exposure_target
            ),
        );
    }
    if !(c.gain_db.is_finite() && (0.0..=48.0).contains(&c.gain_db)) {
        return bad(
            "gain_db",
            format!("gain_db = {}: must be in [0, 48]", c.gain_db),
        );
    }
    if !(positive(c.frame_rate_hz) && c.frame_rate_hz <= 1000.0) {
        return bad(
            "frame_rate_hz",
            format!("frame_rate_hz = {}: must be in (0, 1000]", c.frame_rate_hz),
        );
    }
    if c.packet_size != 0 && !(576..=16_384).contains(&c.packet_size) {
        return bad(
            "packet_size",
            format!(
                "packet_size = {}: must be 0 (negotiate) or in [576, 16384] bytes",
                c.packet_size
            ),
        );
    }
    if c.packet_delay_ns > MAX_PACKET_DELAY_NS {
        return bad(
            "packet_delay_ns",
            format!(
                "packet_delay_ns = {}: must be in [0, {MAX_PACKET_DELAY_NS}] ns",
                c.packet_delay_ns
            ),
        );
    }
    if c.socket_buffer_bytes > MAX_SOCKET_BUFFER_BYTES {
        return bad(
            "socket_buffer_bytes",
            format!(
                "socket_buffer_bytes = {}: must be in [0, {MAX_SOCKET_BUFFER_BYTES}]",
                c.socket_buffer_bytes
            ),
        );
    }
    if !(2..=64).contains(&c.stream_buffers) {
        return bad(
            "stream_buffers",
            format!("stream_buffers = {}: must be in [2, 64]", c.stream_buffers),
        );
    }
    if !(positive(c.frame_timeout_s) && c.frame_timeout_s <= 600.0) {
        return bad(
            "frame_timeout_s",
            format!(
                "frame_timeout_s = {}: must be in (0, 600]",
                c.frame_timeout_s
            ),
        );
    }
    let [b0, b1] = c.reconnect_backoff_s;
    if !(positive(b0) && positive(b1) && b0 <= b1 && b1 <= 3600.0) {
        return bad(
            "reconnect_backoff_s",
            format!("reconnect_backoff_s = [{b0}, {b1}]: needs 0 < first <= longest <= 3600"),
        );
    }
    Ok(())
}

impl Config {
    /// The publishers `[publish]` describes: the THS mode of `publish.nmea_mode` for the
    /// configured source, the settings the file has no key for at their defaults.
    pub fn publish_config(&self) -> PublishConfig {
        let mode = match (self.publish.nmea_mode, self.source.kind) {
            (NmeaMode::Autonomous, _) | (NmeaMode::Auto, SourceKind::Camera) => ThsMode::Autonomous,
            (NmeaMode::Simulator, _) | (NmeaMode::Auto, _) => ThsMode::Simulator,
        };
        PublishConfig::new(&self.publish, mode)
    }
}
