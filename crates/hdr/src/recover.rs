//! Recovering a camera's response curve from brackets of a static scene
//! (Debevec–Malik or Robertson, [`ResponseCurve::recover`]), with the
//! shots' true exposure times re-estimated between rounds, or measured from
//! a linear reference bracket
//! ([`ResponseCurve::recover_with_linear_reference`]).
//!
//! It sits above [`crate::response`] (the curve and its solvers) and the
//! exposure-ratio estimation it uses ([`crate::prepared`],
//! [`crate::ratio`]), both of which know the curve.

use crate::error::{Error, Result};
use crate::options::MergeOptions;
use crate::prepared::prepare;
use crate::ratio::{estimate_exposure_times, estimate_exposures};
use crate::response::{solve_channels, CalibrateOptions, ResponseCurve};
use crate::shot::{check_bracket, Pixels, Shot};

impl ResponseCurve {
    /// Recovers the response from a bracket of 8-bit shots of a static scene.
    pub fn recover(shots: &[Shot], options: &CalibrateOptions) -> Result<ResponseCurve> {
        let seconds: Vec<f64> = shots.iter().map(|s| s.exposure.seconds).collect();
        Self::recover_timed(shots, &seconds, options)
    }

    /// [`ResponseCurve::recover`] with the shots' times given apart (so the
    /// shots need not be copied to change them).
    pub(crate) fn recover_timed(
        shots: &[Shot],
        seconds: &[f64],
        options: &CalibrateOptions,
    ) -> Result<ResponseCurve> {
        check_bracket(shots)?;
        let planes: Vec<&[u8]> = shots
            .iter()
            .map(|s| match &s.pixels {
                Pixels::Nonlinear8(d) => Ok(d.as_slice()),
                Pixels::Linear16 { .. } => Err(Error::Curve(format!(
                    "{} is linear: a response curve is recovered from 8-bit shots",
                    s.path.display()
                ))),
            })
            .collect::<Result<_>>()?;
        if shots.len() < 2 {
            return Err(Error::Curve("at least two exposures are needed".into()));
        }
        let log_t: Vec<f64> = seconds.iter().map(|t| t.ln()).collect();
        let distinct = log_t.iter().any(|t| (t - log_t[0]).abs() > 1e-3);
        if !distinct {
            return Err(Error::Curve(
                "all exposures have the same time: nothing to recover a curve from".into(),
            ));
        }
        let n_pixels = shots[0].width * shots[0].height;
        let per_level = options.samples_per_level;
        let nominal = log_t.clone();
        let mut log_t = log_t;
        let rounds = 1 + options.refine_rounds;
        let mut round = 0;
        let mut previous: Option<ResponseCurve> = None;
        let mut curve = loop {
            let curve = solve_channels(
                &planes,
                n_pixels,
                per_level,
                &log_t,
                options,
                previous.as_ref(),
            )?;
            round += 1;
            if round == rounds {
                break curve;
            }
            // Shutters are not exact: re-estimate the times from the images
            // with this curve and solve again. The exponent ambiguity of
            // curve and times (g -> a g, ln t -> a ln t) is pinned by taking
            // out the part of the correction that is linear in ln t.
            let merge_options = MergeOptions::default();
            let mut prepared = prepare(shots, Some(&curve), &merge_options)?;
            for ((p, s), &t) in prepared.iter_mut().zip(shots).zip(seconds) {
                if t != s.exposure.seconds {
                    p.set_tau(p.tau / s.exposure.seconds * t);
                }
            }
            let estimates = estimate_exposures(&prepared, (shots[0].width, shots[0].height), true);
            let d: Vec<f64> = estimates
                .iter()
                .map(|e| e.applied_stops() * std::f64::consts::LN_2)
                .collect();
            log_t = nominal.iter().zip(&d).map(|(l, c)| l + c).collect();
            tracing::debug!(?d, "curve recovery: exposure corrections (ln)");
            previous = Some(curve);
        };
        curve.id = options.id.clone().unwrap_or_else(|| curve.derived_id());
        tracing::info!(id = %curve.id, "recovered response curve");
        Ok(curve)
    }

    /// Like [`ResponseCurve::recover`], with the exposure times measured
    /// from `reference`, a linear (raw) bracket of the same scene at the same
    /// shutter speeds (a camera shooting RAW+JPEG gives both at once).
    ///
    /// 8-bit data alone fixes the curve only up to an exponent
    /// (`g -> a g` with `ln t -> a ln t` fits equally well), so the part of
    /// the shutter errors that is linear in `ln t` is invisible in JPEGs and
    /// [`ResponseCurve::recover`] takes it as zero; over a 13-stop bracket a
    /// slope of 0.003 stops per stop tilts the merge by about ±1 %. Linear
    /// shots have no such ambiguity, so their measured times pin the
    /// exponent; merges with the resulting curve then measure the true
    /// ratios of any later bracket.
    ///
    /// Each 8-bit shot takes the measured time of the reference shot with
    /// the same nominal time (within 0.1 %); a shot without one is an error
    /// naming it.
    pub fn recover_with_linear_reference(
        shots: &[Shot],
        reference: &[Shot],
        options: &CalibrateOptions,
    ) -> Result<ResponseCurve> {
        check_bracket(reference)?;
        if let Some(s) = reference
            .iter()
            .find(|s| matches!(s.pixels, Pixels::Nonlinear8(_)))
        {
            return Err(Error::Curve(format!(
                "{} is 8-bit: the reference bracket must be linear (raw)",
                s.path.display()
            )));
        }
        let measured = estimate_exposure_times(reference, None, &MergeOptions::default())?;
        let mut timed = Vec::with_capacity(shots.len());
        for s in shots {
            let nominal = s.exposure.seconds;
            let k = reference
                .iter()
                .position(|r| (r.exposure.seconds / nominal - 1.0).abs() < 1e-3)
                .ok_or_else(|| {
                    Error::bad_field(
                        &s.path,
                        "exposure time",
                        format!("no reference (raw) shot has its nominal time {nominal} s"),
                    )
                })?;
            timed.push(measured[k]);
        }
        tracing::info!(
            times = ?timed,
            "exposure times measured from the linear reference"
        );
        let mut curve = ResponseCurve::recover_timed(shots, &timed, options)?;
        curve.exponent_pinned = true;
        Ok(curve)
    }
}
