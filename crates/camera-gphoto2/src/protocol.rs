//! The line protocol between the supervisor and the camera host process.
//!
//! One JSON object per line each way: the supervisor writes a
//! [`HostRequest`], the host answers with exactly one [`HostReply`].

use devices::{
    CameraErrorKind, CameraEvent, CameraHealth, CameraInfo, CapturedFile, ExposureSettings,
    SettingCorrection,
};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// What to do with a body found on autofocus when it is opened.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AutofocusPolicy {
    /// Switch it to manual focus; refuse it when the body does not let the
    /// host (its lens switch owns the focus mode).
    #[default]
    SwitchToManual,
    /// Refuse it: the operator sets the lens to MF.
    Refuse,
    /// Shoot with autofocus: each release waits for focus, and a shot whose
    /// focus is not found fails as such.
    Allow,
}

/// What the supervisor asks the host to do.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "kebab-case")]
pub enum HostRequest {
    /// Opens the camera by model and port (no autodetection: it leaks).
    Open {
        /// Model as libgphoto2 lists it (`PTP/IP Camera`, `Canon EOS 5D Mark II`).
        model: String,
        /// Port (`usb:001,007`, `ptpip:127.0.0.1:15740:15740`).
        port: String,
        /// List every file on the card in the reply (for clearing the
        /// files this run left).
        list_card: bool,
        /// A body on autofocus: switch, refuse or allow.
        #[serde(default)]
        autofocus: AutofocusPolicy,
        /// Let a body that offers no card as capture target shoot to its
        /// RAM (every shot is then downloaded from there); otherwise
        /// opening it fails.
        #[serde(default)]
        allow_ram_target: bool,
        /// Stop (SIGTERM) the processes that hold the camera (the USB
        /// device, or the PTP/IP body's one connection), then try once more.
        #[serde(default)]
        stop_holders: bool,
    },
    /// Deletes these files from the card (camera paths, folder and name);
    /// files already gone are skipped.
    DeleteFiles {
        /// `/store_00010001/DCIM/100CANON/IMG_0001.JPG`, ...
        paths: Vec<String>,
    },
    /// Applies shutter, ISO and aperture.
    SetExposure {
        /// The settings.
        settings: ExposureSettings,
    },
    /// Takes one shot, downloads its files.
    Capture {
        /// Destination directory.
        dest_dir: PathBuf,
        /// File name stem.
        stem: String,
        /// Compare each JPEG's EXIF with the settings last applied.
        check_exif: bool,
        /// Delete the files from the card once downloaded.
        delete_from_card: bool,
        /// Files the shot makes (2 for RAW+JPEG).
        expect_files: u32,
        /// How long to wait for a file after the camera reported the
        /// capture complete, or for the rest of a shot's files after its
        /// first (bodies that send no CaptureComplete).
        complete_grace: std::time::Duration,
    },
    /// Battery, free space, shots left.
    Health,
    /// One harmless exchange so the camera does not power off.
    KeepAwake,
    /// Events queued in libgphoto2.
    DrainEvents,
    /// Closes the camera; the host exits.
    Close,
}

/// The host's answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "result", rename_all = "kebab-case")]
pub enum HostReply {
    /// The camera is open.
    Opened {
        /// Model and port.
        info: CameraInfo,
        /// Every file on the card (camera paths), when asked.
        on_card: Vec<String>,
        /// The body stays on autofocus (allowed by the policy).
        #[serde(default)]
        autofocus: bool,
    },
    /// Files deleted from the card.
    Deleted {
        /// The camera paths deleted (not those already gone).
        paths: Vec<String>,
    },
    /// Done, nothing to report.
    Done,
    /// A shot's files.
    Captured {
        /// Files written.
        files: Vec<CapturedFile>,
        /// Where they were on the camera (`/store_00010001/DCIM/100CANON/IMG_0001.JPG`).
        camera_paths: Vec<String>,
        /// Whether the capture target had drifted off the card and was set back.
        target_fixed: bool,
        /// Settings read back after the shot (and at opening) that had
        /// drifted and were set back.
        #[serde(default)]
        corrections: Vec<SettingCorrection>,
    },
    /// Health figures.
    Health {
        /// The figures.
        health: CameraHealth,
    },
    /// Queued events.
    Events {
        /// The events.
        events: Vec<CameraEvent>,
    },
    /// The call failed.
    Failed {
        /// Kind, deciding the recovery.
        kind: CameraErrorKind,
        /// What was being done.
        operation: String,
        /// Details.
        detail: String,
        /// Settings set back before the call failed (a shot from RAM puts
        /// the target back on the card at once).
        #[serde(default)]
        corrections: Vec<SettingCorrection>,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use hemi::ShutterSpeed;

    #[test]
    fn requests_and_replies_are_single_json_lines() {
        let r = HostRequest::SetExposure {
            settings: ExposureSettings {
                shutter: ShutterSpeed::from_label("1/125").unwrap(),
                iso: 100,
                aperture: 8.0,
            },
        };
        let line = serde_json::to_string(&r).unwrap();
        assert!(!line.contains('\n'));
        assert!(line.contains("\"op\":\"set-exposure\""), "{line}");
        assert_eq!(serde_json::from_str::<HostRequest>(&line).unwrap(), r);
        let e = HostReply::Events {
            events: vec![CameraEvent::CaptureComplete, CameraEvent::Other("x".into())],
        };
        let line = serde_json::to_string(&e).unwrap();
        assert_eq!(serde_json::from_str::<HostReply>(&line).unwrap(), e);
        assert!(serde_json::from_str::<HostRequest>("{\"op\":\"nope\"}").is_err());
    }
}
