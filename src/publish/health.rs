//! The daemon's health as `/health` reports it: the source state and the times of the last
//! frame and the last valid heading.

use super::HeadingReport;
use crate::service::metrics::SourceState;
use chrono::{DateTime, Utc};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Health as `/health` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HealthStatus {
    /// Source streaming and a fresh valid heading.
    Ok,
    /// Frames arrive but no fresh valid heading.
    Degraded,
    /// Neither.
    Down,
}

/// A snapshot of [`Health`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HealthReport {
    /// Overall status.
    pub status: HealthStatus,
    /// The frame source's state.
    pub source_state: SourceState,
    /// Age of the last frame, seconds.
    pub last_frame_age_s: Option<f64>,
    /// Age of the last valid heading, seconds.
    pub last_valid_heading_age_s: Option<f64>,
    /// Wall-clock time of the last valid heading (its capture time).
    pub last_valid_heading_time: Option<DateTime<Utc>>,
    /// The last valid heading, degrees.
    pub last_valid_heading_deg: Option<f64>,
}

#[derive(Debug, Default)]
struct HealthInner {
    state: SourceState,
    last_frame: Option<Instant>,
    last_valid: Option<(Instant, DateTime<Utc>, f64)>,
}

/// What `/health` is computed from: the source state and the times of the last frame and the
/// last valid heading. Cheap to update from any thread.
#[derive(Debug, Default)]
pub struct Health {
    inner: Mutex<HealthInner>,
}

impl Health {
    /// Source starting, nothing seen.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HealthInner> {
        // The data stays consistent under any panic elsewhere: take it anyway.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sets the source state.
    pub fn set_source_state(&self, state: SourceState) {
        self.lock().state = state;
    }

    /// The source state.
    pub fn source_state(&self) -> SourceState {
        self.lock().state
    }

    /// A frame was processed now.
    pub fn note_frame(&self) {
        self.lock().last_frame = Some(Instant::now());
    }

    /// A valid heading was produced now for a frame captured at `capture_time`.
    pub fn note_valid_heading(&self, capture_time: DateTime<Utc>, heading_deg: f64) {
        self.lock().last_valid = Some((Instant::now(), capture_time, heading_deg));
    }

    /// Notes a report: a frame, and a valid heading when it is one. A status report without a
    /// frame notes nothing.
    pub fn note_report(&self, r: &HeadingReport) {
        if r.solution().is_none() {
            return;
        }
        let now = Instant::now();
        let mut g = self.lock();
        g.last_frame = Some(now);
        if let Some(h) = r.valid_heading() {
            g.last_valid = Some((now, r.capture_time, h));
        }
    }

    /// The status now: `ok` when the source streams and a valid heading is younger than
    /// `stale_after`, `degraded` when a frame is younger than `stale_after` but no valid heading
    /// is, `down` otherwise.
    pub fn report(&self, stale_after: Duration) -> HealthReport {
        let g = self.lock();
        let frame_age = g.last_frame.map(|t| t.elapsed());
        let valid_age = g.last_valid.map(|(t, _, _)| t.elapsed());
        let fresh = |a: Option<Duration>| a.is_some_and(|a| a <= stale_after);
        let status = if g.state == SourceState::Streaming && fresh(valid_age) {
            HealthStatus::Ok
        } else if fresh(frame_age) {
            HealthStatus::Degraded
        } else {
            HealthStatus::Down
        };
        HealthReport {
            status,
            source_state: g.state,
            last_frame_age_s: frame_age.map(|d| d.as_secs_f64()),
            last_valid_heading_age_s: valid_age.map(|d| d.as_secs_f64()),
            last_valid_heading_time: g.last_valid.map(|(_, t, _)| t),
            last_valid_heading_deg: g.last_valid.map(|(_, _, h)| h),
        }
    }
}
