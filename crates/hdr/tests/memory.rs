//! Peak memory of the merge: it works from the shots' native samples in row
//! blocks, so beyond the bracket itself it needs the output (RGB f32,
//! `relvar` f32, confidence u8: 17 bytes per pixel) and little else — never a
//! float copy per shot. A counting allocator measures the peak.

use hdr::synth::{radiance_ramp, s_curve, SynthCamera};
use hdr::{merge_bracket, Exposure, MergeOptions, Pixels, ResponseCurve, Shot};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc(layout);
        if !p.is_null() {
            let now = CURRENT.fetch_add(layout.size(), Ordering::SeqCst) + layout.size();
            PEAK.fetch_max(now, Ordering::SeqCst);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        CURRENT.fetch_sub(layout.size(), Ordering::SeqCst);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Bytes allocated at the peak of `f`, above what was live before it.
fn peak_during<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = CURRENT.load(Ordering::SeqCst);
    PEAK.store(base, Ordering::SeqCst);
    let out = f();
    (out, PEAK.load(Ordering::SeqCst) - base)
}

const W: usize = 512;
const H: usize = 384;
const TIMES: [f64; 7] = [
    1.0 / 1024.0,
    1.0 / 256.0,
    1.0 / 64.0,
    1.0 / 16.0,
    0.25,
    1.0,
    4.0,
];

fn check(shots: &[Shot], curve: Option<&ResponseCurve>, what: &str) {
    // Warm the thread pool so its one-off allocations do not count.
    let _ = rayon::join(|| 0, || 0);
    let n = W * H;
    let (merged, peak) = peak_during(|| merge_bracket(shots, curve, &MergeOptions::default()));
    let merged = merged.expect("merge");
    assert!(merged.image.all_finite());
    let output = 17 * n;
    let one_float_copy = 12 * n;
    // Output plus small fixed tables and per-task scratch: far below even
    // one float copy of one shot on top of the output.
    let limit = output + one_float_copy / 4 + (1 << 20);
    assert!(
        peak <= limit,
        "{what}: merge peaked at {peak} bytes above the bracket; output is {output}, limit {limit}"
    );
    assert!(
        peak >= output,
        "{what}: the counter missed the output ({peak})"
    );
    eprintln!("{what}: merge peak {peak} bytes above the bracket, output {output}");
}

#[test]
fn merge_needs_the_output_and_no_float_copies_of_the_shots() {
    let cam = SynthCamera::new(W, H);
    let radiance = radiance_ramp(W, H, 0.002, 200.0);
    let raw: Vec<Shot> = TIMES
        .iter()
        .enumerate()
        .map(|(k, &t)| Shot {
            path: format!("raw{k}").into(),
            width: W,
            height: H,
            exposure: Exposure::explicit(t),
            pixels: Pixels::Linear16 {
                data: cam.raw(&radiance, t, k as u64),
                black: cam.black_level as f32,
                white: cam.white_level as f32,
            },
        })
        .collect();
    check(&raw, None, "raw");
    let jpeg: Vec<Shot> = TIMES
        .iter()
        .enumerate()
        .map(|(k, &t)| Shot {
            path: format!("jpeg{k}").into(),
            width: W,
            height: H,
            exposure: Exposure::explicit(t),
            pixels: Pixels::Nonlinear8(
                cam.expose(&radiance, t, k as u64)
                    .iter()
                    .flat_map(|p| p.map(|v| (s_curve(v) * 255.0).round() as u8))
                    .collect(),
            ),
        })
        .collect();
    let curve = ResponseCurve::from_fn("s-curve", |z| {
        hdr::synth::inverse_s_curve(z as f64 / 255.0).max(1e-6)
    })
    .expect("curve");
    check(&jpeg, Some(&curve), "jpeg");
}
