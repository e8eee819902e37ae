//! When a pattern is on screen, and how short an exposure a CRT allows.
//!
//! The CRT's exposure rule ([`CrtTiming`]: refresh rate, minimum whole
//! frames, refuse or round up) is [`hemi::crt`]'s; it is re-exported here
//! for the waiter's callers.
//!
//! A new picture reaches the screen some time after the display reports its
//! flip (the display's own lag). [`PatternWaiter`] measures that lag once
//! per session with the photodiode ([`PatternWaiter::measure_lag`]) and,
//! before each shot, waits until the photodiode reads what the new picture
//! should give in its corner ([`PatternWaiter::wait_for`]). Where the
//! photodiode cannot tell (no sensor, or the corner does not change) it
//! waits the configured settle time instead, and says so.

pub use hemi::crt::{CrtTiming, ExposureCheck, ShortExposurePolicy};

use devices::{Clock, Display, DisplayError, LightSensor, OnScreen, Picture, SensorError};
use hemi::PixelRect;
use std::sync::Arc;
use std::time::Duration;

/// A timing failure.
#[derive(Debug, thiserror::Error)]
pub enum TimingError {
    /// The CRT's exposure rule refuses an exposure or is misconfigured.
    #[error(transparent)]
    Crt(#[from] hemi::crt::CrtTimingError),
    /// The photodiode failed.
    #[error("photodiode: {0}")]
    Sensor(#[from] SensorError),
    /// The display failed.
    #[error("display: {0}")]
    Display(#[from] DisplayError),
    /// The photodiode never read the level the new picture should give.
    #[error(
        "the photodiode did not confirm the new picture within {waited:?}: expected level \
         {expected:.4}, last read {last:.4} (was {previous:.4} before); is the box on the \
         configured corner, is the monitor on?"
    )]
    NotConfirmed {
        /// How long it waited.
        waited: Duration,
        /// Level the new picture should give.
        expected: f64,
        /// Level before the change.
        previous: f64,
        /// Last level read.
        last: f64,
    },
    /// Lag measurement found no change between black and white.
    #[error(
        "the photodiode saw no change from black ({dark:.4}) to white within {waited:?}: \
         is it on the configured corner?"
    )]
    NoResponse {
        /// Level with the screen black.
        dark: f64,
        /// How long it waited.
        waited: Duration,
    },
}

/// The screen area under the photodiode and how drive levels turn into its
/// reading.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorRegion {
    /// Monitor pixels the photodiode sees.
    pub rect: PixelRect,
    /// Linear light per drive level, as a fraction of full white (from the
    /// monitor calibration; a 2.2 power law until one exists).
    pub response: [f64; 256],
}

impl SensorRegion {
    /// A region with a 2.2 power-law response.
    pub fn with_gamma(rect: PixelRect, gamma: f64) -> SensorRegion {
        let mut response = [0.0; 256];
        for (d, r) in response.iter_mut().enumerate() {
            *r = (d as f64 / 255.0).powf(gamma);
        }
        SensorRegion { rect, response }
    }

    /// The fraction of full white the photodiode should see on `picture`:
    /// the mean over the region of each pixel's luminance-weighted response.
    pub fn expected_fraction(&self, picture: &Picture) -> f64 {
        let x1 = self.rect.x1.min(picture.width);
        let y1 = self.rect.y1.min(picture.height);
        let (mut sum, mut n) = (0.0, 0usize);
        for y in self.rect.y0..y1 {
            for x in self.rect.x0..x1 {
                let [r, g, b] = picture.data[(y * picture.width + x) as usize];
                sum += 0.2126 * self.response[r as usize]
                    + 0.7152 * self.response[g as usize]
                    + 0.0722 * self.response[b as usize];
                n += 1;
            }
        }
        if n == 0 {
            0.0
        } else {
            sum / n as f64
        }
    }

    /// Fills the region with white (`lit`) or black, as a sync marker: the
    /// photodiode box covers it, so toggling it between pictures gives the
    /// sensor a change to confirm every time.
    pub fn mark(&self, picture: &mut Picture, lit: bool) {
        let level = if lit { 255 } else { 0 };
        for y in self.rect.y0..self.rect.y1.min(picture.height) {
            for x in self.rect.x0..self.rect.x1.min(picture.width) {
                picture.data[(y * picture.width + x) as usize] = [level; 3];
            }
        }
    }
}

/// Patience of the photodiode checks.
#[derive(Clone, Debug, PartialEq)]
pub struct WaitConfig {
    /// Pause between reads, on the rig's clock.
    pub poll_interval: Duration,
    /// Longest wait for a picture to be confirmed.
    pub timeout: Duration,
    /// Wait after the display's steady time when the photodiode cannot tell.
    pub settle: Duration,
    /// Smallest change, as a fraction of the dark-to-white span, that the
    /// photodiode is trusted to see.
    pub min_contrast: f64,
    /// A reading confirms when it is within this fraction of the expected
    /// change from the expected level.
    pub tolerance: f64,
    /// Consecutive confirming reads needed.
    pub stable_reads: u32,
    /// Black-white-black cycles for the lag measurement.
    pub lag_trials: u32,
}

impl Default for WaitConfig {
    fn default() -> Self {
        WaitConfig {
            poll_interval: Duration::from_millis(2),
            timeout: Duration::from_secs(2),
            settle: Duration::from_millis(100),
            min_contrast: 0.05,
            tolerance: 0.25,
            stable_reads: 2,
            lag_trials: 3,
        }
    }
}

/// How a wait ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Confirmation {
    /// The photodiode read the new picture's level.
    Confirmed {
        /// Clock time of the confirming read.
        at: Duration,
        /// The level read.
        level: f64,
        /// Reads it took.
        reads: u32,
    },
    /// No confirmation was possible; the settle time was waited instead.
    Settled {
        /// Clock time the wait ended.
        until: Duration,
        /// Why the photodiode could not tell.
        reason: &'static str,
    },
}

/// The display's lag as the photodiode measured it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LagReport {
    /// Median time from the reported flip to the photodiode's half-way
    /// crossing.
    pub lag: Duration,
    /// Shortest and longest of the trials.
    pub min: Duration,
    /// Longest trial.
    pub max: Duration,
    /// Reading with the region black.
    pub dark: f64,
    /// Reading with the region white.
    pub bright: f64,
}

/// Waits for pictures to be on screen, with or without a photodiode.
pub struct PatternWaiter {
    sensor: Option<Box<dyn LightSensor>>,
    clock: Arc<dyn Clock>,
    region: SensorRegion,
    config: WaitConfig,
    levels: Option<(f64, f64)>,
    previous: Option<f64>,
    lag: Option<Duration>,
}

impl PatternWaiter {
    /// A waiter over `sensor` (none: settle time only) watching `region`.
    pub fn new(
        sensor: Option<Box<dyn LightSensor>>,
        clock: Arc<dyn Clock>,
        region: SensorRegion,
        config: WaitConfig,
    ) -> PatternWaiter {
        PatternWaiter {
            sensor,
            clock,
            region,
            config,
            levels: None,
            previous: None,
            lag: None,
        }
    }

    /// The region watched.
    pub fn region(&self) -> &SensorRegion {
        &self.region
    }

    /// The lag measured by [`Self::measure_lag`], if any.
    pub fn lag(&self) -> Option<Duration> {
        self.lag
    }

    /// Dark and white readings, once measured.
    pub fn levels(&self) -> Option<(f64, f64)> {
        self.levels
    }

    fn read_mean(&mut self, n: u32) -> Result<(f64, f64), TimingError> {
        let sensor = self.sensor.as_mut().expect("checked by the caller");
        let mut values = Vec::with_capacity(n as usize);
        for _ in 0..n {
            values.push(sensor.read_level()?);
            self.clock.sleep(self.config.poll_interval);
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        Ok((mean, var.sqrt()))
    }

    /// Measures the display's lag: shows black and white full-screen
    /// pictures in turn and times the photodiode's half-way crossing after
    /// each reported flip. Also records the dark and white readings that
    /// [`Self::wait_for`] needs. Without a sensor it returns `Ok(None)`.
    /// Reads begin when the display's `show` returns (after its settle
    /// frames), so a lag shorter than the settle time reads as the settle
    /// time (logged as a warning): an upper bound.
    pub fn measure_lag(
        &mut self,
        display: &mut dyn Display,
    ) -> Result<Option<LagReport>, TimingError> {
        if self.sensor.is_none() {
            return Ok(None);
        }
        let info = display.info();
        let black = Picture::black(info.width, info.height);
        let white = Picture {
            data: vec![[255; 3]; black.data.len()],
            ..black.clone()
        };
        let mut lags = Vec::new();
        let (mut dark_sum, mut bright_sum) = (0.0, 0.0);
        for _ in 0..self.config.lag_trials.max(1) {
            display.show(&black)?;
            self.clock.sleep(self.config.settle);
            let (dark, noise) = self.read_mean(5)?;
            let threshold_step = (6.0 * noise).max(1e-6 + 0.01 * dark.abs());
            let on = display.show(&white)?;
            let start = self.clock.now();
            let mut samples = Vec::new();
            let sensor = self.sensor.as_mut().expect("checked above");
            // Until the level has risen and held still for a few reads.
            loop {
                let level = sensor.read_level()?;
                let t = self.clock.now();
                samples.push((t, level));
                let risen: Vec<f64> = samples
                    .iter()
                    .filter(|(_, l)| *l > dark + threshold_step)
                    .map(|(_, l)| *l)
                    .collect();
                if risen.len() >= 4 {
                    let tail = &risen[risen.len() - 3..];
                    let spread = tail.iter().cloned().fold(f64::MIN, f64::max)
                        - tail.iter().cloned().fold(f64::MAX, f64::min);
                    if spread <= 0.02 * tail[2].abs().max(threshold_step) {
                        break;
                    }
                }
                if t.saturating_sub(start) > self.config.timeout {
                    return Err(TimingError::NoResponse {
                        dark,
                        waited: self.config.timeout,
                    });
                }
                self.clock.sleep(self.config.poll_interval);
            }
            let bright = samples[samples.len() - 3..]
                .iter()
                .map(|s| s.1)
                .sum::<f64>()
                / 3.0;
            let half = dark + 0.5 * (bright - dark);
            let crossed = samples
                .iter()
                .find(|(_, l)| *l >= half)
                .map(|(t, _)| *t)
                .unwrap_or(start);
            if samples[0].1 >= half {
                // Reads start when `show` returns, after the display's
                // settle frames: a lag shorter than those is not seen.
                tracing::warn!(
                    upper_bound = ?start.saturating_sub(on.flipped_at),
                    "the photodiode already read white when the display returned: the lag is at \
                     most the display's settle time (fewer settle frames would measure it)"
                );
            }
            lags.push(crossed.saturating_sub(on.flipped_at));
            dark_sum += dark;
            bright_sum += bright;
        }
        let n = lags.len() as f64;
        lags.sort();
        let report = LagReport {
            lag: lags[lags.len() / 2],
            min: lags[0],
            max: lags[lags.len() - 1],
            dark: dark_sum / n,
            bright: bright_sum / n,
        };
        tracing::info!(lag = ?report.lag, min = ?report.min, max = ?report.max, "display lag measured");
        self.levels = Some((report.dark, report.bright));
        self.lag = Some(report.lag);
        self.previous = Some(report.bright);
        Ok(Some(report))
    }

    /// Sets dark and white readings measured elsewhere (a resumed session).
    pub fn set_levels(&mut self, dark: f64, bright: f64) {
        self.levels = Some((dark, bright));
    }

    /// Waits until `picture`, reported on screen at `on_screen`, is what the
    /// photodiode sees; or the settle time where it cannot tell.
    pub fn wait_for(
        &mut self,
        picture: &Picture,
        on_screen: OnScreen,
    ) -> Result<Confirmation, TimingError> {
        let settle = |this: &Self, reason| {
            let until = on_screen.steady_at + this.config.settle;
            let now = this.clock.now();
            if until > now {
                this.clock.sleep(until - now);
            }
            Ok(Confirmation::Settled {
                until: this.clock.now(),
                reason,
            })
        };
        let Some((dark, bright)) = self.levels else {
            return settle(
                self,
                if self.sensor.is_none() {
                    "no photodiode"
                } else {
                    "photodiode levels not measured"
                },
            );
        };
        let span = bright - dark;
        let expected = dark + self.region.expected_fraction(picture) * span;
        let previous = self.previous.replace(expected);
        let change = previous.map_or(span.abs(), |p| (expected - p).abs());
        if change < self.config.min_contrast * span.abs() || span <= 0.0 {
            return settle(self, "the photodiode's corner does not change");
        }
        let band = self.config.tolerance * change;
        let start = self.clock.now();
        let (mut reads, mut stable) = (0u32, 0u32);
        let sensor = self.sensor.as_mut().expect("levels imply a sensor");
        loop {
            let level = sensor.read_level()?;
            reads += 1;
            if (level - expected).abs() <= band {
                stable += 1;
                if stable >= self.config.stable_reads.max(1) {
                    return Ok(Confirmation::Confirmed {
                        at: self.clock.now(),
                        level,
                        reads,
                    });
                }
            } else {
                stable = 0;
            }
            if self.clock.now().saturating_sub(start) > self.config.timeout {
                return Err(TimingError::NotConfirmed {
                    waited: self.config.timeout,
                    expected,
                    previous: previous.unwrap_or(dark),
                    last: level,
                });
            }
            self.clock.sleep(self.config.poll_interval);
        }
    }
}

/// A display whose pictures count as on screen only once the photodiode
/// confirms them (or the settle time passed where it cannot tell): wrap the
/// real display in it and the capture engine needs no photodiode of its own.
pub struct ConfirmedDisplay<D: Display> {
    inner: D,
    waiter: PatternWaiter,
    confirmations: Vec<Confirmation>,
}

impl<D: Display> ConfirmedDisplay<D> {
    /// Wraps `inner`; call [`Self::measure_lag`] before the first picture.
    pub fn new(inner: D, waiter: PatternWaiter) -> ConfirmedDisplay<D> {
        ConfirmedDisplay {
            inner,
            waiter,
            confirmations: Vec::new(),
        }
    }

    /// Measures the display's lag (see [`PatternWaiter::measure_lag`]).
    pub fn measure_lag(&mut self) -> Result<Option<LagReport>, TimingError> {
        self.waiter.measure_lag(&mut self.inner)
    }

    /// How each picture shown so far was confirmed.
    pub fn confirmations(&self) -> &[Confirmation] {
        &self.confirmations
    }

    /// The wrapped display.
    pub fn inner(&self) -> &D {
        &self.inner
    }
}

impl<D: Display> Display for ConfirmedDisplay<D> {
    fn info(&self) -> devices::DisplayInfo {
        self.inner.info()
    }

    fn show(&mut self, picture: &Picture) -> Result<OnScreen, DisplayError> {
        let on = self.inner.show(picture)?;
        let confirmation = self
            .waiter
            .wait_for(picture, on)
            .map_err(|e| DisplayError::Backend(e.to_string()))?;
        self.confirmations.push(confirmation);
        let confirmed_at = match confirmation {
            Confirmation::Confirmed { at, .. } => at,
            Confirmation::Settled { until, .. } => until,
        };
        Ok(OnScreen {
            flipped_at: on.flipped_at,
            steady_at: on.steady_at.max(confirmed_at),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use devices::{DisplayInfo, SharedScreen, VirtualClock};
    use hemi::Side;

    /// A display that publishes to a shared screen, and a photodiode that
    /// reads the screen's corner with a lag, both on one virtual clock.
    struct ScreenDisplay {
        screen: SharedScreen,
        clock: VirtualClock,
        shown_at: Arc<std::sync::Mutex<Vec<(Duration, Picture)>>>,
    }
    impl Display for ScreenDisplay {
        fn info(&self) -> DisplayInfo {
            DisplayInfo {
                output: "sim".into(),
                width: 32,
                height: 24,
                refresh_hz: 85.0,
            }
        }
        fn show(&mut self, picture: &Picture) -> Result<OnScreen, DisplayError> {
            self.screen.publish(Side::Back, picture.clone());
            let t = self.clock.now();
            self.shown_at.lock().unwrap().push((t, picture.clone()));
            Ok(OnScreen {
                flipped_at: t,
                steady_at: t,
            })
        }
    }
    struct LaggingDiode {
        clock: VirtualClock,
        lag: Duration,
        shown_at: Arc<std::sync::Mutex<Vec<(Duration, Picture)>>>,
        region: SensorRegion,
    }
    impl LightSensor for LaggingDiode {
        fn read_level(&mut self) -> Result<f64, SensorError> {
            let now = self.clock.now();
            let shown = self.shown_at.lock().unwrap();
            // The newest picture shown at least `lag` ago.
            let f = shown
                .iter()
                .rev()
                .find(|(t, _)| *t + self.lag <= now)
                .map_or(0.0, |(_, p)| self.region.expected_fraction(p));
            Ok(0.05 + 10.0 * f)
        }
    }

    fn rig(lag: Duration) -> (ScreenDisplay, PatternWaiter, VirtualClock) {
        let clock = VirtualClock::new();
        let screen = SharedScreen::new();
        let shown_at = Arc::new(std::sync::Mutex::new(Vec::new()));
        let rect = PixelRect {
            x0: 0,
            y0: 0,
            x1: 4,
            y1: 4,
        };
        let region = SensorRegion::with_gamma(rect, 2.2);
        let diode = LaggingDiode {
            clock: clock.clone(),
            lag,
            shown_at: shown_at.clone(),
            region: region.clone(),
        };
        let display = ScreenDisplay {
            screen,
            clock: clock.clone(),
            shown_at,
        };
        let waiter = PatternWaiter::new(
            Some(Box::new(diode)),
            Arc::new(clock.clone()),
            region,
            WaitConfig::default(),
        );
        (display, waiter, clock)
    }

    #[test]
    fn lag_is_measured_to_within_a_poll_interval() {
        let lag = Duration::from_millis(37);
        let (mut display, mut waiter, _) = rig(lag);
        let report = waiter.measure_lag(&mut display).unwrap().unwrap();
        let err = report.lag.as_secs_f64() - lag.as_secs_f64();
        assert!((0.0..=0.0025).contains(&err), "{report:?}");
        assert!((report.dark - 0.05).abs() < 1e-9 && (report.bright - 10.05).abs() < 1e-9);
    }

    #[test]
    fn waits_until_the_corner_shows_the_new_picture() {
        let lag = Duration::from_millis(20);
        let (mut display, mut waiter, clock) = rig(lag);
        waiter.measure_lag(&mut display).unwrap();
        let mut picture = Picture::black(32, 24);
        waiter.region().clone().mark(&mut picture, false);
        let on = display.show(&picture).unwrap();
        match waiter.wait_for(&picture, on).unwrap() {
            Confirmation::Confirmed { at, .. } => {
                assert!(at >= on.flipped_at + lag, "{at:?} vs {on:?}");
                assert!(at <= on.flipped_at + lag + Duration::from_millis(10));
            }
            other => panic!("{other:?}"),
        }
        // The same corner again: the photodiode cannot tell, so it settles.
        let on = display.show(&picture).unwrap();
        let before = clock.now();
        match waiter.wait_for(&picture, on).unwrap() {
            Confirmation::Settled { until, .. } => {
                assert_eq!(until, before + WaitConfig::default().settle)
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_confirmed_display_reports_steady_once_the_photodiode_agrees() {
        let lag = Duration::from_millis(30);
        let (display, waiter, _) = rig(lag);
        let mut confirmed = ConfirmedDisplay::new(display, waiter);
        assert!(confirmed.measure_lag().unwrap().is_some());
        let picture = Picture::black(32, 24);
        let on = confirmed.show(&picture).unwrap();
        assert!(on.steady_at >= on.flipped_at + lag, "{on:?}");
        assert_eq!(confirmed.confirmations().len(), 1);
        assert!(matches!(
            confirmed.confirmations()[0],
            Confirmation::Confirmed { .. }
        ));
        assert_eq!(confirmed.info().width, 32);
    }

    #[test]
    fn no_sensor_means_the_settle_time_and_a_dead_sensor_times_out() {
        let clock = VirtualClock::new();
        let rect = PixelRect {
            x0: 0,
            y0: 0,
            x1: 4,
            y1: 4,
        };
        let mut waiter = PatternWaiter::new(
            None,
            Arc::new(clock.clone()),
            SensorRegion::with_gamma(rect, 2.2),
            WaitConfig::default(),
        );
        let on = OnScreen {
            flipped_at: Duration::from_secs(1),
            steady_at: Duration::from_secs(1),
        };
        let c = waiter.wait_for(&Picture::black(8, 8), on).unwrap();
        assert!(matches!(
            c,
            Confirmation::Settled {
                reason: "no photodiode",
                ..
            }
        ));
        assert_eq!(clock.now(), Duration::from_millis(1100));

        struct Dead;
        impl LightSensor for Dead {
            fn read_level(&mut self) -> Result<f64, SensorError> {
                Ok(0.5)
            }
        }
        let mut waiter = PatternWaiter::new(
            Some(Box::new(Dead)),
            Arc::new(clock.clone()),
            SensorRegion::with_gamma(rect, 2.2),
            WaitConfig::default(),
        );
        waiter.set_levels(0.0, 10.0);
        let mut white = Picture::black(8, 8);
        waiter.region().clone().mark(&mut white, true);
        let e = waiter.wait_for(&white, on).unwrap_err().to_string();
        assert!(
            e.contains("did not confirm") && e.contains("last read 0.5"),
            "{e}"
        );
    }
}
