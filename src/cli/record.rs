//! `skycompass record`: any configured source into an MCAP recording.

use anyhow::Context;
use clap::Args;
use signal_hook::consts::{SIGINT, SIGTERM};
use skycompass::service::daemon::{self, Control};
use std::path::PathBuf;
use std::sync::Arc;

/// Arguments of `skycompass record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Configuration file (TOML): its [source] is recorded.
    #[arg(long, value_name = "PATH")]
    config: PathBuf,
    /// The recording to write (MCAP).
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
    /// Stop after this many frames (default: until the source ends, SIGINT or SIGTERM).
    #[arg(long, value_name = "N")]
    frames: Option<u64>,
    /// Do not solve the frames (no /skycompass/heading).
    #[arg(long)]
    no_solve: bool,
}

/// Records until the limit, the end of the source or a signal; the file is always finished.
pub fn run(args: RecordArgs) -> anyhow::Result<()> {
    let cfg =
        skycompass::config::Config::load(&args.config).map_err(|e| super::usage(e.to_string()))?;
    let control = Arc::new(Control::default());
    for signal in [SIGTERM, SIGINT] {
        signal_hook::flag::register(signal, control.stop.clone())
            .with_context(|| format!("installing the handler of signal {signal}"))?;
    }
    let s = daemon::record(cfg, &args.out, args.frames, !args.no_solve, control)?;
    tracing::info!(
        out = %args.out.display(),
        frames = s.frames,
        attitudes = s.attitudes,
        attitudes_missing = s.attitudes_missing,
        headings = s.headings,
        dropped = s.dropped,
        end = %s.end,
        "recording finished"
    );
    match s.end {
        skycompass::service::pipeline::EndReason::Failed(why) => {
            anyhow::bail!("source failed: {why}")
        }
        _ => Ok(()),
    }
}
