//! The adapter over the `rig` crate's capture engine, for a capture and
//! for its rehearsal ([`RigEngine::rehearse`]).
//!
//! [`RigEngine::open`] loads a rig configuration, opens (or resumes) the
//! session, builds the devices the configuration names, and replaces the
//! rig's operator with [`DaemonOperator`]: every monitor move waits for
//! `rigctl confirm-side`, and on real hardware every other request (aim the
//! camera, swap the card) waits for `rigctl resume`. In the simulated lab
//! the camera is aimed at once, and the monitor moves only when the
//! simulated operator's hands move it ([`CaptureEngine::sim_move_monitor`]),
//! so the rig's test photograph can refuse a move that did not happen.
//!
//! The rig's engine reads the camera's health after every photograph and
//! pauses by itself, before the next one, when the battery or the card is
//! about to run out (its `[camera] min_battery_percent` and
//! `min_shots_margin`): the operator request it waits on shows as
//! `awaiting-operator`, its alarm as the status's health alarm, and
//! `rigctl resume` continues once the daemon's own watch agrees.
//!
//! The rig engine runs on its own thread; its [`rig::Control`] handle and
//! event stream are translated into the daemon's [`EngineSnapshot`] and
//! [`EngineEvent`].

use crate::engine::{
    AdapterFacts, CaptureEngine, CommandError, EngineEvent, EngineSnapshot, RunState, SessionPaths,
};
use hemi::Side;
use rig::engine::{Operator, OperatorReply, OperatorRequest};
use rig::{Command, Control};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Mutex};
use std::time::{Duration, Instant};

/// Who the rig engine asks for help when it runs under the daemon.
pub struct DaemonOperator {
    sim: Option<rig::backends::SimLab>,
}

impl Operator for DaemonOperator {
    fn request(&mut self, request: &OperatorRequest) -> OperatorReply {
        use devices::sim::CameraView;
        match (request, &self.sim) {
            // Always confirmed through the control socket, even simulated.
            (OperatorRequest::MoveMonitor { .. }, _) => OperatorReply::Pending,
            (OperatorRequest::AimAtMonitor { .. }, Some(lab)) => {
                lab.world.set_view(CameraView::Monitor);
                OperatorReply::Done
            }
            (OperatorRequest::AimAtObject { .. }, Some(lab)) => {
                lab.world.set_view(CameraView::Scene);
                OperatorReply::Done
            }
            _ => OperatorReply::Pending,
        }
    }
}

#[derive(Default)]
struct Events {
    queue: VecDeque<EngineEvent>,
    captured: Vec<Side>,
    refusals: u64,
    last_refusal: Option<(Side, String)>,
}

/// Why the rig's engine cannot be opened on a session.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The rig configuration cannot be read or is not valid.
    #[error(transparent)]
    Config(#[from] rig::ConfigError),
    /// The session directory cannot be created.
    #[error("cannot create session directory {}: {source}", session.display())]
    CreateSession {
        /// The session directory.
        session: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The configuration gives no plan, or the disk cannot hold it.
    #[error(transparent)]
    Plan(#[from] rig::plan::PlanError),
    /// The session cannot be opened or resumed (locked, journal of another
    /// configuration).
    #[error(transparent)]
    Session(#[from] rig::session::SessionError),
    /// A device the configuration names cannot be built.
    #[error(transparent)]
    Devices(#[from] rig::backends::BackendError),
}

/// The rig's engine behind the daemon's [`CaptureEngine`] trait.
pub struct RigEngine {
    control: Control,
    paths: SessionPaths,
    sim: Option<rig::backends::SimLab>,
    bytes_per_photograph: Option<u64>,
    engine: Mutex<Option<rig::Engine>>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
    receiver: Mutex<mpsc::Receiver<rig::EngineEvent>>,
    events: Mutex<Events>,
    confirm_timeout: Duration,
    health: crate::health::HealthThresholds,
}

impl RigEngine {
    /// Opens (or resumes) the session at `session` with the configuration
    /// file `config`. Refuses a plan the disk cannot hold, and a session
    /// whose recorded configuration differs.
    pub fn open(config: &Path, session: &Path) -> Result<RigEngine, OpenError> {
        let cfg = rig::RigConfig::load(config)?;
        RigEngine::open_config(&cfg, session)
    }

    /// Opens (or resumes) the rehearsal of the configuration file `config`
    /// at `session` (`rigd run --dry-run`): the same engine, plan and
    /// operator flow on the simulated devices and the virtual clock
    /// ([`rig::RigConfig::rehearsal`]); no hardware is opened. The session
    /// records the rehearsal's configuration, so a real capture is refused
    /// on it.
    pub fn rehearse(config: &Path, session: &Path) -> Result<RigEngine, OpenError> {
        let cfg = rig::RigConfig::load(config)?.rehearsal(config)?;
        tracing::info!(config = %config.display(), "rehearsal: the simulated camera and monitor take the plan");
        RigEngine::open_config(&cfg, session)
    }

    /// Like [`RigEngine::open`] with a configuration already parsed.
    pub fn open_config(cfg: &rig::RigConfig, session: &Path) -> Result<RigEngine, OpenError> {
        std::fs::create_dir_all(session).map_err(|source| OpenError::CreateSession {
            session: session.to_path_buf(),
            source,
        })?;
        let plan = rig::Plan::from_config(cfg)?;
        plan.check_disk(session, cfg)?;
        let estimate = plan.estimate();
        tracing::info!(
            photographs = estimate.n_photos,
            camera_hours = estimate.camera_time.as_secs_f64() / 3600.0,
            disk_mb = estimate.disk_bytes as f64 / 1e6,
            "plan"
        );
        let s = rig::Session::open(session, cfg)?;
        let mut devices = rig::backends::build(cfg)?;
        let sim = devices.sim.clone();
        devices.operator = Box::new(DaemonOperator { sim: sim.clone() });
        let captured = s.sides_done();
        let engine = rig::Engine::new(s, devices, false);
        let control = engine.control();
        let receiver = control.subscribe();
        Ok(RigEngine {
            control,
            paths: SessionPaths {
                session: session.to_path_buf(),
                dataset: session.join("dataset"),
                config: session.join("config.toml"),
            },
            sim,
            bytes_per_photograph: estimate.disk_bytes.checked_div(estimate.n_photos),
            engine: Mutex::new(Some(engine)),
            thread: Mutex::new(None),
            receiver: Mutex::new(receiver),
            events: Mutex::new(Events {
                captured,
                ..Events::default()
            }),
            confirm_timeout: Duration::from_secs(120),
            health: crate::health::HealthThresholds::of(cfg),
        })
    }

    /// Moves waiting rig events into the daemon's queue.
    fn pump(&self) {
        let rx = self.receiver.lock().unwrap_or_else(|e| e.into_inner());
        let mut ev = self.events.lock().unwrap_or_else(|e| e.into_inner());
        while let Ok(event) = rx.try_recv() {
            match event {
                rig::EngineEvent::SideCaptured(side) => {
                    if !ev.captured.contains(&side) {
                        ev.captured.push(side);
                    }
                    ev.queue.push_back(EngineEvent::SideCaptured(side));
                }
                rig::EngineEvent::SideRefused { side, reason } => {
                    ev.refusals += 1;
                    ev.last_refusal = Some((side, reason));
                }
                rig::EngineEvent::Recovery { step, error } => {
                    tracing::warn!(%step, %error, "camera recovery step");
                }
                rig::EngineEvent::OperatorNeeded(request) => {
                    tracing::info!(?request, "the engine waits for the operator");
                }
                rig::EngineEvent::Finished => tracing::info!("every side captured"),
                rig::EngineEvent::Stopped(reason) => tracing::warn!(%reason, "capture stopped"),
            }
        }
    }
}

impl CaptureEngine for RigEngine {
    fn start(&self) -> Result<(), CommandError> {
        self.control.check(Command::Start)?;
        let Some(mut engine) = self.engine.lock().unwrap_or_else(|e| e.into_inner()).take() else {
            return Err(CommandError::AlreadyRan {
                state: self.control.status().state.name(),
            });
        };
        let handle = std::thread::Builder::new()
            .name("rig-engine".into())
            .spawn(move || match engine.run() {
                Ok(outcome) => tracing::info!(
                    ?outcome,
                    shots = engine.shots_this_run(),
                    "engine run ended"
                ),
                Err(e) => tracing::error!(error = %e, "engine run failed"),
            })
            .map_err(CommandError::Thread)?;
        *self.thread.lock().unwrap_or_else(|e| e.into_inner()) = Some(handle);
        // The thread marks the run `running` itself; wait for it so that the
        // next command sees the state the start led to.
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.control.status().state == RunState::Idle && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    fn pause(&self) -> Result<(), CommandError> {
        Ok(self.control.pause()?)
    }

    fn resume(&self) -> Result<(), CommandError> {
        Ok(self.control.resume()?)
    }

    fn abort(&self) -> Result<(), CommandError> {
        Ok(self.control.abort()?)
    }

    fn confirm_side(&self, side: Side) -> Result<(), CommandError> {
        self.pump();
        let status = self.control.status();
        let refusals_before = self
            .events
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .refusals;
        let shots_before = status.shots_done;
        self.control.confirm_side(side)?;
        // The engine takes its test photograph; wait for its verdict: a
        // refusal event, or the capture moving on.
        let deadline = Instant::now() + self.confirm_timeout;
        let mut left_waiting = false;
        loop {
            std::thread::sleep(Duration::from_millis(5));
            self.pump();
            {
                let ev = self.events.lock().unwrap_or_else(|e| e.into_inner());
                if ev.refusals > refusals_before {
                    let reason = ev
                        .last_refusal
                        .as_ref()
                        .map(|(_, r)| r.clone())
                        .unwrap_or_default();
                    return Err(CommandError::TestPhotograph { reason });
                }
                if ev.captured.contains(&side) {
                    return Ok(());
                }
            }
            let status = self.control.status();
            let state = status.state.clone();
            if state.awaited_side() != Some(side) {
                left_waiting = true;
            }
            let moved_on = status.shots_done > shots_before
                || state.is_terminal()
                || (state.awaited_side().is_none()
                    && matches!(
                        state,
                        RunState::WaitingForOperator { .. } | RunState::Paused
                    ))
                || (left_waiting && state.awaited_side().is_some_and(|s| s != side));
            if moved_on {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(CommandError::NoVerdict {
                    timeout: self.confirm_timeout,
                });
            }
        }
    }

    fn shutdown(&self) {
        // The rig stops before its next photograph, resumable.
        self.control.shutdown();
    }

    fn snapshot(&self) -> EngineSnapshot {
        self.pump();
        let status = self.control.status();
        let ev = self.events.lock().unwrap_or_else(|e| e.into_inner());
        let facts = AdapterFacts {
            sides_captured: ev.captured.clone(),
            bytes_per_photograph: self.bytes_per_photograph,
        };
        EngineSnapshot::of_rig(&status, &facts)
    }

    fn next_event(&self) -> Option<EngineEvent> {
        self.pump();
        self.events
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .queue
            .pop_front()
    }

    fn paths(&self) -> SessionPaths {
        self.paths.clone()
    }

    fn health_thresholds(&self) -> crate::health::HealthThresholds {
        self.health.clone()
    }

    fn sim_move_monitor(&self, side: Side) -> Result<(), CommandError> {
        match &self.sim {
            Some(lab) => {
                lab.placement.move_to(side);
                Ok(())
            }
            None => Err(CommandError::RealHardware { side }),
        }
    }
}

impl Drop for RigEngine {
    fn drop(&mut self) {
        self.control.shutdown();
        if let Some(h) = self.thread.lock().unwrap_or_else(|e| e.into_inner()).take() {
            let _ = h.join();
        }
    }
}
