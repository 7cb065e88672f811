//! `skycompass simulate`: rendered frames of a known sky, their truth and a matching
//! configuration.

use super::{
    parse_finite, parse_floats, parse_lat, parse_lon, parse_model, parse_time, usage, Floats,
};
use anyhow::Context;
use chrono::{DateTime, SecondsFormat, Utc};
use clap::{Args, ValueEnum};
use serde::Serialize;
use skycompass::calibration::ErrorBounds;
use skycompass::config::{Config, LocationSection};
use skycompass::formats::frame_file::save_frame;
use skycompass::formats::recording::{FrameMeta, RecordingWriter};
use skycompass::geometry::coordinates::Tilt;
use skycompass::geometry::sun::{sun_position, Atmosphere, Position, SunAngles};
use skycompass::pixel::PixelFormat;
use skycompass::sim::{self, Camera, Occluder, Scene, SensorErrors, Truth};
use skycompass::sky::{AtmosParams, ModelKind};
use std::path::PathBuf;

/// Image file format of the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FileFormat {
    /// PNG (8- or 16-bit grayscale).
    Png,
    /// Binary PGM (maxval 255, 4095 or 65535).
    Pgm,
    /// TIFF (8- or 16-bit grayscale).
    Tiff,
}

impl FileFormat {
    fn extension(self) -> &'static str {
        match self {
            FileFormat::Png => "png",
            FileFormat::Pgm => "pgm",
            FileFormat::Tiff => "tiff",
        }
    }
}

/// Options of `skycompass simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    count: u32,
    /// True heading of the first frame, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.0, value_parser = parse_finite, allow_negative_numbers = true)]
    heading: f64,
    /// Heading change from one frame to the next, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.0, value_parser = parse_finite, allow_negative_numbers = true)]
    heading_step: f64,
    /// Sun azimuth, degrees clockwise from north (default 135 without --time).
    #[arg(long, value_name = "DEG", value_parser = parse_finite, requires = "sun_elevation",
          conflicts_with = "time", allow_negative_numbers = true)]
    sun_azimuth: Option<f64>,
    /// Apparent sun elevation, degrees (default 35 without --time).
    #[arg(long, value_name = "DEG", value_parser = parse_finite, requires = "sun_azimuth",
          allow_negative_numbers = true)]
    sun_elevation: Option<f64>,
    /// Capture time (RFC 3339); with --lat and --lon the sun comes from SPA (standard
    /// atmosphere) and time and place go into truth.json and skycompass.toml.
    #[arg(long, value_name = "RFC3339", value_parser = parse_time, requires_all = ["lat", "lon"])]
    time: Option<DateTime<Utc>>,
    /// Latitude, degrees north.
    #[arg(long, value_name = "DEG", value_parser = parse_lat, requires = "lon", allow_negative_numbers = true)]
    lat: Option<f64>,
    /// Longitude, degrees east.
    #[arg(long, value_name = "DEG", value_parser = parse_lon, requires = "lat", allow_negative_numbers = true)]
    lon: Option<f64>,
    /// Height above sea level, metres.
    #[arg(long, value_name = "M", default_value_t = 0.0, value_parser = parse_finite, allow_negative_numbers = true)]
    alt: f64,
    /// Roll, degrees (positive right side down).
    #[arg(long, value_name = "DEG", default_value_t = 0.0, value_parser = parse_finite, allow_negative_numbers = true)]
    roll: f64,
    /// Pitch, degrees (positive nose up).
    #[arg(long, value_name = "DEG", default_value_t = 0.0, value_parser = parse_finite, allow_negative_numbers = true)]
    pitch: f64,
    /// Sky model: improved-berry, berry or rayleigh.
    #[arg(long, default_value = "improved-berry", value_parser = parse_model)]
    model: ModelKind,
    /// Turbidity parameter A of the sky (≥ 0).
    #[arg(long = "A", alias = "a", value_name = "A", default_value_t = 0.2, value_parser = parse_finite)]
    a: f64,
    /// k1 of the sky (> 0).
    #[arg(long, default_value_t = 1.2, value_parser = parse_finite)]
    k1: f64,
    /// k2 of the sky (> 0).
    #[arg(long, default_value_t = 0.9, value_parser = parse_finite)]
    k2: f64,
    /// Largest degree of polarization of the sky, in [0, 1].
    #[arg(long, default_value_t = 0.7, value_parser = parse_finite)]
    dop_max: f64,
    /// Bits per pixel: 8, 12 or 16 (Mono8, Mono12, Mono16).
    #[arg(long, default_value = "8", value_parser = clap::builder::PossibleValuesParser::new(["8", "12", "16"]))]
    bits: String,
    /// Binning factor of the PHX050S-P sensor (1: full 2448×2048).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    scale: u32,
    /// Frame file format.
    #[arg(long, value_enum, default_value_t = FileFormat::Png)]
    format: FileFormat,
    /// Seed of the shot and read noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Unpolarized-equivalent zenith sky intensity, full scale (default 0.4).
    #[arg(long, value_parser = parse_finite)]
    exposure: Option<f64>,
    /// No shot or read noise.
    #[arg(long)]
    no_noise: bool,
    /// Opaque occluder zenith,azimuth,radius in degrees (camera frame; azimuth is the image
    /// azimuth atan2(v − cy, u − cx)); repeatable.
    #[arg(long, value_name = "Z,AZ,R", value_parser = parse_floats, allow_hyphen_values = true)]
    occluder: Vec<Floats>,
    /// Random per-unit sensor errors within the paper's bounds from this seed; their truth is
    /// written to calibration_true.npy.
    #[arg(long, value_name = "SEED")]
    sensor_errors: Option<u64>,
    /// Full field-of-view angle written to skycompass.toml (and covered by
    /// calibration_true.npy), degrees.
    #[arg(long, value_name = "DEG", default_value_t = 88.0, value_parser = parse_finite)]
    fov: f64,
    /// Vehicle forward clockwise from the image's up direction, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.0, value_parser = parse_finite, allow_negative_numbers = true)]
    yaw_offset: f64,
    /// Write the frames as an MCAP recording of this name in the output directory (raw frames
    /// on /camera/image_raw, the true attitude on /ins/imu) instead of image files; the
    /// skycompass.toml written beside it replays it. Needs --time.
    #[arg(long, value_name = "NAME.mcap")]
    recording: Option<PathBuf>,
    /// Frame rate of the recording, frames per second.
    #[arg(long, value_name = "HZ", default_value_t = 10.0, value_parser = parse_finite)]
    rate: f64,
    /// Broken cloud covering this share of the sky within 45° of the zenith, [0, 1] (1:
    /// overcast); the cloud field's seed is --seed.
    #[arg(long, value_name = "COVER", value_parser = parse_unit_interval)]
    clouds: Option<f64>,
    /// Size of a cloud seen at the zenith, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 12, value_parser = clap::value_parser!(u32).range(1..=90))]
    cloud_scale: u32,
    /// Optical thickness of the clouds' cores (0.3 thin … 8 thick), [0, 50].
    #[arg(long, value_name = "TAU", default_value_t = 6.0, value_parser = parse_cloud_depth)]
    cloud_depth: f64,
    /// An urban canyon (a street toward north) blocking this share of the hemisphere, [0, 0.95].
    #[arg(long, value_name = "SHARE", value_parser = parse_unit_interval)]
    canyon: Option<f64>,
    /// A leaf canopy overhead with this share of the sky within 45° of the zenith open, [0, 1].
    #[arg(long, value_name = "OPEN", value_parser = parse_unit_interval)]
    canopy: Option<f64>,
}

fn parse_unit_interval(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s}: {e}"))?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is not in [0, 1]"))
    }
}

fn parse_cloud_depth(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s}: {e}"))?;
    if (0.0..=50.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is not in [0, 50]"))
    }
}

/// One entry of truth.json.
#[derive(Serialize)]
struct TruthRecord {
    file: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    time: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    lat: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    lon: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    alt: Option<f64>,
    #[serde(flatten)]
    truth: Truth,
}

fn check(ok: bool, msg: impl Into<String>) -> anyhow::Result<()> {
    if ok {
        Ok(())
    } else {
        Err(usage(msg))
    }
}

/// The sun of the scene.
fn sun_of(args: &SimulateArgs, position: Option<Position>) -> anyhow::Result<SunAngles> {
    let sun = match (args.sun_azimuth, args.sun_elevation, args.time, position) {
        (Some(azimuth_deg), Some(elevation_deg), _, _) => SunAngles {
            azimuth_deg,
            elevation_deg,
        },
        (_, _, Some(t), Some(p)) => {
            sun_position(&t, &p, Some(Atmosphere::default())).map_err(|e| usage(e.to_string()))?
        }
        _ => Scene::default().sun,
    };
    check(
        sun.elevation_deg > 0.0 && sun.elevation_deg <= 90.0,
        format!(
            "the sun's elevation is {:.2}°: the simulated sky needs a sun above the horizon, in (0, 90]",
            sun.elevation_deg
        ),
    )?;
    Ok(sun)
}

/// The simulated camera.
fn camera_of(args: &SimulateArgs) -> anyhow::Result<Camera> {
    let mut cam = Camera::phx050s(args.scale);
    cam.format = match args.bits.as_str() {
        "12" => PixelFormat::Mono12,
        "16" => PixelFormat::Mono16,
        _ => PixelFormat::Mono8,
    };
    cam.sensor.mount_yaw_offset_deg = args.yaw_offset;
    if let Some(e) = args.exposure {
        check(e > 0.0, format!("--exposure {e}: must be positive"))?;
        cam.exposure = e;
    }
    if args.no_noise {
        cam.full_well_e = 0.0;
        cam.read_noise_e = 0.0;
    }
    if let Some(seed) = args.sensor_errors {
        cam.errors = SensorErrors::Random {
            seed,
            bounds: ErrorBounds::PAPER,
        };
    }
    for Floats(v) in &args.occluder {
        check(
            v.len() == 3 && v[2] > 0.0,
            format!(
                "--occluder {}: expected zenith,azimuth,radius in degrees with a positive radius",
                v.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            ),
        )?;
        cam.occluders.push(Occluder {
            zenith_deg: v[0],
            azimuth_deg: v[1],
            radius_deg: v[2],
        });
    }
    Ok(cam)
}

/// The configuration describing the simulated camera.
fn config_of(
    cam: &Camera,
    args: &SimulateArgs,
    position: Option<Position>,
) -> anyhow::Result<Config> {
    let mut cfg = Config::default();
    cfg.set_sensor_geometry(&cam.sensor)
        .map_err(|e| usage(e.to_string()))?;
    cfg.sensor.pixel_format = Some(cam.format.into());
    cfg.optics.fov_deg = args.fov;
    cfg.location = position.map(|p| LocationSection {
        lat: p.lat,
        lon: p.lon,
        alt: p.alt,
    });
    cfg.validate().map_err(|e| usage(e.to_string()))?;
    Ok(cfg)
}

/// Runs `skycompass simulate`.
pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    let position = match (args.lat, args.lon) {
        (Some(lat), Some(lon)) => Some(Position {
            lat,
            lon,
            alt: args.alt,
        }),
        _ => None,
    };
    let sun = sun_of(&args, position)?;
    check(
        args.a >= 0.0 && args.k1 > 0.0 && args.k2 > 0.0,
        format!(
            "--A {} --k1 {} --k2 {}: A must be ≥ 0, k1 and k2 positive",
            args.a, args.k1, args.k2
        ),
    )?;
    check(
        (0.0..=1.0).contains(&args.dop_max),
        format!("--dop-max {}: must be in [0, 1]", args.dop_max),
    )?;
    let cam = camera_of(&args)?;
    let mut cfg = config_of(&cam, &args, position)?;
    if let Some(name) = &args.recording {
        // The configuration beside the recording replays it.
        cfg.source.kind = skycompass::daemon_config::SourceKind::Replay;
        cfg.source.replay.path = Some(name.clone());
    }

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output directory {}", args.out.display()))?;
    let time = args
        .time
        .map(|t| t.to_rfc3339_opts(SecondsFormat::Secs, true));
    let mut records = Vec::with_capacity(args.count as usize);
    let mut recorder = match &args.recording {
        Some(name) => {
            check(
                args.time.is_some() && position.is_some(),
                "--recording needs --time, --lat and --lon: recorded frames carry their capture times",
            )?;
            check(
                args.rate > 0.0 && args.rate <= 1000.0,
                format!(
                    "--rate {}: must be in (0, 1000] frames per second",
                    args.rate
                ),
            )?;
            let path = args.out.join(name);
            let mut writer = RecordingWriter::create(&path)?;
            writer.set_lens(cam.sensor.lens);
            Some(writer)
        }
        None => None,
    };
    for i in 0..args.count {
        // Recorded frames are spaced by the frame rate, and the sun moves with them.
        let frame_time = args
            .time
            .map(|t| t + chrono::Duration::microseconds((f64::from(i) / args.rate * 1e6) as i64));
        let sun = match (&recorder, frame_time, position) {
            (Some(_), Some(t), Some(p)) if args.sun_azimuth.is_none() => {
                sun_position(&t, &p, Some(Atmosphere::default()))
                    .map_err(|e| usage(e.to_string()))?
            }
            _ => sun,
        };
        let scene = Scene {
            sun,
            heading_deg: args.heading + f64::from(i) * args.heading_step,
            tilt: Tilt {
                roll_deg: args.roll,
                pitch_deg: args.pitch,
            },
            model: args.model,
            atmos: AtmosParams {
                a: args.a,
                k1: args.k1,
                k2: args.k2,
            },
            dop_max: args.dop_max,
            conditions: sim::SkyConditions {
                clouds: args.clouds.map(|c| {
                    sim::CloudField::new(
                        args.seed,
                        c,
                        f64::from(args.cloud_scale),
                        args.cloud_depth,
                    )
                }),
                horizon: args
                    .canyon
                    .map(|f| sim::HorizonProfile::urban_canyon(0.0, f)),
                canopy: args.canopy.map(|o| sim::Canopy::new(args.seed, o, 10.0)),
            },
        };
        let noise_seed = args
            .seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(u64::from(i));
        let img = sim::render(&scene, &cam, noise_seed).context("rendering the frame")?;
        let truth = Truth::of(&scene);
        let name = match (&mut recorder, frame_time) {
            (Some(rec), Some(t)) => {
                // The attitude reference first, so that a reader pairs it with this frame.
                rec.write_imu(t, truth.heading_deg, truth.pitch_deg, truth.roll_deg)?;
                rec.write_frame(t, &img, &FrameMeta::default())?;
                format!(
                    "{}#{i}",
                    args.recording
                        .as_deref()
                        .unwrap_or(std::path::Path::new(""))
                        .display()
                )
            }
            _ => {
                let name = format!("frame_{i:04}.{}", args.format.extension());
                save_frame(&args.out.join(&name), &img)?;
                name
            }
        };
        tracing::info!(file = %name, heading = truth.heading_deg, "rendered");
        records.push(TruthRecord {
            file: name,
            time: frame_time
                .map(|t| t.to_rfc3339_opts(SecondsFormat::AutoSi, true))
                .or_else(|| time.clone()),
            lat: position.map(|p| p.lat),
            lon: position.map(|p| p.lon),
            alt: position.map(|p| p.alt),
            truth,
        });
    }

    if let Some(rec) = recorder {
        rec.finish()?;
    }
    let truth_path = args.out.join("truth.json");
    let text = serde_json::to_string_pretty(&records).context("serializing the truth")?;
    std::fs::write(&truth_path, text + "\n")
        .with_context(|| format!("writing {}", truth_path.display()))?;

    if args.sensor_errors.is_some() {
        let cal =
            sim::true_calibration(&cam, args.fov).context("the simulated sensor's calibration")?;
        cal.save(&args.out.join("calibration_true.npy"))?;
    }

    let mut text = format!(
        "# Configuration of the simulated camera in this directory: the PHX050S-P binned by {} \
         ({}×{} raw pixels), {}.\n",
        args.scale,
        cam.sensor.width,
        cam.sensor.height,
        cam.format.name()
    );
    if args.sensor_errors.is_some() {
        text.push_str(
            "# calibration_true.npy holds the simulated sensor errors; set [calibration] file = \
             \"calibration_true.npy\" (or pass --calibration) to correct them.\n",
        );
    }
    text.push('\n');
    text.push_str(&cfg.to_toml_string()?);
    let cfg_path = args.out.join("skycompass.toml");
    std::fs::write(&cfg_path, text).with_context(|| format!("writing {}", cfg_path.display()))?;
    tracing::info!(
        frames = args.count,
        dir = %args.out.display(),
        "wrote the frames, truth.json and skycompass.toml"
    );
    match &args.recording {
        Some(name) => println!(
            "wrote {} frames to {}",
            args.count,
            args.out.join(name).display()
        ),
        None => println!(
            "wrote {} frames ({}) to {}",
            args.count,
            frame_range(&records),
            args.out.display()
        ),
    }
    println!("wrote {} (the true headings)", truth_path.display());
    if args.sensor_errors.is_some() {
        println!(
            "wrote {} (the true sensor errors)",
            args.out.join("calibration_true.npy").display()
        );
    }
    println!(
        "wrote {} (the configuration matching these frames)",
        cfg_path.display()
    );
    Ok(())
}

/// `first … last` of the written frame files.
fn frame_range(records: &[TruthRecord]) -> String {
    match (records.first(), records.last()) {
        (Some(a), Some(b)) if records.len() > 1 => format!("{} … {}", a.file, b.file),
        (Some(a), _) => a.file.clone(),
        _ => String::new(),
    }
}
