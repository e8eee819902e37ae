//! `rigd`: the unattended capture daemon, and its demo.
use anyhow::Context;
use clap::Parser;
use rigd::config::DaemonConfig;
use rigd::control::AccessPolicy;
use rigd::daemon::{DaemonOptions, Outcome};
use rigd::engine::CaptureEngine;
use rigd::logs::{LogFormat, LogRing};
use rigd::notify::Notifier;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser)]
#[command(about = "The unattended capture daemon of the re-lighting rig")]
struct Args {
    /// Log format on stderr (json for journald).
    #[arg(long, value_enum, default_value_t = LogFormat::Text, global = true)]
    log_format: LogFormat,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Subcommand)]
enum Cmd {
    /// Run the daemon on a session directory (resuming it if it exists).
    Run(RunArgs),
}

#[derive(clap::Args)]
struct RunArgs {
    /// The session directory (journal, photographs, dataset, fields).
    #[arg(long)]
    session: PathBuf,
    /// The daemon's own settings (worker commands, health thresholds).
    #[arg(long)]
    daemon_config: Option<PathBuf>,
    /// The control socket (default: <session>/rigd.sock).
    #[arg(long, env = "RIGD_SOCKET")]
    socket: Option<PathBuf>,
    /// Rehearse: walk the dry-run plan of the daemon configuration without
    /// camera or monitor.
    #[arg(long)]
    dry_run: bool,
    /// Start capturing at once instead of waiting for `rigctl start`.
    #[arg(long)]
    start: bool,
    /// Exit once the capture and its workers are done.
    #[arg(long)]
    exit_when_done: bool,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let ring = LogRing::new(2000);
    rigd::logs::init(args.log_format, &ring);
    match args.cmd {
        Cmd::Run(run) => run_daemon(run, ring),
    }
}

fn run_daemon(args: RunArgs, ring: LogRing) -> anyhow::Result<()> {
    let config = match &args.daemon_config {
        Some(p) => DaemonConfig::load(p).map_err(anyhow::Error::msg)?,
        None => DaemonConfig::default(),
    };
    let engine: Arc<dyn CaptureEngine> = if args.dry_run {
        Arc::new(
            rigd::dryrun::DryRunEngine::open(config.dry_run.clone(), &args.session)
                .map_err(anyhow::Error::msg)?,
        )
    } else {
        anyhow::bail!("no capture engine selected: pass --dry-run to rehearse")
    };
    let mut opts = DaemonOptions::new(
        args.socket
            .clone()
            .unwrap_or_else(|| args.session.join("rigd.sock")),
    );
    opts.workers = config.workers.clone();
    opts.health = config.health.clone();
    opts.auto_start = args.start;
    opts.exit_when_done = args.exit_when_done;
    if let Some(group) = &config.control_group {
        let g = nix::unistd::Group::from_name(group)
            .with_context(|| format!("looking up control group {group:?}"))?
            .with_context(|| format!("control group {group:?} does not exist"))?;
        opts.policy = AccessPolicy { group: Some(g.gid) };
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let outcome = runtime.block_on(async move {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
        let shutdown = async move {
            tokio::select! {
                _ = term.recv() => tracing::info!("SIGTERM received"),
                _ = int.recv() => tracing::info!("SIGINT received"),
            }
        };
        rigd::daemon::run(engine, opts, Notifier::from_env(), ring, shutdown)
            .await
            .map_err(anyhow::Error::from)
    })?;
    match outcome {
        Outcome::Signalled => Ok(()),
        Outcome::Done {
            state,
            failed_workers,
        } => {
            if failed_workers.is_empty() {
                Ok(())
            } else {
                anyhow::bail!(
                    "capture {} but workers failed for: {}",
                    state.name(),
                    failed_workers
                        .iter()
                        .map(|s| s.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        }
    }
}
