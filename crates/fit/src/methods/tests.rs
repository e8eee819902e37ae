//! Tests of the fitting methods and the selection on readings made from known moments.

use super::*;
use crate::tuning::SHEAR_GAIN;
use hemi::PatternSet;

#[test]
fn table_moments_match_the_closed_form() {
    let frame = PatchFrame { w: 37, h: 23 };
    let basis = PatternBasis::new(PatternSet::Report9);
    let opts = FitOptions::default();
    let ctx = Ctx::new(&basis, frame, &opts);
    for s in [
        Support {
            x0: 0,
            x1: 37,
            y0: 0,
            y1: 23,
        },
        Support {
            x0: 3,
            x1: 4,
            y0: 22,
            y1: 23,
        },
        Support {
            x0: 10,
            x1: 30,
            y0: 5,
            y1: 6,
        },
    ] {
        let (a, b) = (ctx.support_moments(s), s.moments(frame));
        for i in 0..6 {
            assert!((a[i] - b[i]).abs() < 1e-12, "{s} {i}: {} vs {}", a[i], b[i]);
        }
    }
}

fn stats_of(set: PatternSet, mus: &[Moments]) -> (PatternBasis, PatchStats) {
    let basis = PatternBasis::new(set);
    let mut stats = PatchStats::new(mus.len());
    for k in 0..basis.n_patterns() {
        let data: Vec<[f32; 3]> = mus
            .iter()
            .map(|mu| {
                let l = basis.readings(mu)[k] as f32;
                [l, l, l]
            })
            .collect();
        stats.add(&basis, k, &data, None);
    }
    (basis, stats)
}

fn rect_mu(s: Support, frame: PatchFrame, r: f64) -> Moments {
    s.moments(frame).map(|x| x * r)
}

#[test]
fn method_names_roundtrip() {
    for m in [
        Method::Fast,
        Method::Lightstage,
        Method::Paper(Step::Pixels(1)),
        Method::Paper(Step::Pixels(4)),
        Method::Paper(Step::Fraction(0.05)),
    ] {
        assert_eq!(Method::from_name(&m.name()), Some(m), "{}", m.name());
    }
    assert_eq!(Method::from_name("paper-0px"), None);
    assert_eq!(Method::from_name("quick"), None);
}

#[test]
fn fast_recovers_rectangles_exactly_with_moment_sets() {
    let frame = PatchFrame { w: 64, h: 48 };
    let truth = [
        Support {
            x0: 10,
            x1: 30,
            y0: 5,
            y1: 9,
        },
        Support {
            x0: 0,
            x1: 1,
            y0: 0,
            y1: 1,
        },
        Support {
            x0: 63,
            x1: 64,
            y0: 20,
            y1: 48,
        },
        Support::whole(frame),
    ];
    let mus: Vec<_> = truth.iter().map(|&s| rect_mu(s, frame, 0.8)).collect();
    for set in [PatternSet::Moments6, PatternSet::Moments11] {
        let (basis, stats) = stats_of(set, &mus);
        let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
        assert_eq!(fits.len(), truth.len());
        for (f, t) in fits.iter().zip(&truth) {
            assert_eq!(f.support, *t, "{set}");
            assert!(f.identifiable);
            assert!((f.r[0] - 0.8).abs() < 1e-5);
            assert!(f.residual < 1e-6, "{}", f.residual);
        }
    }
}

#[test]
fn fast_shears_tilted_lobes_and_leaves_rectangles_axis_aligned() {
    let frame = PatchFrame { w: 64, h: 48 };
    // Tilted lobes built as sheared supports (leaning right and left,
    // one reaching the bottom row) and one plain rectangle.
    let cases = [
        (
            Support {
                x0: 20,
                x1: 26,
                y0: 8,
                y1: 40,
            },
            1.0f32,
        ),
        (
            Support {
                x0: 30,
                x1: 34,
                y0: 4,
                y1: 28,
            },
            -0.75,
        ),
        (
            Support {
                x0: 40,
                x1: 48,
                y0: 16,
                y1: 48,
            },
            0.5,
        ),
        (
            Support {
                x0: 10,
                x1: 30,
                y0: 5,
                y1: 9,
            },
            0.0,
        ),
    ];
    let mus: Vec<_> = cases
        .iter()
        .map(|(s, shear)| s.strips(*shear, frame).moments(frame).map(|x| x * 0.6))
        .collect();
    for set in [PatternSet::Moments6, PatternSet::Moments11] {
        let (basis, stats) = stats_of(set, &mus);
        let sheared = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
        let plain = fit_patch(
            &stats,
            &basis,
            frame,
            &FitOptions {
                shear: false,
                ..FitOptions::default()
            },
            1,
        );
        assert_eq!(sheared.len(), cases.len());
        for ((f, p), (truth, shear)) in sheared.iter().zip(&plain).zip(&cases) {
            assert_eq!(p.shear, 0.0, "{set}: shear off");
            assert!(f.residual <= p.residual, "{set}: {f:?} vs {p:?}");
            if *shear == 0.0 {
                assert_eq!((f.support, f.shear), (*truth, 0.0), "{set}");
                continue;
            }
            // The sheared closed form matches every moment, the
            // rectangle cannot match the uv one.
            assert_eq!(f.shear.signum(), shear.signum(), "{set}: {f:?}");
            assert!(
                f.residual <= SHEAR_GAIN as f32 * p.residual,
                "{set}: {f:?} vs {p:?}"
            );
            let got = f.support.strips(f.shear, frame).moments(frame);
            let want = truth.strips(*shear, frame).moments(frame);
            // Within a pixel: the strips' rounding makes the across
            // width a whole number of pixels.
            for k in 1..6 {
                assert!(
                    (got[k] - want[k]).abs() < 1.0 / 48.0,
                    "{set} moment {k}: {got:?} vs {want:?}"
                );
            }
        }
    }
    // The report set cannot tell var u from var v: no shear there.
    let (basis, stats) = stats_of(PatternSet::Report9, &mus);
    for f in fit_patch(&stats, &basis, frame, &FitOptions::default(), 1) {
        assert_eq!(f.shear, 0.0);
    }
}

#[test]
fn refinement_never_raises_the_error_and_leaves_rectangles_alone() {
    let frame = PatchFrame { w: 64, h: 48 };
    // Lobes that are no rectangle (two overlapping ones, broad and
    // compact) and one exact rectangle.
    let lobe = |a: Support, b: Support| {
        let (ma, mb) = (rect_mu(a, frame, 0.5), rect_mu(b, frame, 0.3));
        Moments(std::array::from_fn(|j| ma[j] + mb[j]))
    };
    let rect = |x0, x1, y0, y1| Support { x0, x1, y0, y1 };
    let mus = vec![
        lobe(rect(2, 60, 3, 40), rect(10, 50, 20, 46)),
        lobe(rect(20, 26, 10, 14), rect(22, 30, 11, 13)),
        lobe(rect(0, 8, 0, 30), rect(0, 3, 20, 48)),
        rect_mu(rect(12, 40, 6, 30), frame, 0.7),
    ];
    for set in [PatternSet::Report9, PatternSet::Moments11] {
        let (basis, stats) = stats_of(set, &mus);
        let closed = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
        let refine = FitOptions {
            refine: true,
            ..FitOptions::default()
        };
        let refined = fit_patch(&stats, &basis, frame, &refine, 1);
        assert_eq!(closed.len(), refined.len());
        let mut moved = 0;
        for (c, r) in closed.iter().zip(&refined) {
            assert!(r.residual <= c.residual * (1.0 + 1e-6), "{set}");
            moved += usize::from(c.support != r.support);
        }
        // With an identifiable set the exact rectangle is no misfit: left
        // as the closed form gave it (with report9 snapping on the ridge
        // leaves a misfit that a move may lower).
        if set == PatternSet::Moments11 {
            assert_eq!(closed[3].support, refined[3].support, "{set}");
        }
        // The broad two-rectangle lobe is polished.
        assert!(moved >= 1, "{set}: nothing refined");
        assert!(refined[0].residual < closed[0].residual, "{set}");
        // With selection the flag changes nothing: on report9 selection
        // refines anyway, on moments11 never.
        let select = FitOptions {
            select: true,
            ..FitOptions::default()
        };
        let select_refine = FitOptions {
            refine: true,
            ..select.clone()
        };
        let a = fit_patch(&stats, &basis, frame, &select, 1);
        let b = fit_patch(&stats, &basis, frame, &select_refine, 1);
        assert_eq!(a, b, "{set}");
    }
    // Without selection report9's refinement stays opt-in: the closed
    // form differs from the refined fit above.
    let (basis, stats) = stats_of(PatternSet::Report9, &mus);
    let plain = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
    let refined = fit_patch(
        &stats,
        &basis,
        frame,
        &FitOptions {
            refine: true,
            ..FitOptions::default()
        },
        1,
    );
    assert_ne!(plain, refined);
}

#[test]
fn report_set_lands_on_the_ridge_and_says_so() {
    // A square and a sliver with the same centre and w^2 + h^2 give the
    // same readings; the canonical answer is the squarest.
    let frame = PatchFrame { w: 100, h: 100 };
    let square = Support {
        x0: 40,
        x1: 60,
        y0: 40,
        y1: 60,
    };
    let sliver = Support {
        x0: 36,
        x1: 64,
        y0: 49,
        y1: 51,
    };
    let (basis, _) = stats_of(PatternSet::Report9, &[]);
    let ra = basis.readings(&rect_mu(square, frame, 1.0));
    let rb = basis.readings(&rect_mu(sliver, frame, 1.0));
    let max_diff = ra
        .iter()
        .zip(&rb)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(max_diff < 1e-3, "{max_diff}");
    let (basis, stats) = stats_of(
        PatternSet::Report9,
        &[rect_mu(sliver, frame, 1.0), rect_mu(square, frame, 1.0)],
    );
    let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
    for f in &fits {
        assert!(!f.identifiable);
        let (w, h) = (f.support.width() as i32, f.support.height() as i32);
        assert!((w - h).abs() <= 2, "{}", f.support);
    }
    // A single-pixel support has no ridge.
    let dot = Support {
        x0: 10,
        x1: 11,
        y0: 70,
        y1: 71,
    };
    let (basis, stats) = stats_of(PatternSet::Report9, &[rect_mu(dot, frame, 2.0)]);
    let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
    assert_eq!(fits[0].support, dot);
    assert!(fits[0].identifiable);
    // On a patch that is not square, the canonical answer is square in
    // monitor pixels, not in patch coordinates.
    let frame = PatchFrame { w: 64, h: 48 };
    for (x0, y0, side) in [(10u16, 8u16, 12u16), (30, 20, 7), (40, 5, 20)] {
        let lobe = Support {
            x0,
            x1: x0 + side,
            y0,
            y1: y0 + side,
        };
        let (basis, stats) = stats_of(PatternSet::Report9, &[rect_mu(lobe, frame, 1.0)]);
        let fits = fit_patch(&stats, &basis, frame, &FitOptions::default(), 1);
        assert_eq!(fits[0].support, lobe);
    }
}

#[test]
fn paper_search_finds_a_rectangle_from_the_whole_patch() {
    let frame = PatchFrame { w: 40, h: 30 };
    let truth = Support {
        x0: 5,
        x1: 17,
        y0: 20,
        y1: 26,
    };
    let (basis, stats) = stats_of(PatternSet::Moments6, &[rect_mu(truth, frame, 1.5)]);
    let opts = FitOptions::with_method(Method::Paper(Step::Pixels(1)));
    let fits = fit_patch(&stats, &basis, frame, &opts, 1);
    assert_eq!(fits[0].support, truth);
    let lightstage = fit_patch(
        &stats,
        &basis,
        frame,
        &FitOptions::with_method(Method::Lightstage),
        1,
    );
    assert_eq!(lightstage[0].support, Support::whole(frame));
    assert_eq!(lightstage[0].model, Model::Diffuse);
    assert!(lightstage[0].residual > fits[0].residual);
}

#[test]
fn selection_picks_the_simplest_adequate_model() {
    let frame = PatchFrame { w: 32, h: 32 };
    let whole = Support::whole(frame);
    let spot = Support {
        x0: 4,
        x1: 8,
        y0: 20,
        y1: 23,
    };
    let diffuse = rect_mu(whole, frame, 1.0);
    let specular = rect_mu(spot, frame, 1.0);
    let both = Moments(std::array::from_fn(|i| {
        diffuse[i] * 0.5 + specular[i] * 0.5
    }));
    let mus = [Moments::ZERO, diffuse, specular, both];
    let (basis, stats) = stats_of(PatternSet::Moments11, &mus);
    let opts = FitOptions {
        select: true,
        ..FitOptions::default()
    };
    let fits = fit_patch(&stats, &basis, frame, &opts, 4);
    let models: Vec<_> = fits.iter().map(|f| (f.pixel, f.model)).collect();
    assert_eq!(
        models,
        vec![
            (1, Model::Diffuse),
            (2, Model::Support),
            (3, Model::DiffuseSupport)
        ]
    );
    let ds = fits[2];
    assert!(
        (ds.rd[0] - 0.5).abs() < 0.1 && (ds.r[0] - 0.5).abs() < 0.1,
        "{ds:?}"
    );
}

/// Readings of `mus` (one per camera pixel) with Gaussian noise of
/// relative standard deviation `rel`, stated in `relvar`.
fn noisy_stats_of(
    set: PatternSet,
    mus: &[Moments],
    rel: f64,
    seed: u64,
) -> (PatternBasis, PatchStats) {
    let basis = PatternBasis::new(set);
    let mut rng = hemi::rng::SplitMix64::new(seed);
    let mut stats = PatchStats::new(mus.len());
    let relvar = vec![(rel * rel) as f32; mus.len()];
    for k in 0..basis.n_patterns() {
        let data: Vec<[f32; 3]> = mus
            .iter()
            .map(|mu| {
                let l = basis.readings(mu)[k] * (1.0 + rel * rng.normal());
                [l as f32; 3]
            })
            .collect();
        stats.add(&basis, k, &data, Some(&relvar));
    }
    (basis, stats)
}

#[test]
fn pooling_cuts_the_noise_of_a_shared_lobe_and_keeps_its_edge() {
    // A 16x12 camera image: the left half sees lobe A, the right half lobe
    // B, each pixel with its own amplitude (a texture).
    let frame = PatchFrame { w: 64, h: 48 };
    let (cw, ch) = (16usize, 12usize);
    let lobe_a = Support {
        x0: 8,
        x1: 30,
        y0: 6,
        y1: 22,
    };
    let lobe_b = Support {
        x0: 38,
        x1: 62,
        y0: 26,
        y1: 46,
    };
    let truth = |p: usize| if p % cw < cw / 2 { lobe_a } else { lobe_b };
    let mus: Vec<Moments> = (0..cw * ch)
        .map(|p| {
            rect_mu(
                truth(p),
                frame,
                0.3 + 0.15 * ((p * 7 + p / cw * 3) % 5) as f64,
            )
        })
        .collect();
    for set in [PatternSet::Report9, PatternSet::Moments11] {
        let mut own_err = 0.0;
        let mut pooled_err = 0.0;
        for seed in 0..4 {
            let (basis, stats) = noisy_stats_of(set, &mus, 0.03, seed);
            let plain = fit_patch(&stats, &basis, frame, &FitOptions::default(), cw);
            let opts = FitOptions {
                pool: true,
                ..FitOptions::default()
            };
            let pooled = fit_patch(&stats, &basis, frame, &opts, cw);
            assert_eq!(plain.len(), cw * ch, "{set}");
            assert_eq!(pooled.len(), cw * ch, "{set}");
            // Error of the support's centre and spread against the truth's.
            let err = |f: &PixelFit| {
                let (a, b) = (
                    f.support.moments(frame),
                    truth(f.pixel as usize).moments(frame),
                );
                let spread = |m: &Moments| m.var_u() + m.var_v();
                let (ca, cb) = (a.centre(), b.centre());
                (ca.0 - cb.0).powi(2) + (ca.1 - cb.1).powi(2) + (spread(&a) - spread(&b)).powi(2)
            };
            own_err += plain.iter().map(err).sum::<f64>();
            pooled_err += pooled.iter().map(err).sum::<f64>();
            // The edge stays: no pixel takes the other half's lobe, or a
            // blend of the two (its centre between them).
            for f in &pooled {
                let c = f.support.moments(frame).centre();
                let t = truth(f.pixel as usize).moments(frame).centre();
                assert!(
                    (c.0 - t.0).abs() < 0.1 && (c.1 - t.1).abs() < 0.1,
                    "{set} pixel {}: centre {c:?}, its lobe's {t:?}",
                    f.pixel
                );
            }
        }
        assert!(
            pooled_err < 0.5 * own_err,
            "{set}: pooled {pooled_err:.3e} against its own {own_err:.3e}"
        );
    }
}

#[test]
fn pooling_leaves_noise_free_pixels_with_different_lobes_alone() {
    // Neighbours whose lobes differ by far more than the noise never join:
    // the fit is the one without pooling.
    let frame = PatchFrame { w: 40, h: 30 };
    let mus: Vec<Moments> = (0..36)
        .map(|p| {
            let (x, y) = ((p % 6) as u16, (p / 6) as u16);
            let s = Support {
                x0: 2 + 5 * x,
                x1: 6 + 5 * x,
                y0: 1 + 4 * y,
                y1: 4 + 4 * y,
            };
            rect_mu(s, frame, 1.0)
        })
        .collect();
    for set in [
        PatternSet::Report9,
        PatternSet::Moments6,
        PatternSet::Moments11,
    ] {
        let (basis, stats) = noisy_stats_of(set, &mus, 1e-4, 9);
        let plain = fit_patch(&stats, &basis, frame, &FitOptions::default(), 6);
        let opts = FitOptions {
            pool: true,
            ..FitOptions::default()
        };
        assert_eq!(fit_patch(&stats, &basis, frame, &opts, 6), plain, "{set}");
    }
}

#[test]
fn block_sums_equal_the_per_pixel_sums_to_the_bit_and_the_statistics() {
    // 150 pixels (two full blocks and a partial one) of random readings
    // with non-finite values and extreme relvars mixed in. The per-pixel
    // sums are a block of one; the statistics path (`PatchStats`, f32 sums
    // per channel, then `G^+ b`) is written apart and agrees to f32
    // rounding.
    let basis = PatternBasis::new(PatternSet::Moments11);
    let opts = FitOptions::default();
    let ctx = Ctx::new(&basis, PatchFrame { w: 30, h: 20 }, &opts);
    let mut rng = hemi::rng::SplitMix64::new(5);
    let n = 150;
    let mut images = Vec::new();
    let mut relvars = Vec::new();
    for _ in 0..basis.n_patterns() {
        let img: Vec<[f32; 3]> = (0..n)
            .map(|i| match i % 37 {
                3 => [f32::NAN, 1.0, 2.0],
                7 => [f32::INFINITY, -1.0, 0.5],
                _ => std::array::from_fn(|_| (rng.normal() * 3.0) as f32),
            })
            .collect();
        let rv: Vec<f32> = (0..n)
            .map(|i| match i % 41 {
                5 => f32::NAN,
                9 => 1e30,
                _ => (rng.uniform() * 1e-2) as f32,
            })
            .collect();
        images.push(img);
        relvars.push(rv);
    }
    let imgs: Vec<&[[f32; 3]]> = images.iter().map(|v| v.as_slice()).collect();
    for with_relvar in [true, false] {
        let rvs: Vec<Option<&[f32]>> = relvars
            .iter()
            .map(|v| with_relvar.then_some(v.as_slice()))
            .collect();
        let stats = PatchStats::from_images(&basis, &imgs, &rvs, 0..n);
        let mut start = 0;
        while start < n {
            let len = (n - start).min(ctx::PIXEL_BLOCK);
            let mut block = vec![(PixelData::default(), [0.0f32; 3]); len];
            ctx.pixel_data_block::<{ ctx::PIXEL_BLOCK }>(&imgs, &rvs, start, &mut block);
            for (i, (d, rgb)) in block.iter().enumerate() {
                let p = start + i;
                let (e, rgb_e) = ctx.pixel_data_readings(&imgs, &rvs, p);
                let bits = |d: &PixelData| {
                    let mut v: Vec<u64> = d.m.0.iter().chain(&d.fm).map(|x| x.to_bits()).collect();
                    v.extend([d.pure, d.yy, d.sigma2].map(f64::to_bits));
                    v
                };
                assert_eq!(bits(d), bits(&e), "pixel {p}");
                assert_eq!(rgb.map(f32::to_bits), rgb_e.map(f32::to_bits));
                let (s, rgb_s) = ctx.pixel_data(&stats, p);
                let scale = d.m.0.iter().fold(1.0f64, |a, x| a.max(x.abs()));
                for j in 0..6 {
                    assert!((d.m[j] - s.m[j]).abs() <= 1e-4 * scale, "pixel {p} m{j}");
                }
                let close = |a: f64, b: f64| (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()));
                assert!(close(d.yy, s.yy), "pixel {p} yy {} vs {}", d.yy, s.yy);
                assert!(close(d.sigma2, s.sigma2), "pixel {p} sigma2");
                for c in 0..3 {
                    assert!(close(rgb[c] as f64, rgb_s[c] as f64), "pixel {p} rgb {c}");
                }
            }
            start += len;
        }
    }
}

/// A broad lobe: `levels` nested rectangles (a stepped falloff) around
/// `(cx, cy)`, each clipped to the patch, total reading 1; and its densest
/// weight (on the innermost rectangle) over the patch mean.
fn stepped_lobe(frame: PatchFrame, cx: f64, cy: f64, half: f64, levels: u32) -> (Moments, f64) {
    let mut sum = Moments::ZERO;
    let mut peak = 0.0;
    for l in 1..=levels {
        let k = half * l as f64 / levels as f64;
        let clip = |c: f64, len: u32| {
            let a = (c - k * len as f64).max(0.0) as u16;
            let b = ((c + k * len as f64).ceil() as u32).clamp(a as u32 + 1, len) as u16;
            (a, b)
        };
        let (x0, x1) = clip(cx * frame.w as f64, frame.w);
        let (y0, y1) = clip(cy * frame.h as f64, frame.h);
        let s = Support { x0, x1, y0, y1 };
        let m = rect_mu(s, frame, 1.0 / levels as f64);
        sum = Moments(std::array::from_fn(|i| sum[i] + m[i]));
        peak += (frame.w * frame.h) as f64 / (levels * s.width() * s.height()) as f64;
    }
    (sum, peak)
}

#[test]
fn report9_two_terms_put_no_spike_on_a_broad_lobe_and_keep_a_one_pixel_caustic() {
    let frame = PatchFrame { w: 64, h: 48 };
    let area = (frame.w * frame.h) as f64;
    let mut rng = hemi::rng::SplitMix64::new(13);
    let (mut mus, mut peaks) = (Vec::new(), Vec::new());
    for _ in 0..400 {
        // Broad lobes centred anywhere, often past the middle towards an
        // edge (where one rectangle cannot reach their spread).
        let (cx, cy) = (rng.uniform(), rng.uniform());
        let half = 0.3 + 0.5 * rng.uniform();
        let levels = 2 + (rng.uniform() * 4.0) as u32;
        let (m, peak) = stepped_lobe(frame, cx, cy, half, levels);
        mus.push(m);
        peaks.push(peak);
    }
    // A diffuse floor with a one-pixel caustic on it: the remainder of the
    // right share is that pixel, of spread zero.
    let spot = Support {
        x0: 40,
        x1: 41,
        y0: 10,
        y1: 11,
    };
    let whole = rect_mu(Support::whole(frame), frame, 0.5);
    let caustic = rect_mu(spot, frame, 0.5);
    mus.push(Moments(std::array::from_fn(|i| whole[i] + caustic[i])));
    let (basis, stats) = stats_of(PatternSet::Report9, &mus);
    let opts = FitOptions {
        select: true,
        ..FitOptions::default()
    };
    let fits = fit_patch(&stats, &basis, frame, &opts, mus.len());
    let mut two_terms = 0;
    for f in &fits {
        let p = f.pixel as usize;
        if p == mus.len() - 1 {
            assert_eq!(f.model, Model::DiffuseSupport, "{f:?}");
            assert_eq!(f.support, spot, "{f:?}");
            continue;
        }
        if f.model != Model::DiffuseSupport {
            continue;
        }
        two_terms += 1;
        // Densest weight of the fit (over the patch mean) against the
        // lobe's: a spike's is fifty times the lobe's or more, a rectangle
        // on the lobe's bright side a few times.
        let a_s = (f.support.width() * f.support.height()) as f64;
        let fit_peak = (f.r[0] as f64 / a_s + f.rd[0] as f64 / area) * area;
        assert!(
            fit_peak < 10.0 * peaks[p],
            "pixel {p}: diffuse + support peaks at {fit_peak:.0}x the patch mean, the lobe at {:.1}x ({f:?})",
            peaks[p]
        );
    }
    assert!(two_terms > 0, "no broad lobe took two terms");
}

#[test]
fn two_terms_recover_a_diffuse_share_between_the_grid_values() {
    let frame = PatchFrame { w: 64, h: 48 };
    let spot = Support {
        x0: 41,
        x1: 50,
        y0: 6,
        y1: 13,
    };
    // Diffuse shares off the grid of `DIFFUSE_SHARES`.
    let shares = [0.3, 0.42, 0.57, 0.72, 0.86];
    let mus: Vec<Moments> = shares
        .iter()
        .map(|&b| {
            let whole = rect_mu(Support::whole(frame), frame, b);
            let lobe = rect_mu(spot, frame, 1.0 - b);
            Moments(std::array::from_fn(|i| whole[i] + lobe[i]))
        })
        .collect();
    for set in [PatternSet::Moments6, PatternSet::Moments11] {
        let (basis, stats) = stats_of(set, &mus);
        // (The smooth weight matches the same six moments on moments11.)
        let opts = FitOptions {
            select: true,
            smooth: false,
            ..FitOptions::default()
        };
        let fits = fit_patch(&stats, &basis, frame, &opts, mus.len());
        assert_eq!(fits.len(), shares.len(), "{set}");
        for (f, &b) in fits.iter().zip(&shares) {
            assert_eq!(f.model, Model::DiffuseSupport, "{set} share {b}: {f:?}");
            assert_eq!(f.support, spot, "{set} share {b}: {f:?}");
            assert!((f.rd[0] as f64 - b).abs() < 1e-3, "{set} share {b}: {f:?}");
        }
    }
}

/// The AVX2 copy of the row loop (plain and with selection) is the
/// portable one compiled for wider vectors: on random rectangles, sheared
/// lobes, diffuse parts, noise and bad readings, both give the same fits to
/// the last bit.
#[test]
fn the_wide_vector_row_loop_fits_exactly_as_the_portable_one() {
    #[cfg(target_arch = "x86_64")]
    {
        if !wide_vectors() {
            eprintln!("this CPU has no AVX2 and FMA: only the portable copy runs here");
            return;
        }
        let frame = PatchFrame { w: 64, h: 48 };
        let mut rng = hemi::rng::SplitMix64::new(11);
        let n = 700;
        let whole = Support::whole(frame).moments(frame);
        for set in [
            PatternSet::Report9,
            PatternSet::Moments6,
            PatternSet::Moments11,
        ] {
            let basis = PatternBasis::new(set);
            let mus: Vec<Moments> = (0..n)
                .map(|i| {
                    let w = 1 + (rng.uniform() * 30.0) as u16;
                    let h = 1 + (rng.uniform() * 30.0) as u16;
                    let x0 = (rng.uniform() * (64 - w) as f64) as u16;
                    let y0 = (rng.uniform() * (48 - h) as f64) as u16;
                    let s = Support {
                        x0,
                        x1: x0 + w,
                        y0,
                        y1: y0 + h,
                    };
                    let shear = if i % 3 == 0 {
                        (rng.uniform() - 0.5) as f32 * 2.0
                    } else {
                        0.0
                    };
                    let m = s.strips(shear, frame).moments(frame);
                    let (r, d) = (rng.uniform(), 0.3 * rng.uniform());
                    Moments(std::array::from_fn(|j| r * m[j] + d * whole[j]))
                })
                .collect();
            let images: Vec<Vec<[f32; 3]>> = (0..basis.n_patterns())
                .map(|k| {
                    mus.iter()
                        .enumerate()
                        .map(|(i, mu)| match i % 97 {
                            13 => [f32::NAN, 0.1, 0.2],
                            _ => {
                                let y = basis.readings(mu)[k] * (1.0 + 0.001 * rng.normal());
                                [y as f32, (0.9 * y) as f32, (0.7 * y) as f32]
                            }
                        })
                        .collect()
                })
                .collect();
            let relvar = vec![1e-6f32; n];
            let imgs: Vec<&[[f32; 3]]> = images.iter().map(|v| v.as_slice()).collect();
            let rvs: Vec<Option<&[f32]>> = imgs.iter().map(|_| Some(relvar.as_slice())).collect();
            for opts in [
                FitOptions::default(),
                FitOptions {
                    polish: 2,
                    ..FitOptions::default()
                },
                FitOptions {
                    refine: true,
                    ..FitOptions::default()
                },
                FitOptions {
                    select: true,
                    ..FitOptions::default()
                },
                FitOptions {
                    select: true,
                    cp: true,
                    ..FitOptions::default()
                },
            ] {
                let ctx = Ctx::new(&basis, frame, &opts);
                // SAFETY: `wide_vectors` said the CPU has the features.
                let row = RowReadings {
                    images: &imgs,
                    relvars: &rvs,
                    shapes: None,
                };
                let wide = unsafe { fit_row_readings_avx2(&ctx, row, 0..n) };
                let portable = fit_row_readings_body(&ctx, row, 0..n);
                assert!(wide.len() > n / 2, "{set}: {} fits", wide.len());
                if opts.select {
                    assert!(
                        wide.iter().any(|f| f.model == Model::DiffuseSupport),
                        "{set}"
                    );
                }
                assert!(
                    wide.iter().any(|f| f.shear != 0.0) || set == PatternSet::Report9,
                    "{set}: no sheared fit"
                );
                let bits = |f: &PixelFit| {
                    let mut v: Vec<u32> =
                        f.r.iter()
                            .chain(&f.rd)
                            .chain(&f.shape)
                            .map(|x| x.to_bits())
                            .collect();
                    v.extend([f.shear.to_bits(), f.residual.to_bits(), f.pixel]);
                    (v, f.model, f.identifiable, f.support)
                };
                let a: Vec<_> = wide.iter().map(bits).collect();
                let b: Vec<_> = portable.iter().map(bits).collect();
                assert_eq!(a, b, "{set}");
            }
        }
    }
}
