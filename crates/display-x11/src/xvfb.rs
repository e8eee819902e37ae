//! Starting a private Xvfb server for tests and simulations.
//!
//! [`Xvfb::start`] runs `Xvfb -displayfd`, so the server picks a free
//! display number itself and reports it once it accepts connections; the
//! server stops when the [`Xvfb`] is dropped. [`test_display`] is what the
//! test suites call: it uses `$DISPLAY` when that server has an output of the
//! wanted size (CI runs the tests under `scripts/with-xvfb.sh`), and
//! otherwise starts one private server per size for the whole test process.
//! Tests that put windows on a shared server hold [`screen_lock`] so that
//! two full-screen windows never overlap.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;
use x11rb::connection::Connection;
use x11rb::rust_connection::RustConnection;

/// A failure to start Xvfb.
#[derive(Debug, thiserror::Error)]
pub enum XvfbError {
    /// The binary is not installed.
    #[error(
        "Xvfb is not installed (no `Xvfb` on PATH): install the `xvfb` package \
         (scripts/setup.sh does) or run the tests under scripts/with-xvfb.sh"
    )]
    NotInstalled,
    /// It could not be started or did not come up.
    #[error("Xvfb did not start: {0}")]
    Failed(String),
}

/// Screen size and depth of a server to start.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct XvfbOptions {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Depth in bits (24 for the pattern window).
    pub depth: u32,
}

impl Default for XvfbOptions {
    fn default() -> Self {
        XvfbOptions {
            width: 1024,
            height: 768,
            depth: 24,
        }
    }
}

/// A running Xvfb server, stopped on drop.
pub struct Xvfb {
    child: Child,
    display: String,
    log: PathBuf,
    // Held open so that a server started with `-terminate` outlives every
    // test's own connections and goes away with this process.
    _keepalive: RustConnection,
}

impl Xvfb {
    /// Starts a server with one screen of the given size.
    pub fn start(options: &XvfbOptions) -> Result<Xvfb, XvfbError> {
        let log = std::env::temp_dir().join(format!(
            "hemi-xvfb-{}-{}x{}.log",
            std::process::id(),
            options.width,
            options.height
        ));
        let log_file = std::fs::File::create(&log)
            .map_err(|e| XvfbError::Failed(format!("log file {}: {e}", log.display())))?;
        let mut child = Command::new("Xvfb")
            .args(["-displayfd", "1", "-screen", "0"])
            .arg(format!(
                "{}x{}x{}",
                options.width, options.height, options.depth
            ))
            .args(["-nolisten", "tcp", "-br", "-terminate"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log_file)
            .spawn()
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => XvfbError::NotInstalled,
                _ => XvfbError::Failed(e.to_string()),
            })?;
        let stdout = child.stdout.take().expect("stdout is piped");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let fail = |child: &mut Child, why: String| {
            let _ = child.kill();
            let _ = child.wait();
            let log_text = std::fs::read_to_string(&log).unwrap_or_default();
            XvfbError::Failed(format!("{why}; server log: {}", log_text.trim()))
        };
        let number = match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(line) if line.trim().parse::<u32>().is_ok() => line.trim().to_string(),
            Ok(line) => return Err(fail(&mut child, format!("it reported `{}`", line.trim()))),
            Err(_) => return Err(fail(&mut child, "no display number within 20 s".into())),
        };
        let display = format!(":{number}");
        let keepalive = match x11rb::connect(Some(&display)) {
            Ok((conn, _)) => conn,
            Err(e) => {
                return Err(fail(
                    &mut child,
                    format!("cannot connect to {display}: {e}"),
                ))
            }
        };
        let started_on = display.clone();
        tracing::debug!("Xvfb started on {started_on}");
        Ok(Xvfb {
            child,
            display,
            log,
            _keepalive: keepalive,
        })
    }

    /// The display name (`:12`).
    pub fn display(&self) -> &str {
        &self.display
    }

    /// The server's log file.
    pub fn log_path(&self) -> &std::path::Path {
        &self.log
    }
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.log);
    }
}

static SERVERS: Mutex<Vec<(XvfbOptions, Xvfb)>> = Mutex::new(Vec::new());
static SCREEN: Mutex<()> = Mutex::new(());

/// Whether `display` is reachable and its first output is `width x height`.
pub fn display_has_output(display: &str, width: u32, height: u32) -> bool {
    let Ok((conn, screen_num)) = x11rb::connect(Some(display)) else {
        return false;
    };
    let screen = conn.setup().roots[screen_num].clone();
    crate::output::list_outputs(&conn, &screen)
        .first()
        .is_some_and(|o| (o.width, o.height) == (width, height))
}

/// A display for tests with a `width x height` depth-24 output: `$DISPLAY`
/// if it fits, else a private Xvfb shared by the whole test process.
pub fn test_display(width: u32, height: u32) -> Result<String, XvfbError> {
    if let Ok(display) = std::env::var("DISPLAY") {
        if !display.is_empty() && display_has_output(&display, width, height) {
            return Ok(display);
        }
    }
    let options = XvfbOptions {
        width,
        height,
        depth: 24,
    };
    let mut servers = SERVERS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, server)) = servers.iter().find(|(o, _)| *o == options) {
        return Ok(server.display().to_string());
    }
    let server = Xvfb::start(&options)?;
    let display = server.display().to_string();
    servers.push((options, server));
    Ok(display)
}

/// Serialises tests that put windows on a shared server.
pub fn screen_lock() -> MutexGuard<'static, ()> {
    SCREEN.lock().unwrap_or_else(|e| e.into_inner())
}
