//! Turning frames into headings, the same way for `run` and `record`.
//!
//! A [`FrameSolver`] owns what a heading depends on besides the frame: the engines (one per
//! frame geometry, built from one configuration and its calibration, both held in memory), the
//! tilt policy (a recording's or the simulator's attitude, the live `$PASHR`), the live
//! position and the checks that refuse live inputs. `run` publishes what it returns and
//! `record` writes it to the recording's `/skycompass/heading`, so the two agree on the same
//! frames.
//!
//! Engines: the configured sensor's, and one for each readout (ROI, mirroring) the source
//! delivers frames in. A frame whose readout does not fit the configured sensor, or leaves too
//! few units in the field of view, is refused by itself; the engines of the other frames are
//! untouched by it.

use crate::calibration::Calibration;
use crate::config::Config;
use crate::engine::{Engine, FrameContext, HeadingSolution, SolveFailure};
use crate::geometry::coordinates::Tilt;
use crate::geometry::sun::Position;
use crate::service::daemon::DaemonError;
use crate::service::inputs::LiveInputs;
use crate::source::{Attitude, Frame, SourceGeometry};
use std::sync::Arc;
use std::time::Duration;

/// Engines kept for readouts other than the configured one (the oldest built is dropped).
pub const MAX_READOUT_ENGINES: usize = 4;
/// Refused readouts remembered, so that a stream of them is not rebuilt frame after frame.
const MAX_REFUSED: usize = 16;

/// Engines by frame geometry, with the configuration and calibration they are built from.
pub struct Engines {
    tuning: Config,
    calibration: Option<Calibration>,
    configured: Engine,
    readouts: Vec<(SourceGeometry, Engine)>,
    refused: Vec<(SourceGeometry, String)>,
}

/// The engine for frames of `geometry` (a camera's region of interest and mirroring), or for
/// the configured `[sensor]` when `None`, from a calibration already in memory. The lens
/// intrinsics and the calibration refer to the full sensor; the frames are read through the
/// camera's readout.
pub fn engine_for(
    cfg: &Config,
    calibration: Option<&Calibration>,
    geometry: Option<SourceGeometry>,
) -> Result<Engine, DaemonError> {
    let mut engine_cfg = cfg.engine_config()?;
    if let Some(g) = geometry {
        engine_cfg.sensor = cfg.geometry_of((g.width, g.height), Some(g.readout))?;
    }
    Ok(Engine::new(engine_cfg, calibration)?)
}

/// Checks that a frame's readout lies on the configured sensor.
pub fn check_geometry(cfg: &Config, g: &SourceGeometry) -> Result<(), String> {
    let r = &g.readout;
    let (sw, sh) = (cfg.sensor.width, cfg.sensor.height);
    if (r.sensor_width, r.sensor_height) != (sw, sh) {
        return Err(format!(
            "the frame's readout declares a {}×{} sensor; the configured sensor is {sw}×{sh}",
            r.sensor_width, r.sensor_height
        ));
    }
    let fits = |offset: u32, size: u32, full: u32| {
        offset.is_multiple_of(2)
            && size.is_multiple_of(2)
            && offset.checked_add(size).is_some_and(|e| e <= full)
    };
    if !fits(r.offset_x, g.width, sw) || !fits(r.offset_y, g.height, sh) {
        return Err(format!(
            "the frame's ROI ({}×{} at offset {}, {}) does not lie on the {sw}×{sh} sensor in \
             whole 2×2 units",
            g.width, g.height, r.offset_x, r.offset_y
        ));
    }
    Ok(())
}

impl Engines {
    /// The engines of `cfg`: its calibration is read once, here, and the configured sensor's
    /// engine built.
    pub fn build(cfg: &Config) -> Result<Self, DaemonError> {
        let calibration = cfg.load_calibration()?;
        let configured = engine_for(cfg, calibration.as_ref(), None)?;
        // An engine that can solve no frame is refused here, at start and at a reload (which
        // then keeps the running engines), not frame by frame.
        let units = configured.units_in_fov();
        if units < cfg.quality.min_units {
            return Err(DaemonError::TooFewUnits {
                units,
                min_units: cfg.quality.min_units,
            });
        }
        Ok(Self {
            tuning: cfg.clone(),
            calibration,
            configured,
            readouts: Vec::new(),
            refused: Vec::new(),
        })
    }

    /// The configured sensor's engine.
    pub fn configured(&self) -> &Engine {
        &self.configured
    }

    /// The configuration the engines are built from.
    pub fn tuning(&self) -> &Config {
        &self.tuning
    }

    /// Whether a calibration file is applied.
    pub fn calibrated(&self) -> bool {
        self.calibration.is_some()
    }

    /// The engine for frames of `geometry` (`None`: the configured sensor), built the first
    /// time; Err with the reason for a readout that is refused.
    pub fn for_geometry(
        &mut self,
        geometry: Option<SourceGeometry>,
    ) -> Result<&mut Engine, String> {
        let cfg = &self.tuning;
        let Some(g) = geometry else {
            return Ok(&mut self.configured);
        };
        if let Some((_, why)) = self.refused.iter().find(|(r, _)| *r == g) {
            return Err(why.clone());
        }
        if let Some(i) = self.readouts.iter().position(|(r, _)| *r == g) {
            return Ok(&mut self.readouts[i].1);
        }
        let built = check_geometry(cfg, &g).and_then(|()| {
            let e =
                engine_for(cfg, self.calibration.as_ref(), Some(g)).map_err(|e| e.to_string())?;
            let units = e.units_in_fov();
            if units < cfg.quality.min_units {
                return Err(format!(
                    "the frame's readout leaves {units} units in the field of view, fewer than \
                     quality.min_units = {}",
                    cfg.quality.min_units
                ));
            }
            Ok(e)
        });
        match built {
            Ok(e) => {
                tracing::info!(geometry = ?g, units = e.units_in_fov(), "engine rebuilt for the frame's readout");
                if self.readouts.len() == MAX_READOUT_ENGINES {
                    self.readouts.remove(0);
                }
                self.readouts.push((g, e));
                let last = self.readouts.len() - 1;
                Ok(&mut self.readouts[last].1)
            }
            Err(why) => {
                tracing::warn!(geometry = ?g, "frames of this readout are refused: {why}");
                if self.refused.len() == MAX_REFUSED {
                    self.refused.remove(0);
                }
                self.refused.push((g, why.clone()));
                Err(why)
            }
        }
    }
}

/// Where a frame's attitude comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TiltFrom {
    /// The source's own (a recording's `/ins/imu`, the simulator's truth).
    pub recorded: bool,
    /// The live `$PASHR` input.
    pub live: bool,
    /// `inputs.attitude_max_gap_s`.
    pub max_gap_s: Option<f64>,
}

/// A frame's attitude, none, or why the expected one is missing.
pub type AttitudeResult = Result<Option<Attitude>, String>;

impl TiltFrom {
    /// The attitude a heading is solved with: the source's when
    /// `source.replay.use_recorded_attitude`, else (or where it has none) the live one when
    /// `inputs.use_attitude_for_tilt` and an attitude input is configured.
    pub fn for_solving(cfg: &Config) -> Self {
        Self {
            recorded: cfg.source.replay.use_recorded_attitude,
            live: cfg.inputs.use_attitude_for_tilt && cfg.inputs.attitude_udp.is_some(),
            max_gap_s: Some(cfg.inputs.attitude_max_gap_s),
        }
    }

    /// The attitude a recording keeps on `/ins/imu`: the source's, else the live one, whether
    /// or not headings are solved with it.
    pub fn for_recording(cfg: &Config) -> Self {
        Self {
            recorded: true,
            live: cfg.inputs.attitude_udp.is_some(),
            max_gap_s: Some(cfg.inputs.attitude_max_gap_s),
        }
    }

    /// The frame's attitude at its capture time: the source's, else the live input's
    /// (interpolated, waiting briefly for the sample after the frame). `Ok(None)` when no
    /// attitude is configured or the source carries none; `Err` when one is expected and
    /// none covers the frame.
    pub fn attitude(&self, frame: &Frame, inputs: &LiveInputs) -> AttitudeResult {
        if self.recorded {
            if let Some(a) = frame.attitude {
                return Ok(Some(a));
            }
        }
        if self.live {
            return inputs
                .attitude_at(frame.capture_time, self.max_gap_s)
                .map(Some)
                .map_err(|e| format!("live $PASHR: {}", e));
        }
        match frame.attitude_gap.as_ref().filter(|_| self.recorded) {
            Some(why) => Err(format!("recorded /ins/imu: {why}")),
            None => Ok(None),
        }
    }
}

/// The roll and pitch a frame is solved with, from its attitude.
pub fn tilt_of(attitude: &AttitudeResult) -> Option<Tilt> {
    attitude.as_ref().ok().copied().flatten().map(|a| Tilt {
        roll_deg: a.roll_deg,
        pitch_deg: a.pitch_deg,
    })
}

/// A heading for a frame that could not be decoded.
pub fn undecodable(message: String) -> HeadingSolution {
    HeadingSolution::failed_with(SolveFailure::Decode { message })
}

/// Frames in, headings out: the engines, the tilt policy and the live inputs, shared by `run`
/// and `record`.
pub struct FrameSolver {
    engines: Engines,
    inputs: Arc<LiveInputs>,
    tilt: TiltFrom,
    static_position: Option<Position>,
    max_age: Duration,
    /// The live view's grid of the last frame geometry captured, made once per engine.
    view_grid: Option<(Option<SourceGeometry>, crate::figures::live::ViewGrid)>,
}

impl FrameSolver {
    /// A solver with `engines` (and their configuration's tilt policy, fixed position and
    /// input age limit), reading the live position and attitude from `inputs`.
    pub fn new(engines: Engines, inputs: Arc<LiveInputs>) -> Self {
        let cfg = engines.tuning();
        Self {
            tilt: TiltFrom::for_solving(cfg),
            static_position: cfg.position(),
            max_age: Duration::from_secs_f64(cfg.inputs.max_age_s),
            engines,
            inputs,
            view_grid: None,
        }
    }

    /// Takes reloaded engines and their configuration's fixed position. (The tilt policy and
    /// the input age limit are `source.` and `inputs.` keys, which take effect at a restart.)
    pub fn reload(&mut self, engines: Engines) {
        self.static_position = engines.tuning().position();
        self.engines = engines;
        self.view_grid = None;
    }

    /// The engines.
    pub fn engines(&self) -> &Engines {
        &self.engines
    }

    /// The live view's picture of `frame` as its engine measured it, just solved with `tilt`
    /// ([`tilt_of`] its attitude), `fitted` when the solution has a fit (a residual); None
    /// when the frame does not decode or its readout is refused.
    pub fn sky_view(
        &mut self,
        frame: &Frame,
        fitted: bool,
        tilt: Option<Tilt>,
    ) -> Option<crate::figures::live::SkyView> {
        use crate::figures::live::{SkyView, ViewGrid};
        let raw = frame.raw().ok()?;
        let engine = self.engines.for_geometry(frame.geometry).ok()?;
        // The grid's pass over every unit once per engine, not once per capture (the units
        // of a geometry stay until the engines are reloaded, which forgets it).
        if self
            .view_grid
            .as_ref()
            .is_none_or(|(g, _)| *g != frame.geometry)
        {
            self.view_grid = Some((frame.geometry, ViewGrid::of(engine.geometry())?));
        }
        let (_, grid) = self.view_grid.as_ref()?;
        SkyView::capture_on(grid, engine, &raw, fitted, tilt)
    }

    /// The attitude the frame is solved with (see [`TiltFrom::for_solving`]).
    pub fn attitude(&self, frame: &Frame) -> AttitudeResult {
        self.tilt.attitude(frame, &self.inputs)
    }

    /// The heading of `frame`, whose mosaic is `raw` (or why it cannot be read), solved with
    /// `attitude` (from [`FrameSolver::attitude`]). A live input that fails its checks, a
    /// refused readout or an undecodable mosaic give a failed solution that says why; a heading
    /// solved level because its expected attitude is missing is marked as such.
    pub fn solve(
        &mut self,
        frame: &Frame,
        raw: Result<crate::pixel::RawFrame<'_>, String>,
        attitude: AttitudeResult,
    ) -> HeadingSolution {
        // A heading is never built on a live input that was refused: status V says why.
        let live_tilt = self.tilt.live && !(self.tilt.recorded && frame.attitude.is_some());
        let refused = self
            .inputs
            .position_problem(self.max_age)
            .map(|detail| SolveFailure::Position { detail })
            .or_else(|| {
                live_tilt
                    .then(|| self.inputs.attitude_problem(self.max_age))
                    .flatten()
                    .map(|detail| SolveFailure::Attitude {
                        message: format!("live $PASHR refused: {detail}"),
                    })
            });
        let live_position = self.inputs.position(self.max_age);
        let ctx = FrameContext {
            time: Some(frame.capture_time),
            position: live_position.or(self.static_position),
            tilt: tilt_of(&attitude),
            sun: None,
        };
        // A frame whose readout is refused fails by itself; the other frames keep theirs.
        let mut solution = match (refused, self.engines.for_geometry(frame.geometry)) {
            (Some(failure), _) => HeadingSolution::failed_with(failure),
            (None, Ok(engine)) => match raw {
                Ok(raw) => engine.process(&raw, &ctx),
                Err(e) => undecodable(e),
            },
            (None, Err(why)) => undecodable(why),
        };
        // The sky's sun elevation against the one the live fix gives: the fix is what the
        // sky refutes (a first fix in range but nowhere near the camera, which no jump check
        // can see) where nothing else is in doubt, that is where the configured [location]
        // agrees with the sky, or where there is none (and then the clock may be as wrong).
        // Otherwise the disagreement stays the fit's (a wrong clock, lens or tilt).
        if let (
            Some(SolveFailure::SunElevation {
                fitted_deg,
                expected_deg,
                tolerance_deg,
            }),
            Some(p),
        ) = (&solution.error, live_position)
        {
            let (fitted, expected, tolerance) = (*fitted_deg, *expected_deg, *tolerance_deg);
            let at_location = self.static_position.map(|q| {
                crate::geometry::sun::sun_position(
                    &frame.capture_time,
                    &q,
                    Some(Default::default()),
                )
                .map_or(f64::NAN, |s| s.elevation_deg)
            });
            let (lo, hi) = self.engines.configured().config().solver.bounds.beta;
            let (lo, hi) = (lo.to_degrees(), hi.to_degrees());
            let agrees = |e: f64| (fitted - e.clamp(lo, hi)).abs() <= tolerance;
            let blame = match at_location {
                None => Some(" (or the clock is wrong)"),
                Some(e) if agrees(e) => Some(""),
                Some(_) => None,
            };
            if let Some(also) = blame {
                solution.error = Some(SolveFailure::Position {
                    detail: format!(
                        "the sky puts the sun {fitted:.1}° above the horizon, the live fix \
                         ({:.4}, {:.4}) {expected:.1}° (tolerance {tolerance:.1}°): the fix \
                         cannot be where the camera is{also}",
                        p.lat, p.lon
                    ),
                });
            }
        }
        // Solved as level although tilt is configured: published, but not as valid. Where the
        // fit reached a heading that an integrity check then refused (the sun disc's or the
        // fit's elevation against SPA's, which a tilt left out moves), the missing attitude is
        // the reason to name.
        if let Err(message) = attitude {
            if solution.error.is_none() || solution.heading_deg.is_some() {
                solution.error = Some(SolveFailure::Attitude { message });
            }
        }
        solution
    }
}
