//! Camera calls with timeouts, on a worker that can be abandoned.
//!
//! [`SupervisedCamera`] owns the camera on a worker thread. Every call is
//! sent there and waited for with a deadline on the rig's clock (the call's
//! expected duration plus the configured timeout). A call that does not
//! return in time is abandoned together with its worker, and the next call
//! opens the camera afresh through the backend's factory; a worker that
//! dies (a crash inside the camera library) is detected the same way.
//! Backends whose library can wedge a whole process (libgphoto2) run their
//! own child process behind the same [`devices::Camera`] trait.

use crate::backends::CameraFactory;
use devices::{Camera, CameraError, CameraErrorKind, Clock};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

type Job = Box<dyn FnOnce(&mut dyn Camera) + Send>;

struct Worker {
    jobs: mpsc::Sender<Job>,
}

/// A camera behind a supervised worker thread.
pub struct SupervisedCamera {
    factory: CameraFactory,
    clock: Arc<dyn Clock>,
    timeout: Duration,
    worker: Option<Worker>,
    /// Workers started so far (the first open counts).
    pub n_started: u64,
}

impl SupervisedCamera {
    /// Supervises cameras made by `factory`, each call allowed its expected
    /// duration plus `timeout` on `clock`.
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
            n_started: 0,
        }
    }

    fn start(&mut self) -> Result<(), CameraError> {
        let factory = self.factory.clone();
        let (jobs, rx) = mpsc::channel::<Job>();
        let (ready_tx, ready_rx) = mpsc::channel();
        std::thread::Builder::new()
            .name("camera".into())
            .spawn(move || {
                let mut camera = match factory() {
                    Ok(c) => {
                        let _ = ready_tx.send(Ok(()));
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
        res?;
        self.n_started += 1;
        self.worker = Some(Worker { jobs });
        Ok(())
    }

    /// Forgets the worker (after a hang or on request); the next call opens
    /// the camera again.
    pub fn abandon(&mut self) {
        self.worker = None;
    }

    /// Opens a fresh camera now.
    pub fn restart(&mut self) -> Result<(), CameraError> {
        self.abandon();
        self.start()
    }

    /// Runs `f` on the camera, expected to take `expected`; fails with
    /// `Timeout` when it takes longer than `expected + timeout`, with
    /// `Crashed` when the worker dies.
    pub fn call<T: Send + 'static>(
        &mut self,
        operation: &str,
        expected: Duration,
        f: impl FnOnce(&mut dyn Camera) -> Result<T, CameraError> + Send + 'static,
    ) -> Result<T, CameraError> {
        if self.worker.is_none() {
            self.start()?;
        }
        let (tx, rx) = mpsc::channel();
        let job: Job = Box::new(move |cam| {
            let _ = tx.send(f(cam));
        });
        let worker = self.worker.as_ref().expect("started above");
        if worker.jobs.send(job).is_err() {
            self.worker = None;
            return Err(CameraError::new(
                CameraErrorKind::Crashed,
                operation,
                "camera worker is gone",
            ));
        }
        let deadline = self.clock.now() + expected + self.timeout;
        // A wall-clock bound as well, for clocks that do not move while a
        // call blocks (the system clock moves; a virtual one may not).
        let wall_deadline = Instant::now() + (expected + self.timeout).max(Duration::from_secs(5));
        loop {
            match rx.recv_timeout(Duration::from_millis(2)) {
                Ok(res) => return res,
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.worker = None;
                    return Err(CameraError::new(
                        CameraErrorKind::Crashed,
                        operation,
                        "the camera worker died during the call",
                    ));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if self.clock.now() > deadline || Instant::now() > wall_deadline {
                        self.worker = None;
                        return Err(CameraError::new(
                            CameraErrorKind::Timeout,
                            operation,
                            format!(
                                "no answer within {:.1} s; camera worker abandoned",
                                (expected + self.timeout).as_secs_f64()
                            ),
                        ));
                    }
                }
            }
        }
    }
}
