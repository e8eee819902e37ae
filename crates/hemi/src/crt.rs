//! How short an exposure a CRT allows.
//!
//! A CRT draws its picture line by line once per refresh period, so an
//! exposure shorter than a few periods sees a partial picture: a band of
//! the screen lit once more than the rest. [`CrtTiming`] holds the rule
//! (refresh rate, minimum whole frames, refuse or round up) that the rig's
//! plan applies to every exposure, over the camera's speeds
//! ([`crate::ShutterSpeed`]).

use crate::exposure::ShutterSpeed;
use std::time::Duration;

/// An exposure the CRT rule refuses, or a rule that cannot be applied.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CrtTimingError {
    /// An exposure is too short for the CRT and the policy refuses it.
    #[error(
        "exposure {label} ({seconds:.5} s) is shorter than {min_frames} refresh periods \
         ({min_seconds:.5} s at {refresh_hz} Hz): a CRT would show a partial picture"
    )]
    TooShort {
        /// The shutter label.
        label: String,
        /// Its time.
        seconds: f64,
        /// The configured minimum in frames.
        min_frames: u32,
        /// The same in seconds.
        min_seconds: f64,
        /// Refresh rate.
        refresh_hz: f64,
    },
    /// The rule or the exposure asked for is unusable.
    #[error("CRT timing: {0}")]
    Config(String),
}

/// What to do with exposures shorter than the minimum.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShortExposurePolicy {
    /// Refuse them: the plan fails with [`CrtTimingError::TooShort`].
    Refuse,
    /// Use the shortest camera speed that covers the minimum frames.
    RoundUp,
}

/// The CRT's exposure rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrtTiming {
    /// Refresh rate in Hz.
    pub refresh_hz: f64,
    /// Fewest whole refresh periods an exposure must span.
    pub min_frames: u32,
    /// Refuse or round up shorter exposures.
    pub policy: ShortExposurePolicy,
}

impl Default for CrtTiming {
    fn default() -> Self {
        CrtTiming {
            refresh_hz: 85.0,
            min_frames: 4,
            policy: ShortExposurePolicy::RoundUp,
        }
    }
}

/// The verdict on one exposure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExposureCheck {
    /// The speed asked for.
    pub requested: ShutterSpeed,
    /// The speed to use (differs when rounded up).
    pub used: ShutterSpeed,
    /// Refresh periods the used exposure spans (not whole in general).
    pub frames: f64,
    /// Largest relative error in a pixel's light from the partial period:
    /// the fractional frame over the whole ones.
    pub partial_frame_error: f64,
}

impl ExposureCheck {
    /// Whether the speed was changed.
    pub fn rounded(&self) -> bool {
        self.requested != self.used
    }
}

impl CrtTiming {
    fn validate(&self) -> Result<(), CrtTimingError> {
        if !(self.refresh_hz.is_finite() && self.refresh_hz > 0.0) {
            return Err(CrtTimingError::Config(format!(
                "refresh_hz must be positive, got {}",
                self.refresh_hz
            )));
        }
        if self.min_frames == 0 {
            return Err(CrtTimingError::Config(
                "min_frames must be at least 1".into(),
            ));
        }
        Ok(())
    }

    /// One refresh period.
    pub fn frame_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.refresh_hz)
    }

    /// The shortest exposure allowed, in seconds.
    pub fn min_seconds(&self) -> f64 {
        self.min_frames as f64 / self.refresh_hz
    }

    /// The fastest camera speed that spans the minimum frames, if any does.
    pub fn shortest_allowed(&self) -> Option<ShutterSpeed> {
        // A hair of tolerance: 4 frames at 85 Hz vs the 1/20 label.
        ShutterSpeed::all().find(|s| s.seconds() >= self.min_seconds() * (1.0 - 1e-9))
    }

    /// Checks one camera speed against the rule.
    pub fn check(&self, speed: ShutterSpeed) -> Result<ExposureCheck, CrtTimingError> {
        self.validate()?;
        let used = if speed.seconds() >= self.min_seconds() * (1.0 - 1e-9) {
            speed
        } else {
            match (self.policy, self.shortest_allowed()) {
                (ShortExposurePolicy::RoundUp, Some(s)) => s,
                _ => {
                    return Err(CrtTimingError::TooShort {
                        label: speed.label().into(),
                        seconds: speed.seconds(),
                        min_frames: self.min_frames,
                        min_seconds: self.min_seconds(),
                        refresh_hz: self.refresh_hz,
                    })
                }
            }
        };
        let frames = used.seconds() * self.refresh_hz;
        let whole = frames.floor().max(1.0);
        Ok(ExposureCheck {
            requested: speed,
            used,
            frames,
            partial_frame_error: (frames - frames.floor()) / whole,
        })
    }

    /// For cameras that take any exposure time (bulb): the nearest whole
    /// number of refresh periods, at least the minimum.
    pub fn round_to_frames(&self, seconds: f64) -> Result<Duration, CrtTimingError> {
        self.validate()?;
        if !(seconds.is_finite() && seconds > 0.0) {
            return Err(CrtTimingError::Config(format!(
                "exposure must be a positive time, got {seconds}"
            )));
        }
        let frames = (seconds * self.refresh_hz)
            .round()
            .max(self.min_frames as f64);
        if self.policy == ShortExposurePolicy::Refuse && seconds < self.min_seconds() * (1.0 - 1e-9)
        {
            return Err(CrtTimingError::TooShort {
                label: format!("{seconds} s"),
                seconds,
                min_frames: self.min_frames,
                min_seconds: self.min_seconds(),
                refresh_hz: self.refresh_hz,
            });
        }
        Ok(Duration::from_secs_f64(frames / self.refresh_hz))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_exposures_are_rounded_up_or_refused() {
        let round = CrtTiming::default();
        let s = |label| ShutterSpeed::from_label(label).unwrap();
        // 4 frames at 85 Hz = 47 ms: 1/20 (2^-4.33 = 49.6 ms) is the first that covers it.
        assert_eq!(round.shortest_allowed().unwrap().label(), "1/20");
        let c = round.check(s("1/250")).unwrap();
        assert!(c.rounded());
        assert_eq!(c.used.label(), "1/20");
        assert!(c.frames >= 4.0);
        let c = round.check(s("0.5")).unwrap();
        assert!(!c.rounded());
        assert!(c.partial_frame_error < 1.0 / 42.0, "{c:?}");
        let refuse = CrtTiming {
            policy: ShortExposurePolicy::Refuse,
            ..round
        };
        let e = refuse.check(s("1/250")).unwrap_err().to_string();
        assert!(
            e.contains("1/250") && e.contains("4 refresh periods"),
            "{e}"
        );
        assert!(refuse.check(s("1/15")).is_ok());
        let bad = CrtTiming {
            refresh_hz: 0.0,
            ..round
        };
        assert!(bad.check(s("1")).is_err());
    }

    #[test]
    fn bulb_exposures_round_to_whole_frames() {
        let t = CrtTiming {
            refresh_hz: 100.0,
            min_frames: 3,
            policy: ShortExposurePolicy::RoundUp,
        };
        assert_eq!(
            t.round_to_frames(0.1234).unwrap(),
            Duration::from_millis(120)
        );
        assert_eq!(t.round_to_frames(0.001).unwrap(), Duration::from_millis(30));
        let refuse = CrtTiming {
            policy: ShortExposurePolicy::Refuse,
            ..t
        };
        assert!(refuse.round_to_frames(0.001).is_err());
        assert!(t.round_to_frames(f64::NAN).is_err());
    }
}
