//! Input of `calibrate` and `evaluate`: a recording with an attitude reference (`/ins/imu`, or a
//! CSV of time, heading, pitch, roll), or a folder of raw frames with a CSV of reference
//! headings; the configuration (sensor, lens, location) and the sun for every frame.

use super::{parse_alt, parse_finite, parse_lat, parse_lon, usage};
use anyhow::Context;
use chrono::{DateTime, Utc};
use clap::Args;
use skycompass::calibrate::FrameReference;
use skycompass::config::Config;
use skycompass::frame_file::{load_frame_with, LoadOptions};
use skycompass::frames::Tilt;
use skycompass::pixel::RawImage;
use skycompass::recording::{RecordedMessage, Recording, RecordingError};
use skycompass::sun::{sun_position, Atmosphere, Position};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Largest time between a frame and its attitude sample, seconds.
const MAX_ATTITUDE_AGE_S: f64 = 1.0;

/// Options shared by `calibrate` and `evaluate`.
#[derive(Debug, Args)]
pub struct DatasetArgs {
    /// MCAP recording with raw frames on /camera/image_raw and the attitude reference on
    /// /ins/imu (or given with --attitude).
    #[arg(
        long,
        value_name = "FILE.mcap",
        conflicts_with = "frames",
        required_unless_present = "frames"
    )]
    pub recording: Option<PathBuf>,
    /// Folder of raw frames (PGM, PNG, TIFF); --attitude then names a CSV with the columns
    /// file,time,heading[,pitch,roll] (header line required; file relative to the folder).
    #[arg(long, value_name = "DIR", requires = "attitude")]
    pub frames: Option<PathBuf>,
    /// CSV of the attitude reference: time (RFC 3339),heading,pitch,roll in degrees for a
    /// recording (the sample nearest each frame, within 1 s, is used; overrides /ins/imu), or
    /// file,time,heading[,pitch,roll] for a folder of frames.
    #[arg(long, value_name = "FILE.csv")]
    pub attitude: Option<PathBuf>,
    /// Configuration (sensor, lens, FOV, location); without it the bundled defaults.
    #[arg(long, value_name = "PATH")]
    pub config: Option<PathBuf>,
    /// Latitude, degrees north (overrides [location]).
    #[arg(long, value_name = "DEG", requires = "lon", value_parser = parse_lat, allow_negative_numbers = true)]
    pub lat: Option<f64>,
    /// Longitude, degrees east (overrides [location]).
    #[arg(long, value_name = "DEG", requires = "lat", value_parser = parse_lon, allow_negative_numbers = true)]
    pub lon: Option<f64>,
    /// Height above sea level, metres.
    #[arg(long, value_name = "M", value_parser = parse_alt, allow_negative_numbers = true)]
    pub alt: Option<f64>,
    /// Full field-of-view angle, degrees (overrides optics.fov_deg; default 88).
    #[arg(long, value_name = "DEG", value_parser = parse_finite)]
    pub fov: Option<f64>,
    /// Refuse the whole recording for any message that cannot be read, a damaged chunk or a
    /// missing footer, instead of using every good frame and reporting what was skipped.
    #[arg(long)]
    pub strict: bool,
}

/// What was skipped while reading a recording: per kind, the count and the first message.
#[derive(Debug, Clone, Default)]
pub struct Skipped {
    kinds: std::collections::BTreeMap<&'static str, (u64, String)>,
}

impl Skipped {
    /// Notes one error (standing for `error.skipped_messages()` messages).
    fn add(&mut self, error: &RecordingError) {
        let kind = match error {
            RecordingError::Message { .. } => "unreadable messages",
            RecordingError::Corrupt { .. } => "damaged parts of the file",
            RecordingError::Missing { .. } => "messages missing from the data",
            RecordingError::Truncated { .. } => "truncated ends (no footer)",
            _ => "read errors",
        };
        let e = self
            .kinds
            .entry(kind)
            .or_insert_with(|| (0, error.to_string()));
        e.0 += error.skipped_messages();
    }

    /// One line per kind: `N unreadable messages (first: …)`.
    pub fn lines(&self) -> Vec<String> {
        self.kinds
            .iter()
            .map(|(kind, (n, first))| format!("skipped {n} {kind} (first: {first})"))
            .collect()
    }
}

/// Where the frames come from.
#[derive(Debug, Clone)]
enum Source {
    Recording(PathBuf),
    Folder(Vec<PathBuf>),
}

/// A checked dataset: every frame's reference is known before any frame is processed.
#[derive(Debug, Clone)]
pub struct Dataset {
    source: Source,
    /// The configuration with the options applied.
    pub config: Config,
    /// Frame references in order.
    pub references: Vec<FrameReference>,
    bits: Option<u32>,
}

/// A run interrupted by a signal (exit code 130).
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted by a signal; nothing was written")
    }
}

impl std::error::Error for Interrupted {}

/// A flag set by SIGINT and SIGTERM.
pub fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, flag.clone()).context("installing the signal handler")?;
    }
    Ok(flag)
}

/// Errors out when `stop` is set.
pub fn check_stop(stop: &AtomicBool) -> anyhow::Result<()> {
    if stop.load(Ordering::Relaxed) {
        Err(anyhow::Error::new(Interrupted))
    } else {
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct AttitudeSample {
    time: DateTime<Utc>,
    heading: f64,
    pitch: f64,
    roll: f64,
}

fn split_csv(line: &str) -> Vec<String> {
    line.split(',').map(|s| s.trim().to_string()).collect()
}

fn parse_num(v: &str, what: &str, path: &Path, line: usize) -> anyhow::Result<f64> {
    match v.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(usage(format!(
            "{}, line {line}: {what} {v:?} is not a finite number",
            path.display()
        ))),
    }
}

fn parse_csv_time(v: &str, path: &Path, line: usize) -> anyhow::Result<DateTime<Utc>> {
    super::parse_time(v).map_err(|e| usage(format!("{}, line {line}: {e}", path.display())))
}

/// Reads an attitude CSV: header line, then time,heading,pitch,roll.
fn read_attitude_csv(path: &Path) -> anyhow::Result<Vec<AttitudeSample>> {
    let text =
        skycompass::input_file::read_capped_string(path, skycompass::input_file::MAX_CSV_BYTES)
            .with_context(|| format!("reading the attitude file {}", path.display()))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(usage(format!("{}: empty attitude file", path.display())));
    };
    let cols = split_csv(&header.to_ascii_lowercase());
    let find = |name: &str| cols.iter().position(|c| c == name);
    let (Some(t), Some(h)) = (find("time"), find("heading")) else {
        return Err(usage(format!(
            "{}: the header must name the columns time,heading,pitch,roll (got {header:?})",
            path.display()
        )));
    };
    let (p, r) = (find("pitch"), find("roll"));
    let mut out = Vec::new();
    for (n, l) in lines {
        let v = split_csv(l);
        let get = |i: usize| v.get(i).map(String::as_str).unwrap_or("");
        out.push(AttitudeSample {
            time: parse_csv_time(get(t), path, n + 1)?,
            heading: parse_num(get(h), "heading", path, n + 1)?,
            pitch: p.map_or(Ok(0.0), |i| parse_num(get(i), "pitch", path, n + 1))?,
            roll: r.map_or(Ok(0.0), |i| parse_num(get(i), "roll", path, n + 1))?,
        });
    }
    out.sort_by_key(|s| s.time);
    Ok(out)
}

/// How frames of a folder are loaded: the configured sensor's size, its pixel format.
fn load_options(config: &Config, bits: Option<u32>) -> LoadOptions<'_> {
    LoadOptions {
        bit_depth: bits,
        bit_depth_from: if bits.is_some() {
            "[sensor] pixel_format"
        } else {
            ""
        },
        sensor: Some((config.sensor.width, config.sensor.height)),
    }
}

fn nearest(samples: &[AttitudeSample], t: DateTime<Utc>) -> Option<AttitudeSample> {
    samples
        .iter()
        .min_by_key(|s| (s.time - t).num_microseconds().map_or(i64::MAX, i64::abs))
        .copied()
        .filter(|s| {
            ((s.time - t).num_microseconds().unwrap_or(i64::MAX).abs() as f64)
                <= MAX_ATTITUDE_AGE_S * 1e6
        })
}

impl Dataset {
    /// Opens and checks the input: the configuration, the location, an attitude for every
    /// frame, the frame size. Reads the recording through once (decoding is fast next to the
    /// calibration).
    pub fn open(args: &DatasetArgs) -> anyhow::Result<Self> {
        let mut config = match &args.config {
            Some(path) => Config::load(path).map_err(|e| usage(e.to_string()))?,
            None => Config::bundled().map_err(|e| usage(e.to_string()))?,
        };
        if let Some(fov) = args.fov {
            config.optics.fov_deg = fov;
        }
        config
            .validate()
            .map_err(|e| usage(format!("configuration with the command-line options: {e}")))?;
        let position = match (args.lat, args.lon) {
            (Some(lat), Some(lon)) => Some(Position {
                lat,
                lon,
                alt: args.alt.unwrap_or(0.0),
            }),
            _ => config.position().map(|mut p| {
                if let Some(a) = args.alt {
                    p.alt = a;
                }
                p
            }),
        };
        let Some(position) = position else {
            return Err(usage(
                "the sun's position needs the location: give --lat and --lon, or set [location] \
                 lat and lon in the configuration",
            ));
        };
        let bits = config
            .sensor
            .pixel_format()
            .map_err(|e| usage(e.to_string()))?
            .map(|f| f.bits());
        let sun_of = |t: DateTime<Utc>| {
            sun_position(&t, &position, Some(Atmosphere::default()))
                .map_err(|e| usage(format!("sun position at {t}: {e}")))
        };
        let csv = match (&args.attitude, &args.frames) {
            (Some(p), None) => Some(read_attitude_csv(p)?),
            _ => None,
        };
        let mut references = Vec::new();
        let mut skipped = Skipped::default();
        let mut size = None;
        let source = if let Some(path) = &args.recording {
            let reader = Recording::open(path).map_err(|e| usage(e.to_string()))?;
            let summary = reader.summary().map_err(|e| usage(e.to_string()))?;
            if summary.frames() == 0 {
                return Err(usage(match &summary.problem {
                    Some(problem) => format!("no frame can be read: {problem}"),
                    None => format!(
                        "{}: the recording has no frames on /camera/image_raw",
                        path.display()
                    ),
                }));
            }
            if csv.is_none() && !summary.has_attitude() {
                return Err(usage(format!(
                    "{}: the recording has no attitude reference on /ins/imu; give one with \
                     --attitude FILE.csv (time,heading,pitch,roll)",
                    path.display()
                )));
            }
            let mut last_imu: Option<AttitudeSample> = None;
            for msg in reader.messages() {
                let msg = match msg {
                    Ok(m) => m,
                    Err(e) if args.strict => {
                        return Err(usage(format!("{e} (--strict: the recording is refused)")))
                    }
                    Err(e) => {
                        tracing::warn!("skipped: {e}");
                        skipped.add(&e);
                        continue;
                    }
                };
                match msg {
                    RecordedMessage::Imu(i) => {
                        last_imu = Some(AttitudeSample {
                            time: i.time,
                            heading: i.heading_deg,
                            pitch: i.pitch_deg,
                            roll: i.roll_deg,
                        });
                    }
                    RecordedMessage::Frame(f) => {
                        let index = references.len();
                        let att = match &csv {
                            Some(s) => nearest(s, f.time),
                            None => last_imu.filter(|a| {
                                (f.time - a.time).num_milliseconds() as f64
                                    <= MAX_ATTITUDE_AGE_S * 1e3
                            }),
                        };
                        let Some(att) = att else {
                            return Err(usage(format!(
                                "{}: frame {index} at {} has no attitude sample within {MAX_ATTITUDE_AGE_S} s",
                                path.display(),
                                f.time
                            )));
                        };
                        size.get_or_insert((f.image.width, f.image.height));
                        references.push(FrameReference {
                            sun: sun_of(f.time)?,
                            heading_deg: att.heading,
                            tilt: Tilt {
                                roll_deg: att.roll,
                                pitch_deg: att.pitch,
                            },
                        });
                    }
                    _ => {}
                }
            }
            Source::Recording(path.clone())
        } else {
            let (Some(dir), Some(csv_path)) = (&args.frames, &args.attitude) else {
                return Err(usage("give --recording, or --frames with --attitude"));
            };
            let text = skycompass::input_file::read_capped_string(
                csv_path,
                skycompass::input_file::MAX_CSV_BYTES,
            )
            .with_context(|| format!("reading {}", csv_path.display()))?;
            let mut lines = text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty());
            let header = lines
                .next()
                .map(|(_, h)| h.to_ascii_lowercase())
                .unwrap_or_default();
            let cols = split_csv(&header);
            let find = |name: &str| cols.iter().position(|c| c == name);
            let (Some(fc), Some(tc), Some(hc)) = (find("file"), find("time"), find("heading"))
            else {
                return Err(usage(format!(
                    "{}: the header must name the columns file,time,heading[,pitch,roll] (got {header:?})",
                    csv_path.display()
                )));
            };
            let (pc, rc) = (find("pitch"), find("roll"));
            let mut files = Vec::new();
            for (n, l) in lines {
                let v = split_csv(l);
                let get = |i: usize| v.get(i).map(String::as_str).unwrap_or("");
                let t = parse_csv_time(get(tc), csv_path, n + 1)?;
                references.push(FrameReference {
                    sun: sun_of(t)?,
                    heading_deg: parse_num(get(hc), "heading", csv_path, n + 1)?,
                    tilt: Tilt {
                        pitch_deg: pc
                            .map_or(Ok(0.0), |i| parse_num(get(i), "pitch", csv_path, n + 1))?,
                        roll_deg: rc
                            .map_or(Ok(0.0), |i| parse_num(get(i), "roll", csv_path, n + 1))?,
                    },
                });
                files.push(dir.join(get(fc)));
            }
            let Some(first) = files.first() else {
                return Err(usage(format!("{}: lists no frames", csv_path.display())));
            };
            let img = load_frame_with(first, &load_options(&config, bits))
                .map_err(|e| usage(e.to_string()))?;
            size = Some((img.width, img.height));
            Source::Folder(files)
        };
        let size = size.unwrap_or((0, 0));
        if size != (config.sensor.width, config.sensor.height) {
            return Err(usage(format!(
                "the frames are {}×{} raw pixels, but the configured sensor and lens are {}×{} \
                 (see [sensor] width/height and [lens] in the configuration)",
                size.0, size.1, config.sensor.width, config.sensor.height
            )));
        }
        for line in skipped.lines() {
            eprintln!("skycompass: warning: {line}");
        }
        Ok(Self {
            source,
            config,
            references,
            bits,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.references.len()
    }

    /// Calls `f` with every frame and its reference, in order; stops early on an error of `f`.
    pub fn for_each(
        &self,
        mut f: impl FnMut(usize, &RawImage, &FrameReference) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        match &self.source {
            Source::Recording(path) => {
                let reader = Recording::open(path).map_err(|e| usage(e.to_string()))?;
                let mut index = 0;
                // Errors were counted (or refused with --strict) when the dataset was opened;
                // the same frames are skipped again here.
                for msg in reader.messages() {
                    if let Ok(RecordedMessage::Frame(fr)) = msg {
                        let Some(r) = self.references.get(index) else {
                            break;
                        };
                        f(index, &fr.image, r)?;
                        index += 1;
                    }
                }
            }
            Source::Folder(files) => {
                for (index, (path, r)) in files.iter().zip(&self.references).enumerate() {
                    let img = load_frame_with(path, &load_options(&self.config, self.bits))
                        .map_err(|e| usage(e.to_string()))?;
                    f(index, &img, r)?;
                }
            }
        }
        Ok(())
    }
}

/// A progress bar on stderr, hidden when stderr is not a terminal.
pub fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    let style =
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} ({eta} left)")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> ");
    pb.set_style(style);
    pb.set_message(what.to_string());
    pb
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename, so
/// that an existing file is never left half written.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = write(&tmp).and_then(|()| {
        std::fs::rename(&tmp, path)
            .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
