//! The `hdr` command: calibrate a response curve, merge brackets to EXR,
//! plan brackets. All logic lives in the library.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use hdr::{
    plan_bracket_with, read_bracket, CalibrateOptions, CurveMethod, MergeOptions, PlanOptions,
    RadianceStats, ReadOptions, ResponseCurve, SensorNoise, Weighting,
};
use hemi::image::ExrPrecision;
use hemi::ShutterSpeed;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(
    name = "hdr",
    version,
    about = "Merge bracketed exposures into linear radiance (OpenEXR)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Recover the camera response from a bracket of 8-bit shots and save it.
    Calibrate {
        /// Curve file to write (JSON).
        #[arg(long)]
        out: PathBuf,
        /// `debevec` (default, the more exact here) or `robertson`.
        #[arg(long, default_value = "debevec")]
        method: String,
        /// Samples per level, channel and shot.
        #[arg(long, default_value_t = CalibrateOptions::default().samples_per_level)]
        samples: usize,
        /// Smoothness weight (default: 100 for Debevec–Malik, 4 for
        /// Robertson's prior).
        #[arg(long)]
        smoothness: Option<f64>,
        /// Curve id (default: derived from the method and values).
        #[arg(long)]
        id: Option<String>,
        /// Rounds of re-estimating the exposure times during recovery
        /// (0 trusts the nominal times).
        #[arg(long, default_value_t = CalibrateOptions::default().refine_rounds)]
        refine_rounds: usize,
        /// Picture of the curve (default: OUT with .png).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// A linear (raw) bracket of the same scene at the same speeds
        /// (comma-separated files, or a folder of `.tiff`): its measured
        /// exposure times pin the curve's exponent, which 8-bit data alone
        /// cannot (a trend of the shutter errors would tilt every merge).
        #[arg(long, value_delimiter = ',')]
        ratios_from: Vec<PathBuf>,
        #[command(flatten)]
        input: InputArgs,
    },
    /// Merge a bracket into one EXR with a relative-variance channel.
    Merge {
        /// EXR file to write.
        #[arg(long)]
        out: PathBuf,
        /// Response curve for 8-bit shots (from `hdr calibrate`).
        #[arg(long)]
        curve: Option<PathBuf>,
        /// `noise` (inverse variance) or `hat` (Debevec–Malik, for comparison).
        #[arg(long, default_value = "noise")]
        weights: String,
        /// Store colour as half floats (values above 65504 are clamped, with a warning).
        #[arg(long)]
        half: bool,
        /// Trust the nominal exposure times instead of estimating the ratios.
        #[arg(long)]
        nominal: bool,
        /// Preview picture (default: OUT with .png).
        #[arg(long)]
        preview: Option<PathBuf>,
        /// Confidence picture (black measured, blue dark, red saturated).
        #[arg(long)]
        confidence: Option<PathBuf>,
        #[command(flatten)]
        noise: NoiseArgs,
        #[command(flatten)]
        input: InputArgs,
    },
    /// Plan the fewest exposures that reach a target SNR over a radiance range.
    Plan {
        /// Target signal-to-noise ratio.
        #[arg(long, default_value_t = 20.0)]
        snr: f64,
        /// A previous merge (.exr) or a metering shot.
        #[arg(long, conflicts_with = "range")]
        from: Option<PathBuf>,
        /// Radiance range `MIN:MAX` (full-scale fraction per second).
        #[arg(long)]
        range: Option<String>,
        /// Response curve, when `--from` is an 8-bit metering shot.
        #[arg(long)]
        curve: Option<PathBuf>,
        /// Exposure time of the metering shot if it has no metadata.
        #[arg(long)]
        time: Option<String>,
        /// Allowed speeds: `FAST..SLOW` labels or a comma list.
        #[arg(long, default_value = "1/4000..30")]
        speeds: String,
        /// ISO of the planned bracket.
        #[arg(long)]
        iso: Option<u32>,
        /// Stops added above a metering shot's saturated pixels.
        #[arg(long, default_value_t = 3.0)]
        headroom: f64,
        /// Print the plan as JSON.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        noise: NoiseArgs,
    },
}

#[derive(Args)]
struct InputArgs {
    /// Exposure times, one per shot, comma-separated (`1/125,1/30,0.5`);
    /// labels of the camera's set mean their nominal time (1/125 = 2^-7 s).
    #[arg(long)]
    times: Option<String>,
    /// Black level (DN) for linear input, overriding metadata.
    #[arg(long)]
    black: Option<f32>,
    /// White level (DN) for linear input, overriding metadata.
    #[arg(long)]
    white: Option<f32>,
    /// The shots, in any order.
    #[arg(required = true)]
    shots: Vec<PathBuf>,
}

#[derive(Args)]
struct NoiseArgs {
    /// Electrons at full scale at ISO 100.
    #[arg(long, default_value_t = SensorNoise::default().full_well_e)]
    full_well: f64,
    /// Read noise in electrons.
    #[arg(long, default_value_t = SensorNoise::default().read_noise_e)]
    read_noise: f64,
}

impl NoiseArgs {
    fn noise(&self) -> SensorNoise {
        SensorNoise {
            full_well_e: self.full_well,
            read_noise_e: self.read_noise,
        }
    }
}

fn parse_times(text: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|t| {
            hdr::shot::parse_seconds(t)
                .with_context(|| format!("--times: `{t}` is not an exposure time"))
        })
        .collect()
}

fn read_input(input: &InputArgs) -> Result<Vec<hdr::Shot>> {
    let times = input.times.as_deref().map(parse_times).transpose()?;
    let options = ReadOptions {
        black_level: input.black,
        white_level: input.white,
        ..Default::default()
    };
    let bar = indicatif::ProgressBar::new_spinner()
        .with_message(format!("reading {} shots", input.shots.len()));
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    let shots = read_bracket(&input.shots, times.as_deref(), &options);
    bar.finish_and_clear();
    Ok(shots?)
}

/// Extensions of the files a folder given to `--ratios-from` stands for:
/// camera raws and plain 16-bit TIFF.
const RAW_EXTENSIONS: [&str; 7] = ["dng", "cr2", "cr3", "nef", "arw", "tiff", "tif"];

/// `--ratios-from`: files as given, a folder stands for its raw files.
fn expand_reference(given: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut paths = Vec::new();
    for p in given {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("--ratios-from: reading {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| {
                    f.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| RAW_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
                })
                .collect();
            if found.is_empty() {
                bail!(
                    "--ratios-from: {} holds no raw files ({})",
                    p.display(),
                    RAW_EXTENSIONS.map(|e| format!(".{e}")).join(", ")
                );
            }
            found.sort();
            paths.extend(found);
        } else {
            paths.push(p.clone());
        }
    }
    Ok(paths)
}

fn parse_speeds(text: &str) -> Result<Vec<ShutterSpeed>> {
    let label = |s: &str| {
        ShutterSpeed::from_label(s)
            .with_context(|| format!("--speeds: `{s}` is not a shutter speed of the camera's set"))
    };
    if let Some((a, b)) = text.split_once("..") {
        let (a, b) = (label(a)?, label(b)?);
        let (lo, hi) = (a.min(b), a.max(b));
        Ok(ShutterSpeed::all()
            .filter(|s| *s >= lo && *s <= hi)
            .collect())
    } else {
        text.split(',').map(label).collect()
    }
}

/// `println!` that returns the write error instead of panicking, so a closed
/// pipe (`hdr plan ... | head`) ends the command quietly.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)?;
    }};
}

/// Whether the error is a write to a pipe whose reader has gone.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn with_ext(path: &Path, ext: &str) -> PathBuf {
    path.with_extension(ext)
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "hdr=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(Cli::parse()) {
        if is_broken_pipe(&e) {
            // The reader stopped reading (`| head`): nothing more to say.
            std::process::exit(0);
        }
        eprintln!("error: {e}");
        for cause in e.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Calibrate {
            out,
            method,
            samples,
            smoothness,
            id,
            refine_rounds,
            plot,
            ratios_from,
            input,
        } => {
            let shots = read_input(&input)?;
            let method = method.parse::<CurveMethod>()?;
            let defaults = CalibrateOptions::default();
            let options = CalibrateOptions {
                method,
                samples_per_level: samples,
                smoothness: smoothness.unwrap_or(defaults.smoothness),
                robertson_smoothness: smoothness.unwrap_or(defaults.robertson_smoothness),
                id,
                refine_rounds,
                ..defaults
            };
            calibrate(&shots, &ratios_from, &options, &out, plot)
        }
        Command::Merge {
            out,
            curve,
            weights,
            half,
            nominal,
            preview,
            confidence,
            noise,
            input,
        } => {
            let shots = read_input(&input)?;
            let curve = curve.map(|p| ResponseCurve::load(&p)).transpose()?;
            let options = MergeOptions {
                weighting: weights.parse::<Weighting>()?,
                noise: noise.noise(),
                estimate_ratios: !nominal,
                ..Default::default()
            };
            let outputs = MergeOutputs {
                out,
                half,
                preview,
                confidence,
            };
            merge(shots, curve.as_ref(), &options, outputs)
        }
        Command::Plan {
            snr,
            from,
            range,
            curve,
            time,
            speeds,
            iso,
            headroom,
            json,
            noise,
        } => {
            let noise = noise.noise();
            let metering = Metering {
                from,
                range,
                curve,
                time,
                headroom,
            };
            let stats = radiance_stats(metering, &noise)?;
            let options = PlanOptions {
                iso,
                ..Default::default()
            };
            let plan = plan_bracket_with(&stats, &noise, snr, &parse_speeds(&speeds)?, &options)?;
            if json {
                say!("{}", serde_json::to_string_pretty(&plan)?);
                return Ok(());
            }
            print_plan(&stats, &plan, snr)
        }
    }
}

/// `hdr calibrate`: recovers the response curve from the shots (its
/// exponent pinned by the linear bracket `ratios_from`, when given), saves
/// it with its plot and says how many levels were never observed.
fn calibrate(
    shots: &[hdr::Shot],
    ratios_from: &[PathBuf],
    options: &CalibrateOptions,
    out: &Path,
    plot: Option<PathBuf>,
) -> Result<()> {
    let curve = if ratios_from.is_empty() {
        ResponseCurve::recover(shots, options)?
    } else {
        let paths = expand_reference(ratios_from)?;
        let reference = read_bracket(&paths, None, &ReadOptions::default())
            .context("reading the --ratios-from bracket")?;
        ResponseCurve::recover_with_linear_reference(shots, &reference, options)?
    };
    let mut curve = curve;
    // Two shots at one exposure measure the camera's 8-bit noise, which
    // the curve then carries into every merge.
    if let Some((a, b)) = repeated_pair(shots) {
        match hdr::MeasuredNoise::measure(a, b, &curve, 2, 250) {
            Ok(noise) => {
                say!(
                    "noise measured from {} and {}: encoding {:.2} levels (R,G,B {:.2?}), shot {:.2e}",
                    a.path.display(),
                    b.path.display(),
                    noise.encoding[1].sqrt(),
                    noise.encoding.map(f64::sqrt),
                    noise.shot[1]
                );
                curve.noise = Some(noise);
            }
            Err(e) => say!("noise not measured ({e}): merges will state the sensor model's noise"),
        }
    }
    curve.save(out)?;
    let plot = plot.unwrap_or_else(|| with_ext(out, "png"));
    curve.write_plot_png(&plot)?;
    let unobserved: Vec<usize> = curve
        .observed
        .iter()
        .map(|o| o.iter().filter(|k| **k == 0).count())
        .collect();
    say!(
        "curve {} ({} shots) written to {} (plot {})",
        curve.id,
        shots.len(),
        out.display(),
        plot.display()
    );
    say!("levels filled in (never observed) per channel R,G,B: {unobserved:?}");
    Ok(())
}

/// The first two shots taken at one exposure (time, ISO and aperture), if
/// any.
fn repeated_pair(shots: &[hdr::Shot]) -> Option<(&hdr::Shot, &hdr::Shot)> {
    shots.iter().enumerate().find_map(|(i, a)| {
        shots[i + 1..]
            .iter()
            .find(|b| a.exposure.alike(&b.exposure))
            .map(|b| (a, b))
    })
}

/// The files `hdr merge` writes: the EXR (half floats or not), its preview
/// and the optional confidence picture.
struct MergeOutputs {
    out: PathBuf,
    half: bool,
    preview: Option<PathBuf>,
    confidence: Option<PathBuf>,
}

/// `hdr merge`: merges the bracket, writes the EXR, preview and confidence
/// pictures, and prints each shot's exposure decision and a summary.
fn merge(
    shots: Vec<hdr::Shot>,
    curve: Option<&ResponseCurve>,
    options: &MergeOptions,
    outputs: MergeOutputs,
) -> Result<()> {
    let MergeOutputs {
        out,
        half,
        preview,
        confidence,
    } = outputs;
    let start = std::time::Instant::now();
    let merged = hdr::merge_bracket(&shots, curve, options)?;
    // The samples are no longer needed: free them before the EXR
    // writer makes its channel copies.
    let n_shots = shots.len();
    drop(shots);
    let precision = if half {
        ExrPrecision::F16
    } else {
        ExrPrecision::F32
    };
    let over = merged.write_exr(&out, precision)?;
    let preview = preview.unwrap_or_else(|| with_ext(&out, "png"));
    merged.image.write_preview_png(&preview)?;
    if let Some(c) = confidence {
        merged.write_confidence_png(&c)?;
    }
    print_exposures(&merged.report)?;
    say!(
        "merged {} shots into {} ({}x{}, {:?}) in {:.2} s; {} saturated and {} dark pixels flagged; preview {}",
        n_shots,
        out.display(),
        merged.image.width,
        merged.image.height,
        precision,
        start.elapsed().as_secs_f64(),
        merged.report.n_saturated,
        merged.report.n_dark,
        preview.display()
    );
    if half && over > 0 {
        say!("warning: {over} values above 65504 were clamped in the half-float file");
    }
    Ok(())
}

/// Prints the table of shots of a merge: nominal and used time, the
/// correction applied, the measured one with its uncertainty, the decision.
fn print_exposures(report: &hdr::MergeReport) -> Result<()> {
    say!(
        "{:<40} {:>14} {:>14} {:>10} {:>17}  decision",
        "shot",
        "nominal s",
        "used s",
        "stops",
        "measured stops"
    );
    for r in &report.shots {
        say!(
            "{:<40} {:>14.6e} {:>14.6e} {:>+10.4} {:>+9.4} ± {:<6.4}  {}",
            r.path.display(),
            r.nominal_seconds,
            r.seconds,
            r.correction_stops,
            r.estimate.measured_stops,
            r.estimate.sigma_stops,
            r.estimate.decision.name()
        );
    }
    Ok(())
}

/// Where `hdr plan` takes the scene's radiance from: a previous merge or a
/// metering shot (with its curve and time), or a range given outright.
struct Metering {
    from: Option<PathBuf>,
    range: Option<String>,
    curve: Option<PathBuf>,
    time: Option<String>,
    headroom: f64,
}

/// The radiance range to plan for: read from a previous merge (EXR),
/// measured on a metering shot (headroom added above its saturated
/// pixels), or parsed from `MIN:MAX`.
fn radiance_stats(metering: Metering, noise: &SensorNoise) -> Result<RadianceStats> {
    let Metering {
        from,
        range,
        curve,
        time,
        headroom,
    } = metering;
    Ok(match (from, range) {
        (Some(path), _)
            if path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("exr")) =>
        {
            let img = hemi::RgbImage::read_exr(&path)?;
            RadianceStats::from_image(&img, 0.01, 0.9999, headroom)?
        }
        (Some(path), _) => {
            let options = ReadOptions {
                seconds: time
                    .as_deref()
                    .map(|t| hdr::shot::parse_seconds(t).context("--time is not an exposure time"))
                    .transpose()?,
                ..Default::default()
            };
            let shot = hdr::read_shot(&path, &options)?;
            let curve = curve.map(|p| ResponseCurve::load(&p)).transpose()?;
            let m = MergeOptions {
                noise: *noise,
                ..Default::default()
            };
            RadianceStats::from_shot(&shot, curve.as_ref(), &m, headroom)?
        }
        (None, Some(r)) => {
            let (a, b) = r.split_once(':').context("--range must be MIN:MAX")?;
            RadianceStats::new(a.trim().parse()?, b.trim().parse()?)?
        }
        (None, None) => bail!("give --from FILE or --range MIN:MAX"),
    })
}

/// Prints a bracket plan: the radiance range and target, the speeds, a
/// table of the SNR reached over the range, and a warning where the target
/// is not reached.
fn print_plan(stats: &RadianceStats, plan: &hdr::BracketPlan, snr: f64) -> Result<()> {
    say!(
        "radiance {:.3e} .. {:.3e}{} ({:.1} stops), target SNR {snr}",
        stats.min,
        stats.max,
        if stats.top_clipped {
            " (top clipped: headroom added)"
        } else {
            ""
        },
        (stats.max / stats.min).log2()
    );
    say!(
        "{} exposures: {}",
        plan.speeds.len(),
        plan.speeds
            .iter()
            .map(|s| s.label())
            .collect::<Vec<_>>()
            .join(" ")
    );
    say!("{:>12} {:>10} {:>7}", "radiance", "SNR", "shots");
    let step = (plan.levels.len() / 24).max(1);
    for (k, l) in plan.levels.iter().enumerate() {
        if k % step == 0 || k + 1 == plan.levels.len() {
            say!("{:>12.4e} {:>10.1} {:>7}", l.radiance, l.snr, l.n_shots);
        }
    }
    if !plan.covered {
        say!("warning: target SNR {snr} not reached everywhere (lowest {:.1}); allow more speeds or a lower target", plan.min_snr);
    }
    Ok(())
}
