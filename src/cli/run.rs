//! `skycompass run`: the long-running service. Signals and systemd integration live here; the
//! pipeline itself is `skycompass::daemon`.

use anyhow::Context;
use clap::Args;
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use skycompass::config::Config;
use skycompass::daemon::{self, Control};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Default configuration file of the service.
const DEFAULT_CONFIG: &str = "/etc/skycompass/skycompass.toml";

/// Arguments of `skycompass run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Configuration file (TOML). SIGHUP re-reads its tuning keys.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_CONFIG)]
    config: PathBuf,
    /// Replay this recording instead of the configured source (sets source.kind = "replay").
    #[arg(long, value_name = "MCAP")]
    replay: Option<PathBuf>,
    /// With a replay: play as fast as processing takes frames.
    #[arg(long)]
    fast: bool,
    /// Also print every frame's JSON line (class ATT) on standard output.
    #[arg(long)]
    stdout: bool,
}

/// Loads the configuration for `run`, with the command-line overrides applied.
pub fn load_config(args: &RunArgs) -> anyhow::Result<Config> {
    let mut cfg = Config::load(&args.config).map_err(|e| super::usage(e.to_string()))?;
    if let Some(path) = &args.replay {
        cfg.source.kind = skycompass::daemon_config::SourceKind::Replay;
        cfg.source.replay.path = Some(path.clone());
    }
    if args.fast {
        cfg.source.replay.speed = skycompass::daemon_config::ReplaySpeed::Fast;
    }
    if args.stdout {
        cfg.publish.stdout = true;
    }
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
    // systemd: READY=1 once the source delivers, WATCHDOG=1 from the processing loop (at most
    // twice per watchdog period).
    let watchdog = sd_notify::watchdog_enabled().map(|period| period / 2);
    let last_ping = AtomicU64::new(0);
    let start = Instant::now();
    let on_ready = || {
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        tracing::info!("first frame processed; service ready");
    };
    let on_alive = || {
        if let Some(period) = watchdog {
            let now = start.elapsed().as_millis() as u64;
            if now.saturating_sub(last_ping.load(Ordering::Relaxed)) >= period.as_millis() as u64 {
                last_ping.store(now, Ordering::Relaxed);
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
        }
    };
    let summary = daemon::run(
        cfg,
        Some(args.config.clone()),
        control,
        &on_ready,
        &on_alive,
    );
    if PANICKED.load(Ordering::SeqCst) {
        anyhow::bail!("a thread of the service panicked (see the log); stopped");
    }
    let summary = summary?;
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    tracing::info!(
        frames = summary.frames,
        solved = summary.solved,
        end = ?summary.end,
        "daemon stopped"
    );
    match summary.end {
        skycompass::pipeline::EndReason::Failed(why) => anyhow::bail!("source failed: {why}"),
        _ => Ok(()),
    }
}
