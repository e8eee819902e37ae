//! Worker supervision: each finished side's HDR merge and fit run as
//! separate processes, started with tokio, so capture never waits on them.
//!
//! A side's job is a short pipeline of steps (merge, then fit), each a
//! command line from [`WorkerConfig`] with placeholders filled in. Output of
//! each step goes to a log file in the session's `logs/` directory; its last
//! line and any percentage in it show in the status. A failed step stops
//! the side's job with the exit status and the last line of output; the
//! operator reruns it with `rigctl rerun-worker SIDE`.

use crate::engine::SessionPaths;
use hemi::Side;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::sync::Semaphore;

/// The worker command lines. Placeholders: `{session}`, `{dataset}`,
/// `{config}`, `{side}`, `{fields}` (the directory for reflectance fields).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorkerConfig {
    /// Steps run in order for every finished side, each `[program, args...]`.
    pub steps: Vec<WorkerStep>,
    /// How many sides' jobs may run at once.
    pub max_parallel: usize,
    /// Niceness added to worker processes, so capture keeps its CPU.
    pub nice: i32,
}

/// One step of a side's job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkerStep {
    /// Name shown in the status (`merge`, `fit`).
    pub name: String,
    /// Program and arguments, with placeholders.
    pub command: Vec<String>,
}

impl Default for WorkerConfig {
    /// The daemon's own worker steps (`rigd merge-side`, `rigd fit-side`,
    /// the `rigd` binary found next to the running one), so that a daemon
    /// needs nothing else installed; fields go to `{fields}/{side}.rf`.
    fn default() -> WorkerConfig {
        WorkerConfig {
            steps: vec![
                WorkerStep {
                    name: "merge".into(),
                    command: [
                        "rigd",
                        "merge-side",
                        "--session",
                        "{session}",
                        "--side",
                        "{side}",
                    ]
                    .map(String::from)
                    .to_vec(),
                },
                WorkerStep {
                    name: "fit".into(),
                    command: [
                        "rigd",
                        "fit-side",
                        "--dataset",
                        "{dataset}",
                        "--side",
                        "{side}",
                        "--method",
                        "fast",
                        "--out",
                        "{fields}/{side}.rf",
                    ]
                    .map(String::from)
                    .to_vec(),
                },
            ],
            max_parallel: 1,
            nice: 10,
        }
    }
}

/// Where a side's job stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WorkerStage {
    /// Waiting for a free worker slot.
    Queued,
    /// A step is running (its name is in [`WorkerStatus::step`]).
    Running,
    /// Every step succeeded.
    Done,
    /// A step failed; see [`WorkerStatus::error`].
    Failed,
}

/// Why a side's job cannot be started.
#[derive(Debug, thiserror::Error)]
pub enum SubmitError {
    /// The side's job has not finished yet.
    #[error("the {side} side's workers are already {}", if *.running { "running" } else { "queued" })]
    Busy {
        /// The side asked for.
        side: Side,
        /// Whether its job is running (else queued).
        running: bool,
    },
}

/// Why one step of a side's job failed.
#[derive(Debug, thiserror::Error)]
enum StepError {
    /// The step's command line is empty.
    #[error("empty command line")]
    EmptyCommand,
    /// The step's log file (or its directory) cannot be made.
    #[error("cannot create {}: {source}", .path.display())]
    Log {
        /// The file or directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The program cannot be started.
    #[error("cannot start {program:?}: {source}")]
    Spawn {
        /// The program named by the step.
        program: String,
        /// Why.
        source: std::io::Error,
    },
    /// Waiting for the program failed.
    #[error("waiting for {program:?}: {source}")]
    Wait {
        /// The program.
        program: String,
        /// Why.
        source: std::io::Error,
    },
    /// The program ran and failed.
    #[error("{program} exited with {status}{}", .last_line.as_ref().map(|l| format!(": {l}")).unwrap_or_default())]
    Exited {
        /// The program.
        program: String,
        /// Its exit status.
        status: std::process::ExitStatus,
        /// Its last line of output, if any.
        last_line: Option<String>,
    },
}

/// One side's job, as the status shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkerStatus {
    /// The side.
    pub side: Side,
    /// Where the job stands.
    pub stage: WorkerStage,
    /// The step running, or the one that failed.
    pub step: Option<String>,
    /// Index of that step and how many there are.
    pub step_idx: usize,
    /// Number of steps in the job.
    pub n_steps: usize,
    /// How many times the job has been started.
    pub attempts: u32,
    /// Seconds the current (or last) attempt has taken.
    pub elapsed_s: f64,
    /// Progress of the running step in [0, 1], if its output says.
    pub progress: Option<f64>,
    /// Last line the step printed.
    pub last_output: Option<String>,
    /// Why the job failed.
    pub error: Option<String>,
    /// The step's log file.
    pub log: Option<PathBuf>,
}

/// Runs and tracks the side jobs of one session.
#[derive(Clone)]
pub struct Supervisor {
    config: WorkerConfig,
    paths: SessionPaths,
    fields_dir: PathBuf,
    jobs: Arc<Mutex<BTreeMap<Side, WorkerStatus>>>,
    slots: Arc<Semaphore>,
    handles: Arc<Mutex<Vec<tokio::task::JoinHandle<()>>>>,
}

impl Supervisor {
    /// A supervisor for `paths`, writing fields into `fields_dir`.
    pub fn new(config: WorkerConfig, paths: SessionPaths, fields_dir: PathBuf) -> Supervisor {
        let slots = Arc::new(Semaphore::new(config.max_parallel.max(1)));
        Supervisor {
            config,
            paths,
            fields_dir,
            jobs: Arc::new(Mutex::new(BTreeMap::new())),
            slots,
            handles: Arc::new(Mutex::new(Vec::new())),
        }
    }

    /// Every side's job, in side order.
    pub fn statuses(&self) -> Vec<WorkerStatus> {
        let jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
        Side::ALL
            .iter()
            .filter_map(|s| jobs.get(s).cloned())
            .collect()
    }

    /// One side's job.
    pub fn status(&self, side: Side) -> Option<WorkerStatus> {
        self.jobs
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&side)
            .cloned()
    }

    /// Whether no job is queued or running.
    pub fn idle(&self) -> bool {
        self.statuses()
            .iter()
            .all(|w| matches!(w.stage, WorkerStage::Done | WorkerStage::Failed))
    }

    /// Records a side as done by an earlier run of the daemon.
    pub fn mark_done(&self, side: Side) {
        let mut jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
        let n_steps = self.config.steps.len();
        jobs.insert(
            side,
            WorkerStatus {
                side,
                stage: WorkerStage::Done,
                step: None,
                step_idx: n_steps,
                n_steps,
                attempts: 0,
                elapsed_s: 0.0,
                progress: Some(1.0),
                last_output: Some("done in an earlier run".into()),
                error: None,
                log: None,
            },
        );
    }

    /// Starts a side's job (queued until a slot is free). Refused while the
    /// side's job is queued or running. Must be called inside a tokio runtime.
    pub fn submit(&self, side: Side) -> Result<(), SubmitError> {
        {
            let mut jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
            let attempts = match jobs.get(&side) {
                Some(w) if matches!(w.stage, WorkerStage::Queued | WorkerStage::Running) => {
                    return Err(SubmitError::Busy {
                        side,
                        running: w.stage == WorkerStage::Running,
                    });
                }
                Some(w) => w.attempts + 1,
                None => 1,
            };
            jobs.insert(
                side,
                WorkerStatus {
                    side,
                    stage: WorkerStage::Queued,
                    step: None,
                    step_idx: 0,
                    n_steps: self.config.steps.len(),
                    attempts,
                    elapsed_s: 0.0,
                    progress: None,
                    last_output: None,
                    error: None,
                    log: None,
                },
            );
        }
        let me = self.clone();
        let handle = tokio::spawn(async move {
            let Ok(_permit) = me.slots.clone().acquire_owned().await else {
                return;
            };
            me.run_job(side).await;
        });
        self.handles
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(handle);
        Ok(())
    }

    /// Stops every running job (their processes are killed); they count as
    /// failed and a restart runs them again.
    pub fn kill_all(&self) {
        for h in self
            .handles
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .drain(..)
        {
            h.abort();
        }
        let mut jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
        for w in jobs.values_mut() {
            if matches!(w.stage, WorkerStage::Queued | WorkerStage::Running) {
                w.stage = WorkerStage::Failed;
                w.error = Some("stopped when the daemon shut down".into());
            }
        }
    }

    fn update(&self, side: Side, f: impl FnOnce(&mut WorkerStatus)) {
        let mut jobs = self.jobs.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(w) = jobs.get_mut(&side) {
            f(w);
        }
    }

    async fn run_job(&self, side: Side) {
        let started = Instant::now();
        let attempt = self.status(side).map(|w| w.attempts).unwrap_or(1);
        if let Err(e) = std::fs::create_dir_all(&self.fields_dir) {
            let msg = format!("cannot create {}: {e}", self.fields_dir.display());
            self.update(side, |w| {
                w.stage = WorkerStage::Failed;
                w.error = Some(msg.clone());
            });
            tracing::error!(side = side.name(), "{msg}");
            return;
        }
        for (step_idx, step) in self.config.steps.iter().enumerate() {
            let argv: Vec<String> = step.command.iter().map(|a| self.fill(a, side)).collect();
            let log_path = self.paths.session.join("logs").join(format!(
                "worker-{}-{}-{attempt}.log",
                side.name(),
                step.name
            ));
            self.update(side, |w| {
                w.stage = WorkerStage::Running;
                w.step = Some(step.name.clone());
                w.step_idx = step_idx;
                w.progress = None;
                w.log = Some(log_path.clone());
            });
            tracing::info!(side = side.name(), step = %step.name, command = ?argv, "worker step starting");
            let result = self.run_step(side, &argv, &log_path, started).await;
            self.update(side, |w| w.elapsed_s = started.elapsed().as_secs_f64());
            if let Err(msg) = result {
                let msg = format!(
                    "{} of the {} side failed: {msg} (log: {}); rerun with `rigctl rerun-worker {}`",
                    step.name,
                    side.name(),
                    log_path.display(),
                    side.name()
                );
                tracing::error!(side = side.name(), step = %step.name, "{msg}");
                self.update(side, |w| {
                    w.stage = WorkerStage::Failed;
                    w.error = Some(msg);
                });
                return;
            }
            tracing::info!(side = side.name(), step = %step.name, elapsed_s = started.elapsed().as_secs_f64(), "worker step done");
        }
        self.update(side, |w| {
            w.stage = WorkerStage::Done;
            w.step = None;
            w.step_idx = w.n_steps;
            w.progress = Some(1.0);
        });
    }

    fn fill(&self, arg: &str, side: Side) -> String {
        arg.replace("{session}", &self.paths.session.to_string_lossy())
            .replace("{dataset}", &self.paths.dataset.to_string_lossy())
            .replace("{config}", &self.paths.config.to_string_lossy())
            .replace("{fields}", &self.fields_dir.to_string_lossy())
            .replace("{side}", side.name())
    }

    async fn run_step(
        &self,
        side: Side,
        argv: &[String],
        log_path: &Path,
        started: Instant,
    ) -> Result<(), StepError> {
        let (program, args) = argv.split_first().ok_or(StepError::EmptyCommand)?;
        if let Some(dir) = log_path.parent() {
            std::fs::create_dir_all(dir).map_err(|source| StepError::Log {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        let mut log = tokio::fs::File::create(log_path)
            .await
            .map_err(|source| StepError::Log {
                path: log_path.to_path_buf(),
                source,
            })?;
        let mut cmd = tokio::process::Command::new(resolve_program(program));
        cmd.args(args)
            // Plain text in logs and in the status: no colour codes.
            .env("NO_COLOR", "1")
            .env("CARGO_TERM_COLOR", "never")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .kill_on_drop(true);
        let nice = self.config.nice;
        // SAFETY: prctl(2) and nice(2) are async-signal-safe and touch only
        // the child. A worker dies with the daemon, however the daemon dies
        // (kill -9 included): the restarted daemon runs the side's workers
        // again, and two of them must never write one dataset or field.
        unsafe {
            cmd.pre_exec(move || {
                nix::libc::prctl(nix::libc::PR_SET_PDEATHSIG, nix::libc::SIGKILL);
                if nice != 0 {
                    nix::libc::nice(nice);
                }
                Ok(())
            });
        }
        let mut child = cmd.spawn().map_err(|source| StepError::Spawn {
            program: program.clone(),
            source,
        })?;
        // Both are piped above; a child without them is a spawn failure.
        let pipe = |name: &str| StepError::Spawn {
            program: program.clone(),
            source: std::io::Error::other(format!("no {name} pipe")),
        };
        let stdout = child.stdout.take().ok_or_else(|| pipe("stdout"))?;
        let stderr = child.stderr.take().ok_or_else(|| pipe("stderr"))?;
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<String>();
        let tx2 = tx.clone();
        tokio::spawn(forward_lines(stdout, tx));
        tokio::spawn(forward_lines(stderr, tx2));
        let mut last_line: Option<String> = None;
        while let Some(line) = rx.recv().await {
            let _ = log.write_all(line.as_bytes()).await;
            let _ = log.write_all(b"\n").await;
            // Progress bars redraw with carriage returns; keep the last frame.
            let shown = strip_ansi(line.rsplit('\r').next().unwrap_or(""))
                .trim()
                .to_string();
            if shown.is_empty() {
                continue;
            }
            let progress = parse_progress(&shown);
            self.update(side, |w| {
                w.last_output = Some(shown.clone());
                w.elapsed_s = started.elapsed().as_secs_f64();
                if progress.is_some() {
                    w.progress = progress;
                }
            });
            last_line = Some(shown);
        }
        let _ = log.flush().await;
        let status = child.wait().await.map_err(|source| StepError::Wait {
            program: program.clone(),
            source,
        })?;
        if status.success() {
            Ok(())
        } else {
            Err(StepError::Exited {
                program: program.clone(),
                status,
                last_line,
            })
        }
    }
}

async fn forward_lines(
    stream: impl tokio::io::AsyncRead + Unpin,
    tx: tokio::sync::mpsc::UnboundedSender<String>,
) {
    let mut lines = BufReader::new(stream).lines();
    while let Ok(Some(line)) = lines.next_line().await {
        if tx.send(line).is_err() {
            break;
        }
    }
}

/// A bare program name is looked up next to the running executable first
/// (an installed or built `rig`/`fit` beside `rigd`), then on `PATH`.
pub fn resolve_program(program: &str) -> PathBuf {
    if program.contains('/') {
        return PathBuf::from(program);
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        for candidate in [dir.join(program), dir.join("..").join(program)] {
            if candidate.is_file() {
                return candidate;
            }
        }
    }
    PathBuf::from(program)
}

/// `line` without terminal escape sequences (colours, cursor moves), for
/// the status and error messages; the log file keeps the raw output.
pub fn strip_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        if c != '\u{1b}' {
            out.push(c);
            continue;
        }
        match chars.peek() {
            // CSI: ESC [ parameters... final byte in @..~
            Some('[') => {
                chars.next();
                for d in chars.by_ref() {
                    if ('@'..='~').contains(&d) {
                        break;
                    }
                }
            }
            // OSC: ESC ] ... BEL or ESC \
            Some(']') => {
                chars.next();
                while let Some(d) = chars.next() {
                    if d == '\u{7}' || (d == '\u{1b}' && chars.next_if_eq(&'\\').is_some()) {
                        break;
                    }
                }
            }
            // Two-character escapes (ESC c, ESC =, ...).
            Some(_) => {
                chars.next();
            }
            None => {}
        }
    }
    out
}

/// Reads a progress fraction from a line: the last `NN%` or `NN.N%` in it.
pub fn parse_progress(line: &str) -> Option<f64> {
    let bytes = line.as_bytes();
    let mut best = None;
    for (i, &b) in bytes.iter().enumerate() {
        if b != b'%' {
            continue;
        }
        let start = line[..i]
            .rfind(|c: char| !(c.is_ascii_digit() || c == '.'))
            .map_or(0, |p| p + 1);
        if let Ok(v) = line[start..i].parse::<f64>() {
            if v.is_finite() && (0.0..=100.0).contains(&v) {
                best = Some(v / 100.0);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_is_read_from_percentages() {
        assert_eq!(parse_progress("fitting back: 42% (tile 3/7)"), Some(0.42));
        assert_eq!(parse_progress("[#####] 12.5% then 50%"), Some(0.5));
        assert_eq!(parse_progress("no number here"), None);
        assert_eq!(parse_progress("weird 250%"), None);
        assert_eq!(parse_progress("%"), None);
    }

    #[test]
    fn colour_codes_are_taken_out_of_worker_lines() {
        let raw = "\u{1b}[2m2026-12-16T10:00:00Z\u{1b}[0m \u{1b}[31mERROR\u{1b}[0m fit: bad \u{1b}]0;title\u{7}dataset";
        assert_eq!(
            strip_ansi(raw),
            "2026-12-16T10:00:00Z ERROR fit: bad dataset"
        );
        assert_eq!(strip_ansi("plain 50%"), "plain 50%");
        assert_eq!(strip_ansi("cut off \u{1b}["), "cut off ");
    }

    #[test]
    fn the_default_steps_are_commands_the_daemon_has() {
        let steps = WorkerConfig::default().steps;
        assert_eq!(steps[0].command[..2], ["rigd", "merge-side"]);
        assert_eq!(steps[1].command[..2], ["rigd", "fit-side"]);
        assert_eq!(steps[1].command.last().unwrap(), "{fields}/{side}.rf");
    }

    fn paths(dir: &Path) -> SessionPaths {
        SessionPaths {
            session: dir.to_path_buf(),
            dataset: dir.join("dataset"),
            config: dir.join("rig.toml"),
        }
    }

    fn sh(name: &str, script: &str) -> WorkerStep {
        WorkerStep {
            name: name.into(),
            command: vec!["sh".into(), "-c".into(), script.into()],
        }
    }

    async fn wait_idle(sup: &Supervisor) {
        for _ in 0..500 {
            if sup.idle() {
                return;
            }
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
        }
        panic!("workers did not finish: {:?}", sup.statuses());
    }

    #[tokio::test]
    async fn steps_run_in_order_with_placeholders_filled() {
        let dir = tempfile::tempdir().unwrap();
        let config = WorkerConfig {
            steps: vec![
                sh(
                    "merge",
                    "echo merged {side} > {session}/merge-{side}; echo 50%",
                ),
                sh("fit", "cat {session}/merge-{side} > {fields}/{side}.field"),
            ],
            max_parallel: 1,
            nice: 0,
        };
        let sup = Supervisor::new(config, paths(dir.path()), dir.path().join("fields"));
        sup.submit(Side::Left).unwrap();
        wait_idle(&sup).await;
        let w = sup.status(Side::Left).unwrap();
        assert_eq!(w.stage, WorkerStage::Done, "{w:?}");
        let field = std::fs::read_to_string(dir.path().join("fields/left.field")).unwrap();
        assert_eq!(field.trim(), "merged left");
        assert!(dir.path().join("logs/worker-left-merge-1.log").is_file());
    }

    #[tokio::test]
    async fn a_failed_step_is_reported_and_can_be_rerun() {
        let dir = tempfile::tempdir().unwrap();
        let flag = dir.path().join("fixed");
        let config = WorkerConfig {
            steps: vec![sh(
                "fit",
                &format!(
                    "test -e {} || {{ echo bad dataset >&2; exit 3; }}",
                    flag.display()
                ),
            )],
            max_parallel: 2,
            nice: 0,
        };
        let sup = Supervisor::new(config, paths(dir.path()), dir.path().join("fields"));
        sup.submit(Side::Back).unwrap();
        wait_idle(&sup).await;
        let w = sup.status(Side::Back).unwrap();
        assert_eq!(w.stage, WorkerStage::Failed);
        let err = w.error.unwrap();
        assert!(
            err.contains("bad dataset") && err.contains("rerun-worker back"),
            "{err}"
        );

        std::fs::write(&flag, "").unwrap();
        sup.submit(Side::Back).unwrap();
        wait_idle(&sup).await;
        let w = sup.status(Side::Back).unwrap();
        assert_eq!((w.stage, w.attempts), (WorkerStage::Done, 2));
    }

    #[tokio::test]
    async fn a_running_job_cannot_be_submitted_twice() {
        let dir = tempfile::tempdir().unwrap();
        let config = WorkerConfig {
            steps: vec![sh("fit", "sleep 0.3")],
            max_parallel: 1,
            nice: 0,
        };
        let sup = Supervisor::new(config, paths(dir.path()), dir.path().join("fields"));
        sup.submit(Side::Top).unwrap();
        let err = sup.submit(Side::Top).unwrap_err();
        assert!(
            matches!(
                err,
                SubmitError::Busy {
                    side: Side::Top,
                    ..
                }
            ),
            "{err:?}"
        );
        assert!(err
            .to_string()
            .starts_with("the top side's workers are already "));
        wait_idle(&sup).await;
        assert_eq!(sup.status(Side::Top).unwrap().stage, WorkerStage::Done);
    }

    #[tokio::test]
    async fn a_missing_program_fails_with_its_name() {
        let dir = tempfile::tempdir().unwrap();
        let config = WorkerConfig {
            steps: vec![WorkerStep {
                name: "fit".into(),
                command: vec!["/nonexistent/fit-worker".into()],
            }],
            max_parallel: 1,
            nice: 0,
        };
        let sup = Supervisor::new(config, paths(dir.path()), dir.path().join("fields"));
        sup.submit(Side::Right).unwrap();
        wait_idle(&sup).await;
        let err = sup.status(Side::Right).unwrap().error.unwrap();
        assert!(err.contains("/nonexistent/fit-worker"), "{err}");
    }
}
