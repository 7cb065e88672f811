//! Input of `calibrate` and `evaluate`: a recording with an attitude reference (`/ins/imu`, or a
//! CSV of time, heading, pitch, roll), or a folder of raw frames with a CSV of reference
//! headings; the configuration (sensor, lens, location) and the sun for every frame.

use super::{parse_alt, parse_finite, parse_lat, parse_lon, usage};
use anyhow::Context;
use chrono::{DateTime, Utc};
use clap::Args;
use skycompass::calibration::fit::FrameReference;
use skycompass::config::Config;
use skycompass::engine::EngineConfig;
use skycompass::formats::frame_file::{load_frame_with, FrameFileError, LoadOptions};
use skycompass::formats::recording::{
    RecordedFrame, RecordedMessage, Recording, RecordingError, TimeSource,
};
use skycompass::geometry::attitude::AttitudeHistory;
use skycompass::geometry::coordinates::Tilt;
use skycompass::geometry::sun::{sun_position, Atmosphere, Position};
use skycompass::measure::Readout;
use skycompass::pixel::RawImage;
use skycompass::source::Attitude;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

mod relative;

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
    /// recording (interpolated to each frame's capture time like /ins/imu, which it overrides),
    /// or file,time,heading[,pitch,roll] for a folder of frames.
    #[arg(long, value_name = "FILE.csv")]
    pub attitude: Option<PathBuf>,
    /// Longest time between a frame and the attitude samples either side of it, seconds
    /// (overrides inputs.attitude_max_gap_s; default 1.5 sample intervals, at most 0.1 s).
    /// Frames without both are skipped and counted.
    #[arg(long, value_name = "S", value_parser = parse_positive)]
    pub max_attitude_gap: Option<f64>,
    /// Refuse the input when a frame has no attitude reference, when any message of the
    /// recording cannot be read (a bad message, a damaged chunk, a missing footer), or when a
    /// file of the frame folder cannot be read or decoded, instead of using every good frame
    /// and reporting what was skipped.
    #[arg(long)]
    pub strict: bool,
    /// The CSV of --frames gives rotations relative to the first frame, degrees clockwise seen
    /// from above (the sense of a heading): file,rotation[,pitch,roll][,time]. The sun's bearing in the first frame (and, without
    /// times and a place, its elevation) is fitted once for the sequence.
    #[arg(long, requires = "frames")]
    pub relative: bool,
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
}

/// What could not be read in a recording: per kind, the count and the first message.
#[derive(Debug, Clone, Default)]
pub struct Unreadable {
    kinds: BTreeMap<&'static str, (u64, String)>,
    /// Errors noted so far.
    errors: u64,
}

/// The unreadable messages of a recording logged one by one; the rest are counted in the
/// summary's lines only.
const LOGGED_UNREADABLE: u64 = 10;

impl Unreadable {
    /// Notes one error (standing for `error.skipped_messages()` messages), logging the first
    /// [`LOGGED_UNREADABLE`] of them and then once that the rest are only counted.
    fn note(&mut self, error: &RecordingError) {
        self.errors += 1;
        if self.errors <= LOGGED_UNREADABLE {
            tracing::warn!("skipped: {error}");
        } else if self.errors == LOGGED_UNREADABLE + 1 {
            tracing::warn!(
                "skipped more than {LOGGED_UNREADABLE} unreadable parts of the recording: the \
                 rest are counted in the summary, not logged"
            );
        }
        self.add(error);
    }

    /// Counts one error (standing for `error.skipped_messages()` messages).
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
    /// Frame references in order (of the frames used).
    pub references: Vec<FrameReference>,
    /// The capture time of each used frame, beside its reference.
    pub times: Vec<DateTime<Utc>>,
    /// For a recording: whether each of its frames, in file order, is used.
    used: Vec<bool>,
    /// Frames skipped for want of an attitude reference, with the reason of the first.
    pub skipped: Skipped,
    /// Files of a frame folder skipped because they cannot be read or decoded, with the
    /// first's name and reason.
    pub unreadable_files: Skipped,
    /// For a recording: how many frames took their time from each clock.
    pub time_sources: BTreeMap<TimeSource, usize>,
    /// The attitude gap limit applied, seconds (a recording).
    pub max_attitude_gap_s: Option<f64>,
    /// What of the recording could not be read and was skipped.
    pub unreadable: Unreadable,
    bits: Option<u32>,
    /// For rotations relative to the first frame (`--relative`): how the sun is known.
    pub relative: Option<skycompass::calibration::fit::RelativeSun>,
    /// The CSV the references came from, for messages.
    pub csv: Option<PathBuf>,
}

/// Frames left out, with the reason of the first.
#[derive(Debug, Clone, Default)]
pub struct Skipped {
    /// How many.
    pub count: usize,
    /// Why the first was skipped.
    pub first: Option<String>,
}

impl Dataset {
    /// One line on where the frame times and attitudes came from and what was skipped, for
    /// the commands' output.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if !self.time_sources.is_empty() {
            let times: Vec<String> = self
                .time_sources
                .iter()
                .map(|(s, n)| format!("{n} from {}", s.label()))
                .collect();
            parts.push(format!("frame times: {}", times.join(", ")));
        }
        if let Some(g) = self.max_attitude_gap_s {
            parts.push(format!(
                "attitude interpolated to each frame (gap limit {g:.3} s)"
            ));
        }
        if self.skipped.count > 0 {
            parts.push(format!(
                "{} frames skipped without attitude (first: {})",
                self.skipped.count,
                self.skipped.first.as_deref().unwrap_or("")
            ));
        }
        if self.unreadable_files.count > 0 {
            parts.push(format!(
                "{} frame files skipped as unreadable (first: {})",
                self.unreadable_files.count,
                self.unreadable_files.first.as_deref().unwrap_or("")
            ));
        }
        parts.extend(self.unreadable.lines());
        format!("{} frames used; {}", self.len(), parts.join("; "))
    }

    /// The same as JSON: `frames`, `frames_skipped_no_attitude`, `first_skipped`,
    /// `frames_skipped_unreadable`, `first_unreadable` (a folder's files that cannot be read
    /// or decoded), `frame_time_sources` (counts by `header.stamp` / `log time`),
    /// `attitude_max_gap_s`, `unreadable` (a recording's skipped parts).
    pub fn summary_json(&self) -> serde_json::Value {
        let sources: serde_json::Map<String, serde_json::Value> = self
            .time_sources
            .iter()
            .map(|(s, n)| (s.label().to_string(), (*n).into()))
            .collect();
        serde_json::json!({
            "frames": self.len(),
            "frames_skipped_no_attitude": self.skipped.count,
            "first_skipped": self.skipped.first,
            "frames_skipped_unreadable": self.unreadable_files.count,
            "first_unreadable": self.unreadable_files.first,
            "frame_time_sources": sources,
            "attitude_max_gap_s": self.max_attitude_gap_s,
            "unreadable": self.unreadable.lines(),
        })
    }
}

/// Parses a positive number of seconds.
fn parse_positive(s: &str) -> Result<f64, String> {
    match parse_finite(s)? {
        v if v > 0.0 => Ok(v),
        v => Err(format!("{v} is not a positive number of seconds")),
    }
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

/// Refuses frames (of size `size`, None: none read) that are not the configured sensor's.
fn check_size(size: Option<(u32, u32)>, config: &Config) -> anyhow::Result<()> {
    let size = size.unwrap_or((0, 0));
    if size != (config.sensor.width, config.sensor.height) {
        return Err(usage(format!(
            "the frames are {}×{} raw pixels, but the configured sensor and lens are {}×{} \
             (see [sensor] width/height and [lens] in the configuration)",
            size.0, size.1, config.sensor.width, config.sensor.height
        )));
    }
    Ok(())
}

/// A CSV file's header (lower case) and its other non-empty lines, each with its index from 0.
fn read_csv(path: &Path) -> anyhow::Result<(String, Vec<(usize, String)>)> {
    let text = skycompass::formats::input_file::read_capped_string(
        path,
        skycompass::formats::input_file::MAX_CSV_BYTES,
    )
    .with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| (n, l.to_string()));
    let header = lines
        .next()
        .map(|(_, h)| h.to_ascii_lowercase())
        .unwrap_or_default();
    Ok((header, lines.collect()))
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
fn read_attitude_csv(path: &Path) -> anyhow::Result<AttitudeHistory> {
    let text = skycompass::formats::input_file::read_capped_string(
        path,
        skycompass::formats::input_file::MAX_CSV_BYTES,
    )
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
    let mut out = AttitudeHistory::new();
    for (n, l) in lines {
        let v = split_csv(l);
        let get = |i: usize| v.get(i).map(String::as_str).unwrap_or("");
        let time = parse_csv_time(get(t), path, n + 1)?;
        out.push(
            time,
            Attitude {
                heading_deg: parse_num(get(h), "heading", path, n + 1)?,
                pitch_deg: p.map_or(Ok(0.0), |i| parse_num(get(i), "pitch", path, n + 1))?,
                roll_deg: r.map_or(Ok(0.0), |i| parse_num(get(i), "roll", path, n + 1))?,
            },
        );
    }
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
        if args.relative {
            let (Some(dir), Some(csv)) = (&args.frames, &args.attitude) else {
                return Err(usage(
                    "--relative reads a folder of frames: give --frames DIR --attitude refs.csv",
                ));
            };
            return relative::open(dir, csv, config, position);
        }
        let Some(position) = position else {
            return Err(usage(
                "the sun's position needs the location: give --lat and --lon, or set [location] \
                 lat and lon in the configuration",
            ));
        };
        let bits = config.sensor.pixel_format.map(|f| f.format.bits());
        let sun_of = |t: DateTime<Utc>| {
            sun_position(&t, &position, Some(Atmosphere::default()))
                .map_err(|e| usage(format!("sun position at {t}: {e}")))
        };
        let csv = match (&args.attitude, &args.frames) {
            (Some(p), None) => Some(read_attitude_csv(p)?),
            _ => None,
        };
        let mut references = Vec::new();
        let mut times = Vec::new();
        let mut used = Vec::new();
        let mut skipped = Skipped::default();
        let mut unreadable_files = Skipped::default();
        let mut unreadable = Unreadable::default();
        let mut time_sources = BTreeMap::new();
        let mut max_attitude_gap_s = None;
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
            // Every sample first, whatever the file order; then each frame's attitude at its
            // capture time.
            let mut imu = AttitudeHistory::new();
            let mut frames = Vec::new();
            for msg in reader.messages() {
                let msg = match msg {
                    Ok(m) => m,
                    Err(e) if args.strict => {
                        return Err(usage(format!("{e} (--strict: the recording is refused)")))
                    }
                    Err(e) => {
                        unreadable.note(&e);
                        continue;
                    }
                };
                match msg {
                    RecordedMessage::Imu(i) => {
                        imu.push_quaternion(i.time, i.orientation);
                    }
                    RecordedMessage::Frame(f) => {
                        *time_sources.entry(f.time_source).or_insert(0) += 1;
                        // A region of interest counts as the sensor it was read from.
                        let sensor = recorded_readout(&f)
                            .map_or((f.image.width, f.image.height), |r| {
                                (r.sensor_width, r.sensor_height)
                            });
                        size.get_or_insert(sensor);
                        frames.push(f.time);
                    }
                    _ => {}
                }
            }
            let history = csv.as_ref().unwrap_or(&imu);
            let configured = args
                .max_attitude_gap
                .or(Some(config.inputs.attitude_max_gap_s));
            let gap = history.max_gap(configured);
            max_attitude_gap_s = Some(gap.as_secs_f64());
            for (index, t) in frames.into_iter().enumerate() {
                match history.at(t, gap) {
                    Ok(att) => {
                        times.push(t);
                        references.push(FrameReference {
                            sun: sun_of(t)?,
                            heading_deg: att.heading_deg,
                            tilt: Tilt {
                                roll_deg: att.roll_deg,
                                pitch_deg: att.pitch_deg,
                            },
                        });
                        used.push(true);
                    }
                    Err(e) => {
                        let why = format!("frame {index}: {e}");
                        if args.strict {
                            return Err(usage(format!(
                                "{}: {why} (--strict; without it the frame is skipped)",
                                path.display()
                            )));
                        }
                        tracing::warn!("{}: {why}; skipped", path.display());
                        skipped.first.get_or_insert(why);
                        skipped.count += 1;
                        used.push(false);
                    }
                }
            }
            if references.is_empty() {
                return Err(usage(format!(
                    "{}: no frame has an attitude reference at its capture time ({})",
                    path.display(),
                    skipped.first.as_deref().unwrap_or("")
                )));
            }
            Source::Recording(path.clone())
        } else {
            let (Some(dir), Some(csv_path)) = (&args.frames, &args.attitude) else {
                return Err(usage("give --recording, or --frames with --attitude"));
            };
            let (header, lines) = read_csv(csv_path)?;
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
            for (n, l) in &lines {
                let (n, v) = (*n, split_csv(l));
                let get = |i: usize| v.get(i).map(String::as_str).unwrap_or("");
                let t = parse_csv_time(get(tc), csv_path, n + 1)?;
                times.push(t);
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
            if files.is_empty() {
                return Err(usage(format!("{}: lists no frames", csv_path.display())));
            }
            // Every file decoded once here, so that what cannot be used is known before any
            // frame is processed.
            let listed = files.len();
            let mut usable = Vec::with_capacity(listed);
            let mut kept = Vec::with_capacity(listed);
            for (path, r) in files.into_iter().zip(std::mem::take(&mut references)) {
                match load_frame_with(&path, &load_options(&config, bits)) {
                    Ok(img) => {
                        size.get_or_insert((img.width, img.height));
                        usable.push(path);
                        kept.push(r);
                    }
                    // Frames that do not fit the configuration: the configuration is wrong.
                    Err(e @ (FrameFileError::Size { .. } | FrameFileError::BitDepth { .. })) => {
                        return Err(usage(e.to_string()))
                    }
                    Err(e) if args.strict => {
                        return Err(usage(format!(
                            "{e} (--strict; without it the file is skipped)"
                        )))
                    }
                    Err(e) => {
                        tracing::warn!("{e}; skipped");
                        unreadable_files.first.get_or_insert(e.to_string());
                        unreadable_files.count += 1;
                    }
                }
            }
            references = kept;
            if usable.is_empty() {
                return Err(usage(format!(
                    "{}: none of the {listed} frame files listed can be read (first: {})",
                    csv_path.display(),
                    unreadable_files.first.as_deref().unwrap_or("")
                )));
            }
            Source::Folder(usable)
        };
        check_size(size, &config)?;
        for line in unreadable.lines() {
            eprintln!("skycompass: warning: {line}");
        }
        Ok(Self {
            source,
            config,
            references,
            times,
            used,
            skipped,
            unreadable_files,
            time_sources,
            max_attitude_gap_s,
            unreadable,
            bits,
            relative: None,
            csv: args.attitude.clone(),
        })
    }

    /// The engine configuration of the frames as [`Dataset::for_each`] gives them: the full
    /// sensor, unmirrored, which a calibration refers to; a cold search on every frame
    /// without a track.
    pub fn engine_config(&self) -> anyhow::Result<EngineConfig> {
        let mut cfg = self
            .config
            .engine_config()
            .map_err(|e| usage(e.to_string()))?;
        cfg.sensor = self
            .config
            .geometry_of((self.config.sensor.width, self.config.sensor.height), None)
            .map_err(|e| usage(e.to_string()))?;
        // Offline no frame waits for another: every frame without a track is searched cold.
        cfg.tracking.cold_search_interval_frames = 1;
        Ok(cfg)
    }

    /// A frame laid out as the full, unmirrored sensor: read through the readout `recorded`
    /// with it, else through the one [sensor] describes. [sensor]'s mirroring is of the whole
    /// sensor: a frame of another size is left as it is, for the engine to refuse by its size.
    fn unmirrored(&self, img: RawImage, recorded: Option<Readout>) -> Result<RawImage, String> {
        let full = Readout::full(self.config.sensor.width, self.config.sensor.height);
        let readout = match (recorded, self.config.sensor_readout()) {
            (Some(r), _) => r,
            (None, Some(r))
                if (img.width, img.height) == (full.sensor_width, full.sensor_height) =>
            {
                r
            }
            (None, _) => return Ok(img),
        };
        readout.relayout(&img, &full).map_err(|e| e.to_string())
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
                let (mut in_file, mut index) = (0, 0);
                // Unreadable messages were counted (or refused with --strict) when the dataset
                // was opened; the same ones are passed over here.
                for msg in reader.messages() {
                    if let Ok(RecordedMessage::Frame(fr)) = msg {
                        let Some(&use_it) = self.used.get(in_file) else {
                            break;
                        };
                        in_file += 1;
                        if !use_it {
                            continue;
                        }
                        let Some(r) = self.references.get(index) else {
                            break;
                        };
                        // Mirrored or cropped in the camera (the readout recorded with the
                        // frame, which the replay uses too, else the one [sensor] describes):
                        // laid out as the full, unmirrored sensor.
                        let readout = recorded_readout(&fr);
                        let img = self.unmirrored(fr.image, readout).map_err(|e| {
                            usage(format!("{}: frame {}: {e}", path.display(), in_file - 1))
                        })?;
                        f(index, &img, r)?;
                        index += 1;
                    }
                }
            }
            Source::Folder(files) => {
                for (index, (path, r)) in files.iter().zip(&self.references).enumerate() {
                    let img = load_frame_with(path, &load_options(&self.config, self.bits))
                        .map_err(|e| usage(e.to_string()))?;
                    let img = self
                        .unmirrored(img, None)
                        .map_err(|e| usage(format!("{}: {e}", path.display())))?;
                    f(index, &img, r)?;
                }
            }
        }
        Ok(())
    }
}

/// The readout recorded with a frame (`/camera/metadata`), when it is not simply the full,
/// unmirrored sensor of the frame's size.
fn recorded_readout(f: &RecordedFrame) -> Option<Readout> {
    f.meta
        .as_ref()?
        .geometry(f.image.width, f.image.height)
        .map(|g| g.readout)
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

/// Checks that `path` (given as option `what`) can be written, by creating and removing a
/// temporary file beside it; a usage error naming the path and the reason otherwise.
pub fn check_writable(what: &str, path: &Path) -> anyhow::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let probe = dir.join(format!(".skycompass-probe-{}", std::process::id()));
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
    {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(super::usage(format!(
            "{what} {}: cannot write in {}: {e}",
            path.display(),
            dir.display()
        ))),
    }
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
