//! The attitude reference at a frame's capture time.
//!
//! Every consumer of an attitude reference — `calibrate` and `evaluate` (recorded `/ins/imu` or
//! an attitude CSV), the replay's recorded tilt, the live `$PASHR` tilt of `run` and what
//! `record` writes — asks one [`AttitudeHistory`] for the attitude at the frame's capture time.
//! The history keeps its samples in time order whatever order they were added in, and
//! [`AttitudeHistory::at`] interpolates between the samples on both sides of the time (spherical
//! linear interpolation of the orientation quaternion). A sample at the time itself is used as
//! it is. When a side has no sample within the gap limit, there is no attitude: holding the
//! last sample, or taking the nearest one, pairs a frame with an attitude from another moment.
//!
//! The gap limit is the longest time allowed between the frame and each of its two samples;
//! [`AttitudeHistory::default_max_gap`] derives it from the sample rate (1.5 sample intervals,
//! so that one lost sample is bridged) and never lets it exceed [`MAX_GAP_LIMIT_S`].

use chrono::{DateTime, Utc};
use std::time::Duration;

/// Heading, pitch and roll of an attitude reference (an INS, or a simulation's truth), degrees.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Attitude {
    /// True heading of the vehicle's forward axis.
    pub heading_deg: f64,
    /// Pitch, positive nose up.
    pub pitch_deg: f64,
    /// Roll, positive right side down.
    pub roll_deg: f64,
}

/// The largest default gap limit, seconds.
pub const MAX_GAP_LIMIT_S: f64 = 0.1;

/// Samples closer to the frame time than this count as taken at it, nanoseconds.
const SAME_TIME_NS: i64 = 1_000;

/// A sample: time in nanoseconds since the Unix epoch and the unit ENU orientation quaternion
/// `[x, y, z, w]` (REP 103).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    ns: i64,
    q: [f64; 4],
}

/// Why there is no attitude at a time.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("no attitude at {time}: {detail}")]
pub struct NoAttitude {
    /// The time asked for.
    pub time: DateTime<Utc>,
    /// Which side lacks a sample, and how far the nearest one is.
    pub detail: String,
}

/// Attitude samples in time order; see the module documentation.
#[derive(Debug, Clone, Default)]
pub struct AttitudeHistory {
    samples: Vec<Sample>,
}

fn nanos(t: DateTime<Utc>) -> i64 {
    // Times outside ±292 years of 1970 do not occur in recordings; clamp rather than fail.
    t.timestamp_nanos_opt().unwrap_or(if t.timestamp() < 0 {
        i64::MIN
    } else {
        i64::MAX
    })
}

fn normalized(q: [f64; 4]) -> Option<[f64; 4]> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    (n.is_finite() && n > 0.0).then(|| q.map(|v| v / n))
}

/// Spherical linear interpolation from `a` (u = 0) to `b` (u = 1), the short way round.
fn slerp(a: [f64; 4], b: [f64; 4], u: f64) -> [f64; 4] {
    let mut dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    let b = if dot < 0.0 {
        dot = -dot;
        b.map(|v| -v)
    } else {
        b
    };
    let (wa, wb) = if dot > 0.9995 {
        // Nearly the same orientation: linear interpolation, renormalized below.
        (1.0 - u, u)
    } else {
        let theta = dot.min(1.0).acos();
        let s = theta.sin();
        (((1.0 - u) * theta).sin() / s, (u * theta).sin() / s)
    };
    let q = [0, 1, 2, 3].map(|i| wa * a[i] + wb * b[i]);
    normalized(q).unwrap_or(a)
}

fn seconds(ns: i64) -> f64 {
    ns as f64 * 1e-9
}

impl AttitudeHistory {
    /// No samples.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Adds a sample given as an ENU orientation quaternion `[x, y, z, w]` (any scale). Returns
    /// false, adding nothing, for a zero or non-finite quaternion.
    pub fn push_quaternion(&mut self, time: DateTime<Utc>, q: [f64; 4]) -> bool {
        let Some(q) = normalized(q) else {
            return false;
        };
        let ns = nanos(time);
        // Samples mostly come in order: find the place from the end.
        let at = self.samples.partition_point(|s| s.ns <= ns);
        self.samples.insert(at, Sample { ns, q });
        true
    }

    /// Adds a sample given as heading, pitch and roll, degrees (see [`Attitude`]). Returns
    /// false, adding nothing, when a value is not finite.
    pub fn push(&mut self, time: DateTime<Utc>, a: Attitude) -> bool {
        if !(a.heading_deg.is_finite() && a.pitch_deg.is_finite() && a.roll_deg.is_finite()) {
            return false;
        }
        self.push_quaternion(
            time,
            attitude_to_quaternion(a.heading_deg, a.pitch_deg, a.roll_deg),
        )
    }

    /// Drops the samples older than `time` except the newest of them (which still brackets a
    /// later time).
    pub fn prune_before(&mut self, time: DateTime<Utc>) {
        let ns = nanos(time);
        let older = self.samples.partition_point(|s| s.ns < ns);
        if older > 1 {
            self.samples.drain(..older - 1);
        }
    }

    /// Keeps at most the newest `n` samples.
    pub fn truncate_front(&mut self, n: usize) {
        if self.samples.len() > n {
            let extra = self.samples.len() - n;
            self.samples.drain(..extra);
        }
    }

    /// Whether a sample at or after `time` is known (the later side of the time is complete
    /// once samples arrive in time order).
    pub fn reaches(&self, time: DateTime<Utc>) -> bool {
        self.samples
            .last()
            .is_some_and(|s| s.ns >= nanos(time) - SAME_TIME_NS)
    }

    /// The median time between consecutive samples, when there are at least two distinct
    /// sample times.
    pub fn median_interval(&self) -> Option<Duration> {
        let mut d: Vec<i64> = self
            .samples
            .windows(2)
            .map(|w| w[1].ns - w[0].ns)
            .filter(|&d| d > 0)
            .collect();
        if d.is_empty() {
            return None;
        }
        let mid = d.len() / 2;
        let (_, m, _) = d.select_nth_unstable(mid);
        u64::try_from(*m).ok().map(Duration::from_nanos)
    }

    /// The gap limit from the sample rate: 1.5 median sample intervals, at most
    /// [`MAX_GAP_LIMIT_S`] (also without two distinct sample times).
    pub fn default_max_gap(&self) -> Duration {
        let limit = Duration::from_secs_f64(MAX_GAP_LIMIT_S);
        self.median_interval()
            .map_or(limit, |m| (m.mul_f64(1.5)).min(limit))
    }

    /// The gap limit: `configured` when it is given and positive, else
    /// [`default_max_gap`](Self::default_max_gap).
    pub fn max_gap(&self, configured: Option<f64>) -> Duration {
        match configured {
            Some(s) if s > 0.0 && s.is_finite() => Duration::from_secs_f64(s),
            _ => self.default_max_gap(),
        }
    }

    /// The attitude at `time`: a sample at that time, or the interpolation between the
    /// samples either side, each at most `max_gap` away.
    pub fn at(&self, time: DateTime<Utc>, max_gap: Duration) -> Result<Attitude, NoAttitude> {
        self.quaternion_at(time, max_gap).map(|q| {
            let (heading_deg, pitch_deg, roll_deg) = quaternion_to_attitude(q);
            Attitude {
                heading_deg,
                pitch_deg,
                roll_deg,
            }
        })
    }

    /// As [`at`](Self::at), the ENU orientation quaternion `[x, y, z, w]`.
    pub fn quaternion_at(
        &self,
        time: DateTime<Utc>,
        max_gap: Duration,
    ) -> Result<[f64; 4], NoAttitude> {
        let t = nanos(time);
        let limit = i64::try_from(max_gap.as_nanos()).unwrap_or(i64::MAX);
        let none = |detail: String| NoAttitude { time, detail };
        if self.samples.is_empty() {
            return Err(none("no attitude samples".into()));
        }
        let i = self.samples.partition_point(|s| s.ns < t);
        let after = self.samples.get(i);
        let before = i.checked_sub(1).and_then(|j| self.samples.get(j));
        // A sample at the time itself.
        let nearest = [before, after]
            .into_iter()
            .flatten()
            .min_by_key(|s| (s.ns - t).unsigned_abs());
        if let Some(s) = nearest.filter(|s| (s.ns - t).abs() <= SAME_TIME_NS) {
            return Ok(s.q);
        }
        let gap_s = seconds(limit);
        match (before, after) {
            (Some(b), Some(a)) if t - b.ns <= limit && a.ns - t <= limit => {
                let u = (t - b.ns) as f64 / (a.ns - b.ns) as f64;
                Ok(slerp(b.q, a.q, u))
            }
            (Some(b), Some(a)) => Err(none(format!(
                "the samples either side are {:.3} s before and {:.3} s after (limit {gap_s:.3} s \
                 each side)",
                seconds(t - b.ns),
                seconds(a.ns - t)
            ))),
            (Some(b), None) => Err(none(format!(
                "no sample after it (the last is {:.3} s before; limit {gap_s:.3} s)",
                seconds(t - b.ns)
            ))),
            (None, Some(a)) => Err(none(format!(
                "no sample before it (the first is {:.3} s after; limit {gap_s:.3} s)",
                seconds(a.ns - t)
            ))),
            (None, None) => Err(none("no attitude samples".into())),
        }
    }
}

/// Converts true heading, pitch and roll (degrees, aerospace convention) to the ROS ENU
/// orientation quaternion `[x, y, z, w]` (REP 103).
///
/// * `heading_deg`: the forward axis clockwise from true north.
/// * `pitch_deg`: positive nose up.
/// * `roll_deg`: positive right side down.
///
/// The quaternion rotates body vectors (x forward, y left, z up) into ENU (x east, y north,
/// z up): `R = Rz(90° − heading) · Ry(−pitch) · Rx(roll)`. ROS's pitch about +y (left) is
/// positive nose down, hence the sign; a positive rotation about +x (forward) lifts the left
/// side, which is the aerospace "right side down", so roll keeps its sign. The result has
/// `w ≥ 0`.
pub fn attitude_to_quaternion(heading_deg: f64, pitch_deg: f64, roll_deg: f64) -> [f64; 4] {
    let yaw = (90.0 - heading_deg).to_radians();
    let pitch = (-pitch_deg).to_radians();
    let roll = roll_deg.to_radians();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sr, cr) = (0.5 * roll).sin_cos();
    let w = cr * cp * cy + sr * sp * sy;
    let x = sr * cp * cy - cr * sp * sy;
    let y = cr * sp * cy + sr * cp * sy;
    let z = cr * cp * sy - sr * sp * cy;
    if w < 0.0 {
        [-x, -y, -z, -w]
    } else {
        [x, y, z, w]
    }
}

/// Inverse of [`attitude_to_quaternion`]: `(heading_deg, pitch_deg, roll_deg)` of an ENU
/// orientation quaternion `[x, y, z, w]`, heading in `[0, 360)`, pitch in `[-90, 90]`, roll in
/// `(-180, 180]`.
///
/// The quaternion is normalized first; a zero or non-finite quaternion gives NaNs. At pitch
/// ±90° heading and roll are not separable and heading takes the whole rotation.
pub fn quaternion_to_attitude(q: [f64; 4]) -> (f64, f64, f64) {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 0.0) {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let [x, y, z, w] = q.map(|v| v / norm);
    // Body axes in ENU: columns of the rotation matrix.
    let forward = [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y + w * z),
        2.0 * (x * z - w * y),
    ];
    let left_up = 2.0 * (y * z + w * x);
    let up_up = 1.0 - 2.0 * (x * x + y * y);
    let horizontal = forward[0].hypot(forward[1]);
    let pitch = forward[2].atan2(horizontal).to_degrees();
    let (heading, roll) = if horizontal < 1e-12 {
        // Forward points straight up or down: report the rotation as heading of the up axis.
        let up = [2.0 * (x * z + w * y), 2.0 * (y * z - w * x)];
        let sign = -forward[2].signum();
        ((sign * up[0]).atan2(sign * up[1]).to_degrees(), 0.0)
    } else {
        (
            forward[0].atan2(forward[1]).to_degrees(),
            left_up.atan2(up_up).to_degrees(),
        )
    };
    let heading = heading.rem_euclid(360.0);
    // rem_euclid can round a tiny negative value up to exactly 360.
    let heading = if heading >= 360.0 { 0.0 } else { heading };
    let roll = if roll <= -180.0 { roll + 360.0 } else { roll };
    (heading, pitch, roll)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ms: i64) -> DateTime<Utc> {
        DateTime::from_timestamp_millis(1_750_507_200_000 + ms).unwrap()
    }

    fn att(h: f64, p: f64, r: f64) -> Attitude {
        Attitude {
            heading_deg: h,
            pitch_deg: p,
            roll_deg: r,
        }
    }

    fn angle_diff(a: f64, b: f64) -> f64 {
        ((a - b + 180.0).rem_euclid(360.0) - 180.0).abs()
    }

    #[test]
    fn interpolates_a_turn_between_its_neighbours_in_any_insertion_order() {
        // A turn at 40°/s through north, 100 Hz, with pitch and roll changing slowly.
        let truth = |ms: f64| {
            att(
                (350.0 + 0.04 * ms).rem_euclid(360.0),
                2.0 + 0.001 * ms,
                -1.0,
            )
        };
        let mut ordered = AttitudeHistory::new();
        let mut shuffled = AttitudeHistory::new();
        let times: Vec<i64> = (0..=50).map(|k| k * 10).collect();
        for &ms in &times {
            assert!(ordered.push(t(ms), truth(ms as f64)));
        }
        for &ms in times
            .iter()
            .rev()
            .step_by(2)
            .chain(times.iter().skip(1).step_by(2))
        {
            shuffled.push(t(ms), truth(ms as f64));
        }
        assert_eq!(ordered.median_interval(), Some(Duration::from_millis(10)));
        let gap = ordered.default_max_gap();
        assert_eq!(gap, Duration::from_millis(15));
        for ms in [3, 250, 255, 257, 499] {
            let want = truth(ms as f64);
            for h in [&ordered, &shuffled] {
                let got = h.at(t(ms), gap).unwrap();
                // A constant-rate turn is a slerp; pitch changes by 0.01° over the interval.
                assert!(
                    angle_diff(got.heading_deg, want.heading_deg) < 1e-6,
                    "{got:?} {want:?}"
                );
                assert!(
                    (got.pitch_deg - want.pitch_deg).abs() < 1e-3,
                    "{got:?} {want:?}"
                );
                assert!(
                    (got.roll_deg - want.roll_deg).abs() < 1e-3,
                    "{got:?} {want:?}"
                );
            }
        }
        // At a sample: that sample.
        let got = ordered.at(t(250), gap).unwrap();
        assert!(angle_diff(got.heading_deg, 0.0) < 1e-9);
    }

    #[test]
    fn no_attitude_outside_the_limit_or_without_both_sides() {
        let mut h = AttitudeHistory::new();
        for ms in [0, 10, 20, 60, 70] {
            h.push(t(ms), att(10.0, 0.0, 0.0));
        }
        let gap = Duration::from_millis(15);
        assert!(h.at(t(15), gap).is_ok());
        // 20 → 60 ms: the middle is 20 ms from either side.
        let e = h.at(t(40), gap).unwrap_err();
        assert!(e.detail.contains("0.020 s before and 0.020 s after"), "{e}");
        // Before the first and after the last sample.
        let e = h.at(t(-5), gap).unwrap_err();
        assert!(e.detail.contains("no sample before"), "{e}");
        let e = h.at(t(75), gap).unwrap_err();
        assert!(e.detail.contains("no sample after"), "{e}");
        // At the last sample itself.
        assert!(h.at(t(70), gap).is_ok());
        assert!(AttitudeHistory::new().at(t(0), gap).is_err());
        // Bad samples are refused.
        assert!(!h.push(t(80), att(f64::NAN, 0.0, 0.0)));
        assert!(!h.push_quaternion(t(80), [0.0; 4]));
        assert_eq!(h.len(), 5);
    }

    #[test]
    fn default_limit_follows_the_rate_up_to_a_tenth_of_a_second() {
        let mut h = AttitudeHistory::new();
        assert_eq!(h.default_max_gap(), Duration::from_millis(100));
        for ms in [0, 500, 1000] {
            h.push(t(ms), att(0.0, 0.0, 0.0));
        }
        assert_eq!(h.default_max_gap(), Duration::from_millis(100));
        assert_eq!(h.max_gap(Some(0.3)), Duration::from_millis(300));
        assert_eq!(h.max_gap(Some(0.0)), Duration::from_millis(100));
    }

    #[test]
    fn slerp_takes_the_short_way_and_prunes_keep_a_bracket() {
        let mut h = AttitudeHistory::new();
        h.push(t(0), att(359.0, 0.0, 0.0));
        // The same orientation with the opposite quaternion sign.
        let q = attitude_to_quaternion(1.0, 0.0, 0.0).map(|v| -v);
        h.push_quaternion(t(10), q);
        let a = h.at(t(5), Duration::from_millis(10)).unwrap();
        assert!(angle_diff(a.heading_deg, 0.0) < 1e-9, "{a:?}");
        h.push(t(20), att(3.0, 0.0, 0.0));
        h.prune_before(t(15));
        assert_eq!(h.len(), 2);
        assert!(h.at(t(15), Duration::from_millis(10)).is_ok());
        assert!(h.reaches(t(20)) && !h.reaches(t(21)));
        h.truncate_front(1);
        assert_eq!(h.len(), 1);
    }
}
