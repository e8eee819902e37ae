//! Benchmark of the light transport: precompute time and memory, render
//! and ground-truth times, printed as a table.

use anyhow::{Context, Result};
use clap::Parser;
use hemi::{Hemicube, Side};
use std::time::Instant;
use vlab::{Scene, Transport, TransportOptions};

#[derive(Parser)]
#[command(about = "Times the virtual lab's transport precomputation and rendering")]
struct Args {
    /// Camera width.
    #[arg(long, default_value_t = 320)]
    width: u32,
    /// Camera height.
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Monitor resolution, WxH.
    #[arg(long, default_value = "1024x768")]
    monitor: String,
    /// Renders to time per side.
    #[arg(long, default_value_t = 10)]
    renders: usize,
    /// Scene TOML (default: the built-in scene).
    #[arg(long)]
    scene: Option<std::path::PathBuf>,
}

fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// CPU seconds used by this process so far (user + system).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are
    // the 14th and 15th fields, in clock ticks (100 per second on Linux).
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let (mw, mh) = args
        .monitor
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .context("--monitor must look like 1024x768")?;
    let scene = match &args.scene {
        Some(p) => Scene::load(p)?,
        None => Scene::default_scene(),
    };
    let mut cube = Hemicube::default().with_monitor_resolution(mw, mh);
    cube.camera.width = args.width;
    cube.camera.height = args.height;
    let opts = TransportOptions::default();
    let t0 = Instant::now();
    let c0 = cpu_seconds();
    let t = Transport::precompute(&scene, &cube, &opts)?;
    let pre_s = t0.elapsed().as_secs_f64();
    let pre_cpu = cpu_seconds().zip(c0).map(|(a, b)| a - b);
    let mut rng = vlab::Rng::new(1);
    let mut rows = Vec::new();
    for side in Side::ALL {
        let pic: Vec<[f32; 3]> = (0..(mw * mh) as usize)
            .map(|_| {
                [
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                ]
            })
            .collect();
        let mut times = Vec::new();
        let c1 = cpu_seconds();
        for _ in 0..args.renders.max(1) {
            let t1 = Instant::now();
            let img = t.render(side, &pic)?;
            times.push(t1.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(img);
        }
        let cpu_ms = cpu_seconds()
            .zip(c1)
            .map(|(a, b)| (a - b) * 1e3 / args.renders.max(1) as f64);
        times.sort_by(f64::total_cmp);
        rows.push((side, times[times.len() / 2], times[times.len() - 1], cpu_ms));
    }
    let env = vlab::envmaps::sky_with_sun(1024, 512)?;
    let t2 = Instant::now();
    let gt = t.ground_truth(&env, 0.3, 1.0)?;
    let gt_ms = t2.elapsed().as_secs_f64() * 1e3;
    std::hint::black_box(gt);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "vlab transport benchmark: camera {}x{}, monitors {mw}x{mh}, {} threads, load average {}",
        args.width,
        args.height,
        rayon::current_num_threads(),
        load.split_whitespace().next().unwrap_or("?")
    );
    println!("| quantity | value |");
    println!("|---|---|");
    println!("| precompute (wall) | {pre_s:.1} s |");
    if let Some(c) = pre_cpu {
        println!("| precompute (CPU, all threads) | {c:.1} s |");
    }
    println!(
        "| transport memory | {:.0} MiB |",
        t.memory_bytes() as f64 / 1048576.0
    );
    if let Some(rss) = peak_rss_mib() {
        println!("| peak resident memory | {rss:.0} MiB |");
    }
    for (side, median, worst, cpu) in rows {
        println!(
            "| render {side} (wall median / worst of {}) | {median:.1} / {worst:.1} ms |",
            args.renders
        );
        if let Some(c) = cpu {
            println!("| render {side} (CPU per render, all threads) | {c:.0} ms |");
        }
    }
    println!("| ground truth, 4 sides, 1024x512 sky | {gt_ms:.1} ms |");
    for (m, n) in t.material_counts() {
        println!("| pixels: {m} | {n} |");
    }
    Ok(())
}
