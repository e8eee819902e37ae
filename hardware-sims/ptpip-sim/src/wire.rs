//! PTP/IP packets and PTP data sets on the wire (little endian throughout).
//!
//! A PTP/IP packet is a `u32` length (header included), a `u32` type and a
//! payload. PTP data sets inside data packets use PTP's own encodings:
//! strings are a `u8` count of UTF-16 code units (terminating NUL included)
//! followed by the units; arrays are a `u32` count followed by elements.

use std::io::{self, Read, Write};

/// PTP/IP packet types.
pub mod packet {
    /// Init Command Request (host to camera, command channel).
    pub const INIT_COMMAND_REQUEST: u32 = 1;
    /// Init Command Ack.
    pub const INIT_COMMAND_ACK: u32 = 2;
    /// Init Event Request (host to camera, event channel).
    pub const INIT_EVENT_REQUEST: u32 = 3;
    /// Init Event Ack.
    pub const INIT_EVENT_ACK: u32 = 4;
    /// Init Fail.
    pub const INIT_FAIL: u32 = 5;
    /// Operation request.
    pub const CMD_REQUEST: u32 = 6;
    /// Operation response.
    pub const CMD_RESPONSE: u32 = 7;
    /// Event.
    pub const EVENT: u32 = 8;
    /// Start of a data phase.
    pub const START_DATA: u32 = 9;
    /// Data.
    pub const DATA: u32 = 10;
    /// Cancel.
    pub const CANCEL: u32 = 11;
    /// Last data packet.
    pub const END_DATA: u32 = 12;
    /// Probe request (keep-alive).
    pub const PROBE_REQUEST: u32 = 13;
    /// Probe response.
    pub const PROBE_RESPONSE: u32 = 14;
}

/// Largest packet accepted from a host; anything bigger is a broken stream.
pub const MAX_PACKET: u32 = 64 << 20;

/// One PTP/IP packet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Packet {
    /// Packet type (see [`packet`]).
    pub kind: u32,
    /// Payload after the 8-byte header.
    pub payload: Vec<u8>,
}

impl Packet {
    /// Reads one packet; `Ok(None)` on a clean end of stream.
    pub fn read_from(r: &mut impl Read) -> io::Result<Option<Packet>> {
        let mut header = [0u8; 8];
        let mut got = 0;
        while got < 8 {
            let n = r.read(&mut header[got..])?;
            if n == 0 {
                if got == 0 {
                    return Ok(None);
                }
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "stream ended inside a packet header",
                ));
            }
            got += n;
        }
        let len = u32::from_le_bytes(header[0..4].try_into().expect("4 bytes"));
        let kind = u32::from_le_bytes(header[4..8].try_into().expect("4 bytes"));
        if !(8..=MAX_PACKET).contains(&len) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("packet length {len} out of range"),
            ));
        }
        let mut payload = vec![0u8; len as usize - 8];
        r.read_exact(&mut payload)?;
        Ok(Some(Packet { kind, payload }))
    }

    /// Encodes the packet with its header.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.payload.len() + 8);
        out.extend_from_slice(&((self.payload.len() + 8) as u32).to_le_bytes());
        out.extend_from_slice(&self.kind.to_le_bytes());
        out.extend_from_slice(&self.payload);
        out
    }

    /// Writes the packet in one call, so it never interleaves with another.
    pub fn write_to(&self, w: &mut impl Write) -> io::Result<()> {
        w.write_all(&self.to_bytes())
    }
}

/// An operation request decoded from a `CMD_REQUEST` packet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Request {
    /// 1: no data or data to the host; 2: data from the host follows.
    pub data_phase: u32,
    /// Operation code.
    pub code: u16,
    /// Transaction id.
    pub transaction: u32,
    /// Up to five parameters.
    pub params: Vec<u32>,
}

impl Request {
    /// Decodes the payload of a `CMD_REQUEST`.
    pub fn parse(payload: &[u8]) -> io::Result<Request> {
        if payload.len() < 10 || (payload.len() - 10) & 3 != 0 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("operation request of {} bytes", payload.len()),
            ));
        }
        let mut r = Reader::new(payload);
        let data_phase = r.u32()?;
        let code = r.u16()?;
        let transaction = r.u32()?;
        let mut params = Vec::new();
        while r.remaining() >= 4 {
            params.push(r.u32()?);
        }
        Ok(Request {
            data_phase,
            code,
            transaction,
            params,
        })
    }

    /// Encodes it as a packet (hosts and tests use this).
    pub fn to_packet(&self) -> Packet {
        let mut w = Writer::default();
        w.u32(self.data_phase);
        w.u16(self.code);
        w.u32(self.transaction);
        for &p in &self.params {
            w.u32(p);
        }
        Packet {
            kind: packet::CMD_REQUEST,
            payload: w.into_bytes(),
        }
    }

    /// Parameter `i`, zero when the host left it out.
    pub fn param(&self, i: usize) -> u32 {
        self.params.get(i).copied().unwrap_or(0)
    }
}

/// A response or event container: code, transaction and parameters.
pub fn container(kind: u32, code: u16, transaction: u32, params: &[u32]) -> Packet {
    let mut w = Writer::default();
    w.u16(code);
    w.u32(transaction);
    for &p in params {
        w.u32(p);
    }
    Packet {
        kind,
        payload: w.into_bytes(),
    }
}

/// Little-endian reader over a PTP data set.
#[derive(Debug)]
pub struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Reader<'a> {
        Reader { bytes, pos: 0 }
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn take(&mut self, n: usize) -> io::Result<&'a [u8]> {
        if self.remaining() < n {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "data set ends at byte {} but {n} more were expected",
                    self.pos
                ),
            ));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    /// One byte.
    pub fn u8(&mut self) -> io::Result<u8> {
        Ok(self.take(1)?[0])
    }
    /// A `u16`.
    pub fn u16(&mut self) -> io::Result<u16> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().expect("2")))
    }
    /// A `u32`.
    pub fn u32(&mut self) -> io::Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }
    /// A `u64`.
    pub fn u64(&mut self) -> io::Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8")))
    }
    /// A PTP string.
    pub fn string(&mut self) -> io::Result<String> {
        let n = self.u8()? as usize;
        let mut units = Vec::with_capacity(n);
        for _ in 0..n {
            units.push(self.u16()?);
        }
        while units.last() == Some(&0) {
            units.pop();
        }
        String::from_utf16(&units)
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "string is not UTF-16"))
    }
    /// A NUL-terminated UTF-16 string as in the PTP/IP init packets.
    pub fn utf16z(&mut self) -> io::Result<String> {
        let mut units = Vec::new();
        loop {
            let u = self.u16()?;
            if u == 0 {
                break;
            }
            units.push(u);
        }
        String::from_utf16(&units)
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "name is not UTF-16"))
    }
}

/// Little-endian writer of a PTP data set.
#[derive(Clone, Debug, Default)]
pub struct Writer {
    bytes: Vec<u8>,
}

impl Writer {
    /// The bytes written.
    pub fn into_bytes(self) -> Vec<u8> {
        self.bytes
    }
    /// One byte.
    pub fn u8(&mut self, v: u8) {
        self.bytes.push(v);
    }
    /// A `u16`.
    pub fn u16(&mut self, v: u16) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    /// A `u32`.
    pub fn u32(&mut self, v: u32) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    /// A `u64`.
    pub fn u64(&mut self, v: u64) {
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    /// Raw bytes.
    pub fn bytes(&mut self, v: &[u8]) {
        self.bytes.extend_from_slice(v);
    }
    /// A PTP string (empty strings are a single zero count byte); longer
    /// strings are cut at 254 code units, PTP's limit.
    pub fn string(&mut self, s: &str) {
        let mut units: Vec<u16> = s.encode_utf16().take(254).collect();
        if units.is_empty() {
            self.u8(0);
            return;
        }
        units.push(0);
        self.u8(units.len() as u8);
        for u in units {
            self.u16(u);
        }
    }
    /// A NUL-terminated UTF-16 string.
    pub fn utf16z(&mut self, s: &str) {
        for u in s.encode_utf16() {
            self.u16(u);
        }
        self.u16(0);
    }
    /// An array of `u16`.
    pub fn array_u16(&mut self, v: &[u16]) {
        self.u32(v.len() as u32);
        for &x in v {
            self.u16(x);
        }
    }
    /// An array of `u32`.
    pub fn array_u32(&mut self, v: &[u32]) {
        self.u32(v.len() as u32);
        for &x in v {
            self.u32(x);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packets_round_trip_and_reject_bad_lengths() {
        let p = container(packet::CMD_RESPONSE, 0x2001, 7, &[1, 2]);
        let bytes = p.to_bytes();
        assert_eq!(bytes.len(), 8 + 2 + 4 + 8);
        let back = Packet::read_from(&mut &bytes[..]).unwrap().unwrap();
        assert_eq!(back, p);
        assert!(Packet::read_from(&mut &[][..]).unwrap().is_none());
        let bad = [4u8, 0, 0, 0, 1, 0, 0, 0];
        assert!(Packet::read_from(&mut &bad[..]).is_err());
    }

    #[test]
    fn strings_and_requests_round_trip() {
        let mut w = Writer::default();
        w.string("DCIM");
        w.string("");
        let bytes = w.into_bytes();
        assert_eq!(bytes[0], 5);
        let mut r = Reader::new(&bytes);
        assert_eq!(r.string().unwrap(), "DCIM");
        assert_eq!(r.string().unwrap(), "");
        assert!(r.u8().is_err());
        let req = Request {
            data_phase: 1,
            code: 0x1007,
            transaction: 3,
            params: vec![0xFFFF_FFFF, 0, 0],
        };
        let p = req.to_packet();
        assert_eq!(Request::parse(&p.payload).unwrap(), req);
        assert!(Request::parse(&[0; 11]).is_err());
    }
}
