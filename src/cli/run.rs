//! `skycompass run`: the long-running service. Signals and systemd integration live here; the
//! pipeline itself is `skycompass::service::daemon`.

use anyhow::Context;
use clap::Args;
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use skycompass::config::Config;
use skycompass::service::daemon::{self, Control, Hooks, RunOverrides};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Default configuration file of the service.
const DEFAULT_CONFIG: &str = "/etc/skycompass/skycompass.toml";

/// Arguments of `skycompass run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Configuration file (TOML; default /etc/skycompass/skycompass.toml). SIGHUP re-reads its
    /// tuning keys. With --replay and no --config, the default file is used when it exists and
    /// the documented defaults otherwise.
    #[arg(long, value_name = "PATH")]
    config: Option<PathBuf>,
    /// Replay this recording instead of the configured source (sets source.kind = "replay").
    #[arg(long, value_name = "MCAP")]
    replay: Option<PathBuf>,
    /// With a replay: play as fast as processing takes frames.
    #[arg(long)]
    fast: bool,
    /// Also print every frame's JSON line (class ATT) on standard output.
    #[arg(long)]
    stdout: bool,
    /// Stop with exit code 2 at the first frame whose expected attitude (recorded /ins/imu,
    /// or live $PASHR for tilt) is missing, instead of publishing it degraded (status V,
    /// reason `attitude`).
    #[arg(long)]
    strict: bool,
}

impl RunArgs {
    fn overrides(&self) -> RunOverrides {
        RunOverrides {
            replay: self.replay.clone(),
            fast: self.fast,
            stdout: self.stdout,
            strict: self.strict,
        }
    }

    /// The configuration file to read and re-read: `--config`; else, with `--replay`, the
    /// `skycompass.toml` beside the recording (as `simulate` and `record` users keep it) or
    /// the default file, when either exists; else the default file. None: the documented
    /// defaults.
    fn config_path(&self) -> Option<PathBuf> {
        if let Some(p) = &self.config {
            return Some(p.clone());
        }
        let default = PathBuf::from(DEFAULT_CONFIG);
        let Some(replay) = &self.replay else {
            return Some(default);
        };
        let beside = replay
            .parent()
            .map(|d| d.join("skycompass.toml"))
            .filter(|p| p.is_file());
        beside.or_else(|| default.is_file().then_some(default))
    }
}

/// Loads the configuration for `run`, with the command-line overrides applied.
pub fn load_config(args: &RunArgs) -> anyhow::Result<Config> {
    let mut cfg = match args.config_path() {
        Some(path) => Config::load(&path).map_err(|e| super::usage(e.to_string()))?,
        None => Config::bundled().map_err(|e| super::usage(e.to_string()))?,
    };
    if args.config.is_none() && args.replay.is_some() {
        match args.config_path() {
            Some(p) => eprintln!("skycompass: configuration {}", p.display()),
            None => eprintln!("skycompass: no configuration file; the documented defaults"),
        }
    }
    args.overrides().apply(&mut cfg);
    Ok(cfg)
}

/// Set by the panic hook: some thread of the service panicked.
static PANICKED: AtomicBool = AtomicBool::new(false);

/// Installs the service's signal handlers (SIGTERM and SIGINT stop, SIGHUP reloads) and a
/// panic hook that marks the process as failed. Called first thing, before the configuration
/// is read, so that an early SIGHUP cannot kill the process.
pub fn install_handlers() -> anyhow::Result<Arc<Control>> {
    let control = Arc::new(Control::default());
    for (signal, flag) in [
        (SIGHUP, &control.reload),
        (SIGTERM, &control.stop),
        (SIGINT, &control.stop),
    ] {
        signal_hook::flag::register(signal, flag.clone())
            .with_context(|| format!("installing the handler of signal {signal}"))?;
    }
    // A panicking thread (a publisher task, the source) must not leave the service exiting 0,
    // or systemd's Restart=on-failure would not restart it: the hook marks the failure and
    // asks the service to stop.
    let previous = std::panic::take_hook();
    let stop = control.stop.clone();
    std::panic::set_hook(Box::new(move |info| {
        PANICKED.store(true, Ordering::SeqCst);
        stop.store(true, Ordering::SeqCst);
        previous(info);
    }));
    Ok(control)
}

/// Runs the service until the source ends or SIGTERM/SIGINT.
pub fn run(args: RunArgs, cfg: Config, control: Arc<Control>) -> anyhow::Result<()> {
    // systemd: READY=1 once the configuration is loaded and the listeners are up, STATUS= with
    // the source's state, WATCHDOG=1 from the processing loop (at most twice per watchdog
    // period).
    let watchdog = sd_notify::watchdog_enabled().map(|period| period / 2);
    let last_ping = AtomicU64::new(0);
    let start = Instant::now();
    let ready = || {
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    };
    let status = |text: &str| {
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Status(text)]);
    };
    let alive = || {
        if let Some(period) = watchdog {
            let now = start.elapsed().as_millis() as u64;
            if now.saturating_sub(last_ping.load(Ordering::Relaxed)) >= period.as_millis() as u64 {
                last_ping.store(now, Ordering::Relaxed);
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
        }
    };
    let hooks = Hooks {
        ready: &ready,
        alive: &alive,
        status: &status,
    };
    let summary = daemon::run(cfg, args.config_path(), &args.overrides(), control, &hooks);
    if PANICKED.load(Ordering::SeqCst) {
        anyhow::bail!("a thread of the service panicked (see the log); stopped");
    }
    let summary = summary?;
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    tracing::info!(
        frames = summary.frames,
        solved = summary.solved,
        end = %summary.end,
        "daemon stopped"
    );
    match summary.end {
        skycompass::service::pipeline::EndReason::Failed(why) => {
            anyhow::bail!("source failed: {why}")
        }
        skycompass::service::pipeline::EndReason::Refused(why) => Err(super::usage(format!(
            "{why} (--strict; without it the frame is published degraded)"
        ))),
        _ => Ok(()),
    }
}
