//! `skycompass evaluate`: the paper's Tables II–IV for a recording or a folder of frames with
//! reference headings, as text, as JSON, and as pictures (heading error against frame; measured
//! AOP beside model AOP and residual).

use super::dataset::{check_stop, progress_bar, stop_flag, write_atomically, Dataset, DatasetArgs};
use super::{parse_floats, usage, Floats};
use anyhow::Context;
use clap::Args;
use skycompass::calibration::Calibration;
use skycompass::evaluate::{Evaluator, EvaluatorConfig};
use skycompass::figures::{aop, heading};
use skycompass::geometry::angles::heading_diff_deg;
use skycompass::sky::ModelKind;
use std::path::PathBuf;

/// Options of `skycompass evaluate`.
#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// The input.
    #[command(flatten)]
    data: DatasetArgs,
    /// Output directory: evaluation.json, tables.txt, heading_error.png/.svg,
    /// aop_frame_N.png/.svg.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// A calibration to compare (Table IV), as LABEL=FILE.npy or FILE.npy; repeatable.
    #[arg(long, value_name = "[LABEL=]FILE")]
    calibration: Vec<String>,
    /// FOVs of Table III, degrees.
    #[arg(long, value_name = "LIST", default_value = "51.8,69.1,88", value_parser = parse_floats)]
    fovs: Floats,
    /// Frames pictured as measured | model | residual AOP (default: the frames nearest the
    /// reference headings 0°, 90°, 180°, 270°).
    #[arg(long, value_name = "LIST", value_parser = parse_floats)]
    figure_frames: Option<Floats>,
}

/// Runs `skycompass evaluate`.
pub fn run(args: EvaluateArgs) -> anyhow::Result<()> {
    let stop = stop_flag()?;
    let data = Dataset::open(&args.data)?;
    let engine = data.engine_config()?;
    let mut calibrations = Vec::new();
    for spec in &args.calibration {
        let (label, path) = match spec.split_once('=') {
            Some((l, p)) => (l.to_string(), PathBuf::from(p)),
            None => {
                let p = PathBuf::from(spec);
                let l = p
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| spec.clone());
                (l, p)
            }
        };
        let cal = Calibration::load(&path).map_err(|e| usage(e.to_string()))?;
        cal.check_sensor(
            &path.display().to_string(),
            data.config.sensor.width,
            data.config.sensor.height,
        )
        .map_err(|e| usage(e.to_string()))?;
        calibrations.push((label, cal));
    }
    if data.relative.is_some() {
        return run_relative(&args, &data, &engine, &calibrations, &stop);
    }
    if let Some(f) = args.fovs.0.iter().find(|f| !(**f > 0.0 && **f < 180.0)) {
        return Err(usage(format!("--fovs: {f} is not in (0, 180) degrees")));
    }
    let figure_frames: Vec<usize> = match &args.figure_frames {
        Some(Floats(v)) => {
            let n = data.references.len();
            if let Some(bad) = v
                .iter()
                .find(|x| !(x.fract() == 0.0 && **x >= 0.0 && **x < n as f64))
            {
                return Err(usage(format!(
                    "--figure-frames: {bad} is not a frame index of the {n} frames (0 to {})",
                    n.saturating_sub(1)
                )));
            }
            v.iter().map(|x| *x as usize).collect()
        }
        None => [0.0, 90.0, 180.0, 270.0]
            .iter()
            .filter_map(|target| {
                data.references
                    .iter()
                    .enumerate()
                    .min_by(|a, b| {
                        heading_diff_deg(a.1.heading_deg, *target)
                            .abs()
                            .total_cmp(&heading_diff_deg(b.1.heading_deg, *target).abs())
                    })
                    .map(|(i, _)| i)
            })
            .collect(),
    };
    let cfg = EvaluatorConfig {
        engine,
        fovs: args.fovs.0.clone(),
        models: ModelKind::ALL.to_vec(),
        calibrations,
        figure_frames,
    };
    let mut ev = Evaluator::new(cfg).map_err(|e| usage(e.to_string()))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output directory {}", args.out.display()))?;
    let pb = progress_bar(data.len() as u64, "frames");
    data.for_each(|_, img, r| {
        check_stop(&stop)?;
        let frame = img.as_frame().map_err(|e| usage(e.to_string()))?;
        ev.add_frame(&frame, r);
        pb.inc(1);
        Ok(())
    })?;
    pb.finish_and_clear();
    let mut evaluation = ev.finish();
    for fig in &mut evaluation.figures {
        fig.time = data
            .times
            .get(fig.frame)
            .map(|t| t.format("%Y-%m-%d %H:%M:%S%.3f UTC").to_string());
    }

    let text = format!("{}\n\n{}", data.describe(), evaluation.to_text());
    print!("{text}");
    let mut json = serde_json::to_value(&evaluation).context("serializing the evaluation")?;
    if let Some(m) = json.as_object_mut() {
        m.insert("input".into(), data.summary_json());
    }
    let json = serde_json::to_string_pretty(&json).context("serializing the evaluation")?;
    let write_text = |name: &str, body: String| -> anyhow::Result<()> {
        let path = args.out.join(name);
        write_atomically(&path, |tmp| {
            std::fs::write(tmp, body).with_context(|| format!("writing {}", tmp.display()))
        })
    };
    write_text("evaluation.json", json + "\n")?;
    write_text("tables.txt", text)?;
    let figures = super::figures::FigureWriter::new(&args.out);
    // Heading error against frame and sun bearing at the configured FOV, every model, with and
    // without calibration.
    let series: Vec<heading::Series<'_>> = evaluation
        .series
        .iter()
        .filter(|s| (s.fov_deg - evaluation.fov_deg).abs() < 1e-9)
        .map(|s| heading::Series {
            label: match &s.calibration {
                Some(c) => format!("{}, calibration {c}", s.model.name()),
                None => format!("{}, uncalibrated", s.model.name()),
            },
            errors: &s.errors,
            sigma: &s.sigma_deg,
            mean_deg: s.mean_deg,
            std_deg: s.std_deg,
            rms_deg: s.rms_deg,
        })
        .collect();
    let fig = heading::HeadingErrorFigure {
        title: format!(
            "Heading error (measured − reference) over {} frames, FOV {}°",
            evaluation.frames, evaluation.fov_deg
        ),
        series,
        sun_bearing_deg: &evaluation.sun_bearing_deg,
        clip_deg: 30.0,
    };
    figures.write("heading_error", &fig.render()?)?;
    for fig in &evaluation.figures {
        figures.write(
            &format!("aop_frame_{}", fig.frame),
            &aop::AopPicture::new(fig)?.render()?,
        )?;
    }
    eprintln!(
        "wrote evaluation.json, tables.txt, heading_error.png/.svg and {} AOP figures (aop_frame_N.png/.svg) to {}",
        evaluation.figures.len(),
        args.out.display()
    );
    Ok(())
}

/// `evaluate --relative`: the relative-rotation error of every frame, uncalibrated and with
/// each calibration, as text (`tables.txt`) and JSON (`evaluation.json`).
fn run_relative(
    args: &EvaluateArgs,
    data: &Dataset,
    engine: &skycompass::engine::EngineConfig,
    calibrations: &[(String, Calibration)],
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output directory {}", args.out.display()))?;
    let series = super::relative::evaluate_frames(data, engine, calibrations, |_| true, stop)?;
    let mut text = format!(
        "{}\n\nrelative rotation error (solved without time or place, FOV {}°, each frame cold):\n",
        data.describe(),
        engine.fov_deg
    );
    for line in super::relative::series_lines(&series) {
        text.push_str(&format!("  {line}\n"));
    }
    print!("{text}");
    let json = serde_json::json!({
        "relative": true,
        "fov_deg": engine.fov_deg,
        "rotations_deg": data.references.iter().map(|r| r.heading_deg).collect::<Vec<_>>(),
        "series": series,
        "input": data.summary_json(),
    });
    let json = serde_json::to_string_pretty(&json).context("serializing the evaluation")?;
    for (name, body) in [("evaluation.json", json + "\n"), ("tables.txt", text)] {
        let path = args.out.join(name);
        write_atomically(&path, |tmp| {
            std::fs::write(tmp, body).with_context(|| format!("writing {}", tmp.display()))
        })?;
    }
    eprintln!(
        "wrote evaluation.json and tables.txt to {}",
        args.out.display()
    );
    Ok(())
}
