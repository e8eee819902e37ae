//! Camera calls with timeouts, on a worker that is stopped when it hangs.
//!
//! [`SupervisedCamera`] owns the camera on a worker thread. Every call is
//! sent there and waited for with a deadline on the rig's clock: the call's
//! expected duration plus the configured timeout, and never less than the
//! backend's own budget for the call plus [`NEST_MARGIN`] (the longest the
//! backend may spend on it with all its own retries and reopens,
//! [`devices::Camera::call_budget`]), so that the engine does not give up
//! on a call the backend is still recovering. A call that does not return
//! in time is interrupted ([`devices::Camera::interrupter`]: the gphoto2
//! backend kills its camera host), and its worker is waited for until it
//! has stopped; only then does the next call open the camera afresh
//! through the backend's factory. A real body takes one PTP/IP session or
//! one USB claim, so two workers never hold it at once. A worker that dies
//! (a crash inside the camera library) is detected the same way.

use crate::backends::CameraFactory;
use devices::{Camera, CameraError, CameraErrorKind, CameraOp, Clock, Interrupter};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

type Job = Box<dyn FnOnce(&mut dyn Camera) + Send>;

/// What the supervisor allows beyond a backend's own budget for a call:
/// killing and reaping its host, the hop between threads.
pub const NEST_MARGIN: Duration = Duration::from_secs(5);

/// How long a stopping worker is waited for (a clean close of the camera,
/// or the end of an interrupted call) before it is interrupted again.
const STOP_WAIT: Duration = Duration::from_secs(10);

/// The deadline for a call expected to take `expected`, with `timeout`
/// configured beyond it and the backend's `budget` for the call, if it
/// declares one: whichever is longer, so deadlines nest.
pub fn call_deadline(expected: Duration, timeout: Duration, budget: Option<Duration>) -> Duration {
    let own = expected + timeout;
    match budget {
        Some(b) => own.max(b + NEST_MARGIN),
        None => own,
    }
}

/// What a job sends back: first the backend's budget, then the result.
enum Reply<T> {
    Budget(Option<Duration>),
    Done(Result<T, CameraError>),
}

struct Worker {
    jobs: mpsc::Sender<Job>,
    thread: JoinHandle<()>,
    interrupter: Option<Interrupter>,
}

/// A camera behind a supervised worker thread.
pub struct SupervisedCamera {
    factory: CameraFactory,
    clock: Arc<dyn Clock>,
    timeout: Duration,
    worker: Option<Worker>,
    /// A worker that was stopped but has not ended yet: no camera opens
    /// until it has.
    stopping: Option<(JoinHandle<()>, Option<Interrupter>)>,
    /// Workers started so far (the first open counts).
    pub n_started: u64,
}

fn ended_within(thread: &JoinHandle<()>, limit: Duration) -> bool {
    let until = Instant::now() + limit;
    while !thread.is_finished() {
        if Instant::now() > until {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    true
}

impl SupervisedCamera {
    /// Supervises cameras made by `factory`, each call allowed its expected
    /// duration plus `timeout` on `clock` (or the backend's budget for the
    /// call plus [`NEST_MARGIN`], if longer).
    pub fn new(
        factory: CameraFactory,
        clock: Arc<dyn Clock>,
        timeout: Duration,
    ) -> SupervisedCamera {
        SupervisedCamera {
            factory,
            clock,
            timeout,
            worker: None,
            stopping: None,
            n_started: 0,
        }
    }

    /// Waits (bounded) for a worker stopped earlier; fails while it runs.
    fn finish_stopping(&mut self) -> Result<(), CameraError> {
        let Some((thread, interrupter)) = self.stopping.take() else {
            return Ok(());
        };
        if let Some(i) = &interrupter {
            i.interrupt();
        }
        if ended_within(&thread, STOP_WAIT) {
            // A panic in the worker was reported by the call it broke.
            let _ = thread.join();
            return Ok(());
        }
        self.stopping = Some((thread, interrupter));
        Err(CameraError::new(
            CameraErrorKind::Crashed,
            "open",
            "the camera worker stopped after a hang has not ended even when interrupted; \
             not opening a second session on the camera beside it (restart the rig if this lasts)",
        ))
    }

    fn start(&mut self) -> Result<(), CameraError> {
        self.finish_stopping()?;
        let factory = self.factory.clone();
        let (jobs, rx) = mpsc::channel::<Job>();
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("camera".into())
            .spawn(move || {
                let mut camera = match factory() {
                    Ok(c) => {
                        let _ = ready_tx.send(Ok(c.interrupter()));
                        c
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                while let Ok(job) = rx.recv() {
                    job(camera.as_mut());
                }
            })
            .map_err(|e| CameraError::new(CameraErrorKind::Crashed, "open", e.to_string()))?;
        let res = ready_rx.recv().unwrap_or_else(|_| {
            Err(CameraError::new(
                CameraErrorKind::Crashed,
                "open",
                "camera worker died while opening",
            ))
        });
        let interrupter = match res {
            Ok(i) => i,
            Err(e) => {
                // The worker returns right after a failed open.
                let _ = thread.join();
                return Err(e);
            }
        };
        self.n_started += 1;
        self.worker = Some(Worker {
            jobs,
            thread,
            interrupter,
        });
        Ok(())
    }

    /// Stops the worker: closes its job channel (the camera closes when the
    /// worker ends) and waits for it to end, interrupting its call first
    /// when `hung`, or when a clean close does not end in time. A worker
    /// that does not end even then is kept, and no camera opens until it
    /// has ended.
    fn stop_worker(&mut self, hung: bool) {
        let Some(Worker {
            jobs,
            thread,
            interrupter,
        }) = self.worker.take()
        else {
            return;
        };
        drop(jobs);
        let interrupt = || {
            if let Some(i) = &interrupter {
                i.interrupt();
            }
        };
        if hung {
            interrupt();
        }
        if !ended_within(&thread, STOP_WAIT) {
            interrupt();
            if !ended_within(&thread, STOP_WAIT) {
                tracing::error!("the camera worker does not end; no camera opens until it has");
                self.stopping = Some((thread, interrupter));
                return;
            }
        }
        let _ = thread.join();
    }

    /// Stops the worker (after a failure or on request) and waits until it
    /// has let go of the camera; the next call opens the camera again.
    pub fn abandon(&mut self) {
        self.stop_worker(false);
    }

    /// Opens a fresh camera now.
    pub fn restart(&mut self) -> Result<(), CameraError> {
        self.abandon();
        self.start()
    }

    /// Runs `f` on the camera for `op`, expected to take `expected`; fails
    /// with `Timeout` when it takes longer than [`call_deadline`] (the
    /// worker is interrupted and stopped first), with `Crashed` when the
    /// worker dies.
    pub fn call<T: Send + 'static>(
        &mut self,
        op: CameraOp,
        expected: Duration,
        f: impl FnOnce(&mut dyn Camera) -> Result<T, CameraError> + Send + 'static,
    ) -> Result<T, CameraError> {
        let operation = op.name();
        if self.worker.is_none() {
            self.start()?;
        }
        let (tx, rx) = mpsc::channel();
        let job: Job = Box::new(move |cam| {
            let _ = tx.send(Reply::Budget(cam.call_budget(op)));
            let _ = tx.send(Reply::Done(f(cam)));
        });
        let sent = self
            .worker
            .as_ref()
            .map(|w| w.jobs.send(job).is_ok())
            .unwrap_or(false);
        if !sent {
            self.stop_worker(false);
            return Err(CameraError::new(
                CameraErrorKind::Crashed,
                operation,
                "camera worker is gone",
            ));
        }
        let (clock_start, wall_start) = (self.clock.now(), Instant::now());
        let mut allowed = call_deadline(expected, self.timeout, None);
        loop {
            match rx.recv_timeout(Duration::from_millis(2)) {
                Ok(Reply::Budget(budget)) => {
                    allowed = call_deadline(expected, self.timeout, budget)
                }
                Ok(Reply::Done(res)) => return res,
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.stop_worker(false);
                    return Err(CameraError::new(
                        CameraErrorKind::Crashed,
                        operation,
                        "the camera worker died during the call",
                    ));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    // A wall-clock bound as well, for clocks that do not move
                    // while a call blocks (a virtual one may not).
                    let wall = allowed.max(Duration::from_secs(5));
                    if self.clock.now() > clock_start + allowed || wall_start.elapsed() > wall {
                        self.stop_worker(true);
                        return Err(CameraError::new(
                            CameraErrorKind::Timeout,
                            operation,
                            format!(
                                "no answer within {:.1} s; the camera worker was interrupted \
                                 and stopped",
                                allowed.as_secs_f64()
                            ),
                        ));
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_backend_budget_longer_than_the_configured_timeout_wins() {
        let (e, t) = (Duration::from_secs(2), Duration::from_secs(30));
        assert_eq!(call_deadline(e, t, None), Duration::from_secs(32));
        assert_eq!(
            call_deadline(e, t, Some(Duration::from_secs(10))),
            Duration::from_secs(32)
        );
        assert_eq!(
            call_deadline(e, t, Some(Duration::from_secs(300))),
            Duration::from_secs(305)
        );
    }
}
