//! The daemon's web pages: the live dashboard of a running capture
//! ([`dashboard`]) and the relighting viewer of a finished session
//! ([`viewer`]), both served over HTTP by axum on loopback; the dashboard
//! also on a Unix socket ([`local`]).
//!
//! Who may do what is decided here, once ([`access`]): the server binds
//! 127.0.0.1 unless [`WebOptions::allow_remote`] is set; requests from a
//! non-loopback peer are refused unless it is, and then need the token for
//! every page. Control actions (start, pause, resume, abort, confirm a
//! side) always need the token, which `rigd` writes to a file only its
//! user can read (the counterpart of the control socket's peer check).
//! The dashboard sends control actions through the same channel as the
//! control socket, so the engine accepts or refuses them exactly as it
//! does for `rigctl`.
//!
//! Pages are rendered on the server and are useful without JavaScript; with
//! it, the dashboard follows the run through server-sent events and the
//! viewer sends one relight request at a time, dropping the stale ones.

pub mod access;
pub mod dashboard;
pub mod local;
pub mod pictures;
pub mod viewer;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

pub use access::Token;

/// Where the dashboard listens: a TCP address, or a Unix socket
/// (`unix:PATH`) whose peers the kernel names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WebAddress {
    /// An IP address and port (port 0 picks a free one).
    Tcp(SocketAddr),
    /// A Unix socket's path.
    Unix(PathBuf),
}

impl std::str::FromStr for WebAddress {
    type Err = WebError;

    /// `127.0.0.1:8080`, `[::1]:0` or `unix:/run/rigd/web.sock`.
    fn from_str(text: &str) -> Result<WebAddress, WebError> {
        if let Some(path) = text.strip_prefix("unix:") {
            if path.is_empty() {
                return Err(WebError::Refused(
                    "web address unix: needs a path, e.g. unix:/run/rigd/web.sock".into(),
                ));
            }
            return Ok(WebAddress::Unix(PathBuf::from(path)));
        }
        text.parse().map(WebAddress::Tcp).map_err(|_| {
            WebError::Refused(format!(
                "web address {text:?} is neither IP:PORT (127.0.0.1:8080) nor unix:PATH"
            ))
        })
    }
}

/// Where and how the web server listens.
#[derive(Clone, Debug)]
pub struct WebOptions {
    /// The address to bind (default 127.0.0.1, port 0 picks a free one),
    /// or a Unix socket.
    pub addr: WebAddress,
    /// Whether a non-loopback address may be bound and non-loopback peers
    /// served (every request then needs the token).
    pub allow_remote: bool,
    /// The token control actions (and remote peers) must present.
    pub token: Token,
}

/// Errors of the web server's set-up.
#[derive(Debug, thiserror::Error)]
pub enum WebError {
    /// A non-loopback address without the explicit setting.
    #[error("web address {addr} is not loopback; pass --web-allow-remote to serve other hosts (every request then needs the token)")]
    RemoteNotAllowed {
        /// The address asked for.
        addr: SocketAddr,
    },
    /// The address could not be bound.
    #[error("web address {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: SocketAddr,
        /// What went wrong.
        source: std::io::Error,
    },
    /// A server already answers on the dashboard's Unix socket.
    #[error(
        "web socket {path} is in use by a running server; stop it first or pick another unix:PATH"
    )]
    SocketInUse {
        /// The socket's path.
        path: PathBuf,
    },
    /// A file of the web server (token, URL, socket) could not be written.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The viewer has nothing to show.
    #[error("{0}")]
    Viewer(String),
    /// The operator's input (a token, an upload) is refused; the reason is
    /// what the page shows.
    #[error("{0}")]
    Refused(String),
    /// A session file (photograph, merged image, field) cannot be read or
    /// shown; the message names it.
    #[error("{0}")]
    Unreadable(String),
    /// A picture cannot be relit or encoded.
    #[error("{0}")]
    Picture(String),
}

impl From<WebError> for String {
    /// The message, for callers that report errors as text (the demo).
    fn from(e: WebError) -> String {
        e.to_string()
    }
}

/// Binds a TCP address, refusing a non-loopback one unless allowed.
pub async fn bind(
    addr: SocketAddr,
    allow_remote: bool,
) -> Result<tokio::net::TcpListener, WebError> {
    if !addr.ip().is_loopback() && !allow_remote {
        return Err(WebError::RemoteNotAllowed { addr });
    }
    tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| WebError::Bind { addr, source })
}

/// Writes `text` to `path` readable by this user alone (the token's file).
pub fn write_private(path: &Path, text: &str) -> Result<(), WebError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let err = |source| WebError::File {
        path: path.to_path_buf(),
        source,
    };
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(err)?;
    f.write_all(text.as_bytes()).map_err(err)?;
    Ok(())
}

/// The URL an operator opens, with the token for control actions.
pub fn url(local: SocketAddr, token: &Token) -> String {
    format!("http://{local}/?token={}", token.as_str())
}

/// The URL of a dashboard on a Unix socket, with the token: the
/// `http+unix` form (the socket's path percent-encoded as the host) that
/// clients of Unix-socket HTTP read; `curl --unix-socket PATH
/// http://localhost/?token=...` reaches the same page.
pub fn unix_url(path: &Path, token: &Token) -> String {
    let host = dashboard::url_encode(&path.display().to_string());
    format!("http+unix://{host}/?token={}", token.as_str())
}

/// Escapes text for HTML element content and attribute values.
pub fn esc(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// The pages' shared style sheet.
pub const STYLE: &str = r#"
body { font-family: sans-serif; margin: 1em 2em; background: #fafafa; color: #222; }
h1 { font-size: 1.4em; margin: 0.2em 0; }
h2 { font-size: 1.1em; margin: 1em 0 0.3em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; }
td, th { padding: 2px 10px 2px 0; text-align: left; vertical-align: top; }
.state { font-size: 1.6em; font-weight: bold; }
.action { font-size: 2.2em; font-weight: bold; background: #ffe9a8; border: 3px solid #c90; padding: 0.4em; margin: 0.5em 0; }
.action button { font-size: 0.8em; padding: 0.2em 1em; }
.bar { width: 30em; height: 1em; background: #ddd; display: inline-block; }
.bar > span { display: block; height: 100%; background: #4a4; }
.msg { padding: 0.3em; background: #def; }
.error { padding: 0.3em; background: #fdd; color: #800; }
pre.log { font-size: 0.8em; background: #fff; border: 1px solid #ddd; padding: 0.4em; max-height: 20em; overflow: auto; }
img.pic { image-rendering: pixelated; border: 1px solid #999; }
form.inline { display: inline; }
"#;
