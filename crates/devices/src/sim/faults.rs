//! Faults on demand for the simulated camera.
//!
//! A [`FaultSource`] is asked before every camera call whether that call
//! fails and how. [`RandomFaults`] draws faults at a rate from a seed, plus
//! optional process crashes at chosen call numbers; the virtual lab's fault
//! plans plug in through the same trait.

use hemi::rng::{splitmix64, GAMMA};

/// One way a simulated camera call can fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SimFault {
    /// PTP Device Busy: the call is refused, a retry later succeeds.
    Busy,
    /// A transfer breaks in the middle of a bracket.
    Io,
    /// The call never returns (it blocks past any timeout).
    Hang,
    /// The camera drops off the bus and comes back at a new USB address
    /// after `reopen_failures` failed reopen attempts.
    Disconnect {
        /// Reopen attempts that fail before the camera is back.
        reopen_failures: u32,
    },
    /// The card is full: captures fail until space is made.
    CardFull,
    /// The capture hands back the previous photograph's file.
    StaleFile,
    /// The process (thread) driving the camera dies.
    Crash,
}

/// Which camera call is being made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraCall {
    /// `set_exposure`
    SetExposure,
    /// `capture`
    Capture,
    /// `health`
    Health,
}

/// Decides, call by call, which faults happen.
pub trait FaultSource: Send {
    /// The fault for call number `call_idx` (counting every call made on
    /// this simulated camera world), if any.
    fn next(&mut self, call_idx: u64, call: CameraCall) -> Option<SimFault>;
}

/// No faults at all.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoFaults;

impl FaultSource for NoFaults {
    fn next(&mut self, _: u64, _: CameraCall) -> Option<SimFault> {
        None
    }
}

/// Faults drawn at `rate` per call from `kinds`, deterministic in `seed`,
/// plus crashes at chosen call numbers.
#[derive(Clone, Debug)]
pub struct RandomFaults {
    /// Probability that a call fails.
    pub rate: f64,
    /// The kinds drawn from, uniformly.
    pub kinds: Vec<SimFault>,
    /// Seed of the draw.
    pub seed: u64,
    /// Call numbers at which the camera process crashes.
    pub crash_at: Vec<u64>,
}

impl FaultSource for RandomFaults {
    fn next(&mut self, call_idx: u64, _: CameraCall) -> Option<SimFault> {
        if self.crash_at.contains(&call_idx) {
            return Some(SimFault::Crash);
        }
        if self.kinds.is_empty() {
            return None;
        }
        let h = splitmix64(self.seed ^ call_idx.wrapping_mul(GAMMA));
        let x = (h >> 11) as f64 / (1u64 << 53) as f64;
        (x < self.rate).then(|| self.kinds[(splitmix64(h) % self.kinds.len() as u64) as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_is_respected_and_deterministic() {
        let mut f = RandomFaults {
            rate: 0.05,
            kinds: vec![SimFault::Busy, SimFault::Io],
            seed: 7,
            crash_at: vec![500],
        };
        let draws: Vec<_> = (0..10_000)
            .map(|i| f.next(i, CameraCall::Capture))
            .collect();
        let n = draws.iter().filter(|d| d.is_some()).count();
        assert!((400..600).contains(&n), "{n}");
        assert_eq!(draws[500], Some(SimFault::Crash));
        let again: Vec<_> = (0..10_000)
            .map(|i| f.next(i, CameraCall::Capture))
            .collect();
        assert_eq!(draws, again);
        assert!(draws.contains(&Some(SimFault::Busy)) && draws.contains(&Some(SimFault::Io)));
    }
}
