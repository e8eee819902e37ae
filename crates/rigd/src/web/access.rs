//! Who may see and who may act: loopback peers read freely, everything
//! else needs the token.

use super::{esc, WebError};
use axum::extract::{ConnectInfo, State};
use axum::http::{header, HeaderMap, Request as HttpRequest, StatusCode};
use axum::middleware::Next;
use axum::response::{Html, IntoResponse, Response as HttpResponse};
use std::net::SocketAddr;
use std::sync::Arc;

/// A secret that control actions present, as a query or form field
/// `token` or an `X-Rigd-Token` header.
#[derive(Clone, PartialEq, Eq)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(..)")
    }
}

/// Shortest token accepted from the operator, in characters.
pub const MIN_TOKEN_LEN: usize = 16;

impl Token {
    /// A fresh random token (128 bits from the kernel, hex).
    pub fn generate() -> std::io::Result<Token> {
        let mut bytes = [0u8; 16];
        std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom")?, &mut bytes)?;
        Ok(Token(bytes.iter().map(|b| format!("{b:02x}")).collect()))
    }

    /// The operator's own token, refused when too short to be a secret or
    /// when it holds characters a URL would have to escape.
    pub fn from_operator(text: &str) -> Result<Token, WebError> {
        let text = text.trim();
        if text.len() < MIN_TOKEN_LEN {
            return Err(WebError::Refused(format!(
                "the web token must have at least {MIN_TOKEN_LEN} characters, this one has {}",
                text.len()
            )));
        }
        if !text
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(WebError::Refused(
                "the web token may hold letters, digits, '-' and '_' only".into(),
            ));
        }
        Ok(Token(text.to_string()))
    }

    /// The token's text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Whether `presented` is this token, compared in constant time.
    pub fn matches(&self, presented: Option<&str>) -> bool {
        let Some(p) = presented else { return false };
        let (a, b) = (self.0.as_bytes(), p.as_bytes());
        if a.len() != b.len() {
            return false;
        }
        a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
    }
}

/// What a request wants to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Want {
    /// Read a page, a picture or the event stream.
    Read,
    /// A control action or an upload.
    Act,
}

impl Want {
    /// What a request wants: POSTs are actions, everything else reads.
    pub fn of_method(method: &axum::http::Method) -> Want {
        if method == axum::http::Method::POST {
            Want::Act
        } else {
            Want::Read
        }
    }
}

/// Why a request was refused: the HTTP status and a message for the page.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refusal {
    /// 403 for every refusal of this kind.
    pub status: StatusCode,
    /// What was refused and how to get in.
    pub message: String,
}

/// The token presented in a request's `X-Rigd-Token` header.
pub fn header_token(headers: &HeaderMap) -> Option<&str> {
    headers.get("x-rigd-token").and_then(|v| v.to_str().ok())
}

/// The token a request presents: from its query string, else its
/// `X-Rigd-Token` header.
pub fn presented_token<B>(req: &HttpRequest<B>) -> Option<String> {
    query_token(req.uri()).or_else(|| header_token(req.headers()).map(String::from))
}

/// Decides a request from `peer` that presents `token` (if any).
///
/// A loopback peer reads without the token; a non-loopback peer is refused
/// outright unless remote access was allowed, and then needs the token
/// for everything; acting always needs it. A loopback request whose Host
/// names another machine is refused too: a page elsewhere must not reach
/// the dashboard through a name that resolves to 127.0.0.1.
pub fn check(
    peer: SocketAddr,
    host: Option<&str>,
    allow_remote: bool,
    expected: &Token,
    token: Option<&str>,
    want: Want,
) -> Result<(), Refusal> {
    let refuse = |message: String| {
        Err(Refusal {
            status: StatusCode::FORBIDDEN,
            message,
        })
    };
    let loopback = peer.ip().is_loopback()
        || matches!(peer.ip(), std::net::IpAddr::V6(v6) if v6.to_ipv4_mapped().is_some_and(|v4| v4.is_loopback()));
    if !loopback {
        if !allow_remote {
            return refuse(format!(
                "refused: requests from {} are not served; this dashboard answers loopback only (start rigd with --web-allow-remote and use the token)",
                peer.ip()
            ));
        }
        if !expected.matches(token) {
            return refuse(format!(
                "refused: requests from {} need the web token",
                peer.ip()
            ));
        }
        return Ok(());
    }
    if !allow_remote {
        if let Some(host) = host {
            if !host_is_loopback(host) {
                return refuse(format!(
                    "refused: Host {host:?} is not a loopback name; open the dashboard as http://127.0.0.1:PORT/"
                ));
            }
        }
    }
    if want == Want::Act && !expected.matches(token) {
        return refuse(
            "refused: control actions need the web token (open the URL rigd printed, or the one in <session>/rigd-web.url)".into(),
        );
    }
    Ok(())
}

/// Whether a `Host` header names this machine (`localhost`, a loopback IP).
pub fn host_is_loopback(host: &str) -> bool {
    let name = if let Some(rest) = host.strip_prefix('[') {
        rest.split(']').next().unwrap_or("")
    } else {
        host.rsplit_once(':').map_or(host, |(h, _)| h)
    };
    name.eq_ignore_ascii_case("localhost")
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// The access rules of one server, for [`guard`].
#[derive(Clone, Debug)]
pub struct Gate {
    /// The token actions (and remote peers) must present.
    pub token: Token,
    /// Whether non-loopback peers are served (with the token).
    pub allow_remote: bool,
}

/// The token in a request's query string (`token=`), if any.
pub fn query_token(uri: &axum::http::Uri) -> Option<String> {
    let q = uri.query()?;
    q.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k == "token").then(|| v.to_string())
    })
}

/// Checks every request against [`access::check`]; POSTs are actions.
pub async fn guard(
    State(gate): State<Arc<Gate>>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    req: HttpRequest<axum::body::Body>,
    next: Next,
) -> HttpResponse {
    let want = Want::of_method(req.method());
    if let Err(r) = check_request(gate.allow_remote, &gate.token, peer, &req, want) {
        tracing::warn!(peer = %peer, path = %req.uri().path(), "web request refused: {}", r.message);
        return refusal_page(r.status, &r.message);
    }
    next.run(req).await
}

/// [`access::check`] on a request's peer, Host and token.
pub fn check_request<B>(
    allow_remote: bool,
    token: &Token,
    peer: SocketAddr,
    req: &HttpRequest<B>,
    want: Want,
) -> Result<(), Refusal> {
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|h| h.to_str().ok());
    let presented = presented_token(req);
    check(peer, host, allow_remote, token, presented.as_deref(), want)
}

/// A refusal as a small HTML page with the message.
pub fn refusal_page(status: StatusCode, message: &str) -> HttpResponse {
    let body = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>refused</title></head><body><p class=\"error\" id=\"error\">{}</p></body></html>",
        esc(message)
    );
    (status, Html(body)).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn token() -> Token {
        Token::from_operator("0123456789abcdef").unwrap()
    }

    #[test]
    fn loopback_reads_freely_and_acts_with_the_token_only() {
        let peer: SocketAddr = "127.0.0.1:5000".parse().unwrap();
        let t = token();
        let host = Some("127.0.0.1:8080");
        assert!(check(peer, host, false, &t, None, Want::Read).is_ok());
        assert!(check(peer, host, false, &t, None, Want::Act).is_err());
        assert!(check(peer, host, false, &t, Some("0123456789abcdeX"), Want::Act).is_err());
        assert!(check(peer, host, false, &t, Some("0123456789abcdef"), Want::Act).is_ok());
        let v6: SocketAddr = "[::1]:5000".parse().unwrap();
        assert!(check(v6, Some("[::1]:80"), false, &t, None, Want::Read).is_ok());
        // A rebinding name on loopback is refused.
        let r = check(peer, Some("evil.example:8080"), false, &t, None, Want::Read).unwrap_err();
        assert!(r.message.contains("evil.example"), "{}", r.message);
        assert!(check(peer, Some("localhost:1"), false, &t, None, Want::Read).is_ok());
    }

    #[test]
    fn remote_peers_are_refused_unless_allowed_and_then_need_the_token() {
        let peer: SocketAddr = "192.168.1.20:5000".parse().unwrap();
        let t = token();
        let r = check(peer, None, false, &t, Some(t.as_str()), Want::Read).unwrap_err();
        assert_eq!(r.status, StatusCode::FORBIDDEN);
        assert!(r.message.contains("192.168.1.20"), "{}", r.message);
        assert!(check(peer, None, true, &t, None, Want::Read).is_err());
        assert!(check(peer, None, true, &t, Some(t.as_str()), Want::Read).is_ok());
        assert!(check(peer, None, true, &t, Some(t.as_str()), Want::Act).is_ok());
    }

    #[test]
    fn operator_tokens_must_be_long_and_plain() {
        assert!(Token::from_operator("short").is_err());
        assert!(Token::from_operator("0123456789abcdef&x").is_err());
        let g = Token::generate().unwrap();
        assert_eq!(g.as_str().len(), 32);
        assert_ne!(g, Token::generate().unwrap());
        assert!(!g.matches(None));
    }
}
