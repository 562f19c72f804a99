//! SDO client (CiA 301 §7.2.4): expedited and segmented upload and download.
//!
//! Used for start-up configuration, never inside the cycle: the transfers allocate (segmented
//! uploads collect into a `Vec`) and block up to their timeout per response. The client ignores
//! every frame but its server's responses, so pass a bus adapter that handles the others (the
//! [`Master`](crate::Master) does, keeping heartbeats flowing during configuration).

use std::time::{Duration, Instant};

use thiserror::Error;

use super::{Cob, NodeId};
use crate::bus::{BusError, BusEvent, CanBus};
use crate::frame::Frame;

/// An object dictionary address.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ObjectAddr {
    /// Index (e.g. 0x6060).
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
}

impl ObjectAddr {
    /// `index:sub`.
    pub const fn new(index: u16, sub: u8) -> Self {
        Self { index, sub }
    }
}

impl core::fmt::Display for ObjectAddr {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:#06x}:{:02x}", self.index, self.sub)
    }
}

/// An SDO abort code (CiA 301 table 22).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    /// Toggle bit not alternated.
    pub const TOGGLE_BIT: AbortCode = AbortCode(0x0503_0000);
    /// SDO protocol timed out.
    pub const TIMEOUT: AbortCode = AbortCode(0x0504_0000);
    /// Client/server command specifier not valid or unknown.
    pub const INVALID_COMMAND: AbortCode = AbortCode(0x0504_0001);
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: AbortCode = AbortCode(0x0602_0000);
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH_MISMATCH: AbortCode = AbortCode(0x0607_0010);

    /// The CiA 301 text for the code.
    pub const fn description(self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write-only object",
            0x0601_0002 => "attempt to write a read-only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => "the number and length of the objects to be mapped would exceed the PDO length",
            0x0604_0043 => "general parameter incompatibility",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred or stored to the application because of local control",
            0x0800_0022 => {
                "data cannot be transferred or stored to the application because of the present device state"
            }
            0x0800_0023 => "object dictionary dynamic generation failed or no object dictionary is present",
            0x0800_0024 => "no data available",
            _ => "unknown abort code",
        }
    }
}

impl core::fmt::Display for AbortCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:#010x} ({})", self.0, self.description())
    }
}

/// A failed SDO transfer.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum SdoError {
    /// The server aborted the transfer.
    #[error("SDO {node} {addr}: aborted by the drive: {code}")]
    Aborted {
        /// The server.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
        /// Why.
        code: AbortCode,
    },
    /// The client gave up; it has sent the matching abort to the server.
    #[error("SDO {node} {addr}: {code}")]
    ClientAbort {
        /// The server.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
        /// Why (timeout, toggle bit, unexpected command or length).
        code: AbortCode,
    },
    /// An uploaded value has the wrong size for the type asked for.
    #[error("SDO {node} {addr}: uploaded {got} bytes, expected {expected}")]
    WrongSize {
        /// The server.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
        /// Bytes wanted.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// The transport failed.
    #[error("SDO {node} {addr}: {source}")]
    Bus {
        /// The server.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
        /// The transport error.
        source: BusError,
    },
}

/// The SDO command byte (byte 0 of every SDO frame): command specifiers in bits 7..5 and
/// the transfer flags. Public so that a server (the drive simulator) speaks the same protocol.
pub mod command {
    /// Client: download segment.
    pub const CCS_DOWNLOAD_SEGMENT: u8 = 0 << 5;
    /// Client: initiate download.
    pub const CCS_INITIATE_DOWNLOAD: u8 = 1 << 5;
    /// Client: initiate upload.
    pub const CCS_INITIATE_UPLOAD: u8 = 2 << 5;
    /// Client: upload segment.
    pub const CCS_UPLOAD_SEGMENT: u8 = 3 << 5;
    /// Server: upload segment.
    pub const SCS_UPLOAD_SEGMENT: u8 = 0 << 5;
    /// Server: download segment.
    pub const SCS_DOWNLOAD_SEGMENT: u8 = 1 << 5;
    /// Server: initiate upload.
    pub const SCS_INITIATE_UPLOAD: u8 = 2 << 5;
    /// Server: initiate download.
    pub const SCS_INITIATE_DOWNLOAD: u8 = 3 << 5;
    /// Either side: abort transfer.
    pub const CS_ABORT: u8 = 4 << 5;
    /// Mask of the command specifier.
    pub const CS_MASK: u8 = 0xE0;
    /// Toggle bit of segments.
    pub const TOGGLE: u8 = 0x10;
    /// Expedited transfer (initiate).
    pub const EXPEDITED: u8 = 0x02;
    /// Size indicated (initiate).
    pub const SIZE_INDICATED: u8 = 0x01;
    /// Last segment.
    pub const LAST_SEGMENT: u8 = 0x01;
}

use command::*;

/// The abort frame a client sends (also what a server sends; the simulator can reuse it).
pub fn encode_abort(to: Cob, addr: ObjectAddr, code: AbortCode) -> Frame {
    let [i0, i1] = addr.index.to_le_bytes();
    let [c0, c1, c2, c3] = code.0.to_le_bytes();
    Frame::with_payload(to.id(), [CS_ABORT, i0, i1, addr.sub, c0, c1, c2, c3])
}

/// A request frame to `node`'s SDO server: `command` on `addr` with 4 data bytes. (The
/// service client of the cycle, [`crate::service_sdo`], builds its frames with the same.)
pub(crate) fn request_frame(node: NodeId, addr: ObjectAddr, command: u8, data: [u8; 4]) -> Frame {
    let [i0, i1] = addr.index.to_le_bytes();
    Frame::with_payload(Cob::SdoRequest(node).id(), [command, i0, i1, addr.sub, data[0], data[1], data[2], data[3]])
}

/// The command and data of an expedited download of `value` (1 to 4 bytes), size indicated.
pub(crate) fn expedited_download(value: &[u8]) -> (u8, [u8; 4]) {
    let mut data = [0u8; 4];
    data[..value.len()].copy_from_slice(value);
    let unused = ((4 - value.len()) as u8) << 2;
    (CCS_INITIATE_DOWNLOAD | unused | EXPEDITED | SIZE_INDICATED, data)
}

/// The data bytes an expedited initiate-upload response `command` carries.
pub(crate) fn expedited_length(command: u8) -> usize {
    if command & SIZE_INDICATED != 0 {
        4 - usize::from((command >> 2) & 0x3)
    } else {
        4
    }
}

/// The data bytes a segment `command` carries.
pub(crate) fn segment_length(command: u8) -> usize {
    7 - usize::from((command >> 1) & 0x7)
}

/// An SDO client with a per-response timeout.
#[derive(Clone, Copy, Debug)]
pub struct SdoClient {
    /// How long to wait for each response before aborting with [`AbortCode::TIMEOUT`].
    pub timeout: Duration,
    /// How many times a transfer that timed out is tried again from its start (the client has
    /// aborted it on the server first). A lost frame on a real bus, a server slow once.
    pub retries: u8,
}

impl Default for SdoClient {
    /// 100 ms per response, comfortably above a drive's typical few-ms SDO latency; no retry.
    fn default() -> Self {
        Self { timeout: Duration::from_millis(100), retries: 0 }
    }
}

// One transfer in progress: the bus, its server and object.
struct Transfer<'a, B: CanBus> {
    bus: &'a mut B,
    node: NodeId,
    addr: ObjectAddr,
    timeout: Duration,
}

impl<B: CanBus> Transfer<'_, B> {
    fn request(&self, cmd: u8, data: [u8; 4]) -> Frame {
        request_frame(self.node, self.addr, cmd, data)
    }

    fn bus_err(&self, source: BusError) -> SdoError {
        SdoError::Bus { node: self.node, addr: self.addr, source }
    }

    // Aborts towards the server, then reports the reason.
    fn abort(&mut self, code: AbortCode) -> SdoError {
        let frame = encode_abort(Cob::SdoRequest(self.node), self.addr, code);
        // The transfer has failed already; a failure to send the abort changes nothing.
        let _ = self.bus.send(&frame);
        SdoError::ClientAbort { node: self.node, addr: self.addr, code }
    }

    // Sends `request` and waits for the server's 8-byte response.
    fn exchange(&mut self, request: Frame) -> Result<[u8; 8], SdoError> {
        self.bus.send(&request).map_err(|e| self.bus_err(e))?;
        let deadline = Instant::now() + self.timeout;
        let response_id = Cob::SdoResponse(self.node).id();
        loop {
            let event = self.bus.recv_until(deadline).map_err(|e| self.bus_err(e))?;
            let frame = match event {
                None => return Err(self.abort(AbortCode::TIMEOUT)),
                Some(BusEvent::Frame(f)) if f.id() == response_id => f,
                Some(_) => continue,
            };
            let Ok(d) = <[u8; 8]>::try_from(frame.data()) else {
                return Err(self.abort(AbortCode::INVALID_COMMAND));
            };
            if d[0] & CS_MASK == CS_ABORT {
                let code = AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
                return Err(SdoError::Aborted { node: self.node, addr: self.addr, code });
            }
            return Ok(d);
        }
    }

    // Checks the command specifier and, for initiate responses, the echoed object address.
    fn expect(&mut self, d: &[u8; 8], scs: u8, echoes_addr: bool) -> Result<(), SdoError> {
        let addr_ok = !echoes_addr || (u16::from_le_bytes([d[1], d[2]]) == self.addr.index && d[3] == self.addr.sub);
        if d[0] & CS_MASK != scs || !addr_ok {
            return Err(self.abort(AbortCode::INVALID_COMMAND));
        }
        Ok(())
    }

    fn upload(&mut self) -> Result<Vec<u8>, SdoError> {
        let d = self.exchange(self.request(CCS_INITIATE_UPLOAD, [0; 4]))?;
        self.expect(&d, SCS_INITIATE_UPLOAD, true)?;
        let cmd = d[0];
        if cmd & EXPEDITED != 0 {
            return Ok(d[4..4 + expedited_length(cmd)].to_vec());
        }
        let announced = (cmd & SIZE_INDICATED != 0).then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
        let mut data = Vec::with_capacity(announced.unwrap_or(0).min(4096));
        let mut toggle = 0;
        loop {
            let seg = self.exchange(self.request(CCS_UPLOAD_SEGMENT | toggle, [0; 4]))?;
            self.expect(&seg, SCS_UPLOAD_SEGMENT, false)?;
            if seg[0] & TOGGLE != toggle {
                return Err(self.abort(AbortCode::TOGGLE_BIT));
            }
            data.extend_from_slice(&seg[1..1 + segment_length(seg[0])]);
            if seg[0] & LAST_SEGMENT != 0 {
                break;
            }
            toggle ^= TOGGLE;
        }
        match announced {
            Some(n) if n != data.len() => Err(self.abort(AbortCode::LENGTH_MISMATCH)),
            _ => Ok(data),
        }
    }

    fn download(&mut self, value: &[u8]) -> Result<(), SdoError> {
        if value.len() <= 4 {
            let (command, data) = expedited_download(value);
            let d = self.exchange(self.request(command, data))?;
            return self.expect(&d, SCS_INITIATE_DOWNLOAD, true);
        }
        let size = u32::try_from(value.len()).unwrap_or(u32::MAX).to_le_bytes();
        let d = self.exchange(self.request(CCS_INITIATE_DOWNLOAD | SIZE_INDICATED, size))?;
        self.expect(&d, SCS_INITIATE_DOWNLOAD, true)?;
        let mut toggle = 0;
        let mut chunks = value.chunks(7).peekable();
        while let Some(chunk) = chunks.next() {
            let last = if chunks.peek().is_none() { LAST_SEGMENT } else { 0 };
            let mut seg = [0u8; 8];
            seg[0] = CCS_DOWNLOAD_SEGMENT | toggle | (((7 - chunk.len()) as u8) << 1) | last;
            seg[1..1 + chunk.len()].copy_from_slice(chunk);
            let d = self.exchange(Frame::with_payload(Cob::SdoRequest(self.node).id(), seg))?;
            self.expect(&d, SCS_DOWNLOAD_SEGMENT, false)?;
            if d[0] & TOGGLE != toggle {
                return Err(self.abort(AbortCode::TOGGLE_BIT));
            }
            toggle ^= TOGGLE;
        }
        Ok(())
    }
}

impl SdoClient {
    /// Runs `transfer` until it does not time out, at most `1 + retries` times.
    fn with_retries<T>(&self, mut transfer: impl FnMut() -> Result<T, SdoError>) -> Result<T, SdoError> {
        let mut left = self.retries;
        loop {
            match transfer() {
                Err(SdoError::ClientAbort { code: AbortCode::TIMEOUT, .. }) if left > 0 => left -= 1,
                done => return done,
            }
        }
    }

    /// Reads object `addr` of `node`, expedited or segmented as the server chooses.
    pub fn upload<B: CanBus>(&self, bus: &mut B, node: NodeId, addr: ObjectAddr) -> Result<Vec<u8>, SdoError> {
        self.with_retries(|| Transfer { bus: &mut *bus, node, addr, timeout: self.timeout }.upload())
    }

    /// Reads an object of exactly `L` bytes (e.g. `L = 2` for a u16).
    pub fn upload_exact<B: CanBus, const L: usize>(
        &self,
        bus: &mut B,
        node: NodeId,
        addr: ObjectAddr,
    ) -> Result<[u8; L], SdoError> {
        let data = self.upload(bus, node, addr)?;
        <[u8; L]>::try_from(data.as_slice()).map_err(|_| SdoError::WrongSize {
            node,
            addr,
            expected: L,
            got: data.len(),
        })
    }

    /// Writes `value` to object `addr` of `node`: expedited up to 4 bytes, segmented beyond.
    pub fn download<B: CanBus>(
        &self,
        bus: &mut B,
        node: NodeId,
        addr: ObjectAddr,
        value: &[u8],
    ) -> Result<(), SdoError> {
        self.with_retries(|| Transfer { bus: &mut *bus, node, addr, timeout: self.timeout }.download(value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn abort_codes_are_described() {
        assert_eq!(AbortCode::NO_OBJECT.description(), "object does not exist in the object dictionary");
        assert_eq!(AbortCode(0x0609_0011).to_string(), "0x06090011 (sub-index does not exist)");
        assert_eq!(AbortCode(0x1234_5678).description(), "unknown abort code");
    }

    #[test]
    fn abort_frame_layout() {
        let n = NodeId::new(3).unwrap();
        let f = encode_abort(Cob::SdoRequest(n), ObjectAddr::new(0x6060, 0), AbortCode::TIMEOUT);
        assert_eq!(f.id().raw(), 0x603);
        assert_eq!(f.data(), &[0x80, 0x60, 0x60, 0x00, 0x00, 0x00, 0x04, 0x05]);
    }
}
