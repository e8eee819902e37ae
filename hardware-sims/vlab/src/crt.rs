//! The CRT monitor: 8-bit drive levels to emitted radiance, and the
//! refresh flashes that an exposure collects.
//!
//! Response per channel `c` at the screen centre:
//! `L_c(v) = a + (1 - a) (v / 255)^gamma_c` (or a measured-style table),
//! so level 255 at the centre is radiance 1.0, level 0 is the black level
//! `a` (glow and room light on the face plate). Away from the centre the
//! whole output falls off as `1 - falloff * rho^2`, `rho` the distance from
//! the centre normalised to 1 at the corners.
//!
//! Refresh: the beam excites each row once per frame and the phosphor
//! decays exponentially with time constant `tau`, so the screen emits a
//! flash per frame per row. The quoted radiance is the time average; an
//! exposure of length `T` collects `T x radiance x fraction`, the fraction
//! depending on how many flashes fall inside it ([`Crt::exposure_fraction`]).
//! Exposures of a few frames or less vary from shot to shot.

use crate::error::{Error, Result};
use devices::Picture;
use serde::{Deserialize, Serialize};

/// CRT parameters (all have documented defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CrtParams {
    /// Exponent per channel (R, G, B). Default `[2.40, 2.36, 2.46]`.
    pub gamma: [f64; 3],
    /// Radiance of level 0 at the centre, relative to level 255. Default 0.004.
    pub black_level: f64,
    /// Brightness lost at the corners (0.22: corners emit 78% of the centre).
    pub edge_falloff: f64,
    /// Refresh rate in Hz. Default 85.
    pub refresh_hz: f64,
    /// Phosphor decay time constant in seconds. Default 1.5 ms.
    pub phosphor_decay_s: f64,
    /// Optional measured-style table: 256 entries of RGB radiance at the
    /// centre, non-decreasing, replacing the gamma law.
    pub table: Option<Vec<[f64; 3]>>,
}

impl Default for CrtParams {
    fn default() -> Self {
        CrtParams {
            gamma: [2.40, 2.36, 2.46],
            black_level: 0.004,
            edge_falloff: 0.22,
            refresh_hz: 85.0,
            phosphor_decay_s: 0.0015,
            table: None,
        }
    }
}

/// A CRT ready to emit pictures.
#[derive(Clone, Debug)]
pub struct Crt {
    params: CrtParams,
    lut: [[f32; 3]; 256],
}

impl Crt {
    /// Validates `params` and builds the response table.
    pub fn new(params: CrtParams) -> Result<Crt> {
        let p = &params;
        if !p
            .gamma
            .iter()
            .all(|g| g.is_finite() && (1.0..=4.0).contains(g))
        {
            return Err(Error::invalid(
                "crt.gamma",
                "each exponent must be in [1, 4]",
            ));
        }
        if !(p.black_level.is_finite() && (0.0..0.5).contains(&p.black_level)) {
            return Err(Error::invalid("crt.black_level", "must be in [0, 0.5)"));
        }
        if !(p.edge_falloff.is_finite() && (0.0..0.9).contains(&p.edge_falloff)) {
            return Err(Error::invalid("crt.edge_falloff", "must be in [0, 0.9)"));
        }
        if !(p.refresh_hz.is_finite() && (20.0..=500.0).contains(&p.refresh_hz)) {
            return Err(Error::invalid("crt.refresh_hz", "must be in [20, 500] Hz"));
        }
        if !(p.phosphor_decay_s.is_finite()
            && p.phosphor_decay_s > 1e-7
            && p.phosphor_decay_s < 0.1)
        {
            return Err(Error::invalid(
                "crt.phosphor_decay_s",
                "must be in (1e-7, 0.1) s",
            ));
        }
        let mut lut = [[0f32; 3]; 256];
        match &p.table {
            Some(t) => {
                if t.len() != 256 {
                    return Err(Error::invalid(
                        "crt.table",
                        format!("has {} entries, needs 256", t.len()),
                    ));
                }
                for (i, e) in t.iter().enumerate() {
                    for c in 0..3 {
                        if !(e[c].is_finite() && e[c] >= 0.0) {
                            return Err(Error::invalid(
                                format!("crt.table[{i}]"),
                                "radiance must be finite and >= 0",
                            ));
                        }
                        if i > 0 && e[c] < t[i - 1][c] {
                            return Err(Error::invalid(
                                format!("crt.table[{i}]"),
                                "must not decrease",
                            ));
                        }
                        lut[i][c] = e[c] as f32;
                    }
                }
            }
            None => {
                for (i, e) in lut.iter_mut().enumerate() {
                    for c in 0..3 {
                        e[c] = (p.black_level
                            + (1.0 - p.black_level) * (i as f64 / 255.0).powf(p.gamma[c]))
                            as f32;
                    }
                }
            }
        }
        Ok(Crt { params, lut })
    }

    /// The parameters.
    pub fn params(&self) -> &CrtParams {
        &self.params
    }

    /// True response at the screen centre: radiance of `level` per channel.
    pub fn level_radiance(&self, level: u8) -> [f32; 3] {
        self.lut[level as usize]
    }

    /// Relative brightness at continuous screen position `(fx, fy)` in
    /// `[0, 1]^2` (0.5, 0.5 the centre).
    pub fn falloff(&self, fx: f64, fy: f64) -> f64 {
        let (u, v) = (2.0 * fx - 1.0, 2.0 * fy - 1.0);
        1.0 - self.params.edge_falloff * (u * u + v * v) / 2.0
    }

    /// Time-averaged radiance per monitor pixel (row-major), units where
    /// level 255 at the screen centre is 1.0.
    pub fn emit(&self, picture: &Picture) -> Result<Vec<[f32; 3]>> {
        let (w, h) = (picture.width as usize, picture.height as usize);
        if picture.data.len() != w * h {
            return Err(Error::Size {
                what: "picture".into(),
                got: format!("{} pixels", picture.data.len()),
                expected: format!("{w}x{h}"),
            });
        }
        let row_f: Vec<f64> = (0..h).map(|y| (y as f64 + 0.5) / h as f64).collect();
        let col_f: Vec<f64> = (0..w).map(|x| (x as f64 + 0.5) / w as f64).collect();
        let mut out = Vec::with_capacity(w * h);
        for (y, fy) in row_f.iter().enumerate() {
            for (x, fx) in col_f.iter().enumerate() {
                let k = self.falloff(*fx, *fy) as f32;
                let v = picture.data[y * w + x];
                out.push([
                    self.lut[v[0] as usize][0] * k,
                    self.lut[v[1] as usize][1] * k,
                    self.lut[v[2] as usize][2] * k,
                ]);
            }
        }
        Ok(out)
    }

    /// [`Crt::exposure_fraction_at`] for every row of a `px_h`-row screen.
    pub fn row_fractions(&self, px_h: u32, exposure_s: f64, start_s: f64) -> Vec<f64> {
        (0..px_h)
            .map(|y| self.exposure_fraction_at(exposure_s, start_s, (y as f64 + 0.5) / px_h as f64))
            .collect()
    }

    /// The radiance per monitor pixel averaged over the exposure
    /// `[start_s, start_s + exposure_s)`: [`Crt::emit`] times each row's
    /// collected fraction. A short exposure sees a partial picture (the
    /// rows that flashed in or just before it); long ones see
    /// [`Crt::emit`].
    pub fn emit_during(
        &self,
        picture: &Picture,
        exposure_s: f64,
        start_s: f64,
    ) -> Result<Vec<[f32; 3]>> {
        let mut out = self.emit(picture)?;
        let w = picture.width as usize;
        for (y, f) in self
            .row_fractions(picture.height, exposure_s, start_s)
            .into_iter()
            .enumerate()
        {
            for p in &mut out[y * w..(y + 1) * w] {
                *p = p.map(|c| (c as f64 * f) as f32);
            }
        }
        Ok(out)
    }

    /// Frame period in seconds.
    pub fn frame_period_s(&self) -> f64 {
        1.0 / self.params.refresh_hz
    }

    /// Light collected from a screen row at `row_fraction` (0 top, 1
    /// bottom) by an exposure `[start_s, start_s + exposure_s)` on the
    /// clock, relative to `exposure_s` times the time-averaged radiance.
    /// Tends to 1 for long exposures.
    pub fn exposure_fraction_at(&self, exposure_s: f64, start_s: f64, row_fraction: f64) -> f64 {
        if !(exposure_s > 0.0 && exposure_s.is_finite() && start_s.is_finite()) {
            return 0.0;
        }
        let period = self.frame_period_s();
        let tau = self.params.phosphor_decay_s;
        let (a, b) = (start_s, start_s + exposure_s);
        let phase = row_fraction.clamp(0.0, 1.0) * period;
        // Flashes before a - 40 tau have faded completely.
        let k0 = ((a - 40.0 * tau - phase) / period).floor() as i64;
        let k1 = ((b - phase) / period).ceil() as i64;
        // Flashes after `a` that end 40 tau before `b` deliver their whole
        // frame's worth (period x radiance); only the ends need the decay.
        let full_from = ((a - phase) / period).ceil() as i64;
        let full_to = ((b - 40.0 * tau - phase) / period).floor() as i64;
        let mut collected = 0.0;
        let mut k = k0;
        while k <= k1 {
            if k >= full_from && k <= full_to {
                collected += period * (full_to - k + 1) as f64;
                k = full_to + 1;
                continue;
            }
            let tk = k as f64 * period + phase;
            if tk >= b {
                break;
            }
            let from = a.max(tk);
            collected += period * ((-(from - tk) / tau).exp() - (-(b - tk) / tau).exp());
            k += 1;
        }
        collected / exposure_s
    }

    /// [`Crt::exposure_fraction_at`] averaged over the screen's rows: the
    /// factor by which an exposure of `exposure_s` starting at `start_s`
    /// sees the picture brighter or darker than its time average.
    pub fn exposure_fraction(&self, exposure_s: f64, start_s: f64) -> f64 {
        let n = 48;
        (0..n)
            .map(|i| self.exposure_fraction_at(exposure_s, start_s, (i as f64 + 0.5) / n as f64))
            .sum::<f64>()
            / n as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn response_has_black_level_and_unit_white() {
        let crt = Crt::new(CrtParams::default()).unwrap();
        assert!((crt.level_radiance(255)[1] - 1.0).abs() < 1e-6);
        assert!((crt.level_radiance(0)[0] - 0.004).abs() < 1e-6);
        let mid = crt.level_radiance(128)[1] as f64;
        let want = 0.004 + 0.996 * (128.0f64 / 255.0).powf(2.36);
        assert!((mid - want).abs() < 1e-6);
        let pic = Picture {
            width: 4,
            height: 2,
            data: vec![[255; 3]; 8],
        };
        let l = crt.emit(&pic).unwrap();
        // Corners darker than the middle, symmetric.
        assert!(l[0][0] < 1.0 && l[0][0] > 0.78);
        assert_eq!(l[0], l[3]);
        let bad = Picture {
            width: 4,
            height: 2,
            data: vec![[0; 3]; 3],
        };
        assert!(crt.emit(&bad).is_err());
        let e = Crt::new(CrtParams {
            refresh_hz: 1.0,
            ..Default::default()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("crt.refresh_hz"), "{e}");
    }

    #[test]
    fn short_exposures_vary_long_ones_do_not() {
        let crt = Crt::new(CrtParams::default()).unwrap();
        let fr: Vec<f64> = (0..20)
            .map(|i| crt.exposure_fraction_at(1.0 / 4000.0, i as f64 * 0.00137, 0.3))
            .collect();
        let (lo, hi) = fr
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        assert!(
            hi > 2.0 * lo.max(1e-9),
            "short exposures should vary: {fr:?}"
        );
        for start in [0.0, 0.0031, 0.0077] {
            let f = crt.exposure_fraction(2.0, start);
            assert!((f - 1.0).abs() < 0.01, "{f}");
        }
        // The fast path for long exposures agrees with flash-by-flash sums.
        let long = crt.exposure_fraction_at(3.7, 0.0123, 0.41);
        let per = crt.frame_period_s();
        let (a, b, tau, ph) = (
            0.0123,
            0.0123 + 3.7,
            crt.params().phosphor_decay_s,
            0.41 * per,
        );
        let mut brute = 0.0;
        for k in -10..400 {
            let tk = k as f64 * per + ph;
            if tk < b && tk > a - 1.0 {
                brute += per * ((-(a.max(tk) - tk) / tau).exp() - (-(b - tk) / tau).exp());
            }
        }
        assert!(
            (long - brute / 3.7).abs() < 1e-9,
            "{long} vs {}",
            brute / 3.7
        );
        // Averaged over phase, even a short exposure collects the mean.
        let n = 2000;
        let period = crt.frame_period_s();
        let mean: f64 = (0..n)
            .map(|i| crt.exposure_fraction_at(0.002, period * i as f64 / n as f64, 0.5))
            .sum::<f64>()
            / n as f64;
        assert!((mean - 1.0).abs() < 0.01, "{mean}");
    }
}
