//! `skycompass solve`: frames in, one JSON line per frame out.

use super::{
    parse_alt, parse_finite, parse_floats, parse_lat, parse_lon, parse_model, parse_time, usage,
    Floats, FramesFailed,
};
use anyhow::Context;
use chrono::{DateTime, SecondsFormat, Utc};
use clap::Args;
use serde::Serialize;
use serde_json::{Map, Value};
use skycompass::config::{Config, LensSection};
use skycompass::engine::{Engine, FrameContext, HeadingSolution, SolveFailure};
use skycompass::formats::frame_file::{load_frame, load_frame_with, FrameFileError, LoadOptions};
use skycompass::geometry::coordinates::Tilt;
use skycompass::geometry::sun::Position;
use skycompass::optics::Lens;
use skycompass::sky::ModelKind;
use std::io::Write;
use std::path::PathBuf;

/// Options of `skycompass solve`.
#[derive(Debug, Args)]
pub struct SolveArgs {
    /// Raw mosaic frames (8- or 16-bit grayscale PGM, PNG or TIFF), solved in order; the fit
    /// of one frame starts the next.
    #[arg(value_name = "FRAME", required = true)]
    frames: Vec<PathBuf>,
    /// Configuration file (TOML); without it the bundled defaults are used.
    #[arg(long, value_name = "PATH")]
    config: Option<PathBuf>,
    /// Capture time of the frames (RFC 3339, e.g. 2026-06-21T09:00:00Z). With a location it
    /// gives the sun's position and so the true heading.
    #[arg(long, value_name = "RFC3339", value_parser = parse_time)]
    time: Option<DateTime<Utc>>,
    /// Latitude, degrees north (overrides [location]).
    #[arg(long, value_name = "DEG", requires = "lon", value_parser = parse_lat, allow_negative_numbers = true)]
    lat: Option<f64>,
    /// Longitude, degrees east (overrides [location]).
    #[arg(long, value_name = "DEG", requires = "lat", value_parser = parse_lon, allow_negative_numbers = true)]
    lon: Option<f64>,
    /// Height above sea level, metres (default 0, or [location] alt).
    #[arg(long, value_name = "M", value_parser = parse_alt, allow_negative_numbers = true)]
    alt: Option<f64>,
    /// Full field-of-view angle used, degrees (overrides optics.fov_deg).
    #[arg(long, value_name = "DEG", value_parser = parse_finite)]
    fov: Option<f64>,
    /// Fitted sky model: improved-berry, berry or rayleigh (overrides solver.model).
    #[arg(long, value_parser = parse_model)]
    model: Option<ModelKind>,
    /// OpenCV pinhole lens fx,fy,cx,cy[,k1,k2,p1,p2,k3] in raw pixels (overrides [lens]).
    #[arg(long, value_name = "LIST", value_parser = parse_floats, allow_hyphen_values = true,
          conflicts_with_all = ["fisheye", "equidistant"])]
    pinhole: Option<Floats>,
    /// OpenCV fisheye lens fx,fy,cx,cy,k1,k2,k3,k4 in raw pixels (overrides [lens]).
    #[arg(long, value_name = "LIST", value_parser = parse_floats, allow_hyphen_values = true,
          conflicts_with = "equidistant")]
    fisheye: Option<Floats>,
    /// Equidistant lens f,cx,cy in raw pixels (overrides [lens]).
    #[arg(long, value_name = "LIST", value_parser = parse_floats, allow_hyphen_values = true)]
    equidistant: Option<Floats>,
    /// Significant bits of the frames (8, 12 or 16); 12 for 16-bit PNG/TIFF holding 12-bit
    /// data. Default: sensor.pixel_format, else the file's sample size.
    #[arg(long, value_name = "BITS", value_parser = clap::builder::PossibleValuesParser::new(["8", "12", "16"]))]
    bit_depth: Option<String>,
    /// Roll of the vehicle, degrees (positive right side down).
    #[arg(long, value_name = "DEG", value_parser = parse_finite, allow_negative_numbers = true)]
    roll: Option<f64>,
    /// Pitch of the vehicle, degrees (positive nose up).
    #[arg(long, value_name = "DEG", value_parser = parse_finite, allow_negative_numbers = true)]
    pitch: Option<f64>,
    /// Per-unit calibration file (.npy; overrides calibration.file).
    #[arg(long, value_name = "PATH")]
    calibration: Option<PathBuf>,
    /// Sensor size WxH in raw pixels (overrides [sensor] width and height). Without it, a lens
    /// given here or in the configuration with no sensor size takes the first frame's size.
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    sensor: Option<(u32, u32)>,
}

/// Parses `WxH` (e.g. 1280x720).
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("{s:?} is not a sensor size WxH such as 1280x720");
    let (w, h) = s.split_once(['x', 'X', '×']).ok_or_else(bad)?;
    Ok((
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    ))
}

/// One output line.
#[derive(Serialize)]
struct Line<'a> {
    file: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    time: Option<&'a str>,
    #[serde(flatten)]
    solution: Map<String, Value>,
    /// Human-readable reason when there is no solution.
    error: Option<String>,
    /// The structured reason.
    #[serde(skip_serializing_if = "Option::is_none")]
    failure: Option<Value>,
}

fn lens_from(name: &str, v: &[f64]) -> anyhow::Result<Lens> {
    let lens = match (name, v.len()) {
        ("equidistant", 3) => Lens::Equidistant {
            f: v[0],
            cx: v[1],
            cy: v[2],
        },
        ("fisheye", 8) => Lens::Fisheye {
            fx: v[0],
            fy: v[1],
            cx: v[2],
            cy: v[3],
            k: [v[4], v[5], v[6], v[7]],
        },
        ("pinhole", 4 | 9) => {
            let d = |i: usize| v.get(i).copied().unwrap_or(0.0);
            Lens::Pinhole {
                fx: v[0],
                fy: v[1],
                cx: v[2],
                cy: v[3],
                k1: d(4),
                k2: d(5),
                p1: d(6),
                p2: d(7),
                k3: d(8),
            }
        }
        _ => {
            let want = match name {
                "equidistant" => "3 values f,cx,cy",
                "fisheye" => "8 values fx,fy,cx,cy,k1,k2,k3,k4",
                _ => "4 values fx,fy,cx,cy or 9 values fx,fy,cx,cy,k1,k2,p1,p2,k3",
            };
            return Err(usage(format!(
                "--{name}: expected {want}, got {} values",
                v.len()
            )));
        }
    };
    Ok(lens)
}

/// Which sections the configuration file itself sets.
#[derive(Debug, Default)]
struct FileSets {
    sensor_size: bool,
    lens: bool,
}

fn file_sets(path: &std::path::Path) -> FileSets {
    let table: toml::Table = std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or_default();
    let sensor = table.get("sensor").and_then(|v| v.as_table());
    FileSets {
        sensor_size: sensor.is_some_and(|t| t.contains_key("width") || t.contains_key("height")),
        lens: table.contains_key("lens"),
    }
}

/// The configuration with every command-line override applied, then validated once. With a
/// lens (given here or in the file) and no sensor size, the size is the first frame's.
fn configure(args: &SolveArgs) -> anyhow::Result<Config> {
    let (mut cfg, sets) = match &args.config {
        Some(path) => (
            Config::load_unvalidated(path).map_err(|e| usage(e.to_string()))?,
            file_sets(path),
        ),
        None => (
            Config::bundled().map_err(|e| usage(e.to_string()))?,
            FileSets::default(),
        ),
    };
    if let Some(fov) = args.fov {
        cfg.optics.fov_deg = fov;
    }
    if let Some(model) = args.model {
        cfg.solver.model = model;
    }
    let lens = [
        ("pinhole", &args.pinhole),
        ("fisheye", &args.fisheye),
        ("equidistant", &args.equidistant),
    ]
    .into_iter()
    .find_map(|(name, v)| v.as_ref().map(|v| (name, v)));
    if let Some((name, Floats(v))) = lens {
        cfg.lens = LensSection::from_lens(&lens_from(name, v)?);
    }
    if let Some(path) = &args.calibration {
        cfg.calibration.file = Some(path.clone());
    }
    if let Some((w, h)) = args.sensor {
        cfg.sensor.width = w;
        cfg.sensor.height = h;
    } else if (lens.is_some() || sets.lens) && !sets.sensor_size {
        if let Some(first) = args.frames.first() {
            if let Ok(img) = load_frame(first, None) {
                if (img.width, img.height) != (cfg.sensor.width, cfg.sensor.height) {
                    eprintln!(
                        "skycompass: sensor {}x{} taken from {} (--sensor WxH sets it)",
                        img.width,
                        img.height,
                        first.display()
                    );
                }
                cfg.sensor.width = img.width;
                cfg.sensor.height = img.height;
            }
        }
    }
    cfg.validate()
        .map_err(|e| usage(format!("configuration with the command-line options: {e}")))?;
    Ok(cfg)
}

/// Runs `skycompass solve`.
pub fn run(args: SolveArgs) -> anyhow::Result<()> {
    let cfg = configure(&args)?;
    let position = match (args.lat, args.lon) {
        (Some(lat), Some(lon)) => Some(Position {
            lat,
            lon,
            alt: args.alt.unwrap_or(0.0),
        }),
        _ => cfg.position().map(|mut p| {
            if let Some(alt) = args.alt {
                p.alt = alt;
            }
            p
        }),
    };
    if args.time.is_some() && position.is_none() {
        return Err(usage(
            "--time needs a location to compute the sun's position: give --lat and --lon, or set \
             [location] lat and lon in the configuration",
        ));
    }
    if args.time.is_none() {
        eprintln!(
            "skycompass: no --time: heading_deg needs the capture time and a place (--time, and \
             --lat/--lon or [location]); sun_bearing_deg is given without them"
        );
    }
    let tilt = (args.roll.is_some() || args.pitch.is_some()).then(|| Tilt {
        roll_deg: args.roll.unwrap_or(0.0),
        pitch_deg: args.pitch.unwrap_or(0.0),
    });
    let (bits, bits_from) = match &args.bit_depth {
        Some(b) => (
            Some(b.parse::<u32>().context("--bit-depth")?),
            "--bit-depth".to_owned(),
        ),
        None => {
            let format = cfg.sensor.pixel_format;
            let from = format
                .map(|n| format!("[sensor] pixel_format = \"{n}\""))
                .unwrap_or_default();
            (format.map(|f| f.format.bits()), from)
        }
    };
    let mut engine_cfg = cfg.engine_config().map_err(|e| usage(e.to_string()))?;
    // Offline no frame waits for another: every frame without a track is searched cold.
    engine_cfg.tracking.cold_search_interval_frames = 1;
    let calibration = cfg.load_calibration().map_err(|e| usage(e.to_string()))?;
    let (width, height) = (engine_cfg.sensor.width, engine_cfg.sensor.height);
    let mut engine = Engine::new(engine_cfg, calibration.as_ref()).map_err(|e| {
        usage(format!(
            "the configured sensor, lens and field of view: {e}"
        ))
    })?;
    tracing::info!(
        units = engine.units_in_fov(),
        width,
        height,
        calibrated = calibration.is_some(),
        "engine ready"
    );

    let ctx = FrameContext {
        time: args.time,
        position,
        tilt,
        sun: None,
    };
    let time = args
        .time
        .map(|t| t.to_rfc3339_opts(SecondsFormat::Secs, true));
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut failed = 0;
    for path in &args.frames {
        let file = path.display().to_string();
        let load = LoadOptions {
            bit_depth: bits,
            bit_depth_from: &bits_from,
            sensor: Some((width, height)),
        };
        let line = match solve_one(&mut engine, path, &load, &ctx) {
            Ok(sol) => {
                if matches!(sol.error, Some(SolveFailure::FrameSize { .. })) {
                    failed += 1;
                }
                solution_line(&file, time.as_deref(), &sol)?
            }
            Err((message, failure)) => {
                failed += 1;
                tracing::warn!("{message}");
                let mut solution = Map::new();
                solution.insert("heading_deg".into(), Value::Null);
                Line {
                    file: &file,
                    time: time.as_deref(),
                    solution,
                    error: Some(message),
                    failure: Some(failure),
                }
            }
        };
        serde_json::to_writer(&mut out, &line).context("writing the result")?;
        writeln!(out).context("writing the result")?;
        out.flush().context("writing the result")?;
    }
    if failed > 0 {
        return Err(anyhow::Error::new(FramesFailed {
            failed,
            total: args.frames.len(),
        }));
    }
    Ok(())
}

/// Loads and solves one frame; Err is a frame that could not be read or does not fit the
/// configured sensor: its message and structured reason.
fn solve_one(
    engine: &mut Engine,
    path: &std::path::Path,
    load: &LoadOptions<'_>,
    ctx: &FrameContext,
) -> Result<HeadingSolution, (String, Value)> {
    let unreadable =
        |message: String| (message, serde_json::json!({ "reason": "unreadable_frame" }));
    // The header's size is checked against the sensor before anything is decoded.
    let img = load_frame_with(path, load).map_err(|e| match e {
        FrameFileError::Size {
            width,
            height,
            expected_width,
            expected_height,
            ..
        } => {
            let failure = SolveFailure::FrameSize {
                width,
                height,
                expected_width,
                expected_height,
            };
            let message = format!(
                "{}: frame is {width}×{height} raw pixels, inconsistent with the configured \
                 sensor and lens ({expected_width}×{expected_height} raw pixels; see [sensor] \
                 width/height and [lens] in the configuration, or --sensor WxH with a lens for \
                 this sensor)",
                path.display()
            );
            (
                message,
                serde_json::to_value(&failure).unwrap_or(Value::Null),
            )
        }
        e => unreadable(e.to_string()),
    })?;
    let frame = img
        .as_frame()
        .map_err(|e| unreadable(format!("{}: {e}", path.display())))?;
    let sol = engine.process(&frame, ctx);
    match &sol.error {
        Some(e) => tracing::info!(file = %path.display(), "no heading: {e}"),
        None => tracing::info!(
            file = %path.display(),
            heading = ?sol.heading_deg,
            bearing = ?sol.sun_bearing_deg,
            "solved"
        ),
    }
    Ok(sol)
}

fn solution_line<'a>(
    file: &'a str,
    time: Option<&'a str>,
    sol: &HeadingSolution,
) -> anyhow::Result<Line<'a>> {
    let value = serde_json::to_value(sol).context("serializing the solution")?;
    let mut solution = match value {
        Value::Object(m) => m,
        _ => Map::new(),
    };
    let failure = solution.remove("error").filter(|v| !v.is_null());
    Ok(Line {
        file,
        time,
        solution,
        error: sol.error.as_ref().map(|e| e.to_string()),
        failure,
    })
}
