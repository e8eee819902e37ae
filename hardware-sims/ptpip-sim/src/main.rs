//! `ptpip-sim`: serve a simulated PTP/IP camera on 127.0.0.1.

use anyhow::{bail, Context, Result};
use clap::Parser;
use devices::{ImageFormat, ScreenFile};
use ptpip_sim::{
    DirectViewRenderer, ServerConfig, ShotRenderer, SimCamera, SimConfig, SimServer, VlabRenderer,
};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "A PTP/IP camera simulator for libgphoto2 (\"PTP/IP Camera\" on 127.0.0.1)")]
struct Args {
    /// Command port (0: any free port, printed on start).
    #[arg(long, default_value_t = 15740)]
    port: u16,
    /// Event port; defaults to the command port (use `ptpip:127.0.0.1:P:P`).
    #[arg(long)]
    event_port: Option<u16>,
    /// Screen file published by the simulated display (what the monitor shows).
    #[arg(long)]
    screen_file: PathBuf,
    /// Protocol personality: `generic` (plain PTP, "PTP/IP Camera") or
    /// `canon-eos` (a Canon EOS 5D Mark II speaking the EOS extension).
    #[arg(long, default_value = "generic")]
    vendor: String,
    /// Model name (default: by personality).
    #[arg(long)]
    model: Option<String>,
    /// What a capture writes: jpeg, raw or raw-plus-jpeg.
    #[arg(long, default_value = "jpeg")]
    format: String,
    /// How shots are rendered: `vlab` (the virtual lab's scene, CRT and DSLR
    /// models) or `direct` (a camera looking straight at the monitor).
    #[arg(long, default_value = "vlab")]
    renderer: String,
    /// The lab to stand in (`vlab`): a spec file the rig's simulated display
    /// writes beside its screen file (`[display] screen_file = "F"` writes
    /// `F.lab.json`), read at the first shot and whenever it changes; the
    /// camera then sees what the rig's lab would, aimed where the screen
    /// file says. Without it, the lab of the flags below.
    #[arg(long, conflicts_with_all = ["scene", "monitor_resolution", "camera_resolution", "samples"])]
    lab: Option<PathBuf>,
    /// Scene file for the virtual lab (default: the lab's built-in scene).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Monitor resolution of the lab, WxH (must match what the display shows).
    #[arg(long, default_value = "64x48")]
    monitor_resolution: String,
    /// Camera image size, WxH.
    #[arg(long, default_value = "96x64")]
    camera_resolution: String,
    /// Sub-pixel samples of the light-transport precomputation.
    #[arg(long, default_value_t = 2)]
    samples: u32,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Card capacity in bytes.
    #[arg(long, default_value_t = 8 << 30)]
    card_bytes: u64,
    /// Files per folder before roll-over to the next folder.
    #[arg(long, default_value_t = 9999)]
    files_per_folder: u32,
    /// Processing time after the exposure, in milliseconds.
    #[arg(long, default_value_t = 200)]
    overhead_ms: u64,
    /// Wall-clock seconds waited per second of exposure (1: a real
    /// shutter; 0: only the processing time, for quick test scans).
    #[arg(long, default_value_t = 1.0)]
    shutter_time_scale: f64,
    /// Auto power off after this many seconds without a request (0: never).
    #[arg(long, default_value_t = 0.0)]
    auto_power_off_s: f64,
    /// Battery level in percent.
    #[arg(long, default_value_t = 87)]
    battery: u8,
    /// Fault: the first N captures answer Device Busy.
    #[arg(long, default_value_t = 0)]
    busy: u32,
    /// Fault: delay every reply by this many milliseconds (< 2000).
    #[arg(long, default_value_t = 0)]
    slow_ms: u64,
    /// Fault: the first capture drops the connection.
    #[arg(long)]
    drop_first_capture: bool,
    /// Fault: the first capture never sends its events.
    #[arg(long)]
    hang_first_capture: bool,
    /// Fault: the first capture sends CaptureComplete and no file.
    #[arg(long)]
    complete_without_file: bool,
    /// Fault: the card is full.
    #[arg(long)]
    card_full: bool,
    /// Canon EOS fault: the chance per release that the capture target
    /// flips to internal RAM.
    #[arg(long, default_value_t = 0.0)]
    target_to_ram_rate: f64,
    /// Canon EOS fault: milliseconds after a release during which a full
    /// press answers Device Busy.
    #[arg(long, default_value_t = 0)]
    busy_after_release_ms: u64,
    /// Canon EOS fault: the chance per release that the body drops off
    /// until power-cycled (give --power-switch).
    #[arg(long, default_value_t = 0.0)]
    vanish_rate: f64,
    /// The file whose appearance switches a dropped-off body on again.
    #[arg(long)]
    power_switch: Option<PathBuf>,
    /// Canon EOS: the lens is on AF (the body focuses at each half press).
    #[arg(long)]
    lens_af: bool,
    /// Canon EOS: the host may change the focus mode (else the lens switch owns it).
    #[arg(long)]
    focus_mode_settable: bool,
    /// Canon EOS fault (lens on AF): the chance per full press that no focus is found.
    #[arg(long, default_value_t = 0.0)]
    focus_fail_rate: f64,
    /// Canon EOS fault: the chance per shot that the ISO or drive mode drifts.
    #[arg(long, default_value_t = 0.0)]
    drift_rate: f64,
    /// Fault: one host at a time; a second is refused while one is connected.
    #[arg(long)]
    exclusive: bool,
    /// Seed of the fault draws.
    #[arg(long, default_value_t = 1)]
    fault_seed: u64,
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let format = check_args(&args)?;
    let renderer = renderer(&args)?;
    let base = match args.vendor.as_str() {
        "generic" => SimConfig::default(),
        "canon-eos" => SimConfig::canon_eos(),
        other => bail!("--vendor {other}: expected generic or canon-eos"),
    };
    let model = args.model.clone().unwrap_or_else(|| base.model.clone());
    let camera = SimCamera::new(
        SimConfig {
            model,
            format,
            card_capacity_bytes: args.card_bytes,
            files_per_folder: args.files_per_folder.max(1),
            capture_overhead: Duration::from_millis(args.overhead_ms),
            shutter_time_scale: args.shutter_time_scale,
            battery_percent: args.battery,
            auto_power_off: (args.auto_power_off_s.is_finite() && args.auto_power_off_s > 0.0)
                .then(|| Duration::from_secs_f64(args.auto_power_off_s)),
            lens_af: args.lens_af,
            focus_mode_settable: args.focus_mode_settable,
            power_switch: args.power_switch.clone(),
            fault_seed: args.fault_seed,
            ..base
        },
        renderer,
    );
    {
        let f = camera.faults();
        let mut f = f.lock().unwrap_or_else(|e| e.into_inner());
        f.busy_captures = args.busy;
        f.slow = Duration::from_millis(args.slow_ms);
        f.drop_next_capture = args.drop_first_capture;
        f.hang_next_capture = args.hang_first_capture;
        f.complete_without_file = args.complete_without_file;
        f.card_full = args.card_full;
        f.target_to_ram_rate = args.target_to_ram_rate;
        f.busy_after_release = Duration::from_millis(args.busy_after_release_ms);
        f.vanish_rate = args.vanish_rate;
        f.focus_fail_rate = args.focus_fail_rate;
        f.drift_rate = args.drift_rate;
        f.exclusive = args.exclusive;
    }
    let server = SimServer::start(
        camera,
        ServerConfig {
            port: args.port,
            event_port: args.event_port,
        },
    )
    .with_context(|| format!("listening on 127.0.0.1:{}", args.port))?;
    // The port line is what scripts wait for.
    println!("ptpip-sim listening on {}", server.gphoto_port());
    server.wait();
    Ok(())
}

/// The arguments checked before anything starts; the body's format.
fn check_args(args: &Args) -> Result<ImageFormat> {
    let format = match args.format.as_str() {
        "jpeg" => ImageFormat::Jpeg,
        "raw" => ImageFormat::Raw,
        "raw-plus-jpeg" => ImageFormat::RawPlusJpeg,
        other => bail!("--format {other}: expected jpeg, raw or raw-plus-jpeg"),
    };
    if args.slow_ms >= 2000 {
        bail!(
            "--slow-ms {}: libgphoto2 gives up on a reply after about 2500 ms; use < 2000",
            args.slow_ms
        );
    }
    for (flag, rate) in [
        ("--target-to-ram-rate", args.target_to_ram_rate),
        ("--vanish-rate", args.vanish_rate),
        ("--focus-fail-rate", args.focus_fail_rate),
        ("--drift-rate", args.drift_rate),
    ] {
        if !(0.0..=1.0).contains(&rate) {
            bail!("{flag} {rate}: a chance, 0..=1");
        }
    }
    if args.vanish_rate > 0.0 && args.power_switch.is_none() {
        bail!(
            "--vanish-rate needs --power-switch FILE: the body comes back only when FILE appears"
        );
    }
    if args.battery > 100 {
        bail!("--battery {}: a percentage, 0..=100", args.battery);
    }
    Ok(format)
}

/// The renderer the arguments name.
fn renderer(args: &Args) -> Result<Arc<dyn ShotRenderer>> {
    let screen = Arc::new(ScreenFile::new(&args.screen_file));
    let (cw, ch) = parse_size("--camera-resolution", &args.camera_resolution)?;
    let scratch = std::env::temp_dir().join(format!("ptpip-sim-{}", std::process::id()));
    let renderer: Arc<dyn ShotRenderer> = match args.renderer.as_str() {
        "vlab" if args.lab.is_some() => Arc::new(VlabRenderer::from_spec_file(
            args.lab.clone().unwrap_or_default(),
            screen,
            args.seed,
            scratch,
        )),
        "vlab" => {
            let (mw, mh) = parse_size("--monitor-resolution", &args.monitor_resolution)?;
            let scene = match &args.scene {
                Some(p) => {
                    vlab::Scene::load(p).with_context(|| format!("scene {}", p.display()))?
                }
                None => vlab::Scene::default_scene(),
            };
            let mut cube = hemi::Hemicube::default().with_monitor_resolution(mw, mh);
            cube.camera.width = cw;
            cube.camera.height = ch;
            let opts = vlab::TransportOptions {
                samples: args.samples,
                ..Default::default()
            };
            tracing::info!("precomputing the lab's light transport");
            let transport = vlab::Transport::precompute(&scene, &cube, &opts)
                .context("light transport precomputation")?;
            Arc::new(VlabRenderer::new(
                Arc::new(vlab::Lab::new(
                    transport,
                    vlab::Crt::new(vlab::CrtParams::default()).context("CRT model")?,
                    vlab::Dslr::new(vlab::DslrParams::default()).context("DSLR model")?,
                )),
                screen,
                args.seed,
                scratch,
            ))
        }
        "direct" if args.lab.is_some() => bail!("--lab: only the `vlab` renderer stands in a lab"),
        "direct" => Arc::new(DirectViewRenderer::new(screen, cw, ch)),
        other => bail!("--renderer {other}: expected vlab or direct"),
    };
    Ok(renderer)
}

fn parse_size(flag: &str, text: &str) -> Result<(u32, u32)> {
    let (w, h) = text
        .split_once('x')
        .with_context(|| format!("{flag} {text}: expected WxH, e.g. 64x48"))?;
    let w: u32 = w
        .trim()
        .parse()
        .with_context(|| format!("{flag} {text}: bad width"))?;
    let h: u32 = h
        .trim()
        .parse()
        .with_context(|| format!("{flag} {text}: bad height"))?;
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        bail!("{flag} {text}: each side must be 1..=8192");
    }
    Ok((w, h))
}
