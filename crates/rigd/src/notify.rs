//! systemd readiness and watchdog notifications (`sd_notify`).
//!
//! With `Type=notify` systemd passes a datagram socket in `NOTIFY_SOCKET`
//! (a path, or an abstract name starting with `@`) and, with `WatchdogSec=`,
//! the interval in `WATCHDOG_USEC`. The daemon sends `READY=1` once the
//! control socket is up, `WATCHDOG=1` at half the interval while its event
//! loop is alive, `STATUS=...` with a one-line progress summary, and
//! `STOPPING=1` on shutdown. Outside systemd every call is a no-op.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::Duration;

/// Where notifications go.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Target {
    Path(PathBuf),
    Abstract(Vec<u8>),
}

/// A handle on systemd's notification socket, or nothing outside systemd.
#[derive(Debug)]
pub struct Notifier {
    target: Option<Target>,
    socket: Option<UnixDatagram>,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// Reads `NOTIFY_SOCKET` and `WATCHDOG_USEC` (honouring `WATCHDOG_PID`).
    pub fn from_env() -> Notifier {
        let target = std::env::var_os("NOTIFY_SOCKET").and_then(|s| {
            let s = s.to_string_lossy().into_owned();
            if let Some(name) = s.strip_prefix('@') {
                Some(Target::Abstract(name.as_bytes().to_vec()))
            } else if s.starts_with('/') {
                Some(Target::Path(PathBuf::from(s)))
            } else {
                None
            }
        });
        let pid_matches = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|p| p == std::process::id());
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|u| u.parse::<u64>().ok())
            .filter(|&u| u > 0 && pid_matches)
            .map(Duration::from_micros);
        Notifier::with_target(target, watchdog)
    }

    /// Sends to the datagram socket bound at `path`, with an optional
    /// watchdog interval (for tests and for callers that know better).
    pub fn to_path(path: impl Into<PathBuf>, watchdog: Option<Duration>) -> Notifier {
        Notifier::with_target(Some(Target::Path(path.into())), watchdog)
    }

    /// A notifier that sends nothing.
    pub fn disabled() -> Notifier {
        Notifier::with_target(None, None)
    }

    fn with_target(target: Option<Target>, watchdog: Option<Duration>) -> Notifier {
        let socket = target.as_ref().and_then(|_| UnixDatagram::unbound().ok());
        Notifier {
            target,
            socket,
            watchdog,
        }
    }

    /// Whether notifications go anywhere.
    pub fn enabled(&self) -> bool {
        self.socket.is_some()
    }

    /// How often to send `WATCHDOG=1`: half of systemd's interval.
    pub fn watchdog_period(&self) -> Option<Duration> {
        self.watchdog.map(|w| w / 2)
    }

    /// Sends one raw notification (`KEY=VALUE` lines). Failures are returned
    /// but the daemon only logs them: a missed ping is systemd's to judge.
    pub fn send(&self, message: &str) -> std::io::Result<()> {
        let (Some(socket), Some(target)) = (&self.socket, &self.target) else {
            return Ok(());
        };
        match target {
            Target::Path(p) => socket.send_to(message.as_bytes(), p).map(|_| ()),
            Target::Abstract(name) => {
                use std::os::linux::net::SocketAddrExt;
                let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
                socket.send_to_addr(message.as_bytes(), &addr).map(|_| ())
            }
        }
    }

    /// `READY=1` with a status line.
    pub fn ready(&self, status: &str) -> std::io::Result<()> {
        self.send(&format!("READY=1\nSTATUS={}", one_line(status)))
    }

    /// `WATCHDOG=1`.
    pub fn watchdog(&self) -> std::io::Result<()> {
        self.send("WATCHDOG=1")
    }

    /// `STATUS=...`.
    pub fn status(&self, status: &str) -> std::io::Result<()> {
        self.send(&format!("STATUS={}", one_line(status)))
    }

    /// `STOPPING=1` with a status line.
    pub fn stopping(&self, status: &str) -> std::io::Result<()> {
        self.send(&format!("STOPPING=1\nSTATUS={}", one_line(status)))
    }
}

/// A status value must not contain newlines (each line is a new key).
fn one_line(s: &str) -> String {
    s.replace(['\n', '\r'], " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_reach_the_socket_in_sd_notify_format() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let listener = UnixDatagram::bind(&path).unwrap();
        listener
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        let n = Notifier::to_path(&path, Some(Duration::from_secs(30)));
        assert!(n.enabled());
        assert_eq!(n.watchdog_period(), Some(Duration::from_secs(15)));
        let mut buf = [0u8; 256];

        n.ready("capturing\nside back").unwrap();
        let len = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1\nSTATUS=capturing side back");

        n.watchdog().unwrap();
        let len = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"WATCHDOG=1");

        n.stopping("bye").unwrap();
        let len = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"STOPPING=1\nSTATUS=bye");
    }

    #[test]
    fn disabled_notifier_sends_nothing_and_succeeds() {
        let n = Notifier::disabled();
        assert!(!n.enabled());
        assert!(n.ready("x").is_ok());
        assert_eq!(n.watchdog_period(), None);
    }
}
