//! The recovery ladder: what to do after a camera call fails.
//!
//! Rungs, lowest first: retry after a back-off pause (busy camera), drain the
//! camera's events (a broken transfer, a stale file), reopen the camera
//! (disconnects, protocol errors), restart the camera's worker (hangs and
//! crashes), reset its USB device, power-cycle the body (where a command
//! for it is configured: bodies that drop off come back only so), and
//! finally ask the operator. A full card
//! stops the capture in a resumable state; a camera set up so that it
//! cannot deliver what is asked (`Misconfigured`, `Unsupported`) asks the
//! operator at once, since no retry changes its settings. The [`Ladder`] only decides; the
//! engine acts, logs every step with `tracing` and records it in the
//! journal.

use crate::config::RecoveryConfig;
use devices::{CameraError, CameraErrorKind};
use std::time::Duration;

/// One recovery step.
#[derive(Clone, Debug, PartialEq)]
pub enum Step {
    /// Wait, then try again.
    Backoff(Duration),
    /// Read and discard the camera's queued events, then try again.
    DrainEvents,
    /// Close and open the camera.
    Reopen,
    /// Abandon the camera's worker and start a new one.
    RestartWorker,
    /// Reset the camera's USB device, then reopen.
    UsbReset,
    /// Run the configured power-cycle command, wait for the body to come
    /// back, reopen.
    PowerCycle,
    /// Nothing more to try: the operator must look at the camera.
    AskOperator(String),
    /// Stop cleanly; the session can be resumed.
    Stop(String),
}

impl Step {
    /// Short name used in logs and the journal.
    pub fn name(&self) -> &'static str {
        match self {
            Step::Backoff(_) => "backoff",
            Step::DrainEvents => "drain-events",
            Step::Reopen => "reopen",
            Step::RestartWorker => "restart-worker",
            Step::UsbReset => "usb-reset",
            Step::PowerCycle => "power-cycle",
            Step::AskOperator(_) => "ask-operator",
            Step::Stop(_) => "stop",
        }
    }
}

/// The ladder's state for one photograph.
#[derive(Clone, Debug)]
pub struct Ladder {
    cfg: RecoveryConfig,
    attempts: u32,
    busy: u32,
    io: u32,
    reopens: u32,
    reset_done: bool,
    /// A power-cycle command is configured.
    can_power_cycle: bool,
    cycle_done: bool,
}

impl Ladder {
    /// A fresh ladder.
    pub fn new(cfg: &RecoveryConfig) -> Ladder {
        Ladder {
            cfg: cfg.clone(),
            attempts: 0,
            busy: 0,
            io: 0,
            reopens: 0,
            reset_done: false,
            can_power_cycle: false,
            cycle_done: false,
        }
    }

    /// A ladder whose last rung before the operator power-cycles the body.
    pub fn with_power_cycle(mut self, configured: bool) -> Ladder {
        self.can_power_cycle = configured;
        self
    }

    /// Back to the bottom rung (after a success, or after the operator).
    pub fn reset(&mut self) {
        *self = Ladder::new(&self.cfg).with_power_cycle(self.can_power_cycle);
    }

    /// The rungs for a body that does not answer: reopen, reset its USB
    /// device, power-cycle it, then the operator.
    fn reconnect(&mut self, err: &CameraError) -> Step {
        self.reopens += 1;
        if self.reopens <= self.cfg.reopen_attempts {
            Step::Reopen
        } else if !self.reset_done {
            self.reset_done = true;
            self.reopens = 0;
            Step::UsbReset
        } else if self.can_power_cycle && !self.cycle_done {
            self.cycle_done = true;
            self.reopens = 0;
            Step::PowerCycle
        } else if self.can_power_cycle {
            Step::AskOperator(format!(
                "the camera does not come back even after a power cycle ({err}); check its power, battery and cable"
            ))
        } else {
            Step::AskOperator(format!(
                "the camera does not come back ({err}); check it (switch it off and on; camera.power_cycle can do that by itself)"
            ))
        }
    }

    fn backoff(&self, n: u32) -> Duration {
        let s = self.cfg.backoff_s * 2f64.powi(n.saturating_sub(1).min(30) as i32);
        Duration::from_secs_f64(s.min(self.cfg.backoff_max_s))
    }

    /// The next step after `err`.
    pub fn next(&mut self, err: &CameraError) -> Step {
        self.attempts += 1;
        if self.attempts > self.cfg.max_attempts {
            return Step::AskOperator(format!(
                "{} failed attempts, last: {err}; check the camera and its cable",
                self.attempts - 1
            ));
        }
        match err.kind {
            CameraErrorKind::Busy => {
                self.busy += 1;
                if self.busy <= self.cfg.busy_retries {
                    Step::Backoff(self.backoff(self.busy))
                } else if self.busy == self.cfg.busy_retries + 1 {
                    Step::DrainEvents
                } else {
                    self.busy = 0;
                    Step::Reopen
                }
            }
            CameraErrorKind::Io | CameraErrorKind::WrongFile => {
                self.io += 1;
                if self.io == 1 {
                    Step::DrainEvents
                } else {
                    // Transfers failing after a drain: the link itself,
                    // climbed as a body that does not answer.
                    self.reconnect(err)
                }
            }
            CameraErrorKind::Timeout | CameraErrorKind::Crashed => Step::RestartWorker,
            CameraErrorKind::Disconnected | CameraErrorKind::Protocol => self.reconnect(err),
            // Retrying cannot change the camera's settings (its image
            // format, capture target, mode dial, the speeds it offers):
            // give up at once.
            CameraErrorKind::Misconfigured | CameraErrorKind::Unsupported => Step::AskOperator(
                format!("{err}; change the camera's settings (or the configuration)"),
            ),
            // A dark pattern gives autofocus nothing to find: retrying the
            // same scene fails the same way; the lens must go to MF.
            CameraErrorKind::FocusNotFound => Step::AskOperator(format!(
                "{err}; the camera cannot focus: switch the lens to MF and focus once by hand"
            )),
            CameraErrorKind::CardFull => {
                Step::Stop(format!("the camera's card is full ({})", err.detail))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(kind: CameraErrorKind) -> CameraError {
        CameraError::new(kind, "capture", "test")
    }

    #[test]
    fn ladder_climbs_in_order() {
        let cfg = RecoveryConfig {
            busy_retries: 2,
            backoff_s: 0.5,
            backoff_max_s: 0.8,
            reopen_attempts: 1,
            max_attempts: 12,
            ..RecoveryConfig::default()
        };
        let mut l = Ladder::new(&cfg);
        let busy: Vec<Step> = (0..4)
            .map(|_| l.next(&err(CameraErrorKind::Busy)))
            .collect();
        assert_eq!(
            busy,
            vec![
                Step::Backoff(Duration::from_millis(500)),
                Step::Backoff(Duration::from_millis(800)),
                Step::DrainEvents,
                Step::Reopen
            ]
        );
        l.reset();
        assert_eq!(l.next(&err(CameraErrorKind::Disconnected)), Step::Reopen);
        assert_eq!(l.next(&err(CameraErrorKind::Disconnected)), Step::UsbReset);
        assert_eq!(l.next(&err(CameraErrorKind::Disconnected)), Step::Reopen);
        assert!(matches!(
            l.next(&err(CameraErrorKind::Disconnected)),
            Step::AskOperator(_)
        ));
        assert_eq!(l.next(&err(CameraErrorKind::Timeout)), Step::RestartWorker);
        assert!(matches!(
            l.next(&err(CameraErrorKind::CardFull)),
            Step::Stop(_)
        ));
        // A camera set up wrongly is not retried: the first failure asks.
        for kind in [CameraErrorKind::Misconfigured, CameraErrorKind::Unsupported] {
            let mut fresh = Ladder::new(&cfg);
            match fresh.next(&err(kind)) {
                Step::AskOperator(m) => assert!(m.contains("camera's settings"), "{m}"),
                other => panic!("{kind:?}: {other:?}"),
            }
        }
        // With a power-cycle command: the last rung before the operator,
        // reached from transfers that keep failing too.
        let mut l = Ladder::new(&cfg).with_power_cycle(true);
        let steps: Vec<String> = (0..6)
            .map(|_| l.next(&err(CameraErrorKind::Io)).name().to_string())
            .collect();
        assert_eq!(
            steps,
            [
                "drain-events",
                "reopen",
                "usb-reset",
                "reopen",
                "power-cycle",
                "reopen"
            ]
        );
        match l.next(&err(CameraErrorKind::Disconnected)) {
            Step::AskOperator(m) => assert!(m.contains("even after a power cycle"), "{m}"),
            other => panic!("{other:?}"),
        }
        l.reset();
        assert_eq!(l.next(&err(CameraErrorKind::Disconnected)), Step::Reopen);
        let mut l = Ladder::new(&cfg);
        for _ in 0..3 {
            l.next(&err(CameraErrorKind::Disconnected));
        }
        match l.next(&err(CameraErrorKind::Disconnected)) {
            Step::AskOperator(m) => assert!(m.contains("camera.power_cycle"), "{m}"),
            other => panic!("{other:?}"),
        }
        let mut l = Ladder::new(&RecoveryConfig {
            max_attempts: 2,
            ..cfg
        });
        l.next(&err(CameraErrorKind::Io));
        l.next(&err(CameraErrorKind::Io));
        assert!(matches!(
            l.next(&err(CameraErrorKind::Io)),
            Step::AskOperator(_)
        ));
    }
}
