//! The control protocol: one JSON object per line each way.
//!
//! A client writes a [`Request`] and reads one [`Response`] per request, on
//! the same connection, as many times as it likes. Only the daemon and
//! `rigctl` speak this protocol; the engine's own types are converted into
//! the serializable [`DaemonStatus`] here so that the wire format stays
//! stable when the engine changes.

use crate::status::DaemonStatus;
use hemi::Side;
use serde::{Deserialize, Serialize};

/// Protocol version, sent in every [`Response`].
pub const PROTOCOL_VERSION: u32 = 1;

/// Longest request line the daemon reads, in bytes; longer lines are refused
/// so a misbehaving client cannot make the daemon buffer without bound.
pub const MAX_REQUEST_BYTES: usize = 64 * 1024;

/// What a client asks of the daemon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Request {
    /// The status snapshot.
    Status,
    /// Start (or resume after a restart) the capture.
    Start,
    /// Pause after the current photograph.
    Pause,
    /// Resume a paused capture.
    Resume,
    /// Stop the capture for good, leaving what was taken on disk.
    Abort,
    /// The operator says the monitor now stands at `side`.
    ConfirmSide {
        /// The side the monitor was moved to.
        side: Side,
    },
    /// Simulated lab only: move the simulated monitor to `side`, as an
    /// operator's hands would before `confirm-side`.
    SimMoveMonitor {
        /// Where to put the monitor.
        side: Side,
    },
    /// Run a side's merge and fit workers again.
    RerunWorker {
        /// The side whose workers to rerun.
        side: Side,
    },
    /// The last `n` log lines.
    Logs {
        /// How many lines (the daemon keeps a bounded number).
        #[serde(default = "default_log_lines")]
        n: usize,
    },
}

fn default_log_lines() -> usize {
    50
}

impl Request {
    /// Short name for logs.
    pub fn name(&self) -> &'static str {
        match self {
            Request::Status => "status",
            Request::Start => "start",
            Request::Pause => "pause",
            Request::Resume => "resume",
            Request::Abort => "abort",
            Request::ConfirmSide { .. } => "confirm-side",
            Request::SimMoveMonitor { .. } => "sim-move-monitor",
            Request::RerunWorker { .. } => "rerun-worker",
            Request::Logs { .. } => "logs",
        }
    }
}

/// The daemon's answer to one request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Response {
    /// Always [`PROTOCOL_VERSION`].
    pub version: u32,
    /// Whether the request was carried out.
    pub ok: bool,
    /// Why not, in words for the operator, when `ok` is false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// A one-line account of what happened, when `ok` is true.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
    /// The status after the request.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<Box<DaemonStatus>>,
    /// Log lines, for [`Request::Logs`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub logs: Option<Vec<String>>,
}

impl Response {
    /// A successful answer with a message.
    pub fn ok(message: impl Into<String>) -> Response {
        Response {
            version: PROTOCOL_VERSION,
            ok: true,
            error: None,
            message: Some(message.into()),
            status: None,
            logs: None,
        }
    }

    /// A refusal with its reason.
    pub fn refused(error: impl Into<String>) -> Response {
        Response {
            version: PROTOCOL_VERSION,
            ok: false,
            error: Some(error.into()),
            message: None,
            status: None,
            logs: None,
        }
    }

    /// Attaches a status snapshot.
    pub fn with_status(mut self, status: DaemonStatus) -> Response {
        self.status = Some(Box::new(status));
        self
    }
}

/// A request line the daemon cannot read.
#[derive(Debug, thiserror::Error)]
#[error("bad request {line:?}: {source}; expected e.g. {{\"cmd\":\"status\"}} or {{\"cmd\":\"confirm-side\",\"side\":\"left\"}}")]
pub struct BadRequest {
    /// The line as sent (its first 80 characters).
    pub line: String,
    /// Why it is not a request: not JSON, an unknown command, a missing or
    /// bad field (with its column).
    pub source: serde_json::Error,
}

/// Parses one request line, with an error message fit for the client.
pub fn parse_request(line: &str) -> Result<Request, BadRequest> {
    serde_json::from_str(line.trim()).map_err(|source| BadRequest {
        line: truncate(line.trim(), 80),
        source,
    })
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        s.chars().take(n).collect::<String>() + "..."
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_round_trip_in_kebab_case() {
        let cases = [
            (Request::Status, r#"{"cmd":"status"}"#),
            (
                Request::ConfirmSide { side: Side::Left },
                r#"{"cmd":"confirm-side","side":"left"}"#,
            ),
            (
                Request::RerunWorker { side: Side::Back },
                r#"{"cmd":"rerun-worker","side":"back"}"#,
            ),
            (Request::Logs { n: 7 }, r#"{"cmd":"logs","n":7}"#),
        ];
        for (req, text) in cases {
            assert_eq!(serde_json::to_string(&req).unwrap(), text);
            assert_eq!(parse_request(text).unwrap(), req);
        }
        assert_eq!(
            parse_request(r#"{"cmd":"logs"}"#).unwrap(),
            Request::Logs { n: 50 }
        );
    }

    #[test]
    fn bad_requests_say_what_is_expected() {
        let err = parse_request(r#"{"cmd":"confirm-side","side":"front"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad request"), "{err}");
        assert!(err.contains("confirm-side"), "{err}");
        assert!(parse_request("not json").is_err());
        assert!(parse_request(r#"{"cmd":"confirm-side"}"#)
            .unwrap_err()
            .to_string()
            .contains("side"));
    }
}
