//! Live position and attitude from NMEA 0183 datagrams.
//!
//! [`listen_nmea_udp`] binds a UDP socket and feeds every sentence of every datagram into
//! [`LiveInputs`]: GGA with a fix (quality > 0) and RMC with status `A` update the position
//! (GGA sets the altitude, RMC keeps the last one); `$PASHR` adds a heading, pitch and roll
//! sample to a short [`AttitudeHistory`] (except when its IMU flag says there is no inertial
//! solution), stamped with the sentence's own UTC time on the host's date (the host clock when
//! the sentence has no time or its time is more than [`MAX_CLOCK_OFFSET_S`] from the host
//! clock, which stamps the frames); [`LiveInputs::attitude_at`] interpolates it to a frame's
//! capture time. Other sentences are ignored; HDT is not used. Refused sentences count in `skycompass_input_errors_total` and are logged at
//! most once per 10 s per listener; the listener never stops on bad input.

use crate::formats::nmea::{self, Sentence};
use crate::geometry::attitude::{AttitudeHistory, NoAttitude};
use crate::geometry::sun::Position;
use crate::publish::PublishError;
use crate::service::metrics::{InputSource, Metrics};
use crate::source::Attitude;
use chrono::{DateTime, NaiveDate, NaiveTime, Utc};
use std::net::SocketAddr;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;
use tokio::task::JoinHandle;

/// The latest live position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionFix {
    /// Where.
    pub position: Position,
    /// When it was received (host monotonic clock).
    pub received: Instant,
    /// The fix's own UTC time, when the sentence and a known date give it.
    pub fix_time: Option<DateTime<Utc>>,
}

/// The latest live attitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeFix {
    /// True heading, degrees.
    pub heading_deg: f64,
    /// Pitch, degrees, positive bow up.
    pub pitch_deg: f64,
    /// Roll, degrees, positive right side down.
    pub roll_deg: f64,
    /// When it was received (host monotonic clock).
    pub received: Instant,
    /// The UTC time it is for (see the module documentation).
    pub time: DateTime<Utc>,
}

/// A `$PASHR` time further than this from the host clock is not used, seconds.
pub const MAX_CLOCK_OFFSET_S: f64 = 1.0;
/// Attitude samples kept, seconds.
const ATTITUDE_HISTORY_S: i64 = 10;
/// Most attitude samples kept.
const ATTITUDE_HISTORY_MAX: usize = 4096;
/// Allowance for the transport of a sample after its time, when waiting for it.
const ATTITUDE_TRANSPORT: Duration = Duration::from_millis(20);

#[derive(Debug, Default)]
struct Inner {
    position: Option<PositionFix>,
    last_alt: Option<f64>,
    last_date: Option<NaiveDate>,
    attitude: Option<AttitudeFix>,
    /// The latest position sentence was refused: when, and why.
    position_refused: Option<(Instant, String)>,
    /// A refused fix far from the accepted one: if the next fix agrees with it, the vehicle
    /// really is there (the accepted fix was the wrong one) and its track is taken.
    candidate: Option<PositionFix>,
    /// The latest attitude sentence was refused: when, and why.
    attitude_refused: Option<(Instant, String)>,
    history: AttitudeHistory,
}

/// Lowest accepted live altitude, metres (as `[location] alt`).
pub const MIN_ALT_M: f64 = -1000.0;
/// Highest accepted live altitude, metres (as `[location] alt`).
pub const MAX_ALT_M: f64 = 100_000.0;
/// Fastest plausible movement between two fixes, m/s (Mach 3); a jump beyond it, with
/// [`JUMP_SLACK_M`] for the receivers' noise, is refused.
pub const MAX_SPEED_M_S: f64 = 1000.0;
/// Distance two fixes may differ by whatever the time between them, metres.
pub const JUMP_SLACK_M: f64 = 1000.0;
/// Largest live roll or pitch, degrees: beyond, the upward fisheye looks at the ground more
/// than at the sky, and a level frame cannot be made from it.
pub const MAX_TILT_DEG: f64 = 60.0;

/// Great-circle distance between two positions, metres (mean Earth radius).
fn distance_m(a: &Position, b: &Position) -> f64 {
    let (p1, p2) = (a.lat.to_radians(), b.lat.to_radians());
    let dp = p2 - p1;
    let dl = (b.lon - a.lon).to_radians();
    let h = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
    2.0 * 6_371_000.0 * h.sqrt().min(1.0).asin()
}

/// Why a position cannot be true, if it cannot.
fn position_out_of_range(p: &Position) -> Option<String> {
    if !(p.lat.is_finite() && (-90.0..=90.0).contains(&p.lat)) {
        return Some(format!("latitude {} is outside [-90, 90]", p.lat));
    }
    if !(p.lon.is_finite() && (-180.0..=180.0).contains(&p.lon)) {
        return Some(format!("longitude {} is outside [-180, 180]", p.lon));
    }
    if !(p.alt.is_finite() && (MIN_ALT_M..=MAX_ALT_M).contains(&p.alt)) {
        return Some(format!(
            "altitude {} m is outside [{MIN_ALT_M}, {MAX_ALT_M}] m",
            p.alt
        ));
    }
    None
}

/// Why `to` cannot follow `from` (a jump faster than [`MAX_SPEED_M_S`]), if it cannot.
fn implausible_jump(from: &PositionFix, to: &PositionFix) -> Option<String> {
    let d = distance_m(&from.position, &to.position);
    let dt = match (from.fix_time, to.fix_time) {
        (Some(a), Some(b)) => (b - a).num_milliseconds().unsigned_abs() as f64 / 1e3,
        _ => to
            .received
            .saturating_duration_since(from.received)
            .as_secs_f64(),
    };
    let allowed = MAX_SPEED_M_S * dt + JUMP_SLACK_M;
    (d > allowed).then(|| {
        format!(
            "a jump of {:.1} km in {dt:.1} s from the last fix ({:.4}, {:.4}) is faster than \
             {MAX_SPEED_M_S} m/s",
            d / 1e3,
            from.position.lat,
            from.position.lon
        )
    })
}

/// The latest live inputs, shared between the listeners and the pipeline.
#[derive(Debug, Default)]
pub struct LiveInputs {
    inner: Mutex<Inner>,
    /// Notified when an attitude sample arrives.
    attitude_arrived: Condvar,
}

/// The UTC time of a sentence's `hhmmss.sss` received at `received`: on the date that puts it
/// nearest the host clock, a leap second clamped; `received` when there is no time or it is
/// more than [`MAX_CLOCK_OFFSET_S`] away.
pub fn sentence_time(time: Option<NaiveTime>, received: DateTime<Utc>) -> DateTime<Utc> {
    let Some(time) = time else {
        return received;
    };
    let day = received.date_naive();
    let best = [day.pred_opt(), Some(day), day.succ_opt()]
        .into_iter()
        .flatten()
        .map(|d| crate::geometry::sun::clamp_leap_second(d.and_time(time).and_utc()))
        .min_by_key(|t| {
            (*t - received)
                .num_microseconds()
                .map_or(i64::MAX, i64::abs)
        });
    match best {
        Some(t)
            if ((t - received).num_microseconds().unwrap_or(i64::MAX).abs() as f64)
                <= MAX_CLOCK_OFFSET_S * 1e6 =>
        {
            t
        }
        _ => received,
    }
}

/// Which sentences a listener takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    /// GGA and RMC.
    Position,
    /// `$PASHR`.
    Attitude,
    /// Both.
    Both,
}

impl InputKind {
    /// `position`, `attitude` or `both`, for logs.
    pub fn label(self) -> &'static str {
        match self {
            InputKind::Position => "position",
            InputKind::Attitude => "attitude",
            InputKind::Both => "both",
        }
    }
}

impl InputKind {
    fn position(self) -> bool {
        matches!(self, InputKind::Position | InputKind::Both)
    }
    fn attitude(self) -> bool {
        matches!(self, InputKind::Attitude | InputKind::Both)
    }
    /// The error label of a sentence that could not be parsed.
    fn source(self) -> InputSource {
        match self {
            InputKind::Attitude => InputSource::Attitude,
            _ => InputSource::Position,
        }
    }
}

/// What one sentence did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Update {
    /// The position changed.
    Position,
    /// The attitude changed.
    Attitude,
    /// A well-formed sentence whose value cannot be true (out of range, an implausible jump):
    /// refused and counted as an input error of this input.
    Refused(InputSource),
    /// Nothing (another sentence, no fix, or not for this kind of input).
    None,
}

impl LiveInputs {
    /// Nothing known.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The position when one younger than `max_age` is known.
    pub fn position(&self, max_age: Duration) -> Option<Position> {
        self.position_fix()
            .filter(|p| p.received.elapsed() <= max_age)
            .map(|p| p.position)
    }

    /// The latest position fix, however old.
    pub fn position_fix(&self) -> Option<PositionFix> {
        self.lock().position
    }

    /// `(heading, pitch, roll)` in degrees when an attitude younger than `max_age` is known.
    pub fn attitude(&self, max_age: Duration) -> Option<(f64, f64, f64)> {
        self.attitude_fix()
            .filter(|a| a.received.elapsed() <= max_age)
            .map(|a| (a.heading_deg, a.pitch_deg, a.roll_deg))
    }

    /// The latest attitude, however old.
    pub fn attitude_fix(&self) -> Option<AttitudeFix> {
        self.lock().attitude
    }

    /// Why the latest live position was refused, if it was within `max_age`: no heading is
    /// to be built while it stands.
    pub fn position_problem(&self, max_age: Duration) -> Option<String> {
        self.lock()
            .position_refused
            .as_ref()
            .filter(|(t, _)| t.elapsed() <= max_age)
            .map(|(_, why)| why.clone())
    }

    /// Why the latest live attitude was refused, if it was within `max_age`.
    pub fn attitude_problem(&self, max_age: Duration) -> Option<String> {
        self.lock()
            .attitude_refused
            .as_ref()
            .filter(|(t, _)| t.elapsed() <= max_age)
            .map(|(_, why)| why.clone())
    }

    /// Takes a new position fix, or refuses it (out of range, or an implausible jump).
    fn accept_position(g: &mut Inner, fix: PositionFix) -> Update {
        if let Some(why) = position_out_of_range(&fix.position) {
            g.position_refused = Some((fix.received, why));
            return Update::Refused(InputSource::Position);
        }
        if let Some(prev) = g.position {
            if let Some(why) = implausible_jump(&prev, &fix) {
                // Two fixes that agree with each other overrule the one before them.
                let confirmed = g
                    .candidate
                    .is_some_and(|c| implausible_jump(&c, &fix).is_none());
                if !confirmed {
                    g.candidate = Some(fix);
                    g.position_refused = Some((fix.received, why));
                    return Update::Refused(InputSource::Position);
                }
            }
        }
        g.position = Some(fix);
        g.candidate = None;
        g.position_refused = None;
        Update::Position
    }

    /// The attitude at `time` (a frame's capture time on the host clock), interpolated between
    /// the samples either side of it within the gap limit (`max_gap_s`; None or 0: from the
    /// sample rate). While no sample at or after `time` has arrived and one still can (the host
    /// clock is less than the gap limit and a transport allowance past `time`), waits for it.
    pub fn attitude_at(
        &self,
        time: DateTime<Utc>,
        max_gap_s: Option<f64>,
    ) -> Result<Attitude, NoAttitude> {
        let mut g = self.lock();
        let gap = g.history.max_gap(max_gap_s);
        let window = gap + ATTITUDE_TRANSPORT;
        let left = (time + chrono::Duration::from_std(window).unwrap_or_default() - Utc::now())
            .to_std()
            .unwrap_or_default()
            .min(window);
        let deadline = Instant::now() + left;
        while !g.history.is_empty() && !g.history.reaches(time) {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            g = match self.attitude_arrived.wait_timeout(g, deadline - now) {
                Ok((g, _)) => g,
                Err(e) => e.into_inner().0,
            };
        }
        g.history.at(time, gap)
    }

    /// Applies one parsed sentence received now.
    pub fn apply(&self, s: &Sentence, kind: InputKind) -> Update {
        let now = Instant::now();
        let mut g = self.lock();
        match *s {
            Sentence::Gga {
                time,
                lat: Some(lat),
                lon: Some(lon),
                alt_m,
                quality,
                ..
            } if kind.position() && quality > 0 => {
                let fix_time = join(g.last_date, time);
                let fix = PositionFix {
                    position: Position {
                        lat,
                        lon,
                        alt: alt_m.or(g.last_alt).unwrap_or(0.0),
                    },
                    received: now,
                    fix_time,
                };
                let update = Self::accept_position(&mut g, fix);
                if update == Update::Position && alt_m.is_some() {
                    g.last_alt = alt_m;
                }
                update
            }
            Sentence::Rmc {
                time,
                date,
                valid: true,
                lat: Some(lat),
                lon: Some(lon),
            } if kind.position() => {
                if date.is_some() {
                    g.last_date = date;
                }
                let fix_time = join(date, time);
                let fix = PositionFix {
                    position: Position {
                        lat,
                        lon,
                        alt: g.last_alt.unwrap_or(0.0),
                    },
                    received: now,
                    fix_time,
                };
                Self::accept_position(&mut g, fix)
            }
            Sentence::Pashr {
                time,
                heading_deg,
                roll_deg,
                pitch_deg,
                imu_status,
                ..
            } if kind.attitude() && imu_status != Some(0) => {
                let out = [("roll", roll_deg), ("pitch", pitch_deg)]
                    .into_iter()
                    .find(|(_, v)| !(v.is_finite() && v.abs() <= MAX_TILT_DEG));
                if let Some((name, v)) = out {
                    g.attitude_refused =
                        Some((now, format!("{name} {v}° is beyond ±{MAX_TILT_DEG}°")));
                    return Update::Refused(InputSource::Attitude);
                }
                if !(heading_deg.is_finite() && (0.0..=360.0).contains(&heading_deg)) {
                    g.attitude_refused =
                        Some((now, format!("heading {heading_deg}° is outside [0, 360]")));
                    return Update::Refused(InputSource::Attitude);
                }
                let time = sentence_time(time, Utc::now());
                g.attitude = Some(AttitudeFix {
                    heading_deg,
                    pitch_deg,
                    roll_deg,
                    received: now,
                    time,
                });
                g.attitude_refused = None;
                g.history.push(
                    time,
                    Attitude {
                        heading_deg,
                        pitch_deg,
                        roll_deg,
                    },
                );
                g.history
                    .prune_before(time - chrono::Duration::seconds(ATTITUDE_HISTORY_S));
                g.history.truncate_front(ATTITUDE_HISTORY_MAX);
                self.attitude_arrived.notify_all();
                Update::Attitude
            }
            _ => Update::None,
        }
    }
}

fn join(date: Option<NaiveDate>, time: Option<NaiveTime>) -> Option<DateTime<Utc>> {
    Some(date?.and_time(time?).and_utc())
}

/// Feeds one datagram into `inputs`; returns the errors as `(source, error)`.
pub fn handle_datagram(
    bytes: &[u8],
    inputs: &LiveInputs,
    metrics: &Metrics,
    kind: InputKind,
) -> Vec<(InputSource, nmea::NmeaError)> {
    let mut errors = Vec::new();
    for piece in bytes.split(|&b| b == b'\n' || b == b'\r') {
        if piece.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let parsed = std::str::from_utf8(piece)
            .map_err(|_| nmea::NmeaError::NotAscii)
            .and_then(nmea::parse);
        match parsed {
            Ok(s) => match inputs.apply(&s, kind) {
                Update::Position => metrics.inc_position_updates(),
                Update::Attitude => metrics.inc_attitude_updates(),
                Update::Refused(source) => metrics.inc_input_errors(source),
                Update::None => {}
            },
            Err(e) => {
                let source = error_source(piece, kind);
                metrics.inc_input_errors(source);
                errors.push((source, e));
            }
        }
    }
    errors
}

/// Which input a refused sentence belongs to: by its type when recognisable, else the kind.
fn error_source(piece: &[u8], kind: InputKind) -> InputSource {
    match kind {
        InputKind::Both => {
            let s = String::from_utf8_lossy(piece);
            if s.trim_start().starts_with("$PASHR") || s.contains("HDT,") {
                InputSource::Attitude
            } else {
                InputSource::Position
            }
        }
        k => k.source(),
    }
}

/// Binds `bind` and listens for NMEA datagrams until the returned task is aborted.
pub async fn listen_nmea_udp(
    bind: SocketAddr,
    inputs: Arc<LiveInputs>,
    metrics: Arc<Metrics>,
    kind: InputKind,
) -> Result<JoinHandle<()>, PublishError> {
    let (handle, _) = listen_nmea_udp_addr(bind, inputs, metrics, kind).await?;
    Ok(handle)
}

/// As [`listen_nmea_udp`], also returning the bound address (for port 0).
pub async fn listen_nmea_udp_addr(
    bind: SocketAddr,
    inputs: Arc<LiveInputs>,
    metrics: Arc<Metrics>,
    kind: InputKind,
) -> Result<(JoinHandle<()>, SocketAddr), PublishError> {
    let what = match kind {
        InputKind::Position => "NMEA position input",
        InputKind::Attitude => "NMEA attitude input",
        InputKind::Both => "NMEA input",
    };
    let socket = UdpSocket::bind(bind)
        .await
        .map_err(|e| PublishError::bind(what, bind, e))?;
    let local = socket
        .local_addr()
        .map_err(|e| PublishError::bind(what, bind, e))?;
    tracing::info!(%local, kind = kind.label(), "listening for NMEA datagrams");
    let task = tokio::spawn(async move {
        let mut buf = vec![0u8; 65536];
        let mut limit = crate::publish::nmea_out::RateLimit::new(Duration::from_secs(10));
        let mut errors_limit = crate::publish::nmea_out::RateLimit::new(Duration::from_secs(10));
        loop {
            match socket.recv_from(&mut buf).await {
                Ok((n, from)) => {
                    let errors = handle_datagram(&buf[..n], &inputs, &metrics, kind);
                    if let Some((source, e)) = errors.first() {
                        if let Some(suppressed) = limit.check() {
                            tracing::warn!(
                                %from,
                                input = source.label(),
                                error = %e,
                                in_datagram = errors.len(),
                                suppressed,
                                "refused NMEA input"
                            );
                        }
                    }
                }
                Err(e) => {
                    // ICMP errors and the like: keep listening.
                    if errors_limit.check().is_some() {
                        tracing::warn!(%local, error = %e, "NMEA input receive failed");
                    }
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            }
        }
    });
    Ok((task, local))
}

#[cfg(test)]
mod tests;
