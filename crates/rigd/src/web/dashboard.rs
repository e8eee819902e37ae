//! The live dashboard of a running capture (`rigd run --web ADDR`).
//!
//! Every page and event is built from the daemon's own answers to
//! [`Request::Status`] and [`Request::Logs`], asked through the channel the
//! control socket uses; control forms send the same requests `rigctl`
//! does. The dashboard keeps no state of the capture beyond a short record
//! of progress over wall time (for the wall-clock ETA) and caches of
//! pictures read from the session directory.

use super::access::{self, query_token};
use super::local;
use super::pictures::{self, FieldSummary, PhotoView};
use super::{esc, Token, WebError, STYLE};
use crate::control::AccessPolicy;
use crate::control::Envelope;
use crate::engine::{OperatorRequest, RunState};
use crate::protocol::{Request, Response};
use crate::status::{format_duration, DaemonStatus};
use axum::extract::{Path as UrlPath, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Redirect, Response as HttpResponse};
use axum::routing::{get, post};
use axum::Extension;
use axum::Router;
use hemi::Side;
use std::collections::{HashMap, VecDeque};
use std::fmt::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};
use tokio::sync::{mpsc, oneshot};

/// How often the event stream looks at the daemon.
pub const EVENT_PERIOD: Duration = Duration::from_millis(500);

/// Log lines the dashboard shows.
const LOG_TAIL: usize = 30;

/// What the dashboard needs from the daemon.
#[derive(Clone)]
pub struct DashboardContext {
    /// The daemon's request channel (the control socket's too).
    pub requests: mpsc::Sender<Envelope>,
    /// The session directory.
    pub session: PathBuf,
    /// Where the fit workers write the fields.
    pub fields_dir: PathBuf,
    /// The token control actions need.
    pub token: Token,
    /// Whether non-loopback peers are served (with the token).
    pub allow_remote: bool,
}

struct Shared {
    ctx: DashboardContext,
    /// Photographs done over wall time, for the wall-clock ETA.
    progress: Mutex<VecDeque<(Instant, u64)>>,
    photos: Mutex<Option<(PathBuf, SystemTime, Arc<PhotoView>)>>,
    /// The last monitor picture drawn for a page.
    monitor: Mutex<Option<image::RgbImage>>,
    fields: Mutex<HashMap<PathBuf, (SystemTime, Arc<FieldSummary>)>>,
    /// The session's geometry (from its `config.toml`), once read.
    cube: std::sync::OnceLock<Option<hemi::Hemicube>>,
}

/// The dashboard's routes, without an access layer.
fn routes(ctx: DashboardContext) -> Router {
    let shared = Arc::new(Shared {
        ctx,
        progress: Mutex::new(VecDeque::new()),
        photos: Mutex::new(None),
        monitor: Mutex::new(None),
        fields: Mutex::new(HashMap::new()),
        cube: std::sync::OnceLock::new(),
    });
    Router::new()
        .route("/", get(page))
        .route("/live", get(live))
        .route("/events", get(events))
        .route("/status.json", get(status_json))
        .route("/control/{action}", post(control))
        .route("/img/last-photo.png", get(last_photo))
        .route("/img/monitor.png", get(monitor_image))
        .route("/img/hdr/{side}/{patch}/{pattern}", get(hdr_image))
        .route("/img/residual/{side}", get(residual_image))
        .with_state(shared)
}

/// The dashboard's routes behind the TCP server's access rules.
pub fn router(ctx: DashboardContext) -> Router {
    let gate = Arc::new(access::Gate {
        token: ctx.token.clone(),
        allow_remote: ctx.allow_remote,
    });
    routes(ctx).layer(axum::middleware::from_fn_with_state(gate, access::guard))
}

/// The dashboard's routes behind the Unix socket's access rules, where
/// the peers `policy` admits act without the token.
pub fn local_router(ctx: DashboardContext, policy: AccessPolicy) -> Router {
    let gate = Arc::new(local::LocalGate {
        token: ctx.token.clone(),
        policy,
    });
    routes(ctx).layer(axum::middleware::from_fn_with_state(gate, local::guard))
}

/// Serves the dashboard on `listener` until the task is dropped.
pub async fn serve(listener: tokio::net::TcpListener, ctx: DashboardContext) {
    let app = router(ctx).into_make_service_with_connect_info::<SocketAddr>();
    if let Err(e) = axum::serve(listener, app).await {
        tracing::error!("dashboard server stopped: {e}");
    }
}

/// Serves the dashboard on a Unix socket until the task is dropped.
pub async fn serve_local(
    listener: tokio::net::UnixListener,
    ctx: DashboardContext,
    policy: AccessPolicy,
) {
    let app = local_router(ctx, policy).into_make_service_with_connect_info::<local::LocalPeer>();
    if let Err(e) = axum::serve(listener, app).await {
        tracing::error!("dashboard server stopped: {e}");
    }
}

async fn ask(ctx: &DashboardContext, req: Request) -> Response {
    let (tx, rx) = oneshot::channel();
    if ctx.requests.send((req, tx)).await.is_err() {
        return Response::refused("the daemon is shutting down");
    }
    // Confirm-side takes a test photograph; the control client waits as long.
    match tokio::time::timeout(Duration::from_secs(120), rx).await {
        Ok(Ok(r)) => r,
        Ok(Err(_)) => Response::refused("the daemon is shutting down"),
        Err(_) => Response::refused("the daemon did not answer within 120 s"),
    }
}

/// One look at the daemon: status and log tail.
struct Look {
    status: DaemonStatus,
    logs: Vec<String>,
    wall_eta_s: Option<f64>,
}

impl Shared {
    async fn look(&self) -> Result<Look, String> {
        let resp = ask(&self.ctx, Request::Logs { n: 200 }).await;
        let status = match (resp.ok, resp.status) {
            (true, Some(s)) => *s,
            _ => return Err(resp.error.unwrap_or_else(|| "no status".into())),
        };
        let logs = resp.logs.unwrap_or_default();
        let wall_eta_s = self.wall_eta(&status);
        Ok(Look {
            status,
            logs,
            wall_eta_s,
        })
    }

    /// Wall seconds the rest needs at the rate of the last minute's
    /// photographs (none while nothing moves).
    fn wall_eta(&self, s: &DaemonStatus) -> Option<f64> {
        let now = Instant::now();
        let done = s.engine.photographs_done;
        let mut p = self.progress.lock().unwrap_or_else(|e| e.into_inner());
        if p.back().is_none_or(|(_, d)| *d != done) {
            p.push_back((now, done));
        }
        while p.len() > 2 && now.duration_since(p[0].0) > Duration::from_secs(60) {
            p.pop_front();
        }
        if s.engine.state != RunState::Running {
            return None;
        }
        let (t0, d0) = *p.front()?;
        let (t1, d1) = *p.back()?;
        let dt = t1.duration_since(t0).as_secs_f64();
        if d1 <= d0 || dt <= 0.0 {
            return None;
        }
        let rate = (d1 - d0) as f64 / dt;
        let left = s.engine.photographs_total.saturating_sub(done) as f64;
        Some(left / rate)
    }

    /// The newest photograph in the directory of the current stage, or,
    /// where that has none yet (a stage just begun, a side awaited, the
    /// run finished), the last one shown: the page's picture and the
    /// request for it never disagree on whether there is one.
    fn last_photo(&self, s: &DaemonStatus) -> Option<Arc<PhotoView>> {
        self.newest_photo(s).or_else(|| {
            let cache = self.photos.lock().unwrap_or_else(|e| e.into_inner());
            cache.as_ref().map(|(_, _, v)| v.clone())
        })
    }

    /// The newest photograph in the directory of the current stage.
    fn newest_photo(&self, s: &DaemonStatus) -> Option<Arc<PhotoView>> {
        let side = s.engine.side?;
        let stage = s.engine.pattern.as_ref()?;
        if stage.contains("..") {
            return None;
        }
        let dir = self
            .ctx
            .session
            .join("photos")
            .join(side.name())
            .join(stage);
        let newest = std::fs::read_dir(&dir)
            .ok()?
            .filter_map(|e| e.ok())
            .filter(|e| {
                let name = e.file_name();
                let name = name.to_string_lossy();
                [
                    ".dng", ".cr2", ".cr3", ".nef", ".arw", ".jpg", ".jpeg", ".tiff", ".tif",
                    ".png",
                ]
                .iter()
                .any(|x| name.to_ascii_lowercase().ends_with(x))
            })
            .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
            .max()?;
        let mut cache = self.photos.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((p, t, v)) = cache.as_ref() {
            if *p == newest.1 && *t == newest.0 {
                return Some(v.clone());
            }
        }
        match pictures::photo_view(&newest.1) {
            Ok(v) => {
                let v = Arc::new(v);
                *cache = Some((newest.1, newest.0, v.clone()));
                Some(v)
            }
            Err(e) => {
                tracing::debug!("dashboard: {e}");
                None
            }
        }
    }

    /// The pattern the monitor shows now, as the plan draws it (linear
    /// levels, before the monitor's calibration), when the stage is a
    /// pattern photograph and the session's geometry is known.
    fn monitor_picture(&self, s: &DaemonStatus) -> Option<image::RgbImage> {
        let img = self.draw_monitor(s)?;
        *self.monitor.lock().unwrap_or_else(|e| e.into_inner()) = Some(img.clone());
        Some(img)
    }

    /// [`Shared::monitor_picture`], or the last one drawn where the stage
    /// shows none now: a page's picture, requested after the run moved on,
    /// is still served.
    fn last_monitor_picture(&self, s: &DaemonStatus) -> Option<image::RgbImage> {
        self.monitor_picture(s).or_else(|| {
            self.monitor
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone()
        })
    }

    fn draw_monitor(&self, s: &DaemonStatus) -> Option<image::RgbImage> {
        let side = s.engine.side?;
        let (patch, pattern) = s.engine.pattern.as_ref()?.split_once('/')?;
        let patch: usize = patch.strip_prefix('p')?.parse().ok()?;
        let pattern = hemi::Pattern::from_name(pattern).ok()?;
        let cube = self
            .cube
            .get_or_init(|| {
                let cfg =
                    rig::RigConfig::load_session(&self.ctx.session.join("config.toml")).ok()?;
                cfg.hemicube().ok()
            })
            .as_ref()?;
        let setup = cube.side(side)?;
        let (w, h) = (setup.monitor.px_w, setup.monitor.px_h);
        if patch >= setup.grid.n_patches() || w == 0 || h == 0 {
            return None;
        }
        let r = setup.grid.patch_rect(patch, w, h);
        let mut img = image::RgbImage::new(w, h);
        for y in r.y0..r.y1 {
            for x in r.x0..r.x1 {
                let (u, v) = r.uv_of_pixel(x, y);
                let level = (pattern.value(u, v).clamp(0.0, 1.0) * 255.0).round() as u8;
                img.put_pixel(x, y, image::Rgb([level; 3]));
            }
        }
        Some(downscale(&img))
    }

    fn field_summary(&self, side: Side) -> Option<Arc<FieldSummary>> {
        let path = self.ctx.fields_dir.join(format!("{}.rf", side.name()));
        let modified = std::fs::metadata(&path).ok()?.modified().ok()?;
        let mut cache = self.fields.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((t, v)) = cache.get(&path) {
            if *t == modified {
                return Some(v.clone());
            }
        }
        match pictures::field_summary(&path) {
            Ok(v) => {
                let v = Arc::new(v);
                cache.insert(path, (modified, v.clone()));
                Some(v)
            }
            Err(e) => {
                tracing::debug!("dashboard: {e}");
                None
            }
        }
    }
}

/// The token the page puts in its control URLs, when the viewer may act:
/// the one presented, or none (an empty one) for a Unix-socket peer whose
/// credentials let it act.
fn token_of(
    shared: &Shared,
    q: &HashMap<String, String>,
    peer: Option<Extension<local::PeerMayAct>>,
) -> Option<String> {
    q.get("token")
        .filter(|t| shared.ctx.token.matches(Some(t)))
        .cloned()
        .or_else(|| peer.map(|_| String::new()))
}

async fn page(
    State(shared): State<Arc<Shared>>,
    Query(q): Query<HashMap<String, String>>,
    peer: Option<Extension<local::PeerMayAct>>,
) -> HttpResponse {
    let token = token_of(&shared, &q, peer);
    let live = match shared.look().await {
        Ok(look) => render_live(&shared, &look, token.as_deref()),
        Err(e) => format!("<p class=\"error\">{}</p>", esc(&e)),
    };
    let mut notice = String::new();
    if let Some(m) = q.get("msg") {
        notice += &format!("<p class=\"msg\" id=\"message\">{}</p>", esc(m));
    }
    if let Some(m) = q.get("err") {
        notice += &format!("<p class=\"error\" id=\"message\">{}</p>", esc(m));
    }
    if token.is_none() {
        notice += "<p class=\"msg\" id=\"read-only\">Read-only view: open the URL with the token (printed by rigd, and in &lt;session&gt;/rigd-web.url) to pause, resume, abort or confirm.</p>";
    }
    let events = match &token {
        Some(t) => format!("/events?token={t}"),
        None => "/events".into(),
    };
    let body = format!(
        r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><link rel="icon" href="data:,"><title>rigd: {session}</title>
<noscript><meta http-equiv="refresh" content="5"></noscript>
<style>{STYLE}</style></head>
<body>
<h1>Capture <code>{session}</code></h1>
{notice}
<div id="live">{live}</div>
<script>
"use strict";
(function () {{
  if (!window.EventSource) return;
  const es = new EventSource({events:?});
  es.addEventListener("live", (ev) => {{
    document.getElementById("live").innerHTML = ev.data;
    document.body.dataset.updates = String(Number(document.body.dataset.updates || 0) + 1);
  }});
}})();
</script>
</body></html>"#,
        session = esc(&shared.ctx.session.display().to_string()),
    );
    Html(body).into_response()
}

async fn live(
    State(shared): State<Arc<Shared>>,
    Query(q): Query<HashMap<String, String>>,
    peer: Option<Extension<local::PeerMayAct>>,
) -> HttpResponse {
    let token = token_of(&shared, &q, peer);
    match shared.look().await {
        Ok(look) => Html(render_live(&shared, &look, token.as_deref())).into_response(),
        Err(e) => (StatusCode::SERVICE_UNAVAILABLE, e).into_response(),
    }
}

async fn events(
    State(shared): State<Arc<Shared>>,
    Query(q): Query<HashMap<String, String>>,
    peer: Option<Extension<local::PeerMayAct>>,
) -> impl IntoResponse {
    let token = token_of(&shared, &q, peer);
    let stream = futures_util::stream::unfold(
        (shared, token, String::new()),
        |(shared, token, last)| async move {
            loop {
                let html = match shared.look().await {
                    Ok(look) => render_live(&shared, &look, token.as_deref()),
                    Err(e) => format!("<p class=\"error\">{}</p>", esc(&e)),
                };
                if html != last {
                    let ev = Event::default().event("live").data(html.clone());
                    return Some((Ok::<_, std::convert::Infallible>(ev), (shared, token, html)));
                }
                tokio::time::sleep(EVENT_PERIOD).await;
            }
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::default())
}

async fn status_json(State(shared): State<Arc<Shared>>) -> HttpResponse {
    let resp = ask(&shared.ctx, Request::Status).await;
    match resp.status {
        Some(s) => axum::Json(*s).into_response(),
        None => (
            StatusCode::SERVICE_UNAVAILABLE,
            resp.error.unwrap_or_default(),
        )
            .into_response(),
    }
}

async fn control(
    State(shared): State<Arc<Shared>>,
    UrlPath(action): UrlPath<String>,
    headers: HeaderMap,
    uri: axum::http::Uri,
    body: axum::body::Bytes,
) -> HttpResponse {
    // A form's fields (`side=left`); a bare POST has none.
    let form: HashMap<String, String> = String::from_utf8_lossy(&body)
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.to_string(), v.trim().to_string()))
        .collect();
    let side = form.get("side").map(|s| s.parse::<Side>());
    let req = match (action.as_str(), side) {
        ("start", _) => Request::Start,
        ("pause", _) => Request::Pause,
        ("resume", _) => Request::Resume,
        ("abort", _) => Request::Abort,
        ("confirm-side", Some(Ok(side))) => Request::ConfirmSide { side },
        ("confirm-side", Some(Err(e))) => {
            return (StatusCode::BAD_REQUEST, format!("side: {e}")).into_response()
        }
        ("confirm-side", None) => {
            return (StatusCode::BAD_REQUEST, "confirm-side needs a side").into_response()
        }
        (other, _) => {
            return (
                StatusCode::NOT_FOUND,
                format!(
                "no control action {other:?}; actions: start, pause, resume, abort, confirm-side"
            ),
            )
                .into_response()
        }
    };
    tracing::info!(request = req.name(), "dashboard control request");
    let resp = ask(&shared.ctx, req).await;
    let token = query_token(&uri)
        .or_else(|| access::header_token(&headers).map(String::from))
        .unwrap_or_default();
    let (key, text) = if resp.ok {
        ("msg", resp.message.unwrap_or_default())
    } else {
        ("err", resp.error.unwrap_or_default())
    };
    let status = if resp.ok {
        StatusCode::OK
    } else {
        StatusCode::CONFLICT
    };
    // A form is sent back to the page with the daemon's answer; a script
    // asking for JSON gets the answer itself.
    let wants_json = headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|a| a.contains("application/json"));
    if wants_json {
        return (
            status,
            axum::Json(serde_json::json!({ "ok": resp.ok, key: text })),
        )
            .into_response();
    }
    Redirect::to(&format!("/?token={}&{key}={}", token, url_encode(&text))).into_response()
}

/// Percent-encodes text for a query value.
pub fn url_encode(text: &str) -> String {
    let mut out = String::new();
    for b in text.bytes() {
        if b.is_ascii_alphanumeric() || b"-_.~".contains(&b) {
            out.push(b as char);
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

fn png_response(bytes: Result<Vec<u8>, WebError>) -> HttpResponse {
    match bytes {
        Ok(b) => (
            [
                (header::CONTENT_TYPE, "image/png"),
                (header::CACHE_CONTROL, "no-store"),
            ],
            b,
        )
            .into_response(),
        Err(e) => (StatusCode::NOT_FOUND, e.to_string()).into_response(),
    }
}

async fn last_photo(State(shared): State<Arc<Shared>>) -> HttpResponse {
    let look = match shared.look().await {
        Ok(l) => l,
        Err(e) => return (StatusCode::SERVICE_UNAVAILABLE, e).into_response(),
    };
    let view = shared.last_photo(&look.status);
    png_response(
        view.ok_or_else(|| WebError::Unreadable("no photograph on disk yet".into()))
            .and_then(|v| pictures::png(&v.preview)),
    )
}

async fn monitor_image(State(shared): State<Arc<Shared>>) -> HttpResponse {
    let look = match shared.look().await {
        Ok(l) => l,
        Err(e) => return (StatusCode::SERVICE_UNAVAILABLE, e).into_response(),
    };
    png_response(
        shared
            .last_monitor_picture(&look.status)
            .ok_or_else(|| WebError::Unreadable("no pattern on the monitor now".into()))
            .and_then(|img| pictures::png(&img)),
    )
}

async fn hdr_image(
    State(shared): State<Arc<Shared>>,
    UrlPath((side, patch, pattern)): UrlPath<(String, usize, String)>,
) -> HttpResponse {
    let side: Side = match side.parse() {
        Ok(s) => s,
        Err(e) => return (StatusCode::BAD_REQUEST, format!("side: {e}")).into_response(),
    };
    let pattern = match hemi::Pattern::from_name(pattern.trim_end_matches(".png")) {
        Ok(p) => p,
        Err(e) => return (StatusCode::BAD_REQUEST, e.to_string()).into_response(),
    };
    let path = dataset_dir(&shared.ctx.session)
        .join(hemi::DatasetManifest::image_relpath(side, patch, pattern));
    let bytes = tokio::task::spawn_blocking(move || {
        pictures::hdr_preview(&path).and_then(|img| {
            let img = downscale(&img);
            pictures::png(&img)
        })
    })
    .await
    .unwrap_or_else(|e| Err(WebError::Picture(e.to_string())));
    png_response(bytes)
}

async fn residual_image(
    State(shared): State<Arc<Shared>>,
    UrlPath(side): UrlPath<String>,
) -> HttpResponse {
    let side: Side = match side.trim_end_matches(".png").parse() {
        Ok(s) => s,
        Err(e) => return (StatusCode::BAD_REQUEST, format!("side: {e}")).into_response(),
    };
    let summary = shared.field_summary(side);
    png_response(
        summary
            .ok_or_else(|| {
                WebError::Unreadable(format!("no field for the {} side yet", side.name()))
            })
            .and_then(|s| pictures::png(&s.residual_map)),
    )
}

fn downscale(img: &image::RgbImage) -> image::RgbImage {
    let (w, h) = img.dimensions();
    let scale = pictures::PREVIEW_MAX_PX as f64 / w.max(h) as f64;
    if scale >= 1.0 {
        return img.clone();
    }
    image::imageops::resize(
        img,
        ((w as f64 * scale) as u32).max(1),
        ((h as f64 * scale) as u32).max(1),
        image::imageops::FilterType::Triangle,
    )
}

fn dataset_dir(session: &Path) -> PathBuf {
    session.join("dataset")
}

/// The control form for `action`, with the token in its URL.
fn form(action: &str, label: &str, token: &str, side: Option<Side>, id: &str) -> String {
    format!(
        "<form class=\"inline\" id=\"{id}\" method=\"post\" action=\"/control/{action}?token={token}\">{}<button type=\"submit\">{}</button></form>",
        side.map(|s| format!("<input type=\"hidden\" name=\"side\" value=\"{}\">", s.name()))
            .unwrap_or_default(),
        esc(label)
    )
}

/// The engine's state, what the operator must do (with its button) and the
/// control buttons.
fn state_and_controls(look: &Look, token: Option<&str>) -> String {
    let s = &look.status;
    let e = &s.engine;
    let mut h = String::new();
    let _ = write!(
        h,
        "<p>state <span class=\"state\" id=\"state\" data-state=\"{}\">{}</span></p>",
        esc(e.state.name()),
        esc(&s.phase())
    );
    // What the operator must do, in large type, with the button.
    if let Some(action) = &s.operator_action {
        let button = match (token, &e.state) {
            (
                Some(t),
                RunState::WaitingForOperator {
                    request: OperatorRequest::MoveMonitor { side },
                },
            ) => form(
                "confirm-side",
                &format!("the monitor is on the {} side", side.name()),
                t,
                Some(*side),
                "confirm-side",
            ),
            (Some(t), RunState::WaitingForOperator { .. } | RunState::Paused) => {
                form("resume", "done: resume", t, None, "confirm-resume")
            }
            (Some(t), RunState::Idle) => form("start", "start the capture", t, None, "start"),
            _ => String::new(),
        };
        let _ = write!(
            h,
            "<div class=\"action\" id=\"action\">{} {button}</div>",
            esc(action)
        );
    }
    if let Some(t) = token {
        h += "<p id=\"controls\">";
        h += &form("pause", "pause", t, None, "pause");
        h += " ";
        h += &form("resume", "resume", t, None, "resume");
        h += " ";
        h += &form("abort", "abort", t, None, "abort");
        h += "</p>";
    }
    h
}

/// Progress, clocks, camera health and session disk, as a table.
fn progress_table(look: &Look) -> String {
    let s = &look.status;
    let e = &s.engine;
    let mut h = String::new();
    let pct = 100.0 * s.fraction_done();
    let _ = write!(
        h,
        "<h2>Progress</h2><p><span class=\"bar\"><span style=\"width:{pct:.1}%\"></span></span> <span id=\"progress\">{}/{}</span> photographs ({pct:.1}%)</p>",
        e.photographs_done, e.photographs_total
    );
    h += "<table>";
    let row = |h: &mut String, k: &str, id: &str, v: String| {
        let _ = write!(h, "<tr><th>{k}</th><td id=\"{id}\">{}</td></tr>", esc(&v));
    };
    row(
        &mut h,
        "side",
        "side",
        e.side.map_or("-".into(), |s| s.name().to_string()),
    );
    row(
        &mut h,
        "patch",
        "patch",
        e.patch.map_or("-".into(), |p| p.to_string()),
    );
    row(
        &mut h,
        "pattern / stage",
        "pattern",
        e.pattern.clone().unwrap_or_else(|| "-".into()),
    );
    row(
        &mut h,
        "exposure of the bracket",
        "bracket",
        e.bracket.as_ref().map_or("-".into(), |b| b.describe()),
    );
    row(
        &mut h,
        "sides captured",
        "captured",
        if e.sides_captured.is_empty() {
            "-".into()
        } else {
            e.sides_captured
                .iter()
                .map(|s| s.name())
                .collect::<Vec<_>>()
                .join(", ")
        },
    );
    row(
        &mut h,
        "camera hours so far",
        "camera-spent",
        format!(
            "{} ({:.2} h)",
            format_duration(e.camera_elapsed_s),
            e.camera_elapsed_s / 3600.0
        ),
    );
    row(
        &mut h,
        "ETA, camera clock",
        "eta-camera",
        format_duration(e.camera_remaining_s),
    );
    row(
        &mut h,
        "ETA, wall clock",
        "eta-wall",
        look.wall_eta_s
            .map_or("- (not running)".into(), format_duration),
    );
    let health = match &e.health {
        Some(hl) => format!(
            "battery {}, card {}, shots left {}",
            hl.battery_percent.map_or("?".into(), |b| format!("{b}%")),
            hl.free_bytes
                .map_or("?".into(), |b| format!("{:.1} MB free", b as f64 / 1e6)),
            hl.available_shots.map_or("?".into(), |n| n.to_string())
        ),
        None => "not reported yet".into(),
    };
    row(&mut h, "camera", "camera-health", health);
    row(
        &mut h,
        "session disk",
        "session-disk",
        e.session_free_bytes
            .map_or("?".into(), |b| format!("{:.1} MB free", b as f64 / 1e6)),
    );
    if let Some(a) = &s.health_alarm {
        row(&mut h, "ALARM", "alarm", a.clone());
    }
    if let Some(err) = &e.last_error {
        row(&mut h, "last error", "last-error", err.clone());
    }
    h += "</table>";
    h
}

/// The part of the page that follows the run (sent again by the events).
fn render_live(shared: &Shared, look: &Look, token: Option<&str>) -> String {
    let s = &look.status;
    let e = &s.engine;
    let mut h = String::new();
    h += &state_and_controls(look, token);
    h += &progress_table(look);

    // What is happening now.
    h += "<h2>Now</h2>";
    if shared.monitor_picture(s).is_some() {
        let _ = write!(
            h,
            "<p>on the monitor ({}, linear levels before calibration):<br><img class=\"pic\" id=\"monitor\" src=\"/img/monitor.png?t={}\" alt=\"monitor picture\" width=\"256\"></p>",
            esc(e.pattern.as_deref().unwrap_or("")),
            e.photographs_done
        );
    }
    match shared.last_photo(s) {
        Some(v) => {
            let labels: Vec<String> = Vec::new();
            let _ = write!(
                h,
                "<p>last photograph <code>{}</code>: {:.3}% saturated</p><img class=\"pic\" id=\"last-photo\" src=\"/img/last-photo.png?t={}\" alt=\"last photograph\"> {}",
                esc(&v.path.display().to_string()),
                100.0 * v.saturated_fraction,
                e.photographs_done,
                pictures::bars_svg(&v.histogram, &labels, 256, 80)
            );
        }
        None => h += "<p id=\"last-photo\">no photograph of the current stage on disk</p>",
    }

    // Per finished side.
    for side in &e.sides_captured {
        let _ = write!(h, "<h2>Side {}</h2>", side.name());
        if let Some(w) = s.workers.iter().find(|w| w.side == *side) {
            let stage = serde_json::to_value(w.stage)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default();
            let _ = write!(
                h,
                "<p>workers: <span id=\"worker-{}\">{}</span> {}</p>",
                side.name(),
                esc(&stage),
                esc(&w.error.clone().or(w.step.clone()).unwrap_or_default())
            );
        }
        // The side check's verdict, from the engine's status.
        match e.side_checks.iter().find(|v| v.side == *side) {
            Some(v) => {
                let _ = write!(
                    h,
                    "<p>side check: <span id=\"check-{}\" data-accepted=\"{}\">{}</span></p>",
                    side.name(),
                    v.accepted,
                    esc(&v.describe())
                );
            }
            None => {
                h += "<p>side check: none recorded (the side was confirmed before this run)</p>"
            }
        }
        h += &side_results(shared, *side);
    }

    // Incidents and the log.
    let incidents: Vec<&String> = look
        .logs
        .iter()
        .filter(|l| l.contains("WARN") || l.contains("ERROR"))
        .collect();
    h += "<h2>Incidents</h2>";
    if incidents.is_empty() {
        h += "<p id=\"incidents\">none</p>";
    } else {
        h += "<pre class=\"log\" id=\"incidents\">";
        for l in incidents.iter().rev().take(20).rev() {
            h += &esc(l.trim_end());
            h += "\n";
        }
        h += "</pre>";
    }
    h += "<h2>Log</h2><pre class=\"log\" id=\"log\">";
    let skip = look.logs.len().saturating_sub(LOG_TAIL);
    for l in look.logs.iter().skip(skip) {
        h += &esc(l.trim_end());
        h += "\n";
    }
    h += "</pre>";
    h
}

/// A finished side's merged previews, field histogram and residual map.
fn side_results(shared: &Shared, side: Side) -> String {
    let mut h = String::new();
    let dataset = dataset_dir(&shared.ctx.session);
    if let Ok(manifest) = hemi::DatasetManifest::load(&dataset) {
        if manifest.sides.iter().any(|e| e.side == side) {
            h += "<p>merged HDR, patch 0, per pattern (tone-mapped):<br>";
            for pattern in manifest.pattern_set.patterns() {
                let file = dataset.join(hemi::DatasetManifest::image_relpath(side, 0, pattern));
                if !file.exists() {
                    continue;
                }
                let _ = write!(
                    h,
                    "<img class=\"pic\" src=\"/img/hdr/{}/0/{}.png\" alt=\"{}\" title=\"{}\" width=\"96\"> ",
                    side.name(),
                    pattern.name(),
                    pattern.name(),
                    pattern.name()
                );
            }
            h += "</p>";
        }
    }
    if let Some(f) = shared.field_summary(side) {
        let counts: Vec<u64> = f.models.iter().map(|(_, c)| *c).collect();
        let labels: Vec<String> = f.models.iter().map(|(n, _)| n.clone()).collect();
        let _ = write!(
            h,
            "<p>fit: models {}<br>{} residual map (max {:.3e}):<br><img class=\"pic\" src=\"/img/residual/{}.png\" alt=\"residual map\"></p>",
            esc(
                &f.models
                    .iter()
                    .map(|(n, c)| format!("{n} {c}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            pictures::bars_svg(&counts, &labels, 240, 70),
            f.residual_max,
            side.name()
        );
    }
    h
}
