//! Camera faults on demand, by script and by seeded rate, and a memory-card
//! model.
//!
//! A simulated camera backend asks [`FaultPlan::next_fault`] once per call
//! it serves, naming the [`CameraOp`]; the plan answers with the fault to
//! act out, if any. Scripted faults fire on the n-th call of an operation
//! ("the third capture fails with an I/O error"), rate faults with a seeded
//! probability per call. [`FaultPlan::unfired`] lists scripted faults that
//! never fired, so a test can insist its script was used up. A disconnect
//! moves the camera to a new USB address ([`FaultPlan::usb_address`]).

use crate::error::{Error, Result};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The camera call being served, the faults acted out and the faults fixed
/// in advance: plain data below the lab, read by the rig's configuration
/// (`[sim.faults] scripted`) as they are.
pub use devices::sim::lab_settings::{CameraOp, FaultKind, ScheduledFault};

/// Probabilities per call (each in `[0, 1)`) of each fault kind, where it
/// applies. Card-full comes from the [`Card`], not from a rate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultRates {
    /// Device busy.
    pub busy: f64,
    /// I/O error.
    pub io_error: f64,
    /// Hang.
    pub hang: f64,
    /// Disconnect.
    pub disconnect: f64,
    /// Stale file.
    pub stale_file: f64,
    /// Crash.
    pub crash: f64,
}

/// A fault that fired.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FiredFault {
    /// The operation.
    pub op: CameraOp,
    /// Its call number.
    pub call: u64,
    /// The fault.
    pub kind: FaultKind,
    /// Whether it came from the script (else from a rate).
    pub scripted: bool,
}

/// A USB bus address, `usb:BBB,DDD` as libgphoto2 writes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct UsbAddress {
    /// Bus number.
    pub bus: u8,
    /// Device number (changes on every reconnection).
    pub device: u8,
}

impl std::fmt::Display for UsbAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "usb:{:03},{:03}", self.bus, self.device)
    }
}

/// Configuration of a [`FaultPlan`] (TOML).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    /// Faults at fixed calls.
    pub scripted: Vec<ScheduledFault>,
    /// Faults at random calls.
    pub rates: FaultRates,
    /// Seconds a disconnected camera stays away before it reappears.
    pub disconnect_downtime_s: f64,
}

/// Which faults happen when.
#[derive(Clone, Debug)]
pub struct FaultPlan {
    config: FaultConfig,
    calls: BTreeMap<CameraOp, u64>,
    fired: Vec<FiredFault>,
    usb: UsbAddress,
}

impl Default for FaultPlan {
    fn default() -> Self {
        FaultPlan::none()
    }
}

impl FaultPlan {
    /// No faults at all.
    pub fn none() -> FaultPlan {
        FaultPlan::new(FaultConfig::default()).expect("empty plan is valid")
    }

    /// A plan from configuration, validated.
    pub fn new(config: FaultConfig) -> Result<FaultPlan> {
        let r = &config.rates;
        for (name, v) in [
            ("busy", r.busy),
            ("io_error", r.io_error),
            ("hang", r.hang),
            ("disconnect", r.disconnect),
            ("stale_file", r.stale_file),
            ("crash", r.crash),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(Error::invalid(
                    format!("faults.rates.{name}"),
                    format!("{v} is not in [0, 1)"),
                ));
            }
        }
        for (i, s) in config.scripted.iter().enumerate() {
            if s.nth == 0 {
                return Err(Error::invalid(
                    format!("faults.scripted[{i}].nth"),
                    "calls count from 1",
                ));
            }
            if !s.kind.applies_to(s.op) {
                return Err(Error::invalid(
                    format!("faults.scripted[{i}]"),
                    format!("{:?} cannot happen during {:?}", s.kind, s.op),
                ));
            }
        }
        if !(config.disconnect_downtime_s.is_finite() && config.disconnect_downtime_s >= 0.0) {
            return Err(Error::invalid(
                "faults.disconnect_downtime_s",
                "must be >= 0",
            ));
        }
        Ok(FaultPlan {
            config,
            calls: BTreeMap::new(),
            fired: Vec::new(),
            usb: UsbAddress { bus: 1, device: 7 },
        })
    }

    /// Only the given scripted faults.
    pub fn scripted(faults: Vec<ScheduledFault>) -> Result<FaultPlan> {
        FaultPlan::new(FaultConfig {
            scripted: faults,
            ..Default::default()
        })
    }

    /// Only random faults at `rates`.
    pub fn with_rates(rates: FaultRates) -> Result<FaultPlan> {
        FaultPlan::new(FaultConfig {
            rates,
            ..Default::default()
        })
    }

    /// Parses a TOML document; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<FaultPlan> {
        let cfg: FaultConfig = toml::from_str(text).map_err(|e| Error::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        FaultPlan::new(cfg).map_err(|e| Error::Parse {
            path: origin.into(),
            message: e.to_string(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FaultConfig {
        &self.config
    }

    /// Counts a call of `op` and says which fault, if any, it suffers.
    /// Scripted faults win over rates; rates are drawn from `rng` in a
    /// fixed order, so a seeded generator gives a reproducible run.
    pub fn next_fault(&mut self, op: CameraOp, rng: &mut Rng) -> Option<FaultKind> {
        let n = self.calls.entry(op).or_insert(0);
        *n += 1;
        let call = *n;
        let scripted = self
            .config
            .scripted
            .iter()
            .find(|s| s.op == op && s.nth == call)
            .map(|s| s.kind);
        let kind = scripted.or_else(|| {
            let r = self.config.rates;
            let mut pick = None;
            for (kind, p) in [
                (FaultKind::Crash, r.crash),
                (FaultKind::Disconnect, r.disconnect),
                (FaultKind::Hang, r.hang),
                (FaultKind::IoError, r.io_error),
                (FaultKind::StaleFile, r.stale_file),
                (FaultKind::Busy, r.busy),
            ] {
                // Always draw, so the stream does not depend on earlier outcomes.
                let u = rng.uniform();
                if pick.is_none() && p > 0.0 && kind.applies_to(op) && u < p {
                    pick = Some(kind);
                }
            }
            pick
        })?;
        if kind == FaultKind::Disconnect {
            self.usb.device = if self.usb.device >= 127 {
                2
            } else {
                self.usb.device + 1
            };
        }
        self.fired.push(FiredFault {
            op,
            call,
            kind,
            scripted: scripted.is_some(),
        });
        Some(kind)
    }

    /// Calls of `op` counted so far.
    pub fn calls(&self, op: CameraOp) -> u64 {
        self.calls.get(&op).copied().unwrap_or(0)
    }

    /// Faults that fired, in order.
    pub fn fired(&self) -> &[FiredFault] {
        &self.fired
    }

    /// Scripted faults whose call has not come yet.
    pub fn unfired(&self) -> Vec<ScheduledFault> {
        self.config
            .scripted
            .iter()
            .filter(|s| self.calls(s.op) < s.nth)
            .copied()
            .collect()
    }

    /// Where the camera is on the bus now (changes after each disconnect).
    pub fn usb_address(&self) -> UsbAddress {
        self.usb
    }
}

/// One file on the card.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CardFile {
    /// Camera path, `/store_00010001/DCIM/100CANON/IMG_0001.JPG`.
    pub name: String,
    /// Size in bytes.
    pub bytes: u64,
}

/// The camera's memory card: capacity and the files on it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Card {
    /// Capacity in bytes.
    pub capacity_bytes: u64,
    /// Files in the order they were written.
    pub files: Vec<CardFile>,
    next_number: u32,
}

impl Card {
    /// An empty card of `capacity_bytes`.
    pub fn new(capacity_bytes: u64) -> Card {
        Card {
            capacity_bytes,
            files: Vec::new(),
            next_number: 1,
        }
    }

    /// Bytes used.
    pub fn used_bytes(&self) -> u64 {
        self.files.iter().map(|f| f.bytes).sum()
    }

    /// Bytes free.
    pub fn free_bytes(&self) -> u64 {
        self.capacity_bytes.saturating_sub(self.used_bytes())
    }

    /// Shots of `bytes_per_shot` that still fit.
    pub fn shots_left(&self, bytes_per_shot: u64) -> u32 {
        (self.free_bytes() / bytes_per_shot.max(1)).min(u32::MAX as u64) as u32
    }

    /// Stores one shot's files (`(extension, bytes)` each, e.g. `("JPG",
    /// 2_000_000)`) under the next image number; all or nothing.
    pub fn store(&mut self, files: &[(&str, u64)]) -> std::result::Result<Vec<String>, FaultKind> {
        let need: u64 = files.iter().map(|f| f.1).sum();
        if need > self.free_bytes() {
            return Err(FaultKind::CardFull);
        }
        let n = self.next_number;
        self.next_number = if n >= 9999 { 1 } else { n + 1 };
        let names: Vec<String> = files
            .iter()
            .map(|(ext, _)| format!("/store_00010001/DCIM/100CANON/IMG_{n:04}.{ext}"))
            .collect();
        for (name, (_, bytes)) in names.iter().zip(files) {
            self.files.push(CardFile {
                name: name.clone(),
                bytes: *bytes,
            });
        }
        Ok(names)
    }

    /// Deletes a file (after download); false if it was not there.
    pub fn delete(&mut self, name: &str) -> bool {
        let before = self.files.len();
        self.files.retain(|f| f.name != name);
        self.files.len() != before
    }

    /// The file written before `name` (what a stale download returns).
    pub fn previous(&self, name: &str) -> Option<&CardFile> {
        let i = self.files.iter().position(|f| f.name == name)?;
        i.checked_sub(1).map(|j| &self.files[j])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripted_faults_fire_once_at_their_call() {
        let mut plan = FaultPlan::scripted(vec![
            ScheduledFault {
                op: CameraOp::Capture,
                nth: 3,
                kind: FaultKind::IoError,
            },
            ScheduledFault {
                op: CameraOp::Capture,
                nth: 5,
                kind: FaultKind::Disconnect,
            },
            ScheduledFault {
                op: CameraOp::Download,
                nth: 9,
                kind: FaultKind::StaleFile,
            },
        ])
        .unwrap();
        let mut rng = Rng::new(1);
        let got: Vec<_> = (0..6)
            .map(|_| plan.next_fault(CameraOp::Capture, &mut rng))
            .collect();
        assert_eq!(
            got,
            vec![
                None,
                None,
                Some(FaultKind::IoError),
                None,
                Some(FaultKind::Disconnect),
                None
            ]
        );
        assert_eq!(plan.usb_address().to_string(), "usb:001,008");
        assert_eq!(plan.unfired().len(), 1);
        assert_eq!(plan.fired().len(), 2);
        assert!(FaultPlan::scripted(vec![ScheduledFault {
            op: CameraOp::Health,
            nth: 1,
            kind: FaultKind::CardFull
        }])
        .is_err());
    }

    #[test]
    fn rates_are_seeded_and_roughly_right() {
        let rates = FaultRates {
            busy: 0.1,
            crash: 0.01,
            ..Default::default()
        };
        let run = |seed| {
            let mut plan = FaultPlan::with_rates(rates).unwrap();
            let mut rng = Rng::new(seed);
            (0..5000)
                .map(|_| plan.next_fault(CameraOp::Capture, &mut rng))
                .collect::<Vec<_>>()
        };
        let a = run(4);
        assert_eq!(a, run(4));
        let busy = a.iter().filter(|f| **f == Some(FaultKind::Busy)).count();
        assert!((400..600).contains(&busy), "{busy}");
        assert!(a.contains(&Some(FaultKind::Crash)));
        let e = FaultPlan::from_toml_str("[rates]\nbusy = 1.5", Path::new("f.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.toml") && e.contains("rates.busy"), "{e}");
        let p = FaultPlan::from_toml_str(
            "[[scripted]]\nop = \"capture\"\nnth = 2\nkind = \"card-full\"\n",
            Path::new("f.toml"),
        )
        .unwrap();
        assert_eq!(p.unfired().len(), 1);
    }

    #[test]
    fn card_fills_up() {
        let mut card = Card::new(5_000_000);
        let a = card.store(&[("JPG", 2_000_000)]).unwrap();
        let b = card.store(&[("JPG", 2_000_000)]).unwrap();
        assert!(a[0].ends_with("IMG_0001.JPG") && b[0].ends_with("IMG_0002.JPG"));
        assert_eq!(card.store(&[("JPG", 2_000_000)]), Err(FaultKind::CardFull));
        assert_eq!(card.previous(&b[0]).unwrap().name, a[0]);
        assert!(card.delete(&a[0]));
        assert_eq!(card.shots_left(2_000_000), 1);
    }
}
