//! The control socket: a Unix stream socket with restricted permissions
//! that checks each peer's credentials, and the blocking client `rigctl`
//! uses.
//!
//! Two locks guard it. The socket file is created with mode 0600 (or 0660
//! with a control group), so the kernel refuses other users at `connect`.
//! Then every accepted connection's peer credentials (`SO_PEERCRED`) are
//! checked against the [`AccessPolicy`], so a socket whose mode was widened
//! by mistake still refuses them, with a message saying why.

use crate::protocol::{parse_request, Request, Response, MAX_REQUEST_BYTES};
use nix::unistd::{Gid, Uid};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt};
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::{mpsc, oneshot};

/// Errors of the control socket, server or client side.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The socket could not be created or its mode set.
    #[error("control socket {path}: {source}")]
    Socket {
        /// The socket's path.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// Another daemon already answers on the socket.
    #[error(
        "control socket {path} is in use by a running rigd; stop it first or pick another --socket"
    )]
    InUse {
        /// The socket's path.
        path: PathBuf,
    },
    /// The client could not reach the daemon.
    #[error("cannot connect to rigd at {path}: {source} (is the daemon running, and may this user use it?)")]
    Connect {
        /// The socket's path.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The connection broke or the answer was not a response.
    #[error("talking to rigd at {path}: {reason}")]
    Protocol {
        /// The socket's path.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// Who may use the socket besides root and the daemon's own user.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct AccessPolicy {
    /// Members of this group (primary or supplementary) are let in; the
    /// socket file is then made 0660 and given to the group.
    pub group: Option<Gid>,
}

impl AccessPolicy {
    /// Whether a peer with these credentials may send requests.
    pub fn allows(&self, uid: u32, gid: u32) -> bool {
        let me = Uid::effective().as_raw();
        if uid == 0 || uid == me {
            return true;
        }
        let Some(group) = self.group else {
            return false;
        };
        if gid == group.as_raw() {
            return true;
        }
        // SO_PEERCRED carries only the primary group; look up the rest.
        let Ok(Some(user)) = nix::unistd::User::from_uid(Uid::from_raw(uid)) else {
            return false;
        };
        let Ok(name) = std::ffi::CString::new(user.name) else {
            return false;
        };
        nix::unistd::getgrouplist(&name, Gid::from_raw(gid))
            .map(|groups| groups.contains(&group))
            .unwrap_or(false)
    }

    /// The socket file's mode under this policy.
    pub fn mode(&self) -> u32 {
        if self.group.is_some() {
            0o660
        } else {
            0o600
        }
    }
}

/// One request waiting for the daemon's answer.
pub type Envelope = (Request, oneshot::Sender<Response>);

/// Binds the control socket at `path` with the policy's mode, replacing a
/// stale file but refusing when a daemon still answers there.
pub fn bind(path: &Path, policy: &AccessPolicy) -> Result<UnixListener, ControlError> {
    bind_socket(path, policy).map_err(|e| match e {
        SocketBindError::InUse => ControlError::InUse {
            path: path.to_path_buf(),
        },
        SocketBindError::Io(source) => ControlError::Socket {
            path: path.to_path_buf(),
            source,
        },
    })
}

/// Why a Unix socket of the daemon (control or web) could not be bound.
#[derive(Debug)]
pub enum SocketBindError {
    /// A live server answers at the path.
    InUse,
    /// Creating the socket, or setting its group or mode, failed.
    Io(std::io::Error),
}

/// Binds a Unix socket at `path` with the policy's mode and group,
/// replacing a stale file but refusing when a server still answers there.
pub fn bind_socket(path: &Path, policy: &AccessPolicy) -> Result<UnixListener, SocketBindError> {
    let io = SocketBindError::Io;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    if path.exists() {
        if std::os::unix::net::UnixStream::connect(path).is_ok() {
            return Err(SocketBindError::InUse);
        }
        std::fs::remove_file(path).map_err(io)?;
    }
    // Create the socket without group or other access so no one can connect
    // between bind and chmod; the umask is restored at once.
    let old = nix::sys::stat::umask(nix::sys::stat::Mode::from_bits_truncate(0o177));
    let listener = UnixListener::bind(path);
    nix::sys::stat::umask(old);
    let listener = listener.map_err(io)?;
    if let Some(group) = policy.group {
        nix::unistd::chown(path, None, Some(group))
            .map_err(|e| io(std::io::Error::from_raw_os_error(e as i32)))?;
    }
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(policy.mode())).map_err(io)?;
    Ok(listener)
}

/// Accepts connections forever, checking each peer and forwarding its
/// requests to the daemon through `requests`.
pub async fn serve(listener: UnixListener, policy: AccessPolicy, requests: mpsc::Sender<Envelope>) {
    loop {
        let (stream, _) = match listener.accept().await {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!("control socket accept failed: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let policy = policy.clone();
        let requests = requests.clone();
        tokio::spawn(async move {
            if let Err(e) = handle_connection(stream, policy, requests).await {
                tracing::debug!("control connection ended: {e}");
            }
        });
    }
}

async fn handle_connection(
    mut stream: UnixStream,
    policy: AccessPolicy,
    requests: mpsc::Sender<Envelope>,
) -> std::io::Result<()> {
    let cred = stream.peer_cred()?;
    let (uid, gid) = (cred.uid(), cred.gid());
    if !policy.allows(uid, gid) {
        tracing::warn!(uid, gid, pid = ?cred.pid(), "control connection refused: user not allowed");
        let resp = Response::refused(format!(
            "permission denied: uid {uid} may not control this rigd (only root, uid {}{})",
            Uid::effective(),
            policy
                .group
                .map(|g| format!(" and members of group {g}"))
                .unwrap_or_default()
        ));
        write_response(&mut stream, &resp).await?;
        return stream.shutdown().await;
    }
    let (read, mut write) = stream.split();
    let mut reader = tokio::io::BufReader::new(read);
    let mut bytes = Vec::new();
    loop {
        bytes.clear();
        // Bytes, not a String: a request that is not UTF-8 gets an answer
        // saying so instead of a dropped connection.
        let n = (&mut reader)
            .take(MAX_REQUEST_BYTES as u64 + 1)
            .read_until(b'\n', &mut bytes)
            .await?;
        if n == 0 {
            return Ok(());
        }
        if n > MAX_REQUEST_BYTES {
            let resp = Response::refused(format!("request longer than {MAX_REQUEST_BYTES} bytes"));
            write_response(&mut write, &resp).await?;
            return Ok(());
        }
        let line = match std::str::from_utf8(&bytes) {
            Ok(l) => l,
            Err(e) => {
                let resp = Response::refused(format!(
                    "request is not UTF-8 text (invalid byte at offset {}): send one JSON object per line",
                    e.valid_up_to()
                ));
                write_response(&mut write, &resp).await?;
                continue;
            }
        };
        if line.trim().is_empty() {
            continue;
        }
        let resp = match parse_request(line) {
            Err(e) => Response::refused(e.to_string()),
            Ok(req) => {
                tracing::debug!(uid, request = req.name(), "control request");
                let (tx, rx) = oneshot::channel();
                if requests.send((req, tx)).await.is_err() {
                    Response::refused("the daemon is shutting down")
                } else {
                    rx.await
                        .unwrap_or_else(|_| Response::refused("the daemon is shutting down"))
                }
            }
        };
        write_response(&mut write, &resp).await?;
    }
}

async fn write_response(
    w: &mut (impl tokio::io::AsyncWrite + Unpin),
    resp: &Response,
) -> std::io::Result<()> {
    let mut text = serde_json::to_string(resp).map_err(std::io::Error::other)?;
    text.push('\n');
    w.write_all(text.as_bytes()).await?;
    w.flush().await
}

/// A blocking connection to the daemon, for `rigctl`, tests and the demo.
pub struct Client {
    path: PathBuf,
    reader: BufReader<std::os::unix::net::UnixStream>,
    writer: std::os::unix::net::UnixStream,
}

impl Client {
    /// Connects to the socket at `path`.
    pub fn connect(path: &Path) -> Result<Client, ControlError> {
        let connect_err = |source| ControlError::Connect {
            path: path.to_path_buf(),
            source,
        };
        let stream = std::os::unix::net::UnixStream::connect(path).map_err(connect_err)?;
        // Confirm-side takes a test photograph; allow it time but never hang.
        stream
            .set_read_timeout(Some(Duration::from_secs(120)))
            .map_err(connect_err)?;
        let writer = stream.try_clone().map_err(connect_err)?;
        Ok(Client {
            path: path.to_path_buf(),
            reader: BufReader::new(stream),
            writer,
        })
    }

    /// Sends one request and reads its response.
    pub fn request(&mut self, req: &Request) -> Result<Response, ControlError> {
        let proto = |reason: String| ControlError::Protocol {
            path: self.path.clone(),
            reason,
        };
        let mut text = serde_json::to_string(req).map_err(|e| proto(e.to_string()))?;
        text.push('\n');
        // A refused peer gets its answer and a closed socket before it even
        // writes; read that answer rather than reporting a broken pipe.
        let write_result = self.writer.write_all(text.as_bytes());
        let mut line = String::new();
        let n = self
            .reader
            .read_line(&mut line)
            .map_err(|e| proto(e.to_string()))?;
        if n == 0 {
            return Err(proto(match write_result {
                Err(e) => format!("connection closed: {e}"),
                Ok(()) => "connection closed without an answer".into(),
            }));
        }
        serde_json::from_str(&line).map_err(|e| proto(format!("bad response {line:?}: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policy_lets_in_root_and_self_only_by_default() {
        let p = AccessPolicy::default();
        assert!(p.allows(0, 0));
        assert!(p.allows(Uid::effective().as_raw(), 12345));
        if Uid::effective().as_raw() != 65534 {
            assert!(!p.allows(65534, 65534));
        }
        assert_eq!(p.mode(), 0o600);
        let g = AccessPolicy {
            group: Some(Gid::from_raw(4242)),
        };
        assert!(g.allows(65534, 4242));
        assert_eq!(g.mode(), 0o660);
    }

    /// Serves `listener` with a daemon that answers `got <request>`.
    fn serve_echo(listener: UnixListener) {
        let (tx, mut rx) = mpsc::channel::<Envelope>(4);
        tokio::spawn(serve(listener, AccessPolicy::default(), tx));
        tokio::spawn(async move {
            while let Some((req, reply)) = rx.recv().await {
                let _ = reply.send(Response::ok(format!("got {}", req.name())));
            }
        });
    }

    #[tokio::test]
    async fn socket_is_created_0600_and_answers_requests() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rigd.sock");
        let listener = bind(&path, &AccessPolicy::default()).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        // A second daemon on the same socket is refused.
        let err = bind(&path, &AccessPolicy::default()).unwrap_err();
        assert!(matches!(err, ControlError::InUse { .. }), "{err}");

        serve_echo(listener);
        let p = path.clone();
        let answers = tokio::task::spawn_blocking(move || {
            let mut c = Client::connect(&p).unwrap();
            let a = c.request(&Request::Pause).unwrap();
            let b = c.request(&Request::Logs { n: 3 }).unwrap();
            (a, b)
        })
        .await
        .unwrap();
        assert_eq!(answers.0.message.as_deref(), Some("got pause"));
        assert_eq!(answers.1.message.as_deref(), Some("got logs"));
    }

    #[tokio::test]
    async fn a_request_that_is_not_utf8_gets_an_answer_and_the_connection_stays() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rigd.sock");
        let listener = bind(&path, &AccessPolicy::default()).unwrap();
        serve_echo(listener);
        let p = path.clone();
        let (bad, good) = tokio::task::spawn_blocking(move || {
            use std::io::{BufRead, BufReader, Write};
            let mut s = std::os::unix::net::UnixStream::connect(&p).unwrap();
            s.write_all(b"{\"cmd\":\"st\xffatus\"}\n").unwrap();
            s.write_all(b"{\"cmd\":\"status\"}\n").unwrap();
            let mut r = BufReader::new(s);
            let (mut a, mut b) = (String::new(), String::new());
            r.read_line(&mut a).unwrap();
            r.read_line(&mut b).unwrap();
            (a, b)
        })
        .await
        .unwrap();
        let bad: Response = serde_json::from_str(&bad).unwrap();
        assert!(!bad.ok);
        assert!(bad.error.unwrap().contains("not UTF-8"));
        let good: Response = serde_json::from_str(&good).unwrap();
        assert!(good.ok, "{good:?}");
    }

    #[tokio::test]
    async fn a_stale_socket_file_is_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rigd.sock");
        drop(std::os::unix::net::UnixListener::bind(&path).unwrap());
        assert!(path.exists());
        bind(&path, &AccessPolicy::default()).unwrap();
    }
}
