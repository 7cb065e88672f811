//! Command-line front end: argument parsing, logging, exit codes and the parsers shared by the
//! subcommands.
//!
//! Exit codes: 0 success; 1 a runtime failure or at least one frame that could not be read;
//! 2 a usage or configuration error; 130 interrupted by SIGINT or SIGTERM (calibrate, evaluate).

mod calibrate;
mod dataset;
mod early_signal;
mod evaluate;
mod figures;
mod record;
mod relative;
mod run;
mod simulate;
mod solve;

use chrono::{DateTime, Utc};
use clap::{Parser, Subcommand};
use skycompass::daemon_config::LogFormat;
use skycompass::sky::ModelKind;
use std::io::IsTerminal;
use std::process::ExitCode;
use tracing_subscriber::EnvFilter;

/// Heading from skylight polarization.
#[derive(Debug, Parser)]
#[command(name = "skycompass", version, about, long_about = None)]
struct Cli {
    /// More log output on stderr (-v: info, -vv: debug). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// The subcommand.
    #[command(subcommand)]
    command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
enum Command {
    /// Solve raw mosaic frames (PGM, PNG, TIFF) for the heading; one JSON line per frame on
    /// stdout.
    Solve(solve::SolveArgs),
    /// Render frames of a simulated sky with their ground truth and a matching configuration.
    Simulate(simulate::SimulateArgs),
    /// Run the heading service: acquire, solve and publish at frame rate until stopped.
    Run(run::RunArgs),
    /// Record the configured source (raw frames, attitude, headings) into an MCAP file.
    Record(record::RecordArgs),
    /// Field calibration (the paper's Sec. III-C): per-unit sensor errors from a recording with
    /// an attitude reference, e.g. a level camera turned every 10°.
    Calibrate(calibrate::CalibrateArgs),
    /// The paper's Tables II–IV and figures for frames with reference headings.
    Evaluate(evaluate::EvaluateArgs),
}

/// A mistake in the invocation or the configuration (exit code 2).
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// Some frames could not be read or do not fit the configuration (exit code 1).
#[derive(Debug)]
pub struct FramesFailed {
    /// Frames that failed.
    pub failed: usize,
    /// Frames given.
    pub total: usize,
}

impl std::fmt::Display for FramesFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} of {} frames could not be read or do not fit the configured sensor",
            self.failed, self.total
        )
    }
}

impl std::error::Error for FramesFailed {}

/// A usage error as an `anyhow::Error`.
pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(UsageError(msg.into()))
}

fn init_logging(verbose: u8, default: &str, format: LogFormat) {
    let level = match verbose {
        0 => default,
        1 => "info",
        _ => "debug",
    };
    // The DDS stack (RustDDS, ros2-client) logs every socket and discovery step at info:
    // warnings only, unless `RUST_LOG` names it; and not the warning that `ROS_DISTRO` is
    // unset, which is the rule on a host without ROS.
    let spec = std::env::var("RUST_LOG")
        .ok()
        .filter(|s| !s.trim().is_empty())
        .unwrap_or_else(|| level.to_string());
    let quiet = |spec: &str| -> String {
        [
            ("rustdds", "rustdds=warn"),
            (
                "ros2_client",
                "ros2_client=warn,ros2_client::distributions=error",
            ),
        ]
        .iter()
        .filter(|(c, _)| !spec.contains(*c))
        .map(|(_, d)| format!(",{d}"))
        .collect()
    };
    let filter = EnvFilter::try_new(format!("{spec}{}", quiet(&spec)))
        .unwrap_or_else(|_| EnvFilter::new(format!("{level}{}", quiet(level))));
    // A second initialisation (impossible here) would only keep the first subscriber.
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = match format {
        LogFormat::Json => builder.json().try_init(),
        LogFormat::Text => builder
            .with_ansi(std::io::stderr().is_terminal())
            .try_init(),
    };
}

/// Parses the arguments, runs the subcommand and maps its outcome to an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    // SIGHUP is caught from exec on (see early_signal); only the service keeps catching it.
    if !matches!(cli.command, Command::Run(_)) {
        early_signal::restore();
    }
    let result = match cli.command {
        Command::Solve(args) => {
            init_logging(cli.verbose, "warn", LogFormat::Text);
            solve::run(args)
        }
        Command::Simulate(args) => {
            init_logging(cli.verbose, "warn", LogFormat::Text);
            simulate::run(args)
        }
        Command::Calibrate(args) => {
            init_logging(cli.verbose, "warn", LogFormat::Text);
            calibrate::run(args)
        }
        Command::Evaluate(args) => {
            init_logging(cli.verbose, "warn", LogFormat::Text);
            evaluate::run(args)
        }
        Command::Record(args) => {
            init_logging(cli.verbose, "info", LogFormat::Text);
            record::run(args)
        }
        // A service logs its progress by default, in the configured format.
        // Signal handlers come first: a SIGHUP while the configuration is read must not kill
        // the service.
        Command::Run(args) => match run::install_handlers()
            .and_then(|control| Ok((control, run::load_config(&args)?)))
        {
            Ok((control, cfg)) => {
                init_logging(cli.verbose, "info", cfg.logging.format);
                run::run(args, cfg, control)
            }
            Err(e) => {
                init_logging(cli.verbose, "info", LogFormat::Text);
                Err(e)
            }
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The error and its causes, each once (many name their cause themselves).
            let chain: &(dyn std::error::Error + 'static) = e.as_ref();
            eprintln!(
                "skycompass: error: {}",
                skycompass::error_text::chain(chain)
            );
            if e.downcast_ref::<UsageError>().is_some() {
                ExitCode::from(2)
            } else if e.downcast_ref::<dataset::Interrupted>().is_some() {
                ExitCode::from(130)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// Parses an RFC 3339 time (any offset) into UTC. A leap second (`23:59:60`) is clamped to
/// the last instant of second 59.
pub fn parse_time(s: &str) -> Result<DateTime<Utc>, String> {
    DateTime::parse_from_rfc3339(s)
        .map(|t| skycompass::geometry::sun::clamp_leap_second(t.with_timezone(&Utc)))
        .map_err(|e| {
            let local = s.parse::<chrono::NaiveDateTime>().is_ok();
            if local {
                format!("{s:?} has no time zone: add Z or an offset, like {s}Z or {s}+02:00")
            } else {
                format!("{s:?} is not an RFC 3339 time like 2026-06-21T09:00:00Z: {e}")
            }
        })
}

/// Parses a sky model name.
pub fn parse_model(s: &str) -> Result<ModelKind, String> {
    s.parse()
}

/// A comma-separated list of finite numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Floats(pub Vec<f64>);

/// Parses a comma-separated list of finite numbers.
pub fn parse_floats(s: &str) -> Result<Floats, String> {
    s.split(',')
        .map(|t| {
            let t = t.trim();
            match t.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(format!("{t:?} in {s:?} is not a finite number")),
            }
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Floats)
}

/// Parses a finite number.
pub fn parse_finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("{s:?} is not a finite number")),
    }
}

/// Parses a height above sea level in metres (the range of `[location] alt`).
pub fn parse_alt(s: &str) -> Result<f64, String> {
    let v = parse_finite(s)?;
    if (-1000.0..=100_000.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "altitude {} must be in [-1000, 100000] metres",
            s.trim()
        ))
    }
}

/// Parses a latitude in degrees.
pub fn parse_lat(s: &str) -> Result<f64, String> {
    let v = parse_finite(s)?;
    if (-90.0..=90.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("latitude {v} must be in [-90, 90] degrees"))
    }
}

/// Parses a longitude in degrees east; (180, 360] is normalised into (-180, 0].
pub fn parse_lon(s: &str) -> Result<f64, String> {
    let v = parse_finite(s)?;
    if (-180.0..=180.0).contains(&v) {
        Ok(v)
    } else if v > 180.0 && v <= 360.0 {
        Ok(v - 360.0)
    } else {
        Err(format!("longitude {v} must be in [-180, 360] degrees"))
    }
}
