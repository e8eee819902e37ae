//! Bounded-time mutation fuzzing of the readers of untrusted files, on
//! stable Rust and inside `cargo test`.
//!
//! A campaign starts from seed files written by the product's own writers
//! and feeds each reader a fixed number of mutants (bit flips, byte
//! overwrites, truncations, insertions, deletions, size fields set to absurd
//! values, numbers in text replaced by huge ones), from a fixed seed, so a
//! failure reproduces. Every mutant must be read without a panic, without
//! any single allocation above [`MAX_ALLOCATION`] (a counting global
//! allocator watches every thread), and end in either a value or an error
//! that names the file. A failing mutant is saved under the target's
//! temporary directory and named in the failure.
//!
//! `FUZZ_ITERATIONS=N` sets the number of mutants per campaign (the
//! `#[ignore]`d long runs use it; the default runs are sized to add a few
//! seconds each to the suite).
//!
//! Included by path from the fuzz tests of several crates, so that there
//! is one harness.

#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Largest single allocation a reader may make while reading a mutant.
/// Readers run with small pixel limits here, so anything above this is an
/// allocation sized by an unchecked header field.
pub const MAX_ALLOCATION: usize = 64 << 20;

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only records sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Largest single allocation of the process so far.
pub fn largest_allocation() -> usize {
    LARGEST.load(Ordering::Relaxed)
}

/// A small deterministic generator (SplitMix64).
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

/// Values that break size arithmetic: zero, one, the largest and sign
/// boundaries of 16 and 32 bits, and the 200000 of a reported attack.
const ABSURD: [u32; 10] = [
    0,
    1,
    0xFFFF,
    0x8000,
    0x7FFF_FFFF,
    0x8000_0000,
    0xFFFF_FFFF,
    200_000,
    0x0001_0000,
    0x0100_0000,
];

/// Numbers that text formats (TOML, JSON, Radiance headers) may be given.
const HUGE_NUMBERS: [&str; 7] = [
    "200000",
    "4294967296",
    "99999999999999999999999",
    "-1",
    "0",
    "1e308",
    "65536",
];

/// A position to mutate: near the start (where headers and their size
/// fields live) half of the time, anywhere otherwise.
fn position(rng: &mut Rng, len: usize) -> usize {
    if rng.chance(0.5) {
        rng.below(len.min(256))
    } else {
        rng.below(len)
    }
}

/// Writes an absurd size at a random place, as a 16- or 32-bit value in
/// either byte order (EXR and field files are little-endian; JPEG, PNG and
/// big-endian TIFF are not).
fn absurd_size(out: &mut [u8], rng: &mut Rng) {
    let v = ABSURD[rng.below(ABSURD.len())];
    let bytes: Vec<u8> = match rng.below(4) {
        0 => v.to_le_bytes().to_vec(),
        1 => v.to_be_bytes().to_vec(),
        2 => (v as u16).to_le_bytes().to_vec(),
        _ => (v as u16).to_be_bytes().to_vec(),
    };
    if out.len() >= bytes.len() {
        let at = position(rng, out.len() - bytes.len() + 1);
        out[at..at + bytes.len()].copy_from_slice(&bytes);
    }
}

/// Replaces one run of ASCII digits by a huge or negative number.
fn huge_number(out: &mut Vec<u8>, rng: &mut Rng) {
    let runs: Vec<(usize, usize)> = {
        let mut runs = Vec::new();
        let mut i = 0;
        while i < out.len() {
            if out[i].is_ascii_digit() {
                let start = i;
                while i < out.len() && out[i].is_ascii_digit() {
                    i += 1;
                }
                runs.push((start, i));
            } else {
                i += 1;
            }
        }
        runs
    };
    if runs.is_empty() {
        return;
    }
    let (a, b) = runs[rng.below(runs.len())];
    let number = HUGE_NUMBERS[rng.below(HUGE_NUMBERS.len())];
    out.splice(a..b, number.bytes());
}

/// One mutant of `seed`: one to four mutations of the kinds above.
pub fn mutate(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut out = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        if out.is_empty() {
            out.push(rng.next_u64() as u8);
        }
        let len = out.len();
        match rng.below(8) {
            0 => {
                for _ in 0..1 + rng.below(8) {
                    let at = position(rng, len);
                    out[at] ^= 1 << rng.below(8);
                }
            }
            1 => {
                let at = position(rng, len);
                out[at] = [0, 0xFF, 0x7F, 0x80][rng.below(4)];
            }
            2 => out.truncate(rng.below(len)),
            3 => {
                let at = position(rng, len + 1).min(len);
                let n = 1 + rng.below(64);
                let junk: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                out.splice(at..at, junk);
            }
            4 => {
                let at = position(rng, len);
                let n = (1 + rng.below(32)).min(len - at);
                out.drain(at..at + n);
            }
            5 | 6 => absurd_size(&mut out, rng),
            _ => huge_number(&mut out, rng),
        }
    }
    out
}

/// What reading one mutant gave.
pub enum Outcome {
    /// The reader accepted it (and whatever checks the campaign makes on
    /// the value passed).
    Accepted,
    /// The reader refused it with this message.
    Refused(String),
}

/// Tally of a campaign.
#[derive(Debug, Default)]
pub struct Tally {
    /// Mutants read.
    pub cases: usize,
    /// Mutants accepted.
    pub accepted: usize,
    /// Mutants refused with a clean error.
    pub refused: usize,
}

/// Checks a campaign of `n` mutants: every mutant read, some refused (the
/// mutations reach the checks) and some accepted (they do not only
/// destroy the file).
pub fn check(t: Tally, n: usize) {
    assert_eq!(t.cases, n);
    assert!(t.refused > 0, "{t:?}");
    assert!(t.accepted > 0, "{t:?}");
}

/// Mutants per campaign: `FUZZ_ITERATIONS` when set, else `default`.
pub fn iterations(default: usize) -> usize {
    std::env::var("FUZZ_ITERATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Where failing mutants are kept.
fn failure_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures")
}

fn keep(name: &str, case: usize, bytes: &[u8]) -> PathBuf {
    let dir = failure_dir();
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!("{name}-{case}.bin"));
    let _ = std::fs::write(&path, bytes);
    path
}

/// Runs `n` mutants of `seeds` through `read`, which gets the mutant's
/// bytes and must name `file_name` in any error it returns. Fails on a
/// panic, an allocation above [`MAX_ALLOCATION`], or an error that does not
/// name the file.
pub fn campaign(
    name: &str,
    seeds: &[Vec<u8>],
    n: usize,
    rng_seed: u64,
    file_name: &str,
    mut read: impl FnMut(&[u8]) -> Outcome,
) -> Tally {
    assert!(!seeds.is_empty(), "{name}: no seeds");
    let mut rng = Rng::new(rng_seed);
    let mut tally = Tally::default();
    for case in 0..n {
        let seed = &seeds[rng.below(seeds.len())];
        let mutant = mutate(seed, &mut rng);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&mutant)));
        let largest = largest_allocation();
        let fail = |why: String| -> ! {
            let kept = keep(name, case, &mutant);
            panic!("{name}: mutant {case} ({}): {why}", kept.display())
        };
        match outcome {
            Err(_) => fail("the reader panicked".into()),
            Ok(_) if largest > MAX_ALLOCATION => fail(format!(
                "an allocation of {largest} bytes (bound {MAX_ALLOCATION})"
            )),
            Ok(Outcome::Refused(e)) if !e.contains(file_name) => {
                fail(format!("the error does not name the file: {e}"))
            }
            Ok(Outcome::Refused(_)) => tally.refused += 1,
            Ok(Outcome::Accepted) => tally.accepted += 1,
        }
        tally.cases += 1;
    }
    // Shown with --nocapture: how much of each campaign got past the checks.
    eprintln!("{name}: {tally:?}");
    tally
}

/// A scratch directory for mutants, in memory where the system has one:
/// a campaign writes thousands of small files.
pub fn scratch() -> tempfile::TempDir {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        tempfile::tempdir_in(shm).expect("tempdir")
    } else {
        tempfile::tempdir().expect("tempdir")
    }
}

/// Writes `bytes` to `dir/name` (the reader under test reads files).
pub fn put(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("write mutant");
    path
}
