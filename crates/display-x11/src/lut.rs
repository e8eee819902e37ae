//! The calibration table: one 256-entry drive-level table per channel.
//!
//! Monitor calibration measures the CRT's response and inverts it; the
//! result maps a wanted linear level `k / 255` to the drive level that gives
//! it. The table is applied in exactly one place: either when a pattern is
//! drawn (the rig draws through its own calibration,
//! `calibration::Calibration::pattern_picture`, and leaves this table
//! at identity) or by the window ([`crate::X11DisplayConfig::lut`]), never
//! both.

/// A calibration table whose channel does not hold one entry per level.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("calibration table `{channel}` has {entries} entries, expected 256")]
pub struct LutLengthError {
    /// The channel (`red`, `green` or `blue`).
    pub channel: &'static str,
    /// Entries it has.
    pub entries: usize,
}

/// A drive-level table per channel; entry `k` is the level sent for input `k`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CalibrationLut {
    /// Red channel table.
    pub red: [u8; 256],
    /// Green channel table.
    pub green: [u8; 256],
    /// Blue channel table.
    pub blue: [u8; 256],
}

impl Default for CalibrationLut {
    fn default() -> Self {
        CalibrationLut::identity()
    }
}

impl CalibrationLut {
    /// The table that changes nothing.
    pub fn identity() -> CalibrationLut {
        let mut t = [0u8; 256];
        for (i, v) in t.iter_mut().enumerate() {
            *v = i as u8;
        }
        CalibrationLut::from_grey(t)
    }

    /// The same table for all three channels (a grey calibration).
    pub fn from_grey(table: [u8; 256]) -> CalibrationLut {
        CalibrationLut {
            red: table,
            green: table,
            blue: table,
        }
    }

    /// Builds a table from three slices, which must hold 256 entries each.
    pub fn from_slices(
        red: &[u8],
        green: &[u8],
        blue: &[u8],
    ) -> Result<CalibrationLut, LutLengthError> {
        let take = |channel: &'static str, s: &[u8]| -> Result<[u8; 256], LutLengthError> {
            s.try_into().map_err(|_| LutLengthError {
                channel,
                entries: s.len(),
            })
        };
        Ok(CalibrationLut {
            red: take("red", red)?,
            green: take("green", green)?,
            blue: take("blue", blue)?,
        })
    }

    /// Whether every channel maps each level to itself.
    pub fn is_identity(&self) -> bool {
        *self == CalibrationLut::identity()
    }

    /// Maps one pixel.
    pub fn apply(&self, rgb: [u8; 3]) -> [u8; 3] {
        [
            self.red[rgb[0] as usize],
            self.green[rgb[1] as usize],
            self.blue[rgb[2] as usize],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_and_channels() {
        let id = CalibrationLut::identity();
        assert!(id.is_identity());
        assert_eq!(id.apply([3, 100, 255]), [3, 100, 255]);
        let mut red = id.red;
        red[3] = 9;
        let lut = CalibrationLut::from_slices(&red, &id.green, &id.blue).unwrap();
        assert!(!lut.is_identity());
        assert_eq!(lut.apply([3, 3, 3]), [9, 3, 3]);
    }

    #[test]
    fn wrong_length_names_the_channel() {
        let id = CalibrationLut::identity();
        let e = CalibrationLut::from_slices(&id.red, &id.green[..255], &id.blue)
            .unwrap_err()
            .to_string();
        assert!(e.contains("green") && e.contains("255"), "{e}");
    }
}
