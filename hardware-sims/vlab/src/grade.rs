//! Grading a relit picture against the lab's ground truth.
//!
//! A dataset is in calibrated-white units and the truth in monitor
//! radiance, so they differ by one constant: the error is taken after the
//! global scale that fits best.

use hemi::RgbImage;

/// The scale `s` minimising `|s img - truth|` over every channel (0 when
/// `img` is black).
pub fn best_scale<T: Copy + Into<f64>>(img: &RgbImage, truth: &[[T; 3]]) -> f64 {
    let (mut xy, mut xx) = (0.0, 0.0);
    for (p, t) in img.data.iter().zip(truth) {
        for k in 0..3 {
            let x = f64::from(p[k]);
            xy += x * t[k].into();
            xx += x * x;
        }
    }
    if xx > 0.0 {
        xy / xx
    } else {
        0.0
    }
}

/// Relative RMS error of `img` against `truth` after [`best_scale`];
/// infinite when either is black.
pub fn relative_error<T: Copy + Into<f64>>(img: &RgbImage, truth: &[[T; 3]]) -> f64 {
    let yy: f64 = truth
        .iter()
        .flat_map(|t| t.iter().map(|&v| v.into().powi(2)))
        .sum();
    let scale = best_scale(img, truth);
    if scale == 0.0 || yy <= 0.0 {
        return f64::INFINITY;
    }
    let mut err = 0.0;
    for (p, t) in img.data.iter().zip(truth) {
        for k in 0..3 {
            let d = scale * f64::from(p[k]) - t[k].into();
            err += d * d;
        }
    }
    (err / yy).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_error_ignores_a_global_scale_and_sees_shape() {
        let mut img = RgbImage::new(2, 1);
        img.data = vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        let truth: Vec<[f64; 3]> = img
            .data
            .iter()
            .map(|p| p.map(|v| 10.0 * f64::from(v)))
            .collect();
        assert!(relative_error(&img, &truth) < 1e-9);
        assert!((best_scale(&img, &truth) - 10.0).abs() < 1e-12);
        let mut off = truth.clone();
        off[0][0] += 10.0;
        assert!(relative_error(&img, &off) > 0.01);
        assert!(relative_error(&RgbImage::new(2, 1), &truth).is_infinite());
        assert!(relative_error(&img, &[[0.0f32; 3]; 2]).is_infinite());
        // f32 truths (an RgbImage's data) give the same figure.
        let truth32: Vec<[f32; 3]> = truth.iter().map(|t| t.map(|v| v as f32)).collect();
        assert!(relative_error(&img, &truth32) < 1e-6);
    }
}
