//! What the monitor shows, as simulated cameras see it.
//!
//! A simulated camera renders the virtual scene under the picture that is on
//! the monitor at the moment of the shot. [`ScreenSource`] is where it learns
//! that picture: [`SharedScreen`] in the same process (written by the
//! simulated display), [`ScreenFile`] across processes (a simulated display
//! publishes, the PTP/IP camera simulator reads), or an X server's
//! framebuffer (in the window backend's crate), so the real display path can
//! be in the loop.

use crate::display::Picture;
use crate::sim::CameraView;
use hemi::Side;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};

/// The monitor's current state: where it stands and what it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct ScreenState {
    /// The side the monitor stands on.
    pub side: Side,
    /// The picture on it (8-bit drive levels).
    pub picture: Arc<Picture>,
    /// Increases by one with every new picture.
    pub generation: u64,
    /// Where the camera is aimed, when the publisher knows it (a screen
    /// file written by the rig's simulated display, which follows the
    /// simulated operator); `None` leaves the aim to the reader.
    pub aim: Option<CameraView>,
}

/// A source of the monitor's current state.
pub trait ScreenSource: Send + Sync {
    /// The current state, or `None` while nothing has been shown.
    fn current(&self) -> Option<ScreenState>;
}

/// In-process screen state shared between a simulated display and camera.
#[derive(Clone, Debug, Default)]
pub struct SharedScreen {
    state: Arc<RwLock<Option<ScreenState>>>,
}

impl SharedScreen {
    /// An empty screen.
    pub fn new() -> SharedScreen {
        SharedScreen::default()
    }

    /// Puts `picture` on the monitor standing on `side`.
    pub fn publish(&self, side: Side, picture: Picture) {
        let mut guard = self.state.write().unwrap_or_else(|e| e.into_inner());
        let generation = guard.as_ref().map_or(1, |s| s.generation + 1);
        *guard = Some(ScreenState {
            side,
            picture: Arc::new(picture),
            generation,
            aim: None,
        });
    }
}

impl ScreenSource for SharedScreen {
    fn current(&self) -> Option<ScreenState> {
        self.state.read().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// Screen state in a file, for simulators in other processes.
///
/// Format: ASCII header line
/// `hemi-screen 2 <side> <aim> <width> <height> <generation>\n` (`aim`:
/// `scene` or `monitor`, where the camera is turned) followed by
/// `width * height * 3` bytes of RGB drive levels. Version 1 files (no aim)
/// are read too. Written to a temporary file and renamed, so a reader never
/// sees half a picture.
#[derive(Clone, Debug)]
pub struct ScreenFile {
    path: PathBuf,
}

impl ScreenFile {
    /// A screen file at `path` (need not exist yet).
    pub fn new(path: impl Into<PathBuf>) -> ScreenFile {
        ScreenFile { path: path.into() }
    }

    /// Where the file lives.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Publishes a picture, and where the camera is aimed, atomically.
    pub fn publish(
        &self,
        side: Side,
        aim: CameraView,
        picture: &Picture,
        generation: u64,
    ) -> std::io::Result<()> {
        let tmp = self.path.with_extension("tmp");
        let mut f = std::fs::File::create(&tmp)?;
        writeln!(
            f,
            "hemi-screen 2 {} {} {} {} {}",
            side.name(),
            aim_name(aim),
            picture.width,
            picture.height,
            generation
        )?;
        let bytes: Vec<u8> = picture.data.iter().flatten().copied().collect();
        f.write_all(&bytes)?;
        f.sync_data()?;
        std::fs::rename(&tmp, &self.path)
    }

    /// Reads the file; errors say what is wrong with it.
    pub fn read(&self) -> std::io::Result<ScreenState> {
        let bad = |why: &str| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: {why}", self.path.display()),
            )
        };
        let mut bytes = Vec::new();
        std::fs::File::open(&self.path)?.read_to_end(&mut bytes)?;
        let nl = bytes
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| bad("no header line"))?;
        let header = std::str::from_utf8(&bytes[..nl]).map_err(|_| bad("header is not text"))?;
        let mut fields: Vec<&str> = header.split_whitespace().collect();
        let aim = match (fields.first(), fields.get(1), fields.len()) {
            (Some(&"hemi-screen"), Some(&"1"), 6) => None,
            (Some(&"hemi-screen"), Some(&"2"), 7) => {
                let aim = match fields.remove(3) {
                    "scene" => CameraView::Scene,
                    "monitor" => CameraView::Monitor,
                    other => return Err(bad(&format!("unknown aim `{other}`"))),
                };
                Some(aim)
            }
            _ => return Err(bad("not a hemi-screen file of version 1 or 2")),
        };
        let side: Side = fields[2].parse().map_err(|_| bad("unknown side"))?;
        let width: u32 = fields[3].parse().map_err(|_| bad("bad width"))?;
        let height: u32 = fields[4].parse().map_err(|_| bad("bad height"))?;
        let generation: u64 = fields[5].parse().map_err(|_| bad("bad generation"))?;
        let body = &bytes[nl + 1..];
        if body.len() != width as usize * height as usize * 3 {
            return Err(bad("picture size does not match the header"));
        }
        let data = body.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        Ok(ScreenState {
            side,
            picture: Arc::new(Picture {
                width,
                height,
                data,
            }),
            generation,
            aim,
        })
    }
}

/// The aim's word in a screen file.
fn aim_name(aim: CameraView) -> &'static str {
    match aim {
        CameraView::Scene => "scene",
        CameraView::Monitor => "monitor",
    }
}

impl ScreenSource for ScreenFile {
    fn current(&self) -> Option<ScreenState> {
        self.read().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_screen_counts_generations() {
        let s = SharedScreen::new();
        assert!(s.current().is_none());
        s.publish(Side::Back, Picture::black(2, 2));
        s.publish(Side::Top, Picture::black(2, 2));
        let st = s.current().unwrap();
        assert_eq!((st.side, st.generation), (Side::Top, 2));
    }

    #[test]
    fn screen_file_roundtrip_and_errors() {
        let dir = std::env::temp_dir().join(format!("screenfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = ScreenFile::new(dir.join("screen"));
        assert!(f.current().is_none());
        let mut p = Picture::black(3, 2);
        p.data[4] = [1, 2, 3];
        f.publish(Side::Left, CameraView::Monitor, &p, 7).unwrap();
        let st = f.read().unwrap();
        assert_eq!(
            (st.side, st.generation, &*st.picture, st.aim),
            (Side::Left, 7, &p, Some(CameraView::Monitor))
        );
        std::fs::write(f.path(), b"hemi-screen 1 left 3 2 7\nabc").unwrap();
        assert!(f.read().unwrap_err().to_string().contains("does not match"));
        // Version 1 carries no aim.
        let mut v1 = b"hemi-screen 1 top 1 1 3\n".to_vec();
        v1.extend([9, 8, 7]);
        std::fs::write(f.path(), &v1).unwrap();
        let st = f.read().unwrap();
        assert_eq!(
            (st.side, st.aim, st.picture.data[0]),
            (Side::Top, None, [9, 8, 7])
        );
        std::fs::write(f.path(), b"hemi-screen 2 top sideways 1 1 3\nabc").unwrap();
        assert!(f
            .read()
            .unwrap_err()
            .to_string()
            .contains("unknown aim `sideways`"));
        std::fs::write(f.path(), b"hemi-screen 3 top scene 1 1 3\nabc").unwrap();
        assert!(f.read().unwrap_err().to_string().contains("version 1 or 2"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
