//! The real serial drivers (`aux-serial`, over `serialport`) against the
//! simulators on pseudo-terminals, lit by an in-process screen.

use aux_serial::{
    Confirmation, PatternWaiter, PortSettings, SensorRegion, SerialPhotodiode, SerialPhotometer,
    WaitConfig,
};
use devices::{
    Clock, Display, DisplayError, DisplayInfo, LightSensor, OnScreen, Photometer, Picture,
    SharedScreen, VirtualClock,
};
use hemi::Side;
use serial_sims::{
    region_luminance, spawn_photodiode, spawn_photometer, PhotodiodeSimConfig, PhotometerSimConfig,
    Region,
};
use std::sync::Arc;
use std::time::Duration;
use vlab::{Crt, CrtParams};

const W: u32 = 64;
const H: u32 = 48;

fn grey(level: u8) -> Picture {
    Picture {
        width: W,
        height: H,
        data: vec![[level; 3]; (W * H) as usize],
    }
}

fn crt() -> Arc<Crt> {
    Arc::new(Crt::new(CrtParams::default()).unwrap())
}

fn settings(path: &std::path::Path) -> PortSettings {
    PortSettings {
        timeout: Duration::from_millis(300),
        reconnect_delay: Duration::from_millis(50),
        ..PortSettings::new(path.to_str().unwrap())
    }
}

/// A display that publishes to a shared screen on a virtual clock.
struct ScreenDisplay {
    screen: SharedScreen,
    clock: VirtualClock,
}

impl Display for ScreenDisplay {
    fn info(&self) -> DisplayInfo {
        DisplayInfo {
            output: "shared".into(),
            width: W,
            height: H,
            refresh_hz: 85.0,
        }
    }
    fn show(&mut self, picture: &Picture) -> Result<OnScreen, DisplayError> {
        self.screen.publish(Side::Back, picture.clone());
        let t = self.clock.now();
        Ok(OnScreen {
            flipped_at: t,
            steady_at: t,
        })
    }
}

#[test]
fn the_photodiode_reads_the_corner_through_the_crt_after_its_lag() {
    let screen = SharedScreen::new();
    let clock = VirtualClock::new();
    let config = PhotodiodeSimConfig {
        noise_sd: 0.0,
        lag: Duration::from_millis(30),
        ..PhotodiodeSimConfig::default()
    };
    let crt = crt();
    screen.publish(Side::Back, grey(0));
    let sim = spawn_photodiode(
        config.clone(),
        Arc::new(screen.clone()),
        crt.clone(),
        Arc::new(clock.clone()),
        None,
    )
    .unwrap();
    let mut diode = SerialPhotodiode::open(settings(&sim.path())).unwrap();
    assert_eq!(diode.serial(), "PD-SIM-0001");
    let black = diode.read_level().unwrap();
    let black_truth = config.dark
        + config.gain * region_luminance(&crt, &grey(0), Region::Pixels(config.region)).unwrap();
    assert!(
        (black - black_truth).abs() < 1e-3,
        "{black} vs {black_truth}"
    );
    screen.publish(Side::Back, grey(255));
    // Within the lag the box still sees black.
    assert!((diode.read_level().unwrap() - black).abs() < 1e-3);
    clock.advance(Duration::from_millis(30));
    let white = diode.read_level().unwrap();
    let white_truth = config.dark
        + config.gain * region_luminance(&crt, &grey(255), Region::Pixels(config.region)).unwrap();
    assert!(
        (white - white_truth).abs() < 1e-3 * white_truth,
        "{white} vs {white_truth}"
    );
    // The corner is dimmer than the centre (CRT falloff).
    assert!(white < config.dark + config.gain * 0.95);
}

#[test]
fn streaming_starts_and_stops() {
    let screen = SharedScreen::new();
    screen.publish(Side::Back, grey(200));
    let clock = VirtualClock::new();
    let sim = spawn_photodiode(
        PhotodiodeSimConfig::default(),
        Arc::new(screen),
        crt(),
        Arc::new(clock),
        None,
    )
    .unwrap();
    let mut diode = SerialPhotodiode::open(settings(&sim.path())).unwrap();
    diode.start_stream(200.0).unwrap();
    let levels: Vec<f64> = (0..5).map(|_| diode.next_streamed().unwrap()).collect();
    assert!(levels.iter().all(|l| *l > 100.0), "{levels:?}");
    diode.stop_stream().unwrap();
    assert!(diode.read_level().unwrap() > 100.0);
    assert!(diode.start_stream(5000.0).is_err());
}

#[test]
fn lost_commands_are_retried_and_an_unplugged_box_is_reopened() {
    let screen = SharedScreen::new();
    screen.publish(Side::Back, grey(255));
    let dir = std::env::temp_dir().join(format!("serial-sims-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("photodiode");
    let sim = spawn_photodiode(
        PhotodiodeSimConfig::default(),
        Arc::new(screen),
        crt(),
        Arc::new(VirtualClock::new()),
        Some(link.clone()),
    )
    .unwrap();
    let mut diode = SerialPhotodiode::open(settings(&link)).unwrap();
    let before = diode.read_level().unwrap();
    sim.drop_next_commands(1);
    let again = diode.read_level().unwrap();
    assert!((again - before).abs() < 5.0);
    let old_slave = sim.slave_path();
    sim.replug();
    // Let the simulator swap its pseudo-terminal.
    for _ in 0..200 {
        if sim.slave_path() != old_slave {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_ne!(sim.slave_path(), old_slave);
    let after = diode.read_level().unwrap();
    assert!((after - before).abs() < 5.0);
    assert!(diode.reconnects() >= 1);
    drop(diode);
    drop(sim);
    assert!(!link.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_device_of_the_wrong_kind_is_named() {
    let screen = SharedScreen::new();
    let sim = spawn_photodiode(
        PhotodiodeSimConfig::default(),
        Arc::new(screen.clone()),
        crt(),
        Arc::new(VirtualClock::new()),
        None,
    )
    .unwrap();
    let e = SerialPhotometer::open(settings(&sim.path()))
        .err()
        .expect("a photodiode is not a photometer")
        .to_string();
    assert!(e.contains("not a hemi-photometer"), "{e}");
    let e = SerialPhotodiode::open(settings(std::path::Path::new("/dev/does-not-exist")))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("cannot open") && e.contains("/dev/does-not-exist"),
        "{e}"
    );
}

#[test]
fn the_photometer_measures_the_centre_in_cd_per_m2() {
    let screen = SharedScreen::new();
    let clock = VirtualClock::new();
    let crt = crt();
    let config = PhotometerSimConfig {
        noise_rel: 0.0,
        noise_abs: 0.0,
        ..PhotometerSimConfig::default()
    };
    let sim = spawn_photometer(
        config.clone(),
        Arc::new(screen.clone()),
        crt.clone(),
        Arc::new(clock.clone()),
        None,
    )
    .unwrap();
    let mut meter = SerialPhotometer::open(settings(&sim.path())).unwrap();
    assert_eq!(meter.integration(), Duration::from_millis(100));
    meter.set_integration(Duration::from_millis(47)).unwrap();
    assert!(meter.set_integration(Duration::from_secs(60)).is_err());
    screen.publish(Side::Back, grey(255));
    let t0 = clock.now();
    let y = meter.measure().unwrap();
    // The integration ran on the simulator's (virtual) clock.
    assert_eq!(clock.now() - t0, Duration::from_millis(47));
    let truth = config.cd_m2_per_unit
        * region_luminance(&crt, &grey(255), Region::Centre(config.spot_fraction)).unwrap();
    assert!((y - truth).abs() < 1e-5 * truth, "{y} vs {truth}");
}

#[test]
fn display_lag_is_measured_and_patterns_confirmed_over_the_serial_line() {
    let screen = SharedScreen::new();
    let clock = VirtualClock::new();
    let config = PhotodiodeSimConfig {
        lag: Duration::from_millis(40),
        ..PhotodiodeSimConfig::default()
    };
    let sim = spawn_photodiode(
        config.clone(),
        Arc::new(screen.clone()),
        crt(),
        Arc::new(clock.clone()),
        None,
    )
    .unwrap();
    let diode = SerialPhotodiode::open(settings(&sim.path())).unwrap();
    let mut display = ScreenDisplay {
        screen: screen.clone(),
        clock: clock.clone(),
    };
    let region = SensorRegion::with_gamma(config.region, 2.4);
    let mut waiter = PatternWaiter::new(
        Some(Box::new(diode)),
        Arc::new(clock.clone()),
        region.clone(),
        WaitConfig::default(),
    );
    let report = waiter.measure_lag(&mut display).unwrap().unwrap();
    // Within the host's polling interval (2 ms) and a read.
    let err = report.lag.as_secs_f64() - 0.040;
    assert!(err.abs() <= 0.0045, "{report:?}");
    // A picture whose corner is black after the white of the lag test.
    let mut picture = grey(180);
    region.mark(&mut picture, false);
    let on = display.show(&picture).unwrap();
    match waiter.wait_for(&picture, on).unwrap() {
        Confirmation::Confirmed { at, .. } => {
            assert!(
                at + Duration::from_millis(3) >= on.flipped_at + config.lag,
                "{at:?} {on:?}"
            );
            assert!(at <= on.flipped_at + config.lag + Duration::from_millis(10));
        }
        other => panic!("{other:?}"),
    }
}
