//! Service access to the drives' object dictionaries (`sdo_read`, `sdo_write`): which drive a
//! node is, an object's type from the drive's data sheet, the writes scarad refuses, and how a
//! value read is shown. The transfer itself runs in the control cycle
//! ([`Command::Sdo`](crate::messages::Command::Sdo)).
//!
//! A write is refused outright on an object the master configures (the PDOs, heartbeats, the
//! modes of operation, the torque limits: the configuration says what they are, and a change
//! would be undone at the next bring-up or fight the cycle). Every other write could change how
//! the arm moves — a gain, a limit, a vendor's parameter scarad cannot know the meaning of — and
//! is refused while any drive's power stage is on; only clearing the error history is safe at
//! any time.

use crate::config::{Config, SdoType};
use crate::protocol::{SdoReadParams, SdoValue, SdoWriteParams};
use scarad_drivers::canopen::eds::{DataType, Eds};
use scarad_drivers::canopen::sdo::ObjectAddr;
use scarad_drivers::cia402::{DriveConfig, SdoWrite};
use scarad_drivers::service_sdo::{ServiceRequest, ServiceValue};

/// The pre-defined error field 0x1003:00: writing 0 clears the drive's error history.
const ERROR_HISTORY: ObjectAddr = ObjectAddr::new(0x1003, 0);
/// Store parameters 0x1010: persists the drive's parameters; with the power stage off only
/// (a drive may stall its cycle while it writes its memory).
const STORE_PARAMETERS: u16 = 0x1010;

/// A checked transfer for the control thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transfer {
    /// The drive's axis.
    pub axis: usize,
    /// The read or write.
    pub request: ServiceRequest,
    /// Needs every drive's power stage off.
    pub moves_the_arm: bool,
}

/// What service access needs to know of the drives.
#[derive(Debug, Clone)]
pub struct ServiceAccess {
    drives: [DriveConfig; 2],
    datasheets: Option<[Eds; 2]>,
}

impl ServiceAccess {
    /// The drives of `config`, as the master configures them.
    pub fn new(config: &Config) -> anyhow::Result<ServiceAccess> {
        let drives = crate::daemon::master_config(config)?.drives;
        Ok(ServiceAccess { drives, datasheets: config.drives.datasheets.clone() })
    }

    /// The node id of axis `axis`'s drive.
    pub fn node(&self, axis: usize) -> u8 {
        self.drives[axis].node.raw()
    }

    fn axis(&self, node: u8) -> Result<usize, String> {
        self.drives.iter().position(|d| d.node.raw() == node).ok_or_else(|| {
            let [a, b] = self.drives.each_ref().map(|d| d.node.raw());
            format!("node {node} is not one of the drives (nodes {a} and {b})")
        })
    }

    // The object's type in the drive's data sheet, if it has one; an object the data sheet
    // lacks is refused.
    fn sheet_type(&self, axis: usize, addr: ObjectAddr) -> Result<Option<(DataType, bool)>, String> {
        let Some(sheets) = &self.datasheets else { return Ok(None) };
        let node = self.drives[axis].node;
        let entry = sheets[axis]
            .entry(addr.index, addr.sub)
            .ok_or_else(|| format!("{node} has no object {addr} in its data sheet (`drives.eds`)"))?;
        Ok(Some((entry.data_type, entry.access.writable())))
    }

    /// A read of `p`'s object.
    pub fn read(&self, p: &SdoReadParams) -> Result<Transfer, String> {
        let axis = self.axis(p.node)?;
        let addr = ObjectAddr::new(p.index, p.sub);
        self.sheet_type(axis, addr)?;
        Ok(Transfer { axis, request: ServiceRequest::Read(addr), moves_the_arm: false })
    }

    /// A write of `p`'s value, typed by the data sheet or the request (they must agree).
    pub fn write(&self, p: &SdoWriteParams) -> Result<Transfer, String> {
        let axis = self.axis(p.node)?;
        let addr = ObjectAddr::new(p.index, p.sub);
        let drive = &self.drives[axis];
        let node = drive.node;
        let safe = addr == ERROR_HISTORY && p.value == 0;
        if !safe && addr.index != STORE_PARAMETERS && drive.is_masters(addr) {
            return Err(format!(
                "{node} {addr} is configured by scarad (the PDOs, heartbeats, mode and torque limits come \
                 from its configuration); change the configuration instead"
            ));
        }
        let data_type = match (self.sheet_type(axis, addr)?, p.data_type) {
            (Some((_, false)), _) => return Err(format!("{node} {addr} is read-only in its data sheet")),
            (Some((sheet, true)), given) => {
                let t = SdoType::of(sheet).ok_or_else(|| {
                    format!("{node} {addr} is {sheet:?}; scarad writes only 8-, 16- and 32-bit integers")
                })?;
                if given.is_some_and(|g| g != t) {
                    return Err(format!(
                        "{node} {addr} is {sheet:?} ({}), not {}",
                        t.name(),
                        given.expect("some").name()
                    ));
                }
                t
            }
            (None, Some(given)) => given,
            (None, None) => {
                return Err(format!(
                    "{node} {addr}: give its type (`type`: u8, i8, u16, i16, u32 or i32); there is no data sheet"
                ))
            }
        };
        let bytes = data_type.encode(p.value).map_err(|e| format!("{node} {addr}: {e}"))?;
        let write = SdoWrite::new(addr, &bytes).expect("1 to 4 bytes");
        Ok(Transfer { axis, request: ServiceRequest::Write(write), moves_the_arm: !safe })
    }

    /// A value read from `transfer`'s object, shown by its data sheet type where there is one:
    /// an integer, a text, or only its bytes.
    pub fn value(&self, transfer: &Transfer, value: &ServiceValue) -> SdoValue {
        let addr = transfer.request.addr();
        let bytes = value.as_bytes();
        let data_type = self.sheet_type(transfer.axis, addr).ok().flatten().map(|(t, _)| t);
        let fits = |bits: u8| usize::from(bits) == 8 * bytes.len();
        let unsigned = || bytes.iter().rev().fold(0u64, |v, b| v << 8 | u64::from(*b));
        let (value, text) = match data_type {
            Some(DataType::Unsigned(bits)) if fits(bits) && bits <= 32 => (Some(unsigned() as i64), None),
            Some(DataType::Boolean) if bytes.len() == 1 => (Some(unsigned() as i64), None),
            Some(DataType::Integer(bits)) if fits(bits) && bits <= 32 => {
                let shift = 64 - u32::from(bits);
                (Some(((unsigned() << shift) as i64) >> shift), None)
            }
            Some(DataType::VisibleString) => (None, Some(String::from_utf8_lossy(bytes).into_owned())),
            // No data sheet: up to 4 bytes read as the unsigned integer they most often are.
            None if (1..=4).contains(&bytes.len()) => (Some(unsigned() as i64), None),
            _ => (None, None),
        };
        SdoValue {
            node: self.drives[transfer.axis].node.raw(),
            index: addr.index,
            sub: addr.sub,
            data_type: data_type.map(|t| format!("{t:?}")),
            bytes: bytes.iter().map(|b| format!("{b:02x}")).collect(),
            value,
            text,
        }
    }
}
