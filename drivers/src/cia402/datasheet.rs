//! Whether a drive, as its electronic data sheet describes it, has what the master's
//! configuration of it needs: every object the start-up writes exists, is writable and of the
//! written length; every object the PDOs map exists, may be mapped in that direction and is
//! of the mapped length; each mapping object has room for its entries; the objects the master
//! reads exist and are readable. Checked before anything is sent, so that a drive that does
//! not fit is refused naming the object, not half configured.

use thiserror::Error;

use super::config::{
    ConfigError, DriveConfig, ENCODER_INCREMENTS, ENCODER_MOTOR_REVOLUTIONS, MODES_OF_OPERATION_DISPLAY, RATED_TORQUE,
};
use crate::canopen::eds::{Access, Eds};
use crate::canopen::sdo::ObjectAddr;
use crate::canopen::NodeId;

/// CiA 301 device type 0x1000 and identity 0x1018: vendor-ID, product code, revision number.
pub const DEVICE_TYPE: ObjectAddr = ObjectAddr::new(0x1000, 0);
/// Identity object 0x1018:01 vendor-ID.
pub const VENDOR_ID: ObjectAddr = ObjectAddr::new(0x1018, 1);
/// Identity object 0x1018:02 product code.
pub const PRODUCT_CODE: ObjectAddr = ObjectAddr::new(0x1018, 2);
/// Identity object 0x1018:03 revision number.
pub const REVISION_NUMBER: ObjectAddr = ObjectAddr::new(0x1018, 3);
/// The device profile number in the low word of 0x1000 of a CiA 402 drive.
pub const PROFILE_402: u32 = 0x0192;

/// The identity a drive must report at bring-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Identity {
    /// 0x1018:01.
    pub vendor_id: u32,
    /// 0x1018:02.
    pub product_code: u32,
    /// 0x1018:03, where it must match too.
    pub revision: Option<u32>,
}

impl Identity {
    /// The identity `eds` gives its device (`[DeviceInfo]` VendorNumber and ProductNumber,
    /// with the revision where `with_revision`), `None` where it gives no vendor or product.
    pub fn of(eds: &Eds, with_revision: bool) -> Option<Identity> {
        let device = &eds.device;
        Some(Identity {
            vendor_id: device.vendor_number?,
            product_code: device.product_number?,
            revision: if with_revision { device.revision_number } else { None },
        })
    }
}

/// What a drive's data sheet lacks for the master's configuration.
#[derive(Clone, Debug, PartialEq, Error)]
#[non_exhaustive]
pub enum DatasheetError {
    /// The configuration itself cannot be written.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// An object the master needs that the drive does not have.
    #[error("{node}: the drive has no object {addr}, which the master {why}")]
    Missing {
        /// The drive.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
        /// What the master does with it.
        why: &'static str,
    },
    /// An object the drive has, but not as the master needs it.
    #[error("{node}: object {addr} {why}")]
    Unfit {
        /// The drive.
        node: NodeId,
        /// The object.
        addr: ObjectAddr,
        /// What is wrong.
        why: String,
    },
}

/// Whether `eds` says the drive keeps its encoder resolution 0x608F itself (read-only): the
/// master then checks it against the configured one at bring-up.
pub fn encoder_resolution_is_the_drives(eds: &Eds) -> bool {
    [ENCODER_INCREMENTS, ENCODER_MOTOR_REVOLUTIONS]
        .iter()
        .all(|a| eds.entry(a.index, a.sub).is_some_and(|e| e.access.readable() && !e.access.writable()))
}

impl DriveConfig {
    /// Checks that the drive `eds` describes has what this configuration writes, maps and
    /// reads.
    pub fn check_datasheet(&self, eds: &Eds) -> Result<(), DatasheetError> {
        let node = self.node;
        let entry =
            |addr: ObjectAddr, why| eds.entry(addr.index, addr.sub).ok_or(DatasheetError::Missing { node, addr, why });
        let unfit = |addr, why: String| DatasheetError::Unfit { node, addr, why };
        for pdo in self.pdo_maps() {
            let capacity = (1..=u8::MAX).take_while(|&sub| eds.entry(pdo.mapping, sub).is_some()).count();
            if capacity < pdo.entries.len() {
                let why = format!("maps {} objects at most, and the master maps {}", capacity, pdo.entries.len());
                return Err(unfit(ObjectAddr::new(pdo.mapping, 0), why));
            }
            for (addr, bits) in pdo.objects() {
                let e = entry(addr, "maps into a PDO")?;
                let direction_ok = if pdo.tpdo {
                    e.access.readable() && e.access != Access::ReadWriteOnProcessOutput
                } else {
                    e.access.writable() && e.access != Access::ReadWriteOnProcessInput
                };
                let pdo_name = if pdo.tpdo { "a TPDO" } else { "an RPDO" };
                if !e.pdo_mappable || !direction_ok {
                    return Err(unfit(
                        addr,
                        format!("cannot be mapped into {pdo_name} (PDOMapping, AccessType {:?})", e.access),
                    ));
                }
                if e.data_type.bits() != Some(bits) {
                    return Err(unfit(addr, format!("is {:?}, and the master maps {bits} bits", e.data_type)));
                }
            }
        }
        for write in self.sdo_writes()? {
            let e = entry(write.addr, "writes at start-up")?;
            if !e.access.writable() {
                return Err(unfit(write.addr, format!("is {:?}, and the master writes it at start-up", e.access)));
            }
            let bits = 8 * write.value().len() as u32;
            if e.data_type.bits() != Some(bits) {
                return Err(unfit(write.addr, format!("is {:?}, and the master writes {bits} bits", e.data_type)));
            }
        }
        for write in self.startup.iter() {
            let e = entry(write.addr, "writes as a start-up SDO")?;
            if !(e.access.writable() && e.access.readable()) {
                return Err(unfit(write.addr, format!("is {:?}: a start-up SDO is written and read back", e.access)));
            }
            let bits = 8 * write.value().len() as u32;
            if e.data_type.bits() != Some(bits) {
                return Err(unfit(
                    write.addr,
                    format!("is {:?}, and the start-up SDO writes {bits} bits", e.data_type),
                ));
            }
        }
        let rated = self.rated_torque_from_drive.then_some((RATED_TORQUE, "reads for the unit of the torques"));
        let resolution = self.encoder_resolution.map(|_| "reads to check the encoder resolution");
        let resolution =
            resolution.into_iter().flat_map(|why| [(ENCODER_INCREMENTS, why), (ENCODER_MOTOR_REVOLUTIONS, why)]);
        for (addr, why) in rated.into_iter().chain(resolution).chain([
            (MODES_OF_OPERATION_DISPLAY, "reads back to verify the mode"),
            (DEVICE_TYPE, "reads to check the profile"),
            (VENDOR_ID, "reads to check the identity"),
            (PRODUCT_CODE, "reads to check the identity"),
        ]) {
            if !entry(addr, why)?.access.readable() {
                return Err(unfit(addr, format!("is write-only, and the master {why}")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::Direction;
    use crate::cia402::{DriveStop, HoldingBrake, PositionScale, TorqueScale};
    use std::time::Duration;

    const SIM_DRIVE: &str = include_str!("../../../examples/eds/vcan-sim-drive.eds");

    fn config() -> DriveConfig {
        let position = PositionScale::new(1 << 20, 0, Direction::Normal).unwrap();
        DriveConfig::new(NodeId::new(1).unwrap(), position, TorqueScale::new(115_000, 1000).unwrap())
    }

    fn sim_drive() -> Eds {
        Eds::parse(SIM_DRIVE).unwrap()
    }

    #[test]
    fn the_simulated_drive_fits_every_configuration_the_master_makes() {
        let eds = sim_drive();
        let brake = HoldingBrake { engage: Duration::from_millis(30), release: Duration::from_millis(60) };
        for (velocity_tpdo, brake, stop) in [
            (false, None, Some(DriveStop::TorqueOff)),
            (true, Some(brake), Some(DriveStop::QuickStop { deceleration_rad_s2: 100.0 })),
            (true, None, None),
        ] {
            let c = DriveConfig { velocity_tpdo, brake, stop, ..config() };
            assert_eq!(c.check_datasheet(&eds), Ok(()), "{c:?}");
        }
        assert_eq!(
            Identity::of(&eds, true),
            Some(Identity { vendor_id: 0, product_code: 0x5343_4152, revision: Some(1) })
        );
    }

    #[test]
    fn the_geared_commercial_drive_fits_with_the_rated_torque_it_owns() {
        let eds = Eds::parse(include_str!("../../../examples/eds/example-geared-cst-drive.eds")).unwrap();
        let geared = DriveConfig {
            position: PositionScale::geared(131_072, 8.0, 0, Direction::Normal).unwrap(),
            torque: TorqueScale::for_joint_limit(14_375, 8.0, 115.0).unwrap(),
            rated_torque_from_drive: true,
            velocity_tpdo: true,
            encoder_resolution: Some(131_072),
            ..config()
        };
        assert_eq!(geared.check_datasheet(&eds), Ok(()));
        // Its encoder resolution is read-only: the master checks it; the simulated drive has none.
        assert!(encoder_resolution_is_the_drives(&eds) && !encoder_resolution_is_the_drives(&sim_drive()));
        let e =
            DriveConfig { encoder_resolution: Some(1 << 20), ..config() }.check_datasheet(&sim_drive()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "node 1: the drive has no object 0x608f:01, which the master reads to check the encoder resolution"
        );
        assert_eq!(
            Identity::of(&eds, true),
            Some(Identity { vendor_id: 0x4D2, product_code: 0x00C5_7A48, revision: Some(0x0002_0003) })
        );
        // Its rated torque is its motor's: a master that writes it is refused, naming it.
        let e = DriveConfig { rated_torque_from_drive: false, ..geared }.check_datasheet(&eds).unwrap_err();
        assert!(e.to_string().contains("0x6076:00 is ReadOnly, and the master writes it at start-up"), "{e}");
    }

    #[test]
    fn a_start_up_sdo_must_be_an_object_of_the_drive_that_it_can_write_and_read_back() {
        use crate::cia402::{SdoWrite, StartupSdos};
        let eds = sim_drive();
        let with = |addr: ObjectAddr, value: &[u8]| DriveConfig {
            startup: StartupSdos::new(&[SdoWrite::new(addr, value).unwrap()]).unwrap(),
            ..config()
        };
        // The sheet has no 0x2010; the error code is read-only.
        let e = with(ObjectAddr::new(0x2010, 0), &[1, 0]).check_datasheet(&eds).unwrap_err().to_string();
        assert!(e.contains("no object 0x2010:00, which the master writes as a start-up SDO"), "{e}");
        let e = with(ObjectAddr::new(0x603F, 0), &[1, 0]).check_datasheet(&eds).unwrap_err().to_string();
        assert!(e.contains("0x603f:00 is ReadOnly: a start-up SDO is written and read back"), "{e}");
        let with_geared = |addr, value: &[u8]| {
            let geared = Eds::parse(include_str!("../../../examples/eds/example-geared-cst-drive.eds")).unwrap();
            DriveConfig { rated_torque_from_drive: true, ..with(addr, value) }.check_datasheet(&geared)
        };
        // The commercial drive's homing speed, as 16 bits of its 32.
        let e = with_geared(ObjectAddr::new(0x6099, 1), &[1, 0]).unwrap_err().to_string();
        assert!(e.contains("0x6099:01 is Unsigned(32), and the start-up SDO writes 16 bits"), "{e}");
        assert_eq!(with_geared(ObjectAddr::new(0x6099, 1), &65_536u32.to_le_bytes()), Ok(()));
    }

    fn refused(from: &str, to: &str) -> String {
        assert!(SIM_DRIVE.contains(from), "{from}");
        let eds = Eds::parse(&SIM_DRIVE.replacen(from, to, 1)).unwrap();
        let c = DriveConfig { velocity_tpdo: true, ..config() };
        c.check_datasheet(&eds).unwrap_err().to_string()
    }

    #[test]
    fn a_drive_without_what_the_master_needs_is_refused_naming_the_object() {
        // Target torque that cannot be mapped, or only into a TPDO.
        let torque = "[6071]\nParameterName=Target torque\nObjectType=0x7\nDataType=0x0003\nAccessType=rww\nDefaultValue=0\nPDOMapping=1";
        let e = refused(torque, &torque.replace("PDOMapping=1", "PDOMapping=0"));
        assert!(e.contains("0x6071:00") && e.contains("cannot be mapped into an RPDO"), "{e}");
        let e = refused(torque, &torque.replace("rww", "rwr"));
        assert!(e.contains("0x6071:00"), "{e}");
        // Rated torque read-only: the master writes it, unless it reads it from the drive.
        let rated = "DataType=0x0007\nAccessType=rw\nDefaultValue=115000";
        let e = refused(rated, &rated.replace("rw", "ro"));
        assert!(e.contains("0x6076:00") && e.contains("writes it at start-up"), "{e}");
        let read_only = Eds::parse(&SIM_DRIVE.replacen(rated, &rated.replace("rw", "ro"), 1)).unwrap();
        assert_eq!(DriveConfig { rated_torque_from_drive: true, ..config() }.check_datasheet(&read_only), Ok(()));
        let write_only = Eds::parse(&SIM_DRIVE.replacen(rated, &rated.replace("rw", "wo"), 1)).unwrap();
        let e = DriveConfig { rated_torque_from_drive: true, ..config() }.check_datasheet(&write_only).unwrap_err();
        assert!(e.to_string().contains("0x6076:00 is write-only, and the master reads for the unit"), "{e}");
        // Statusword as a 32-bit object: the mapping's 16 bits do not fit it.
        let status = "[6041]\nParameterName=Statusword\nObjectType=0x7\nDataType=0x0006";
        let e = refused(status, &status.replace("0x0006", "0x0007"));
        assert!(e.contains("0x6041:00") && e.contains("16 bits"), "{e}");
        // TPDO2's mapping object without a mapping entry.
        let (start, end) = (SIM_DRIVE.find("[1A01sub1]").unwrap(), SIM_DRIVE.find("[6007]").unwrap());
        let text = format!("{}{}", &SIM_DRIVE[..start], &SIM_DRIVE[end..]);
        let text = text.replacen(
            "[1A01]\nParameterName=TPDO2 mapping parameter\nObjectType=0x9\nSubNumber=5",
            "[1A01]\nParameterName=TPDO2 mapping parameter\nObjectType=0x9\nSubNumber=1",
            1,
        );
        let c = DriveConfig { velocity_tpdo: true, ..config() };
        let e = c.check_datasheet(&Eds::parse(&text).unwrap()).unwrap_err().to_string();
        assert!(e.contains("0x1a01:00") && e.contains("maps 0 objects at most"), "{e}");
    }
}
