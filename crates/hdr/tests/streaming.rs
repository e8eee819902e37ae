//! The row-block parallel merge gives the same result however the work is
//! shared out: any thread count, any image height (blocks cut short at the
//! bottom), and any crop of rows merged on its own.

use hdr::synth::{radiance_ramp, SynthCamera};
use hdr::{merge_bracket, Exposure, MergeOptions, Merged, Pixels, Shot};

const TIMES: [f64; 4] = [1.0 / 256.0, 1.0 / 32.0, 0.25, 2.0];

fn bracket(w: usize, h: usize) -> Vec<Shot> {
    let cam = SynthCamera::new(w, h);
    let radiance = radiance_ramp(w, h, 0.001, 300.0);
    TIMES
        .iter()
        .enumerate()
        .map(|(k, &t)| Shot {
            path: format!("raw{k}").into(),
            width: w,
            height: h,
            exposure: Exposure::explicit(t),
            pixels: Pixels::Linear16 {
                data: cam.raw(&radiance, t * (1.0 + 0.01 * k as f64), k as u64),
                black: cam.black_level as f32,
                white: cam.white_level as f32,
            },
        })
        .collect()
}

fn merge_with_threads(shots: &[Shot], threads: usize, options: &MergeOptions) -> Merged {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| merge_bracket(shots, None, options).unwrap())
}

#[test]
fn any_thread_count_gives_bit_identical_merges() {
    // 37 rows: not a multiple of any block size.
    let shots = bracket(61, 37);
    let options = MergeOptions::default();
    let one = merge_with_threads(&shots, 1, &options);
    for threads in [2, 3, 5] {
        let many = merge_with_threads(&shots, threads, &options);
        assert_eq!(one.image.data, many.image.data, "{threads} threads");
        assert_eq!(one.image.relvar, many.image.relvar, "{threads} threads");
        assert_eq!(one.confidence, many.confidence, "{threads} threads");
        assert_eq!(one.report, many.report, "{threads} threads");
    }
    assert!(one.report.n_saturated > 0 || one.report.n_dark > 0 || one.image.all_finite());
}

#[test]
fn rows_merged_alone_equal_the_same_rows_of_the_whole() {
    let (w, h) = (40, 53);
    let shots = bracket(w, h);
    // Fixed times: the ratio estimate would differ on a crop.
    let options = MergeOptions {
        estimate_ratios: false,
        ..Default::default()
    };
    let whole = merge_bracket(&shots, None, &options).unwrap();
    let (r0, r1) = (7, 30);
    let crop: Vec<Shot> = shots
        .iter()
        .map(|s| {
            let Pixels::Linear16 { data, black, white } = &s.pixels else {
                unreachable!()
            };
            Shot {
                height: r1 - r0,
                pixels: Pixels::Linear16 {
                    data: data[3 * w * r0..3 * w * r1].to_vec(),
                    black: *black,
                    white: *white,
                },
                ..s.clone()
            }
        })
        .collect();
    let part = merge_bracket(&crop, None, &options).unwrap();
    assert_eq!(part.image.data[..], whole.image.data[w * r0..w * r1]);
    assert_eq!(
        part.image.relvar.as_ref().unwrap()[..],
        whole.image.relvar.as_ref().unwrap()[w * r0..w * r1]
    );
    // Flag counts add up over the blocks.
    let sat = whole.confidence[w * r0..w * r1]
        .iter()
        .filter(|c| **c == hdr::Confidence::Saturated)
        .count();
    assert_eq!(part.report.n_saturated, sat);
}
