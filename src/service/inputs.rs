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
mod tests {
    use super::*;

    const GGA: &str = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47";
    const RMC: &str = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A";

    fn with_checksum(body: &str) -> String {
        format!("${body}*{:02X}\r\n", crate::formats::nmea::checksum(body))
    }

    #[test]
    fn apply_rules() {
        let inputs = LiveInputs::new();
        let m = Metrics::new();
        let none = |s: &str, kind| {
            let l = LiveInputs::new();
            let m = Metrics::new();
            assert!(handle_datagram(s.as_bytes(), &l, &m, kind).is_empty());
            l.position_fix().is_none() && l.attitude_fix().is_none()
        };
        // No fix, invalid RMC, PASHR on a position port, PASHR without IMU: nothing.
        assert!(none(
            &with_checksum("GPGGA,123519,4807.038,N,01131.000,E,0,00,,,M,,M,,"),
            InputKind::Both
        ));
        assert!(none(
            &with_checksum("GPRMC,123519,V,4807.038,N,01131.000,E,0,0,230394,,"),
            InputKind::Both
        ));
        let pashr = with_checksum("PASHR,123519.000,90.00,T,1.50,-2.25,0.0,0.1,0.1,0.2,1,1");
        assert!(none(&pashr, InputKind::Position));
        assert!(none(
            &with_checksum("PASHR,123519.000,90.00,T,1.50,-2.25,0.0,0.1,0.1,0.2,1,0"),
            InputKind::Attitude
        ));
        assert!(none(GGA, InputKind::Attitude));

        // RMC first (no altitude yet), then GGA sets it, then RMC keeps it.
        assert!(handle_datagram(RMC.as_bytes(), &inputs, &m, InputKind::Position).is_empty());
        let p = inputs.position_fix().unwrap();
        assert_eq!(p.position.alt, 0.0);
        assert_eq!(
            p.fix_time.unwrap().to_rfc3339(),
            "1994-03-23T12:35:19+00:00"
        );
        handle_datagram(GGA.as_bytes(), &inputs, &m, InputKind::Position);
        assert_eq!(inputs.position_fix().unwrap().position.alt, 545.4);
        // GGA takes its date from the last RMC.
        assert!(inputs.position_fix().unwrap().fix_time.is_some());
        let rmc2 = with_checksum("GNRMC,123520,A,4807.100,N,01131.100,E,0,0,230394,,,A");
        handle_datagram(rmc2.as_bytes(), &inputs, &m, InputKind::Position);
        let p = inputs.position(Duration::from_secs(5)).unwrap();
        assert!((p.lat - 48.11833).abs() < 1e-4 && (p.lon - 11.51833).abs() < 1e-4);
        assert_eq!(p.alt, 545.4);
        assert_eq!(m.position_updates(), 3);
        std::thread::sleep(Duration::from_millis(5));
        assert!(inputs.position(Duration::from_millis(1)).is_none());
    }

    #[test]
    fn sentence_times_take_the_host_date_and_clock() {
        let at = |s: &str| DateTime::parse_from_rfc3339(s).unwrap().with_timezone(&Utc);
        let hms = |h, m, s, ms| NaiveTime::from_hms_milli_opt(h, m, s, ms);
        let received = at("2026-06-21T12:00:00.080Z");
        assert_eq!(
            sentence_time(hms(12, 0, 0, 30), received),
            at("2026-06-21T12:00:00.030Z")
        );
        // Just after midnight, a sentence of the day before.
        assert_eq!(
            sentence_time(hms(23, 59, 59, 990), at("2026-06-22T00:00:00.010Z")),
            at("2026-06-21T23:59:59.990Z")
        );
        // A leap second is clamped to the end of second 59.
        let leap = NaiveTime::from_hms_milli_opt(23, 59, 59, 1_500);
        assert_eq!(
            sentence_time(leap, at("2016-12-31T23:59:59.900Z")).to_rfc3339(),
            "2016-12-31T23:59:59.999999999+00:00"
        );
        // No time, or a clock that disagrees with the host's: the receive time.
        assert_eq!(sentence_time(None, received), received);
        assert_eq!(sentence_time(hms(11, 58, 0, 0), received), received);
    }

    #[test]
    fn live_attitude_is_interpolated_to_the_frame_time_and_waited_for() {
        let inputs = Arc::new(LiveInputs::new());
        let m = Metrics::new();
        let pashr = |t: DateTime<Utc>, heading: f64| {
            with_checksum(&format!(
                "PASHR,{},{heading:.2},T,0.00,4.00,0.0,0.1,0.1,0.2,1,1",
                t.format("%H%M%S%.3f")
            ))
        };
        // Whole milliseconds, as $PASHR gives them.
        let now_ms = || DateTime::from_timestamp_millis(Utc::now().timestamp_millis()).unwrap();
        let frame = now_ms() - chrono::Duration::milliseconds(200);
        // 100 Hz at 40°/s: 0.4° a sample, the frame between two of them.
        for k in 0..5 {
            let t = frame - chrono::Duration::milliseconds(35 - 10 * k);
            handle_datagram(
                pashr(t, 100.0 + 0.4 * k as f64).as_bytes(),
                &inputs,
                &m,
                InputKind::Attitude,
            );
        }
        // Samples at -35, -25, -15, -5, +5 ms: the frame is half way between the last two.
        let a = inputs.attitude_at(frame, None).unwrap();
        assert!((a.heading_deg - 101.4).abs() < 1e-6, "{a:?}");
        assert!((a.pitch_deg - 4.0).abs() < 1e-9);
        // Long after the last sample: none, and no wait for one.
        let t0 = Instant::now();
        let e = inputs
            .attitude_at(frame + chrono::Duration::milliseconds(100), None)
            .unwrap_err();
        assert!(e.detail.contains("no sample after"), "{e}");
        assert!(t0.elapsed() < Duration::from_millis(5));
        // A frame just captured waits for the sample after it.
        let frame = now_ms();
        let feeder = {
            let inputs = inputs.clone();
            let first = pashr(frame - chrono::Duration::milliseconds(4), 200.0);
            let second = pashr(frame + chrono::Duration::milliseconds(6), 201.0);
            std::thread::spawn(move || {
                let m = Metrics::new();
                handle_datagram(first.as_bytes(), &inputs, &m, InputKind::Attitude);
                std::thread::sleep(Duration::from_millis(8));
                handle_datagram(second.as_bytes(), &inputs, &m, InputKind::Attitude);
            })
        };
        std::thread::sleep(Duration::from_millis(2));
        let a = inputs.attitude_at(frame, Some(0.05)).unwrap();
        feeder.join().unwrap();
        assert!((a.heading_deg - 200.4).abs() < 0.002, "{a:?}");
    }

    /// Waits until `cond` holds (at most 5 s).
    async fn until(what: &str, cond: &dyn Fn() -> bool) {
        let t0 = Instant::now();
        while !cond() {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "timed out waiting for {what}"
            );
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn udp_listener() {
        tokio::time::timeout(Duration::from_secs(10), async {
            let inputs = Arc::new(LiveInputs::new());
            let metrics = Arc::new(Metrics::new());
            let (task, addr) = listen_nmea_udp_addr(
                "127.0.0.1:0".parse().unwrap(),
                inputs.clone(),
                metrics.clone(),
                InputKind::Both,
            )
            .await
            .unwrap();
            let tx = UdpSocket::bind("127.0.0.1:0").await.unwrap();
            let age = Duration::from_secs(5);

            tx.send_to(GGA.as_bytes(), addr).await.unwrap();
            until("GGA", &|| inputs.position(age).is_some()).await;
            let p = inputs.position(age).unwrap();
            assert!((p.lat - 48.1173).abs() < 1e-9);
            assert!((p.lon - 11.516_666_666_666_667).abs() < 1e-9);
            assert_eq!(p.alt, 545.4);

            // Garbage of all kinds: counted, and the listener carries on.
            let garbage: [&[u8]; 5] = [
                b"\xff\xfe\x00garbage",
                b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*48\r\n",
                b"$PASHR,123519.000,9x.00,T,1.50,-2.25,0.0,0.1,0.1,0.2,1,1*00",
                b"$GPRMC,1235",
                &[b'$'; 3000],
            ];
            for g in garbage {
                tx.send_to(g, addr).await.unwrap();
            }
            until("5 errors", &|| {
                metrics.input_errors(InputSource::Position)
                    + metrics.input_errors(InputSource::Attitude)
                    == 5
            })
            .await;
            assert_eq!(metrics.input_errors(InputSource::Attitude), 1);

            // Several sentences in one datagram, one of them bad.
            let rmc = with_checksum("GPRMC,123600,A,4807.100,N,01131.100,E,0,0,240394,,");
            let pashr = with_checksum("PASHR,123600.000,271.50,T,+1.50,-2.25,0.0,0.1,0.1,0.2,1,1");
            let dgram = format!("{rmc}$GPGSV,1,1,00*79\r\nnot nmea\r\n{pashr}");
            tx.send_to(dgram.as_bytes(), addr).await.unwrap();
            until("attitude", &|| inputs.attitude(age).is_some()).await;
            until("RMC", &|| metrics.position_updates() == 2).await;
            let (h, pitch, roll) = inputs.attitude(age).unwrap();
            assert_eq!((h, pitch, roll), (271.5, -2.25, 1.5));
            let p = inputs.position(age).unwrap();
            assert!((p.lat - 48.11833).abs() < 1e-4, "{p:?}");
            assert!((p.lon - 11.51833).abs() < 1e-4, "{p:?}");
            assert_eq!(p.alt, 545.4);
            assert_eq!(metrics.attitude_updates(), 1);
            assert_eq!(metrics.input_errors(InputSource::Position), 5);
            task.abort();
            let _ = task.await;
        })
        .await
        .expect("test exceeded its time limit");
    }

    #[test]
    fn bind_error_names_the_input() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let taken = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let addr = taken.local_addr().unwrap();
            let e = listen_nmea_udp(
                addr,
                Arc::new(LiveInputs::new()),
                Arc::new(Metrics::new()),
                InputKind::Position,
            )
            .await
            .unwrap_err();
            assert_eq!(
                e.to_string(),
                format!("NMEA position input {addr}: address in use")
            );
        });
    }

    fn gga(lat: &str, ns: &str, lon: &str, ew: &str, alt: &str) -> String {
        with_checksum(&format!(
            "GPGGA,123519,{lat},{ns},{lon},{ew},1,08,0.9,{alt},M,46.9,M,,"
        ))
    }

    #[test]
    fn implausible_positions_and_attitudes_are_refused_and_reported() {
        let inputs = LiveInputs::new();
        let m = Metrics::new();
        let age = Duration::from_secs(5);
        let feed = |s: &str| {
            handle_datagram(s.as_bytes(), &inputs, &m, InputKind::Both);
        };
        // An altitude no fix has, though the sentence is well formed.
        feed(&gga(
            "4807.038",
            "N",
            "01131.000",
            "E",
            "10000000000000000.0",
        ));
        assert!(inputs.position_fix().is_none());
        let why = inputs.position_problem(age).unwrap();
        assert!(why.contains("altitude 10000000000000000 m"), "{why}");
        assert_eq!(m.input_errors(InputSource::Position), 1);

        // Munich, then the antipode a moment later: refused, the Munich fix stays.
        feed(&gga("4807.038", "N", "01131.000", "E", "545.4"));
        assert!(inputs.position_problem(age).is_none());
        feed(&gga("4807.038", "S", "16829.000", "W", "0.0"));
        let p = inputs.position_fix().unwrap().position;
        assert!((p.lat - 48.1173).abs() < 1e-3, "{p:?}");
        let why = inputs.position_problem(age).unwrap();
        assert!(why.contains("a jump of 200") && why.contains("km"), "{why}");
        // Munich again: the jump was the error.
        feed(&gga("4807.038", "N", "01131.000", "E", "545.4"));
        assert!(inputs.position_problem(age).is_none());
        // Null Island twice: two fixes that agree overrule the one before them.
        feed(&gga("0000.000", "N", "00000.000", "E", "0.0"));
        assert!(inputs.position_problem(age).is_some());
        feed(&gga("0000.001", "N", "00000.001", "E", "0.0"));
        assert!(inputs.position_problem(age).is_none());
        assert!(inputs.position_fix().unwrap().position.lat.abs() < 1e-3);
        assert_eq!(m.input_errors(InputSource::Position), 3);

        // A roll of 180° (upside down) and a pitch of 70°: refused; a level one clears it.
        feed(&with_checksum(
            "PASHR,123519.000,90.00,T,180.00,0.00,0.0,0.1,0.1,0.2,1,1",
        ));
        let why = inputs.attitude_problem(age).unwrap();
        assert_eq!(why, "roll 180° is beyond ±60°");
        assert!(inputs.attitude_fix().is_none());
        feed(&with_checksum(
            "PASHR,123519.000,90.00,T,1.00,70.00,0.0,0.1,0.1,0.2,1,1",
        ));
        assert!(inputs
            .attitude_problem(age)
            .unwrap()
            .starts_with("pitch 70°"));
        feed(&with_checksum(
            "PASHR,123519.000,90.00,T,1.00,-2.00,0.0,0.1,0.1,0.2,1,1",
        ));
        assert!(inputs.attitude_problem(age).is_none());
        assert_eq!(inputs.attitude(age), Some((90.0, -2.0, 1.0)));
        assert_eq!(m.input_errors(InputSource::Attitude), 2);
    }
}
