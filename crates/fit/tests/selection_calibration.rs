//! Model selection against its stated false-alarm rate and for bias, on
//! purely diffuse pixel-patches whose readings this file makes itself: the
//! exact moments of a constant function over the patch's pixel centres,
//! the patterns' coefficients from `hemi`, Gaussian noise of known size,
//! and `relvar` stated from the measured reading as an HDR merge does.

use fit::basis::PatternBasis;
use fit::support::{PatchFrame, Support};
use fit::{FitOptions, Model, PixelFit};
use hemi::rng::SplitMix64;
use hemi::PatternSet;

const FRAME: PatchFrame = PatchFrame { w: 32, h: 24 };

/// `mean over pixel centres of [1, u, v, u^2, uv, v^2]`.
fn diffuse_moments() -> [f64; 6] {
    let mut m = [0.0; 6];
    for y in 0..FRAME.h {
        for x in 0..FRAME.w {
            let u = (x as f64 + 0.5) / FRAME.w as f64;
            let v = (y as f64 + 0.5) / FRAME.h as f64;
            for (mi, t) in m.iter_mut().zip([1.0, u, v, u * u, u * v, v * v]) {
                *mi += t;
            }
        }
    }
    m.map(|x| x / (FRAME.w * FRAME.h) as f64)
}

/// Readings of pixels with solid readings `r[p]` (grey; 0 = sees
/// nothing), per pattern: `L (1 + rel n) + floor n_c` on channel `c`, with
/// `n` common to the three channels (a grey surface's sampling noise, as a
/// path tracer's) and `n_c` each channel's own (read noise), all standard
/// normal. The stated `relvar` is the variance of the channels' mean
/// evaluated at the measured mean `Y`, as a merge states it:
/// `(floor^2 / 3 + (rel Y)^2) / Y^2`.
fn readings(
    set: PatternSet,
    r: &[f64],
    rel: f64,
    floor: f64,
    rng: &mut SplitMix64,
) -> (Vec<Vec<[f32; 3]>>, Vec<Vec<f32>>) {
    readings_of(set, diffuse_moments(), r, rel, floor, rng)
}

/// [`readings`] of pixels whose light over the patch has the normalised
/// moments `mu`.
fn readings_of(
    set: PatternSet,
    mu: [f64; 6],
    r: &[f64],
    rel: f64,
    floor: f64,
    rng: &mut SplitMix64,
) -> (Vec<Vec<[f32; 3]>>, Vec<Vec<f32>>) {
    let mut images = Vec::new();
    let mut relvars = Vec::new();
    for pattern in set.patterns() {
        let a = pattern.coefficients();
        let level: f64 = (0..6).map(|i| a[i] * mu[i]).sum();
        let mut img = Vec::with_capacity(r.len());
        let mut rv = Vec::with_capacity(r.len());
        for &ri in r {
            let exact = ri * level;
            let common = exact * (1.0 + rel * rng.normal());
            let l: [f32; 3] = std::array::from_fn(|_| (common + floor * rng.normal()) as f32);
            let y = (l[0] as f64 + l[1] as f64 + l[2] as f64) / 3.0;
            let var = floor * floor / 3.0 + (rel * y).powi(2);
            rv.push((var / (y * y).max(1e-30)).min(1e6) as f32);
            img.push(l);
        }
        images.push(img);
        relvars.push(rv);
    }
    (images, relvars)
}

fn fit(set: PatternSet, images: &[Vec<[f32; 3]>], relvars: &[Vec<f32>], z: f64) -> Vec<PixelFit> {
    let opts = FitOptions {
        select: true,
        z,
        ..FitOptions::default()
    };
    fit_with(set, images, relvars, &opts)
}

/// The readings of one camera row fitted with `opts`.
fn fit_with(
    set: PatternSet,
    images: &[Vec<[f32; 3]>],
    relvars: &[Vec<f32>],
    opts: &FitOptions,
) -> Vec<PixelFit> {
    let basis = PatternBasis::new(set);
    let imgs: Vec<&[[f32; 3]]> = images.iter().map(|i| i.as_slice()).collect();
    let rvs: Vec<Option<&[f32]>> = relvars.iter().map(|v| Some(v.as_slice())).collect();
    let width = images[0].len();
    fit::fit_patch_readings(&imgs, &rvs, &basis, FRAME, opts, width)
}

/// `1 - Phi(z)`, by the test's own Abramowitz-Stegun 26.2.17 (error under
/// 1e-7), not the fit's.
fn normal_tail(z: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.2316419 * z);
    let poly = t
        * (0.319381530
            + t * (-0.356563782 + t * (1.781477937 + t * (-1.821255978 + t * 1.330274429))));
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt() * poly
}

/// Zero pixel-patches (noise only) and bright diffuse ones under additive
/// noise, where the tests' laws are exact: a zero pixel-patch is kept
/// ("not nothing") at the stated rate `1 - Phi(z)` (two-sided binomial
/// bound), and a diffuse one gets anything but the diffuse model at most
/// at that rate (the support's fit is constrained, so its rate is a bound).
#[test]
fn selection_holds_its_false_alarm_rate_on_diffuse_scenes() {
    let z = 2.0;
    let alpha = normal_tail(z);
    let n = 6000usize;
    for set in [PatternSet::Moments11, PatternSet::Report9] {
        let mut rng = SplitMix64::new(11);
        let r: Vec<f64> = (0..2 * n)
            .map(|p| {
                if p % 2 == 0 {
                    0.0
                } else {
                    0.02 + 0.03 * rng.uniform()
                }
            })
            .collect();
        let (images, relvars) = readings(set, &r, 0.0, 1e-3, &mut rng);
        let fits = fit(set, &images, &relvars, z);
        let kept_zero = fits.iter().filter(|f| f.pixel % 2 == 0).count() as f64;
        let diffuse_ok = fits
            .iter()
            .filter(|f| f.pixel % 2 == 1 && f.model == Model::Diffuse)
            .count() as f64;
        let not_diffuse = n as f64 - diffuse_ok;
        let sd = (n as f64 * alpha * (1.0 - alpha)).sqrt();
        let expected = n as f64 * alpha;
        eprintln!(
            "{set}: alpha {alpha:.4}: zero pixel-patches kept {kept_zero} (expected {expected:.0} +- {sd:.1}), diffuse not diffuse {not_diffuse}"
        );
        assert!(
            (kept_zero - expected).abs() <= 4.0 * sd,
            "{set}: {kept_zero} of {n} zero pixel-patches kept, stated rate gives {expected:.0} +- {sd:.1}"
        );
        assert!(
            not_diffuse <= expected + 4.0 * sd,
            "{set}: {not_diffuse} of {n} diffuse pixel-patches not diffuse, stated rate gives at most {expected:.0} +- {sd:.1}"
        );
    }
}

/// `sum over the pixel's entries and channels of r * mean(env over
/// support) + rd * mean(env over patch)` for `env(u) = 1 + g u`.
fn relit_energy(fits: &[PixelFit], g: f64) -> f64 {
    let mean_env = |s: &Support, shear: f32| {
        let strips = s.strips(shear, FRAME);
        let (mut num, mut den) = (0.0, 0.0);
        for b in strips.as_slice() {
            let area = b.width() as f64 * b.height() as f64;
            num += area * (1.0 + g * (b.x0 as f64 + b.x1 as f64) / (2.0 * FRAME.w as f64));
            den += area;
        }
        num / den.max(1e-300)
    };
    let whole = Support::whole(FRAME);
    fits.iter()
        .map(|f| {
            if f.model == Model::Smooth {
                // The weight's mean of `1 + g u` is `1 + g E u`.
                let e = 1.0 + g * f.shape[0] as f64;
                return (0..3).map(|c| f.r[c] as f64 * e).sum::<f64>();
            }
            let shear = if f.is_sheared() { f.shear } else { 0.0 };
            let e_s = mean_env(&f.support, shear);
            let e_w = mean_env(&whole, 0.0);
            (0..3)
                .map(|c| f.r[c] as f64 * e_s + f.rd[c] as f64 * e_w)
                .sum::<f64>()
        })
        .sum()
}

/// A faint diffuse patch set (relative noise larger than the reading, the
/// solid-reading estimate about 2.4 sigma, so the clamp of a coefficient
/// at zero adds 0.1 %): the relit energy,
/// under a flat and a sloped environment, is the truth's within 1 % on
/// average over noise draws; dropping faint readings as "nothing" would
/// lose a fifth of it.
#[test]
fn relit_energy_of_faint_diffuse_patches_is_unbiased() {
    let (n, draws, r) = (2000usize, 8u64, 0.02);
    for set in [PatternSet::Moments11, PatternSet::Report9] {
        for g in [0.0, 1.0] {
            let mut ratio = 0.0;
            let mut nothing = 0usize;
            for draw in 0..draws {
                let mut rng = SplitMix64::new(100 + draw);
                let (images, relvars) = readings(set, &vec![r; n], 1.15, 1e-4, &mut rng);
                let fits = fit(set, &images, &relvars, fit::tuning::SELECTION_Z);
                nothing += n - fits.len();
                let truth = n as f64 * 3.0 * r * (1.0 + 0.5 * g);
                ratio += relit_energy(&fits, g) / truth;
            }
            let ratio = ratio / draws as f64;
            eprintln!(
                "{set}, env 1 + {g} u: relit / truth {ratio:.4}, nothing {nothing} of {}",
                n * draws as usize
            );
            assert!(
                (ratio - 1.0).abs() < 0.01,
                "{set}, env 1 + {g} u: relit energy {ratio:.4} of the truth"
            );
        }
    }
}

/// Pixel-patches whose light falls off across the patch, as a diffuse
/// surface near the monitor sees it (weight `1 + 1.5 u - 0.6 v + 0.8 uv`
/// over the pixel centres, positive everywhere), with little noise: on the
/// identifiable sets selection gives them the smooth weight, whose light
/// under an environment linear over the patch is the truth's, where the
/// diffuse model's uniform weight misses by several per cent; `report9`,
/// which cannot determine the weight, never chooses it.
#[test]
fn a_smooth_falloff_gets_the_smooth_weight_and_its_light() {
    let weight = |u: f64, v: f64| 1.0 + 1.5 * u - 0.6 * v + 0.8 * u * v;
    let (mut mu, mut total) = ([0.0f64; 6], 0.0f64);
    for y in 0..FRAME.h {
        for x in 0..FRAME.w {
            let u = (x as f64 + 0.5) / FRAME.w as f64;
            let v = (y as f64 + 0.5) / FRAME.h as f64;
            let q = weight(u, v);
            total += q;
            for (mi, t) in mu.iter_mut().zip([1.0, u, v, u * u, u * v, v * v]) {
                *mi += q * t;
            }
        }
    }
    let mu = mu.map(|x| x / total);
    let (n, r, g) = (500usize, 0.05, 1.0);
    let truth = n as f64 * 3.0 * r * (1.0 + g * mu[1]);
    let uniform = n as f64 * 3.0 * r * (1.0 + g * 0.5);
    assert!(
        (uniform / truth - 1.0).abs() > 0.03,
        "the case must tell the models apart"
    );
    for set in [
        PatternSet::Moments11,
        PatternSet::Moments6,
        PatternSet::Report9,
    ] {
        let mut rng = SplitMix64::new(21);
        let (images, relvars) = readings_of(set, mu, &vec![r; n], 0.0, 1e-5, &mut rng);
        let fits = fit(set, &images, &relvars, fit::tuning::SELECTION_Z);
        let smooth = fits.iter().filter(|f| f.model == Model::Smooth).count();
        let ratio = relit_energy(&fits, g) / truth;
        let models: Vec<(Model, usize)> = Model::ALL
            .iter()
            .map(|&m| (m, fits.iter().filter(|f| f.model == m).count()))
            .collect();
        eprintln!("{set}: smooth {smooth} of {n}, relit / truth {ratio:.5} {models:?}");
        if set == PatternSet::Report9 {
            assert_eq!(smooth, 0, "report9 cannot determine a smooth weight");
        } else {
            assert!(smooth >= n * 95 / 100, "{set}: smooth for {smooth} of {n}");
            assert!(
                (ratio - 1.0).abs() < 2e-3,
                "{set}: relit energy {ratio:.5} of the truth"
            );
        }
    }
}

/// A lobe over an off-centre quarter of the patch, its readings noisy
/// enough that the nested test at the default rate often calls it diffuse:
/// choosing by prediction error (`FitOptions::cp`) keeps more of them as
/// lobes and relights them closer to the truth under a sloped environment
/// (`1 + g u`, where a diffuse fit misplaces the lobe's light).
#[test]
fn choosing_by_prediction_error_relights_noisy_lobes_closer() {
    let lobe = Support {
        x0: 20,
        x1: 32,
        y0: 4,
        y1: 16,
    };
    let mu = lobe.moments(FRAME).0;
    let (n, r, g) = (3000usize, 0.05, 4.0);
    let truth = 3.0 * r * (1.0 + g * mu[1]);
    for set in [PatternSet::Moments11, PatternSet::Report9] {
        let mut rng = SplitMix64::new(7);
        let (images, relvars) = readings_of(set, mu, &vec![r; n], 0.0, 0.02, &mut rng);
        let mut rms = [0.0; 2];
        let mut lobes = [0usize; 2];
        for (i, cp) in [false, true].into_iter().enumerate() {
            let opts = FitOptions {
                select: true,
                cp,
                ..FitOptions::default()
            };
            let fits = fit_with(set, &images, &relvars, &opts);
            let mut sq = (n - fits.len()) as f64 * truth * truth;
            for f in &fits {
                sq += (relit_energy(std::slice::from_ref(f), g) - truth).powi(2);
                lobes[i] += usize::from(f.model != Model::Diffuse);
            }
            rms[i] = (sq / n as f64).sqrt() / truth;
        }
        eprintln!(
            "{set}: relative relit RMS test {:.4} ({} lobes), cp {:.4} ({} lobes)",
            rms[0], lobes[0], rms[1], lobes[1]
        );
        assert!(lobes[1] > lobes[0], "{set}: {lobes:?}");
        assert!(rms[1] < 0.9 * rms[0], "{set}: relit RMS {rms:?}");
    }
}

/// Selection's shrinkage of a noisy support towards the patch
/// (`FitOptions::shrink`): on noisy lobes of the identifiable sets (5 %
/// noise per reading) the relit error under maps with a sun and a sky
/// falls (2-3 % here: the shares are small where the lobe stands well
/// above the noise), each pixel keeps its solid reading, and noise-free
/// readings keep the support as it was.
#[test]
fn shrinking_noisy_shapes_towards_the_patch_relights_them_closer() {
    let lobe = Support {
        x0: 6,
        x1: 16,
        y0: 5,
        y1: 13,
    };
    let mu = lobe.moments(FRAME).0;
    let n = 3000usize;
    // Maps over the patch: a sky sloping across it and a 5x5-pixel sun, at
    // a few places inside and beside the lobe.
    let maps: Vec<Vec<f64>> = [(3, 3), (10, 8), (14, 11), (22, 6), (28, 20)]
        .iter()
        .map(|&(sx, sy)| {
            (0..FRAME.w * FRAME.h)
                .map(|i| {
                    let (x, y) = ((i % FRAME.w) as i64, (i / FRAME.w) as i64);
                    let sun = (x - sx).abs() <= 2 && (y - sy).abs() <= 2;
                    0.5 + x as f64 / FRAME.w as f64 + if sun { 4.0 } else { 0.0 }
                })
                .collect()
        })
        .collect();
    let mean_over = |s: &Support, shear: f32, map: &[f64]| {
        let (mut sum, mut count) = (0.0, 0.0);
        for b in s.strips(shear, FRAME).as_slice() {
            for y in b.y0..b.y1 {
                for x in b.x0..b.x1 {
                    sum += map[y as usize * FRAME.w as usize + x as usize];
                    count += 1.0;
                }
            }
        }
        sum / count
    };
    let whole = Support::whole(FRAME);
    for set in [PatternSet::Moments11, PatternSet::Moments6] {
        for (rel, noisy) in [(0.05, true), (0.0, false)] {
            let mut rng = SplitMix64::new(3);
            let (images, relvars) = readings_of(set, mu, &vec![0.2; n], rel, 1e-4, &mut rng);
            let mut err = [0.0f64; 2];
            let mut fitted = Vec::new();
            for (i, shrink) in [false, true].into_iter().enumerate() {
                let opts = FitOptions {
                    select: true,
                    shrink,
                    ..FitOptions::default()
                };
                let fits = fit_with(set, &images, &relvars, &opts);
                assert_eq!(fits.len(), n, "{set}: every pixel sees the lobe");
                // (A compact lobe: no pixel takes the smooth weight, whose
                // relit value this test does not evaluate.)
                assert!(fits.iter().all(|f| f.model != Model::Smooth), "{set}");
                for map in &maps {
                    let truth = 3.0 * 0.2 * mean_over(&lobe, 0.0, map);
                    let e_w = mean_over(&whole, 0.0, map);
                    for f in &fits {
                        let e_s = mean_over(&f.support, f.shear, map);
                        let relit: f64 = (0..3)
                            .map(|c| f.r[c] as f64 * e_s + f.rd[c] as f64 * e_w)
                            .sum();
                        err[i] += (relit - truth).powi(2);
                    }
                }
                fitted.push(fits);
            }
            let (plain, shrunk) = (&fitted[0], &fitted[1]);
            let moved = plain
                .iter()
                .zip(shrunk)
                .filter(|(a, b)| a.model == Model::Support && b.model == Model::DiffuseSupport)
                .count();
            for (a, b) in plain.iter().zip(shrunk) {
                if a.model == Model::Support && b.model == Model::DiffuseSupport {
                    assert_eq!(a.support, b.support);
                    for c in 0..3 {
                        let total = b.r[c] + b.rd[c];
                        assert!((total - a.r[c]).abs() <= 1e-6 * a.r[c].abs().max(1e-6));
                    }
                }
            }
            eprintln!(
                "{set} noise {rel}: relit RMS without shrinkage {:.4}, with {:.4}; {moved} of {n} shrunk",
                err[0].sqrt(),
                err[1].sqrt()
            );
            if noisy {
                assert!(moved > n / 4, "{set}: {moved} shrunk");
                assert!(err[1] < 0.99 * err[0], "{set}: {err:?}");
            } else {
                assert_eq!(moved, 0, "{set}: noise-free supports stay as fitted");
                assert_eq!(err[0], err[1]);
            }
        }
    }
}
