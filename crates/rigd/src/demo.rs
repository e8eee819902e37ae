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
//! picture is compared with the simulated camera model's own ground truth
//! under the same map.

use crate::control::Client;
use crate::engine::EngineState;
use crate::protocol::Request;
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
    /// Wall seconds of the whole demo.
    pub total_wall_s: f64,
    /// The markdown report's path.
    pub report_path: PathBuf,
}

struct DaemonChild(Child);

impl Drop for DaemonChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs the demo into `out`, using `exe` (the `rigd` binary) for the daemon
/// and its worker steps.
pub fn run(out: &Path, exe: &Path) -> Result<DemoReport, String> {
    let t0 = Instant::now();
    let session = out.join("session");
    if session.exists() {
        std::fs::remove_dir_all(&session)
            .map_err(|e| format!("cannot clear {}: {e}", session.display()))?;
    }
    std::fs::create_dir_all(&session)
        .map_err(|e| format!("cannot create {}: {e}", session.display()))?;
    let rig_toml = out.join("rig.toml");
    std::fs::write(&rig_toml, DEMO_CONFIG).map_err(|e| format!("{}: {e}", rig_toml.display()))?;
    let exe_s = exe.display().to_string();
    let daemon_toml = out.join("rigd.toml");
    std::fs::write(
        &daemon_toml,
        format!(
            "[workers]\nmax_parallel = 1\nsteps = [\n  {{ name = \"merge\", command = [{exe:?}, \"merge-side\", \"--session\", \"{{session}}\", \"--side\", \"{{side}}\"] }},\n  {{ name = \"fit\", command = [{exe:?}, \"fit-side\", \"--dataset\", \"{{dataset}}\", \"--side\", \"{{side}}\", \"--method\", \"fast\", \"--out\", \"{{fields}}/{{side}}.rf\"] }},\n]\n",
            exe = exe_s
        ),
    )
    .map_err(|e| format!("{}: {e}", daemon_toml.display()))?;
    let socket = session.join("rigd.sock");
    let log = std::fs::File::create(out.join("rigd.log")).map_err(|e| format!("rigd.log: {e}"))?;
    let child = Command::new(exe)
        .arg("run")
        .arg("--config")
        .arg(&rig_toml)
        .arg("--daemon-config")
        .arg(&daemon_toml)
        .arg("--session")
        .arg(&session)
        .arg("--socket")
        .arg(&socket)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
    let mut daemon = DaemonChild(child);
    let mut client = connect(&socket, &mut daemon.0)?;
    let ask = |client: &mut Client, req: Request| -> Result<crate::protocol::Response, String> {
        client.request(&req).map_err(|e| e.to_string())
    };
    let r = ask(&mut client, Request::Start)?;
    if !r.ok {
        return Err(format!("start refused: {}", r.error.unwrap_or_default()));
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40.cyan/blue} {pos}/{len} photographs {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut capture_wall_s = None;
    let deadline = Instant::now() + Duration::from_secs(600);
    let status: DaemonStatus = loop {
        let r = ask(&mut client, Request::Status)?;
        let status = *r.status.ok_or("the daemon sent no status")?;
        bar.set_length(status.engine.photographs_total);
        bar.set_position(status.engine.photographs_done);
        bar.set_message(status.engine.state.name());
        match &status.engine.state {
            EngineState::AwaitingSide { side } => {
                let side = *side;
                // The simulated operator's hands, then the confirmation.
                let r = ask(&mut client, Request::SimMoveMonitor { side })?;
                if !r.ok {
                    return Err(r.error.unwrap_or_default());
                }
                let r = ask(&mut client, Request::ConfirmSide { side })?;
                if !r.ok {
                    return Err(format!(
                        "confirm-side {side}: {}",
                        r.error.unwrap_or_default()
                    ));
                }
                tracing::info!(%side, "monitor moved and confirmed");
            }
            EngineState::Failed | EngineState::Stopped | EngineState::Aborted => {
                return Err(format!(
                    "capture ended {}: {}",
                    status.engine.state.name(),
                    status.engine.last_error.clone().unwrap_or_default()
                ));
            }
            EngineState::Finished if capture_wall_s.is_none() => {
                capture_wall_s = Some(t0.elapsed().as_secs_f64());
            }
            _ => {}
        }
        if status.all_done() && status.workers.len() == 4 {
            break status;
        }
        if Instant::now() > deadline {
            return Err(format!(
                "the demo capture did not finish in time:\n{}",
                status.report()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    bar.finish_and_clear();
    if let Some(w) = status.workers.iter().find(|w| w.error.is_some()) {
        return Err(format!(
            "worker failed: {}",
            w.error.clone().unwrap_or_default()
        ));
    }
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(daemon.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let _ = daemon.0.wait();

    let relit_error = relight_all(out, &session)?;
    let mut report = DemoReport {
        photographs: status.engine.photographs_done,
        camera_s: status.engine.camera_elapsed_s,
        capture_wall_s: capture_wall_s.unwrap_or_else(|| t0.elapsed().as_secs_f64()),
        worker_s: status
            .workers
            .iter()
            .map(|w| (w.side, w.elapsed_s))
            .collect(),
        relit_error,
        total_wall_s: t0.elapsed().as_secs_f64(),
        report_path: out.join("report.md"),
    };
    report.total_wall_s = t0.elapsed().as_secs_f64();
    std::fs::write(&report.report_path, markdown(&report))
        .map_err(|e| format!("{}: {e}", report.report_path.display()))?;
    Ok(report)
}

fn connect(socket: &Path, child: &mut Child) -> Result<Client, String> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(Some(status)) = child.try_wait() {
            return Err(format!(
                "the daemon exited at start ({status}); see rigd.log"
            ));
        }
        if let Ok(c) = Client::connect(socket) {
            return Ok(c);
        }
        if Instant::now() > deadline {
            return Err(format!(
                "the daemon's socket {} never appeared",
                socket.display()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Re-lights the fields under each map, writes EXR + PNG per map and the
/// contact sheet, and returns each map's error against ground truth.
fn relight_all(out: &Path, session: &Path) -> Result<Vec<(String, f64)>, String> {
    let dataset = session.join("dataset");
    let manifest = hemi::DatasetManifest::load(&dataset).map_err(|e| e.to_string())?;
    let fields: Vec<fit::ReflectanceField> = manifest
        .sides
        .iter()
        .map(|s| {
            fit::ReflectanceField::load(&session.join("fields").join(format!("{}.rf", s.side)))
        })
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    let cfg = rig::RigConfig::from_toml_str(DEMO_CONFIG, Path::new("config/demo.toml"))
        .map_err(|e| e.to_string())?;
    let cube = &manifest.geometry;
    let toy = devices::sim::toy::ToyModel {
        camera: (cube.camera.width, cube.camera.height),
        refresh_hz: cfg.display.refresh_hz,
        ..devices::sim::toy::ToyModel::default()
    };
    let relit_dir = out.join("relit");
    std::fs::create_dir_all(&relit_dir).map_err(|e| format!("{}: {e}", relit_dir.display()))?;
    let mut maps = Vec::new();
    let mut errors = Vec::new();
    for name in ENV_MAPS {
        let env = vlab::envmaps::by_name(name, 128, 64).map_err(|e| e.to_string())?;
        let img =
            fit::relight::relight(&fields, cube, &env, 0.0, 1.0).map_err(|e| e.to_string())?;
        fit::relight::write_relit(&img, &relit_dir.join(format!("{name}.exr")))
            .map_err(|e| e.to_string())?;
        // Ground truth: the camera model's own response to the map projected
        // onto every side's monitor.
        let mut truth = vec![[0.0f64; 3]; img.data.len()];
        for setup in &cube.sides {
            let m = &setup.monitor;
            let radiance = env.project_onto(m, 0.0, 1.0);
            let gt = toy.ground_truth(setup.side, (m.px_w, m.px_h), &radiance);
            for (t, g) in truth.iter_mut().zip(&gt) {
                for k in 0..3 {
                    t[k] += g[k];
                }
            }
        }
        let mut gt_img = RgbImage::new(img.width, img.height);
        for (o, t) in gt_img.data.iter_mut().zip(&truth) {
            *o = [t[0] as f32, t[1] as f32, t[2] as f32];
        }
        fit::relight::write_relit(&gt_img, &relit_dir.join(format!("{name}-truth.exr")))
            .map_err(|e| e.to_string())?;
        errors.push((name.to_string(), relative_error(&img, &truth)));
        maps.push((img, env));
    }
    let items: Vec<(RgbImage, &EnvMap)> = maps.iter().map(|(i, e)| (i.clone(), e)).collect();
    let sheet = fit::relight::contact_sheet(&items, ENV_MAPS.len());
    let sheet_path = out.join("contact-sheet.png");
    sheet
        .save(&sheet_path)
        .map_err(|e| format!("{}: {e}", sheet_path.display()))?;
    Ok(errors)
}

/// Relative RMS error of `img` against `truth` after the one global scale
/// that fits best (the camera model's units differ from the dataset's
/// calibrated-white units by a constant).
pub fn relative_error(img: &RgbImage, truth: &[[f64; 3]]) -> f64 {
    let (mut xy, mut xx, mut yy) = (0.0, 0.0, 0.0);
    for (p, t) in img.data.iter().zip(truth) {
        for k in 0..3 {
            let x = f64::from(p[k]);
            xy += x * t[k];
            xx += x * x;
            yy += t[k] * t[k];
        }
    }
    if xx <= 0.0 || yy <= 0.0 {
        return f64::INFINITY;
    }
    let scale = xy / xx;
    let mut err = 0.0;
    for (p, t) in img.data.iter().zip(truth) {
        for k in 0..3 {
            let d = scale * f64::from(p[k]) - t[k];
            err += d * d;
        }
    }
    (err / yy).sqrt()
}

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
        "\nPictures: `relit/<map>.png` (and `-truth`), `contact-sheet.png`. The simulated camera is the toy model \
         of the device simulators; it has no material masks, so the error is given per map, not per material."
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_config_is_a_valid_rig_configuration() {
        let cfg =
            rig::RigConfig::from_toml_str(DEMO_CONFIG, Path::new("config/demo.toml")).unwrap();
        assert_eq!(cfg.capture.sides.len(), 4);
    }

    #[test]
    fn relative_error_ignores_a_global_scale_and_sees_shape() {
        let mut img = RgbImage::new(2, 1);
        img.data = vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        let truth: Vec<[f64; 3]> = img
            .data
            .iter()
            .map(|p| p.map(|v| 10.0 * f64::from(v)))
            .collect();
        assert!(relative_error(&img, &truth) < 1e-9);
        let mut off = truth.clone();
        off[0][0] += 10.0;
        assert!(relative_error(&img, &off) > 0.01);
        assert!(relative_error(&RgbImage::new(2, 1), &truth).is_infinite());
    }
}
