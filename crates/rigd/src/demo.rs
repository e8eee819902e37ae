//! The demo (`rigd demo --out DIR`): a whole simulated scan driven through
//! the daemon's control socket as an operator would, ending in re-lit
//! pictures, a contact sheet and a report.
//!
//! The daemon runs as its own process on the embedded configuration
//! (`config/demo.toml`): all four sides of the simulated lab. The demo is
//! its operator: it starts the capture, and whenever a side is awaited it
//! moves the simulated monitor there and confirms through the socket. Each
//! side's merge and fit run as worker processes. Then the fields re-light
//! the scene under the virtual lab's procedural environment maps, and each
//! picture is compared with the virtual lab's ground truth under the same
//! map ([`vlab::Transport::ground_truth`] of the transport the simulated
//! camera photographed through, precomputed here from the same
//! configuration while the capture runs), overall and per material class
//! ([`vlab::Transport::materials`]).

use crate::control::Client;
use crate::engine::RunState;
use crate::protocol::{Request, Response};
use crate::status::{format_duration, DaemonStatus};
use hemi::{EnvMap, RgbImage, Side};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The embedded rig configuration of the demo.
pub const DEMO_CONFIG: &str = include_str!("../../../config/demo.toml");

/// Environment maps the demo re-lights under (the virtual lab's names).
pub const ENV_MAPS: [&str; 3] = ["sky", "studio", "interior"];

/// One material class's error: `(material, pixels, relative RMS error)`.
pub type MaterialError = (vlab::Material, usize, f64);

/// What the demo measured.
#[derive(Clone, Debug)]
pub struct DemoReport {
    /// Photographs taken.
    pub photographs: u64,
    /// Camera time on the camera's (virtual) clock, seconds.
    pub camera_s: f64,
    /// Wall seconds of the capture (daemon start to last side captured).
    pub capture_wall_s: f64,
    /// Wall seconds each side's workers (merge + fit) took.
    pub worker_s: Vec<(Side, f64)>,
    /// Per environment map: relative RMS error of the re-lit picture
    /// against ground truth, after one global scale.
    pub relit_error: Vec<(String, f64)>,
    /// Per environment map, per material class seen by the camera (pixel
    /// count, relative RMS error under the map's global scale).
    pub material_error: Vec<(String, Vec<MaterialError>)>,
    /// Wall seconds of each phase, in order.
    pub phases: Vec<(String, f64)>,
    /// Wall seconds of the whole demo.
    pub total_wall_s: f64,
    /// The markdown report's path.
    pub report_path: PathBuf,
    /// The HTML report's path (`index.html`, opens from the file system).
    pub html_path: PathBuf,
}

/// Why the demo stopped, naming the file, request or side concerned.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// A file or directory of the output cannot be cleared, created or
    /// written.
    #[error("cannot {action} {}: {source}", path.display())]
    File {
        /// `clear`, `create` or `write`.
        action: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The daemon's process cannot be started.
    #[error("cannot start {}: {source}", exe.display())]
    Start {
        /// The `rigd` executable.
        exe: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// The daemon exited before its socket answered.
    #[error("the daemon exited at start ({status}); see {}", log.display())]
    DaemonExited {
        /// How it exited.
        status: std::process::ExitStatus,
        /// Its log.
        log: PathBuf,
    },
    /// The daemon's socket did not answer within a minute.
    #[error("the daemon's socket {} never appeared", socket.display())]
    NoSocket {
        /// The socket's path.
        socket: PathBuf,
    },
    /// Talking to the daemon failed.
    #[error(transparent)]
    Control(#[from] crate::control::ControlError),
    /// The daemon refused a request of the demo's operator.
    #[error("{request} refused: {reason}")]
    Refused {
        /// The request (`start`, `confirm-side left`).
        request: String,
        /// The daemon's reason.
        reason: String,
    },
    /// A status request was answered without a status.
    #[error("the daemon sent no status")]
    NoStatus,
    /// The capture stopped before all sides were captured.
    #[error("capture ended {state}: {error}")]
    CaptureEnded {
        /// The engine's final state.
        state: &'static str,
        /// The engine's last error.
        error: String,
    },
    /// Capture and workers did not finish within the demo's deadline.
    #[error("the demo capture did not finish in {} s:\n{report}", CAPTURE_DEADLINE.as_secs())]
    Timeout {
        /// The daemon's status report at the deadline.
        report: String,
    },
    /// A side's merge or fit worker failed.
    #[error("worker of side {side} failed: {reason}")]
    WorkerFailed {
        /// The side.
        side: Side,
        /// The worker's error.
        reason: String,
    },
    /// The thread computing the ground truth's transport panicked.
    #[error("the ground-truth precomputation panicked")]
    TruthPanicked,
    /// The embedded configuration is not valid.
    #[error(transparent)]
    Config(#[from] rig::ConfigError),
    /// The virtual lab of the ground truth cannot be built.
    #[error(transparent)]
    Lab(#[from] rig::backends::BackendError),
    /// The captured dataset cannot be read.
    #[error(transparent)]
    Dataset(#[from] hemi::Error),
    /// A side's reflectance field cannot be read.
    #[error("reflectance field: {source}")]
    Field {
        /// The field file.
        path: PathBuf,
        /// What went wrong (naming the file).
        source: fit::Error,
    },
    /// The ground truth's camera is not the dataset's.
    #[error("the ground truth's camera ({}x{}) differs from the dataset's ({}x{})", truth.0, truth.1, dataset.0, dataset.1)]
    CameraMismatch {
        /// The ground truth's picture size.
        truth: (usize, usize),
        /// The dataset's camera size.
        dataset: (usize, usize),
    },
    /// An environment map of the virtual lab cannot be made.
    #[error("environment map {map}: {source}")]
    EnvMap {
        /// The map's name.
        map: &'static str,
        /// What went wrong.
        source: vlab::Error,
    },
    /// The ground truth under a map cannot be computed.
    #[error("ground truth under {map}: {source}")]
    Truth {
        /// The map's name.
        map: &'static str,
        /// What went wrong.
        source: vlab::Error,
    },
    /// The fields cannot be relit under a map, or the picture not written.
    #[error("relighting under {map}: {source}")]
    Relight {
        /// The map's name.
        map: &'static str,
        /// What went wrong.
        source: fit::Error,
    },
    /// A picture of the report cannot be written.
    #[error("cannot write {}: {source}", path.display())]
    Picture {
        /// The picture's file.
        path: PathBuf,
        /// What went wrong.
        source: image::ImageError,
    },
    /// A picture of a side (merged preview, field summary) cannot be made.
    #[error(transparent)]
    Web(#[from] crate::web::WebError),
}

/// How long capture and workers may take before the demo gives up.
const CAPTURE_DEADLINE: Duration = Duration::from_secs(600);

fn file_error(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> DemoError {
    let path = path.to_path_buf();
    move |source| DemoError::File {
        action,
        path,
        source,
    }
}

fn write_file(path: &Path, contents: impl AsRef<[u8]>) -> Result<(), DemoError> {
    std::fs::write(path, contents).map_err(file_error("write", path))
}

fn save_picture(picture: &image::RgbImage, path: &Path) -> Result<(), DemoError> {
    picture.save(path).map_err(|source| DemoError::Picture {
        path: path.to_path_buf(),
        source,
    })
}

/// The daemon's process, killed if the demo ends early.
struct DaemonChild(Child);

impl DaemonChild {
    /// Asks the daemon to stop (SIGTERM, as systemd would) and waits.
    fn stop(mut self) {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.0.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
        let _ = self.0.wait();
    }
}

impl Drop for DaemonChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs the demo into `out`, using `exe` (the `rigd` binary) for the daemon
/// and its worker steps.
pub fn run(out: &Path, exe: &Path) -> Result<DemoReport, DemoError> {
    let t0 = Instant::now();
    // Precomputed while the capture runs.
    let truth_lab = std::thread::spawn(ground_truth_lab);
    let session = out.join("session");
    let socket = session.join("rigd.sock");
    let mut daemon = start_daemon(out, &session, &socket, exe)?;
    let mut client = connect(&socket, &mut daemon.0, &out.join("rigd.log"))?;
    let (status, capture_wall_s) = operate(&mut client, t0)?;
    daemon.stop();

    let captured_s = t0.elapsed().as_secs_f64();
    let t_wait = Instant::now();
    let (lab, truth_precompute_s) = truth_lab.join().map_err(|_| DemoError::TruthPanicked)??;
    let waited_s = t_wait.elapsed().as_secs_f64();
    let t_relight = Instant::now();
    let (relit_error, material_error) = relight_all(out, &session, &lab.transport)?;
    let relight_s = t_relight.elapsed().as_secs_f64();
    let capture_s = capture_wall_s.unwrap_or(captured_s);
    let phases = vec![
        (
            "capture (daemon start to last photograph)".to_string(),
            capture_s,
        ),
        (
            "last merge + fit workers after capture".to_string(),
            captured_s - capture_s,
        ),
        (
            format!(
                "ground-truth transport (precompute {truth_precompute_s:.1} s, alongside capture)"
            ),
            waited_s,
        ),
        ("relight, ground truth, pictures".to_string(), relight_s),
    ];
    for (name, secs) in &phases {
        tracing::info!(phase = %name, seconds = format!("{secs:.1}"), "demo phase");
        eprintln!("phase: {name}: {secs:.1} s");
    }
    let report = DemoReport {
        photographs: status.engine.photographs_done,
        camera_s: status.engine.camera_elapsed_s,
        capture_wall_s: capture_wall_s.unwrap_or_else(|| t0.elapsed().as_secs_f64()),
        worker_s: status
            .workers
            .iter()
            .map(|w| (w.side, w.elapsed_s))
            .collect(),
        relit_error,
        material_error,
        phases,
        total_wall_s: t0.elapsed().as_secs_f64(),
        report_path: out.join("report.md"),
        html_path: out.join("index.html"),
    };
    write_file(&report.report_path, markdown(&report))?;
    let side_html = side_pictures(out, &session)?;
    write_file(&report.html_path, html(&report, &side_html))?;
    Ok(report)
}

/// The transport the daemon's simulated camera photographs through: the
/// same configuration gives the same transport (seeded, deterministic).
/// Returns it with the seconds it took.
fn ground_truth_lab() -> Result<(std::sync::Arc<vlab::Lab>, f64), DemoError> {
    let t = Instant::now();
    let cfg = rig::RigConfig::from_toml_str(DEMO_CONFIG, Path::new("config/demo.toml"))?;
    let cube = cfg.hemicube()?;
    let lab = rig::backends::lab_of(&cfg, &cube)?;
    Ok((lab, t.elapsed().as_secs_f64()))
}

/// The daemon's settings for the demo: one side's workers at a time, the
/// merge and the fast fit as steps of this executable.
fn daemon_settings(exe: &Path) -> String {
    format!(
        "[workers]\nmax_parallel = 1\nsteps = [\n  {{ name = \"merge\", command = [{exe:?}, \"merge-side\", \"--session\", \"{{session}}\", \"--side\", \"{{side}}\"] }},\n  {{ name = \"fit\", command = [{exe:?}, \"fit-side\", \"--dataset\", \"{{dataset}}\", \"--side\", \"{{side}}\", \"--method\", \"fast\", \"--out\", \"{{fields}}/{{side}}.rf\"] }},\n]\n",
        exe = exe.display().to_string()
    )
}

/// Clears the session, writes the rig's and the daemon's settings into
/// `out` and starts the daemon on them, its log in `out/rigd.log`.
fn start_daemon(
    out: &Path,
    session: &Path,
    socket: &Path,
    exe: &Path,
) -> Result<DaemonChild, DemoError> {
    if session.exists() {
        std::fs::remove_dir_all(session).map_err(file_error("clear", session))?;
    }
    std::fs::create_dir_all(session).map_err(file_error("create", session))?;
    let rig_toml = out.join("rig.toml");
    write_file(&rig_toml, DEMO_CONFIG)?;
    let daemon_toml = out.join("rigd.toml");
    write_file(&daemon_toml, daemon_settings(exe))?;
    let log_path = out.join("rigd.log");
    let log = std::fs::File::create(&log_path).map_err(file_error("create", &log_path))?;
    let child = Command::new(exe)
        .arg("run")
        .arg("--config")
        .arg(&rig_toml)
        .arg("--daemon-config")
        .arg(&daemon_toml)
        .arg("--session")
        .arg(session)
        .arg("--socket")
        .arg(socket)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .map_err(|source| DemoError::Start {
            exe: exe.to_path_buf(),
            source,
        })?;
    Ok(DaemonChild(child))
}

/// Sends `req`, refusing an answer that is not ok.
fn ask(client: &mut Client, req: Request, what: String) -> Result<Response, DemoError> {
    let r = client.request(&req)?;
    if !r.ok {
        return Err(DemoError::Refused {
            request: what,
            reason: r.error.unwrap_or_default(),
        });
    }
    Ok(r)
}

/// The demo's operator: starts the capture, moves and confirms every
/// awaited side, and waits until all four sides' workers are done.
/// Returns the last status and the capture's wall seconds from `t0`.
fn operate(client: &mut Client, t0: Instant) -> Result<(DaemonStatus, Option<f64>), DemoError> {
    ask(client, Request::Start, "start".into())?;
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40.cyan/blue} {pos}/{len} photographs {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut capture_wall_s = None;
    let deadline = Instant::now() + CAPTURE_DEADLINE;
    let status: DaemonStatus = loop {
        let r = ask(client, Request::Status, "status".into())?;
        let status = *r.status.ok_or(DemoError::NoStatus)?;
        bar.set_length(status.engine.photographs_total);
        bar.set_position(status.engine.photographs_done);
        bar.set_message(status.phase());
        if let Some(side) = status.engine.state.awaited_side() {
            // The simulated operator's hands, then the confirmation.
            ask(
                client,
                Request::SimMoveMonitor { side },
                format!("sim-move-monitor {side}"),
            )?;
            ask(
                client,
                Request::ConfirmSide { side },
                format!("confirm-side {side}"),
            )?;
            tracing::info!(%side, "monitor moved and confirmed");
        }
        match &status.engine.state {
            RunState::Failed { .. } | RunState::Stopped | RunState::Aborted => {
                return Err(DemoError::CaptureEnded {
                    state: status.engine.state.name(),
                    error: status.engine.last_error.clone().unwrap_or_default(),
                });
            }
            RunState::Finished if capture_wall_s.is_none() => {
                capture_wall_s = Some(t0.elapsed().as_secs_f64());
            }
            _ => {}
        }
        if status.all_done() && status.workers.len() == 4 {
            break status;
        }
        if Instant::now() > deadline {
            return Err(DemoError::Timeout {
                report: status.report(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    bar.finish_and_clear();
    if let Some(w) = status.workers.iter().find(|w| w.error.is_some()) {
        return Err(DemoError::WorkerFailed {
            side: w.side,
            reason: w.error.clone().unwrap_or_default(),
        });
    }
    Ok((status, capture_wall_s))
}

fn connect(socket: &Path, child: &mut Child, log: &Path) -> Result<Client, DemoError> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(Some(status)) = child.try_wait() {
            return Err(DemoError::DaemonExited {
                status,
                log: log.to_path_buf(),
            });
        }
        if let Ok(c) = Client::connect(socket) {
            return Ok(c);
        }
        if Instant::now() > deadline {
            return Err(DemoError::NoSocket {
                socket: socket.to_path_buf(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Per environment map: `(name, error)` overall and per material class.
type MapErrors = (Vec<(String, f64)>, Vec<(String, Vec<MaterialError>)>);

/// Re-lights the fields under each map, writes EXR + PNG per map (and its
/// ground truth) and the contact sheet, and returns each map's error
/// against the lab's ground truth, overall and per material.
fn relight_all(
    out: &Path,
    session: &Path,
    transport: &vlab::Transport,
) -> Result<MapErrors, DemoError> {
    let dataset = session.join("dataset");
    let manifest = hemi::DatasetManifest::load(&dataset)?;
    let fields: Vec<fit::ReflectanceField> = manifest
        .sides
        .iter()
        .map(|s| {
            let path = session.join("fields").join(format!("{}.rf", s.side));
            fit::ReflectanceField::load(&path).map_err(|source| DemoError::Field { path, source })
        })
        .collect::<Result<_, _>>()?;
    let cube = &manifest.geometry;
    let camera = (cube.camera.width as usize, cube.camera.height as usize);
    if (transport.width(), transport.height()) != camera {
        return Err(DemoError::CameraMismatch {
            truth: (transport.width(), transport.height()),
            dataset: camera,
        });
    }
    let relit_dir = out.join("relit");
    std::fs::create_dir_all(&relit_dir).map_err(file_error("create", &relit_dir))?;
    let mut maps = Vec::new();
    let mut errors = Vec::new();
    let mut by_material = Vec::new();
    for map in ENV_MAPS {
        let env = vlab::envmaps::by_name(map, 128, 64)
            .map_err(|source| DemoError::EnvMap { map, source })?;
        let relit = |source: fit::Error| DemoError::Relight { map, source };
        let img = fit::relight::relight(&fields, cube, &env, 0.0, 1.0).map_err(relit)?;
        fit::relight::write_relit(&img, &relit_dir.join(format!("{map}.exr"))).map_err(relit)?;
        let gt = transport
            .ground_truth(&env, 0.0, 1.0)
            .map_err(|source| DemoError::Truth { map, source })?;
        fit::relight::write_relit(&gt, &relit_dir.join(format!("{map}-truth.exr")))
            .map_err(relit)?;
        let truth: Vec<[f64; 3]> = gt.data.iter().map(|p| p.map(f64::from)).collect();
        errors.push((map.to_string(), relative_error(&img, &truth)));
        by_material.push((
            map.to_string(),
            material_errors(&img, &truth, transport.materials()),
        ));
        maps.push((img, env));
    }
    let items: Vec<(RgbImage, &EnvMap)> = maps.iter().map(|(i, e)| (i.clone(), e)).collect();
    let sheet = fit::relight::contact_sheet(&items, ENV_MAPS.len());
    save_picture(&sheet, &out.join("contact-sheet.png"))?;
    save_picture(&transport.material_picture(), &out.join("materials.png"))?;
    Ok((errors, by_material))
}

/// Relative RMS error per material class of `materials` (one per pixel),
/// under the global scale of [`relative_error`]: `(material, pixels,
/// error)` for every class that some pixel shows and the truth lights.
pub fn material_errors(
    img: &RgbImage,
    truth: &[[f64; 3]],
    materials: &[vlab::Material],
) -> Vec<MaterialError> {
    let scale = best_scale(img, truth);
    let mut out = Vec::new();
    for m in vlab::Material::ALL {
        let (mut err, mut norm, mut n) = (0.0, 0.0, 0);
        for ((p, t), _) in img
            .data
            .iter()
            .zip(truth)
            .zip(materials)
            .filter(|(_, &pm)| pm == m)
        {
            n += 1;
            for k in 0..3 {
                let d = scale * f64::from(p[k]) - t[k];
                err += d * d;
                norm += t[k] * t[k];
            }
        }
        if n > 0 && norm > 0.0 {
            out.push((m, n, (err / norm).sqrt()));
        }
    }
    out
}

use vlab::grade::best_scale;
pub use vlab::grade::relative_error;

/// The report as markdown.
pub fn markdown(r: &DemoReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Demo: a simulated four-side scan\n");
    let _ = writeln!(s, "| measure | value |\n|---|---|");
    let _ = writeln!(s, "| photographs | {} |", r.photographs);
    let _ = writeln!(
        s,
        "| camera time (virtual clock) | {} ({:.2} camera hours) |",
        format_duration(r.camera_s),
        r.camera_s / 3600.0
    );
    let _ = writeln!(s, "| capture wall time | {:.1} s |", r.capture_wall_s);
    for (side, t) in &r.worker_s {
        let _ = writeln!(s, "| merge + fit of {side} (wall) | {t:.2} s |");
    }
    for (name, t) in &r.phases {
        let _ = writeln!(s, "| phase: {name} | {t:.1} s |");
    }
    let _ = writeln!(s, "| whole demo (wall) | {:.1} s |\n", r.total_wall_s);
    let _ = writeln!(
        s,
        "Relit error against ground truth (relative RMS after one global scale):\n"
    );
    let _ = writeln!(s, "| environment map | error |\n|---|---|");
    for (name, e) in &r.relit_error {
        let _ = writeln!(s, "| {name} | {:.1} % |", 100.0 * e);
    }
    let _ = writeln!(
        s,
        "\nPer material class (what each camera pixel sees first; pixels, error):\n"
    );
    let _ = writeln!(
        s,
        "| environment map | material | pixels | error |\n|---|---|---|---|"
    );
    for (name, list) in &r.material_error {
        for (m, n, e) in list {
            let _ = writeln!(s, "| {name} | {m} | {n} | {:.1} % |", 100.0 * e);
        }
    }
    let _ = writeln!(
        s,
        "\nPictures: `relit/<map>.png` (and `-truth`), `contact-sheet.png`, `materials.png` (the \
         material classes). The simulated camera photographs through the virtual lab (light \
         transport of its default scene, CRT, DSLR); the ground truth is the same transport under \
         each map projected onto the monitors."
    );
    s
}

/// Per side: the merged HDR previews of patch 0 (tone-mapped), the fit's
/// model histogram and residual map, written under `<out>/html/`; returns
/// their HTML.
fn side_pictures(out: &Path, session: &Path) -> Result<String, DemoError> {
    use crate::web::{esc, pictures};
    let dir = out.join("html");
    std::fs::create_dir_all(&dir).map_err(file_error("create", &dir))?;
    let dataset = session.join("dataset");
    let manifest = hemi::DatasetManifest::load(&dataset)?;
    let mut h = String::new();
    for entry in &manifest.sides {
        let side = entry.side;
        let _ = write!(
            h,
            "<h3>Side {}</h3><p>merged HDR, patch 0 (tone-mapped): ",
            side.name()
        );
        for pattern in manifest.pattern_set.patterns() {
            let src = dataset.join(hemi::DatasetManifest::image_relpath(side, 0, pattern));
            if !src.exists() {
                continue;
            }
            let name = format!("{}-{}.png", side.name(), pattern.name());
            save_picture(&pictures::hdr_preview(&src)?, &dir.join(&name))?;
            let _ = write!(
                h,
                "<img src=\"html/{name}\" title=\"{p}\" alt=\"{p}\" width=\"120\"> ",
                p = esc(&pattern.name())
            );
        }
        h += "</p>";
        let field = session.join("fields").join(format!("{}.rf", side.name()));
        let f = pictures::field_summary(&field)?;
        let name = format!("{}-residual.png", side.name());
        save_picture(&f.residual_map, &dir.join(&name))?;
        let counts: Vec<u64> = f.models.iter().map(|(_, c)| *c).collect();
        let labels: Vec<String> = f.models.iter().map(|(n, _)| n.clone()).collect();
        let _ = write!(
            h,
            "<p>fit models (entries): {}<br>residual map (max {:.3e}): <img src=\"html/{name}\" alt=\"residual map\" width=\"240\"></p>",
            pictures::bars_svg(&counts, &labels, 280, 80),
            f.residual_max
        );
    }
    Ok(h)
}

/// The report as one HTML page that opens from the file system (pictures
/// by relative path, plots as inline SVG).
pub fn html(r: &DemoReport, side_html: &str) -> String {
    use crate::web::{esc, pictures, STYLE};
    let mut s = String::new();
    let _ = write!(
        s,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Demo: a simulated four-side scan</title><style>{STYLE} img {{ image-rendering: pixelated; }}</style></head><body><h1>Demo: a simulated four-side scan</h1>"
    );
    s += "<h2>Run</h2><table>";
    let row = |s: &mut String, k: &str, v: String| {
        let _ = write!(s, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
    };
    row(&mut s, "photographs", r.photographs.to_string());
    row(
        &mut s,
        "camera time (virtual clock)",
        format!(
            "{} ({:.2} camera hours)",
            format_duration(r.camera_s),
            r.camera_s / 3600.0
        ),
    );
    row(
        &mut s,
        "capture wall time",
        format!("{:.1} s", r.capture_wall_s),
    );
    for (side, t) in &r.worker_s {
        row(
            &mut s,
            &format!("merge + fit of {side} (wall)"),
            format!("{t:.2} s"),
        );
    }
    for (name, t) in &r.phases {
        row(&mut s, &format!("phase: {name}"), format!("{t:.1} s"));
    }
    row(
        &mut s,
        "whole demo (wall)",
        format!("{:.1} s", r.total_wall_s),
    );
    s += "</table>";
    s += "<h2>Relit beside the ground truth</h2><p>Relative RMS error after one global scale. The ground truth is the virtual lab's light transport under the same map projected onto the monitors.</p><table><tr><th>map</th><th>relit</th><th>truth</th><th>error</th></tr>";
    for (name, e) in &r.relit_error {
        let _ = write!(
            s,
            "<tr><td>{n}</td><td><img src=\"relit/{n}.png\" alt=\"{n} relit\" width=\"320\"></td><td><img src=\"relit/{n}-truth.png\" alt=\"{n} truth\" width=\"320\"></td><td>{:.1} %</td></tr>",
            100.0 * e,
            n = esc(name)
        );
    }
    s += "</table>";
    let per_map: Vec<u64> = r
        .relit_error
        .iter()
        .map(|(_, e)| (1000.0 * e).round() as u64)
        .collect();
    let labels: Vec<String> = r
        .relit_error
        .iter()
        .map(|(n, e)| format!("{n} {:.1}%", 100.0 * e))
        .collect();
    let _ = write!(
        s,
        "<p>error per map:<br>{}</p>",
        pictures::bars_svg(&per_map, &labels, 360, 120)
    );
    s += "<h2>Per material class</h2><table><tr><th>map</th><th>material</th><th>pixels</th><th>error</th><th></th></tr>";
    for (name, list) in &r.material_error {
        for (m, n, e) in list {
            let width = (300.0 * e.min(1.0)).round();
            let _ = write!(
                s,
                "<tr><td>{}</td><td>{}</td><td>{n}</td><td>{:.1} %</td><td><svg width=\"300\" height=\"10\"><rect width=\"{width}\" height=\"10\" fill=\"#47a\"/></svg></td></tr>",
                esc(name),
                esc(&m.to_string()),
                100.0 * e
            );
        }
    }
    s += "</table><p><img src=\"materials.png\" alt=\"material classes\" width=\"320\"> material classes</p>";
    s += "<h2>Contact sheet</h2><p><img src=\"contact-sheet.png\" alt=\"contact sheet\"></p>";
    s += "<h2>Per side</h2>";
    s += side_html;
    s += "<h2>Live</h2><p>Turn the maps and compare with the truth in the browser: <code>rigd view --session session</code> (run from this directory; it prints the URL). The markdown form of this report is <a href=\"report.md\">report.md</a>.</p></body></html>";
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_html_report_shows_every_map_beside_its_truth() {
        let r = DemoReport {
            photographs: 888,
            camera_s: 3.5 * 3600.0,
            capture_wall_s: 8.0,
            worker_s: vec![(Side::Top, 1.5)],
            relit_error: vec![("sky".into(), 0.045), ("studio<x>".into(), 0.18)],
            material_error: vec![("sky".into(), vec![(vlab::Material::ALL[0], 10, 0.5)])],
            phases: vec![("capture".into(), 8.0)],
            total_wall_s: 11.0,
            report_path: PathBuf::from("report.md"),
            html_path: PathBuf::from("index.html"),
        };
        let page = html(&r, "<h3>Side top</h3>");
        assert!(page.contains("<img src=\"relit/sky.png\""), "{page}");
        assert!(page.contains("<img src=\"relit/sky-truth.png\""), "{page}");
        assert!(page.contains("4.5 %"), "{page}");
        assert!(page.contains("studio&lt;x&gt;"), "names are escaped");
        assert!(page.contains("contact-sheet.png") && page.contains("<svg"));
        assert!(page.contains("3h 30m 00s (3.50 camera hours)"), "{page}");
        assert!(page.contains("rigd view --session session"));
        assert!(page.contains("<h3>Side top</h3>"));
    }

    #[test]
    fn a_daemon_that_exits_at_start_points_to_its_log() {
        let dir = tempfile::tempdir().unwrap();
        let mut child = Command::new("false").spawn().unwrap();
        let log = dir.path().join("rigd.log");
        let err = connect(&dir.path().join("rigd.sock"), &mut child, &log)
            .err()
            .unwrap();
        assert!(matches!(err, DemoError::DaemonExited { .. }), "{err:?}");
        let text = err.to_string();
        assert!(
            text.starts_with("the daemon exited at start (exit status: 1)")
                && text.ends_with(&format!("see {}", log.display())),
            "{text}"
        );
    }

    #[test]
    fn a_file_that_cannot_be_written_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missing").join("report.md");
        let err = write_file(&path, "x").unwrap_err();
        assert_eq!(
            err.to_string(),
            format!(
                "cannot write {}: No such file or directory (os error 2)",
                path.display()
            )
        );
    }

    #[test]
    fn embedded_config_is_a_valid_rig_configuration() {
        let cfg =
            rig::RigConfig::from_toml_str(DEMO_CONFIG, Path::new("config/demo.toml")).unwrap();
        assert_eq!(cfg.capture.sides.len(), 4);
    }
}
