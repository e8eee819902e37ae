//! Runs a photodiode or photometer simulator on a pseudo-terminal, lit by
//! an X screen or a screen file, until interrupted.

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use devices::{ScreenFile, ScreenSource, SystemClock};
use display_x11::{OutputSelector, XScreen};
use hemi::{PixelRect, Side};
use serial_sims::{spawn_photodiode, spawn_photometer, PhotodiodeSimConfig, PhotometerSimConfig};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Kind {
    Photodiode,
    Photometer,
}

/// Simulated serial light sensor on a pseudo-terminal.
#[derive(Parser, Debug)]
struct Args {
    /// Which device to simulate.
    kind: Kind,
    /// Watch this X display's framebuffer (`:1`).
    #[arg(long, conflicts_with = "screen_file")]
    x_display: Option<String>,
    /// Output of the X display to watch (name or index).
    #[arg(long, default_value = "0")]
    output: String,
    /// Watch a screen file written by a simulated display instead.
    #[arg(long)]
    screen_file: Option<PathBuf>,
    /// CRT parameters (TOML, the virtual lab's `CrtParams`); defaults if absent.
    #[arg(long)]
    crt: Option<PathBuf>,
    /// Keep a symbolic link to the slave at this path.
    #[arg(long)]
    link: Option<PathBuf>,
    /// Photodiode lag after a picture change, ms.
    #[arg(long, default_value_t = 25)]
    lag_ms: u64,
    /// Photodiode region `x0,y0,x1,y1` in screen pixels.
    #[arg(long, default_value = "0,0,32,32")]
    region: String,
}

fn parse_rect(s: &str) -> Result<PixelRect> {
    let v: Vec<u32> = s
        .split(',')
        .map(|p| p.trim().parse::<u32>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("--region `{s}`: expected x0,y0,x1,y1"))?;
    anyhow::ensure!(
        v.len() == 4 && v[0] < v[2] && v[1] < v[3],
        "--region `{s}`: expected x0,y0,x1,y1 with x0 < x1, y0 < y1"
    );
    Ok(PixelRect {
        x0: v[0],
        y0: v[1],
        x1: v[2],
        y1: v[3],
    })
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let screen: Arc<dyn ScreenSource> = match (&args.x_display, &args.screen_file) {
        (_, Some(file)) => Arc::new(ScreenFile::new(file)),
        (display, None) => {
            let output: OutputSelector = args.output.parse().expect("infallible");
            Arc::new(
                XScreen::open(display.as_deref(), &output, Side::Back)
                    .context("watching the X screen")?,
            )
        }
    };
    let params: vlab::CrtParams = match &args.crt {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => vlab::CrtParams::default(),
    };
    let crt = Arc::new(vlab::Crt::new(params).context("CRT parameters")?);
    let clock = Arc::new(SystemClock::default());
    let handle = match args.kind {
        Kind::Photodiode => spawn_photodiode(
            PhotodiodeSimConfig {
                region: parse_rect(&args.region)?,
                lag: Duration::from_millis(args.lag_ms),
                ..PhotodiodeSimConfig::default()
            },
            screen,
            crt,
            clock,
            args.link.clone(),
        ),
        Kind::Photometer => spawn_photometer(
            PhotometerSimConfig::default(),
            screen,
            crt,
            clock,
            args.link.clone(),
        ),
    }
    .context("starting the simulator")?;
    // The path on stdout, alone, so scripts can read it.
    println!("{}", handle.path().display());
    eprintln!(
        "{:?} simulator on {} (Ctrl-C to stop)",
        args.kind,
        handle.slave_path().display()
    );
    loop {
        std::thread::park();
    }
}
