//! Shared by the benchmarks: brackets from the virtual lab's DSLR of a known
//! radiance field, written as real files.

use devices::ExposureSettings;
use hemi::{RgbImage, ShutterSpeed};
use std::path::{Path, PathBuf};

/// A smooth radiance field (vlab units): log-uniform from `min` to `max`
/// left to right, with a mild colour change top to bottom.
pub fn radiance(width: usize, height: usize, min: f64, max: f64) -> RgbImage {
    let mut img = RgbImage::new(width, height);
    for (p, l) in img
        .data
        .iter_mut()
        .zip(hdr::synth::radiance_ramp(width, height, min, max))
    {
        *p = l.map(|v| v as f32);
    }
    img
}

/// Photographs `scene` at each label and writes JPEG (`jpeg`) or raw files.
pub fn bracket(
    dslr: &vlab::Dslr,
    scene: &RgbImage,
    labels: &[&str],
    dir: &Path,
    jpeg: bool,
    seed: u64,
) -> Vec<PathBuf> {
    let mut rng = vlab::Rng::new(seed);
    labels
        .iter()
        .enumerate()
        .map(|(k, label)| {
            let settings = ExposureSettings {
                shutter: ShutterSpeed::from_label(label).expect("label of the set"),
                iso: 100,
                aperture: 8.0,
            };
            let shot = dslr
                .expose(scene, &settings, 1.0, &mut rng)
                .expect("exposure");
            if jpeg {
                let p = dir.join(format!("shot{k}.jpg"));
                dslr.write_jpeg(&shot, &p).expect("write jpeg");
                p
            } else {
                dslr.write_raw(&shot, &dir.join(format!("shot{k}")))
                    .expect("write raw")
            }
        })
        .collect()
}
