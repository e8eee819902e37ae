//! The camera on the USB bus: finding it, noticing it move, resetting it.
//!
//! A DSLR that hiccups drops off the bus and comes back at a new address;
//! libgphoto2's port (`usb:BUS,ADDR`) then points at nothing. [`UsbTracker`]
//! turns successive enumerations into [`UsbChange`]s and
//! [`recovery_step`] decides what to do — pure logic, tested without a
//! device. [`find_cameras`] and [`reset_device`] are the real bus.

use devices::{CameraError, CameraErrorKind};
use std::time::Duration;

/// Canon's USB vendor id.
pub const CANON_VENDOR_ID: u16 = 0x04A9;

/// A camera seen on the bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UsbCamera {
    /// Bus number.
    pub bus: u8,
    /// Device address on the bus (changes on re-enumeration).
    pub address: u8,
    /// Vendor id.
    pub vendor_id: u16,
    /// Product id (one per model).
    pub product_id: u16,
    /// Physical port path (`1-2.3`): stays when the address changes.
    pub port_path: String,
    /// The body's USB serial number where the bus tells it (sysfs): stays
    /// when the body is power-cycled, reset or plugged into another port.
    pub serial: Option<String>,
}

impl UsbCamera {
    /// The libgphoto2 port string, `usb:001,007`.
    pub fn gphoto_port(&self) -> String {
        format!("usb:{:03},{:03}", self.bus, self.address)
    }
}

/// Parses a libgphoto2 USB port (`usb:001,007`) into bus and address.
pub fn parse_usb_port(port: &str) -> Option<(u8, u8)> {
    let rest = port.strip_prefix("usb:")?;
    let (b, a) = rest.split_once(',')?;
    Some((b.trim().parse().ok()?, a.trim().parse().ok()?))
}

/// A process that has a file open.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Holder {
    /// Its process id.
    pub pid: u32,
    /// Its command line, arguments joined by spaces.
    pub command: String,
}

/// The device node of a USB device, `/dev/bus/usb/BBB/DDD`.
pub fn device_node(bus: u8, address: u8) -> std::path::PathBuf {
    std::path::PathBuf::from(format!("/dev/bus/usb/{bus:03}/{address:03}"))
}

/// The processes that have `path` open, from `/proc/*/fd` (those this
/// process may look into: all of them as root).
pub fn holders_of(path: &std::path::Path) -> Vec<Holder> {
    holders_where(|target| target == path)
}

/// The processes other than this one with an open file whose link target
/// `matches`.
fn holders_where(matches: impl Fn(&std::path::Path) -> bool) -> Vec<Holder> {
    let me = std::process::id();
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for p in procs.flatten() {
        let Ok(pid) = p.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(fds) = std::fs::read_dir(p.path().join("fd")) else {
            continue;
        };
        let holds = fds
            .flatten()
            .any(|fd| std::fs::read_link(fd.path()).is_ok_and(|t| matches(&t)));
        if holds {
            let command = hemi::lock::command_line(pid).unwrap_or_default();
            out.push(Holder { pid, command });
        }
    }
    out
}

/// What to tell the operator when the camera at `node` cannot be claimed
/// because `holders` have it open: who, and the fix (for the desktop's
/// gvfs gphoto2 monitor, the exact commands).
pub fn claim_advice(node: &std::path::Path, holders: &[Holder]) -> String {
    if holders.is_empty() {
        return format!(
            "another process holds the camera's USB device {} (none could be named from /proc: look with `fuser -v {}` as root); stop it, then resume",
            node.display(),
            node.display()
        );
    }
    let named: Vec<String> = holders
        .iter()
        .map(|h| format!("PID {} ({})", h.pid, h.command))
        .collect();
    let gvfs = holders.iter().any(|h| h.command.contains("gvfs"));
    let fix = if gvfs {
        "it is the desktop's gphoto2 monitor (gvfs): unmount the camera with `gio mount -s gphoto2`, and keep it from coming back with `systemctl --user mask --now gvfs-gphoto2-volume-monitor.service`, then resume".to_string()
    } else {
        format!(
            "stop {} (`kill {}`), then resume",
            if holders.len() == 1 { "it" } else { "them" },
            holders
                .iter()
                .map(|h| h.pid.to_string())
                .collect::<Vec<_>>()
                .join(" ")
        )
    };
    format!(
        "the camera's USB device {} is held by {}: {fix}",
        node.display(),
        named.join(", ")
    )
}

/// The parts of a `ptpip:HOST:PORT[:EVENTPORT]` port: an IPv4 address
/// and the command port.
pub fn parse_ptpip_port(port: &str) -> Option<(std::net::Ipv4Addr, u16)> {
    let rest = port.strip_prefix("ptpip:")?;
    let mut parts = rest.split(':');
    let ip = parts.next()?.trim().parse().ok()?;
    let p = parts
        .next()
        .map_or(Some(15740), |p| p.trim().parse().ok())?;
    Some((ip, p))
}

/// The processes other than this one with a TCP connection established to
/// `ip:port` (a PTP/IP body takes one host; whoever holds it keeps every
/// other out), from `/proc/net/tcp` and the sockets in `/proc/*/fd`.
pub fn socket_holders(ip: std::net::Ipv4Addr, port: u16) -> Vec<Holder> {
    let Ok(table) = std::fs::read_to_string("/proc/net/tcp") else {
        return Vec::new();
    };
    // /proc/net/tcp writes an IPv4 address as the hex of its
    // native-endian word (127.0.0.1 is 0100007F on little-endian hosts).
    let want = format!("{:08X}:{port:04X}", u32::from_ne_bytes(ip.octets()));
    let inodes: std::collections::HashSet<String> = table
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            // sl, local, remote, state (01: established), ..., inode at 9
            (f.len() > 9 && f[2] == want && f[3] == "01").then(|| f[9].to_string())
        })
        .collect();
    if inodes.is_empty() {
        return Vec::new();
    }
    let sockets: std::collections::HashSet<std::path::PathBuf> = inodes
        .iter()
        .map(|i| std::path::PathBuf::from(format!("socket:[{i}]")))
        .collect();
    holders_where(|target| sockets.contains(target))
}

/// What to tell the operator when the PTP/IP body at `port` refuses this
/// host because `holders` are connected to it.
pub fn socket_advice(port: &str, holders: &[Holder]) -> String {
    let named: Vec<String> = holders
        .iter()
        .map(|h| format!("PID {} ({})", h.pid, h.command))
        .collect();
    format!(
        "the camera at {port} takes one host and is held by {}: stop {} (`kill {}`, or set camera.gphoto2.stop_holders = true), then resume",
        named.join(", "),
        if holders.len() == 1 { "it" } else { "them" },
        holders
            .iter()
            .map(|h| h.pid.to_string())
            .collect::<Vec<_>>()
            .join(" ")
    )
}

/// Asks `holders` to end (SIGTERM) and waits up to `wait` for them to be
/// gone (or dead and not yet reaped by their parent); returns those that
/// still run.
pub fn stop_holders(holders: &[Holder], wait: std::time::Duration) -> Vec<Holder> {
    for h in holders {
        if let Ok(pid) = libc::pid_t::try_from(h.pid) {
            tracing::warn!(
                pid = h.pid,
                command = h.command,
                "stopping the process that holds the camera"
            );
            // SAFETY: kill(2) with a pid read from /proc; it touches no memory.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
        }
    }
    let running = |h: &&Holder| {
        std::fs::read_to_string(format!("/proc/{}/stat", h.pid)).is_ok_and(|st| {
            let state = st
                .rsplit_once(')')
                .and_then(|(_, r)| r.split_whitespace().next());
            !matches!(state, Some("Z") | Some("X"))
        })
    };
    let started = std::time::Instant::now();
    loop {
        let left: Vec<Holder> = holders.iter().filter(running).cloned().collect();
        if left.is_empty() || started.elapsed() >= wait {
            return left;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

fn usb_err(op: &str, e: rusb::Error) -> CameraError {
    let kind = match e {
        rusb::Error::NoDevice | rusb::Error::NotFound => CameraErrorKind::Disconnected,
        rusb::Error::Timeout => CameraErrorKind::Timeout,
        rusb::Error::Busy => CameraErrorKind::Busy,
        rusb::Error::NotSupported => CameraErrorKind::Unsupported,
        _ => CameraErrorKind::Io,
    };
    CameraError::new(kind, op, e.to_string())
}

/// Every device of `vendor_id` on the buses (none is a valid answer).
pub fn find_cameras(vendor_id: u16) -> Result<Vec<UsbCamera>, CameraError> {
    let list = rusb::devices().map_err(|e| usb_err("usb enumerate", e))?;
    let mut out = Vec::new();
    for d in list.iter() {
        let Ok(desc) = d.device_descriptor() else {
            continue;
        };
        if desc.vendor_id() != vendor_id {
            continue;
        }
        let ports = d.port_numbers().unwrap_or_default();
        let path = ports
            .iter()
            .map(|p| p.to_string())
            .collect::<Vec<_>>()
            .join(".");
        out.push(UsbCamera {
            bus: d.bus_number(),
            address: d.address(),
            vendor_id: desc.vendor_id(),
            product_id: desc.product_id(),
            port_path: format!("{}-{path}", d.bus_number()),
            serial: sysfs_serial(&format!("{}-{path}", d.bus_number())),
        });
    }
    out.sort_by_key(|c| (c.bus, c.address));
    Ok(out)
}

/// The serial number the kernel read from a device's descriptor, from
/// `/sys/bus/usb/devices/PORT_PATH/serial`; read without opening the
/// device, so it works while another process holds it.
fn sysfs_serial(port_path: &str) -> Option<String> {
    let text = std::fs::read_to_string(format!("/sys/bus/usb/devices/{port_path}/serial")).ok()?;
    let text = text.trim();
    (!text.is_empty()).then(|| text.to_string())
}

/// The one body with serial number `serial` among `found`, named in the
/// error with what the bus does show when it is not there.
pub fn find_by_serial<'a>(
    found: &'a [UsbCamera],
    serial: &str,
) -> Result<&'a UsbCamera, CameraError> {
    found
        .iter()
        .find(|c| c.serial.as_deref() == Some(serial))
        .ok_or_else(|| {
            let seen: Vec<String> = found
                .iter()
                .map(|c| {
                    format!(
                        "{} (serial {})",
                        c.gphoto_port(),
                        c.serial.as_deref().unwrap_or("unknown")
                    )
                })
                .collect();
            CameraError::new(
                CameraErrorKind::Disconnected,
                "usb",
                format!(
                    "no camera with serial number {serial} on the USB bus (seen: {}); \
                     check camera.gphoto2.serial and that the body is switched on",
                    if seen.is_empty() {
                        "none".to_string()
                    } else {
                        seen.join(", ")
                    }
                ),
            )
        })
}

/// Resets the device at `bus`/`address` (a port reset: the camera
/// re-enumerates, usually at a new address).
pub fn reset_device(bus: u8, address: u8) -> Result<(), CameraError> {
    let list = rusb::devices().map_err(|e| usb_err("usb reset", e))?;
    let dev = list
        .iter()
        .find(|d| d.bus_number() == bus && d.address() == address)
        .ok_or_else(|| {
            CameraError::new(
                CameraErrorKind::Disconnected,
                "usb reset",
                format!("no device at bus {bus} address {address}"),
            )
        })?;
    let handle = dev.open().map_err(|e| usb_err("usb reset", e))?;
    match handle.reset() {
        // After a reset the old handle reports the device gone: that is success.
        Ok(()) | Err(rusb::Error::NotFound) | Err(rusb::Error::NoDevice) => Ok(()),
        Err(e) => Err(usb_err("usb reset", e)),
    }
}

/// What changed between two looks at the bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum UsbChange {
    /// First look, and the camera is there.
    Found(UsbCamera),
    /// Still at the same bus and address.
    Same(UsbCamera),
    /// Back, at a new address (the port string must change).
    Moved {
        /// Where it was.
        from: UsbCamera,
        /// Where it is.
        to: UsbCamera,
    },
    /// Not on the bus.
    Gone,
    /// Several candidates and none at the last known place.
    Ambiguous(Vec<UsbCamera>),
}

/// Follows one camera across enumerations.
#[derive(Clone, Debug, Default)]
pub struct UsbTracker {
    product_id: Option<u16>,
    last: Option<UsbCamera>,
}

impl UsbTracker {
    /// Tracks the camera with `product_id` (any product when `None`).
    pub fn new(product_id: Option<u16>) -> UsbTracker {
        UsbTracker {
            product_id,
            last: None,
        }
    }

    /// Tracks the camera last seen as `last` (its product, its port path).
    pub fn following(last: UsbCamera) -> UsbTracker {
        UsbTracker {
            product_id: Some(last.product_id),
            last: Some(last),
        }
    }

    /// Tracks the camera found at `bus`/`address` in `found`; `None` when
    /// nothing is there.
    pub fn at(found: &[UsbCamera], bus: u8, address: u8) -> Option<UsbTracker> {
        let cam = found
            .iter()
            .find(|c| c.bus == bus && c.address == address)?;
        Some(UsbTracker {
            product_id: Some(cam.product_id),
            last: Some(cam.clone()),
        })
    }

    /// The port to open after a failure, given a fresh enumeration: the
    /// same one, the camera's new one if it moved, or an error if it is
    /// gone or cannot be told from another body.
    pub fn port_after(
        &mut self,
        found: &[UsbCamera],
        current: &str,
    ) -> Result<String, CameraError> {
        match self.observe(found) {
            UsbChange::Same(_) => Ok(current.to_string()),
            UsbChange::Found(c) => Ok(c.gphoto_port()),
            UsbChange::Moved { from, to } => {
                tracing::warn!(
                    from = from.gphoto_port(),
                    to = to.gphoto_port(),
                    "camera re-enumerated at a new USB address"
                );
                Ok(to.gphoto_port())
            }
            UsbChange::Gone => Err(CameraError::new(
                CameraErrorKind::Disconnected,
                "usb",
                format!("camera last at {current} is not on the USB bus"),
            )),
            UsbChange::Ambiguous(c) => Err(CameraError::new(
                CameraErrorKind::Disconnected,
                "usb",
                format!(
                    "camera at {current} gone; {} other candidates on the bus",
                    c.len()
                ),
            )),
        }
    }

    /// Where the camera was last seen.
    pub fn last(&self) -> Option<&UsbCamera> {
        self.last.as_ref()
    }

    /// Updates from one enumeration.
    pub fn observe(&mut self, found: &[UsbCamera]) -> UsbChange {
        let candidates: Vec<&UsbCamera> = found
            .iter()
            .filter(|c| self.product_id.is_none_or(|p| c.product_id == p))
            .collect();
        let Some(last) = self.last.clone() else {
            return match candidates.as_slice() {
                [] => UsbChange::Gone,
                [one] => {
                    self.last = Some((*one).clone());
                    self.product_id.get_or_insert(one.product_id);
                    UsbChange::Found((*one).clone())
                }
                many => UsbChange::Ambiguous(many.iter().map(|c| (*c).clone()).collect()),
            };
        };
        if let Some(serial) = last.serial.as_deref() {
            return self.observe_serial(&candidates, last.clone(), serial);
        }
        if let Some(same) = candidates
            .iter()
            .find(|c| c.bus == last.bus && c.address == last.address)
        {
            return UsbChange::Same((*same).clone());
        }
        // Same physical port, or the only candidate: the camera moved.
        let moved = candidates
            .iter()
            .find(|c| c.port_path == last.port_path)
            .or(if candidates.len() == 1 {
                candidates.first()
            } else {
                None
            });
        match moved {
            Some(to) => {
                let to = (*to).clone();
                self.last = Some(to.clone());
                UsbChange::Moved { from: last, to }
            }
            None if candidates.is_empty() => UsbChange::Gone,
            None => UsbChange::Ambiguous(candidates.iter().map(|c| (*c).clone()).collect()),
        }
    }
}

impl UsbTracker {
    /// A body whose serial number is known is the body with that number,
    /// wherever it now is; another body of the same model, even alone on
    /// the bus or on the same port, is not it.
    fn observe_serial(
        &mut self,
        candidates: &[&UsbCamera],
        last: UsbCamera,
        serial: &str,
    ) -> UsbChange {
        let Some(to) = candidates
            .iter()
            .find(|c| c.serial.as_deref() == Some(serial))
        else {
            return UsbChange::Gone;
        };
        let to = (*to).clone();
        if to.bus == last.bus && to.address == last.address {
            return UsbChange::Same(to);
        }
        self.last = Some(to.clone());
        UsbChange::Moved { from: last, to }
    }
}

/// The next recovery step after a camera failure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RecoveryStep {
    /// Reopen at the same port.
    Reopen,
    /// Reopen at the camera's new port.
    ReopenAt(String),
    /// Reset the USB device, then look again.
    Reset {
        /// Bus.
        bus: u8,
        /// Address.
        address: u8,
    },
    /// Wait and look again (the camera is off the bus).
    WaitFor(Duration),
    /// Stop and ask the operator.
    GiveUp(String),
}

/// Decides what to do, given what the bus shows and how many reopens at the
/// same place failed already: reopen once, then reset, then give up; follow
/// a moved camera; wait for a vanished one up to `max_waits` times.
pub fn recovery_step(
    change: &UsbChange,
    failed_reopens: u32,
    waits: u32,
    max_waits: u32,
) -> RecoveryStep {
    match change {
        UsbChange::Found(c) => RecoveryStep::ReopenAt(c.gphoto_port()),
        UsbChange::Moved { to, .. } => RecoveryStep::ReopenAt(to.gphoto_port()),
        UsbChange::Same(c) => match failed_reopens {
            0 => RecoveryStep::Reopen,
            1 | 2 => RecoveryStep::Reset {
                bus: c.bus,
                address: c.address,
            },
            n => RecoveryStep::GiveUp(format!(
                "camera at {} failed {n} reopens, also after USB resets",
                c.gphoto_port()
            )),
        },
        UsbChange::Gone if waits < max_waits => RecoveryStep::WaitFor(Duration::from_secs(2)),
        UsbChange::Gone => RecoveryStep::GiveUp(format!(
            "camera absent from the USB bus after {waits} looks: check cable and power"
        )),
        UsbChange::Ambiguous(c) => RecoveryStep::GiveUp(format!(
            "{} candidate cameras on the bus; configure the product id",
            c.len()
        )),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_holder_of_a_device_node_is_found_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let node = dir.path().join("005");
        std::fs::write(&node, b"").unwrap();
        // A process holding the node open, as the desktop's monitor holds
        // the camera's USB device.
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .stdin(std::fs::File::open(&node).unwrap())
            .spawn()
            .unwrap();
        let holders = holders_of(&node);
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(holders.len(), 1, "{holders:?}");
        assert_eq!(holders[0].pid, child.id());
        assert_eq!(holders[0].command, "sleep 30");
        let advice = claim_advice(&node, &holders);
        assert!(
            advice.contains(&format!("PID {} (sleep 30)", child.id())),
            "{advice}"
        );
        assert!(
            advice.contains(&format!("`kill {}`", child.id())),
            "{advice}"
        );
        assert!(holders_of(&dir.path().join("nothing")).is_empty());
    }

    #[test]
    fn a_gvfs_holder_gets_the_exact_commands() {
        let node = device_node(1, 5);
        assert_eq!(node, std::path::Path::new("/dev/bus/usb/001/005"));
        let gvfs = [Holder {
            pid: 4242,
            command: "/usr/libexec/gvfsd-gphoto2 --spawner :1.5 /org/gtk/gvfs/exec_spaw/1".into(),
        }];
        let advice = claim_advice(&node, &gvfs);
        assert!(
            advice.contains("/dev/bus/usb/001/005 is held by PID 4242"),
            "{advice}"
        );
        assert!(advice.contains("`gio mount -s gphoto2`"), "{advice}");
        assert!(advice.contains("gvfs-gphoto2-volume-monitor"), "{advice}");
        let nobody = claim_advice(&node, &[]);
        assert!(nobody.contains("fuser -v /dev/bus/usb/001/005"), "{nobody}");
    }

    use super::*;

    fn cam(bus: u8, address: u8, path: &str) -> UsbCamera {
        UsbCamera {
            bus,
            address,
            vendor_id: CANON_VENDOR_ID,
            product_id: 0x3199,
            port_path: path.into(),
            serial: None,
        }
    }

    fn body(bus: u8, address: u8, path: &str, serial: &str) -> UsbCamera {
        UsbCamera {
            serial: Some(serial.into()),
            ..cam(bus, address, path)
        }
    }

    #[test]
    fn a_body_with_a_serial_number_is_followed_by_it_and_never_taken_for_another() {
        let mut t = UsbTracker::following(body(1, 7, "1-2", "0231"));
        // Plugged into another port after a power cycle, another body of
        // the same model now on the old port.
        let bus = [body(1, 8, "1-2", "0999"), body(2, 3, "2-1", "0231")];
        assert_eq!(
            t.observe(&bus),
            UsbChange::Moved {
                from: body(1, 7, "1-2", "0231"),
                to: body(2, 3, "2-1", "0231")
            }
        );
        assert_eq!(t.observe(&bus), UsbChange::Same(body(2, 3, "2-1", "0231")));
        // Only the other body is left: it is not the camera of this run.
        assert_eq!(t.observe(&[body(2, 3, "2-1", "0999")]), UsbChange::Gone);
        // Without serial numbers the lone candidate would have been taken.
        let mut blind = UsbTracker::following(cam(1, 7, "1-2"));
        assert!(matches!(
            blind.observe(&[cam(2, 3, "2-1")]),
            UsbChange::Moved { .. }
        ));
    }

    #[test]
    fn a_serial_number_picks_the_body_and_names_what_the_bus_shows() {
        let bus = [body(1, 8, "1-2", "0999"), body(2, 3, "2-1", "0231")];
        assert_eq!(
            find_by_serial(&bus, "0231").unwrap().gphoto_port(),
            "usb:002,003"
        );
        let e = find_by_serial(&bus, "4444").unwrap_err();
        assert_eq!(e.kind, CameraErrorKind::Disconnected);
        assert!(e.detail.contains("serial number 4444"), "{e}");
        assert!(e.detail.contains("usb:001,008 (serial 0999)"), "{e}");
        assert!(find_by_serial(&[], "1")
            .unwrap_err()
            .detail
            .contains("seen: none"));
    }

    #[test]
    fn ports_parse_and_print() {
        assert_eq!(parse_usb_port("usb:001,007"), Some((1, 7)));
        assert_eq!(parse_usb_port("ptpip:127.0.0.1:1"), None);
        assert_eq!(parse_usb_port("usb:1,x"), None);
        assert_eq!(cam(1, 7, "1-2").gphoto_port(), "usb:001,007");
    }

    #[test]
    fn tracker_follows_a_camera_that_comes_back_elsewhere() {
        let mut t = UsbTracker::new(None);
        assert_eq!(t.observe(&[]), UsbChange::Gone);
        assert_eq!(
            t.observe(&[cam(1, 7, "1-2")]),
            UsbChange::Found(cam(1, 7, "1-2"))
        );
        assert_eq!(
            t.observe(&[cam(1, 7, "1-2")]),
            UsbChange::Same(cam(1, 7, "1-2"))
        );
        assert_eq!(t.observe(&[]), UsbChange::Gone);
        assert_eq!(
            t.observe(&[cam(1, 9, "1-2")]),
            UsbChange::Moved {
                from: cam(1, 7, "1-2"),
                to: cam(1, 9, "1-2")
            }
        );
        assert_eq!(t.last(), Some(&cam(1, 9, "1-2")));
        // Two bodies, the tracked one on its port at a new address.
        let c = t.observe(&[cam(1, 3, "1-4"), cam(1, 11, "1-2")]);
        assert_eq!(
            c,
            UsbChange::Moved {
                from: cam(1, 9, "1-2"),
                to: cam(1, 11, "1-2")
            }
        );
        let mut other = cam(2, 5, "2-1");
        other.product_id = 0x1111;
        assert_eq!(t.observe(&[other]), UsbChange::Gone);
    }

    #[test]
    fn the_port_follows_a_camera_to_its_new_address() {
        let bus = [cam(1, 7, "1-2"), cam(1, 3, "1-4")];
        assert!(UsbTracker::at(&bus, 1, 9).is_none());
        let mut t = UsbTracker::at(&bus, 1, 7).unwrap();
        assert_eq!(t.port_after(&bus, "usb:001,007").unwrap(), "usb:001,007");
        let moved = [cam(1, 3, "1-4"), cam(1, 12, "1-2")];
        assert_eq!(t.port_after(&moved, "usb:001,007").unwrap(), "usb:001,012");
        let e = t.port_after(&[], "usb:001,012").unwrap_err();
        assert_eq!(e.kind, CameraErrorKind::Disconnected); // A camera opened later (after a power cycle) follows the body
                                                           // from where the run last saw it, not from the configured port.
        let mut later = UsbTracker::following(cam(1, 12, "1-2"));
        let again = [cam(1, 3, "1-4"), cam(1, 20, "1-2")];
        assert_eq!(
            later.port_after(&again, "usb:001,007").unwrap(),
            "usb:001,020"
        );
    }

    #[test]
    fn recovery_escalates_from_reopen_to_reset_to_giving_up() {
        let here = UsbChange::Same(cam(1, 7, "1-2"));
        assert_eq!(recovery_step(&here, 0, 0, 3), RecoveryStep::Reopen);
        assert_eq!(
            recovery_step(&here, 1, 0, 3),
            RecoveryStep::Reset { bus: 1, address: 7 }
        );
        assert!(matches!(
            recovery_step(&here, 3, 0, 3),
            RecoveryStep::GiveUp(_)
        ));
        let moved = UsbChange::Moved {
            from: cam(1, 7, "1-2"),
            to: cam(1, 9, "1-2"),
        };
        assert_eq!(
            recovery_step(&moved, 5, 0, 3),
            RecoveryStep::ReopenAt("usb:001,009".into())
        );
        assert!(matches!(
            recovery_step(&UsbChange::Gone, 0, 1, 3),
            RecoveryStep::WaitFor(_)
        ));
        assert!(matches!(
            recovery_step(&UsbChange::Gone, 0, 3, 3),
            RecoveryStep::GiveUp(_)
        ));
        let amb = UsbChange::Ambiguous(vec![cam(1, 2, "1-1"), cam(1, 3, "1-3")]);
        assert!(
            matches!(recovery_step(&amb, 0, 0, 3), RecoveryStep::GiveUp(m) if m.contains("2 candidate"))
        );
    }

    #[test]
    fn enumeration_runs_on_the_real_bus() {
        // No camera in CI is a valid outcome; the call itself must work.
        let found = find_cameras(CANON_VENDOR_ID).expect("USB enumeration");
        for c in &found {
            assert_eq!(c.vendor_id, CANON_VENDOR_ID);
            assert!(parse_usb_port(&c.gphoto_port()).is_some());
        }
        println!("Canon cameras on the bus: {}", found.len());
    }
}
