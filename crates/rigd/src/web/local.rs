//! The dashboard on a Unix socket (`rigd run --web unix:PATH`): the kernel
//! names the peer (`SO_PEERCRED`), so a control action is let in by the
//! control socket's own rule ([`AccessPolicy::allows`]) or by the token,
//! while reading is open to anyone the socket file's mode lets connect.

use super::access::{presented_token, refusal_page, Refusal, Token, Want};
use super::WebError;
use crate::control::{bind_socket, AccessPolicy, SocketBindError};
use axum::extract::connect_info::Connected;
use axum::extract::{ConnectInfo, State};
use axum::http::{header, Request as HttpRequest, StatusCode};
use axum::middleware::Next;
use axum::response::Response as HttpResponse;
use axum::serve::IncomingStream;
use std::path::Path;
use std::sync::Arc;
use tokio::net::UnixListener;

/// The peer of a connection on the dashboard's socket, as the kernel
/// reports it (`None` when it does not).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LocalPeer {
    /// `(uid, gid)` of the connecting process.
    pub cred: Option<(u32, u32)>,
}

impl Connected<IncomingStream<'_, UnixListener>> for LocalPeer {
    fn connect_info(stream: IncomingStream<'_, UnixListener>) -> Self {
        let cred = stream.io().peer_cred().ok().map(|c| (c.uid(), c.gid()));
        LocalPeer { cred }
    }
}

/// The access rules of the dashboard's socket, for [`guard`].
#[derive(Clone, Debug)]
pub struct LocalGate {
    /// The token that lets any peer act.
    pub token: Token,
    /// The control socket's policy: the peers that act without the token.
    pub policy: AccessPolicy,
}

/// Marks a request whose peer may act without the token, so the page
/// carries the control buttons.
#[derive(Clone, Copy, Debug)]
pub struct PeerMayAct;

/// What a request on the socket presents besides its peer.
#[derive(Clone, Copy, Debug, Default)]
pub struct Presented<'a> {
    /// The `Host` header.
    pub host: Option<&'a str>,
    /// The `Origin` header (browsers send it with every form POST).
    pub origin: Option<&'a str>,
    /// The token, from the query or the `X-Rigd-Token` header.
    pub token: Option<&'a str>,
}

/// Decides a request on the dashboard's socket; `Ok(true)` when the peer's
/// credentials let it act without the token.
///
/// Reading is open. Acting needs the token, or a peer the control
/// socket's policy admits and, when the request comes from a browser
/// page, one of the dashboard's own pages: a socket forwarded to a TCP
/// port (`ssh -L`, socat) carries every browser's requests under the
/// forwarder's uid, so a foreign `Host` (DNS rebinding) is refused as on
/// TCP and a cross-site `Origin` may not borrow the forwarder's rights.
pub fn check_local(
    peer: LocalPeer,
    gate: &LocalGate,
    presented: Presented<'_>,
    want: Want,
) -> Result<bool, Refusal> {
    let refuse = |message: String| {
        Err(Refusal {
            status: StatusCode::FORBIDDEN,
            message,
        })
    };
    if let Some(host) = presented.host {
        if !super::access::host_is_loopback(host) {
            return refuse(format!(
                "refused: Host {host:?} is not a loopback name; this dashboard is on a Unix socket"
            ));
        }
    }
    let by_cred = peer
        .cred
        .is_some_and(|(uid, gid)| gate.policy.allows(uid, gid));
    let same_page = match (presented.origin, presented.host) {
        (None, _) => true,
        (Some(origin), Some(host)) => origin
            .split_once("://")
            .is_some_and(|(_, o)| o.eq_ignore_ascii_case(host)),
        (Some(_), None) => false,
    };
    if want == Want::Read || gate.token.matches(presented.token) {
        return Ok(by_cred);
    }
    match (by_cred, same_page, peer.cred) {
        (true, true, _) => Ok(true),
        (true, false, _) => refuse(format!(
            "refused: a control action from the page at {} needs the web token",
            presented.origin.unwrap_or("?")
        )),
        (false, _, Some((uid, _))) => refuse(format!(
            "refused: uid {uid} may not control this rigd without the web token (only root, uid {}{} may)",
            nix::unistd::Uid::effective(),
            gate.policy
                .group
                .map(|g| format!(" and group {g}"))
                .unwrap_or_default()
        )),
        (false, _, None) => {
            refuse("refused: the peer's credentials are unknown; control actions need the web token".into())
        }
    }
}

/// Checks every request on the socket with [`check_local`]; POSTs are
/// actions.
pub async fn guard(
    State(gate): State<Arc<LocalGate>>,
    ConnectInfo(peer): ConnectInfo<LocalPeer>,
    mut req: HttpRequest<axum::body::Body>,
    next: Next,
) -> HttpResponse {
    let want = Want::of_method(req.method());
    match check_request(peer, &gate, &req, want) {
        Err(r) => {
            tracing::warn!(peer = ?peer.cred, path = %req.uri().path(), "web request refused: {}", r.message);
            refusal_page(r.status, &r.message)
        }
        Ok(by_cred) => {
            if by_cred {
                req.extensions_mut().insert(PeerMayAct);
            }
            next.run(req).await
        }
    }
}

/// [`check_local`] on a request's Host, Origin and token.
fn check_request<B>(
    peer: LocalPeer,
    gate: &LocalGate,
    req: &HttpRequest<B>,
    want: Want,
) -> Result<bool, Refusal> {
    let text = |name| req.headers().get(name).and_then(|v| v.to_str().ok());
    let token = presented_token(req);
    let presented = Presented {
        host: text(header::HOST),
        origin: text(header::ORIGIN),
        token: token.as_deref(),
    };
    check_local(peer, gate, presented, want)
}

/// Binds the dashboard's socket with the control socket's mode and group,
/// replacing a stale file and refusing one a server still answers on.
pub fn bind(path: &Path, policy: &AccessPolicy) -> Result<UnixListener, WebError> {
    bind_socket(path, policy).map_err(|e| match e {
        SocketBindError::InUse => WebError::SocketInUse {
            path: path.to_path_buf(),
        },
        SocketBindError::Io(source) => WebError::File {
            path: path.to_path_buf(),
            source,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gate() -> LocalGate {
        LocalGate {
            token: Token::from_operator("0123456789abcdef").unwrap(),
            policy: AccessPolicy::default(),
        }
    }

    fn me() -> LocalPeer {
        let uid = nix::unistd::Uid::effective().as_raw();
        let gid = nix::unistd::Gid::effective().as_raw();
        LocalPeer {
            cred: Some((uid, gid)),
        }
    }

    /// A uid the default policy refuses (neither root nor this user).
    fn stranger() -> LocalPeer {
        let me = nix::unistd::Uid::effective().as_raw();
        LocalPeer {
            cred: Some((if me == 4242 { 4243 } else { 4242 }, 4242)),
        }
    }

    #[test]
    fn anyone_reads_and_only_admitted_peers_act_without_the_token() {
        let g = gate();
        let none = Presented::default();
        assert_eq!(check_local(me(), &g, none, Want::Read), Ok(true));
        assert_eq!(check_local(stranger(), &g, none, Want::Read), Ok(false));
        assert_eq!(check_local(me(), &g, none, Want::Act), Ok(true));
        let r = check_local(stranger(), &g, none, Want::Act).unwrap_err();
        assert_eq!(r.status, StatusCode::FORBIDDEN);
        assert!(r.message.contains("uid 424"), "{}", r.message);
        let unknown = LocalPeer { cred: None };
        assert!(check_local(unknown, &g, none, Want::Act).is_err());
        // The token lets any peer act.
        let with_token = Presented {
            token: Some("0123456789abcdef"),
            ..none
        };
        assert!(check_local(stranger(), &g, with_token, Want::Act).is_ok());
        assert!(check_local(unknown, &g, with_token, Want::Act).is_ok());
        let wrong = Presented {
            token: Some("0123456789abcdeX"),
            ..none
        };
        assert!(check_local(stranger(), &g, wrong, Want::Act).is_err());
    }

    #[test]
    fn a_forwarded_socket_refuses_foreign_hosts_and_cross_site_actions() {
        let g = gate();
        let own = Presented {
            host: Some("127.0.0.1:8080"),
            origin: Some("http://127.0.0.1:8080"),
            token: None,
        };
        assert_eq!(check_local(me(), &g, own, Want::Act), Ok(true));
        let cross = Presented {
            origin: Some("https://evil.example"),
            ..own
        };
        let r = check_local(me(), &g, cross, Want::Act).unwrap_err();
        assert!(r.message.contains("evil.example"), "{}", r.message);
        assert!(check_local(me(), &g, cross, Want::Read).is_ok());
        let rebound = Presented {
            host: Some("evil.example:8080"),
            ..Presented::default()
        };
        let r = check_local(me(), &g, rebound, Want::Read).unwrap_err();
        assert!(r.message.contains("evil.example"), "{}", r.message);
    }
}
