//! A pseudo-terminal pair: the simulator answers on the master, the host
//! opens the slave's path as if it were a serial port.

use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::pty::openpty;
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
use std::os::fd::{AsFd, OwnedFd};
use std::path::PathBuf;
use std::time::Duration;

/// The simulator's end of a pseudo-terminal.
pub struct Pty {
    master: OwnedFd,
    // Kept open so the master never sees a hang-up while the host closes
    // and reopens the port (a reconnect).
    _slave: OwnedFd,
    path: PathBuf,
}

impl Pty {
    /// Opens a pair in raw mode (no echo, no line editing: a serial line).
    pub fn open() -> std::io::Result<Pty> {
        let pair = openpty(None, None).map_err(std::io::Error::from)?;
        let mut t = tcgetattr(&pair.slave).map_err(std::io::Error::from)?;
        cfmakeraw(&mut t);
        tcsetattr(&pair.slave, SetArg::TCSANOW, &t).map_err(std::io::Error::from)?;
        let path = nix::unistd::ttyname(pair.slave.as_fd()).map_err(std::io::Error::from)?;
        Ok(Pty {
            master: pair.master,
            _slave: pair.slave,
            path,
        })
    }

    /// The slave's device path (`/dev/pts/7`), for the host to open.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Reads what the host sent, waiting at most `timeout`; empty when
    /// nothing came.
    pub fn read(&self, timeout: Duration) -> std::io::Result<Vec<u8>> {
        let mut fds = [PollFd::new(self.master.as_fd(), PollFlags::POLLIN)];
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        let ready = poll(
            &mut fds,
            PollTimeout::try_from(ms).unwrap_or(PollTimeout::MAX),
        )
        .map_err(std::io::Error::from)?;
        if ready == 0 {
            return Ok(Vec::new());
        }
        let mut buf = [0u8; 512];
        match nix::unistd::read(std::os::fd::AsRawFd::as_raw_fd(&self.master), &mut buf) {
            Ok(n) => Ok(buf[..n].to_vec()),
            Err(nix::errno::Errno::EAGAIN) | Err(nix::errno::Errno::EINTR) => Ok(Vec::new()),
            Err(e) => Err(e.into()),
        }
    }

    /// Sends one line to the host.
    pub fn write_line(&self, line: &str) -> std::io::Result<()> {
        let mut bytes = line.as_bytes().to_vec();
        bytes.push(b'\n');
        let mut sent = 0;
        while sent < bytes.len() {
            sent += nix::unistd::write(self.master.as_fd(), &bytes[sent..])
                .map_err(std::io::Error::from)?;
        }
        Ok(())
    }
}
