//! The bench end to end: 8-bit picture on the CRT, transport, DSLR.

use devices::{ExposureSettings, Picture};
use hemi::{Hemicube, ShutterSpeed, Side};
use vlab::{Crt, CrtParams, Dslr, DslrParams, Lab, Scene, Transport, TransportOptions};

fn lab() -> Lab {
    let mut cube = Hemicube::default().with_monitor_resolution(128, 96);
    cube.camera.width = 48;
    cube.camera.height = 36;
    let opts = TransportOptions {
        samples: 2,
        specular_samples: 16,
        bounce_samples: 4,
        progress: false,
        ..Default::default()
    };
    let t = Transport::precompute(&Scene::default_scene(), &cube, &opts).unwrap();
    Lab::new(
        t,
        Crt::new(CrtParams::default()).unwrap(),
        Dslr::new(DslrParams::default()).unwrap(),
    )
}

fn patch_picture(lab: &Lab, side: Side, patch: usize) -> Picture {
    let s = lab.transport.hemicube().side(side).unwrap();
    let r = s.patch_rect(patch);
    let mut pic = Picture::black(s.monitor.px_w, s.monitor.px_h);
    for y in r.y0..r.y1 {
        for x in r.x0..r.x1 {
            pic.data[(y * s.monitor.px_w + x) as usize] = [255; 3];
        }
    }
    pic
}

#[test]
fn a_white_patch_is_well_exposed_somewhere_in_the_shutter_range() {
    let lab = lab();
    let pic = patch_picture(&lab, Side::Top, 5);
    let mut rng = vlab::Rng::new(1);
    let black = lab.dslr.params().black_level as f64;
    let white = lab.dslr.params().white_level as f64;
    // The brightest lit pixel reaches half scale at some speed without
    // the dimmest quarter of lit pixels being lost in the noise at 30 s.
    let mut best_speed = None;
    for s in ShutterSpeed::all() {
        let settings = ExposureSettings {
            shutter: s,
            iso: 100,
            aperture: 8.0,
        };
        let shot = lab
            .photograph(Side::Top, &pic, &settings, 0.0, &mut rng)
            .unwrap();
        let max = shot.raw.iter().map(|p| p[1] as f64).fold(0.0, f64::max);
        if max - black > 0.5 * (white - black) {
            best_speed = Some(s);
            break;
        }
    }
    let s = best_speed.expect("never reached half scale below 30 s");
    assert!(
        s.index() > 3 && s.index() < 50,
        "half scale at {}",
        s.label()
    );
}

#[test]
fn short_exposures_of_the_crt_vary_from_shot_to_shot() {
    let lab = lab();
    let mut rng = vlab::Rng::new(2);
    // A band of screen rows around the middle, in the monitor view.
    let (_, y0) = lab
        .transport
        .monitor_view_position(Side::Back, 64.0, 40.0)
        .unwrap();
    let (_, y1) = lab
        .transport
        .monitor_view_position(Side::Back, 64.0, 56.0)
        .unwrap();
    let mut spread = Vec::new();
    // 1/4000 s is a third of a frame; 2 s is 170 frames (a row catches
    // 170 or 171 flashes).
    for (label, iso, level) in [("1/4000", 1600, 40), ("2", 100, 10)] {
        let pic = Picture {
            width: 128,
            height: 96,
            data: vec![[level; 3]; 128 * 96],
        };
        let settings = ExposureSettings {
            shutter: ShutterSpeed::from_label(label).unwrap(),
            iso,
            aperture: 8.0,
        };
        let v: Vec<f64> = [0.0, 0.0031, 0.0052, 0.0077]
            .iter()
            .map(|&t0| {
                let shot = lab
                    .photograph_monitor(Side::Back, &pic, &settings, t0, &mut rng)
                    .unwrap();
                assert_eq!(shot.n_saturated(lab.dslr.params()), 0);
                (y0 as usize..y1 as usize)
                    .flat_map(|y| (10..38).map(move |x| (x, y)))
                    .map(|(x, y)| shot.raw[y * 48 + x][1] as f64 - 2048.0)
                    .sum::<f64>()
            })
            .collect();
        let (lo, hi) = v
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        spread.push(hi / lo.max(1.0));
    }
    assert!(
        spread[0] > 1.5,
        "1/4000 s shots should differ: ratio {}",
        spread[0]
    );
    assert!(
        spread[1] < 1.03,
        "1/4 s shots should agree: ratio {}",
        spread[1]
    );
}
