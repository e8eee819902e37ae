//! Synthetic test scenes for the fit's tests and benchmarks.
//!
//! Every camera pixel has a reflectance function over one side's monitor
//! that is deliberately *not* a rectangle: zero, constant (diffuse),
//! Gaussian blobs (glossy, mirror-like when tiny), stretched and rotated
//! lobes (glass), and sums of these. Readings are exact sums over the
//! monitor's discrete pixels of the function times the pattern, so the fit
//! is graded against the truth, not against its own rectangle model.
//! Noise (relative plus a floor) is added on request and reported in the
//! `relvar` channel as the HDR merge would.

use crate::support::PatchFrame;
use hemi::{
    DatasetManifest, DatasetWriter, Hemicube, PatternSet, RgbImage, Side, SideEntry, SideSetup,
};
use std::path::Path;

/// One component of a synthetic reflectance function.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Lobe {
    /// `rgb` spread evenly over the whole monitor.
    Diffuse {
        /// Total weight.
        rgb: [f64; 3],
    },
    /// An anisotropic Gaussian of total weight `rgb` (before clipping at the
    /// monitor's edge), centre and widths in monitor pixels.
    Gauss {
        /// Total weight.
        rgb: [f64; 3],
        /// Centre, monitor pixels.
        cx: f64,
        /// Centre, monitor pixels.
        cy: f64,
        /// Standard deviation along the lobe's first axis, pixels.
        sx: f64,
        /// Standard deviation along its second axis, pixels.
        sy: f64,
        /// Angle of the first axis from pixel `+x`, radians.
        angle: f64,
    },
}

/// A material class of the synthetic scene (for per-class errors).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Class {
    /// Sees nothing.
    Dark,
    /// Diffuse only.
    Diffuse,
    /// Broad glossy blob plus some diffuse.
    Glossy,
    /// A blob a few pixels wide.
    Mirror,
    /// A shifted, stretched, rotated lobe.
    Glass,
}

impl Class {
    /// All classes.
    pub const ALL: [Class; 5] = [
        Class::Dark,
        Class::Diffuse,
        Class::Glossy,
        Class::Mirror,
        Class::Glass,
    ];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Class::Dark => "dark",
            Class::Diffuse => "diffuse",
            Class::Glossy => "glossy",
            Class::Mirror => "mirror",
            Class::Glass => "glass",
        }
    }
}

/// A synthetic scene on one side.
#[derive(Clone, Debug)]
pub struct SynthScene {
    /// The side, monitor and grid.
    pub side: SideSetup,
    /// Camera width.
    pub width: usize,
    /// Camera height.
    pub height: usize,
    /// Per camera pixel: its class and lobes.
    pub pixels: Vec<(Class, Vec<Lobe>)>,
}

/// The deterministic generator of the synthetic scenes.
pub use hemi::rng::SplitMix64 as Rng;

impl Lobe {
    /// Weight on monitor pixel `(x, y)` (its centre), before normalisation.
    fn raw(&self, x: f64, y: f64) -> f64 {
        match *self {
            Lobe::Diffuse { .. } => 1.0,
            Lobe::Gauss {
                cx,
                cy,
                sx,
                sy,
                angle,
                ..
            } => {
                let (s, c) = angle.sin_cos();
                let (dx, dy) = (x - cx, y - cy);
                let (a, b) = (c * dx + s * dy, -s * dx + c * dy);
                (-0.5 * (a * a / (sx * sx) + b * b / (sy * sy))).exp()
            }
        }
    }
    fn rgb(&self) -> [f64; 3] {
        match *self {
            Lobe::Diffuse { rgb } | Lobe::Gauss { rgb, .. } => rgb,
        }
    }
    /// Normaliser: the raw weights' sum over the whole plane (monitor for
    /// diffuse), so that clipping at the monitor's edge loses energy as a
    /// real lobe would.
    fn norm(&self, px_w: u32, px_h: u32) -> f64 {
        match *self {
            Lobe::Diffuse { .. } => px_w as f64 * px_h as f64,
            Lobe::Gauss { sx, sy, .. } => {
                // Sum over pixel centres; for tiny lobes the continuous
                // integral 2 pi sx sy would be wrong, so sum explicitly.
                let mut s = 0.0;
                let r = (4.0 * sx.max(sy)).ceil() as i64 + 1;
                let mut probe = *self;
                if let Lobe::Gauss { cx, cy, .. } = &mut probe {
                    let (fx, fy) = (cx.fract(), cy.fract());
                    *cx = fx + r as f64;
                    *cy = fy + r as f64;
                }
                for y in 0..=2 * r {
                    for x in 0..=2 * r {
                        s += probe.raw(x as f64 + 0.5, y as f64 + 0.5);
                    }
                }
                s.max(1e-300)
            }
        }
    }
}

impl SynthScene {
    /// A scene of `width x height` camera pixels in horizontal bands of the
    /// five classes, with randomised lobes, on `side`.
    pub fn bands(side: SideSetup, width: usize, height: usize, seed: u64) -> SynthScene {
        let mut rng = Rng::new(seed);
        let (mw, mh) = (side.monitor.px_w as f64, side.monitor.px_h as f64);
        let mut pixels = Vec::with_capacity(width * height);
        for y in 0..height {
            let class = Class::ALL[y * Class::ALL.len() / height];
            for x in 0..width {
                let t = (x as f64 + 0.5) / width as f64;
                let colour = [0.3 + 0.5 * t, 0.5, 0.8 - 0.4 * t];
                let centre = (mw * (0.05 + 0.9 * t), mh * (0.1 + 0.8 * rng.uniform()));
                let lobes = match class {
                    Class::Dark => vec![],
                    Class::Diffuse => vec![Lobe::Diffuse {
                        rgb: colour.map(|c| c * 0.5),
                    }],
                    Class::Glossy => vec![
                        Lobe::Diffuse {
                            rgb: colour.map(|c| c * 0.2),
                        },
                        Lobe::Gauss {
                            rgb: [0.3; 3],
                            cx: centre.0,
                            cy: centre.1,
                            sx: mw * 0.03,
                            sy: mw * 0.03,
                            angle: 0.0,
                        },
                    ],
                    Class::Mirror => vec![Lobe::Gauss {
                        rgb: [0.9; 3],
                        cx: centre.0,
                        cy: centre.1,
                        sx: 0.4 + rng.uniform(),
                        sy: 0.4 + rng.uniform(),
                        angle: 0.0,
                    }],
                    Class::Glass => vec![Lobe::Gauss {
                        rgb: [0.7, 0.75, 0.8],
                        cx: centre.0,
                        cy: centre.1,
                        sx: mw * 0.015 * (1.0 + 2.0 * rng.uniform()),
                        sy: mw * 0.003,
                        angle: rng.uniform() * std::f64::consts::PI,
                    }],
                };
                pixels.push((class, lobes));
            }
        }
        SynthScene {
            side,
            width,
            height,
            pixels,
        }
    }

    /// The reflectance function of camera pixel `p` on monitor pixels
    /// `rect` (row-major inside it).
    pub fn function(&self, p: usize, rect: &hemi::PixelRect) -> Vec<[f64; 3]> {
        let mon = &self.side.monitor;
        let mut out = vec![[0.0; 3]; rect.area() as usize];
        for lobe in &self.pixels[p].1 {
            let norm = lobe.norm(mon.px_w, mon.px_h);
            let rgb = lobe.rgb();
            let mut i = 0;
            for y in rect.y0..rect.y1 {
                for x in rect.x0..rect.x1 {
                    let wgt = lobe.raw(x as f64 + 0.5, y as f64 + 0.5) / norm;
                    for c in 0..3 {
                        out[i][c] += wgt * rgb[c];
                    }
                    i += 1;
                }
            }
        }
        out
    }

    /// Exact moments `sum f(px) [1, u, v, u^2, uv, v^2]` of every pixel's
    /// function over patch `patch_idx`, per channel.
    pub fn patch_moments(&self, patch_idx: usize) -> Vec<[[f64; 6]; 3]> {
        let rect = self.side.patch_rect(patch_idx);
        let frame = PatchFrame::of(&rect);
        use rayon::prelude::*;
        (0..self.pixels.len())
            .into_par_iter()
            .map(|p| {
                let f = self.function(p, &rect);
                let mut m = [[0.0; 6]; 3];
                let mut i = 0;
                for y in 0..frame.h {
                    let v = (y as f64 + 0.5) / frame.h as f64;
                    for x in 0..frame.w {
                        let u = (x as f64 + 0.5) / frame.w as f64;
                        let mono = [1.0, u, v, u * u, u * v, v * v];
                        for c in 0..3 {
                            for k in 0..6 {
                                m[c][k] += f[i][c] * mono[k];
                            }
                        }
                        i += 1;
                    }
                }
                m
            })
            .collect()
    }

    /// The photographs of one patch, one per pattern of `set`: exact
    /// readings, plus Gaussian noise of relative size `rel_noise` and
    /// absolute floor `floor`, with `relvar` filled in.
    pub fn patch_images(
        &self,
        set: PatternSet,
        patch_idx: usize,
        rel_noise: f64,
        floor: f64,
        seed: u64,
    ) -> Vec<RgbImage> {
        let moments = self.patch_moments(patch_idx);
        let mut rng = Rng::new(seed ^ (patch_idx as u64 * 7919));
        set.patterns()
            .iter()
            .map(|pattern| {
                let a = pattern.coefficients();
                let mut img = RgbImage::new(self.width, self.height);
                let mut relvar = vec![0.0f32; self.width * self.height];
                for (p, m) in moments.iter().enumerate() {
                    let mut l = [0.0f32; 3];
                    for c in 0..3 {
                        let exact: f64 = (0..6).map(|k| a[k] * m[c][k]).sum();
                        let sigma = ((rel_noise * exact).powi(2) + floor * floor).sqrt();
                        l[c] = (exact + sigma * rng.normal()) as f32;
                    }
                    let y = (l[0] + l[1] + l[2]) as f64 / 3.0;
                    let exact_y: f64 = (0..3)
                        .map(|c| (0..6).map(|k| a[k] * m[c][k]).sum::<f64>())
                        .sum::<f64>()
                        / 3.0;
                    let var = (rel_noise * exact_y).powi(2) + floor * floor / 3.0;
                    relvar[p] = (var / (y * y).max(1e-30)).min(1e6) as f32;
                    img.data[p] = l;
                }
                img.relvar = Some(relvar);
                img
            })
            .collect()
    }

    /// Ground truth: the camera image when the monitor shows `picture`
    /// (row-major monitor pixels), summed exactly over every monitor pixel.
    pub fn ground_truth(&self, picture: &[[f32; 3]]) -> RgbImage {
        use rayon::prelude::*;
        let mon = &self.side.monitor;
        let rect = hemi::PixelRect {
            x0: 0,
            y0: 0,
            x1: mon.px_w,
            y1: mon.px_h,
        };
        let data: Vec<[f32; 3]> = (0..self.pixels.len())
            .into_par_iter()
            .map(|p| {
                let f = self.function(p, &rect);
                let mut s = [0.0f64; 3];
                for (fi, e) in f.iter().zip(picture) {
                    for c in 0..3 {
                        s[c] += fi[c] * e[c] as f64;
                    }
                }
                s.map(|x| x as f32)
            })
            .collect();
        let mut img = RgbImage::new(self.width, self.height);
        img.data = data;
        img
    }

    /// Writes the scene as a dataset (manifest plus one EXR per patch and
    /// pattern) in `dir`, through [`hemi::DatasetWriter`].
    pub fn write_dataset(
        &self,
        dir: &Path,
        set: PatternSet,
        rel_noise: f64,
        floor: f64,
    ) -> hemi::Result<DatasetManifest> {
        let mut cube = Hemicube {
            sides: vec![self.side.clone()],
            ..Hemicube::default()
        };
        cube.camera.width = self.width as u32;
        cube.camera.height = self.height as u32;
        let mut writer = DatasetWriter::create(dir, DatasetManifest::new(cube, set, "fit::synth"));
        for patch in 0..self.side.grid.n_patches() {
            let images = self.patch_images(set, patch, rel_noise, floor, 17);
            for (pattern, img) in set.patterns().iter().zip(&images) {
                writer.write_image(self.side.side, patch, *pattern, img)?;
            }
        }
        writer.put_side(
            SideEntry {
                side: self.side.side,
                complete: true,
                calibration: None,
                dark_patches: vec![],
            },
            &[self.side.side],
        );
        writer.commit()?;
        Ok(writer.manifest().clone())
    }

    /// The side.
    pub fn side(&self) -> Side {
        self.side.side
    }
}

/// A small side set-up: `px_w x px_h` monitor, `n x n` grid, on `side`.
pub fn small_side(side: Side, px_w: u32, px_h: u32, n: u32) -> SideSetup {
    let mut s = SideSetup::default_for(side);
    s.monitor.px_w = px_w;
    s.monitor.px_h = px_h;
    s.grid = hemi::PatchGrid { nu: n, nv: n };
    s
}
