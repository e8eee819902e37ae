//! The Canon EOS extension (vendor extension 0x0000000B): operation and
//! property codes, Canon's value codes for shutter speed, aperture and ISO,
//! and the records of the GetEvent (0x9116) data block.
//!
//! An EOS body reports property values and new files not on the PTP event
//! channel but in the data of GetEvent, which the host polls: each record is
//! `u32 size, u32 type, payload`, and the block ends with an 8-byte record of
//! type 0.

use crate::wire::Writer;
use hemi::ShutterSpeed;

/// Vendor extension id of Canon.
pub const VENDOR_CANON: u32 = 0x0000_000B;

/// EOS operation codes.
pub mod op {
    /// GetStorageIDs (EOS).
    pub const GET_STORAGE_IDS: u16 = 0x9101;
    /// GetStorageInfo (EOS).
    pub const GET_STORAGE_INFO: u16 = 0x9102;
    /// GetDeviceInfoEx: the events and properties the body reports.
    pub const GET_DEVICE_INFO_EX: u16 = 0x9108;
    /// GetObjectInfoEx: a folder's entries in one data block.
    pub const GET_OBJECT_INFO_EX: u16 = 0x9109;
    /// SetDevicePropValueEx: data `u32 size, u32 property, value`.
    pub const SET_DEVICE_PROP_VALUE_EX: u16 = 0x9110;
    /// SetRemoteMode.
    pub const SET_REMOTE_MODE: u16 = 0x9114;
    /// SetEventMode.
    pub const SET_EVENT_MODE: u16 = 0x9115;
    /// GetEvent: the pending records.
    pub const GET_EVENT: u16 = 0x9116;
    /// TransferComplete (a shot held in RAM was fetched).
    pub const TRANSFER_COMPLETE: u16 = 0x9117;
    /// PCHDDCapacity (the host's free space, for shots to RAM).
    pub const PC_HDD_CAPACITY: u16 = 0x911A;
    /// KeepDeviceOn: resets the auto-power-off timer.
    pub const KEEP_DEVICE_ON: u16 = 0x911D;
    /// RemoteReleaseOn (1: half press, 2: full press).
    pub const REMOTE_RELEASE_ON: u16 = 0x9128;
    /// RemoteReleaseOff.
    pub const REMOTE_RELEASE_OFF: u16 = 0x9129;
}

/// GetEvent record types.
pub mod rec {
    /// A file is on the card.
    pub const OBJECT_ADDED_EX: u32 = 0xC181;
    /// A shot held in RAM waits to be fetched.
    pub const REQUEST_OBJECT_TRANSFER: u32 = 0xC186;
    /// A property's current value.
    pub const PROP_VALUE_CHANGED: u32 = 0xC189;
    /// A property's allowed values.
    pub const AVAIL_LIST_CHANGED: u32 = 0xC18A;
}

/// EOS property codes.
pub mod prop {
    /// Aperture (Canon Av code).
    pub const APERTURE: u32 = 0xD101;
    /// Shutter speed (Canon Tv code).
    pub const SHUTTER_SPEED: u32 = 0xD102;
    /// ISO (Canon ISO code).
    pub const ISO: u32 = 0xD103;
    /// Drive mode ([`DRIVE_SINGLE`], [`DRIVE_CONTINUOUS`]).
    pub const DRIVE_MODE: u32 = 0xD106;
    /// Focus mode ([`FOCUS_MANUAL`]: the lens switched to MF).
    pub const FOCUS_MODE: u32 = 0xD108;
    /// Battery (0 low, 1 half, 2 full, 4 three quarters, 5 quarter).
    pub const BATTERY_POWER: u32 = 0xD111;
    /// Shots that fit on the card.
    pub const AVAILABLE_SHOTS: u32 = 0xD11B;
    /// Capture destination: [`DEST_CARD`] or [`DEST_RAM`].
    pub const CAPTURE_DESTINATION: u32 = 0xD11C;
    /// Live view output device.
    pub const EVF_OUTPUT_DEVICE: u32 = 0xD1B0;
}

/// Focus mode value of a lens switched to manual focus. A copy stand
/// focuses once by hand on a still object; libgphoto2 then skips its wait
/// for autofocus results on each half press.
pub const FOCUS_MANUAL: u32 = 3;

/// Focus mode of a body that focuses by itself at each half press (One Shot AF).
pub const FOCUS_ONE_SHOT: u32 = 0;
/// Focus modes an AF lens offers: One Shot, AI Servo, AI Focus, Manual.
pub const FOCUS_MODES: [u32; 4] = [0, 1, 2, FOCUS_MANUAL];

/// Drive mode: one photograph per release.
pub const DRIVE_SINGLE: u32 = 0;
/// Drive mode: a burst for as long as the release is held.
pub const DRIVE_CONTINUOUS: u32 = 1;

/// Canon's "operation refused" response (a setting the body's switches own).
pub const RC_OPERATION_REFUSED: u16 = 0xA005;

/// Capture destination: the card.
pub const DEST_CARD: u32 = 2;
/// Capture destination: internal RAM, fetched by the host.
pub const DEST_RAM: u32 = 4;

/// Canon's code of a value on a third-stop scale: whole stops 8 apart from
/// `base`, one third +3, two thirds +5.
fn third_stop_code(base: i64, thirds: i64) -> u32 {
    let stops = thirds.div_euclid(3);
    let rest = [0, 3, 5][thirds.rem_euclid(3) as usize];
    (base + 8 * stops + rest) as u32
}

/// Canon Tv code of a shutter speed (1 s is 0x38, 1/125 is 0x70).
pub fn tv_code(s: ShutterSpeed) -> u32 {
    let thirds = (3.0 * (1.0 / s.label_seconds()).log2()).round() as i64;
    third_stop_code(0x38, thirds)
}

/// The shutter speed with that Tv code, if it is one of the set.
pub fn shutter_for_tv(code: u32) -> Option<ShutterSpeed> {
    ShutterSpeed::all().find(|&s| tv_code(s) == code)
}

/// Canon Av code of an f-number in 1/100 (f/1 is 0x08, f/8 is 0x38).
pub fn av_code(f_hundredths: u16) -> u32 {
    let n = f_hundredths as f64 / 100.0;
    let thirds = (6.0 * n.log2()).round() as i64;
    third_stop_code(0x08, thirds)
}

/// Canon ISO code (ISO 100 is 0x48).
pub fn iso_code(iso: u16) -> u32 {
    let thirds = (3.0 * (iso as f64 / 100.0).log2()).round() as i64;
    third_stop_code(0x48, thirds)
}

/// EOS battery code of a level in percent.
pub fn battery_code(percent: u8) -> u32 {
    match percent {
        0..=12 => 0,
        13..=37 => 5,
        38..=62 => 1,
        63..=87 => 4,
        _ => 2,
    }
}

/// A PropValueChanged record with a 32-bit value.
pub fn prop_value(w: &mut Writer, code: u32, value: u32) {
    w.u32(16);
    w.u32(rec::PROP_VALUE_CHANGED);
    w.u32(code);
    w.u32(value);
}

/// The GetDeviceInfoEx data: its length, then the event codes, the
/// property codes and an (empty) third list, each a `u32` count and values.
pub fn device_info_ex(events: &[u32], props: &[u32]) -> Vec<u8> {
    let mut lists = Writer::default();
    lists.array_u32(events);
    lists.array_u32(props);
    lists.array_u32(&[]);
    let lists = lists.into_bytes();
    let mut w = Writer::default();
    w.u32(4 + lists.len() as u32);
    w.bytes(&lists);
    w.into_bytes()
}

/// One folder entry of GetObjectInfoEx.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FolderEntry {
    /// Object handle.
    pub handle: u32,
    /// Storage id.
    pub storage: u32,
    /// PTP object format code.
    pub format: u16,
    /// Size in bytes.
    pub size: u32,
    /// Parent folder's handle.
    pub parent: u32,
    /// File name (8.3; longer names are cut to 12 characters).
    pub name: String,
    /// Modification time, Unix seconds.
    pub time: u32,
}

/// Bytes of one folder entry, its own size word included.
pub const FOLDER_ENTRY_LEN: u32 = 56;

/// The GetObjectInfoEx data: a `u32` count, then per entry `u32 size` and
/// 52 bytes: handle at 0, storage at 4, format at 8, flags at 16 (bit 0:
/// read-only; none set), size at 20, parent at 24, the NUL-padded name at
/// 32 and the time at 48.
pub fn folder_entries(entries: &[FolderEntry]) -> Vec<u8> {
    let mut w = Writer::default();
    w.u32(entries.len() as u32);
    for e in entries {
        w.u32(FOLDER_ENTRY_LEN);
        w.u32(e.handle);
        w.u32(e.storage);
        w.u32(e.format as u32);
        w.u32(0);
        w.u32(0); // flags: writable, so the host may delete it
        w.u32(e.size);
        w.u32(e.parent);
        w.u32(0);
        let mut name = [0u8; 16];
        for (b, c) in name.iter_mut().zip(e.name.bytes().take(12)) {
            *b = c;
        }
        w.bytes(&name);
        w.u32(e.time);
    }
    w.into_bytes()
}

/// An AvailListChanged record (enumeration, 32 bits per value).
pub fn avail_list(w: &mut Writer, code: u32, values: &[u32]) {
    w.u32(20 + 4 * values.len() as u32);
    w.u32(rec::AVAIL_LIST_CHANGED);
    w.u32(code);
    w.u32(3); // enumeration
    w.u32(values.len() as u32);
    for &v in values {
        w.u32(v);
    }
}

/// What an object record says about a file.
pub struct ObjectRecord<'a> {
    /// Handle.
    pub handle: u32,
    /// Storage id (card) or 0 (RAM).
    pub storage: u32,
    /// Parent folder handle.
    pub parent: u32,
    /// Object format.
    pub format: u16,
    /// Size in bytes.
    pub size: u32,
    /// File name.
    pub name: &'a str,
}

fn name_bytes(name: &str) -> Vec<u8> {
    let mut b: Vec<u8> = name.bytes().filter(|c| c.is_ascii()).collect();
    b.push(0);
    b
}

/// An ObjectAddedEx record (file on the card).
pub fn object_added(w: &mut Writer, o: &ObjectRecord) {
    let name = name_bytes(o.name);
    w.u32(0x28 + name.len() as u32);
    w.u32(rec::OBJECT_ADDED_EX);
    w.u32(o.handle); // 0x08
    w.u32(o.storage); // 0x0C
    w.u16(o.format); // 0x10
    w.bytes(&[0; 10]); // 0x12..0x1C
    w.u32(o.size); // 0x1C
    w.u32(o.parent); // 0x20
    w.u32(0); // 0x24
    w.bytes(&name); // 0x28
}

/// A RequestObjectTransfer record (shot held in RAM).
pub fn transfer_request(w: &mut Writer, o: &ObjectRecord) {
    let name = name_bytes(o.name);
    w.u32(0x1C + name.len() as u32);
    w.u32(rec::REQUEST_OBJECT_TRANSFER);
    w.u32(o.handle); // 0x08
    w.u16(o.format); // 0x0C
    w.bytes(&[0; 6]); // 0x0E..0x14
    w.u32(o.size); // 0x14
    w.u32(0); // 0x18
    w.bytes(&name); // 0x1C
}

/// The record ending a GetEvent block.
pub fn terminator(w: &mut Writer) {
    w.u32(8);
    w.u32(0);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canon_codes_of_known_values() {
        let sp = |l| ShutterSpeed::from_label(l).unwrap();
        assert_eq!(tv_code(sp("1/125")), 0x70);
        assert_eq!(tv_code(sp("1")), 0x38);
        assert_eq!(tv_code(sp("30")), 0x10);
        assert_eq!(tv_code(sp("1/4000")), 0x98);
        assert_eq!(tv_code(sp("1/3200")), 0x95);
        assert_eq!(av_code(560), 0x30);
        assert_eq!(av_code(800), 0x38);
        assert_eq!(av_code(2200), 0x50);
        assert_eq!(av_code(710), 0x35);
        assert_eq!(iso_code(100), 0x48);
        assert_eq!(iso_code(640), 0x5D);
        assert_eq!(iso_code(6400), 0x78);
        let mut codes: Vec<u32> = ShutterSpeed::all().map(tv_code).collect();
        let n = codes.len();
        codes.sort();
        codes.dedup();
        assert_eq!(codes.len(), n, "Tv codes must be distinct");
        for s in ShutterSpeed::all() {
            assert_eq!(shutter_for_tv(tv_code(s)), Some(s));
        }
    }

    #[test]
    fn records_have_their_sizes() {
        let mut w = Writer::default();
        object_added(
            &mut w,
            &ObjectRecord {
                handle: 7,
                storage: 0x10001,
                parent: 2,
                format: 0x3801,
                size: 1234,
                name: "IMG_0001.JPG",
            },
        );
        let b = w.into_bytes();
        assert_eq!(b.len(), 0x28 + 13);
        assert_eq!(
            u32::from_le_bytes(b[0..4].try_into().unwrap()) as usize,
            b.len()
        );
        assert_eq!(&b[0x28..0x28 + 12], b"IMG_0001.JPG");
        assert_eq!(u32::from_le_bytes(b[0x1C..0x20].try_into().unwrap()), 1234);
    }
}
