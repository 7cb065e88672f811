//! The heading on ROS 2 topics over DDS, with `ros2-client` on RustDDS (no ROS installation),
//! for `robot_localization` and `navsat_transform` (REP 103/105).
//!
//! * `sensor_msgs/msg/Imu` on `[publish.ros2] imu_topic` for every valid heading whose
//!   half-turn choice is safe: the
//!   orientation of the body frame (`frame_id`: x forward, y left, z up) in ENU, yaw
//!   `90° − heading` (0 at east, counter-clockwise), roll and pitch of the attitude the frame
//!   was levelled with (level without one); `orientation_covariance` with the fit's σ on yaw
//!   and `attitude_std_deg` on roll and pitch, or [`UNMEASURED_VARIANCE`] on an axis nothing
//!   measures; no angular velocity or linear acceleration (`…_covariance[0] = −1`). The stamp
//!   is the frame's capture time. A report without a valid heading (status V) gets no `Imu`.
//! * `diagnostic_msgs/msg/DiagnosticArray` on `diagnostics_topic`: OK for a valid heading,
//!   WARN for a valid one whose half-turn choice is unsafe, ERROR without a valid heading, the
//!   message saying why; key/values with the σ, units used, source state and frame rate. At
//!   most once per `diagnostics_period_s` while the level stays, at once when it changes.
//!
//! The task reads the report broadcast and never blocks the processing thread; a reliable
//! writer whose window is full fails the sample instead of waiting (counted in
//! `skycompass_publish_errors_total{sink="ros2"}`, logged at most once in 10 s).

use super::{HeadingReport, Outcome, PublishError, Shared};
use crate::config::{Ros2Reliability, Ros2Section};
use crate::geometry::attitude::attitude_to_quaternion;
use crate::publish::nmea_out::RateLimit;
use crate::service::metrics::Sink;
use ros2_client::builtin_interfaces::Time;
use ros2_client::qos::{History, QosProfile, WhenFull};
use ros2_client::{Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions};
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::broadcast;

/// Variance given to an axis nothing measures (roll and pitch of a frame solved level, yaw
/// without a σ), rad²: far beyond any angle's spread, so that a filter takes nothing from it.
pub const UNMEASURED_VARIANCE: f64 = 1.0e6;

/// `builtin_interfaces`-stamped `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Header {
    /// Capture time of the frame.
    pub stamp: Time,
    /// The body frame.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `sensor_msgs/msg/Imu`, field for field in CDR order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Imu {
    /// Stamp and frame.
    pub header: Header,
    /// Body frame in ENU.
    pub orientation: Quaternion,
    /// Row-major 3×3 about x, y, z (roll, pitch, yaw), rad².
    pub orientation_covariance: [f64; 9],
    /// Not measured (zero).
    pub angular_velocity: Vector3,
    /// `[−1, 0, …]`: not measured.
    pub angular_velocity_covariance: [f64; 9],
    /// Not measured (zero).
    pub linear_acceleration: Vector3,
    /// `[−1, 0, …]`: not measured.
    pub linear_acceleration_covariance: [f64; 9],
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyValue {
    /// Key.
    pub key: String,
    /// Value as text.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiagnosticStatus {
    /// [`LEVEL_OK`], [`LEVEL_WARN`] or [`LEVEL_ERROR`].
    pub level: u8,
    /// What is reported on (`<node name>: heading`).
    pub name: String,
    /// The status in words, with the reason when it is not OK.
    pub message: String,
    /// The device (the node's name).
    pub hardware_id: String,
    /// The figures.
    pub values: Vec<KeyValue>,
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiagnosticArray {
    /// Stamp (the report's time) and frame.
    pub header: Header,
    /// One status: the heading's.
    pub status: Vec<DiagnosticStatus>,
}

/// `DiagnosticStatus.OK`.
pub const LEVEL_OK: u8 = 0;
/// `DiagnosticStatus.WARN`.
pub const LEVEL_WARN: u8 = 1;
/// `DiagnosticStatus.ERROR`.
pub const LEVEL_ERROR: u8 = 2;

fn header(report: &HeadingReport, cfg: &Ros2Section) -> Header {
    Header {
        stamp: Time::from_nanos(report.capture_time.timestamp_nanos_opt().unwrap_or(0)),
        frame_id: cfg.frame_id.clone(),
    }
}

/// The `Imu` message of a report with a valid heading; None otherwise (status V).
///
/// A valid heading whose half-turn choice is unsafe (`ambiguity_resolved` false) gets no
/// `Imu` either: it may be 180° off, which no Gaussian covariance can say, and a filter would
/// take it as a confident measurement (the diagnostics report it at WARN).
pub fn imu_message(report: &HeadingReport, cfg: &Ros2Section) -> Option<Imu> {
    let heading = report.valid_heading()?;
    let solution = report.solution()?;
    if !solution.ambiguity_resolved {
        return None;
    }
    let (roll, pitch) = report
        .tilt
        .map_or((0.0, 0.0), |t| (t.roll_deg, t.pitch_deg));
    let [x, y, z, w] = attitude_to_quaternion(heading, pitch, roll);
    let tilt_var = match report.tilt {
        Some(_) => cfg.attitude_std_deg.to_radians().powi(2),
        None => UNMEASURED_VARIANCE,
    };
    let yaw_var = solution
        .heading_std_deg
        .filter(|s| s.is_finite())
        .map_or(UNMEASURED_VARIANCE, |s| s.to_radians().powi(2));
    let mut orientation_covariance = [0.0; 9];
    orientation_covariance[0] = tilt_var;
    orientation_covariance[4] = tilt_var;
    orientation_covariance[8] = yaw_var;
    let mut not_measured = [0.0; 9];
    not_measured[0] = -1.0;
    Some(Imu {
        header: header(report, cfg),
        orientation: Quaternion { x, y, z, w },
        orientation_covariance,
        angular_velocity: Vector3::default(),
        angular_velocity_covariance: not_measured,
        linear_acceleration: Vector3::default(),
        linear_acceleration_covariance: not_measured,
    })
}

/// What the diagnostics add to a report: the source state and the frame rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiagnosticContext<'a> {
    /// The source's state label (`streaming`, `lost`, …).
    pub source_state: &'a str,
    /// Frames per second over the last seconds (None before two frames).
    pub frame_rate_hz: Option<f64>,
}

/// The level of a report: [`LEVEL_OK`] for a valid heading, [`LEVEL_WARN`] for a valid one
/// whose half-turn choice is unsafe, [`LEVEL_ERROR`] without one (no text made: it is read
/// every frame, the message only when diagnostics are due).
pub fn level(report: &HeadingReport) -> u8 {
    match report.solution() {
        Some(s) if s.is_valid() && s.ambiguity_resolved => LEVEL_OK,
        Some(s) if s.is_valid() => LEVEL_WARN,
        _ => LEVEL_ERROR,
    }
}

/// The level ([`level`]) and message of a report.
pub fn level_of(report: &HeadingReport) -> (u8, String) {
    match report.solution() {
        Some(s) if s.is_valid() && s.ambiguity_resolved => (LEVEL_OK, "heading valid".into()),
        Some(s) if s.is_valid() => (
            LEVEL_WARN,
            format!(
                "heading valid; the half-turn choice is unsafe (brightness margin {:.3})",
                s.ambiguity_margin
            ),
        ),
        _ => (
            LEVEL_ERROR,
            format!(
                "no valid heading: {}",
                report.error().unwrap_or_else(|| "no sun position".into())
            ),
        ),
    }
}

/// The `DiagnosticArray` of a report.
pub fn diagnostics_message(
    report: &HeadingReport,
    cfg: &Ros2Section,
    ctx: DiagnosticContext<'_>,
) -> DiagnosticArray {
    let (level, message) = level_of(report);
    let mut values = Vec::new();
    let mut kv = |key: &str, value: String| {
        values.push(KeyValue {
            key: key.into(),
            value,
        })
    };
    let opt = |v: Option<f64>, digits: usize| v.map_or(String::new(), |v| format!("{v:.digits$}"));
    kv(
        "status",
        if report.is_valid() {
            "valid"
        } else {
            "invalid"
        }
        .into(),
    );
    kv("frame", report.frame_index.to_string());
    kv("source_state", ctx.source_state.into());
    kv("frame_rate_hz", opt(ctx.frame_rate_hz, 2));
    match &report.outcome {
        Outcome::Frame(s) => {
            kv(
                "heading_deg",
                opt(s.heading_deg.filter(|_| s.is_valid()), 3),
            );
            kv("heading_std_deg", opt(s.heading_std_deg, 4));
            kv(
                "yaw_enu_deg",
                opt(
                    report.valid_heading().map(|h| (90.0 - h).rem_euclid(360.0)),
                    3,
                ),
            );
            kv("units_used", s.units_used.to_string());
            kv(
                "usable_sky_fraction",
                format!("{:.4}", s.usable_sky_fraction),
            );
            kv("units_rejected", s.units_rejected.to_string());
            kv("residual_rms_deg", opt(s.residual_rms_deg, 3));
            kv("similarity", opt(s.similarity, 4));
            kv("ambiguity_resolved", s.ambiguity_resolved.to_string());
            kv(
                "mode",
                s.mode
                    .map_or(String::new(), |m| format!("{m:?}").to_lowercase()),
            );
            match report.tilt {
                Some(t) => {
                    kv("roll_deg", format!("{:.3}", t.roll_deg));
                    kv("pitch_deg", format!("{:.3}", t.pitch_deg));
                }
                None => kv("attitude", "none (solved level)".into()),
            }
        }
        Outcome::NoFrame { seconds, .. } => kv("seconds_without_frame", format!("{seconds:.1}")),
    }
    kv("latency_s", format!("{:.4}", report.latency_s));
    DiagnosticArray {
        header: header(report, cfg),
        status: vec![DiagnosticStatus {
            level,
            name: format!("{}: heading", cfg.node_name),
            message,
            hardware_id: cfg.node_name.clone(),
            values,
        }],
    }
}

/// Frames per second over a sliding window of arrivals.
#[derive(Debug, Default)]
struct FrameRate {
    arrivals: VecDeque<Instant>,
}

impl FrameRate {
    const WINDOW: Duration = Duration::from_secs(2);
    const MAX: usize = 4096;

    fn note(&mut self, t: Instant) {
        while self
            .arrivals
            .front()
            .is_some_and(|&f| t.duration_since(f) > Self::WINDOW)
            || self.arrivals.len() >= Self::MAX
        {
            self.arrivals.pop_front();
        }
        self.arrivals.push_back(t);
    }

    fn rate(&self, now: Instant) -> Option<f64> {
        let (first, last) = (self.arrivals.front()?, self.arrivals.back()?);
        if now.duration_since(*last) > Self::WINDOW {
            return Some(0.0);
        }
        let span = last.duration_since(*first).as_secs_f64();
        (self.arrivals.len() >= 2 && span > 0.0).then(|| (self.arrivals.len() - 1) as f64 / span)
    }
}

/// A `Name` from a fully qualified topic name (`/a/b/c`).
fn topic_name(full: &str) -> Result<Name, String> {
    let (ns, base) = full.rsplit_once('/').unwrap_or(("", full));
    let ns = if ns.is_empty() { "/" } else { ns };
    Name::new(ns, base).map_err(|e| format!("topic {full}: {e:?}"))
}

/// The running node: its DDS participant, the two writers and the diagnostics' pacing.
pub struct Ros2Publisher {
    cfg: Ros2Section,
    // Field order is drop order: the writers before the node and the participant.
    imu: ros2_client::Publisher<Imu>,
    diagnostics: ros2_client::Publisher<DiagnosticArray>,
    node: Node,
    _context: Context,
    rate: FrameRate,
    last_diagnostics: Option<(Instant, u8)>,
    errors: RateLimit,
}

impl std::fmt::Debug for Ros2Publisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Publisher")
            .field("node", &self.node.fully_qualified_name())
            .field("domain_id", &self.cfg.domain_id)
            .finish_non_exhaustive()
    }
}

impl Ros2Publisher {
    /// Joins the DDS domain and creates the node and its two writers (checked by
    /// [`crate::config::Config::validate`]).
    pub fn create(cfg: &Ros2Section) -> Result<Self, PublishError> {
        let err = |what: &str, e: String| PublishError::Config(format!("ROS 2 {what}: {e}"));
        let context = Context::with_options(ContextOptions::new().domain_id(cfg.domain_id))
            .map_err(|e| err("DDS participant", format!("{e:?}")))?;
        let name = NodeName::new(&cfg.namespace, &cfg.node_name)
            .map_err(|e| err("node name", format!("{e:?}")))?;
        let mut node = context
            .new_node(
                name,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| err("node", format!("{e:?}")))?;
        let depth = History::KeepLast {
            depth: cfg.history_depth as usize,
        };
        // Never wait for a full reliable window: the sample fails instead.
        let reliable = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Fail)
            .history(depth);
        let imu_qos = match cfg.reliability {
            Ros2Reliability::BestEffort => QosProfile::subscription_default()
                .reliability_best_effort()
                .history(depth),
            Ros2Reliability::Reliable => reliable.clone(),
        };
        let imu_topic = node
            .create_topic(
                &topic_name(&cfg.resolve(&cfg.imu_topic)).map_err(|e| err("Imu topic", e))?,
                MessageTypeName::new("sensor_msgs", "Imu"),
                &imu_qos,
            )
            .map_err(|e| err("Imu topic", format!("{e:?}")))?;
        let diagnostics_topic = node
            .create_topic(
                &topic_name(&cfg.resolve(&cfg.diagnostics_topic))
                    .map_err(|e| err("diagnostics topic", e))?,
                MessageTypeName::new("diagnostic_msgs", "DiagnosticArray"),
                &reliable,
            )
            .map_err(|e| err("diagnostics topic", format!("{e:?}")))?;
        let imu = node
            .create_publisher(&imu_topic, None)
            .map_err(|e| err("Imu writer", format!("{e:?}")))?;
        let diagnostics = node
            .create_publisher(&diagnostics_topic, None)
            .map_err(|e| err("diagnostics writer", format!("{e:?}")))?;
        Ok(Self {
            cfg: cfg.clone(),
            imu,
            diagnostics,
            node,
            _context: context,
            rate: FrameRate::default(),
            last_diagnostics: None,
            errors: RateLimit::new(Duration::from_secs(10)),
        })
    }

    /// The node's fully qualified name.
    pub fn node_name(&self) -> String {
        self.node.fully_qualified_name()
    }

    fn warn(&mut self, shared: &Shared, what: &str, e: impl std::fmt::Display) {
        shared.metrics.inc_publish_errors(Sink::Ros2);
        if let Some(suppressed) = self.errors.check() {
            tracing::warn!(sink = "ros2", suppressed, "ROS 2 {what} not published: {e}");
        }
    }

    /// Publishes what `report` gives: the `Imu` of a valid heading, the diagnostics when due.
    fn handle(&mut self, report: &HeadingReport, shared: &Shared) {
        let now = Instant::now();
        if report.solution().is_some() {
            self.rate.note(now);
        }
        if let Some(imu) = imu_message(report, &self.cfg) {
            if let Err(e) = self.imu.publish(imu) {
                self.warn(shared, "Imu", e);
            }
        }
        let level = level(report);
        let period = Duration::from_secs_f64(self.cfg.diagnostics_period_s);
        let due = self
            .last_diagnostics
            .is_none_or(|(t, l)| l != level || now.duration_since(t) >= period);
        if due {
            let state = shared.health.source_state();
            let ctx = DiagnosticContext {
                source_state: state.label(),
                frame_rate_hz: self.rate.rate(now),
            };
            let msg = diagnostics_message(report, &self.cfg, ctx);
            match self.diagnostics.publish(msg) {
                Ok(()) => self.last_diagnostics = Some((now, level)),
                Err(e) => self.warn(shared, "diagnostics", e),
            }
        }
    }

    /// Publishes the reports until shutdown; then leaves the domain.
    pub(crate) async fn run(
        mut self,
        mut rx: broadcast::Receiver<Arc<HeadingReport>>,
        shared: Shared,
    ) {
        let stop = Shared::stopped(shared.shutdown.clone());
        tokio::pin!(stop);
        loop {
            tokio::select! {
                _ = &mut stop => break,
                r = rx.recv() => match r {
                    Ok(report) => self.handle(&report, &shared),
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::debug!(sink = "ros2", skipped = n, "ROS 2 publisher behind; skipped to newer reports");
                    }
                    Err(broadcast::error::RecvError::Closed) => break,
                },
            }
        }
        tracing::info!(node = %self.node_name(), "ROS 2 node leaving the domain");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::attitude::quaternion_to_attitude;
    use crate::geometry::coordinates::Tilt;
    use crate::publish::testutil::report;

    #[test]
    fn the_imu_carries_the_enu_yaw_the_tilt_and_their_variances() {
        let cfg = Ros2Section::default();
        // Heading 300° (true north, clockwise) is yaw 150° in ENU (east, counter-clockwise).
        let r = report(3, Some(300.0));
        let m = imu_message(&r, &cfg).unwrap();
        let q = m.orientation;
        let yaw = 2.0 * q.z.atan2(q.w);
        assert!(
            (yaw.to_degrees() - 150.0).abs() < 1e-9,
            "{}",
            yaw.to_degrees()
        );
        assert_eq!((q.x, q.y), (0.0, 0.0));
        assert!((m.orientation_covariance[8] - 0.25f64.to_radians().powi(2)).abs() < 1e-15);
        assert_eq!(m.orientation_covariance[0], UNMEASURED_VARIANCE);
        assert_eq!(m.orientation_covariance[4], UNMEASURED_VARIANCE);
        assert_eq!(m.angular_velocity_covariance[0], -1.0);
        assert_eq!(m.linear_acceleration_covariance[0], -1.0);
        assert_eq!(m.header.frame_id, "skycompass_link");
        assert_eq!(
            m.header.stamp.to_nanos(),
            r.capture_time.timestamp_nanos_opt().unwrap()
        );

        let tilted = HeadingReport {
            tilt: Some(Tilt {
                roll_deg: 4.0,
                pitch_deg: -3.0,
            }),
            ..r
        };
        let m = imu_message(&tilted, &cfg).unwrap();
        let q = m.orientation;
        let (h, p, roll) = quaternion_to_attitude([q.x, q.y, q.z, q.w]);
        assert!((h - 300.0).abs() < 1e-9 && (p + 3.0).abs() < 1e-9 && (roll - 4.0).abs() < 1e-9);
        assert!((m.orientation_covariance[0] - 1f64.to_radians().powi(2)).abs() < 1e-15);
        // Status V: no Imu, diagnostics at ERROR with the reason.
        let invalid = report(4, None);
        assert!(imu_message(&invalid, &cfg).is_none());
        let ctx = DiagnosticContext {
            source_state: "streaming",
            frame_rate_hz: Some(22.0),
        };
        let d = diagnostics_message(&invalid, &cfg, ctx);
        assert_eq!(d.status[0].level, LEVEL_ERROR);
        assert_eq!(level(&invalid), LEVEL_ERROR);
        assert_eq!(level(&tilted), LEVEL_OK);
        assert!(
            d.status[0].message.contains("88 units too dark"),
            "{}",
            d.status[0].message
        );
        let d = diagnostics_message(&tilted, &cfg, ctx);
        assert_eq!(d.status[0].level, LEVEL_OK);
        let value = |k: &str| {
            d.status[0]
                .values
                .iter()
                .find(|kv| kv.key == k)
                .map(|kv| kv.value.clone())
        };
        assert_eq!(value("heading_std_deg").as_deref(), Some("0.2500"));
        assert_eq!(value("units_used").as_deref(), Some("5000"));
        assert_eq!(value("frame_rate_hz").as_deref(), Some("22.00"));
        assert_eq!(value("source_state").as_deref(), Some("streaming"));

        // A valid heading whose half-turn choice is unsafe: no Imu, diagnostics at WARN.
        let mut unsafe_choice = report(5, Some(10.0));
        if let Outcome::Frame(s) = &mut unsafe_choice.outcome {
            s.ambiguity_resolved = false;
        }
        assert!(imu_message(&unsafe_choice, &cfg).is_none());
        let d = diagnostics_message(&unsafe_choice, &cfg, ctx);
        assert_eq!(d.status[0].level, LEVEL_WARN);
        assert_eq!(level(&unsafe_choice), LEVEL_WARN);
        assert!(
            d.status[0].message.contains("half-turn"),
            "{}",
            d.status[0].message
        );
        // No frame at all: ERROR naming the source state.
        let none = HeadingReport {
            outcome: Outcome::NoFrame {
                seconds: 3.0,
                source_state: crate::service::metrics::SourceState::Lost,
            },
            ..report(6, None)
        };
        assert!(imu_message(&none, &cfg).is_none());
        let d = diagnostics_message(&none, &cfg, ctx);
        assert_eq!(d.status[0].level, LEVEL_ERROR);
        assert!(
            d.status[0].message.contains("source lost"),
            "{}",
            d.status[0].message
        );
    }

    #[test]
    fn the_frame_rate_counts_arrivals_of_the_last_seconds() {
        let mut r = FrameRate::default();
        let t0 = Instant::now();
        assert_eq!(r.rate(t0), None);
        for i in 0..45 {
            r.note(t0 + Duration::from_millis(i * 50));
        }
        let now = t0 + Duration::from_millis(44 * 50);
        let rate = r.rate(now).unwrap();
        assert!((rate - 20.0).abs() < 1e-6, "{rate}");
        assert_eq!(r.rate(now + Duration::from_secs(3)), Some(0.0));
    }
}
