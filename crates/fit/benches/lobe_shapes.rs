//! How far the virtual lab's true reflectance functions are from what an
//! axis-aligned rectangle can represent: per material class, the share of
//! the reflected energy (sum of `f` over each pixel-patch) in lobes whose
//! correlation `cov(u, v) / sqrt(var u var v)` exceeds 0.3 and 0.6 in
//! magnitude, and the energy-weighted mean `|correlation|`.
//!
//! An axis-aligned rectangle has correlation 0, so these lobes' `uv`
//! moment (which an identifiable set measures) is left unmatched by any
//! rectangle, whichever method places it.
//!
//! `cargo bench -p fit --bench lobe_shapes` (`-- --quick` for a 48x36
//! camera; default 96x72).

use hemi::Hemicube;
use std::collections::BTreeMap;
use vlab::transport::{Material, Transport, TransportOptions};

/// Energy in all lobes, with |correlation| > 0.3, > 0.6, and sum of energy x |correlation|.
#[derive(Default)]
struct Shares {
    energy: f64,
    above_03: f64,
    above_06: f64,
    weighted_corr: f64,
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (cw, ch): (usize, usize) = if quick { (48, 36) } else { (96, 72) };
    let mut cube = Hemicube::default().with_monitor_resolution(256, 192);
    cube.camera.width = cw as u32;
    cube.camera.height = ch as u32;
    let scene = vlab::scene::Scene::default_scene();
    let opts = TransportOptions {
        progress: false,
        ..TransportOptions::quick()
    };
    let transport = Transport::precompute(&scene, &cube, &opts).expect("transport");
    let materials = transport.materials();
    let mut per: BTreeMap<Material, Shares> = BTreeMap::new();
    for side in &cube.sides {
        let mw = side.monitor.px_w as usize;
        for (p, material) in materials.iter().enumerate() {
            let f = transport
                .reflectance_function(p % cw, p / cw, side.side)
                .expect("reflectance function");
            for k in 0..side.grid.n_patches() {
                let rect = side.patch_rect(k);
                // Moments of the luminance of f over the patch, in f64.
                let mut m = [0f64; 6];
                for y in rect.y0..rect.y1 {
                    for x in rect.x0..rect.x1 {
                        let c = f[y as usize * mw + x as usize];
                        let w = (c[0] as f64 + c[1] as f64 + c[2] as f64) / 3.0;
                        if w == 0.0 {
                            continue;
                        }
                        let (u, v) = rect.uv_of_pixel(x, y);
                        for (acc, t) in m.iter_mut().zip([1.0, u, v, u * u, u * v, v * v]) {
                            *acc += w * t;
                        }
                    }
                }
                if m[0] <= 0.0 {
                    continue;
                }
                let n = m.map(|x| x / m[0]);
                let (vu, vv, cuv) = (n[3] - n[1] * n[1], n[5] - n[2] * n[2], n[4] - n[1] * n[2]);
                let corr = if vu > 0.0 && vv > 0.0 {
                    (cuv / (vu * vv).sqrt()).abs().min(1.0)
                } else {
                    0.0
                };
                let s = per.entry(*material).or_default();
                s.energy += m[0];
                s.weighted_corr += m[0] * corr;
                if corr > 0.3 {
                    s.above_03 += m[0];
                }
                if corr > 0.6 {
                    s.above_06 += m[0];
                }
            }
        }
    }
    println!("# lobe shapes: camera {cw}x{ch}, 4 sides of 256x192 monitors, 4x4 patches");
    println!("| class | energy share with abs(corr) > 0.3 | > 0.6 | mean abs(corr) |");
    println!("|---|---|---|---|");
    for m in Material::ALL {
        if let Some(s) = per.get(&m).filter(|s| s.energy > 0.0) {
            println!(
                "| {} | {:.3} | {:.3} | {:.3} |",
                m.name(),
                s.above_03 / s.energy,
                s.above_06 / s.energy,
                s.weighted_corr / s.energy
            );
        }
    }
}
