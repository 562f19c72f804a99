//! Service access by SDO while the cycle runs (`scaractl sdo`): one transfer at a time, an
//! expedited download of up to 4 bytes or an upload (expedited, or segmented up to
//! [`SERVICE_VALUE_MAX`] bytes), each response awaited without blocking. The cycle hands the
//! transfer its server's responses and polls it for the timeout; fixed-size and
//! allocation-free, unlike the start-up [`SdoClient`](crate::canopen::sdo::SdoClient), which
//! waits on the bus.

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::canopen::sdo::command::*;
use crate::canopen::sdo::{
    encode_abort, expedited_download, expedited_length, request_frame, segment_length, AbortCode, ObjectAddr,
};
use crate::canopen::{Cob, NodeId};
use crate::cia402::SdoWrite;
use crate::frame::Frame;

/// The longest value a service upload takes (a device name, a version string).
pub const SERVICE_VALUE_MAX: usize = 64;

/// CiA 301 abort code: out of memory (the value is longer than the client can hold).
const ABORT_OUT_OF_MEMORY: AbortCode = AbortCode(0x0504_0005);

/// An uploaded value: up to [`SERVICE_VALUE_MAX`] little-endian bytes.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct ServiceValue {
    bytes: [u8; SERVICE_VALUE_MAX],
    len: u8,
}

impl ServiceValue {
    const EMPTY: ServiceValue = ServiceValue { bytes: [0; SERVICE_VALUE_MAX], len: 0 };

    /// The value's bytes, as the drive sent them.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }

    // Appends `data`; false if it does not fit.
    fn extend(&mut self, data: &[u8]) -> bool {
        let at = usize::from(self.len);
        let Some(end) = at.checked_add(data.len()).filter(|end| *end <= SERVICE_VALUE_MAX) else { return false };
        self.bytes[at..end].copy_from_slice(data);
        self.len = end as u8;
        true
    }
}

impl core::fmt::Debug for ServiceValue {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_tuple("ServiceValue").field(&self.as_bytes()).finish()
    }
}

/// What a service transfer does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ServiceRequest {
    /// Upload (read) an object.
    Read(ObjectAddr),
    /// Download (write) 1 to 4 bytes.
    Write(SdoWrite),
}

impl ServiceRequest {
    /// The object it addresses.
    pub fn addr(&self) -> ObjectAddr {
        match self {
            ServiceRequest::Read(addr) => *addr,
            ServiceRequest::Write(w) => w.addr,
        }
    }
}

/// Why a service transfer failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum ServiceError {
    /// The drive aborted it.
    #[error("aborted by the drive: {0}")]
    Aborted(AbortCode),
    /// The master gave up (timeout, a response out of protocol, a value too long) and sent the
    /// drive this abort.
    #[error("aborted by the master: {0}")]
    ClientAbort(AbortCode),
    /// A request could not be sent.
    #[error("the request could not be sent on the bus")]
    Bus,
}

/// A finished transfer: the value read (`None` for a write), or why it failed.
pub type ServiceOutcome = Result<Option<ServiceValue>, ServiceError>;

/// What a transfer needs done after an event: a frame to send, and whether it has finished.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Progress {
    /// The next request, or an abort, for the drive.
    pub send: Option<Frame>,
    /// The outcome, once the transfer has ended.
    pub done: Option<ServiceOutcome>,
}

#[derive(Clone, Copy, Debug)]
struct Transfer {
    node: NodeId,
    request: ServiceRequest,
    deadline: Instant,
    /// Segmented upload: the toggle bit the next segment must carry, and the size announced.
    segment: Option<(u8, Option<u32>)>,
    value: ServiceValue,
}

/// One service transfer at a time, driven by the cycle.
#[derive(Clone, Copy, Debug)]
pub struct ServiceSdo {
    timeout: Duration,
    active: Option<Transfer>,
}

impl ServiceSdo {
    /// A client that waits `timeout` for each response.
    pub const fn new(timeout: Duration) -> Self {
        Self { timeout, active: None }
    }

    /// Whether a transfer is in progress.
    pub fn busy(&self) -> bool {
        self.active.is_some()
    }

    /// Starts `request` on `node` at `now`: the initiate frame to send, or `None` while another
    /// transfer is in progress.
    pub fn start(&mut self, node: NodeId, request: ServiceRequest, now: Instant) -> Option<Frame> {
        if self.busy() {
            return None;
        }
        let (command, data) = match request {
            ServiceRequest::Read(_) => (CCS_INITIATE_UPLOAD, [0; 4]),
            ServiceRequest::Write(w) => expedited_download(w.value()),
        };
        let transfer =
            Transfer { node, request, deadline: now + self.timeout, segment: None, value: ServiceValue::EMPTY };
        self.active = Some(transfer);
        Some(transfer.frame(command, data))
    }

    /// Takes a frame `node` sent on its SDO response COB-ID at `now`. Frames of other nodes,
    /// or with no transfer in progress, are not this client's: `None`.
    pub fn on_response(&mut self, node: NodeId, frame: &Frame, now: Instant) -> Option<Progress> {
        let transfer = self.active.as_mut().filter(|t| t.node == node)?;
        let step = match <[u8; 8]>::try_from(frame.data()) {
            Err(_) => Err(AbortCode::INVALID_COMMAND),
            Ok(d) if d[0] & CS_MASK == CS_ABORT => {
                let code = AbortCode(u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
                self.active = None;
                return Some(Progress { send: None, done: Some(Err(ServiceError::Aborted(code))) });
            }
            Ok(d) => transfer.advance(&d),
        };
        transfer.deadline = now + self.timeout;
        Some(match step {
            Ok(Some(next)) => Progress { send: Some(next), done: None },
            Ok(None) => {
                let value = matches!(transfer.request, ServiceRequest::Read(_)).then_some(transfer.value);
                self.active = None;
                Progress { send: None, done: Some(Ok(value)) }
            }
            Err(code) => self.abort(code),
        })
    }

    /// Ends a transfer whose response is overdue at `now`, aborting it on the drive.
    pub fn poll(&mut self, now: Instant) -> Option<Progress> {
        self.active.filter(|t| now >= t.deadline).map(|_| self.abort(AbortCode::TIMEOUT))
    }

    fn abort(&mut self, code: AbortCode) -> Progress {
        let transfer = self.active.take().expect("a transfer in progress");
        let frame = encode_abort(Cob::SdoRequest(transfer.node), transfer.request.addr(), code);
        Progress { send: Some(frame), done: Some(Err(ServiceError::ClientAbort(code))) }
    }
}

impl Transfer {
    fn frame(&self, command: u8, data: [u8; 4]) -> Frame {
        request_frame(self.node, self.request.addr(), command, data)
    }

    fn echoes_addr(&self, d: &[u8; 8]) -> bool {
        let addr = self.request.addr();
        u16::from_le_bytes([d[1], d[2]]) == addr.index && d[3] == addr.sub
    }

    // One response: the next request to send (`Some`), the end (`None`), or the abort code.
    fn advance(&mut self, d: &[u8; 8]) -> Result<Option<Frame>, AbortCode> {
        let command = d[0];
        match (self.request, self.segment) {
            (ServiceRequest::Write(_), _) => (command & CS_MASK == SCS_INITIATE_DOWNLOAD && self.echoes_addr(d))
                .then_some(None)
                .ok_or(AbortCode::INVALID_COMMAND),
            (ServiceRequest::Read(_), None) => {
                if command & CS_MASK != SCS_INITIATE_UPLOAD || !self.echoes_addr(d) {
                    return Err(AbortCode::INVALID_COMMAND);
                }
                if command & EXPEDITED != 0 {
                    self.value.extend(&d[4..4 + expedited_length(command)]);
                    return Ok(None);
                }
                let announced = (command & SIZE_INDICATED != 0).then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]));
                if announced.is_some_and(|n| n as usize > SERVICE_VALUE_MAX) {
                    return Err(ABORT_OUT_OF_MEMORY);
                }
                self.segment = Some((0, announced));
                Ok(Some(self.frame(CCS_UPLOAD_SEGMENT, [0; 4])))
            }
            (ServiceRequest::Read(_), Some((toggle, announced))) => {
                if command & CS_MASK != SCS_UPLOAD_SEGMENT {
                    return Err(AbortCode::INVALID_COMMAND);
                }
                if command & TOGGLE != toggle {
                    return Err(AbortCode::TOGGLE_BIT);
                }
                if !self.value.extend(&d[1..1 + segment_length(command)]) {
                    return Err(ABORT_OUT_OF_MEMORY);
                }
                if command & LAST_SEGMENT == 0 {
                    let next = toggle ^ TOGGLE;
                    self.segment = Some((next, announced));
                    return Ok(Some(self.frame(CCS_UPLOAD_SEGMENT | next, [0; 4])));
                }
                match announced {
                    Some(n) if n as usize != self.value.as_bytes().len() => Err(AbortCode::LENGTH_MISMATCH),
                    _ => Ok(None),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node() -> NodeId {
        NodeId::new(5).unwrap()
    }

    fn response(payload: [u8; 8]) -> Frame {
        Frame::with_payload(Cob::SdoResponse(node()).id(), payload)
    }

    const VENDOR: ObjectAddr = ObjectAddr::new(0x1018, 1);

    #[test]
    fn an_expedited_upload_takes_the_size_the_server_indicates() {
        let t0 = Instant::now();
        let mut sdo = ServiceSdo::new(Duration::from_millis(100));
        let request = sdo.start(node(), ServiceRequest::Read(VENDOR), t0).unwrap();
        assert_eq!(request.id().raw(), 0x605);
        assert_eq!(request.data(), &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]);
        assert!(sdo.start(node(), ServiceRequest::Read(VENDOR), t0).is_none(), "one transfer at a time");
        // 0x4B: expedited, size indicated, 2 bytes unused.
        let p = sdo.on_response(node(), &response([0x4B, 0x18, 0x10, 0x01, 0xAF, 0x0C, 0xFF, 0xFF]), t0).unwrap();
        let value = p.done.unwrap().unwrap().unwrap();
        assert_eq!(value.as_bytes(), &[0xAF, 0x0C]);
        assert!(p.send.is_none() && !sdo.busy());
    }

    #[test]
    fn a_segmented_upload_alternates_the_toggle_and_checks_the_size() {
        let t0 = Instant::now();
        let mut sdo = ServiceSdo::new(Duration::from_millis(100));
        sdo.start(node(), ServiceRequest::Read(ObjectAddr::new(0x1008, 0)), t0).unwrap();
        let p = sdo.on_response(node(), &response([0x41, 0x08, 0x10, 0x00, 10, 0, 0, 0]), t0).unwrap();
        assert_eq!(p.send.unwrap().data()[0], 0x60);
        let p = sdo.on_response(node(), &response([0x00, b's', b'c', b'a', b'r', b'a', b'-', b'd']), t0).unwrap();
        assert_eq!(p.send.unwrap().data()[0], 0x70, "the toggle alternates");
        // Last segment, 3 bytes: 7 - 3 = 4 unused, c = 1, toggle 1.
        let p = sdo.on_response(node(), &response([0x19, b'r', b'v', b'!', 0, 0, 0, 0]), t0).unwrap();
        assert_eq!(p.done.unwrap().unwrap().unwrap().as_bytes(), b"scara-drv!");

        // A repeated toggle is aborted with 0x05030000, sent to the drive.
        sdo.start(node(), ServiceRequest::Read(ObjectAddr::new(0x1008, 0)), t0).unwrap();
        sdo.on_response(node(), &response([0x41, 0x08, 0x10, 0x00, 14, 0, 0, 0]), t0).unwrap();
        sdo.on_response(node(), &response([0x00, 1, 2, 3, 4, 5, 6, 7]), t0).unwrap();
        let p = sdo.on_response(node(), &response([0x00, 1, 2, 3, 4, 5, 6, 7]), t0).unwrap();
        assert_eq!(p.done, Some(Err(ServiceError::ClientAbort(AbortCode::TOGGLE_BIT))));
        assert_eq!(p.send.unwrap().data(), &[0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x03, 0x05]);
    }

    #[test]
    fn a_value_longer_than_the_buffer_is_aborted_not_truncated() {
        let t0 = Instant::now();
        let mut sdo = ServiceSdo::new(Duration::from_millis(100));
        sdo.start(node(), ServiceRequest::Read(ObjectAddr::new(0x1008, 0)), t0).unwrap();
        let p = sdo.on_response(node(), &response([0x41, 0x08, 0x10, 0x00, 65, 0, 0, 0]), t0).unwrap();
        assert_eq!(p.done, Some(Err(ServiceError::ClientAbort(ABORT_OUT_OF_MEMORY))));
        // Unannounced: aborted at the segment that overflows.
        sdo.start(node(), ServiceRequest::Read(ObjectAddr::new(0x1008, 0)), t0).unwrap();
        sdo.on_response(node(), &response([0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0]), t0).unwrap();
        let mut toggle = 0;
        let outcome = loop {
            let p = sdo.on_response(node(), &response([toggle, 1, 2, 3, 4, 5, 6, 7]), t0).unwrap();
            if let Some(done) = p.done {
                break done;
            }
            toggle ^= TOGGLE;
        };
        assert_eq!(outcome, Err(ServiceError::ClientAbort(ABORT_OUT_OF_MEMORY)));
    }

    #[test]
    fn an_expedited_download_and_the_drives_abort() {
        let t0 = Instant::now();
        let mut sdo = ServiceSdo::new(Duration::from_millis(100));
        let write = SdoWrite::new(ObjectAddr::new(0x2F00, 2), &[0x34, 0x12]).unwrap();
        let request = sdo.start(node(), ServiceRequest::Write(write), t0).unwrap();
        // 0x2B: initiate download, expedited, size indicated, 2 bytes unused.
        assert_eq!(request.data(), &[0x2B, 0x00, 0x2F, 0x02, 0x34, 0x12, 0, 0]);
        let p = sdo.on_response(node(), &response([0x60, 0x00, 0x2F, 0x02, 0, 0, 0, 0]), t0).unwrap();
        assert_eq!(p.done, Some(Ok(None)));

        sdo.start(node(), ServiceRequest::Write(write), t0).unwrap();
        let p = sdo.on_response(node(), &response([0x80, 0x00, 0x2F, 0x02, 0x30, 0x00, 0x09, 0x06]), t0).unwrap();
        assert_eq!(p.done, Some(Err(ServiceError::Aborted(AbortCode(0x0609_0030)))));
        assert!(p.send.is_none(), "an abort is not answered");
    }

    #[test]
    fn other_nodes_and_wrong_addresses_and_silence() {
        let t0 = Instant::now();
        let mut sdo = ServiceSdo::new(Duration::from_millis(100));
        sdo.start(node(), ServiceRequest::Read(VENDOR), t0).unwrap();
        let other = NodeId::new(6).unwrap();
        assert!(sdo.on_response(other, &response([0x43, 0x18, 0x10, 0x01, 0, 0, 0, 0]), t0).is_none());
        let p = sdo.on_response(node(), &response([0x43, 0x18, 0x10, 0x02, 0, 0, 0, 0]), t0).unwrap();
        assert_eq!(p.done, Some(Err(ServiceError::ClientAbort(AbortCode::INVALID_COMMAND))));

        sdo.start(node(), ServiceRequest::Read(VENDOR), t0).unwrap();
        assert!(sdo.poll(t0 + Duration::from_millis(99)).is_none());
        let p = sdo.poll(t0 + Duration::from_millis(100)).unwrap();
        assert_eq!(p.done, Some(Err(ServiceError::ClientAbort(AbortCode::TIMEOUT))));
        assert_eq!(p.send.unwrap().data(), &[0x80, 0x18, 0x10, 0x01, 0x00, 0x00, 0x04, 0x05]);
        assert!(!sdo.busy());
    }
}
