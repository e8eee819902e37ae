//! Clocks: the wall clock for real captures, a virtual one for simulation.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A source of time that devices and the engine share.
pub trait Clock: Send + Sync {
    /// Time since the clock's epoch (the start of the session).
    fn now(&self) -> Duration;
    /// Waits `d` on this clock.
    fn sleep(&self, d: Duration);
}

/// Real time.
#[derive(Clone, Debug)]
pub struct SystemClock {
    start: Instant,
}

impl Default for SystemClock {
    fn default() -> Self {
        SystemClock {
            start: Instant::now(),
        }
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Duration {
        self.start.elapsed()
    }
    fn sleep(&self, d: Duration) {
        std::thread::sleep(d)
    }
}

/// Simulated time: `sleep` advances the clock at once. Clones share one time.
#[derive(Clone, Debug, Default)]
pub struct VirtualClock {
    nanos: Arc<AtomicU64>,
}

impl VirtualClock {
    /// A clock at zero.
    pub fn new() -> VirtualClock {
        VirtualClock::default()
    }
    /// Moves the clock forward by `d`.
    pub fn advance(&self, d: Duration) {
        self.nanos
            .fetch_add(d.as_nanos().min(u64::MAX as u128) as u64, Ordering::SeqCst);
    }
    /// Sets the clock to `t` (used when resuming a session).
    pub fn set(&self, t: Duration) {
        self.nanos
            .store(t.as_nanos().min(u64::MAX as u128) as u64, Ordering::SeqCst);
    }
}

impl Clock for VirtualClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }
    fn sleep(&self, d: Duration) {
        self.advance(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_clock_advances_instantly_and_is_shared() {
        let c = VirtualClock::new();
        let c2 = c.clone();
        let wall = Instant::now();
        c.sleep(Duration::from_secs(36_000));
        assert_eq!(c2.now(), Duration::from_secs(36_000));
        assert!(wall.elapsed() < Duration::from_secs(1));
    }
}
