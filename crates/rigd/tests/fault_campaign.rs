//! A fault campaign on the daemon with its default worker steps: kill -9
//! of the daemon at random points of the capture (its workers die with
//! it), and kill -9 of merge and fit workers in the middle of their work;
//! every time the session is resumed the documented way (restart `rigd run`
//! on it; `rigctl rerun-worker SIDE` after a failed worker). The end state
//! must be that of an uninterrupted run: the same photographs, and the
//! same dataset and fields byte for byte.
//!
//! The default set is bounded to well under a minute; `FAULT_CAMPAIGN_KILLS`
//! (with `--ignored`) runs a longer one.

mod common;

use common::Daemon;
use hemi::Side;
use rigd::protocol::Request;
use rigd::status::DaemonStatus;
use rigd::workers::WorkerStage;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// `config/rig.sim.toml` on the cheap `toy` model (this is a test of the
/// bookkeeping, not of what is measured).
fn write_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/rig.sim.toml"),
    )
    .unwrap()
    .replace("model = \"lab\"", "model = \"toy\"");
    let path = dir.join("rig.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn journal_lines(session: &Path) -> usize {
    std::fs::read(session.join("journal.log"))
        .map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
}

/// The fields of `/proc/PID/stat` after the command (`state ppid ...`),
/// or none when the process is gone. The command may hold spaces.
fn stat_fields(pid: impl std::fmt::Display) -> Option<Vec<String>> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let (_, after) = stat.rsplit_once(')')?;
    Some(after.split_whitespace().map(String::from).collect())
}

/// Children of `pid` (the daemon's worker processes).
fn children(pid: u32) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(child) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let ppid = stat_fields(child).and_then(|f| f.get(1)?.parse::<u32>().ok());
        if ppid == Some(pid) {
            out.push(child);
        }
    }
    out
}

fn kill9(pid: i32) {
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pid),
        nix::sys::signal::Signal::SIGKILL,
    );
}

/// `req` answered by the daemon. A daemon that died says so with the tail
/// of its log; a connection lost while it lives is tried again a few times
/// (and reported on stderr), as an operator's `rigctl` would be.
fn ask(d: &Daemon, req: Request) -> rigd::protocol::Response {
    let pid = d.child.id();
    let mut last = None;
    for _ in 0..5 {
        match rigd::control::Client::connect(&d.socket).and_then(|mut c| c.request(&req)) {
            Ok(r) => return r,
            Err(e) => {
                // Gone, or a zombie nobody has reaped yet.
                let exited = stat_fields(pid).is_none_or(|f| f.first().is_some_and(|s| s == "Z"));
                if exited {
                    let log = std::fs::read_to_string(
                        d.socket.parent().unwrap().with_extension("stderr.log"),
                    )
                    .unwrap_or_default();
                    let tail: Vec<&str> = log.lines().rev().take(30).collect();
                    panic!(
                        "rigd {pid} died ({e}); its log ends:\n{}",
                        tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                    );
                }
                eprintln!(
                    "request {} to the living rigd {pid} failed: {e}; trying again",
                    req.name()
                );
                last = Some(e);
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    panic!("rigd {pid} does not answer: {last:?}");
}

/// One step of the operator's loop: moves and confirms an awaited side,
/// reruns failed workers. Returns the status it acted on.
fn operate(d: &Daemon) -> DaemonStatus {
    let s = *ask(d, Request::Status).status.expect("a status");
    if let Some(side) = s.engine.state.awaited_side() {
        assert!(ask(d, Request::SimMoveMonitor { side }).ok);
        let r = ask(d, Request::ConfirmSide { side });
        assert!(r.ok, "confirm-side {side}: {r:?}");
    }
    for w in &s.workers {
        if w.stage == WorkerStage::Failed {
            let e = w.error.clone().unwrap_or_default();
            assert!(
                e.contains(&format!("rigctl rerun-worker {}", w.side)),
                "{e}"
            );
            assert!(!e.contains('\u{1b}'), "colour codes in {e:?}");
            let r = ask(d, Request::RerunWorker { side: w.side });
            assert!(r.ok, "{r:?}");
        }
    }
    assert!(
        !matches!(s.engine.state, rigd::RunState::Failed { .. }),
        "{}",
        s.report()
    );
    s
}

fn run_to_the_end(d: &Daemon) -> DaemonStatus {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let s = operate(d);
        if s.all_done() && s.workers.iter().all(|w| w.stage == WorkerStage::Done) {
            return s;
        }
        assert!(Instant::now() < deadline, "not done:\n{}", s.report());
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn start(session: &Path, cfg: &Path) -> Daemon {
    Daemon::start(session, &["--config", cfg.to_str().unwrap(), "--start"])
}

/// Every file of the dataset and the fields, by relative path.
fn outputs(session: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in ["dataset", "fields"] {
        walk(&session.join(sub), &mut out);
    }
    let mut v: Vec<(PathBuf, Vec<u8>)> = out
        .into_iter()
        .filter(|p| !p.file_name().unwrap().to_string_lossy().ends_with(".lock"))
        .map(|p| {
            (
                p.strip_prefix(session).unwrap().to_path_buf(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// The same files, byte for byte (outputs are reproducible: no paths,
/// no timestamps, attributes in a fixed order).
fn assert_same_outputs(reference: &Path, other: &Path) {
    let a = outputs(reference);
    let b = outputs(other);
    let names = |v: &[(PathBuf, Vec<u8>)]| v.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>();
    assert_eq!(names(&a), names(&b), "different files");
    assert!(a
        .iter()
        .any(|(p, _)| p.extension().is_some_and(|e| e == "rf")));
    for ((path, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{} differs", path.display());
    }
}

/// kill -9 targets spread over the capture (journal lines reached), from a
/// fixed seed.
fn kill_points(total: usize, n: usize, mut seed: u64) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n)
        .map(|_| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            1 + ((seed >> 33) as usize % (total - 1))
        })
        .collect();
    v.sort();
    v
}

fn campaign(daemon_kills: usize, worker_kills: usize) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path());
    let t0 = Instant::now();

    let reference = tmp.path().join("reference");
    let d = start(&reference, &cfg);
    run_to_the_end(&d);
    d.terminate();
    let total = journal_lines(&reference);

    let session = tmp.path().join("campaign");
    let mut kills = 0;
    for target in kill_points(total, daemon_kills, 0x5eed) {
        let mut d = start(&session, &cfg);
        loop {
            if journal_lines(&session) >= target {
                let pid = d.child.id() as i32;
                kill9(pid);
                let _ = d.child.wait();
                kills += 1;
                break;
            }
            let s = operate(&d);
            if s.engine.state == rigd::RunState::Finished {
                break;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        drop(d);
    }
    assert!(
        kills * 2 >= daemon_kills,
        "only {kills} of {daemon_kills} kills landed"
    );

    // The capture goes on; each side's workers are killed in mid-work.
    let d = start(&session, &cfg);
    let mut worker_kills_done = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while worker_kills_done < worker_kills {
        let s = operate(&d);
        if s.workers.iter().any(|w| w.stage == WorkerStage::Running) {
            // Let it get into its work, then kill it.
            std::thread::sleep(Duration::from_millis(20 + 15 * worker_kills_done as u64));
            for pid in children(d.child.id()) {
                kill9(pid);
                worker_kills_done += 1;
            }
        }
        if s.all_done() && s.workers.iter().all(|w| w.stage == WorkerStage::Done) {
            break;
        }
        assert!(Instant::now() < deadline, "{}", s.report());
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(worker_kills_done >= 1, "no worker was killed");
    let s = run_to_the_end(&d);
    assert_eq!(s.engine.state, rigd::RunState::Finished);
    assert_eq!(s.engine.sides_captured, vec![Side::Left, Side::Back]);
    d.terminate();

    assert_same_outputs(&reference, &session);
    eprintln!(
        "{kills} daemon kills, {worker_kills_done} worker kills, {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn kills_of_the_daemon_and_its_workers_leave_the_outputs_of_an_uninterrupted_run() {
    campaign(12, 3);
}

#[test]
#[ignore = "long: FAULT_CAMPAIGN_KILLS=N (default 40) daemon kills"]
fn a_long_kill_campaign() {
    let n = std::env::var("FAULT_CAMPAIGN_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    campaign(n, 6);
}
