//! The drive's SDO server (CiA 301 §7.2.4.3): expedited and segmented upload and download
//! over the object dictionary, with toggle-bit checking and abort codes.

use super::od::ObjectDictionary;
use scarad_drivers::canopen::sdo::command::*;
use scarad_drivers::canopen::sdo::{encode_abort, AbortCode, ObjectAddr};
use scarad_drivers::canopen::{Cob, NodeId};
use scarad_drivers::Frame;

/// A transfer in progress.
#[derive(Debug, Clone)]
enum Transfer {
    Idle,
    Download { addr: ObjectAddr, data: Vec<u8>, size: Option<usize>, toggle: bool },
    Upload { addr: ObjectAddr, data: Vec<u8>, sent: usize, toggle: bool },
}

/// One server, for one node.
#[derive(Debug, Clone)]
pub struct SdoServer {
    node: NodeId,
    transfer: Transfer,
}

fn addr_of(data: &[u8; 8]) -> ObjectAddr {
    ObjectAddr::new(u16::from_le_bytes([data[1], data[2]]), data[3])
}

impl SdoServer {
    /// An idle server for `node`.
    pub fn new(node: NodeId) -> Self {
        SdoServer { node, transfer: Transfer::Idle }
    }

    fn response(&self, payload: [u8; 8]) -> Frame {
        Frame::new(Cob::SdoResponse(self.node).id(), &payload).expect("8 bytes")
    }

    fn abort(&mut self, addr: ObjectAddr, code: AbortCode) -> Frame {
        self.transfer = Transfer::Idle;
        encode_abort(Cob::SdoResponse(self.node), addr, code)
    }

    fn addressed(&self, command: u8, addr: ObjectAddr) -> Frame {
        let [i0, i1] = addr.index.to_le_bytes();
        self.response([command, i0, i1, addr.sub, 0, 0, 0, 0])
    }

    /// Handles one request frame (0x600 + node); returns the response to send, if any (an
    /// abort from the client gets none). A request that is not 8 bytes is answered with an
    /// abort, as a drive does.
    pub fn handle(&mut self, request: &Frame, od: &mut ObjectDictionary) -> Option<Frame> {
        let Ok(data) = <[u8; 8]>::try_from(request.data()) else {
            return Some(self.abort(ObjectAddr::new(0, 0), AbortCode::INVALID_COMMAND));
        };
        let command = data[0];
        match command & CS_MASK {
            CCS_INITIATE_DOWNLOAD => Some(self.initiate_download(command, &data, od)),
            CCS_DOWNLOAD_SEGMENT => Some(self.download_segment(command, &data, od)),
            CCS_INITIATE_UPLOAD => Some(self.initiate_upload(&data, od)),
            CCS_UPLOAD_SEGMENT => Some(self.upload_segment(command)),
            CS_ABORT => {
                self.transfer = Transfer::Idle;
                None
            }
            _ => Some(self.abort(addr_of(&data), AbortCode::INVALID_COMMAND)),
        }
    }

    fn initiate_download(&mut self, command: u8, data: &[u8; 8], od: &mut ObjectDictionary) -> Frame {
        let addr = addr_of(data);
        if command & EXPEDITED != 0 {
            let len = if command & SIZE_INDICATED != 0 { 4 - usize::from((command >> 2) & 0x3) } else { 4 };
            self.transfer = Transfer::Idle;
            return match od.write(addr, &data[4..4 + len]) {
                Ok(()) => self.addressed(SCS_INITIATE_DOWNLOAD, addr),
                Err(code) => self.abort(addr, code),
            };
        }
        let size =
            (command & SIZE_INDICATED != 0).then(|| u32::from_le_bytes([data[4], data[5], data[6], data[7]]) as usize);
        self.transfer = Transfer::Download { addr, data: Vec::new(), size, toggle: false };
        self.addressed(SCS_INITIATE_DOWNLOAD, addr)
    }

    fn download_segment(&mut self, command: u8, data: &[u8; 8], od: &mut ObjectDictionary) -> Frame {
        let Transfer::Download { addr, data: buffer, size, toggle } = &mut self.transfer else {
            return self.abort(ObjectAddr::new(0, 0), AbortCode::INVALID_COMMAND);
        };
        let addr = *addr;
        if (command & TOGGLE != 0) != *toggle {
            return self.abort(addr, AbortCode::TOGGLE_BIT);
        }
        let unused = usize::from((command >> 1) & 0x7);
        buffer.extend_from_slice(&data[1..8 - unused]);
        let reply = SCS_DOWNLOAD_SEGMENT | if *toggle { TOGGLE } else { 0 };
        *toggle = !*toggle;
        if command & LAST_SEGMENT == 0 {
            return self.addressed_segment(reply);
        }
        let (buffer, size) = (std::mem::take(buffer), *size);
        self.transfer = Transfer::Idle;
        if size.is_some_and(|s| s != buffer.len()) {
            return self.abort(addr, AbortCode::LENGTH_MISMATCH);
        }
        match od.write(addr, &buffer) {
            Ok(()) => self.addressed_segment(reply),
            Err(code) => self.abort(addr, code),
        }
    }

    fn addressed_segment(&self, command: u8) -> Frame {
        self.response([command, 0, 0, 0, 0, 0, 0, 0])
    }

    fn initiate_upload(&mut self, data: &[u8; 8], od: &ObjectDictionary) -> Frame {
        let addr = addr_of(data);
        let value = match od.read(addr) {
            Ok(v) => v,
            Err(code) => return self.abort(addr, code),
        };
        let [i0, i1] = addr.index.to_le_bytes();
        if value.len() <= 4 {
            self.transfer = Transfer::Idle;
            let mut payload = [
                SCS_INITIATE_UPLOAD | ((4 - value.len() as u8) << 2) | EXPEDITED | SIZE_INDICATED,
                i0,
                i1,
                addr.sub,
                0,
                0,
                0,
                0,
            ];
            payload[4..4 + value.len()].copy_from_slice(&value);
            return self.response(payload);
        }
        let [s0, s1, s2, s3] = (value.len() as u32).to_le_bytes();
        self.transfer = Transfer::Upload { addr, data: value, sent: 0, toggle: false };
        self.response([SCS_INITIATE_UPLOAD | SIZE_INDICATED, i0, i1, addr.sub, s0, s1, s2, s3])
    }

    fn upload_segment(&mut self, command: u8) -> Frame {
        let Transfer::Upload { addr, data, sent, toggle } = &mut self.transfer else {
            return self.abort(ObjectAddr::new(0, 0), AbortCode::INVALID_COMMAND);
        };
        let addr = *addr;
        if (command & TOGGLE != 0) != *toggle {
            return self.abort(addr, AbortCode::TOGGLE_BIT);
        }
        let chunk = &data[*sent..(*sent + 7).min(data.len())];
        let mut payload = [0u8; 8];
        payload[1..1 + chunk.len()].copy_from_slice(chunk);
        *sent += chunk.len();
        let last = *sent == data.len();
        payload[0] = SCS_UPLOAD_SEGMENT
            | if *toggle { TOGGLE } else { 0 }
            | ((7 - chunk.len() as u8) << 1)
            | if last { LAST_SEGMENT } else { 0 };
        *toggle = !*toggle;
        if last {
            self.transfer = Transfer::Idle;
        }
        self.response(payload)
    }
}
