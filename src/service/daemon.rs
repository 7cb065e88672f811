//! `skycompass run`: the whole service in one place.
//!
//! ```text
//!  source ──(acquisition thread)──▶ bounded queue ──▶ processing thread ──▶ broadcast ──▶ publishers
//!   replay / simulator      drop-oldest, pooled frames    engine.process()      (tokio: NMEA UDP/TCP,
//!                                                                               JSON TCP, HTTP metrics)
//!  live inputs (tokio: NMEA position / attitude over UDP) ──▶ processing thread
//!  SIGHUP ──▶ new engine built off-thread ──▶ processing thread swaps it in
//!  SIGTERM / SIGINT ──▶ acquisition stops ──▶ queue drains ──▶ publishers shut down ──▶ exit 0
//! ```

use crate::config::Config;
use crate::daemon_config::SourceKind;
use crate::engine::HeadingSolution;
use crate::publish::{self, HeadingReport, Health, Outcome};
use crate::service::frame_solver::{Engines, FrameSolver, TiltFrom};
use crate::service::inputs::{listen_nmea_udp_addr, InputKind, LiveInputs};
use crate::service::metrics::{Metrics, SourceState, Stage};
use crate::service::pipeline::{start_acquisition, EndReason, Message};
use crate::source::replay::{ReplaySettings, ReplaySource};
use crate::source::simulator::{SimulatorSettings, SimulatorSource};
use crate::source::FrameSource;
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Errors that stop the daemon. Each keeps its cause as [`std::error::Error::source`], so that
/// the command line (or [`crate::error_text::chain`]) prints it after the message.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The engine could not be built.
    #[error(transparent)]
    Engine(#[from] crate::engine::EngineError),
    /// The configured sensor, lens, FOV and mask leave too few units to solve any frame.
    #[error(
        "the configured sensor, [lens], [optics] fov_deg and [mask] leave {units} units in the \
         field of view, fewer than quality.min_units = {min_units}"
    )]
    TooFewUnits {
        /// Units in the field of view.
        units: usize,
        /// `quality.min_units`.
        min_units: usize,
    },
    /// The configured source lacks what it needs (a replay's path, a simulator's place, the
    /// camera feature).
    #[error("source: {0}")]
    SourceNeeds(&'static str),
    /// The simulated sun's position could not be computed.
    #[error("source: the simulator's sun position")]
    SimulatorSun(#[source] crate::geometry::sun::SunError),
    /// The recording to replay cannot be opened.
    #[error("source.replay.path = {}: cannot be opened", path.display())]
    ReplayOpen {
        /// The recording.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Acquisition did not start (the source failed to open, or its thread).
    #[error("source: acquisition did not start")]
    Acquisition(#[from] crate::service::pipeline::PipelineError),
    /// The recording being written (`record`).
    #[error(transparent)]
    Recording(#[from] crate::formats::recording::RecordingError),
    /// A publisher or input could not bind.
    #[error(transparent)]
    Publish(#[from] publish::PublishError),
    /// `record` was asked to record a looping replay (`source.replay.loop`).
    #[error(
        "source.replay.loop = true: a looping replay cannot be recorded (its log time would \
         jump back by the recording's length at every pass); set it to false to record one pass"
    )]
    LoopingReplay,
    /// A reload was asked for, but the service was started without a configuration file.
    #[error("no configuration file to reload (started without one)")]
    NoConfigFile,
    /// The async runtime could not start.
    #[error("async runtime")]
    Runtime(#[source] std::io::Error),
    /// A thread could not be spawned.
    #[error("{what} thread could not be spawned")]
    Spawn {
        /// Which thread.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The processing thread panicked.
    #[error("processing thread panicked")]
    Panicked,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// Why the stream ended.
    pub end: EndReason,
    /// Frames processed.
    pub frames: u64,
    /// Frames with a heading.
    pub solved: u64,
}

/// Builds the frame source the configuration asks for.
pub fn make_source(cfg: &Config) -> Result<Box<dyn FrameSource>, DaemonError> {
    match cfg.source.kind {
        SourceKind::Replay => {
            let r = &cfg.source.replay;
            let path = r.path.clone().ok_or(DaemonError::SourceNeeds(
                "source.kind = \"replay\" needs source.replay.path (the recording to play)",
            ))?;
            Ok(Box::new(ReplaySource::new(ReplaySettings {
                path,
                speed: r.speed,
                rate_hz: r.rate_hz,
                looping: r.looping,
                use_attitude: r.use_recorded_attitude,
                attitude_max_gap_s: Some(cfg.inputs.attitude_max_gap_s),
            })))
        }
        SourceKind::Simulator => {
            let s = &cfg.source.simulator;
            let time = s.time;
            let pos = cfg.position().ok_or(DaemonError::SourceNeeds(
                "source.kind = \"simulator\" needs [location] for the sun's position",
            ))?;
            let sun = crate::geometry::sun::sun_position(&time, &pos, Some(Default::default()))
                .map_err(DaemonError::SimulatorSun)?;
            let mut camera = crate::sim::Camera::phx050s(s.scale);
            camera.sensor.mount_yaw_offset_deg = cfg.mount.yaw_offset_deg;
            camera.render_limit_deg = (cfg.optics.fov_deg / 2.0 + 2.0).min(92.5);
            let scene = crate::sim::Scene {
                sun,
                heading_deg: s.heading_deg,
                ..crate::sim::Scene::default()
            };
            Ok(Box::new(SimulatorSource::new(SimulatorSettings {
                camera,
                scene,
                frames: s.frames,
                heading_step_deg: s.heading_step_deg,
                rate_hz: s.rate_hz,
                seed: s.seed,
                time,
            })))
        }
        #[cfg(feature = "camera")]
        SourceKind::Camera => Ok(Box::new(crate::source::camera::gige::CameraSource::new(
            cfg.source.camera.clone(),
        ))),
        #[cfg(not(feature = "camera"))]
        SourceKind::Camera => Err(DaemonError::SourceNeeds(
            "source.kind = \"camera\" needs skycompass built with the `camera` feature (libaravis)",
        )),
    }
}

/// Checks what the configured source needs before anything is bound or started: a replay's
/// recording can be opened for reading, a simulator has its place and time, the camera
/// feature is built in. Returns the source, not yet started.
pub fn prepare_source(cfg: &Config) -> Result<Box<dyn FrameSource>, DaemonError> {
    if cfg.source.kind == SourceKind::Replay {
        if let Some(path) = &cfg.source.replay.path {
            std::fs::File::open(path).map_err(|source| DaemonError::ReplayOpen {
                path: path.clone(),
                source,
            })?;
        }
    }
    make_source(cfg)
}

/// Starts `source` on an acquisition thread, with pool buffers sized for the configured
/// sensor.
fn start_source(
    source: Box<dyn FrameSource>,
    cfg: &Config,
    metrics: &Arc<Metrics>,
) -> Result<crate::service::pipeline::Acquisition, DaemonError> {
    let description = source.describe();
    let frame_bytes = crate::pixel::PixelFormat::Mono16
        .buffer_len(cfg.sensor.width, cfg.sensor.height)
        .unwrap_or(0);
    let acquisition = start_acquisition(
        source,
        cfg.pipeline.queue_depth,
        frame_bytes,
        metrics.clone(),
    )?;
    tracing::info!(source = %description, queue_depth = cfg.pipeline.queue_depth, "acquisition started");
    Ok(acquisition)
}

/// Shared flags the signal handlers set.
#[derive(Debug, Default)]
pub struct Control {
    /// Stop acquisition and exit.
    pub stop: Arc<AtomicBool>,
    /// Reload the configuration's tuning keys.
    pub reload: Arc<AtomicBool>,
}

/// What the command line sets over the configuration file; applied again to the file
/// re-read on reload, so that a reload neither loses them nor reports them as changes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunOverrides {
    /// Replay this recording (`--replay`).
    pub replay: Option<PathBuf>,
    /// Replay as fast as processing takes frames (`--fast`).
    pub fast: bool,
    /// Print every frame's ATT line on standard output (`--stdout`).
    pub stdout: bool,
    /// Stop at the first frame whose expected attitude is missing instead of publishing it
    /// degraded (`--strict`).
    pub strict: bool,
}

impl RunOverrides {
    /// Applies the overrides to `cfg`.
    pub fn apply(&self, cfg: &mut Config) {
        if let Some(path) = &self.replay {
            cfg.source.kind = SourceKind::Replay;
            cfg.source.replay.path = Some(path.clone());
        }
        if self.fast {
            cfg.source.replay.speed = crate::daemon_config::ReplaySpeed::Fast;
        }
        if self.stdout {
            cfg.publish.stdout = true;
        }
    }
}

/// How the daemon tells its supervisor (systemd) how it is doing.
pub struct Hooks<'a> {
    /// Once the configuration is loaded and every listener is up (systemd `READY=1`).
    pub ready: &'a (dyn Fn() + Sync),
    /// From the processing loop, at least every 250 ms (systemd `WATCHDOG=1`).
    pub alive: &'a (dyn Fn() + Sync),
    /// A one-line state of the source ("waiting for camera", "streaming", …) whenever it
    /// changes (systemd `STATUS=`).
    pub status: &'a (dyn Fn(&str) + Sync),
}

/// The one-line status of a source of `kind` in `state`; `streamed`: it has delivered frames.
pub fn status_text(kind: SourceKind, state: SourceState, streamed: bool) -> String {
    let what = match kind {
        SourceKind::Camera => "camera",
        SourceKind::Replay => "replay",
        SourceKind::Simulator => "simulator",
    };
    match state {
        SourceState::Starting | SourceState::Lost if kind == SourceKind::Camera && !streamed => {
            "waiting for camera".into()
        }
        SourceState::Lost => format!("{what} lost; reconnecting"),
        SourceState::Starting => format!("{what} starting"),
        SourceState::Streaming => format!("{what} streaming"),
        SourceState::Stalled => format!("{what} stalled: no frames"),
        SourceState::Finished => format!("{what} finished"),
    }
}

/// Runs the daemon until the stream ends or `control.stop` is set. The whole configuration
/// (engine, calibration, source, addresses) is checked before any socket is bound.
/// `config_path` is re-read on reload, with `overrides` applied to it. `hooks.ready` comes once
/// the listeners are up, before the first frame: a camera that is not there yet is waited for
/// (and reported through `hooks.status`).
pub fn run(
    cfg: Config,
    config_path: Option<PathBuf>,
    overrides: &RunOverrides,
    control: Arc<Control>,
    hooks: &Hooks<'_>,
) -> Result<RunSummary, DaemonError> {
    let metrics = Arc::new(Metrics::new());
    let health = Arc::new(Health::new());
    let inputs = Arc::new(LiveInputs::new());
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .thread_name("publish")
        .build()
        .map_err(DaemonError::Runtime)?;

    // Everything that can be checked, before any socket is bound: a bad configuration fails
    // once, with its reason, instead of after the listeners came up.
    let publish_cfg = cfg.publish_config();
    let input_addrs = input_addrs(&cfg);
    let engines = Engines::build(&cfg)?;
    let source = prepare_source(&cfg)?;
    tracing::info!(
        units = engines.configured().units_in_fov(),
        fov_deg = cfg.optics.fov_deg,
        model = cfg.solver.model.name(),
        calibrated = engines.calibrated(),
        "engine ready"
    );

    // The live view, served on the HTTP and Foxglove listeners: its renderer thread runs only
    // while the processing loop holds the tap.
    let live = (publish_cfg.http.is_some() || publish_cfg.foxglove.is_some())
        .then(|| Arc::new(publish::live::LiveState::new(metrics.clone())));
    let publisher = runtime.block_on(publish::start_with_live(
        publish_cfg,
        metrics.clone(),
        health.clone(),
        live.clone(),
    ))?;
    let live_tap = match live {
        Some(state) => {
            Some(
                publish::live::LiveTap::start(state).map_err(|source| DaemonError::Spawn {
                    what: "live-render",
                    source,
                })?,
            )
        }
        None => None,
    };
    listen_inputs(&runtime, input_addrs, &inputs, &metrics)?;
    let bound = publisher.local_addrs();
    tracing::info!(
        nmea_udp = %publish::list(&cfg.publish.nmea_udp),
        nmea_tcp = %publish::show(bound.nmea_tcp),
        json_tcp = %publish::show(bound.json_tcp),
        http = %publish::show(bound.http),
        foxglove = %publish::show(bound.foxglove),
        "publishing"
    );

    set_source_state(&health, &metrics, SourceState::Starting);
    let acquisition = start_source(source, &cfg, &metrics)?;
    (hooks.ready)();
    tracing::info!("configuration loaded and listeners up; service ready");

    // Reloads are built off the processing thread and handed over whole.
    let (reload_tx, reload_rx) = bounded::<Engines>(1);
    let stop_flag = acquisition.stop_flag();

    let summary = std::thread::scope(|scope| {
        let processing = std::thread::Builder::new()
            .name("processing".into())
            .spawn_scoped(scope, || {
                let (tap, renderer) = live_tap.unzip();
                let summary = process_loop(
                    &cfg,
                    FrameSolver::new(engines, inputs.clone()),
                    &Loop {
                        frames: &acquisition.frames,
                        returns: &acquisition.returns,
                        reloads: &reload_rx,
                        metrics: &metrics,
                        health: &health,
                        publisher: &publisher,
                        alive: hooks.alive,
                        strict: overrides.strict,
                    },
                    tap,
                );
                // The tap is gone with the loop: the renderer finishes its capture and ends.
                if let Some(r) = renderer {
                    let _ = r.join();
                }
                summary
            })
            .map_err(|source| DaemonError::Spawn {
                what: "processing",
                source,
            })?;
        // The controlling thread: signals, reloads and the source's state for the supervisor.
        let mut reported: Option<SourceState> = None;
        let mut streamed = false;
        while !processing.is_finished() {
            let state = metrics.source_state();
            streamed |= state == SourceState::Streaming;
            if reported != Some(state) {
                reported = Some(state);
                let text = status_text(cfg.source.kind, state, streamed);
                (hooks.status)(&text);
                if state == SourceState::Streaming {
                    tracing::info!(status = %text, "source state: {text}");
                } else {
                    tracing::warn!(status = %text, "source state: {text}");
                }
            }
            if control.stop.load(Ordering::SeqCst) {
                stop_flag.store(true, Ordering::SeqCst);
            }
            if control.reload.swap(false, Ordering::SeqCst) {
                match reload_engine(config_path.as_deref(), overrides, &cfg) {
                    Ok(e) => {
                        if reload_tx.try_send(e).is_err() {
                            tracing::warn!("a reload is already pending; this one is skipped");
                        }
                    }
                    Err(e) => tracing::error!(
                        "reload refused, keeping the running configuration: {}",
                        crate::error_text::chain(&e)
                    ),
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        processing.join().map_err(|_| DaemonError::Panicked)
    })?;
    acquisition.join();
    set_source_state(&health, &metrics, SourceState::Finished);
    runtime.block_on(publisher.shutdown());
    runtime.shutdown_timeout(Duration::from_secs(2));
    Ok(summary)
}

/// The keys whose values differ between two configurations (`lens.f`, `optics.fov_deg`, …).
pub fn changed_keys(old: &Config, new: &Config) -> Vec<String> {
    fn walk(prefix: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        use serde_json::Value::Object;
        match (a, b) {
            (Object(x), Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                let null = serde_json::Value::Null;
                for k in keys {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(
                        &key,
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        out,
                    );
                }
            }
            _ if a != b => out.push(prefix.to_string()),
            _ => {}
        }
    }
    let value = |c: &Config| serde_json::to_value(c).unwrap_or_default();
    let mut out = Vec::new();
    walk("", &value(old), &value(new), &mut out);
    out
}

/// Re-reads the configuration (with the command line's `overrides`) and builds an engine from
/// its tuning keys. Keys that need a restart (source, pipeline, publishers, inputs, logging)
/// are named in a warning and left as they run; the log line says what changed.
fn reload_engine(
    path: Option<&Path>,
    overrides: &RunOverrides,
    running: &Config,
) -> Result<Engines, DaemonError> {
    let path = path.ok_or(DaemonError::NoConfigFile)?;
    let mut new = Config::load(path)?;
    overrides.apply(&mut new);
    let changed = changed_keys(running, &new);
    let restart: Vec<&str> = changed
        .iter()
        .map(String::as_str)
        .filter(|k| {
            ["source.", "pipeline.", "publish.", "inputs.", "logging."]
                .iter()
                .any(|p| k.starts_with(p))
        })
        .collect();
    if !restart.is_empty() {
        tracing::warn!(
            keys = %restart.join(", "),
            "{}: {} take effect at the next restart",
            path.display(),
            restart.join(", ")
        );
    }
    let engines = Engines::build(&new)?;
    let applied: Vec<&str> = changed
        .iter()
        .map(String::as_str)
        .filter(|k| !restart.contains(k))
        .collect();
    let what = if applied.is_empty() {
        "nothing changed".to_string()
    } else {
        format!("changed {}", applied.join(", "))
    };
    tracing::info!(path = %path.display(), changed = %applied.join(","), units = engines.configured().units_in_fov(), "configuration reloaded: {what}");
    Ok(engines)
}

/// The configured live inputs' addresses (`inputs.position_udp`, `inputs.attitude_udp`).
fn input_addrs(cfg: &Config) -> Vec<(std::net::SocketAddr, InputKind)> {
    [
        (cfg.inputs.position_udp, InputKind::Position),
        (cfg.inputs.attitude_udp, InputKind::Attitude),
    ]
    .into_iter()
    .filter_map(|(addr, kind)| Some((addr?, kind)))
    .collect()
}

/// Listens for the live NMEA inputs at `addrs`, into `inputs`.
fn listen_inputs(
    runtime: &tokio::runtime::Runtime,
    addrs: Vec<(std::net::SocketAddr, InputKind)>,
    inputs: &Arc<LiveInputs>,
    metrics: &Arc<Metrics>,
) -> Result<(), DaemonError> {
    for (addr, kind) in addrs {
        let (_task, bound) = runtime.block_on(listen_nmea_udp_addr(
            addr,
            inputs.clone(),
            metrics.clone(),
            kind,
        ))?;
        tracing::info!(addr = %bound, input = kind.label(), "listening for NMEA input");
    }
    Ok(())
}

/// Publishes the source's state to the health report and the metrics together.
fn set_source_state(health: &Health, metrics: &Metrics, state: SourceState) {
    health.set_source_state(state);
    metrics.set_source_state(state);
}

/// What the processing loop works with, besides the configuration and the frame solver.
struct Loop<'a> {
    frames: &'a Receiver<Message>,
    returns: &'a crate::service::pipeline::FrameReturn,
    reloads: &'a Receiver<Engines>,
    metrics: &'a Metrics,
    health: &'a Health,
    publisher: &'a publish::Publisher,
    alive: &'a (dyn Fn() + Sync),
    /// `run --strict`: a frame without its expected attitude ends the run.
    strict: bool,
}

/// Frames without a heading in a row, by reason, for the log: a warning at the first, then at
/// most one every [`FailureLog::EVERY`] while it lasts, and a line when solving recovers.
#[derive(Debug, Default)]
pub struct FailureLog {
    /// Failed frames since the last heading, by reason label.
    streak: std::collections::BTreeMap<&'static str, u64>,
    /// The newest failure's message.
    last_message: String,
    /// When the last warning was logged.
    last_warning: Option<Instant>,
}

impl FailureLog {
    /// Interval between two warnings of one streak.
    pub const EVERY: Duration = Duration::from_secs(10);

    /// The reasons and their counts, most frequent first: `residual: 36, too_few_units: 40`.
    pub fn reasons(&self) -> String {
        let mut v: Vec<(&str, u64)> = self.streak.iter().map(|(k, n)| (*k, *n)).collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
        v.iter()
            .map(|(k, n)| format!("{k}: {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Failed frames in the current streak.
    pub fn failed(&self) -> u64 {
        self.streak.values().sum()
    }

    /// Notes one frame's outcome, logging as described.
    pub fn note(&mut self, solution: &HeadingSolution) {
        let failure = crate::service::metrics::FailReason::of_solution(solution).map(|reason| {
            let message = solution.error.as_ref().map_or_else(
                || "no time or position for the sun".to_string(),
                |e| e.to_string(),
            );
            (reason.label(), message)
        });
        match failure {
            None => {
                if self.failed() > 0 {
                    tracing::info!(failed = self.failed(), reasons = %self.reasons(),
                        "solving recovered after {} frames without a heading", self.failed());
                }
                *self = Self::default();
            }
            Some((label, message)) => {
                *self.streak.entry(label).or_insert(0) += 1;
                self.last_message = message;
                if self.last_warning.is_none_or(|t| t.elapsed() >= Self::EVERY) {
                    self.last_warning = Some(Instant::now());
                    self.warn();
                }
            }
        }
    }

    /// Logs the current streak, if there is one (also at the end of the stream).
    pub fn warn(&self) {
        if self.failed() > 0 {
            tracing::warn!(failed = self.failed(), reasons = %self.reasons(), last = %self.last_message,
                "no heading from the last {} frames ({}); last: {}", self.failed(), self.reasons(), self.last_message);
        }
    }
}

fn process_loop(
    cfg: &Config,
    mut solver: FrameSolver,
    l: &Loop<'_>,
    mut live: Option<publish::live::LiveTap>,
) -> RunSummary {
    let Loop {
        frames,
        returns,
        reloads,
        metrics,
        health,
        publisher,
        alive,
        strict,
    } = *l;
    let print = cfg.publish.stdout;
    let mut failures = FailureLog::default();
    let (mut count, mut solved) = (0u64, 0u64);
    let mut last_frame = Instant::now();
    let mut last_status = Instant::now();
    let end = loop {
        alive();
        if let Ok(engines) = reloads.try_recv() {
            solver.reload(engines);
        }
        let frame = match frames.recv_timeout(Duration::from_millis(250)) {
            Ok(Message::Frame(f)) => f,
            Ok(Message::End(reason)) => break reason,
            Err(RecvTimeoutError::Timeout) => {
                let quiet = last_frame.elapsed();
                if quiet > Duration::from_secs(2) {
                    // The source may know better (a camera being reopened is `lost`).
                    let state = match metrics.source_state() {
                        s @ (SourceState::Lost | SourceState::Starting) => s,
                        _ => SourceState::Stalled,
                    };
                    set_source_state(health, metrics, state);
                }
                // Without frames, listeners still hear about it once a second: status V.
                if quiet > Duration::from_secs(1) && last_status.elapsed() >= Duration::from_secs(1)
                {
                    last_status = Instant::now();
                    publisher.publish(HeadingReport {
                        frame_index: count,
                        capture_time: chrono::Utc::now(),
                        outcome: Outcome::NoFrame {
                            seconds: quiet.as_secs_f64(),
                            source_state: health.source_state(),
                        },
                        latency_s: 0.0,
                        tilt: None,
                    });
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => break EndReason::Stopped,
        };
        last_frame = Instant::now();
        set_source_state(health, metrics, SourceState::Streaming);
        metrics.observe_stage(Stage::Queue, frame.arrival.elapsed().as_secs_f64());

        let attitude = solver.attitude(&frame);
        if let (true, Err(message)) = (strict, &attitude) {
            let why = format!("frame {}: {message}", frame.index);
            tracing::error!(
                "{why} (--strict: the run stops; without it the frame is published degraded)"
            );
            returns.give_back(frame);
            break EndReason::Refused(why);
        }
        let t0 = Instant::now();
        let raw = frame.raw().map_err(|e| e.to_string());
        let tilt = crate::service::frame_solver::tilt_of(&attitude);
        let solution = solver.solve(&frame, raw, attitude);
        metrics.observe_stage(Stage::MeasureFit, t0.elapsed().as_secs_f64());
        let fitted = solution.residual_rms_deg.is_some();
        count += 1;
        metrics.record_solution(&solution);
        failures.note(&solution);
        if solution.is_valid() {
            solved += 1;
        }
        let report = HeadingReport {
            frame_index: frame.index,
            capture_time: frame.capture_time,
            outcome: Outcome::Frame(solution),
            latency_s: frame.arrival.elapsed().as_secs_f64(),
            tilt,
        };
        if print {
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            let line = publish::json_out::att_line(&report);
            let _ = writeln!(out, "{}", line.trim_end());
            let _ = out.flush();
        }
        publisher.publish(report);
        // The live view, once the report is out: nothing but two atomic loads unless a viewer
        // asked recently.
        if let Some(tap) = live.as_mut() {
            if let Some(wants) = tap.due() {
                if let Some(view) = solver.sky_view(&frame, fitted, tilt) {
                    let raw = wants
                        .raw
                        .then(|| {
                            frame
                                .raw()
                                .ok()
                                .and_then(|r| publish::live::RawCopy::of(&r))
                        })
                        .flatten();
                    tap.offer(publish::live::Capture {
                        frame_index: frame.index,
                        capture_time: frame.capture_time,
                        view,
                        raw,
                    });
                }
            }
        }
        returns.give_back(frame);
    };
    failures.warn();
    RunSummary {
        end,
        frames: count,
        solved,
    }
}

/// What `record` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSummary {
    /// Why the stream ended.
    pub end: EndReason,
    /// Frames written.
    pub frames: u64,
    /// Attitude samples written.
    pub attitudes: u64,
    /// Frames written without an attitude sample although one was expected (live `$PASHR`
    /// configured, or a replayed `/ins/imu`), for want of samples either side of them.
    pub attitudes_missing: u64,
    /// Heading solutions written.
    pub headings: u64,
    /// Frames the pipeline dropped because writing fell behind.
    pub dropped: u64,
}

/// Records the configured source into an MCAP file at `out`: raw frames, the attitude
/// reference at each frame's capture time (the source's own, or the live `[inputs]` `$PASHR`
/// interpolated to it) on `/ins/imu`, stamped with that time, and, when
/// `solve` is set, the engine's solution of every frame on `/skycompass/heading`. Stops after
/// `max_frames` frames, at the end of the stream, or when `control.stop` is set; the file is
/// finished in every case.
pub fn record(
    cfg: Config,
    out: &Path,
    max_frames: Option<u64>,
    solve: bool,
    control: Arc<Control>,
) -> Result<RecordSummary, DaemonError> {
    use crate::formats::recording::{FrameMeta, RecordingWriter};
    // Refused before anything is opened or created: a file already at `out` is kept.
    if cfg.source.kind == SourceKind::Replay && cfg.source.replay.looping {
        return Err(DaemonError::LoopingReplay);
    }
    let metrics = Arc::new(Metrics::new());
    let inputs = Arc::new(LiveInputs::new());
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(DaemonError::Runtime)?;
    // The live attitude for /ins/imu; the live position, like the attitude, for the headings.
    listen_inputs(&runtime, input_addrs(&cfg), &inputs, &metrics)?;
    // The headings are solved as `run` solves them, with its tilt policy and input checks.
    let mut solver = if solve {
        Some(FrameSolver::new(Engines::build(&cfg)?, inputs.clone()))
    } else {
        None
    };
    // Checked before the file is created.
    let lens = cfg.lens.to_lens()?;
    let mut writer = RecordingWriter::create(out)?;
    writer.set_lens(lens);
    let acquisition = start_source(prepare_source(&cfg)?, &cfg, &metrics)?;
    if !acquisition.metadata.is_empty() {
        writer.write_metadata("skycompass.camera", &acquisition.metadata)?;
    }
    let serial = acquisition
        .metadata
        .iter()
        .find(|(k, _)| k == "serial")
        .map(|(_, v)| v.clone());
    // The source's own attitude, else the live one interpolated to each frame's capture time.
    let tilt_from = TiltFrom::for_recording(&cfg);
    // Where the two policies agree, the attitude found for /ins/imu is the one solved with.
    let solver_tilt_is_recorded = TiltFrom::for_solving(&cfg) == tilt_from;
    let mut summary = RecordSummary {
        end: EndReason::Stopped,
        frames: 0,
        attitudes: 0,
        attitudes_missing: 0,
        headings: 0,
        dropped: 0,
    };
    let result = (|| -> Result<(), DaemonError> {
        loop {
            if control.stop.load(Ordering::SeqCst)
                || max_frames.is_some_and(|m| summary.frames >= m)
            {
                summary.end = EndReason::Stopped;
                return Ok(());
            }
            let mut frame = match acquisition.frames.recv_timeout(Duration::from_millis(250)) {
                Ok(Message::Frame(f)) => f,
                Ok(Message::End(reason)) => {
                    summary.end = reason;
                    return Ok(());
                }
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => return Ok(()),
            };
            let attitude_result = tilt_from.attitude(&frame, &inputs);
            let attitude = match &attitude_result {
                Ok(a) => *a,
                Err(why) => {
                    tracing::debug!(frame = frame.index, "no attitude sample recorded: {why}");
                    summary.attitudes_missing += 1;
                    None
                }
            };
            if let Some(a) = attitude {
                writer.write_imu(frame.capture_time, a.heading_deg, a.pitch_deg, a.roll_deg)?;
                summary.attitudes += 1;
            }
            // Lend the pixel buffer to the writer without copying it.
            let image = crate::pixel::RawImage {
                width: frame.width,
                height: frame.height,
                format: frame.format,
                data: frame.take_bytes(),
            };
            let readout = frame.geometry.map(|g| g.readout);
            let meta = FrameMeta {
                exposure_us: frame.exposure_us,
                gain_db: frame.gain_db,
                device_timestamp_ns: frame.device_timestamp_ns,
                camera_serial: serial.clone(),
                frame_id: frame.device_frame_id,
                reverse_x: readout.is_some_and(|r| r.reverse_x),
                reverse_y: readout.is_some_and(|r| r.reverse_y),
                sensor_width: readout.map(|r| r.sensor_width),
                sensor_height: readout.map(|r| r.sensor_height),
                offset_x: readout.map(|r| r.offset_x),
                offset_y: readout.map(|r| r.offset_y),
                device_temperature_c: frame.device_temperature_c,
            };
            let written = writer.write_frame(frame.capture_time, &image, &meta);
            if let Some(solver) = solver.as_mut() {
                let tilt = if solver_tilt_is_recorded {
                    attitude_result.clone()
                } else {
                    solver.attitude(&frame)
                };
                let raw = image.as_frame().map_err(|e| e.to_string());
                let solution = solver.solve(&frame, raw, tilt);
                writer.write_heading(frame.capture_time, &solution)?;
                summary.headings += 1;
            }
            frame.data = image.data;
            acquisition.returns.give_back(frame);
            written?;
            summary.frames += 1;
        }
    })();
    acquisition.join();
    let stats = writer.finish();
    summary.dropped = metrics.frames_dropped();
    result?;
    stats?;
    Ok(summary)
}

#[cfg(test)]
mod tests;
