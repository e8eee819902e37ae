//! The DSLR's shutter speeds: 1/3-stop labels from 1/4000 s to 30 s.
//!
//! Cameras print rounded labels ("1/125", "1/30") for times that are really
//! powers of two in 1/3 stops (2^-7 s and 2^-5 s). [`ShutterSpeed`] keeps both:
//! the label the camera and EXIF use, and the nominal time the shutter aims for.

use serde::{Deserialize, Serialize};

/// Labels of the 1/3-stop sequence, fastest first, as Canon bodies print them.
const LABELS: [&str; N_SHUTTER_SPEEDS] = [
    "1/4000", "1/3200", "1/2500", "1/2000", "1/1600", "1/1250", "1/1000", "1/800", "1/640",
    "1/500", "1/400", "1/320", "1/250", "1/200", "1/160", "1/125", "1/100", "1/80", "1/60", "1/50",
    "1/40", "1/30", "1/25", "1/20", "1/15", "1/13", "1/10", "1/8", "1/6", "1/5", "1/4", "0.3",
    "0.4", "0.5", "0.6", "0.8", "1", "1.3", "1.6", "2", "2.5", "3.2", "4", "5", "6", "8", "10",
    "13", "15", "20", "25", "30",
];

/// Number of shutter speeds in the set (1/4000 s .. 30 s).
pub const N_SHUTTER_SPEEDS: usize = 52;

/// One shutter speed of the camera's 1/3-stop set; index 0 is 1/4000 s.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct ShutterSpeed(u8);

impl ShutterSpeed {
    /// All speeds, fastest first.
    pub fn all() -> impl Iterator<Item = ShutterSpeed> {
        (0..N_SHUTTER_SPEEDS as u8).map(ShutterSpeed)
    }

    /// The speed at `index` (0 = 1/4000 s), if within the set.
    pub fn from_index(index: usize) -> Option<ShutterSpeed> {
        (index < N_SHUTTER_SPEEDS).then_some(ShutterSpeed(index as u8))
    }

    /// Position in the set, 0 = fastest.
    pub fn index(self) -> usize {
        self.0 as usize
    }

    /// The label as printed by the camera and written to EXIF, e.g. `1/125`.
    pub fn label(self) -> &'static str {
        LABELS[self.0 as usize]
    }

    /// The nominal time in seconds: 2^(k/3) with 1/4000 s being 2^-12
    /// (really 1/4096 s), so `1/125` is 2^-7 s.
    pub fn seconds(self) -> f64 {
        2f64.powf((self.0 as f64 - 36.0) / 3.0)
    }

    /// The time the label claims when read as a number (`1/125` = 0.008 s):
    /// what EXIF readers report.
    pub fn label_seconds(self) -> f64 {
        parse_label(self.label()).expect("labels in the table parse")
    }

    /// Parses a label (`1/125`, `0.3`, `30`, also `30"` or `1/125s`).
    pub fn from_label(label: &str) -> Option<ShutterSpeed> {
        let clean = label.trim().trim_end_matches(['s', '"']);
        ShutterSpeed::all().find(|s| s.label() == clean)
    }

    /// The speed whose nominal time is closest (in stops) to `seconds`.
    pub fn nearest(seconds: f64) -> ShutterSpeed {
        let stops = if seconds > 0.0 && seconds.is_finite() {
            seconds.log2()
        } else {
            -12.0
        };
        let k = (stops * 3.0 + 36.0)
            .round()
            .clamp(0.0, (N_SHUTTER_SPEEDS - 1) as f64);
        ShutterSpeed(k as u8)
    }

    /// This speed moved by `thirds` 1/3 stops, if still within the set.
    pub fn offset(self, thirds: i32) -> Option<ShutterSpeed> {
        let k = self.0 as i32 + thirds;
        (0..N_SHUTTER_SPEEDS as i32)
            .contains(&k)
            .then_some(ShutterSpeed(k as u8))
    }
}

fn parse_label(label: &str) -> Option<f64> {
    if let Some((n, d)) = label.split_once('/') {
        Some(n.parse::<f64>().ok()? / d.parse::<f64>().ok()?)
    } else {
        label.parse().ok()
    }
}

impl std::fmt::Display for ShutterSpeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.label())
    }
}

/// A label that names no speed of the camera's set.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{label}` is not a shutter speed between 1/4000 and 30")]
pub struct UnknownShutterSpeed {
    /// The label given.
    pub label: String,
}

impl TryFrom<String> for ShutterSpeed {
    type Error = UnknownShutterSpeed;
    fn try_from(s: String) -> Result<Self, UnknownShutterSpeed> {
        ShutterSpeed::from_label(&s).ok_or(UnknownShutterSpeed { label: s })
    }
}

impl From<ShutterSpeed> for String {
    fn from(s: ShutterSpeed) -> String {
        s.label().to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_rounded_powers_of_two() {
        let s = ShutterSpeed::from_label("1/125").unwrap();
        assert_eq!(s.seconds(), 2f64.powi(-7));
        assert!((s.label_seconds() - 0.008).abs() < 1e-12);
        let s = ShutterSpeed::from_label("1/30").unwrap();
        assert_eq!(s.seconds(), 2f64.powi(-5));
        assert_eq!(ShutterSpeed::from_index(0).unwrap().label(), "1/4000");
        assert_eq!(
            ShutterSpeed::from_index(N_SHUTTER_SPEEDS - 1)
                .unwrap()
                .label(),
            "30"
        );
        // Every label is within a sixth of a stop of its nominal time.
        for s in ShutterSpeed::all() {
            let stops = (s.label_seconds() / s.seconds()).log2().abs();
            assert!(stops < 0.17, "{} is {stops} stops off", s.label());
        }
    }

    #[test]
    fn nearest_and_offset() {
        assert_eq!(ShutterSpeed::nearest(1.0).label(), "1");
        assert_eq!(ShutterSpeed::nearest(1e-9).label(), "1/4000");
        assert_eq!(ShutterSpeed::nearest(1e9).label(), "30");
        assert_eq!(ShutterSpeed::nearest(f64::NAN).label(), "1/4000");
        let s = ShutterSpeed::from_label("1/125").unwrap();
        assert_eq!(s.offset(3).unwrap().label(), "1/60");
        assert!(s.offset(-100).is_none());
        assert!(ShutterSpeed::from_label("1/7").is_none());
        assert_eq!(ShutterSpeed::from_label("30\"").unwrap().label(), "30");
    }

    #[test]
    fn serde_roundtrip_and_error() {
        #[derive(Serialize, Deserialize)]
        struct W {
            t: ShutterSpeed,
        }
        let w: W = toml::from_str("t = \"1/60\"").unwrap();
        assert_eq!(w.t.label(), "1/60");
        let e = toml::from_str::<W>("t = \"1/7\"")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("1/7"), "{e}");
    }
}
