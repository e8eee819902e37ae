//! `fit`: the fitting worker and relighting tool (thin glue over the library).

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use fit::{FitOptions, Method, ReflectanceField};
use hemi::{DatasetReader, EnvMap, Side};
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(
    name = "fit",
    version,
    about = "Fit reflectance fields per side and relight them"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args, Clone)]
struct FitArgs {
    /// Method: fast, paper (one-pixel steps), paper-<n>px, paper-<p>%, lightstage.
    #[arg(long, default_value = "fast")]
    method: String,
    /// Choose per pixel and patch between nothing, diffuse, support, diffuse+support, smooth.
    #[arg(long)]
    select: bool,
    /// Noise floor added to every reading (monitor full white = 1).
    #[arg(long, default_value_t = fit::tuning::NOISE_FLOOR)]
    noise_floor: f64,
    /// Selection's false-alarm rate as a one-sided normal quantile: each of
    /// its tests rejects a true simpler model with probability 1 - Phi(z).
    #[arg(long, default_value_t = fit::tuning::SELECTION_Z)]
    z: f64,
    /// Rounds of one-pixel refinement after the fast method's closed form.
    #[arg(long, default_value_t = 0)]
    polish: u32,
    /// Selection refines a support only where its error exceeds this
    /// fraction of its gain over the diffuse model.
    #[arg(long, default_value_t = fit::tuning::SUPPORT_GAIN)]
    support_gain: f64,
    /// The fast method's guarded refinement (polish where it pays; see
    /// docs/fit.md). Implied by --select with an aspect-free set (report9).
    #[arg(long)]
    refine: bool,
    /// Keep the fast method's supports axis-aligned with identifiable
    /// pattern sets (no sheared supports for tilted lobes).
    #[arg(long)]
    no_shear: bool,
    /// Leave the smooth weight over the patch out of --select's models
    /// (identifiable pattern sets).
    #[arg(long)]
    no_smooth: bool,
    /// Keep --select's chosen supports as fitted instead of shrinking their
    /// shape towards the patch by the share the noise explains
    /// (identifiable pattern sets).
    #[arg(long)]
    no_shrink: bool,
    /// Fit each pixel's support jointly with those of its eight neighbours
    /// whose lobe shape agrees with its own within the noise (the fast
    /// method; see docs/fit.md, "Spatial coherence").
    #[arg(long)]
    pool: bool,
    /// With --select, choose among the models by their estimated
    /// prediction error (Mallows' Cp) instead of the nested test at --z
    /// (see docs/fit.md, "Choosing by prediction error").
    #[arg(long)]
    cp: bool,
    /// Threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fit one side of a dataset; resumes from the tiles of an interrupted run.
    Side {
        /// Dataset directory (holding dataset.toml).
        #[arg(long)]
        dataset: PathBuf,
        /// Side: top, left, back, right.
        #[arg(long)]
        side: String,
        /// Output field file.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        fit: FitArgs,
    },
    /// Fit every complete side of a dataset into OUT_DIR/<side>.rf.
    Scan {
        /// Dataset directory.
        #[arg(long)]
        dataset: PathBuf,
        /// Output directory.
        #[arg(long)]
        out_dir: PathBuf,
        #[command(flatten)]
        fit: FitArgs,
    },
    /// Check a dataset's manifest and images; exits non-zero on any problem.
    Validate {
        /// Dataset directory.
        #[arg(long)]
        dataset: PathBuf,
    },
    /// Relight fields under one or more environment maps (EXR or .hdr).
    Relight {
        /// Field files (one per side).
        #[arg(long = "field", required = true)]
        fields: Vec<PathBuf>,
        /// Environment maps; several give one output each plus a contact sheet.
        #[arg(long = "env", required = true)]
        envs: Vec<PathBuf>,
        /// Rotation about the vertical axis, degrees.
        #[arg(long, default_value_t = 0.0)]
        rotate_deg: f64,
        /// Exposure scale.
        #[arg(long, default_value_t = 1.0)]
        exposure: f64,
        /// Output EXR (one map) or directory (several maps).
        #[arg(long)]
        out: PathBuf,
    },
}

fn options(args: &FitArgs) -> Result<FitOptions> {
    let method = Method::from_name(&args.method).with_context(|| {
        format!(
            "unknown method `{}` (expected fast, paper, paper-<n>px, paper-<p>%, lightstage)",
            args.method
        )
    })?;
    if !(args.noise_floor.is_finite() && args.noise_floor >= 0.0) {
        bail!("--noise-floor must be a finite number >= 0");
    }
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .ok();
    }
    Ok(FitOptions {
        method,
        select: args.select,
        noise_floor: args.noise_floor,
        z: args.z,
        polish: args.polish,
        support_gain: args.support_gain,
        refine: args.refine,
        shear: !args.no_shear,
        smooth: !args.no_smooth,
        shrink: !args.no_shrink,
        pool: args.pool,
        cp: args.cp,
        ..FitOptions::default()
    })
}

fn fit_one(dataset: &DatasetReader, side: Side, out: &Path, args: &FitArgs) -> Result<()> {
    let opts = options(args)?;
    let report = fit::fit_side_to_file(dataset, side, &opts, out, !args.quiet)
        .with_context(|| format!("fitting side {side} of {}", dataset.dir().display()))?;
    println!(
        "{side}: {} pixel-patches fitted ({} patches resumed) in {:.2} s fit + {:.2} s read -> {}",
        report.pixel_patches,
        report.resumed_patches,
        report.fit_s,
        report.read_s,
        out.display()
    );
    println!("{side}: {}", report.histogram);
    Ok(())
}

fn main() -> Result<()> {
    fit::worker::reuse_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().cmd {
        Cmd::Side {
            dataset,
            side,
            out,
            fit,
        } => {
            let side: Side = side.parse()?;
            fit_one(&DatasetReader::open(&dataset)?, side, &out, &fit)?;
        }
        Cmd::Scan {
            dataset,
            out_dir,
            fit,
        } => {
            let reader = DatasetReader::open(&dataset)?;
            std::fs::create_dir_all(&out_dir)
                .with_context(|| format!("creating {}", out_dir.display()))?;
            let sides: Vec<Side> = reader
                .manifest()
                .sides
                .iter()
                .filter(|s| s.complete)
                .map(|s| s.side)
                .collect();
            if sides.is_empty() {
                bail!("{}: no complete side to fit", dataset.display());
            }
            for side in sides {
                fit_one(&reader, side, &out_dir.join(format!("{side}.rf")), &fit)?;
            }
        }
        Cmd::Validate { dataset } => {
            let problems = fit::validate_dataset(&dataset)?;
            if !problems.is_empty() {
                for p in &problems {
                    eprintln!("{p}");
                }
                bail!("{}: {} problem(s)", dataset.display(), problems.len());
            }
            println!("{}: dataset is sound", dataset.display());
        }
        Cmd::Relight {
            fields,
            envs,
            rotate_deg,
            exposure,
            out,
        } => {
            let fields: Vec<ReflectanceField> = fields
                .iter()
                .map(|p| ReflectanceField::load(p))
                .collect::<Result<_, _>>()?;
            let cube = hemi::Hemicube {
                sides: fields.iter().map(|f| f.header.side.clone()).collect(),
                ..hemi::Hemicube::default()
            };
            let maps: Vec<EnvMap> = envs
                .iter()
                .map(|p| EnvMap::load(p))
                .collect::<Result<_, _>>()?;
            // Laid out once, relit under every map.
            let layouts: Vec<fit::RelightLayout> = fields
                .iter()
                .map(fit::RelightLayout::new)
                .collect::<Result<_, _>>()?;
            drop(fields);
            let mut relit = Vec::new();
            for (path, env) in envs.iter().zip(&maps) {
                let img = fit::relight::relight_layouts(
                    &layouts,
                    &cube,
                    env,
                    rotate_deg.to_radians(),
                    exposure,
                )?;
                let dest = if maps.len() == 1 {
                    out.clone()
                } else {
                    std::fs::create_dir_all(&out)?;
                    let stem = path
                        .file_stem()
                        .map_or("env".into(), |s| s.to_string_lossy().into_owned());
                    out.join(format!("{stem}.exr"))
                };
                fit::relight::write_relit(&img, &dest)?;
                println!("{} -> {} (+ .png)", path.display(), dest.display());
                relit.push(img);
            }
            if maps.len() > 1 {
                let items: Vec<_> = relit.into_iter().zip(maps.iter()).collect();
                let sheet = fit::relight::contact_sheet(&items, 4);
                let path = out.join("contact_sheet.png");
                sheet
                    .save(&path)
                    .with_context(|| format!("writing {}", path.display()))?;
                println!("contact sheet -> {}", path.display());
            }
        }
    }
    Ok(())
}
