//! The photodiode and photometer simulators.

use crate::device::{LineDevice, SimHandle};
use crate::light::{Region, ScreenLight};
use aux_serial::protocol::{
    PhotodiodeCommand, PhotometerCommand, Reply, PHOTODIODE_MODEL, PHOTOMETER_MODEL,
    PROTOCOL_VERSION,
};
use devices::{Clock, ScreenSource};
use hemi::PixelRect;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use vlab::{Crt, Rng};

/// The simulated photodiode box.
#[derive(Clone, Debug, PartialEq)]
pub struct PhotodiodeSimConfig {
    /// Screen pixels under the box (default: the top-left 32x32 corner).
    pub region: PixelRect,
    /// Reading per unit of CRT luminance (level 255 at the centre = 1).
    pub gain: f64,
    /// Reading in the dark.
    pub dark: f64,
    /// Standard deviation of the reading noise.
    pub noise_sd: f64,
    /// Time from a new picture appearing on the screen source to the box
    /// reading it (the display's lag), on the simulator's clock.
    pub lag: Duration,
    /// Serial number in the ID line.
    pub serial: String,
    /// Noise seed.
    pub seed: u64,
}

impl Default for PhotodiodeSimConfig {
    fn default() -> Self {
        PhotodiodeSimConfig {
            region: PixelRect {
                x0: 0,
                y0: 0,
                x1: 32,
                y1: 32,
            },
            gain: 1000.0,
            dark: 2.0,
            noise_sd: 0.2,
            lag: Duration::from_millis(25),
            serial: "PD-SIM-0001".into(),
            seed: 1,
        }
    }
}

struct PhotodiodeDevice {
    light: ScreenLight,
    clock: Arc<dyn Clock>,
    config: PhotodiodeSimConfig,
    rng: Rng,
    // (time first seen, generation, luminance) of the newest picture, and
    // the luminance of the one before it.
    current: Option<(Duration, u64, f64)>,
    previous: f64,
    // Clock time of the last look at the screen. A change seen now happened
    // after it; the simulator takes the earliest moment, so a host that
    // polls closely measures the lag to within its polling interval.
    last_look: Duration,
    stream: Option<(Duration, Instant)>,
}

impl PhotodiodeDevice {
    fn level(&mut self) -> Result<f64, String> {
        let now = self.clock.now();
        let last_look = std::mem::replace(&mut self.last_look, now);
        let visible = match self.light.now().map_err(|e| e.to_string())? {
            None => 0.0,
            Some((generation, luminance)) => {
                match self.current {
                    Some((_, g, l)) if g != generation => {
                        self.previous = l;
                        self.current = Some((last_look, generation, luminance));
                    }
                    None => {
                        // Powered up facing this picture: it is already there.
                        self.previous = luminance;
                        self.current = Some((Duration::ZERO, generation, luminance));
                    }
                    _ => {}
                }
                let (seen, _, l) = self.current.expect("set above");
                if now >= seen + self.config.lag {
                    l
                } else {
                    self.previous
                }
            }
        };
        let noisy = self.config.dark
            + self.config.gain * visible
            + self.config.noise_sd * self.rng.normal();
        Ok(noisy.max(0.0))
    }

    fn level_line(&mut self) -> String {
        match self.level() {
            Ok(l) => Reply::Level(l).to_string(),
            Err(e) => Reply::Err(e).to_string(),
        }
    }
}

impl LineDevice for PhotodiodeDevice {
    fn handle(&mut self, line: &str) -> Option<String> {
        Some(match PhotodiodeCommand::parse(line) {
            Ok(PhotodiodeCommand::Identify) => Reply::Id {
                model: PHOTODIODE_MODEL.into(),
                version: PROTOCOL_VERSION,
                serial: self.config.serial.clone(),
            }
            .to_string(),
            Ok(PhotodiodeCommand::Read) => self.level_line(),
            Ok(PhotodiodeCommand::Stream(hz)) => {
                self.stream = (hz > 0.0).then(|| {
                    let period = Duration::from_secs_f64(1.0 / hz);
                    (period, Instant::now() + period)
                });
                Reply::Ok.to_string()
            }
            Err(reason) => Reply::Err(reason.reason).to_string(),
        })
    }

    fn unsolicited(&mut self, now: Instant) -> Option<String> {
        let (period, due) = self.stream?;
        if now < due {
            return None;
        }
        self.stream = Some((period, due + period));
        Some(self.level_line())
    }
}

/// Starts a photodiode simulator watching `screen` through `crt`; lag and
/// time stamps run on `clock` (share the rig's clock in-process).
pub fn spawn_photodiode(
    config: PhotodiodeSimConfig,
    screen: Arc<dyn ScreenSource>,
    crt: Arc<Crt>,
    clock: Arc<dyn Clock>,
    link: Option<PathBuf>,
) -> std::io::Result<SimHandle> {
    let device = PhotodiodeDevice {
        light: ScreenLight::new(screen, crt, Region::Pixels(config.region)),
        clock,
        rng: Rng::new(config.seed),
        config,
        current: None,
        previous: 0.0,
        last_look: Duration::ZERO,
        stream: None,
    };
    SimHandle::spawn("photodiode", device, link)
}

/// The simulated photometer.
#[derive(Clone, Debug, PartialEq)]
pub struct PhotometerSimConfig {
    /// Fraction of the screen's width and height the centred spot covers.
    pub spot_fraction: f64,
    /// cd/m^2 per unit of CRT luminance (level 255 at the centre = 1).
    pub cd_m2_per_unit: f64,
    /// Relative noise of a measurement (standard deviation).
    pub noise_rel: f64,
    /// Absolute noise floor, cd/m^2.
    pub noise_abs: f64,
    /// Integration time at power-up, ms.
    pub integration_ms: u32,
    /// Highest luminance it can measure.
    pub max_cd_m2: f64,
    /// Serial number in the ID line.
    pub serial: String,
    /// Noise seed.
    pub seed: u64,
}

impl Default for PhotometerSimConfig {
    fn default() -> Self {
        PhotometerSimConfig {
            spot_fraction: 0.1,
            cd_m2_per_unit: 100.0,
            noise_rel: 5e-4,
            noise_abs: 2e-4,
            integration_ms: 100,
            max_cd_m2: 2000.0,
            serial: "PM-SIM-0001".into(),
            seed: 2,
        }
    }
}

struct PhotometerDevice {
    light: ScreenLight,
    clock: Arc<dyn Clock>,
    config: PhotometerSimConfig,
    integration_ms: u32,
    rng: Rng,
}

impl LineDevice for PhotometerDevice {
    fn handle(&mut self, line: &str) -> Option<String> {
        Some(match PhotometerCommand::parse(line) {
            Ok(PhotometerCommand::Identify) => Reply::Id {
                model: PHOTOMETER_MODEL.into(),
                version: PROTOCOL_VERSION,
                serial: self.config.serial.clone(),
            }
            .to_string(),
            Ok(PhotometerCommand::QueryIntegration) => {
                Reply::Integration(self.integration_ms).to_string()
            }
            Ok(PhotometerCommand::SetIntegration(ms)) => {
                self.integration_ms = ms;
                Reply::Ok.to_string()
            }
            Ok(PhotometerCommand::Measure) => {
                self.clock
                    .sleep(Duration::from_millis(self.integration_ms as u64));
                match self.light.now() {
                    Err(e) => Reply::Err(e.to_string()).to_string(),
                    Ok(light) => {
                        let y = self.config.cd_m2_per_unit * light.map_or(0.0, |(_, l)| l);
                        let sd = (self.config.noise_rel * y).hypot(self.config.noise_abs);
                        let y = (y + sd * self.rng.normal()).max(0.0);
                        if y > self.config.max_cd_m2 {
                            Reply::Err("OVERRANGE".into()).to_string()
                        } else {
                            Reply::Luminance(y).to_string()
                        }
                    }
                }
            }
            Err(reason) => Reply::Err(reason.reason).to_string(),
        })
    }
}

/// Starts a photometer simulator aimed at the centre of `screen`.
pub fn spawn_photometer(
    config: PhotometerSimConfig,
    screen: Arc<dyn ScreenSource>,
    crt: Arc<Crt>,
    clock: Arc<dyn Clock>,
    link: Option<PathBuf>,
) -> std::io::Result<SimHandle> {
    let device = PhotometerDevice {
        light: ScreenLight::new(screen, crt, Region::Centre(config.spot_fraction)),
        clock,
        integration_ms: config.integration_ms,
        rng: Rng::new(config.seed),
        config,
    };
    SimHandle::spawn("photometer", device, link)
}
