//! The relighting viewer (`rigd view --session DIR`): a session's fitted
//! fields under an environment map, turned about the vertical axis and
//! exposed, relit on the server by [`fit::relight::relight_layouts`] (the
//! fields laid out once), beside the virtual lab's ground truth when the
//! session was captured there.
//!
//! One relight runs at a time. A request that finds a newer one of its
//! kind arrived while it waited is answered `204 No Content` (header `x-superseded`) without being
//! computed, so a slider dragged faster than the server relights never
//! builds a queue; the page itself keeps at most one request in flight and
//! sends only the latest position when it returns.
//!
//! The virtual lab's parts (its ground truth and its procedural maps) are
//! there in builds with the `sim` feature; without it the viewer shows the
//! fields under the maps of `--env-dir` and uploads, with no ground truth.
//!
//! Environment maps come from the virtual lab's procedural ones, from a
//! directory (`--env-dir`) and from uploads (`.exr` or `.hdr`, at most
//! [`UPLOAD_MAX_BYTES`], read by `hemi`'s readers within
//! [`UPLOAD_MAX_PIXELS`]); a refused upload leaves the server as it was.

use super::access::{self, Gate};
use super::pictures;
use super::{esc, Token, WebError, STYLE};
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response as HttpResponse};
use axum::routing::{get, post};
use axum::Router;
use fit::{ReflectanceField, RelightLayout};
use hemi::{EnvMap, Hemicube, RgbImage, Side};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

/// Largest upload accepted, in bytes.
pub const UPLOAD_MAX_BYTES: usize = 32 << 20;

/// Largest uploaded map, in pixels (a 4096 x 2048 lat-long map).
pub const UPLOAD_MAX_PIXELS: u64 = 4096 * 2048;

/// Size of the virtual lab's procedural maps in the viewer (the demo's).
pub const LAB_MAP_SIZE: (usize, usize) = (128, 64);

/// What the viewer shows.
pub struct ViewerOptions {
    /// The session directory (its `fields/` and `config.toml`).
    pub session: PathBuf,
    /// Field files; empty: every `*.rf` in `<session>/fields`.
    pub fields: Vec<PathBuf>,
    /// A directory of `.exr` / `.hdr` environment maps, if any.
    pub env_dir: Option<PathBuf>,
    /// The token uploads need.
    pub token: Token,
    /// Whether non-loopback peers are served (with the token).
    pub allow_remote: bool,
}

/// The fields, laid out for relighting.
pub struct Fields {
    /// Per field: its side and its file.
    pub sides: Vec<(Side, PathBuf)>,
    /// Per field, its layout (in the order of `sides`).
    pub layouts: Vec<RelightLayout>,
    /// The camera's width and height.
    pub camera: (usize, usize),
    /// The geometry the fields were fitted with (as `fit relight` builds it).
    pub cube: Hemicube,
}

impl Fields {
    /// Loads and lays out field files.
    pub fn load(paths: &[PathBuf]) -> Result<Fields, WebError> {
        let fields = paths
            .iter()
            .map(|p| {
                ReflectanceField::load(p)
                    .map(|f| (f, p.clone()))
                    .map_err(|e| WebError::Viewer(e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Fields::lay_out(fields)
    }

    /// Lays out fields (each with the file it came from, for the page).
    pub fn lay_out(fields: Vec<(ReflectanceField, PathBuf)>) -> Result<Fields, WebError> {
        let mut sides = Vec::new();
        let mut layouts = Vec::new();
        let mut setups = Vec::new();
        let mut camera = (0, 0);
        for (field, p) in fields {
            let layout = RelightLayout::new(&field).map_err(|e| WebError::Viewer(e.to_string()))?;
            setups.push(field.header.side.clone());
            camera = (
                field.header.camera_width as usize,
                field.header.camera_height as usize,
            );
            sides.push((field.header.side.side, p));
            layouts.push(layout);
        }
        if sides.is_empty() {
            return Err(WebError::Viewer("no reflectance fields to show".into()));
        }
        Ok(Fields {
            sides,
            layouts,
            camera,
            cube: Hemicube {
                sides: setups,
                ..Hemicube::default()
            },
        })
    }

    /// Relights the chosen sides (all when `chosen` is empty or names
    /// every side): all sides in one [`fit::relight::relight_layouts`]
    /// call, exactly as `fit relight` does; a subset side by side, summed.
    pub fn relight(
        &self,
        chosen: &[Side],
        env: &EnvMap,
        rotation_deg: f64,
        exposure: f64,
    ) -> Result<RgbImage, WebError> {
        let rot = rotation_deg.to_radians();
        let all = chosen.is_empty() || self.sides.iter().all(|(s, _)| chosen.contains(s));
        if all {
            return fit::relight::relight_layouts(&self.layouts, &self.cube, env, rot, exposure)
                .map_err(|e| WebError::Picture(e.to_string()));
        }
        let mut sum = RgbImage::new(self.camera.0, self.camera.1);
        for ((side, _), layout) in self.sides.iter().zip(&self.layouts) {
            if !chosen.contains(side) {
                continue;
            }
            let one = fit::relight::relight_layouts(
                std::slice::from_ref(layout),
                &self.cube,
                env,
                rot,
                exposure,
            )
            .map_err(|e| WebError::Picture(e.to_string()))?;
            for (o, p) in sum.data.iter_mut().zip(&one.data) {
                for c in 0..3 {
                    o[c] += p[c];
                }
            }
        }
        Ok(sum)
    }
}

/// The field files of a session: every `*.rf` in `<session>/fields`.
pub fn session_fields(session: &Path) -> Result<Vec<PathBuf>, WebError> {
    let dir = session.join("fields");
    let mut out: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| WebError::Viewer(format!("{}: {e}", dir.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "rf"))
        .collect();
    out.sort();
    if out.is_empty() {
        return Err(WebError::Viewer(format!(
            "{}: no *.rf field files (has the fit finished?)",
            dir.display()
        )));
    }
    Ok(out)
}

/// The viewer's state.
pub struct Viewer {
    fields: Fields,
    envs: RwLock<Vec<(String, Arc<EnvMap>)>>,
    truth: Arc<RwLock<TruthState>>,
    /// One relight (or truth) at a time.
    worker: tokio::sync::Mutex<()>,
    latest: [AtomicU64; 2],
    whites: Mutex<HashMap<String, f32>>,
    uploads: PathBuf,
    n_uploads: AtomicU64,
    session: PathBuf,
    token: Token,
}

/// The ground truth of a virtual-lab session: the lab's transport.
#[cfg(feature = "sim")]
pub type GroundTruth = Arc<vlab::Lab>;
/// Without the virtual lab compiled in (the `sim` feature) there is no
/// ground truth: no value of this type exists.
#[cfg(not(feature = "sim"))]
pub type GroundTruth = std::convert::Infallible;

/// Whether the ground truth is there.
pub enum TruthState {
    /// Being precomputed.
    Computing,
    /// The virtual lab's transport of the session's configuration.
    Ready(GroundTruth),
    /// Not available, and why.
    None(String),
}

impl Viewer {
    /// Loads the fields and maps; starts the ground truth's precompute when
    /// the session's configuration is a virtual-lab one.
    pub fn open(opts: &ViewerOptions) -> Result<Viewer, WebError> {
        let paths = if opts.fields.is_empty() {
            session_fields(&opts.session)?
        } else {
            opts.fields.clone()
        };
        Viewer::new(Fields::load(&paths)?, opts)
    }

    /// The viewer of fields already laid out.
    pub fn new(fields: Fields, opts: &ViewerOptions) -> Result<Viewer, WebError> {
        let mut envs = lab_maps()?;
        if let Some(dir) = &opts.env_dir {
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(|e| WebError::Viewer(format!("{}: {e}", dir.display())))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().and_then(|x| x.to_str()).is_some_and(|x| {
                        x.eq_ignore_ascii_case("exr") || x.eq_ignore_ascii_case("hdr")
                    })
                })
                .collect();
            files.sort();
            for f in files {
                match EnvMap::load(&f) {
                    Ok(env) => envs.push((
                        f.file_name()
                            .unwrap_or_default()
                            .to_string_lossy()
                            .into_owned(),
                        Arc::new(env),
                    )),
                    // One bad map in a directory does not hide the others.
                    Err(e) => tracing::warn!("environment map skipped: {e}"),
                }
            }
        }
        let uploads = std::env::temp_dir().join(format!("rigd-view-{}", std::process::id()));
        std::fs::create_dir_all(&uploads).map_err(|source| WebError::File {
            path: uploads.clone(),
            source,
        })?;
        let truth = Arc::new(RwLock::new(TruthState::Computing));
        let config = opts.session.join("config.toml");
        let (width, height) = fields.camera;
        {
            let truth = truth.clone();
            std::thread::spawn(move || {
                let state = match truth_of_session(&config, (width, height)) {
                    Ok(truth) => TruthState::Ready(truth),
                    Err(e) => TruthState::None(e),
                };
                *truth.write().unwrap_or_else(|e| e.into_inner()) = state;
            });
        }
        Ok(Viewer {
            fields,
            envs: RwLock::new(envs),
            truth,
            worker: tokio::sync::Mutex::new(()),
            latest: [AtomicU64::new(0), AtomicU64::new(0)],
            whites: Mutex::new(HashMap::new()),
            uploads,
            n_uploads: AtomicU64::new(0),
            session: opts.session.clone(),
            token: opts.token.clone(),
        })
    }

    /// The laid-out fields.
    pub fn fields(&self) -> &Fields {
        &self.fields
    }

    /// The map named `name`.
    pub fn env(&self, name: &str) -> Option<Arc<EnvMap>> {
        self.envs
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, e)| e.clone())
    }

    fn env_names(&self) -> Vec<String> {
        self.envs
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .map(|(n, _)| n.clone())
            .collect()
    }

    /// Whether the ground truth is ready (waits up to `wait`).
    pub fn truth_ready(&self, wait: std::time::Duration) -> bool {
        let t0 = Instant::now();
        loop {
            match &*self.truth.read().unwrap_or_else(|e| e.into_inner()) {
                TruthState::Ready(_) => return true,
                TruthState::None(_) => return false,
                TruthState::Computing => {}
            }
            if t0.elapsed() >= wait {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Validates an uploaded map and adds it under a name derived from
    /// `name`; returns that name.
    pub fn add_upload(&self, name: &str, bytes: &[u8]) -> Result<String, WebError> {
        let ext = Path::new(name)
            .extension()
            .and_then(|x| x.to_str())
            .map(|x| x.to_ascii_lowercase())
            .filter(|x| x == "exr" || x == "hdr")
            .ok_or_else(|| {
                WebError::Refused(format!(
                    "upload {name:?} refused: environment maps must be .exr or .hdr files"
                ))
            })?;
        if bytes.is_empty() {
            return Err(WebError::Refused(format!(
                "upload {name:?} refused: the file is empty"
            )));
        }
        let n = self.n_uploads.fetch_add(1, Ordering::Relaxed);
        let path = self.uploads.join(format!("upload-{n}.{ext}"));
        std::fs::write(&path, bytes)
            .map_err(|e| WebError::Refused(format!("storing the upload: {e}")))?;
        let limits = hemi::Limits {
            max_pixels: UPLOAD_MAX_PIXELS,
            ..hemi::Limits::from_env()
        };
        let loaded = EnvMap::load_with(&path, &limits);
        let _ = std::fs::remove_file(&path);
        let env = loaded.map_err(|e| {
            // The message names the temporary file; the operator knows it
            // by the name they uploaded.
            let text = e.to_string().replace(&path.display().to_string(), name);
            WebError::Refused(format!("upload {name:?} refused: {text}"))
        })?;
        let stem = Path::new(name)
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| format!("upload-{n}.{ext}"));
        let mut label = format!("upload: {stem}");
        let mut envs = self.envs.write().unwrap_or_else(|e| e.into_inner());
        if envs.iter().any(|(n, _)| *n == label) {
            label = format!("upload {n}: {stem}");
        }
        envs.push((label.clone(), Arc::new(env)));
        Ok(label)
    }

    fn white(&self, key: &str, img: impl FnOnce() -> Option<RgbImage>) -> f32 {
        if let Some(w) = self
            .whites
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(key)
        {
            return *w;
        }
        let w = img().map_or(1.0, |i| pictures::white_level(&i, 0.99));
        self.whites
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(key.to_string(), w);
        w
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.uploads);
    }
}

/// The virtual lab's procedural environment maps, at [`LAB_MAP_SIZE`]
/// (none without the `sim` feature).
fn lab_maps() -> Result<Vec<(String, Arc<EnvMap>)>, WebError> {
    #[cfg(feature = "sim")]
    {
        vlab::envmaps::NAMES
            .iter()
            .map(|name| {
                vlab::envmaps::by_name(name, LAB_MAP_SIZE.0, LAB_MAP_SIZE.1)
                    .map(|env| (name.to_string(), Arc::new(env)))
                    .map_err(|e| WebError::Viewer(e.to_string()))
            })
            .collect()
    }
    #[cfg(not(feature = "sim"))]
    Ok(Vec::new())
}

/// The ground truth of the session configured by `config`, whose fields
/// are `camera` pixels wide and high; or why there is none.
fn truth_of_session(config: &Path, camera: (usize, usize)) -> Result<GroundTruth, String> {
    if !config.exists() {
        return Err(format!(
            "{}: no configuration, so no ground truth",
            config.display()
        ));
    }
    #[cfg(feature = "sim")]
    {
        let cfg = rig::RigConfig::load_session(config).map_err(|e| e.to_string())?;
        let cube = cfg.hemicube().map_err(|e| e.to_string())?;
        let lab = rig::backends::lab_of(&cfg, &cube)
            .map_err(|e| format!("no ground truth (not a virtual-lab session): {e}"))?;
        if (lab.transport.width(), lab.transport.height()) != camera {
            return Err("the virtual lab's camera differs from the fields'".into());
        }
        Ok(lab)
    }
    #[cfg(not(feature = "sim"))]
    {
        let _ = camera;
        Err("this build has no virtual lab (the `sim` cargo feature), so no ground truth".into())
    }
}

/// The ground truth under `env`, turned by `rotation` radians and scaled
/// by `exposure`.
fn render_truth(
    truth: &GroundTruth,
    env: &EnvMap,
    rotation: f64,
    exposure: f64,
) -> Result<RgbImage, String> {
    #[cfg(feature = "sim")]
    {
        truth
            .transport
            .ground_truth(env, rotation, exposure)
            .map_err(|e| e.to_string())
    }
    #[cfg(not(feature = "sim"))]
    {
        let _ = (env, rotation, exposure);
        match *truth {}
    }
}

/// A relight request's parameters.
#[derive(Clone, Debug)]
pub struct View {
    /// Environment map name.
    pub env: String,
    /// Rotation about the vertical axis, degrees.
    pub rotation_deg: f64,
    /// Exposure in stops (the relight's linear factor is `2^stops`).
    pub stops: f64,
    /// The sides relit (empty: all).
    pub sides: Vec<Side>,
}

impl View {
    fn from_query(q: &HashMap<String, String>, default_env: &str) -> Result<View, String> {
        let num = |k: &str, default: f64, lo: f64, hi: f64| -> Result<f64, String> {
            match q.get(k).map(|s| s.trim()).filter(|s| !s.is_empty()) {
                None => Ok(default),
                Some(s) => s
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && (lo..=hi).contains(v))
                    .ok_or_else(|| format!("{k}={s:?}: expected a number in [{lo}, {hi}]")),
            }
        };
        let sides = match q.get("sides").map(|s| s.trim()).filter(|s| !s.is_empty()) {
            None => Vec::new(),
            Some(list) => list
                .split(',')
                .map(|s| s.parse::<Side>().map_err(|e| format!("sides: {e}")))
                .collect::<Result<_, _>>()?,
        };
        Ok(View {
            env: q
                .get("env")
                .cloned()
                .unwrap_or_else(|| default_env.to_string()),
            rotation_deg: num("rot", 0.0, -3600.0, 3600.0)?,
            stops: num("stops", 0.0, -20.0, 20.0)?,
            sides,
        })
    }

    fn key(&self) -> String {
        let mut s: Vec<&str> = self.sides.iter().map(|s| s.name()).collect();
        s.sort();
        format!("{}|{}", self.env, s.join(","))
    }
}

/// The viewer's routes.
pub fn router(viewer: Arc<Viewer>, gate: Gate) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/relight.png", get(relit_png))
        .route("/relight.exr", get(relit_exr))
        .route("/truth.png", get(truth_png))
        .route(
            "/upload",
            post(upload).layer(DefaultBodyLimit::max(UPLOAD_MAX_BYTES)),
        )
        .with_state(viewer)
        .layer(axum::middleware::from_fn_with_state(
            Arc::new(gate),
            access::guard,
        ))
}

/// Serves the viewer on `listener` until the task is dropped.
pub async fn serve(listener: tokio::net::TcpListener, viewer: Arc<Viewer>, gate: Gate) {
    let app = router(viewer, gate).into_make_service_with_connect_info::<SocketAddr>();
    if let Err(e) = axum::serve(listener, app).await {
        tracing::error!("viewer server stopped: {e}");
    }
}

/// The answer to a request a newer one replaced before it was computed:
/// no content (not an error: the page simply waits for the newer one).
fn superseded() -> HttpResponse {
    (
        StatusCode::NO_CONTENT,
        [(
            header::HeaderName::from_static("x-superseded"),
            "a newer request replaced this one",
        )],
    )
        .into_response()
}

fn error(status: StatusCode, message: String) -> HttpResponse {
    (
        status,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        message,
    )
        .into_response()
}

/// What one relight (or truth) request produced.
enum Relit {
    Image(RgbImage, f32, f64),
    Superseded,
}

const KIND_RELIGHT: usize = 0;
const KIND_TRUTH: usize = 1;

async fn render(
    viewer: &Arc<Viewer>,
    kind: usize,
    view: View,
) -> Result<Relit, (StatusCode, String)> {
    let seq = viewer.latest[kind].fetch_add(1, Ordering::SeqCst) + 1;
    let _turn = viewer.worker.lock().await;
    if viewer.latest[kind].load(Ordering::SeqCst) != seq {
        return Ok(Relit::Superseded);
    }
    let env = viewer.env(&view.env).ok_or_else(|| {
        (
            StatusCode::NOT_FOUND,
            format!("no environment map {:?}", view.env),
        )
    })?;
    let v = viewer.clone();
    tokio::task::spawn_blocking(move || {
        let t0 = Instant::now();
        let exposure = 2f64.powf(view.stops);
        let img = if kind == KIND_RELIGHT {
            v.fields
                .relight(&view.sides, &env, view.rotation_deg, exposure)
                .map_err(|e| (StatusCode::BAD_REQUEST, e.to_string()))?
        } else {
            // Rendered under the read lock: the state is written once, when
            // the precomputation ends, so no reader waits on another.
            match &*v.truth.read().unwrap_or_else(|e| e.into_inner()) {
                TruthState::Ready(truth) => {
                    render_truth(truth, &env, view.rotation_deg.to_radians(), exposure)
                        .map_err(|e| (StatusCode::BAD_REQUEST, e))?
                }
                TruthState::Computing => {
                    return Err((
                        StatusCode::SERVICE_UNAVAILABLE,
                        "the ground truth is still being precomputed".into(),
                    ))
                }
                TruthState::None(why) => return Err((StatusCode::NOT_FOUND, why.clone())),
            }
        };
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        // Both pictures scale to the relit one's white at rotation 0 and
        // exposure 0, so the exposure slider and the comparison mean
        // something.
        let white = v.white(&view.key(), || {
            v.fields.relight(&view.sides, &env, 0.0, 1.0).ok()
        });
        Ok(Relit::Image(img, white, ms))
    })
    .await
    .map_err(|e| (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
}

async fn relit_png(
    State(viewer): State<Arc<Viewer>>,
    Query(q): Query<HashMap<String, String>>,
) -> HttpResponse {
    picture(viewer, q, KIND_RELIGHT).await
}

async fn truth_png(
    State(viewer): State<Arc<Viewer>>,
    Query(q): Query<HashMap<String, String>>,
) -> HttpResponse {
    picture(viewer, q, KIND_TRUTH).await
}

async fn picture(viewer: Arc<Viewer>, q: HashMap<String, String>, kind: usize) -> HttpResponse {
    let default = viewer.env_names().first().cloned().unwrap_or_default();
    let view = match View::from_query(&q, &default) {
        Ok(v) => v,
        Err(e) => return error(StatusCode::BAD_REQUEST, e),
    };
    let stops = view.stops;
    match render(&viewer, kind, view).await {
        Ok(Relit::Image(img, white, ms)) => {
            // The exposure is in the linear image already.
            match pictures::png(&pictures::display_linear(&img, white, 0.0)) {
                Ok(bytes) => (
                    [
                        (header::CONTENT_TYPE, "image/png".to_string()),
                        (header::CACHE_CONTROL, "no-store".to_string()),
                        (
                            header::HeaderName::from_static("x-relight-ms"),
                            format!("{ms:.2}"),
                        ),
                        (
                            header::HeaderName::from_static("x-stops"),
                            format!("{stops}"),
                        ),
                    ],
                    bytes,
                )
                    .into_response(),
                Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
            }
        }
        Ok(Relit::Superseded) => superseded(),
        Err((status, e)) => error(status, e),
    }
}

async fn relit_exr(
    State(viewer): State<Arc<Viewer>>,
    Query(q): Query<HashMap<String, String>>,
) -> HttpResponse {
    let default = viewer.env_names().first().cloned().unwrap_or_default();
    let view = match View::from_query(&q, &default) {
        Ok(v) => v,
        Err(e) => return error(StatusCode::BAD_REQUEST, e),
    };
    match render(&viewer, KIND_RELIGHT, view).await {
        Ok(Relit::Image(img, _, _)) => {
            let n = viewer.n_uploads.fetch_add(1, Ordering::Relaxed);
            let path = viewer.uploads.join(format!("relit-{n}.exr"));
            let bytes = img
                .write_exr(&path, hemi::image::ExrPrecision::F32)
                .map_err(|e| e.to_string())
                .and_then(|()| std::fs::read(&path).map_err(|e| e.to_string()));
            let _ = std::fs::remove_file(&path);
            match bytes {
                Ok(b) => ([(header::CONTENT_TYPE, "image/x-exr")], b).into_response(),
                Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e),
            }
        }
        Ok(Relit::Superseded) => superseded(),
        Err((status, e)) => error(status, e),
    }
}

async fn upload(
    State(viewer): State<Arc<Viewer>>,
    Query(q): Query<HashMap<String, String>>,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> HttpResponse {
    let name = q.get("name").cloned().unwrap_or_else(|| "upload".into());
    let bytes = match body {
        Ok(b) => b,
        Err(e) => {
            let message = if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                format!(
                    "upload {name:?} refused: larger than {} MiB",
                    UPLOAD_MAX_BYTES >> 20
                )
            } else {
                format!("upload {name:?} refused: {e}")
            };
            tracing::warn!("{message}");
            return (
                e.status(),
                axum::Json(serde_json::json!({ "ok": false, "error": message })),
            )
                .into_response();
        }
    };
    let v = viewer.clone();
    let result = tokio::task::spawn_blocking(move || v.add_upload(&name, &bytes))
        .await
        .unwrap_or_else(|e| Err(WebError::Refused(e.to_string())));
    match result {
        Ok(label) => axum::Json(serde_json::json!({ "ok": true, "env": label })).into_response(),
        Err(e) => {
            let message = e.to_string();
            tracing::warn!("{message}");
            (
                StatusCode::BAD_REQUEST,
                axum::Json(serde_json::json!({ "ok": false, "error": message })),
            )
                .into_response()
        }
    }
}

/// The viewer page's script: one relight request in flight, the newest
/// settings sent when it returns (stale ones are never sent), uploads
/// validated by size before they are sent. Reads the token and the upload
/// limit from the page's `data-` attributes.
const VIEWER_SCRIPT: &str = r#"
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const token = document.body.dataset.token;
  let inFlight = false, pending = false, done = 0;
  function query() {
    const sides = Array.from(document.querySelectorAll("input.side:checked")).map((c) => c.value);
    return "env=" + encodeURIComponent($("env").value) + "&rot=" + $("rot").value +
      "&stops=" + $("stops").value + "&sides=" + sides.join(",");
  }
  async function show(img, url) {
    const r = await fetch(url);
    if (r.status === 204) return null;
    if (!r.ok) { img.removeAttribute("src"); img.alt = await r.text(); return null; }
    const b = await r.blob();
    const old = img.src;
    img.src = URL.createObjectURL(b);
    if (old.startsWith("blob:")) URL.revokeObjectURL(old);
    return r.headers.get("x-relight-ms");
  }
  async function update() {
    if (inFlight) { pending = true; return; }
    inFlight = true; pending = false;
    $("rot-out").textContent = $("rot").value;
    $("stops-out").textContent = $("stops").value;
    const q = query();
    try {
      const ms = await show($("relit"), "/relight.png?" + q);
      if ($("truth")) await show($("truth"), "/truth.png?" + q);
      done += 1;
      document.body.dataset.updates = String(done);
      document.body.dataset.query = q;
      if (ms) $("timing").textContent = "relit in " + ms + " ms";
    } finally {
      inFlight = false;
      if (pending) update(); else document.body.dataset.idle = "1";
    }
  }
  window.viewerUpdate = () => { document.body.dataset.idle = ""; update(); };
  for (const id of ["rot", "stops", "env"]) $(id).addEventListener("input", window.viewerUpdate);
  for (const c of document.querySelectorAll("input.side")) c.addEventListener("change", window.viewerUpdate);
  $("upload").addEventListener("change", async () => {
    const f = $("upload").files[0];
    if (!f) return;
    let text, ok = false;
    if (f.size > Number(document.body.dataset.maxBytes)) {
      text = "upload " + JSON.stringify(f.name) + " refused: larger than " + document.body.dataset.maxMib + " MiB";
    } else {
      try {
        const r = await fetch("/upload?token=" + token + "&name=" + encodeURIComponent(f.name), { method: "POST", body: f });
        const j = await r.json();
        ok = j.ok;
        text = j.ok ? "loaded " + j.env : j.error;
        if (j.ok) {
          const o = document.createElement("option"); o.value = j.env; o.textContent = j.env;
          $("env").appendChild(o); $("env").value = j.env; window.viewerUpdate();
        }
      } catch (e) { text = "upload refused: " + e; }
    }
    $("message").textContent = text;
    $("message").className = ok ? "msg" : "error";
    document.body.dataset.uploaded = String(Number(document.body.dataset.uploaded || 0) + 1);
  });
  document.body.dataset.idle = "1";
})();
"#;

async fn page(
    State(viewer): State<Arc<Viewer>>,
    Query(q): Query<HashMap<String, String>>,
) -> HttpResponse {
    let names = viewer.env_names();
    let default = names.first().cloned().unwrap_or_default();
    let view = View::from_query(&q, &default).unwrap_or(View {
        env: default,
        rotation_deg: 0.0,
        stops: 0.0,
        sides: Vec::new(),
    });
    let token = q
        .get("token")
        // Only a valid token is put back into the page.
        .filter(|t| viewer.token.matches(Some(t)))
        .cloned()
        .unwrap_or_default();
    let mut options = String::new();
    for n in &names {
        let _ = write!(
            options,
            "<option value=\"{}\"{}>{}</option>",
            esc(n),
            if *n == view.env { " selected" } else { "" },
            esc(n)
        );
    }
    let mut sides = String::new();
    for (side, path) in &viewer.fields.sides {
        let on = view.sides.is_empty() || view.sides.contains(side);
        let _ = write!(
            sides,
            "<label title=\"{}\"><input type=\"checkbox\" class=\"side\" value=\"{}\"{}> {}</label> ",
            esc(&path.display().to_string()),
            side.name(),
            if on { " checked" } else { "" },
            side.name()
        );
    }
    let (truth, has_truth) = match &*viewer.truth.read().unwrap_or_else(|e| e.into_inner()) {
        TruthState::Ready(_) => (
            "ground truth: the virtual lab's transport under the same map".to_string(),
            true,
        ),
        TruthState::Computing => (
            "ground truth: being precomputed (reload in a moment)".to_string(),
            false,
        ),
        TruthState::None(why) => (format!("no ground truth: {why}"), false),
    };
    let query = format!(
        "env={}&rot={}&stops={}",
        super::dashboard::url_encode(&view.env),
        view.rotation_deg,
        view.stops
    );
    let body = format!(
        r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><link rel="icon" href="data:,"><title>rigd view: {session}</title>
<style>{STYLE}</style></head>
<body data-token="{token}" data-max-bytes="{max_bytes}" data-max-mib="{max_mib}">
<h1>Relighting <code>{session}</code></h1>
<form id="view" method="get" action="/">
<input type="hidden" name="token" value="{token}">
<p>environment <select name="env" id="env">{options}</select>
 fields {sides}</p>
<p>rotation <input type="range" name="rot" id="rot" min="-180" max="180" step="1" value="{rot}"> <output id="rot-out">{rot}</output>&deg;
 exposure <input type="range" name="stops" id="stops" min="-8" max="8" step="0.25" value="{stops}"> <output id="stops-out">{stops}</output> stops
 <noscript><button type="submit">relight</button></noscript></p>
</form>
<p>upload a map (.exr or .hdr, at most {max_mib} MiB): <input type="file" id="upload" accept=".exr,.hdr"></p>
<p id="message" class="msg">{truth}</p>
<table><tr><th>relit</th><th>truth</th></tr>
<tr><td><img class="pic" id="relit" src="/relight.png?{query}" alt="relit" width="{w2}"></td>
<td>{truth_cell}</td></tr></table>
<p id="timing"></p>
<script>{VIEWER_SCRIPT}</script>
</body></html>"#,
        session = esc(&viewer.session.display().to_string()),
        token = esc(&token),
        rot = view.rotation_deg,
        stops = view.stops,
        max_mib = UPLOAD_MAX_BYTES >> 20,
        max_bytes = UPLOAD_MAX_BYTES,
        w2 = (viewer.fields.camera.0 * 3).clamp(320, 480),
        truth_cell = if has_truth {
            format!(
                "<img class=\"pic\" id=\"truth\" src=\"/truth.png?{query}\" alt=\"ground truth\" width=\"{}\">",
                (viewer.fields.camera.0 * 3).clamp(320, 480)
            )
        } else {
            "-".to_string()
        },
    );
    Html(body).into_response()
}
