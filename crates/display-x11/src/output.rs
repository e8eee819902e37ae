//! Outputs of the X server: which monitors exist, where they sit on the
//! screen and what mode they run.
//!
//! Outputs come from RandR (connected outputs driven by a CRTC, in the
//! server's order). A server without RandR, or with RandR but no active
//! output, has one output: the whole core screen, named `screen`. Xvfb
//! usually has RandR with one output that is also named `screen`.

use devices::DisplayError;
use std::fmt;
use std::str::FromStr;
use x11rb::connection::Connection;
use x11rb::protocol::randr::{self, ConnectionExt as _};
use x11rb::protocol::xproto::Screen;

/// How the configuration names an output.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum OutputSelector {
    /// By RandR name (`DVI-0`, `VGA-1`, `screen`).
    Name(String),
    /// By position among the active outputs, from 0.
    Index(usize),
}

impl Default for OutputSelector {
    fn default() -> Self {
        OutputSelector::Index(0)
    }
}

impl FromStr for OutputSelector {
    type Err = std::convert::Infallible;
    /// All digits select by index, anything else by name.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        Ok(match s.parse::<usize>() {
            Ok(i) => OutputSelector::Index(i),
            Err(_) => OutputSelector::Name(s.to_string()),
        })
    }
}

impl fmt::Display for OutputSelector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OutputSelector::Name(n) => f.write_str(n),
            OutputSelector::Index(i) => write!(f, "#{i}"),
        }
    }
}

/// The mode the configuration expects the output to run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpectedMode {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Refresh rate in Hz; `None` accepts any.
    pub refresh_hz: Option<f64>,
}

impl fmt::Display for ExpectedMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)?;
        if let Some(hz) = self.refresh_hz {
            write!(f, " @ {hz:.2} Hz")?;
        }
        Ok(())
    }
}

/// Refresh rates closer than this are the same mode (CRT modes are quoted
/// as 85 Hz and run at 85.06).
pub const REFRESH_TOLERANCE_HZ: f64 = 0.5;

/// One output found on the server.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputInfo {
    /// Its name.
    pub name: String,
    /// Position among the active outputs.
    pub index: usize,
    /// Left edge on the X screen.
    pub x: i16,
    /// Top edge on the X screen.
    pub y: i16,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Refresh rate from the mode's timings, if the server gives them.
    pub refresh_hz: Option<f64>,
    /// The RandR CRTC driving it, if it came from RandR.
    pub crtc: Option<randr::Crtc>,
}

impl OutputInfo {
    /// `1024x768+0+0 @ 85.00 Hz` (or `@ ? Hz` when unknown).
    pub fn mode_string(&self) -> String {
        match self.refresh_hz {
            Some(hz) => format!("{}x{} @ {hz:.2} Hz", self.width, self.height),
            None => format!("{}x{} @ ? Hz", self.width, self.height),
        }
    }

    /// Checks the output against the configured mode. An unknown refresh
    /// rate (virtual servers) is accepted with a warning.
    pub fn check_mode(&self, expected: &ExpectedMode) -> Result<(), DisplayError> {
        let wrong = || DisplayError::WrongMode {
            output: self.name.clone(),
            actual: self.mode_string(),
            expected: expected.to_string(),
        };
        if (self.width, self.height) != (expected.width, expected.height) {
            return Err(wrong());
        }
        match (self.refresh_hz, expected.refresh_hz) {
            (Some(a), Some(e)) if (a - e).abs() > REFRESH_TOLERANCE_HZ => Err(wrong()),
            (None, Some(e)) => {
                tracing::warn!(
                    output = %self.name,
                    "the server does not report a refresh rate; assuming the configured {e} Hz"
                );
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

/// Refresh rate of a RandR mode, from its dot clock and totals.
pub fn mode_refresh_hz(mode: &randr::ModeInfo) -> Option<f64> {
    let mut lines = mode.vtotal as f64;
    if u32::from(mode.mode_flags) & u32::from(randr::ModeFlag::DOUBLE_SCAN) != 0 {
        lines *= 2.0;
    }
    if u32::from(mode.mode_flags) & u32::from(randr::ModeFlag::INTERLACE) != 0 {
        lines /= 2.0;
    }
    let dots = mode.htotal as f64 * lines;
    (mode.dot_clock > 0 && dots > 0.0).then(|| mode.dot_clock as f64 / dots)
}

/// The active outputs of `screen`.
pub fn list_outputs(conn: &impl Connection, screen: &Screen) -> Vec<OutputInfo> {
    let mut outputs = randr_outputs(conn, screen).unwrap_or_else(|why| {
        tracing::debug!("no RandR outputs ({why}); using the core screen");
        Vec::new()
    });
    if outputs.is_empty() {
        outputs.push(OutputInfo {
            name: "screen".into(),
            index: 0,
            x: 0,
            y: 0,
            width: screen.width_in_pixels as u32,
            height: screen.height_in_pixels as u32,
            refresh_hz: None,
            crtc: None,
        });
    }
    outputs
}

fn randr_outputs(conn: &impl Connection, screen: &Screen) -> Result<Vec<OutputInfo>, String> {
    let e = |what: &str, err: &dyn fmt::Display| format!("{what}: {err}");
    let ext = conn
        .extension_information(randr::X11_EXTENSION_NAME)
        .map_err(|err| e("RandR lookup", &err))?;
    if ext.is_none() {
        return Err("server has no RandR".into());
    }
    let version = conn
        .randr_query_version(1, 3)
        .map_err(|err| e("RandR version", &err))?
        .reply()
        .map_err(|err| e("RandR version", &err))?;
    if (version.major_version, version.minor_version) < (1, 2) {
        return Err(format!(
            "RandR {}.{} has no outputs",
            version.major_version, version.minor_version
        ));
    }
    let res = conn
        .randr_get_screen_resources_current(screen.root)
        .map_err(|err| e("RandR resources", &err))?
        .reply()
        .map_err(|err| e("RandR resources", &err))?;
    let mut out = Vec::new();
    for &output in &res.outputs {
        let info = conn
            .randr_get_output_info(output, res.config_timestamp)
            .map_err(|err| e("RandR output", &err))?
            .reply()
            .map_err(|err| e("RandR output", &err))?;
        if info.connection != randr::Connection::CONNECTED || info.crtc == 0 {
            continue;
        }
        let crtc = conn
            .randr_get_crtc_info(info.crtc, res.config_timestamp)
            .map_err(|err| e("RandR CRTC", &err))?
            .reply()
            .map_err(|err| e("RandR CRTC", &err))?;
        if crtc.mode == 0 || crtc.width == 0 {
            continue;
        }
        let refresh_hz = res
            .modes
            .iter()
            .find(|m| m.id == crtc.mode)
            .and_then(mode_refresh_hz);
        out.push(OutputInfo {
            name: String::from_utf8_lossy(&info.name).into_owned(),
            index: out.len(),
            x: crtc.x,
            y: crtc.y,
            width: crtc.width as u32,
            height: crtc.height as u32,
            refresh_hz,
            crtc: Some(info.crtc),
        });
    }
    Ok(out)
}

/// Picks the selected output, or says which ones exist.
pub fn select_output(
    outputs: &[OutputInfo],
    selector: &OutputSelector,
) -> Result<OutputInfo, DisplayError> {
    let found = match selector {
        OutputSelector::Name(name) => outputs.iter().find(|o| &o.name == name),
        OutputSelector::Index(i) => outputs.get(*i),
    };
    found.cloned().ok_or_else(|| DisplayError::NoSuchOutput {
        wanted: selector.to_string(),
        available: describe(outputs),
    })
}

/// `#0 screen 1024x768+0+0 @ 60.00 Hz, #1 ...`
pub fn describe(outputs: &[OutputInfo]) -> String {
    if outputs.is_empty() {
        return "none".into();
    }
    outputs
        .iter()
        .map(|o| {
            format!(
                "#{} {} {}x{}+{}+{} @ {}",
                o.index,
                o.name,
                o.width,
                o.height,
                o.x,
                o.y,
                o.refresh_hz
                    .map_or("? Hz".to_string(), |hz| format!("{hz:.2} Hz"))
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn out(name: &str, index: usize, hz: Option<f64>) -> OutputInfo {
        OutputInfo {
            name: name.into(),
            index,
            x: 0,
            y: 0,
            width: 1024,
            height: 768,
            refresh_hz: hz,
            crtc: None,
        }
    }

    #[test]
    fn selectors_parse_by_digits() {
        assert_eq!(
            "1".parse::<OutputSelector>().unwrap(),
            OutputSelector::Index(1)
        );
        assert_eq!(
            " DVI-0 ".parse::<OutputSelector>().unwrap(),
            OutputSelector::Name("DVI-0".into())
        );
    }

    #[test]
    fn missing_output_lists_the_present_ones() {
        let outs = [out("screen", 0, Some(60.0))];
        let e = select_output(&outs, &OutputSelector::Name("DVI-9".into())).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("DVI-9") && msg.contains("#0 screen 1024x768+0+0"),
            "{msg}"
        );
        assert!(select_output(&outs, &OutputSelector::Index(1)).is_err());
        assert_eq!(
            select_output(&outs, &OutputSelector::Index(0))
                .unwrap()
                .name,
            "screen"
        );
    }

    #[test]
    fn mode_check_compares_size_and_refresh() {
        let o = out("VGA-0", 0, Some(85.06));
        let want = |w, h, hz| ExpectedMode {
            width: w,
            height: h,
            refresh_hz: hz,
        };
        assert!(o.check_mode(&want(1024, 768, Some(85.0))).is_ok());
        let e = o
            .check_mode(&want(1024, 768, Some(60.0)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("85.06") && e.contains("60.00"), "{e}");
        let e = o
            .check_mode(&want(1280, 1024, None))
            .unwrap_err()
            .to_string();
        assert!(e.contains("1280x1024") && e.contains("1024x768"), "{e}");
        assert!(out("screen", 0, None)
            .check_mode(&want(1024, 768, Some(85.0)))
            .is_ok());
    }

    #[test]
    fn refresh_from_mode_timings() {
        // VESA 1024x768 @ 85 Hz: 94.5 MHz, 1376 x 808.
        let mode = randr::ModeInfo {
            id: 1,
            width: 1024,
            height: 768,
            dot_clock: 94_500_000,
            hsync_start: 1072,
            hsync_end: 1168,
            htotal: 1376,
            hskew: 0,
            vsync_start: 769,
            vsync_end: 772,
            vtotal: 808,
            name_len: 0,
            mode_flags: randr::ModeFlag::from(0u32),
        };
        let hz = mode_refresh_hz(&mode).unwrap();
        assert!((hz - 85.0).abs() < 0.1, "{hz}");
        let zero = randr::ModeInfo {
            dot_clock: 0,
            ..mode
        };
        assert_eq!(mode_refresh_hz(&zero), None);
    }
}
