//! Linux SocketCAN transport (`can0`, `vcan0`) through the `socketcan` crate.
//!
//! The socket is non-blocking; a receive that finds nothing waits in `ppoll(2)` with the time
//! left to the deadline (nanosecond resolution, no busy-wait: DESIGN.md §6 runs the control
//! thread on one CPU). Error frames are enabled through `CAN_RAW_ERR_FILTER` and decoded into
//! [`BusFaults`]; a kernel filter passes only standard-id data frames.

use std::io::ErrorKind;
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

use socketcan::id::{CAN_EFF_FLAG, CAN_RTR_FLAG};
use socketcan::{
    CanDataFrame, CanErrorFrame, CanFilter, CanFrame, CanSocket, EmbeddedFrame, Id, Socket, SocketOptions, StandardId,
};

use super::fault::ERROR_MASK;
use super::{BusError, BusEvent, BusFaults, CanBus};
use crate::frame::{Frame, FrameError};

/// A SocketCAN raw socket bound to one interface.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
}

impl SocketCanBus {
    /// Opens `interface` (e.g. `"vcan0"`), non-blocking, with error frames enabled.
    pub fn open(interface: &str) -> Result<Self, BusError> {
        let open_err = |source| BusError::Open { interface: interface.to_owned(), source };
        let socket = CanSocket::open(interface).map_err(open_err)?;
        socket.set_nonblocking(true).map_err(open_err)?;
        socket.set_error_filter(ERROR_MASK).map_err(open_err)?;
        // id 0 under mask EFF|RTR: both flags must be clear, i.e. standard data frames only.
        socket.set_filters(&[CanFilter::new(0, CAN_EFF_FLAG | CAN_RTR_FLAG)]).map_err(open_err)?;
        Ok(Self { socket })
    }

    fn wait_readable(&self, timeout: Duration) -> std::io::Result<()> {
        let mut pfd = libc::pollfd { fd: self.socket.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs().min(libc::time_t::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if rc < 0 {
            let err = std::io::Error::last_os_error();
            if err.kind() != ErrorKind::Interrupted {
                return Err(err);
            }
        }
        Ok(())
    }
}

impl CanBus for SocketCanBus {
    fn send_error_report(&mut self, faults: BusFaults) -> Result<(), BusError> {
        let (class, data) = faults.encode();
        let frame = CanErrorFrame::new_error(class, &data)
            .map_err(|e| BusError::Io(std::io::Error::new(ErrorKind::InvalidInput, e.to_string())))?;
        self.socket.write_frame(&frame).map_err(BusError::Io)
    }

    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        match self.socket.write_frame(&CanDataFrame::from(*frame)) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.raw_os_error() == Some(libc::ENOBUFS) => {
                Err(BusError::TxBufferFull(*frame))
            }
            Err(e) => Err(BusError::Io(e)),
        }
    }

    fn recv_until(&mut self, deadline: Instant) -> Result<Option<BusEvent>, BusError> {
        loop {
            match self.socket.read_frame() {
                Ok(CanFrame::Data(data)) => {
                    // The kernel filter lets only standard ids through; skip anything else.
                    if let Ok(frame) = Frame::try_from(&data) {
                        return Ok(Some(BusEvent::Frame(frame)));
                    }
                }
                Ok(CanFrame::Error(err)) => {
                    let mut data = [0u8; 8];
                    let n = err.data().len().min(8);
                    data[..n].copy_from_slice(&err.data()[..n]);
                    return Ok(Some(BusEvent::Fault(BusFaults::decode(err.error_bits(), &data))));
                }
                Ok(CanFrame::Remote(_)) => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    let now = Instant::now();
                    if now >= deadline {
                        return Ok(None);
                    }
                    self.wait_readable(deadline - now)?;
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(BusError::Io(e)),
            }
        }
    }
}

impl From<Frame> for CanDataFrame {
    fn from(frame: Frame) -> Self {
        // `Frame` holds an 11-bit id and at most 8 bytes by construction, so neither fails.
        let id = StandardId::new(frame.id().raw()).expect("CanId is 11 bits");
        CanDataFrame::new(id, frame.data()).expect("Frame holds at most 8 bytes")
    }
}

impl TryFrom<&CanDataFrame> for Frame {
    type Error = FrameError;

    fn try_from(frame: &CanDataFrame) -> Result<Self, FrameError> {
        match frame.id() {
            Id::Standard(id) => Frame::from_raw(id.as_raw(), frame.data()),
            Id::Extended(id) => Err(FrameError::IdOutOfRange(id.as_raw())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use socketcan::ExtendedId;

    #[test]
    fn converts_to_and_from_socketcan_frames() {
        let f = Frame::from_raw(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
        let s = CanDataFrame::from(f);
        assert_eq!(s.data(), f.data());
        assert_eq!(Frame::try_from(&s), Ok(f));
        let ext = CanDataFrame::new(ExtendedId::new(0x1234_5678).unwrap(), &[]).unwrap();
        assert_eq!(Frame::try_from(&ext), Err(FrameError::IdOutOfRange(0x1234_5678)));
    }

    #[test]
    fn missing_interface_is_an_open_error() {
        let err = SocketCanBus::open("nosuchcan9").unwrap_err();
        assert!(matches!(err, BusError::Open { .. }), "{err}");
    }
}
