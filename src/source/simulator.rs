//! A live-looking source from the simulator: a set of frames rendered at start (a vehicle
//! turning at a constant rate through them), delivered at a fixed rate with the simulated
//! time, so that the daemon can run without a camera or a recording.

use super::{Attitude, Frame, FrameSource, Next, SourceError};
use crate::pixel::RawImage;
use crate::sim::{render, Camera, Scene};
use chrono::Utc;
use std::time::{Duration, Instant};

/// Settings of the simulator source.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatorSettings {
    /// The simulated camera.
    pub camera: Camera,
    /// The sky (its heading is the first frame's).
    pub scene: Scene,
    /// Frames rendered at start; delivery cycles through them.
    pub frames: usize,
    /// Heading change from one rendered frame to the next, degrees.
    pub heading_step_deg: f64,
    /// Delivery rate, frames per second (0: as fast as possible).
    pub rate_hz: f64,
    /// Noise seed.
    pub seed: u64,
    /// The simulated clock: every frame carries this capture time, the time for which the
    /// scene's sun position was computed.
    pub time: chrono::DateTime<Utc>,
}

/// The simulator source.
pub struct SimulatorSource {
    settings: SimulatorSettings,
    rendered: Vec<(RawImage, Attitude)>,
    next_index: usize,
    next_due: Option<Instant>,
}

impl SimulatorSource {
    /// A source for `settings`; frames are rendered in `start`.
    pub fn new(settings: SimulatorSettings) -> Self {
        Self {
            settings,
            rendered: Vec::new(),
            next_index: 0,
            next_due: None,
        }
    }
}

impl FrameSource for SimulatorSource {
    fn describe(&self) -> String {
        format!(
            "simulator ({}×{}, {} frames at {} Hz)",
            self.settings.camera.sensor.width,
            self.settings.camera.sensor.height,
            self.settings.frames,
            self.settings.rate_hz
        )
    }

    fn start(&mut self) -> Result<(), SourceError> {
        let s = &self.settings;
        let n = s.frames.max(1);
        self.rendered.clear();
        for i in 0..n {
            let scene = Scene {
                heading_deg: s.scene.heading_deg + s.heading_step_deg * i as f64,
                ..s.scene.clone()
            };
            let img = render(&scene, &s.camera, s.seed.wrapping_add(i as u64)).map_err(|e| {
                SourceError::Open {
                    source_name: "simulator".into(),
                    message: e.to_string(),
                }
            })?;
            let att = Attitude {
                heading_deg: crate::geometry::angles::wrap_360(scene.heading_deg),
                pitch_deg: scene.tilt.pitch_deg,
                roll_deg: scene.tilt.roll_deg,
            };
            self.rendered.push((img, att));
        }
        self.next_index = 0;
        self.next_due = None;
        Ok(())
    }

    fn next(&mut self, frame: &mut Frame) -> Result<Next, SourceError> {
        if self.rendered.is_empty() {
            return Err(SourceError::Stream {
                source_name: "simulator".into(),
                message: "not started".into(),
            });
        }
        if self.settings.rate_hz > 0.0 {
            let period = Duration::from_secs_f64(1.0 / self.settings.rate_hz);
            let due = *self.next_due.get_or_insert_with(Instant::now);
            // Short waits: the acquisition thread checks for a stop request between them.
            if !super::wait_until(due) {
                return Ok(Next::Nothing);
            }
            // Keep the cadence, but never build up a backlog after a stall.
            let now = Instant::now();
            self.next_due = Some(due.checked_add(period).unwrap_or(now).max(now));
        }
        let (img, att) = &self.rendered[self.next_index % self.rendered.len()];
        self.next_index += 1;
        frame.fill(img.width, img.height, img.format, &img.data);
        frame.capture_time = self.settings.time;
        frame.arrival = Instant::now();
        frame.exposure_us = None;
        frame.gain_db = None;
        frame.device_timestamp_ns = None;
        frame.attitude = Some(*att);
        frame.attitude_gap = None;
        Ok(Next::Frame)
    }

    fn stop(&mut self) {
        self.rendered.clear();
    }
}
