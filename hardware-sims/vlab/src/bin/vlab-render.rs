//! Renders the virtual lab's scene under each side's solid white and under
//! environment maps, plus the material mask, as PNG (and EXR) pictures.

use anyhow::Result;
use clap::Parser;
use hemi::{Hemicube, Side};
use std::path::PathBuf;
use vlab::{Scene, Transport, TransportOptions};

#[derive(Parser)]
#[command(about = "Pictures of the virtual lab's scene (for the documentation)")]
struct Args {
    /// Output directory.
    #[arg(long, default_value = "docs/img")]
    out: PathBuf,
    /// Camera width.
    #[arg(long, default_value_t = 320)]
    width: u32,
    /// Camera height.
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Monitor resolution, WxH.
    #[arg(long, default_value = "1024x768")]
    monitor: String,
    /// Also write linear EXR files beside the PNGs.
    #[arg(long)]
    exr: bool,
    /// Scene TOML (default: the built-in scene).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Print the scene as TOML and exit.
    #[arg(long)]
    print_scene: bool,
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
    let (mw, mh) = args
        .monitor
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .ok_or_else(|| anyhow::anyhow!("--monitor must look like 1024x768"))?;
    let scene = match &args.scene {
        Some(p) => Scene::load(p)?,
        None => Scene::default_scene(),
    };
    if args.print_scene {
        print!("{}", scene.to_toml());
        return Ok(());
    }
    let mut cube = Hemicube::default().with_monitor_resolution(mw, mh);
    cube.camera.width = args.width;
    cube.camera.height = args.height;
    let t = Transport::precompute(&scene, &cube, &TransportOptions::default())?;
    std::fs::create_dir_all(&args.out)?;
    let save = |img: &hemi::RgbImage, name: &str| -> Result<()> {
        let png = args.out.join(format!("{name}.png"));
        img.write_preview_png(&png)?;
        if args.exr {
            img.write_exr(
                &args.out.join(format!("{name}.exr")),
                hemi::image::ExrPrecision::F32,
            )?;
        }
        tracing::info!(path = %png.display(), "written");
        Ok(())
    };
    for side in Side::ALL {
        let white = t.solid_picture(side, [1.0; 3])?;
        save(&t.render(side, &white)?, &format!("vlab-white-{side}"))?;
    }
    for name in vlab::envmaps::NAMES {
        let env = vlab::envmaps::by_name(name, 1024, 512)?;
        save(
            &t.ground_truth(&env, 0.0, 1.0)?,
            &format!("vlab-env-{name}"),
        )?;
        let mut preview = hemi::RgbImage::new(env.width, env.height);
        preview.data = env.data.clone();
        let png = args.out.join(format!("vlab-envmap-{name}.png"));
        preview.to_preview(0.97).save(&png)?;
    }
    let mask = args.out.join("vlab-materials.png");
    t.material_picture().save(&mask)?;
    tracing::info!(path = %mask.display(), "written");
    Ok(())
}
