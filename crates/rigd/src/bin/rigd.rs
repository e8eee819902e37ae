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
    /// The demo: a whole simulated scan through the daemon, ending with
    /// re-lit pictures, a contact sheet and a report in OUT.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
    },
    /// The relighting viewer: a session's fields under environment maps,
    /// in the browser.
    View(ViewArgs),
    /// Worker step: HDR-merge one captured side of a session into its dataset.
    MergeSide {
        /// Session directory.
        #[arg(long)]
        session: PathBuf,
        /// Side to merge.
        #[arg(long)]
        side: hemi::Side,
    },
    /// Worker step: fit one side of a dataset into a reflectance-field file.
    FitSide {
        /// Dataset directory (holding dataset.toml).
        #[arg(long)]
        dataset: PathBuf,
        /// Side to fit.
        #[arg(long)]
        side: hemi::Side,
        /// Output field file.
        #[arg(long)]
        out: PathBuf,
        /// Fit method (fast, paper, lightstage, ...).
        #[arg(long, default_value = "fast")]
        method: String,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// The session directory (journal, photographs, dataset, fields).
    #[arg(long)]
    session: PathBuf,
    /// The rig configuration (capture plan and devices).
    #[arg(long)]
    config: PathBuf,
    /// The daemon's own settings (worker commands, control group).
    #[arg(long)]
    daemon_config: Option<PathBuf>,
    /// The control socket (default: <session>/rigd.sock).
    #[arg(long, env = "RIGD_SOCKET")]
    socket: Option<PathBuf>,
    /// Rehearse: the configuration's own plan, taken by the simulated
    /// camera and monitor on the virtual clock (no hardware is opened).
    #[arg(long)]
    dry_run: bool,
    /// Start capturing at once instead of waiting for `rigctl start`.
    #[arg(long)]
    start: bool,
    /// Exit once the capture and its workers are done.
    #[arg(long)]
    exit_when_done: bool,
    /// Serve the web dashboard at this address (e.g. 127.0.0.1:8080; port
    /// 0 picks a free one), or on a Unix socket (unix:/run/rigd/web.sock,
    /// where the control socket's users act without the token); the URL
    /// with its token goes to <session>/rigd-web.url.
    #[arg(long)]
    web: Option<rigd::web::WebAddress>,
    #[command(flatten)]
    web_access: WebAccessArgs,
}

#[derive(clap::Args)]
struct WebAccessArgs {
    /// Allow a non-loopback web address; every request then needs the token.
    #[arg(long)]
    web_allow_remote: bool,
    /// The web token (at least 16 letters, digits, '-' or '_'); default: a
    /// fresh random one.
    #[arg(long, env = "RIGD_WEB_TOKEN", hide_env_values = true)]
    web_token: Option<String>,
}

impl WebAccessArgs {
    fn token(&self) -> anyhow::Result<rigd::web::Token> {
        match &self.web_token {
            Some(t) => rigd::web::Token::from_operator(t).map_err(anyhow::Error::msg),
            None => rigd::web::Token::generate().context("generating the web token"),
        }
    }
}

#[derive(clap::Args)]
struct ViewArgs {
    /// The session directory (fields from <session>/fields, ground truth
    /// from its config.toml when it is a virtual-lab session).
    #[arg(long)]
    session: PathBuf,
    /// Field files to show instead of every <session>/fields/*.rf.
    #[arg(long = "field")]
    fields: Vec<PathBuf>,
    /// A directory of environment maps (.exr, .hdr) besides the virtual
    /// lab's procedural ones.
    #[arg(long)]
    env_dir: Option<PathBuf>,
    /// The address to serve at (port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:8090")]
    listen: std::net::SocketAddr,
    #[command(flatten)]
    web_access: WebAccessArgs,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let ring = LogRing::new(2000);
    rigd::logs::init(args.log_format, &ring);
    match args.cmd {
        Cmd::Run(run) => run_daemon(run, ring),
        #[cfg(feature = "sim")]
        Cmd::Demo { out } => {
            let exe = std::env::current_exe().context("locating the rigd executable")?;
            let report = rigd::demo::run(&out, &exe)?;
            print!("{}", rigd::demo::markdown(&report));
            println!("\nreport: {}", report.report_path.display());
            println!("html report: {}", report.html_path.display());
            println!(
                "live viewer: {} view --session {} (prints the URL to open)",
                exe.display(),
                out.join("session").display()
            );
            Ok(())
        }
        #[cfg(not(feature = "sim"))]
        Cmd::Demo { out } => anyhow::bail!(
            "the demo runs in the virtual lab, which this build leaves out: build rigd with the \
             `sim` cargo feature (`--features sim`) to write {}",
            out.display()
        ),
        Cmd::View(view) => run_viewer(view),
        Cmd::MergeSide { session, side } => {
            let entry = rigd::steps::merge_side(&session, side).unwrap_or_else(|e| step_failed(e));
            println!("merged {side}: dark patches {:?}", entry.dark_patches);
            Ok(())
        }
        Cmd::FitSide {
            dataset,
            side,
            out,
            method,
        } => {
            fit::worker::reuse_freed_memory();
            let line = rigd::steps::fit_side(&dataset, side, &out, &method)
                .unwrap_or_else(|e| step_failed(e));
            println!("{line}");
            Ok(())
        }
    }
}

/// A worker step's failure: the supervisor shows a failed worker's last
/// line of output, which must be the whole account: one line, without a
/// chain of causes or the backtrace anyhow adds when RUST_BACKTRACE is set.
fn step_failed(e: rigd::steps::StepError) -> ! {
    eprintln!("Error: {e}");
    std::process::exit(1)
}

fn run_viewer(args: ViewArgs) -> anyhow::Result<()> {
    use rigd::web::{access::Gate, viewer};
    let gate = Gate {
        allow_remote: args.web_access.web_allow_remote,
        token: args.web_access.token()?,
    };
    let opts = viewer::ViewerOptions {
        session: args.session.clone(),
        fields: args.fields.clone(),
        env_dir: args.env_dir.clone(),
        token: gate.token.clone(),
        allow_remote: gate.allow_remote,
    };
    let v = std::sync::Arc::new(viewer::Viewer::open(&opts)?);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let listener = rigd::web::bind(args.listen, gate.allow_remote).await?;
        let local = listener.local_addr()?;
        println!("viewer: {}", rigd::web::url(local, &gate.token));
        use std::io::Write;
        std::io::stdout().flush()?;
        tokio::select! {
            _ = viewer::serve(listener, v, gate) => {}
            _ = tokio::signal::ctrl_c() => tracing::info!("viewer stopping"),
        }
        Ok(())
    })
}

fn run_daemon(args: RunArgs, ring: LogRing) -> anyhow::Result<()> {
    let config = match &args.daemon_config {
        Some(p) => DaemonConfig::load(p)?,
        None => DaemonConfig::default(),
    };
    let engine: Arc<dyn CaptureEngine> = Arc::new(if args.dry_run {
        rigd::rig_engine::RigEngine::rehearse(&args.config, &args.session)?
    } else {
        rigd::rig_engine::RigEngine::open(&args.config, &args.session)?
    });
    let mut opts = DaemonOptions::new(
        args.socket
            .clone()
            .unwrap_or_else(|| args.session.join("rigd.sock")),
    );
    opts.workers = config.workers.clone();
    opts.auto_start = args.start;
    opts.exit_when_done = args.exit_when_done;
    if let Some(addr) = args.web {
        opts.web = Some(rigd::web::WebOptions {
            addr,
            allow_remote: args.web_access.web_allow_remote,
            token: args.web_access.token()?,
        });
    }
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
            if let rigd::RunState::Failed { reason, next_step } = &state {
                anyhow::bail!("capture stopped: {reason}\nnext step: {next_step}");
            }
            if state == rigd::RunState::Aborted {
                anyhow::bail!(
                    "capture aborted by the operator; to go on with it, {}",
                    rig::RESUME_HINT
                );
            }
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
