//! The relighting viewer's update rate: sequential relight requests over
//! HTTP on loopback, each at a new rotation, as a slider sends them (the
//! page keeps one in flight), and a burst of concurrent ones to show that
//! stale requests are dropped rather than queued.
//!
//!     cargo bench -p rigd --bench viewer_rate                       # demo-sized scene, 1 MP x 64 patches
//!     cargo bench -p rigd --bench viewer_rate -- --session $PWD/out/demo/session   # the demo's own fields (absolute: benches run in the crate directory)
//!     cargo bench -p rigd --bench viewer_rate -- --quick            # 512x512 instead of 1 MP
//!
//! Scenes without a session are built in memory: every pixel-patch a
//! support that moves smoothly across the image, as reflections do.

use fit::support::{PatchFrame, Support};
use fit::synth::Rng;
use fit::{FieldHeader, Model, PixelFit, ReflectanceField};
use hemi::{PatchGrid, PatternSet, Side, SideSetup};
use rigd::web::access::Gate;
use rigd::web::viewer::{Fields, Viewer, ViewerOptions};
use rigd::web::Token;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // utime and stime are fields 14 and 15, after the command in parentheses.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// A field of `side` on a `w x h` camera, every pixel-patch a support.
fn field(side: SideSetup, w: usize, h: usize, seed: u64) -> ReflectanceField {
    let mut rng = Rng::new(seed);
    let n = w * h;
    let patches = (0..side.grid.n_patches())
        .map(|p| {
            let frame = PatchFrame::of(&side.patch_rect(p));
            (0..n as u32)
                .map(|pixel| {
                    let cx = (pixel as usize % w) as f64 / w as f64;
                    let cy = (pixel as usize / w) as f64 / h as f64;
                    let sw = (1 + (rng.uniform() * (frame.w.min(frame.h) as f64 / 3.0)) as u32)
                        .min(frame.w.min(frame.h));
                    let x0 = ((cx * 0.8 + 0.1 * rng.uniform()) * (frame.w - sw) as f64) as u32;
                    let y0 = ((cy * 0.8 + 0.1 * rng.uniform()) * (frame.h - sw) as f64) as u32;
                    PixelFit {
                        pixel,
                        model: Model::DiffuseSupport,
                        identifiable: true,
                        r: [0.02, 0.015, 0.01],
                        rd: [0.001; 3],
                        support: Support {
                            x0: x0 as u16,
                            x1: (x0 + sw) as u16,
                            y0: y0 as u16,
                            y1: (y0 + sw) as u16,
                        },
                        shear: 0.0,
                        residual: 0.0,
                        shape: [0.0; 5],
                    }
                })
                .collect()
        })
        .collect();
    ReflectanceField {
        header: FieldHeader {
            side,
            camera_width: w as u32,
            camera_height: h as u32,
            pattern_set: PatternSet::Report9,
            method: "bench".into(),
            select: false,
            aspect_free: true,
            histogram: fit::Histogram::default(),
            source: "viewer bench".into(),
        },
        patches,
    }
}

fn side(side: Side, px: (u32, u32), grid: u32) -> SideSetup {
    let mut s = SideSetup::default_for(side);
    s.monitor.px_w = px.0;
    s.monitor.px_h = px.1;
    s.grid = PatchGrid { nu: grid, nv: grid };
    s
}

/// One GET: the status, the answer's length and the server's own relight
/// time (`X-Relight-Ms`), when it sent one.
fn get(addr: &str, path: &str) -> (u16, usize, Option<f64>) {
    let mut s = std::net::TcpStream::connect(addr).expect("viewer");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let end = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or(raw.len());
    let head = String::from_utf8_lossy(&raw[..end]).to_string();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let relight_ms = head.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.eq_ignore_ascii_case("x-relight-ms")
            .then(|| v.trim().parse().ok())?
    });
    (status, raw.len(), relight_ms)
}

struct Row {
    scene: String,
    size: String,
    updates: usize,
    median_ms: f64,
    p90_ms: f64,
    /// The relight alone, as the server timed it.
    median_relight_ms: f64,
    rate: f64,
    cpu_per_update: f64,
    burst: String,
}

fn measure(scene: &str, fields: Fields, n: usize) -> Row {
    let size = format!(
        "{}x{} px, {} side(s) x {} patches",
        fields.camera.0,
        fields.camera.1,
        fields.sides.len(),
        fields.cube.sides[0].grid.n_patches()
    );
    let dir = std::env::temp_dir().join(format!("viewer-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let token = Token::generate().unwrap();
    let opts = ViewerOptions {
        session: dir.clone(),
        fields: Vec::new(),
        env_dir: None,
        token: token.clone(),
        allow_remote: false,
    };
    let viewer = Arc::new(Viewer::new(fields, &opts).unwrap());
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let gate = Gate {
        token,
        allow_remote: false,
    };
    runtime.spawn(rigd::web::viewer::serve(listener, viewer, gate));
    // Warm-up: the first request also finds the map's white level.
    assert_eq!(get(&addr, "/relight.png?env=sky&rot=0").0, 200);
    let (mut ms, mut relight_ms) = (Vec::new(), Vec::new());
    let (t0, c0) = (Instant::now(), cpu_seconds());
    for i in 0..n {
        let t = Instant::now();
        let (status, len, relight) = get(
            &addr,
            &format!("/relight.png?env=sky&rot={}", (i * 7) % 360),
        );
        assert_eq!(status, 200);
        assert!(len > 100);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        relight_ms.push(relight.expect("the server's relight time"));
    }
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - c0;
    ms.sort_by(f64::total_cmp);
    relight_ms.sort_by(f64::total_cmp);
    // A burst: 16 requests at once; the stale ones are answered 204
    // without being computed.
    let handles: Vec<_> = (0..16)
        .map(|i| {
            let addr = addr.clone();
            std::thread::spawn(move || get(&addr, &format!("/relight.png?env=studio&rot={i}")).0)
        })
        .collect();
    let statuses: Vec<u16> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    let computed = statuses.iter().filter(|s| **s == 200).count();
    let dropped = statuses.iter().filter(|s| **s == 204).count();
    let _ = std::fs::remove_dir_all(&dir);
    Row {
        scene: scene.into(),
        size,
        updates: n,
        median_ms: ms[ms.len() / 2],
        p90_ms: ms[(ms.len() * 9 / 10).min(ms.len() - 1)],
        median_relight_ms: relight_ms[relight_ms.len() / 2],
        rate: n as f64 / wall,
        cpu_per_update: cpu / n as f64,
        burst: format!("{computed} computed, {dropped} dropped"),
    }
}

/// Median milliseconds of `reps` runs of `f`.
fn median_ms<T>(reps: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut ms: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms[ms.len() / 2]
}

/// Where an update's time goes, stage by stage, in this process (no
/// HTTP): the relight, the white level (once per map, cached by the
/// server), the tone map and the PNG.
fn profile(scene: &str, fields: &Fields, reps: usize) {
    use rigd::web::pictures;
    let env = vlab::envmaps::by_name("sky", 128, 64).expect("the sky map");
    let img = fields.relight(&[], &env, 0.5, 1.0).unwrap();
    let white = pictures::white_level(&img, 0.99);
    let shown = pictures::display_linear(&img, white, 0.0);
    let png = pictures::png(&shown).unwrap();
    println!(
        "| {scene} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} |",
        median_ms(reps, || fields.relight(&[], &env, 0.5, 1.0).unwrap()),
        median_ms(reps, || pictures::white_level(&img, 0.99)),
        median_ms(reps, || pictures::display_linear(&img, white, 0.0)),
        median_ms(reps, || pictures::png(&shown).unwrap()),
        png.len() as f64 / 1e6
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let session = args
        .iter()
        .position(|a| a == "--session")
        .and_then(|i| args.get(i + 1))
        .map(PathBuf::from);
    let mut rows = Vec::new();
    if let Some(s) = session {
        let paths = rigd::web::viewer::session_fields(&s).unwrap();
        rows.push(measure(
            &format!("session {}", s.display()),
            Fields::load(&paths).unwrap(),
            60,
        ));
    } else {
        // The demo's scene: 160x120 camera, four sides, 2x2 patches on
        // 64x48 monitor pixels (config/demo.toml).
        let fields = Side::ALL
            .iter()
            .enumerate()
            .map(|(i, s)| {
                (
                    field(side(*s, (64, 48), 2), 160, 120, i as u64),
                    PathBuf::new(),
                )
            })
            .collect();
        rows.push(measure("demo-sized", Fields::lay_out(fields).unwrap(), 60));
    }
    let (w, h) = if quick { (512, 512) } else { (1024, 1024) };
    let big = vec![(
        field(side(Side::Back, (1024, 768), 8), w, h, 7),
        PathBuf::new(),
    )];
    let big = Fields::lay_out(big).unwrap();
    let big_name = if quick { "quarter MP" } else { "1 MP" };
    println!("| stage, in process | relight ms | white level ms | tone map ms | PNG ms | PNG MB |");
    println!("|---|---|---|---|---|---|");
    profile(big_name, &big, 5);
    println!();
    rows.push(measure(big_name, big, if quick { 10 } else { 8 }));
    println!("| scene | size | updates | median ms | p90 ms | median relight ms (server) | updates/s | CPU s per update | burst of 16 at once |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.3} | {} |",
            r.scene,
            r.size,
            r.updates,
            r.median_ms,
            r.p90_ms,
            r.median_relight_ms,
            r.rate,
            r.cpu_per_update,
            r.burst
        );
    }
}
