//! The session's record of stored photographs, kept small enough that a
//! capture of tens of thousands of photographs does not grow in memory.
//!
//! A photograph is kept as its parsed [`ShotKey`] (a few bytes) and the set
//! of its files' extensions (a bit mask into a short table); its paths are
//! derived from the key (`photos/<key>.<ext>`) when asked for. Checksums
//! and sizes are not needed during capture and stay in the journal. A key
//! or a path outside that scheme (a journal written with another file
//! layout) is kept verbatim, so nothing is lost.

use crate::plan::{shutter_stem, ShotKey, Stage};
use hemi::{Pattern, ShutterSpeed, Side};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// At most this many distinct file extensions are tracked compactly (one
/// bit each); a photograph with another one is kept verbatim.
const MAX_EXTS: usize = 16;

/// Stored photographs of a session, by shot key.
#[derive(Debug, Default)]
pub struct StoredPhotos {
    shots: HashMap<ShotKey, u16>,
    exts: Vec<Box<str>>,
    other: HashMap<Box<str>, Box<[PathBuf]>>,
}

/// Path (relative to the session) of a photograph's file with extension
/// `ext` (empty: none).
pub fn photo_path(key: &str, ext: &str) -> PathBuf {
    if ext.is_empty() {
        PathBuf::from(format!("photos/{key}"))
    } else {
        PathBuf::from(format!("photos/{key}.{ext}"))
    }
}

/// The shot a key names, when the key is exactly what [`ShotKey::id`]
/// writes for it.
pub fn parse_key(key: &str) -> Option<ShotKey> {
    let (side, rest) = key.split_once('/')?;
    let (stage, stem) = rest.rsplit_once('/')?;
    let side: Side = side.parse().ok()?;
    let shutter = ShutterSpeed::all().find(|s| shutter_stem(*s) == stem)?;
    let stage = match stage {
        "cal/white" => Stage::CalWhite,
        "cal/black" => Stage::CalBlack,
        "black" => Stage::Black,
        "curve" => Stage::ResponseCurve,
        "curve-repeat" => Stage::CurveRepeat,
        s => {
            if let Some(r) = s.strip_prefix("cal/ramp-") {
                let (place, picture) = r.split_once('-')?;
                Stage::Ramp {
                    place: place.parse().ok()?,
                    picture: picture.parse().ok()?,
                }
            } else {
                let (patch, pattern) = s.split_once('/')?;
                Stage::Pattern {
                    patch: patch.strip_prefix('p')?.parse().ok()?,
                    pattern: Pattern::from_name(pattern).ok()?,
                }
            }
        }
    };
    let shot = ShotKey {
        side,
        stage,
        shutter,
    };
    (shot.id() == key).then_some(shot)
}

impl StoredPhotos {
    /// An empty record with room for `capacity` photographs (the plan's
    /// count, so the table does not grow during capture).
    pub fn with_capacity(capacity: usize) -> StoredPhotos {
        StoredPhotos {
            shots: HashMap::with_capacity(capacity),
            ..Default::default()
        }
    }

    /// Number of stored photographs.
    pub fn len(&self) -> usize {
        self.shots.len() + self.other.len()
    }

    /// Whether none is stored.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the photograph `key` is stored.
    pub fn contains(&self, key: &str) -> bool {
        match parse_key(key) {
            Some(shot) if self.shots.contains_key(&shot) => true,
            _ => self.other.contains_key(key),
        }
    }

    /// Whether the photograph `shot` is stored.
    pub fn contains_shot(&self, shot: &ShotKey) -> bool {
        self.shots.contains_key(shot) || self.other.contains_key(shot.id().as_str())
    }

    /// Records photograph `key` with its files (paths relative to the
    /// session directory), replacing an earlier record of it.
    pub fn insert<P: AsRef<Path>>(&mut self, key: &str, files: &[P]) {
        let shot = parse_key(key);
        if let Some(shot) = &shot {
            self.shots.remove(shot);
        }
        self.other.remove(key);
        if let Some(shot) = shot {
            if let Some(mask) = self.compact(key, files) {
                self.shots.insert(shot, mask);
                return;
            }
        }
        self.other.insert(
            key.into(),
            files.iter().map(|p| p.as_ref().to_path_buf()).collect(),
        );
    }

    /// The extension mask of `files` when every one is at its derived path.
    fn compact<P: AsRef<Path>>(&mut self, key: &str, files: &[P]) -> Option<u16> {
        let mut mask = 0u16;
        for f in files {
            let f = f.as_ref();
            let ext = f.extension().and_then(|e| e.to_str()).unwrap_or("");
            if photo_path(key, ext) != f {
                return None;
            }
            let i = match self.exts.iter().position(|e| &**e == ext) {
                Some(i) => i,
                None if self.exts.len() < MAX_EXTS => {
                    self.exts.push(ext.into());
                    self.exts.len() - 1
                }
                None => return None,
            };
            mask |= 1 << i;
        }
        Some(mask)
    }

    /// The files of photograph `key`, relative to the session directory.
    pub fn files(&self, key: &str) -> Option<Vec<PathBuf>> {
        if let Some(mask) = parse_key(key).and_then(|s| self.shots.get(&s)) {
            return Some(
                self.exts
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| mask & (1 << i) != 0)
                    .map(|(_, e)| photo_path(key, e))
                    .collect(),
            );
        }
        self.other.get(key).map(|f| f.to_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_and_odd_paths_are_kept() {
        let shutter = ShutterSpeed::all().nth(31).unwrap(); // 0.3 s
        let keys = [
            ShotKey {
                side: Side::Back,
                stage: Stage::Ramp {
                    place: 2,
                    picture: 7,
                },
                shutter,
            },
            ShotKey {
                side: Side::Left,
                stage: Stage::Pattern {
                    patch: 12,
                    pattern: Pattern::InverseGradient { angle_deg: 135 },
                },
                shutter,
            },
            ShotKey {
                side: Side::Top,
                stage: Stage::ResponseCurve,
                shutter: ShutterSpeed::from_label("1/60").unwrap(),
            },
            ShotKey {
                side: Side::Top,
                stage: Stage::CurveRepeat,
                shutter: ShutterSpeed::from_label("1/60").unwrap(),
            },
            ShotKey {
                side: Side::Back,
                stage: Stage::CalWhite,
                shutter,
            },
            ShotKey {
                side: Side::Right,
                stage: Stage::Black,
                shutter,
            },
        ];
        let mut s = StoredPhotos::with_capacity(6);
        for k in &keys {
            assert_eq!(parse_key(&k.id()), Some(*k), "{}", k.id());
            let id = k.id();
            s.insert(&id, &[photo_path(&id, "raw"), photo_path(&id, "jpg")]);
        }
        assert_eq!(s.len(), keys.len());
        assert!(s.contains_shot(&keys[1]));
        let id = keys[1].id();
        assert_eq!(
            s.files(&id).unwrap(),
            vec![photo_path(&id, "raw"), photo_path(&id, "jpg")]
        );
        assert!(photo_path(&id, "raw")
            .to_str()
            .unwrap()
            .ends_with("0.3s.raw"));
        // A path of another layout, and a key that is not a shot key.
        s.insert(&id, &["photos/left/p012/elsewhere.raw"]);
        assert_eq!(s.len(), keys.len());
        assert_eq!(
            s.files(&id).unwrap(),
            vec![PathBuf::from("photos/left/p012/elsewhere.raw")]
        );
        assert_eq!(parse_key("left/p12/solid/1-250"), None);
        s.insert("left/p12/solid/1-250", &["a.raw"]);
        assert!(s.contains("left/p12/solid/1-250"));
        assert!(!s.contains("left/p013/solid/1-250"));
        assert_eq!(s.len(), keys.len() + 1);
    }
}
