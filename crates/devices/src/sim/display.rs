//! The simulated monitor: pictures go to a screen sink at the next refresh.

use crate::clock::Clock;
use crate::display::{Display, DisplayError, DisplayInfo, OnScreen, Picture};
use crate::screen::{ScreenFile, ScreenSource, SharedScreen};
use crate::sim::SimWorld;
use hemi::Side;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Where simulated pictures are published.
pub trait ScreenSink: Send + Sync {
    /// Puts `picture` on the monitor standing on `side`.
    fn publish(&self, side: Side, picture: Picture) -> Result<(), DisplayError>;
}

impl ScreenSink for SharedScreen {
    fn publish(&self, side: Side, picture: Picture) -> Result<(), DisplayError> {
        SharedScreen::publish(self, side, picture);
        Ok(())
    }
}

/// The in-process screen, published also to a [`ScreenFile`] with the
/// camera's aim, so that a camera simulator in another process (the
/// standalone PTP/IP simulator) photographs what the monitor shows, aimed
/// where the simulated operator turned the camera.
pub struct PublishedScreen {
    shared: SharedScreen,
    file: ScreenFile,
    world: Arc<SimWorld>,
    generation: AtomicU64,
}

impl PublishedScreen {
    /// Publishes into `shared` and `file`, the aim read from `world`.
    pub fn new(shared: SharedScreen, file: ScreenFile, world: Arc<SimWorld>) -> PublishedScreen {
        PublishedScreen {
            shared,
            file,
            world,
            generation: AtomicU64::new(0),
        }
    }

    /// The file published to.
    pub fn file(&self) -> &ScreenFile {
        &self.file
    }

    /// Writes the current picture again with the current aim: the camera
    /// was turned while the picture stayed.
    pub fn republish(&self) -> Result<(), DisplayError> {
        match self.shared.current() {
            Some(state) => self.write(state.side, &state.picture),
            None => Ok(()),
        }
    }

    fn write(&self, side: Side, picture: &Picture) -> Result<(), DisplayError> {
        let generation = self.generation.fetch_add(1, Ordering::SeqCst) + 1;
        self.file
            .publish(side, self.world.view(), picture, generation)
            .map_err(|e| DisplayError::Backend(format!("{}: {e}", self.file.path().display())))
    }
}

impl ScreenSink for PublishedScreen {
    fn publish(&self, side: Side, picture: Picture) -> Result<(), DisplayError> {
        self.write(side, &picture)?;
        SharedScreen::publish(&self.shared, side, picture);
        Ok(())
    }
}

/// The side the simulated monitor stands on; clones share one placement.
#[derive(Clone, Debug)]
pub struct MonitorPlacement {
    side: Arc<Mutex<Side>>,
}

impl MonitorPlacement {
    /// A monitor standing on `side`.
    pub fn new(side: Side) -> MonitorPlacement {
        MonitorPlacement {
            side: Arc::new(Mutex::new(side)),
        }
    }
    /// The side it stands on now.
    pub fn side(&self) -> Side {
        *self.side.lock().unwrap_or_else(|e| e.into_inner())
    }
    /// Moves the monitor (what the operator does between sides).
    pub fn move_to(&self, side: Side) {
        *self.side.lock().unwrap_or_else(|e| e.into_inner()) = side;
    }
}

/// A monitor that shows pictures at its refresh rate on a shared clock.
pub struct SimDisplay {
    sink: Arc<dyn ScreenSink>,
    clock: Arc<dyn Clock>,
    placement: MonitorPlacement,
    width: u32,
    height: u32,
    refresh_hz: f64,
    settle_frames: u32,
}

impl SimDisplay {
    /// A `width x height` monitor refreshing at `refresh_hz`, steady
    /// `settle_frames` frames after a flip (phosphor decay of the old picture).
    pub fn new(
        sink: Arc<dyn ScreenSink>,
        clock: Arc<dyn Clock>,
        placement: MonitorPlacement,
        (width, height): (u32, u32),
        refresh_hz: f64,
        settle_frames: u32,
    ) -> SimDisplay {
        SimDisplay {
            sink,
            clock,
            placement,
            width,
            height,
            refresh_hz,
            settle_frames,
        }
    }
}

impl Display for SimDisplay {
    fn info(&self) -> DisplayInfo {
        DisplayInfo {
            output: format!("sim ({})", self.placement.side()),
            width: self.width,
            height: self.height,
            refresh_hz: self.refresh_hz,
        }
    }

    fn show(&mut self, picture: &Picture) -> Result<OnScreen, DisplayError> {
        if picture.width != self.width
            || picture.height != self.height
            || picture.data.len() != (self.width * self.height) as usize
        {
            return Err(DisplayError::WrongSize {
                got: format!("{}x{}", picture.width, picture.height),
                expected: format!("{}x{}", self.width, self.height),
            });
        }
        // The picture reaches the screen at the next vertical retrace.
        let frame = 1.0 / self.refresh_hz;
        let now = self.clock.now().as_secs_f64();
        let flip = ((now / frame).floor() + 1.0) * frame;
        self.clock.sleep(Duration::from_secs_f64(flip - now));
        self.sink.publish(self.placement.side(), picture.clone())?;
        let flipped_at = Duration::from_secs_f64(flip);
        let steady_at = flipped_at + Duration::from_secs_f64(frame * self.settle_frames as f64);
        Ok(OnScreen {
            flipped_at,
            steady_at,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::VirtualClock;
    use crate::screen::ScreenSource;

    #[test]
    fn flips_at_retrace_and_reports_settle() {
        let clock = VirtualClock::new();
        clock.advance(Duration::from_millis(5));
        let screen = SharedScreen::new();
        let placement = MonitorPlacement::new(Side::Back);
        let mut d = SimDisplay::new(
            Arc::new(screen.clone()),
            Arc::new(clock.clone()),
            placement.clone(),
            (4, 3),
            100.0,
            3,
        );
        let on = d.show(&Picture::black(4, 3)).unwrap();
        assert!((on.flipped_at.as_secs_f64() - 0.01).abs() < 1e-9);
        assert!((on.steady_at.as_secs_f64() - 0.04).abs() < 1e-9);
        assert_eq!(clock.now(), on.flipped_at);
        placement.move_to(Side::Left);
        d.show(&Picture::black(4, 3)).unwrap();
        assert_eq!(screen.current().unwrap().side, Side::Left);
        assert!(matches!(
            d.show(&Picture::black(3, 3)),
            Err(DisplayError::WrongSize { .. })
        ));
    }
}
