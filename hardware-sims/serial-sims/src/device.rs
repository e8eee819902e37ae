//! The simulator thread: a line device served on a pseudo-terminal, with
//! faults on demand (lost commands, an unplug and replug).

use crate::pty::Pty;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What a simulated device does with the lines it receives.
pub trait LineDevice: Send + 'static {
    /// Answers one command line (without its newline); `None` sends nothing.
    fn handle(&mut self, line: &str) -> Option<String>;
    /// A line to send unasked (streaming) if one is due now.
    fn unsolicited(&mut self, now: Instant) -> Option<String> {
        let _ = now;
        None
    }
}

#[derive(Default)]
struct Control {
    drop_next: u32,
    replug: bool,
    path: PathBuf,
    commands: u64,
}

/// A running simulator; stops when dropped.
pub struct SimHandle {
    stop: Arc<AtomicBool>,
    control: Arc<Mutex<Control>>,
    link: Option<PathBuf>,
    thread: Option<JoinHandle<()>>,
}

fn point_link(link: &Path, target: &Path) -> std::io::Result<()> {
    let tmp = link.with_extension("new-link");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}

impl SimHandle {
    /// Serves `device` on a new pseudo-terminal. With `link`, a symbolic
    /// link at that path always points at the current slave (as udev keeps
    /// `/dev/serial/by-id/...` for a real adapter).
    pub fn spawn(
        name: &'static str,
        mut device: impl LineDevice,
        link: Option<PathBuf>,
    ) -> std::io::Result<SimHandle> {
        let mut pty = Pty::open()?;
        if let Some(l) = &link {
            point_link(l, pty.path())?;
        }
        let control = Arc::new(Mutex::new(Control {
            path: pty.path().to_path_buf(),
            ..Control::default()
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (stop2, control2, link2) = (stop.clone(), control.clone(), link.clone());
        let thread = std::thread::Builder::new()
            .name(format!("{name}-sim"))
            .spawn(move || {
                let mut pending = Vec::new();
                while !stop2.load(Ordering::SeqCst) {
                    let replug = std::mem::take(
                        &mut control2.lock().unwrap_or_else(|e| e.into_inner()).replug,
                    );
                    if replug {
                        // The old pair goes away: the host sees its port fail.
                        drop(std::mem::replace(
                            &mut pty,
                            match Pty::open() {
                                Ok(p) => p,
                                Err(e) => {
                                    tracing::error!("{name} simulator: cannot reopen a pty: {e}");
                                    return;
                                }
                            },
                        ));
                        pending.clear();
                        if let Some(l) = &link2 {
                            if let Err(e) = point_link(l, pty.path()) {
                                tracing::error!("{name} simulator: link {}: {e}", l.display());
                            }
                        }
                        control2.lock().unwrap_or_else(|e| e.into_inner()).path =
                            pty.path().to_path_buf();
                        tracing::info!("{name} simulator replugged at {}", pty.path().display());
                    }
                    match pty.read(Duration::from_millis(1)) {
                        Ok(bytes) => pending.extend_from_slice(&bytes),
                        Err(e) => {
                            // No host has the slave open yet, or it just closed it.
                            tracing::trace!("{name} simulator read: {e}");
                            std::thread::sleep(Duration::from_millis(2));
                        }
                    }
                    while let Some(nl) = pending.iter().position(|&b| b == b'\n') {
                        let raw: Vec<u8> = pending.drain(..=nl).collect();
                        let line = String::from_utf8_lossy(&raw).trim().to_string();
                        if line.is_empty() {
                            continue;
                        }
                        let dropped = {
                            let mut c = control2.lock().unwrap_or_else(|e| e.into_inner());
                            c.commands += 1;
                            if c.drop_next > 0 {
                                c.drop_next -= 1;
                                true
                            } else {
                                false
                            }
                        };
                        if dropped {
                            tracing::debug!("{name} simulator drops `{line}`");
                            continue;
                        }
                        if let Some(reply) = device.handle(&line) {
                            if let Err(e) = pty.write_line(&reply) {
                                tracing::debug!("{name} simulator write: {e}");
                            }
                        }
                    }
                    if let Some(line) = device.unsolicited(Instant::now()) {
                        let _ = pty.write_line(&line);
                    }
                }
            })?;
        Ok(SimHandle {
            stop,
            control,
            link,
            thread: Some(thread),
        })
    }

    /// The path the host should open: the link if there is one, else the
    /// current slave.
    pub fn path(&self) -> PathBuf {
        match &self.link {
            Some(l) => l.clone(),
            None => self
                .control
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .path
                .clone(),
        }
    }

    /// The current slave device.
    pub fn slave_path(&self) -> PathBuf {
        self.control
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .path
            .clone()
    }

    /// Ignores the next `n` commands (a flaky line).
    pub fn drop_next_commands(&self, n: u32) {
        self.control
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .drop_next += n;
    }

    /// Unplugs the device and plugs it back in on a new pseudo-terminal.
    pub fn replug(&self) {
        self.control
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .replug = true;
    }

    /// Command lines received so far.
    pub fn commands_received(&self) -> u64 {
        self.control
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .commands
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(l) = &self.link {
            let _ = std::fs::remove_file(l);
        }
    }
}
