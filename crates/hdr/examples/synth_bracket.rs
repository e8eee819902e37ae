//! Writes a synthetic bracket (JPEG with EXIF, and vlab-format raw) of a
//! known radiance ramp, to try the `hdr` command on:
//! `cargo run -p hdr --example synth_bracket -- OUTDIR`.

use hdr::synth::{radiance_ramp, SynthCamera};
use hemi::ShutterSpeed;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "synth-bracket".into()),
    );
    std::fs::create_dir_all(&dir)?;
    let (w, h) = (640, 240);
    let cam = SynthCamera::new(w, h);
    let radiance = radiance_ramp(w, h, 0.05, 2000.0);
    for (k, label) in ["1/1000", "1/250", "1/60", "1/15", "1/4", "1"]
        .iter()
        .enumerate()
    {
        let s = ShutterSpeed::from_label(label).ok_or("label")?;
        std::fs::write(
            dir.join(format!("shot{k}.jpg")),
            cam.jpeg(&radiance, s, s.seconds(), k as u64)?,
        )?;
        cam.write_raw(
            &radiance,
            s,
            s.seconds(),
            k as u64,
            &dir,
            &format!("shot{k}"),
        )?;
    }
    println!("wrote 6 JPEGs and 6 raw shots to {}", dir.display());
    Ok(())
}
