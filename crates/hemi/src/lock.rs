//! One owner per directory: an advisory lock that says who holds it.
//!
//! A session directory has one capture engine at a time, a dataset one
//! merge, a field file one fit. [`DirLock::acquire`] takes an exclusive
//! `flock(2)` on a lock file inside the directory before anything else
//! there is opened, and writes the holder's process id and command line
//! into it, so that a refusal can name who holds it. The kernel drops the
//! lock when its holder exits, however it exits (kill -9 included): a
//! stale lock file never blocks anyone. Descriptors are close-on-exec, so
//! child processes (workers) do not inherit the lock.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error(
        "{what} {dir} is in use by {holder}: stop that process first, or use another directory"
    )]
    Held {
        /// What the directory is (`session`, `dataset`, `field`).
        what: &'static str,
        /// The directory.
        dir: PathBuf,
        /// Who holds it, as well as can be told (`PID 1234: rigd run ...`).
        holder: String,
    },
    /// The lock file could not be opened or written.
    #[error("cannot lock {path}: {source}")]
    Io {
        /// The lock file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// An exclusive lock on a directory, held until dropped.
#[derive(Debug)]
pub struct DirLock {
    file: File,
    path: PathBuf,
}

impl DirLock {
    /// Takes the lock file `name` in `dir` (created with `dir` if missing)
    /// for `what`, or fails at once naming the holder.
    pub fn acquire(dir: &Path, name: &str, what: &'static str) -> Result<DirLock, LockError> {
        DirLock::acquire_waiting(dir, name, what, Duration::ZERO)
    }

    /// Like [`DirLock::acquire`], waiting up to `wait` for the holder to
    /// let go (two merges of one dataset queue instead of failing).
    pub fn acquire_waiting(
        dir: &Path,
        name: &str,
        what: &'static str,
        wait: Duration,
    ) -> Result<DirLock, LockError> {
        let path = dir.join(name);
        let io = |source| LockError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        let deadline = Instant::now() + wait;
        loop {
            // SAFETY: flock on a descriptor this function owns.
            let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            if rc == 0 {
                break;
            }
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(io(err));
            }
            if Instant::now() >= deadline {
                return Err(LockError::Held {
                    what,
                    dir: dir.to_path_buf(),
                    holder: describe_holder(&mut file),
                });
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let me = format!(
            "{}\n{}\n",
            std::process::id(),
            command_line(std::process::id()).unwrap_or_default()
        );
        file.set_len(0).map_err(io)?;
        file.rewind().map_err(io)?;
        file.write_all(me.as_bytes()).map_err(io)?;
        Ok(DirLock { file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // The holder's line would name a process that no longer holds it.
        let _ = self.file.set_len(0);
    }
}

/// `PID 1234: rigd run --session ...` from the lock file, checked against
/// the running process where it still exists.
fn describe_holder(file: &mut File) -> String {
    let mut text = String::new();
    let _ = file.rewind();
    // The holder writes a line or two; more is not a holder's record.
    let _ = file.take(64 * 1024).read_to_string(&mut text);
    let mut lines = text.lines();
    let pid: Option<u32> = lines.next().and_then(|l| l.trim().parse().ok());
    let recorded = lines.next().unwrap_or("").trim().to_string();
    match pid {
        Some(pid) => {
            let cmd = command_line(pid).unwrap_or(recorded);
            if cmd.is_empty() {
                format!("PID {pid}")
            } else {
                format!("PID {pid} ({cmd})")
            }
        }
        None => "another process (it has not written its name yet)".into(),
    }
}

/// A process's command line, arguments joined by spaces (`None` when the
/// process is gone or cannot be looked into).
pub fn command_line(pid: u32) -> Option<String> {
    let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let args: Vec<String> = raw
        .split(|&b| b == 0)
        .filter(|a| !a.is_empty())
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    Some(args.join(" "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_naming_the_first() {
        let dir = tempfile::tempdir().unwrap();
        let first = DirLock::acquire(dir.path(), "session.lock", "session").unwrap();
        // flock locks belong to the open file description: a second open in
        // the same process conflicts like another process would.
        let err = DirLock::acquire(dir.path(), "session.lock", "session").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains(&format!("PID {}", std::process::id())),
            "{text}"
        );
        assert!(text.contains("is in use by"), "{text}");
        assert!(text.contains(&dir.path().display().to_string()), "{text}");
        drop(first);
        DirLock::acquire(dir.path(), "session.lock", "session").unwrap();
    }

    #[test]
    fn a_waiting_holder_gets_the_lock_when_it_is_let_go() {
        let dir = tempfile::tempdir().unwrap();
        let first = DirLock::acquire(dir.path(), "x.lock", "dataset").unwrap();
        let d = dir.path().to_path_buf();
        let t = std::thread::spawn(move || {
            DirLock::acquire_waiting(&d, "x.lock", "dataset", Duration::from_secs(10)).is_ok()
        });
        std::thread::sleep(Duration::from_millis(150));
        drop(first);
        assert!(t.join().unwrap());
        let started = Instant::now();
        let _held = DirLock::acquire(dir.path(), "x.lock", "dataset").unwrap();
        let err =
            DirLock::acquire_waiting(dir.path(), "x.lock", "dataset", Duration::from_millis(200))
                .unwrap_err();
        assert!(matches!(err, LockError::Held { .. }));
        assert!(started.elapsed() >= Duration::from_millis(200));
    }
}
