//! Shots prepared for the merge and for ratio estimation: each shot's
//! native samples decoded (through per-level tables for 8-bit input) to
//! linear values with a quantisation variance, a state (valid, saturated,
//! clipped) and a first-pass weight, at the shot's effective exposure.

use crate::blocks::ClipBlocks;
use crate::error::{Error, Result};
use crate::options::{MergeOptions, Weighting};
use crate::response::{ResponseCurve, N_LEVELS};
use crate::shot::{check_bracket, Exposure, Pixels, Shot};

/// Whether a sample may be used.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum State {
    Valid,
    Saturated,
    Clipped,
}

/// One shot prepared for the merge: how to turn its values into linear
/// samples with a variance.
pub(crate) struct Prepared<'a> {
    /// Effective exposure (seconds, scaled to the reference ISO/aperture).
    pub tau: f64,
    pub(crate) data8: &'a [u8],
    data16: &'a [u16],
    lin: [[f32; N_LEVELS]; 3],
    qvar8: [[f32; N_LEVELS]; 3],
    state8: [State; N_LEVELS],
    hat8: [f32; N_LEVELS],
    black: f32,
    inv_range: f32,
    sat_dn: f32,
    qvar16: f32,
    /// Per channel, photon-noise variance per unit of linear signal (the
    /// inverse of the electrons at full scale for the sensor model).
    shot_var: [f64; 3],
    /// Per channel, read variance in full-scale units.
    read_var: [f64; 3],
    /// Signal above which a sample is above the noise floor.
    pub floor: f64,
    /// Linear signal at the saturation threshold, per channel.
    pub y_sat: [f64; 3],
    /// Linear signal from which a sample may be a clipped one: 8-bit,
    /// [`RELIABLE_LEVEL_MARGIN`] levels below saturation (a JPEG rings a
    /// clipped region down by several levels); raw, `y_sat`.
    pub(crate) y_clip: [f64; 3],
    /// Per channel, `ln y` of the lowest and highest sample that ratio
    /// estimation trusts (well exposed, at levels the curve is sure of).
    pub reliable_range: [(f64, f64); 3],
    /// 8-bit input: per channel and level, whether ratio estimation may use it.
    reliable8: [[bool; N_LEVELS]; 3],
    /// 8-bit input: per channel and level, the first-pass weight and
    /// weight times radiance, `(w, w y / τ)` (weights from the measured
    /// value depend on the level alone). Refreshed by [`Prepared::set_tau`].
    first8: Vec<[[f64; 2]; N_LEVELS]>,
    weighting: Weighting,
    /// `1 / tau`, so the inner loops multiply.
    pub(crate) inv_tau: f64,
}

/// A sample decoded for the merge, with its first-pass weight.
#[derive(Clone, Copy)]
pub(crate) struct Sample {
    pub(crate) y: f32,
    pub(crate) q: f32,
    pub(crate) state: State,
    pub(crate) h: f32,
    pub(crate) w1: f64,
    pub(crate) wx1: f64,
}

impl Prepared<'_> {
    /// Sets the effective exposure and refreshes what depends on it.
    pub(crate) fn set_tau(&mut self, tau: f64) {
        self.tau = tau;
        self.inv_tau = 1.0 / tau;
        if self.data8.is_empty() {
            return;
        }
        let mut tables = std::mem::take(&mut self.first8);
        tables.resize(3, [[0.0; 2]; N_LEVELS]);
        for (c, table) in tables.iter_mut().enumerate() {
            for (z, entry) in table.iter_mut().enumerate() {
                let y = self.lin[c][z] as f64;
                let w = self.first_weight(c, y, self.qvar8[c][z], self.hat8[z]);
                *entry = [w, w * y / self.tau];
            }
        }
        self.first8 = tables;
    }

    #[inline]
    fn first_weight(&self, c: usize, y: f64, q: f32, h: f32) -> f64 {
        match self.weighting {
            Weighting::Noise => self.tau * self.tau / self.variance(c, y, q),
            Weighting::Hat => h as f64,
        }
    }

    /// The sample of pixel `p`, channel `c`, with its first-pass weight.
    #[inline]
    pub(crate) fn merge_sample(&self, p: usize, c: usize) -> Sample {
        if !self.data8.is_empty() {
            let z = self.data8[3 * p + c] as usize;
            let [w1, wx1] = self.first8[c][z];
            Sample {
                y: self.lin[c][z],
                q: self.qvar8[c][z],
                state: self.state8[z],
                h: self.hat8[z],
                w1,
                wx1,
            }
        } else {
            let (y, q, state, h) = self.sample(p, c);
            let w1 = self.first_weight(c, y as f64, q, h);
            Sample {
                y,
                q,
                state,
                h,
                w1,
                wx1: w1 * y as f64 * self.inv_tau,
            }
        }
    }

    /// Linear value, quantisation variance, state and hat weight.
    #[inline]
    pub(crate) fn sample(&self, p: usize, c: usize) -> (f32, f32, State, f32) {
        if !self.data8.is_empty() {
            let z = self.data8[3 * p + c] as usize;
            (
                self.lin[c][z],
                self.qvar8[c][z],
                self.state8[z],
                self.hat8[z],
            )
        } else {
            let dn = self.data16[3 * p + c] as f32;
            let y = (dn - self.black) * self.inv_range;
            let state = if dn >= self.sat_dn {
                State::Saturated
            } else {
                State::Valid
            };
            (y, self.qvar16, state, y.min(1.0 - y).max(0.0) + 1e-3)
        }
    }

    /// Linear value if ratio estimation may use the sample: unsaturated,
    /// well above the noise floor, and (8-bit) at a level the curve is sure of.
    #[inline]
    pub(crate) fn reliable(&self, p: usize, c: usize) -> Option<f32> {
        if !self.data8.is_empty() {
            let z = self.data8[3 * p + c] as usize;
            return self.reliable8[c][z].then_some(self.lin[c][z]);
        }
        let (y, _, s, _) = self.sample(p, c);
        let (lo, hi) = self.reliable_range[c];
        let ln = (y.max(1e-30) as f64).ln();
        (s == State::Valid && ln > lo && ln < hi).then_some(y)
    }

    /// Where this shot's clipped samples are (8-bit; nothing for linear
    /// input).
    pub(crate) fn clip_blocks(&self, width: usize, height: usize) -> ClipBlocks {
        if self.data8.is_empty() {
            return ClipBlocks::none(width);
        }
        let mut clips = [[false; 256]; 3];
        for (c, table) in clips.iter_mut().enumerate() {
            for (z, entry) in table.iter_mut().enumerate() {
                *entry = self.clips8(c, z as u8);
            }
        }
        ClipBlocks::of(self.data8, (width, height), &clips)
    }

    /// 8-bit input: whether level `z` of channel `c` may be a clipped
    /// sample (saturated, or in the band a JPEG rings a clipped region
    /// down to).
    #[inline]
    pub(crate) fn clips8(&self, c: usize, z: u8) -> bool {
        self.lin[c][z as usize] as f64 >= self.y_clip[c]
    }

    /// Variance of a linear sample `y` of channel `c` whose level (or DN)
    /// contributes the quantisation/encoding variance `qvar`.
    #[inline]
    pub(crate) fn variance(&self, c: usize, y: f64, qvar: f32) -> f64 {
        y.max(0.0) * self.shot_var[c] + self.read_var[c] + qvar as f64
    }
}

/// The per-level tables shared by every shot of a bracket: for 8-bit
/// input, linear value, quantisation step and variance, state and hat
/// weight of each level (zero tables for linear input).
#[derive(Clone, Copy)]
struct LevelTables {
    lin: [[f32; N_LEVELS]; 3],
    steps: [[f32; N_LEVELS]; 3],
    qvar8: [[f32; N_LEVELS]; 3],
    state8: [State; N_LEVELS],
    hat8: [f32; N_LEVELS],
    /// 8-bit levels at and above this are saturated.
    saturation_level: usize,
}

pub(crate) fn prepare<'a>(
    shots: &'a [Shot],
    curve: Option<&ResponseCurve>,
    options: &MergeOptions,
) -> Result<Vec<Prepared<'a>>> {
    check_bracket(shots)?;
    options.noise.validate()?;
    let curve = bracket_curve(shots, curve)?;
    let tables = level_tables(curve, options)?;
    if !(options.raw_saturation > 0.0 && options.raw_saturation <= 1.0) {
        return Err(Error::invalid("raw_saturation", "must be in (0, 1]"));
    }
    shots
        .iter()
        .map(|s| {
            let mut p = prepare_shot(s, &shots[0].exposure, curve, &tables, options)?;
            p.set_tau(p.tau);
            Ok(p)
        })
        .collect()
}

/// The response curve the bracket is merged through: required for 8-bit
/// non-linear shots, ignored (with a warning) for linear ones.
fn bracket_curve<'c>(
    shots: &[Shot],
    curve: Option<&'c ResponseCurve>,
) -> Result<Option<&'c ResponseCurve>> {
    let nonlinear = matches!(shots[0].pixels, Pixels::Nonlinear8(_));
    match (nonlinear, curve) {
        (true, None) => Err(Error::Bracket(format!(
            "{} is 8-bit non-linear: merging it needs a response curve (hdr calibrate)",
            shots[0].path.display()
        ))),
        (true, Some(c)) => Ok(Some(c)),
        (false, Some(c)) => {
            tracing::warn!(curve = %c.id, "linear input: the response curve is not used");
            Ok(None)
        }
        (false, None) => Ok(None),
    }
}

/// The per-level tables of 8-bit input from the curve and the JPEG
/// settings: quantisation plus encoding noise (measured, when the curve
/// carries its camera's noise; else 1/12 level² plus `jpeg_noise_levels`),
/// and which levels are clipped black, valid or saturated.
fn level_tables(curve: Option<&ResponseCurve>, options: &MergeOptions) -> Result<LevelTables> {
    let lin = curve
        .map(|c| c.linear_tables())
        .unwrap_or([[0.0; N_LEVELS]; 3]);
    let steps = curve
        .map(|c| c.step_tables())
        .unwrap_or([[0.0; N_LEVELS]; 3]);
    let mut qvar8 = [[0f32; N_LEVELS]; 3];
    let assumed: f64 = 1.0 / 12.0 + f64::from(options.jpeg_noise_levels).max(0.0).powi(2);
    let measured = curve.and_then(|c| c.noise.as_ref());
    for c in 0..3 {
        let levels2 = measured.map_or(assumed, |n| n.encoding[c]) as f32;
        for z in 0..N_LEVELS {
            qvar8[c][z] = steps[c][z].powi(2) * levels2;
        }
    }
    let mut state8 = [State::Valid; N_LEVELS];
    let mut hat8 = [0f32; N_LEVELS];
    let (lo, hi) = (
        options.jpeg_dark_level as usize,
        options.jpeg_saturation_level as usize,
    );
    if hi <= lo + 1 {
        return Err(Error::invalid(
            "jpeg_saturation_level",
            "must be above jpeg_dark_level + 1",
        ));
    }
    for z in 0..N_LEVELS {
        state8[z] = if z >= hi {
            State::Saturated
        } else if z <= lo {
            State::Clipped
        } else {
            State::Valid
        };
        hat8[z] = ((z - lo.min(z)).min(hi.saturating_sub(z))) as f32;
    }
    Ok(LevelTables {
        lin,
        steps,
        qvar8,
        state8,
        hat8,
        saturation_level: hi,
    })
}

/// A shot's effective exposure: its time scaled to the ISO and aperture of
/// the reference shot; an error if that is not a positive finite time.
fn effective_exposure(s: &Shot, reference: &Exposure) -> Result<f64> {
    let e = &s.exposure;
    let mut scale = 1.0;
    if let (Some(a), Some(b)) = (e.iso, reference.iso) {
        scale *= a as f64 / b as f64;
    }
    if let (Some(a), Some(b)) = (e.aperture, reference.aperture) {
        scale *= (b as f64 / a as f64).powi(2);
    }
    let tau = e.seconds * scale;
    if !(tau.is_finite() && tau > 0.0) {
        return Err(Error::bad_field(
            &s.path,
            "exposure time",
            format!("{tau} s is not usable"),
        ));
    }
    Ok(tau)
}

/// One shot prepared for the merge: its effective exposure, noise at its
/// ISO, how its native samples decode, its saturation and noise floor, and
/// which of its samples ratio estimation may use. The first-pass weights
/// are filled in by [`Prepared::set_tau`].
fn prepare_shot<'a>(
    s: &'a Shot,
    reference: &Exposure,
    curve: Option<&ResponseCurve>,
    tables: &LevelTables,
    options: &MergeOptions,
) -> Result<Prepared<'a>> {
    let LevelTables {
        lin,
        steps,
        qvar8,
        state8,
        hat8,
        saturation_level: hi,
    } = *tables;
    let e = &s.exposure;
    let tau = effective_exposure(s, reference)?;
    // 8-bit shots through a curve that carries its camera's measured noise
    // state that noise; everything else the sensor model's.
    let measured = match (&s.pixels, curve.and_then(|c| c.noise.as_ref())) {
        (Pixels::Nonlinear8(_), Some(n)) => Some(n),
        _ => None,
    };
    let (shot_var, read_var) = match measured {
        Some(n) => {
            let gain = n.iso_scale(e.iso);
            (n.shot.map(|k| k * gain), n.read.map(|k| k * gain * gain))
        }
        None => (
            [1.0 / options.noise.full_scale_e(e.iso); 3],
            [options.noise.floor(e.iso).powi(2); 3],
        ),
    };
    let (data8, data16, black, inv_range, sat_dn, qvar16, y_sat) = match &s.pixels {
        Pixels::Nonlinear8(d) => {
            let ys = [0, 1, 2].map(|c| lin[c][hi.min(255)] as f64);
            (d.as_slice(), &[][..], 0.0, 0.0, 0.0, 0.0, ys)
        }
        Pixels::Linear16 { data, black, white } => {
            let range = white - black;
            let sat = black + options.raw_saturation * range;
            let ys = (options.raw_saturation) as f64;
            (
                &[][..],
                data.as_slice(),
                *black,
                1.0 / range,
                sat,
                1.0 / (12.0 * range * range),
                [ys; 3],
            )
        }
    };
    let read_max = read_var.iter().copied().fold(0.0, f64::max);
    let floor = options.dark_floor_sigmas * (read_max + qvar16 as f64).sqrt();
    let y_clip = if data8.is_empty() {
        y_sat
    } else {
        let top = hi.saturating_sub(RELIABLE_LEVEL_MARGIN).min(255);
        [0, 1, 2].map(|c| lin[c][top] as f64)
    };
    let (reliable8, reliable_range) =
        reliable_levels(curve, &lin, &steps, floor, y_sat, !data8.is_empty(), hi);
    Ok(Prepared {
        tau,
        data8,
        data16,
        lin,
        qvar8,
        state8,
        hat8,
        black,
        inv_range,
        sat_dn,
        qvar16,
        shot_var,
        read_var,
        floor,
        y_sat,
        y_clip,
        reliable_range,
        reliable8,
        first8: Vec::new(),
        weighting: options.weighting,
        inv_tau: 1.0 / tau,
    })
}

/// Lowest level ratio estimation uses (JPEG noise and the toe's steep
/// curve make darker levels poor evidence).
const RELIABLE_LEVEL_MIN: usize = 8;
/// Levels this far below saturation are the highest ratio estimation uses
/// (knees and JPEG ringing next to white).
const RELIABLE_LEVEL_MARGIN: usize = 10;
/// A level whose quantisation step exceeds this fraction of its value is
/// too coarse (a knee) to measure ratios with.
const RELIABLE_STEP: f32 = 0.08;

/// Which samples ratio estimation may use: per channel and level for 8-bit
/// input (observed during curve recovery, away from black and saturation,
/// not in a knee), and per channel the range of `ln y` in use. Linear input
/// uses the signal range alone: 20 noise floors (or 2 %) to 80 % of
/// saturation.
fn reliable_levels(
    curve: Option<&ResponseCurve>,
    lin: &[[f32; N_LEVELS]; 3],
    steps: &[[f32; N_LEVELS]; 3],
    floor: f64,
    y_sat: [f64; 3],
    eight_bit: bool,
    saturation_level: usize,
) -> ([[bool; N_LEVELS]; 3], [(f64, f64); 3]) {
    let mut ok = [[false; N_LEVELS]; 3];
    let mut range = [(0.0, 0.0); 3];
    let y_lo = (20.0 * floor).max(0.02);
    for c in 0..3 {
        let y_hi = 0.8 * y_sat[c];
        range[c] = (y_lo.ln(), y_hi.ln());
        let Some(curve) = curve.filter(|_| eight_bit) else {
            continue;
        };
        let top = saturation_level.saturating_sub(RELIABLE_LEVEL_MARGIN);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for z in RELIABLE_LEVEL_MIN..top.min(N_LEVELS) {
            let y = lin[c][z] as f64;
            let fine = steps[c][z] <= RELIABLE_STEP * lin[c][z];
            if curve.observed[c][z] > 0 && fine && y > y_lo && y < y_hi {
                ok[c][z] = true;
                lo = lo.min(y.ln());
                hi = hi.max(y.ln());
            }
        }
        range[c] = if lo < hi { (lo, hi + 1e-9) } else { (0.0, 1.0) };
    }
    (ok, range)
}
