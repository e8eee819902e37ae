//! `rig`: plan, capture and merge from the command line.

use anyhow::Context;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Capture engine of the hemicube re-lighting rig")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Shows the plan of a configuration: photographs, camera time, disk.
    Plan {
        /// Configuration file.
        #[arg(long)]
        config: PathBuf,
    },
    /// Captures (or resumes) a session.
    Capture {
        /// Configuration file.
        #[arg(long)]
        config: PathBuf,
        /// Session directory (created, or resumed).
        #[arg(long)]
        session: PathBuf,
        /// Run unattended: confirm every side without waiting (the
        /// simulated lab's operator moves the monitor) and stop, resumably,
        /// where only a person could go on. Required: `rig capture` has no
        /// way to reach an operator (run the capture under `rigd` for that).
        #[arg(long)]
        auto_confirm: bool,
        /// Merge every side after capture.
        #[arg(long)]
        merge: bool,
    },
    /// Merges one captured side into the session's dataset.
    MergeSide {
        /// Session directory.
        #[arg(long)]
        session: PathBuf,
        /// Side to merge.
        #[arg(long)]
        side: hemi::Side,
    },
    /// Serves as the gphoto2 camera host (started by the gphoto2 backend:
    /// one libgphoto2 call at a time, JSON lines on stdin/stdout).
    #[command(hide = true)]
    CameraHost,
}

fn main() -> anyhow::Result<()> {
    // The camera host answers on stdout: nothing else may print there, and
    // it parses no further arguments.
    if std::env::args().nth(1).as_deref() == Some(rig::gphoto2_backend::CAMERA_HOST_MODE) {
        return camera_gphoto2::host::serve_stdio().context("camera host");
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Plan { config } => {
            let cfg = rig::RigConfig::load(&config)?;
            print!("{}", rig::Plan::from_config(&cfg)?.summary());
        }
        Command::Capture {
            config,
            session,
            auto_confirm,
            merge,
        } => {
            if !auto_confirm {
                anyhow::bail!(
                    "rig capture cannot reach an operator, so it runs unattended only: pass --auto-confirm, or run the capture under rigd (`rigd run --config {} --session {}`), which asks through rigctl",
                    config.display(),
                    session.display()
                );
            }
            let cfg = rig::RigConfig::load(&config)?;
            std::fs::create_dir_all(&session)
                .with_context(|| format!("creating {}", session.display()))?;
            let plan = rig::Plan::from_config(&cfg)?;
            eprint!("{}", plan.summary());
            plan.check_disk(&session, &cfg)?;
            let s = rig::Session::open(&session, &cfg)?;
            // libgphoto2 keeps its settings under HOME: the session's own,
            // not the operator's (set after opening: not part of the plan).
            let mut cfg = cfg;
            if cfg.camera.backend == rig::config::CameraKind::Gphoto2
                && cfg.camera.gphoto2.home.is_none()
            {
                cfg.camera.gphoto2.home = Some(session.join("gphoto2"));
            }
            let devices = rig::backends::build(&cfg)?;
            let mut engine = rig::Engine::new(s, devices, auto_confirm);
            let outcome = engine.run()?;
            let status = engine.control().status();
            println!(
                "{}: {} photographs stored ({} this run), {} skipped, camera clock {:.2} h, {} recoveries",
                status.state.name(),
                status.shots_done,
                engine.shots_this_run(),
                status.shots_skipped,
                status.camera_clock_s / 3600.0,
                status.recoveries
            );
            if merge && outcome == rig::Outcome::Complete {
                for side in cfg.capture.sides.clone() {
                    rig::merge_side(engine.session(), side)?;
                }
            }
            match status.state {
                rig::RunState::Failed { reason, next_step } => {
                    anyhow::bail!("capture stopped: {reason}\nnext step: {next_step}")
                }
                rig::RunState::Finished => {}
                other => anyhow::bail!("capture ended {}", other.name()),
            }
        }
        Command::CameraHost => {
            camera_gphoto2::host::serve_stdio().context("camera host")?;
        }
        Command::MergeSide { session, side } => {
            let text = std::fs::read_to_string(session.join("config.toml"))
                .with_context(|| format!("{}: not a session directory", session.display()))?;
            let cfg = rig::RigConfig::from_session_toml_str(&text, &session.join("config.toml"))?;
            // The capture engine may own the session meanwhile: read only.
            let s = rig::Session::open_read_only(&session, &cfg)?;
            let entry = rig::merge_side(&s, side)?;
            println!("merged {side}: dark patches {:?}", entry.dark_patches);
        }
    }
    Ok(())
}
