//! The tables of the paper's Sec. IV for a sequence of frames with reference headings.

use super::{heading_error_mean, heading_error_rms, heading_error_std};
use crate::calibration::fit::{analyse_frame, CalibrateConfig, FrameAnalysis, FrameReference};
use crate::calibration::Calibration;
use crate::engine::{Engine, EngineConfig, EngineError, FrameContext};
use crate::figures::sky::{OverlayGeometry, Overlays};
use crate::geometry::angles::heading_diff_deg;
use crate::geometry::coordinates::levelling_rotation;
use crate::measure::UnitGeometry;
use crate::pixel::RawFrame;
use crate::sky::neutral_points;
use crate::sky::ModelKind;
use serde::Serialize;
use std::fmt::Write as _;

/// The FOVs of the paper's Table III, degrees.
pub const PAPER_FOVS: [f64; 3] = [51.8, 69.1, 88.0];

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvaluatorConfig {
    /// Sensor, lens, layout, filters and solver settings (its FOV is the calibrated FOV of
    /// Table IV and the FOV of Tables II and the AOP figures).
    pub engine: EngineConfig,
    /// FOVs of Table III, degrees.
    pub fovs: Vec<f64>,
    /// Models compared.
    pub models: Vec<ModelKind>,
    /// Calibrations of Table IV, with their labels.
    pub calibrations: Vec<(String, Calibration)>,
    /// Frames (indices) whose measured AOP (corrected with the first calibration, if any) and
    /// model AOP are kept for pictures.
    pub figure_frames: Vec<usize>,
}

/// One heading series: one model, FOV and calibration over every frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeadingSeries {
    /// Model of the heading solve.
    pub model: ModelKind,
    /// FOV, degrees.
    pub fov_deg: f64,
    /// Label of the calibration, None: uncalibrated.
    pub calibration: Option<String>,
    /// Heading error per frame (measured − reference), degrees; None: no heading.
    pub errors: Vec<Option<f64>>,
    /// The solver's 1-σ heading uncertainty per frame, degrees; None: not reported.
    pub sigma_deg: Vec<Option<f64>>,
    /// STD of eq. (27), degrees.
    pub std_deg: Option<f64>,
    /// Mean error, degrees (what the STD removes).
    pub mean_deg: Option<f64>,
    /// RMS error, degrees.
    pub rms_deg: Option<f64>,
    /// Frames without a heading.
    pub failed: usize,
    /// Frames without a heading by reason (the labels of `skycompass_frames_failed_total`).
    pub failed_reasons: std::collections::BTreeMap<String, usize>,
}

/// Measured and model AOP of one frame over the unit grid (Fig. 6).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AopFigure {
    /// Index of the frame.
    pub frame: usize,
    /// Label of the calibration applied to the measured AOP (the first one given), None:
    /// uncalibrated.
    pub calibration: Option<String>,
    /// Capture time of the frame, as the caller names it (None: not known here).
    pub time: Option<String>,
    /// Reference heading, degrees.
    pub heading_deg: f64,
    /// Heading measured with the model and calibration of the figure at its FOV, degrees.
    pub measured_heading_deg: Option<f64>,
    /// Its error (measured − reference), degrees.
    pub heading_error_deg: Option<f64>,
    /// FOV of the figure, degrees.
    pub fov_deg: f64,
    /// Model.
    pub model: ModelKind,
    /// Grid width (units).
    pub width: usize,
    /// Grid height (units).
    pub height: usize,
    /// Measured AOP per grid cell (camera ζ-plane, degrees in (−90, 90]; NaN: none).
    #[serde(skip)]
    pub measured: Vec<f32>,
    /// Model AOP per grid cell.
    #[serde(skip)]
    pub modelled: Vec<f32>,
    /// The sky's geometry over the grid (FOV circle, solar meridian, sun, neutral points).
    #[serde(skip)]
    pub overlays: Overlays,
}

/// Table II row: similarity coefficient of a model (eq. 28): the fraction of units within 10° of
/// the model with the sun at its reference position and the atmosphere fitted per frame, over
/// the uncorrected units of DOP ≥ 0.15 (an even subsample of at most 8,000 per frame).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimilarityRow {
    /// Model.
    pub model: ModelKind,
    /// Mean over frames.
    pub mean: f64,
    /// Per frame.
    pub per_frame: Vec<f64>,
}

/// The evaluation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Frames evaluated.
    pub frames: usize,
    /// FOV of Tables II and IV, degrees.
    pub fov_deg: f64,
    /// Table II.
    pub similarity: Vec<SimilarityRow>,
    /// Tables III and IV: every series.
    pub series: Vec<HeadingSeries>,
    /// The sun's reference azimuth relative to the vehicle (clockwise from forward) per frame,
    /// degrees in [0, 360).
    pub sun_bearing_deg: Vec<f64>,
    /// Fig. 6 data.
    pub figures: Vec<AopFigure>,
}

impl Evaluation {
    /// The STD of the series of `model` at `fov` with calibration `label`.
    pub fn std_of(&self, model: ModelKind, fov: f64, label: Option<&str>) -> Option<f64> {
        self.series
            .iter()
            .find(|s| {
                s.model == model
                    && (s.fov_deg - fov).abs() < 1e-9
                    && s.calibration.as_deref() == label
            })
            .and_then(|s| s.std_deg)
    }

    /// The tables as readable text.
    pub fn to_text(&self) -> String {
        let mut t = String::new();
        let fmt = |v: Option<f64>| v.map_or_else(|| "—".to_string(), |v| format!("{v:.4}"));
        let _ = writeln!(
            t,
            "Table II — similarity coefficient (eq. 28), FOV {}°, {} frames",
            self.fov_deg, self.frames
        );
        for r in &self.similarity {
            let _ = writeln!(t, "  {:<16} {:>7.2} %", r.model.name(), 100.0 * r.mean);
        }
        let mut fovs: Vec<f64> = Vec::new();
        for s in self.series.iter().filter(|s| s.calibration.is_none()) {
            if !fovs.iter().any(|f| (f - s.fov_deg).abs() < 1e-9) {
                fovs.push(s.fov_deg);
            }
        }
        let _ = writeln!(
            t,
            "\nTable III — heading error STD (eq. 27), degrees, uncalibrated"
        );
        let _ = write!(t, "  {:<16}", "model");
        for f in &fovs {
            let _ = write!(t, " {:>12}", format!("FOV {f}°"));
        }
        let _ = writeln!(t);
        for m in self.models() {
            let _ = write!(t, "  {:<16}", m.name());
            for f in &fovs {
                let _ = write!(t, " {:>12}", fmt(self.std_of(m, *f, None)));
            }
            let _ = writeln!(t);
        }
        let labels: Vec<String> = {
            let mut l: Vec<String> = Vec::new();
            for s in &self.series {
                if let Some(c) = &s.calibration {
                    if !l.contains(c) {
                        l.push(c.clone());
                    }
                }
            }
            l
        };
        if !labels.is_empty() {
            let _ = writeln!(
                t,
                "\nTable IV — heading error STD (eq. 27) before and after calibration, FOV {}°, degrees",
                self.fov_deg
            );
            let _ = write!(t, "  {:<16} {:>12}", "model", "before");
            for l in &labels {
                let _ = write!(t, " {:>16}", l);
            }
            let _ = writeln!(t);
            for m in self.models() {
                let _ = write!(
                    t,
                    "  {:<16} {:>12}",
                    m.name(),
                    fmt(self.std_of(m, self.fov_deg, None))
                );
                for l in &labels {
                    let _ = write!(t, " {:>16}", fmt(self.std_of(m, self.fov_deg, Some(l))));
                }
                let _ = writeln!(t);
            }
        }
        let _ = writeln!(
            t,
            "\nHeading error mean, RMS and STD (eq. 27, about the mean), degrees"
        );
        let _ = writeln!(
            t,
            "  {:<16} {:>9} {:<16} {:>10} {:>10} {:>10}",
            "model", "FOV", "calibration", "mean", "RMS", "STD"
        );
        for s in &self.series {
            let _ = writeln!(
                t,
                "  {:<16} {:>9} {:<16} {:>10} {:>10} {:>10}",
                s.model.name(),
                format!("{}°", s.fov_deg),
                s.calibration.as_deref().unwrap_or("none"),
                fmt(s.mean_deg),
                fmt(s.rms_deg),
                fmt(s.std_deg)
            );
        }
        let failed: usize = self.series.iter().map(|s| s.failed).sum();
        if failed > 0 {
            let mut reasons = std::collections::BTreeMap::<&str, usize>::new();
            for s in &self.series {
                for (r, n) in &s.failed_reasons {
                    *reasons.entry(r.as_str()).or_insert(0) += n;
                }
            }
            let mut reasons: Vec<(&str, usize)> = reasons.into_iter().collect();
            reasons.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
            let why = reasons
                .iter()
                .map(|(r, n)| format!("{r}: {n}"))
                .collect::<Vec<_>>()
                .join(", ");
            let _ = writeln!(
                t,
                "\n({failed} frame solutions without a heading are left out of these figures: {why})"
            );
            if reasons.iter().any(|(r, _)| *r == "residual_too_large") {
                let _ = writeln!(
                    t,
                    "(residual_too_large: the fit's RMS residual exceeded quality.max_residual_deg; \
                     an uncalibrated sensor often does)"
                );
            }
        }
        t
    }

    fn models(&self) -> Vec<ModelKind> {
        let mut m: Vec<ModelKind> = Vec::new();
        for s in &self.series {
            if !m.contains(&s.model) {
                m.push(s.model);
            }
        }
        m
    }
}

struct Run {
    engine: Engine,
    series: HeadingSeries,
}

/// Runs the evaluation frame by frame.
pub struct Evaluator {
    cfg: EvaluatorConfig,
    runs: Vec<Run>,
    geom: UnitGeometry,
    /// The geometry of the pictures: corrected with the first calibration, if any.
    figure_geom: UnitGeometry,
    analysis_cfg: CalibrateConfig,
    work: FrameAnalysis,
    similarity: Vec<SimilarityRow>,
    figures: Vec<AopFigure>,
    sun_bearing_deg: Vec<f64>,
    frames: usize,
}

impl Evaluator {
    /// Builds the engines: one per model and FOV uncalibrated, one per model and calibration
    /// at the configured FOV.
    pub fn new(cfg: EvaluatorConfig) -> Result<Self, EngineError> {
        let mut runs = Vec::new();
        let base = &cfg.engine;
        let mut fovs = cfg.fovs.clone();
        if !fovs.iter().any(|f| (f - base.fov_deg).abs() < 1e-9) {
            fovs.push(base.fov_deg);
        }
        let series = |model, fov_deg, calibration: Option<String>| HeadingSeries {
            model,
            fov_deg,
            calibration,
            errors: Vec::new(),
            sigma_deg: Vec::new(),
            std_deg: None,
            mean_deg: None,
            rms_deg: None,
            failed: 0,
            failed_reasons: Default::default(),
        };
        for &model in &cfg.models {
            for &fov in &fovs {
                let mut e = base.clone();
                e.fov_deg = fov;
                e.solver.model = model;
                runs.push(Run {
                    engine: Engine::new(e, None)?,
                    series: series(model, fov, None),
                });
            }
            for (label, cal) in &cfg.calibrations {
                let mut e = base.clone();
                e.solver.model = model;
                runs.push(Run {
                    engine: Engine::new(e, Some(cal))?,
                    series: series(model, base.fov_deg, Some(label.clone())),
                });
            }
        }
        let geom = base.sensor.units(base.fov_deg, None)?;
        let figure_geom = base
            .sensor
            .units(base.fov_deg, cfg.calibrations.first().map(|(_, c)| c))?;
        let analysis_cfg = CalibrateConfig::from_engine(base, ModelKind::ImprovedBerry);
        let similarity = cfg
            .models
            .iter()
            .map(|&model| SimilarityRow {
                model,
                mean: 0.0,
                per_frame: Vec::new(),
            })
            .collect();
        Ok(Self {
            cfg,
            runs,
            geom,
            figure_geom,
            analysis_cfg,
            work: FrameAnalysis::default(),
            similarity,
            figures: Vec::new(),
            sun_bearing_deg: Vec::new(),
            frames: 0,
        })
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Solves one frame with every engine and measures the models' similarity. The frame must
    /// have the configured size (checked by the engines: a mismatch is a failed solution).
    pub fn add_frame(&mut self, frame: &RawFrame<'_>, reference: &FrameReference) {
        let index = self.frames;
        let ctx = FrameContext {
            sun: Some(reference.sun),
            tilt: (!reference.tilt.is_level()).then_some(reference.tilt),
            ..FrameContext::default()
        };
        for run in &mut self.runs {
            let sol = run.engine.process(frame, &ctx);
            let err = sol
                .heading_deg
                .map(|h| heading_diff_deg(h, reference.heading_deg));
            if err.is_none() {
                run.series.failed += 1;
                let reason = sol.error.as_ref().map_or("sun_position", |e| {
                    crate::service::metrics::FailReason::of(e).label()
                });
                *run.series.failed_reasons.entry(reason.into()).or_insert(0) += 1;
            }
            run.series.errors.push(err);
            run.series
                .sigma_deg
                .push(sol.heading_std_deg.filter(|_| err.is_some()));
        }
        self.sun_bearing_deg
            .push((reference.sun.azimuth_deg - reference.heading_deg).rem_euclid(360.0));
        let size_ok = frame.width() == self.cfg.engine.sensor.width
            && frame.height() == self.cfg.engine.sensor.height;
        for k in 0..self.similarity.len() {
            let model = self.similarity[k].model;
            let s = if size_ok {
                analyse_frame(
                    frame,
                    &self.geom,
                    &self.analysis_cfg,
                    reference,
                    model,
                    &mut self.work,
                );
                self.work.atmos.map_or(0.0, |a| a.similarity)
            } else {
                0.0
            };
            self.similarity[k].per_frame.push(s);
            if size_ok
                && model == ModelKind::ImprovedBerry
                && self.cfg.figure_frames.contains(&index)
            {
                analyse_frame(
                    frame,
                    &self.figure_geom,
                    &self.analysis_cfg,
                    reference,
                    model,
                    &mut self.work,
                );
                let fig = self.figure(index, reference, model);
                self.figures.push(fig);
            }
        }
        self.frames += 1;
    }

    fn figure(&self, frame: usize, reference: &FrameReference, model: ModelKind) -> AopFigure {
        let g = &self.figure_geom;
        let (r0, r1) = (
            g.rows.iter().min().copied().unwrap_or(0),
            g.rows.iter().max().copied().unwrap_or(0),
        );
        let (c0, c1) = (
            g.cols.iter().min().copied().unwrap_or(0),
            g.cols.iter().max().copied().unwrap_or(0),
        );
        let (w, h) = ((c1 - c0 + 1) as usize, (r1 - r0 + 1) as usize);
        let mut measured = vec![f32::NAN; w * h];
        let mut modelled = vec![f32::NAN; w * h];
        let calibration = self.cfg.calibrations.first().map(|(l, _)| l.clone());
        for i in 0..g.len() {
            let cell = (g.rows[i] - r0) as usize * w + (g.cols[i] - c0) as usize;
            if self.work.valid[i] {
                measured[cell] = (0.5 * self.work.measured[i].arg()).to_degrees() as f32;
            }
            let m = self.work.model[i];
            if m.norm_sqr() > 0.0 {
                modelled[cell] = (0.5 * m.arg()).to_degrees() as f32;
            }
        }
        let mount = self.analysis_cfg.sensor.mount_yaw_offset_deg;
        let sun = reference.sun_levelled(mount);
        let neutral_zetas = self
            .work
            .atmos
            .filter(|_| model.has_neutral_points())
            .map(|a| neutral_points(&sun, &model.effective(a.atmos)).zetas(sun.chi));
        let overlays = Overlays::compute(&OverlayGeometry {
            lens: &self.cfg.engine.sensor.lens,
            fov_deg: self.cfg.engine.fov_deg,
            origin: (r0, c0),
            sun,
            camera_from_level: (!reference.tilt.is_level())
                .then(|| levelling_rotation(mount, reference.tilt).transpose()),
            neutral_zetas,
        });
        AopFigure {
            frame,
            time: None,
            calibration,
            heading_deg: reference.heading_deg,
            measured_heading_deg: None,
            heading_error_deg: None,
            fov_deg: self.cfg.engine.fov_deg,
            model,
            width: w,
            height: h,
            measured,
            modelled,
            overlays,
        }
    }

    /// The tables.
    pub fn finish(self) -> Evaluation {
        let mut series: Vec<HeadingSeries> = self.runs.into_iter().map(|r| r.series).collect();
        for s in &mut series {
            s.std_deg = heading_error_std(&s.errors);
            s.mean_deg = heading_error_mean(&s.errors);
            s.rms_deg = heading_error_rms(&s.errors);
        }
        let mut figures = self.figures;
        for f in &mut figures {
            let run = series.iter().find(|s| {
                s.model == f.model
                    && (s.fov_deg - f.fov_deg).abs() < 1e-9
                    && s.calibration == f.calibration
            });
            f.heading_error_deg = run.and_then(|s| s.errors.get(f.frame).copied().flatten());
            f.measured_heading_deg = f
                .heading_error_deg
                .map(|e| (f.heading_deg + e).rem_euclid(360.0));
        }
        let mut similarity = self.similarity;
        for r in &mut similarity {
            r.mean = if r.per_frame.is_empty() {
                0.0
            } else {
                r.per_frame.iter().sum::<f64>() / r.per_frame.len() as f64
            };
        }
        Evaluation {
            frames: self.frames,
            fov_deg: self.cfg.engine.fov_deg,
            similarity,
            series,
            sun_bearing_deg: self.sun_bearing_deg,
            figures,
        }
    }
}
