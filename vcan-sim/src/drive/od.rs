//! The emulated drive's object dictionary: the objects a master configures and reads
//! (CiA 301 communication area, CiA 402 drive profile), with their types, access rights and
//! the SDO abort codes a real drive returns for everything else. It is built from the drive's
//! electronic data sheet ([`DriveDescription`]), the same file a master checks the drive
//! against; `examples/eds/vcan-sim-drive.eds` is the built-in one.

use super::{homing, DriveParams};
use scarad_drivers::canopen::eds::{DataType, DefaultValue, Eds, Entry as EdsEntry};
use scarad_drivers::canopen::pdo::{mapped_object, PDO_INVALID};
use scarad_drivers::canopen::sdo::{AbortCode, ObjectAddr};
use std::collections::BTreeMap;
use std::sync::Arc;

/// Abort: attempt to write a read-only object.
pub const ABORT_READ_ONLY: AbortCode = AbortCode(0x0601_0002);
/// Abort: sub-index does not exist.
pub const ABORT_NO_SUB: AbortCode = AbortCode(0x0609_0011);
/// Abort: object cannot be mapped to the PDO.
pub const ABORT_NOT_MAPPABLE: AbortCode = AbortCode(0x0604_0041);
/// Abort: the mapped objects would exceed the PDO length.
pub const ABORT_PDO_TOO_LONG: AbortCode = AbortCode(0x0604_0042);
/// Abort: invalid value for parameter.
pub const ABORT_INVALID_VALUE: AbortCode = AbortCode(0x0609_0030);
/// Abort: data cannot be transferred because of the present device state.
pub const ABORT_DEVICE_STATE: AbortCode = AbortCode(0x0800_0022);

/// The CiA 301 data types this dictionary holds.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// UNSIGNED8.
    U8(u8),
    /// INTEGER8.
    I8(i8),
    /// UNSIGNED16.
    U16(u16),
    /// INTEGER16.
    I16(i16),
    /// UNSIGNED32.
    U32(u32),
    /// INTEGER32.
    I32(i32),
    /// VISIBLE_STRING (read-only here; long enough to need a segmented upload).
    Text(Arc<str>),
}

impl Value {
    /// The value as little-endian bytes, as an SDO carries it.
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            Value::U8(v) => v.to_le_bytes().to_vec(),
            Value::I8(v) => v.to_le_bytes().to_vec(),
            Value::U16(v) => v.to_le_bytes().to_vec(),
            Value::I16(v) => v.to_le_bytes().to_vec(),
            Value::U32(v) => v.to_le_bytes().to_vec(),
            Value::I32(v) => v.to_le_bytes().to_vec(),
            Value::Text(s) => s.as_bytes().to_vec(),
        }
    }

    /// Size in bits (for PDO mapping).
    fn bits(&self) -> u32 {
        8 * match self {
            Value::U8(_) | Value::I8(_) => 1,
            Value::U16(_) | Value::I16(_) => 2,
            Value::U32(_) | Value::I32(_) => 4,
            Value::Text(s) => s.len() as u32,
        }
    }

    /// A value of the same type from little-endian bytes; the length must match exactly.
    fn same_type_from(&self, bytes: &[u8]) -> Result<Value, AbortCode> {
        let wrong = || AbortCode::LENGTH_MISMATCH;
        Ok(match self {
            Value::U8(_) => Value::U8(u8::from_le_bytes(bytes.try_into().map_err(|_| wrong())?)),
            Value::I8(_) => Value::I8(i8::from_le_bytes(bytes.try_into().map_err(|_| wrong())?)),
            Value::U16(_) => Value::U16(u16::from_le_bytes(bytes.try_into().map_err(|_| wrong())?)),
            Value::I16(_) => Value::I16(i16::from_le_bytes(bytes.try_into().map_err(|_| wrong())?)),
            Value::U32(_) => Value::U32(u32::from_le_bytes(bytes.try_into().map_err(|_| wrong())?)),
            Value::I32(_) => Value::I32(i32::from_le_bytes(bytes.try_into().map_err(|_| wrong())?)),
            Value::Text(_) => return Err(ABORT_READ_ONLY),
        })
    }

    /// The value as an integer (text reads as 0).
    pub fn as_i64(&self) -> i64 {
        match *self {
            Value::U8(v) => v.into(),
            Value::I8(v) => v.into(),
            Value::U16(v) => v.into(),
            Value::I16(v) => v.into(),
            Value::U32(v) => v.into(),
            Value::I32(v) => v.into(),
            Value::Text(_) => 0,
        }
    }
}

/// Who may write an object over SDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Access {
    /// Read only (the drive updates it).
    Ro,
    /// Read and write.
    Rw,
}

#[derive(Debug, Clone)]
struct Entry {
    value: Value,
    access: Access,
    mappable: bool,
}

/// Whether this drive implements value `v` of object `index` (the option codes and modes it
/// has, a quick stop ramp that ends, homing that moves); `homing` where its data sheet has the
/// homing objects.
fn supported(index: u16, v: i64, homing: bool) -> bool {
    match index {
        // Cyclic synchronous torque, and homing where the data sheet has it.
        0x6060 => matches!(v, 0 | 10) || (homing && v == 6),
        // No method (homing then fails), or one this drive has.
        0x6098 => v == 0 || homing::is_method(v),
        0x6099 | 0x609A => v > 0,
        // No action, fault, disable voltage, quick stop.
        0x6007 => (0..=3).contains(&v),
        // Disable drive function; quick stop ramp, then Switch On Disabled or stay.
        0x605A => matches!(v, 0 | 2 | 6),
        // Disable drive function; quick stop ramp.
        0x605E => matches!(v, 0 | 2),
        0x6085 => v > 0,
        _ => true,
    }
}

/// PDO communication and mapping objects: (communication index, mapping index, is a TPDO).
pub const PDOS: [(u16, u16, bool); 3] = [(0x1400, 0x1600, false), (0x1800, 0x1A00, true), (0x1801, 0x1A01, true)];

/// The entries of a PDO mapping object the drive takes.
const MAPPING_ENTRIES: u8 = 4;

/// The objects the emulated drive's own code reads or sets, with the types it gives them.
const DRIVE_OBJECTS: [(u16, u8, DataType); 21] = [
    (0x1000, 0, DataType::Unsigned(32)),
    (0x1001, 0, DataType::Unsigned(8)),
    (0x1016, 1, DataType::Unsigned(32)),
    (0x1017, 0, DataType::Unsigned(16)),
    (0x6007, 0, DataType::Integer(16)),
    (0x603F, 0, DataType::Unsigned(16)),
    (0x6040, 0, DataType::Unsigned(16)),
    (0x6041, 0, DataType::Unsigned(16)),
    (0x605A, 0, DataType::Integer(16)),
    (0x605E, 0, DataType::Integer(16)),
    (0x6060, 0, DataType::Integer(8)),
    (0x6061, 0, DataType::Integer(8)),
    (0x6064, 0, DataType::Integer(32)),
    (0x606C, 0, DataType::Integer(32)),
    (0x6071, 0, DataType::Integer(16)),
    (0x6072, 0, DataType::Unsigned(16)),
    (0x6076, 0, DataType::Unsigned(32)),
    (0x6077, 0, DataType::Integer(16)),
    (0x6085, 0, DataType::Unsigned(32)),
    (0x60FE, 1, DataType::Unsigned(32)),
    (0x60FE, 2, DataType::Unsigned(32)),
];

/// The objects of homing mode, all of them where the data sheet has the homing method 0x6098.
const HOMING_OBJECTS: [(u16, u8, DataType); 5] = [
    (0x6098, 0, DataType::Integer(8)),
    (0x6099, 1, DataType::Unsigned(32)),
    (0x6099, 2, DataType::Unsigned(32)),
    (0x609A, 0, DataType::Unsigned(32)),
    (0x607C, 0, DataType::Integer(32)),
];

/// Digital inputs (home switch: bit 2), optional.
const DIGITAL_INPUTS: (u16, u8, DataType) = (0x60FD, 0, DataType::Unsigned(32));

/// The electronic data sheet a drive is built from, checked to hold what the emulation needs:
/// the objects its code uses with the types it gives them (the homing objects where it has
/// 0x6098, the digital inputs where it has 0x60FD), every PDO's communication and mapping
/// objects, and only the data types it emulates.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveDescription {
    eds: Eds,
}

/// The built-in drive's data sheet.
const BUILTIN_EDS: &str = include_str!("../../../examples/eds/vcan-sim-drive.eds");

impl DriveDescription {
    /// vcan-sim's own drive, `examples/eds/vcan-sim-drive.eds`.
    pub fn builtin() -> DriveDescription {
        let eds = Eds::parse(BUILTIN_EDS).expect("the built-in EDS parses (tested)");
        DriveDescription::new(eds).expect("the built-in EDS describes the emulated drive (tested)")
    }

    /// The drive `eds` describes, or what it lacks for the emulation, naming the object.
    pub fn new(eds: Eds) -> Result<DriveDescription, String> {
        let pdo_objects = PDOS.iter().flat_map(|&(comm, mapping, _)| {
            [(comm, 1, DataType::Unsigned(32)), (comm, 2, DataType::Unsigned(8)), (mapping, 0, DataType::Unsigned(8))]
                .into_iter()
                .chain((1..=MAPPING_ENTRIES).map(move |sub| (mapping, sub, DataType::Unsigned(32))))
        });
        let homing = HOMING_OBJECTS.into_iter().filter(|_| eds.entry(0x6098, 0).is_some());
        let inputs = [DIGITAL_INPUTS].into_iter().filter(|&(index, sub, _)| eds.entry(index, sub).is_some());
        for (index, sub, data_type) in DRIVE_OBJECTS.into_iter().chain(pdo_objects).chain(homing).chain(inputs) {
            let entry = eds.entry(index, sub).ok_or_else(|| format!("object {index:#06x}:{sub} is missing"))?;
            if entry.data_type != data_type {
                return Err(format!(
                    "object {index:#06x}:{sub} is {:?}, the emulated drive's is {data_type:?}",
                    entry.data_type
                ));
            }
        }
        for object in eds.objects() {
            for (sub, entry) in &object.entries {
                initial_value(entry, 1).map_err(|why| format!("object {:#06x}:{sub}: {why}", object.index))?;
            }
        }
        Ok(DriveDescription { eds })
    }
}

/// An entry's power-on value on node `node`: its default, else zero or an empty string.
fn initial_value(entry: &EdsEntry, node: u8) -> Result<Value, String> {
    let integer = entry.default.as_ref().and_then(|d| d.integer_on(node)).unwrap_or(0);
    let out_of_range = || format!("default {integer} does not fit {:?}", entry.data_type);
    Ok(match entry.data_type {
        DataType::Unsigned(8) => Value::U8(u8::try_from(integer).map_err(|_| out_of_range())?),
        DataType::Integer(8) => Value::I8(i8::try_from(integer).map_err(|_| out_of_range())?),
        DataType::Unsigned(16) => Value::U16(u16::try_from(integer).map_err(|_| out_of_range())?),
        DataType::Integer(16) => Value::I16(i16::try_from(integer).map_err(|_| out_of_range())?),
        DataType::Unsigned(32) => Value::U32(u32::try_from(integer).map_err(|_| out_of_range())?),
        DataType::Integer(32) => Value::I32(i32::try_from(integer).map_err(|_| out_of_range())?),
        DataType::VisibleString => Value::Text(match &entry.default {
            Some(DefaultValue::Text(text)) => text.as_str().into(),
            _ => "".into(),
        }),
        other => return Err(format!("vcan-sim does not emulate {other:?} objects")),
    })
}

/// The object dictionary of one drive.
#[derive(Debug, Clone)]
pub struct ObjectDictionary {
    entries: BTreeMap<(u16, u8), Entry>,
}

impl ObjectDictionary {
    /// The power-on contents for node `node`: the defaults of `description`'s data sheet (the
    /// built-in one: PDOs at the predefined connection set's COB-IDs with DESIGN.md §4's
    /// mapping, heartbeat off, no mode of operation selected; on losing the master a fault that
    /// takes the torque off at once, the brake output the drive's own), with the rated torque
    /// and the quick stop deceleration `params` commission it with, and its maximum torque
    /// where the data sheet gives no default.
    pub fn power_on(node: u8, params: &DriveParams, description: &DriveDescription) -> Self {
        let mut od = ObjectDictionary { entries: BTreeMap::new() };
        for object in description.eds.objects() {
            for (&sub, entry) in &object.entries {
                let value = initial_value(entry, node).expect("checked by DriveDescription::new");
                let access = if entry.access.writable() { Access::Rw } else { Access::Ro };
                od.insert(object.index, sub, Entry { value, access, mappable: entry.pdo_mappable });
            }
        }
        // Max torque as the data sheet's factory default, where it gives one.
        if description.eds.entry(0x6072, 0).is_none_or(|e| e.default.is_none()) {
            od.set(0x6072, 0, Value::U16(params.max_torque_permille));
        }
        od.set(0x6076, 0, Value::U32(params.rated_torque_mnm));
        od.set(0x6085, 0, Value::U32(params.quick_stop_deceleration_counts_s2));
        // Where the data sheet has them, the motor encoder's resolution 0x608F (increments per
        // motor revolution) and the gear 0x6091 (motor per shaft revolutions), as built.
        let motor_counts = params.motor_counts_per_rev();
        for (index, sub, value) in
            [(0x608F, 1, motor_counts), (0x608F, 2, 1), (0x6091, 1, params.gear_ratio.round() as u32), (0x6091, 2, 1)]
        {
            if let Some(entry) = od.entries.get_mut(&(index, sub)) {
                if let Value::U32(v) = &mut entry.value {
                    *v = value;
                }
            }
        }
        od
    }

    /// This (communication-area) dictionary with the application objects (0x2000 and up) of
    /// `other`: what a reset of communication keeps.
    pub fn with_application_of(mut self, other: &ObjectDictionary) -> Self {
        for (key, entry) in other.entries.range((0x2000, 0)..) {
            self.entries.insert(*key, entry.clone());
        }
        self
    }

    fn insert(&mut self, index: u16, sub: u8, entry: Entry) {
        self.entries.insert((index, sub), entry);
    }

    /// Whether the object exists.
    pub fn has(&self, index: u16, sub: u8) -> bool {
        self.entries.contains_key(&(index, sub))
    }

    fn entry(&self, addr: ObjectAddr) -> Result<&Entry, AbortCode> {
        self.entries.get(&(addr.index, addr.sub)).ok_or_else(|| self.missing(addr))
    }

    fn missing(&self, addr: ObjectAddr) -> AbortCode {
        if self.entries.range((addr.index, 0)..=(addr.index, u8::MAX)).next().is_some() {
            ABORT_NO_SUB
        } else {
            AbortCode::NO_OBJECT
        }
    }

    /// The current value of an object.
    pub fn get(&self, addr: ObjectAddr) -> Result<&Value, AbortCode> {
        Ok(&self.entry(addr)?.value)
    }

    /// An integer object's value; panics only if the drive's own code asks for an object it
    /// did not create (a programming error, never bus input).
    pub fn int(&self, index: u16, sub: u8) -> i64 {
        self.get(ObjectAddr::new(index, sub)).expect("the drive's own object").as_i64()
    }

    /// Sets an object from the drive's side (status, actual values), bypassing access rights.
    pub fn set(&mut self, index: u16, sub: u8, value: Value) {
        let entry = self.entries.get_mut(&(index, sub)).expect("the drive's own object");
        debug_assert_eq!(std::mem::discriminant(&entry.value), std::mem::discriminant(&value));
        entry.value = value;
    }

    /// An SDO upload: the object's bytes.
    pub fn read(&self, addr: ObjectAddr) -> Result<Vec<u8>, AbortCode> {
        Ok(self.get(addr)?.to_bytes())
    }

    /// An SDO download, with the checks a drive makes: access, length, and CiA 301's rules for
    /// remapping PDOs (only while the PDO is invalid and its mapping count is zero; every
    /// mapped object must exist, be mappable, and fit in 8 bytes).
    pub fn write(&mut self, addr: ObjectAddr, bytes: &[u8]) -> Result<(), AbortCode> {
        let entry = self.entry(addr)?;
        if entry.access == Access::Ro {
            return Err(ABORT_READ_ONLY);
        }
        let value = entry.value.same_type_from(bytes)?;
        if let Some(&(comm, _, _)) = PDOS.iter().find(|(_, mapping, _)| *mapping == addr.index) {
            self.check_mapping_write(comm, addr, &value)?;
        }
        if !supported(addr.index, value.as_i64(), self.has(0x6098, 0)) {
            return Err(ABORT_INVALID_VALUE);
        }
        self.entries.get_mut(&(addr.index, addr.sub)).expect("checked above").value = value;
        Ok(())
    }

    fn check_mapping_write(&self, comm: u16, addr: ObjectAddr, value: &Value) -> Result<(), AbortCode> {
        let valid = self.int(comm, 1) as u32 & PDO_INVALID == 0;
        if valid {
            return Err(ABORT_DEVICE_STATE);
        }
        if addr.sub == 0 {
            let count = value.as_i64() as u8;
            if count > MAPPING_ENTRIES {
                return Err(ABORT_INVALID_VALUE);
            }
            let mut bits = 0;
            for sub in 1..=count {
                bits += self.mapped_object(addr.index, sub)?.1;
            }
            return if bits > 64 { Err(ABORT_PDO_TOO_LONG) } else { Ok(()) };
        }
        if self.int(addr.index, 0) != 0 {
            return Err(ABORT_DEVICE_STATE);
        }
        let raw = value.as_i64() as u32;
        if raw != 0 {
            self.check_mappable(raw)?;
        }
        Ok(())
    }

    fn check_mappable(&self, entry: u32) -> Result<(ObjectAddr, u32), AbortCode> {
        let (addr, bits) = mapped_object(entry);
        let target = self.entries.get(&(addr.index, addr.sub)).ok_or(ABORT_NOT_MAPPABLE)?;
        if !target.mappable || target.value.bits() != bits {
            return Err(ABORT_NOT_MAPPABLE);
        }
        Ok((addr, bits))
    }

    /// The object and bit length that a PDO's mapping entry `sub` names.
    pub fn mapped_object(&self, mapping: u16, sub: u8) -> Result<(ObjectAddr, u32), AbortCode> {
        self.check_mappable(self.int(mapping, sub) as u32)
    }

    /// Builds a PDO's payload from its mapping (TPDOs).
    pub fn pack(&self, mapping: u16) -> Result<Vec<u8>, AbortCode> {
        let mut payload = Vec::with_capacity(8);
        for sub in 1..=self.int(mapping, 0) as u8 {
            let (addr, _) = self.mapped_object(mapping, sub)?;
            payload.extend(self.read(addr)?);
        }
        Ok(payload)
    }

    /// Writes a received PDO's payload into the mapped objects (RPDOs). The payload must be
    /// exactly as long as the mapping.
    pub fn unpack(&mut self, mapping: u16, payload: &[u8]) -> Result<(), AbortCode> {
        let mut objects = Vec::with_capacity(4);
        let mut total = 0usize;
        for sub in 1..=self.int(mapping, 0) as u8 {
            let (addr, bits) = self.mapped_object(mapping, sub)?;
            objects.push((addr, total, bits as usize / 8));
            total += bits as usize / 8;
        }
        if total != payload.len() {
            return Err(AbortCode::LENGTH_MISMATCH);
        }
        for (addr, offset, len) in objects {
            let entry = self.entries.get_mut(&(addr.index, addr.sub)).expect("checked when mapped");
            entry.value = entry.value.same_type_from(&payload[offset..offset + len])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od_params() -> DriveParams {
        DriveParams {
            rated_torque_mnm: 115_000,
            max_torque_permille: 1000,
            rpdo_timeout: std::time::Duration::from_millis(100),
            heartbeat_feeds_rpdo_timeout: false,
            rpdo_timeout_syncs: 10,
            quick_stop_deceleration_counts_s2: 1 << 20,
            counts_per_rev: 1 << 20,
            gear_ratio: 1.0,
            quick_stop_damping_nms: 60.0,
            quick_stop_done_rad_s: 0.01,
            power_on_counts: None,
            homing: homing::HomingParams { home_switch_counts: None, index_phase_counts: 0, stiffness_nm_per_rad: 1e5 },
        }
    }

    #[test]
    fn the_geared_commercial_drive_is_built_from_its_data_sheet_with_its_motor() {
        let eds = Eds::parse(include_str!("../../../examples/eds/example-geared-cst-drive.eds")).unwrap();
        let description = DriveDescription::new(eds).unwrap();
        // A 17-bit motor encoder behind 8:1 counts 2^20 per joint revolution; its motor is
        // rated 14.375 N m, read-only.
        let params = DriveParams { rated_torque_mnm: 14_375, gear_ratio: 8.0, ..od_params() };
        let mut od = ObjectDictionary::power_on(2, &params, &description);
        assert_eq!((od.int(0x608F, 1), od.int(0x608F, 2), od.int(0x6091, 1)), (131_072, 1, 8));
        assert_eq!((od.int(0x6076, 0), od.int(0x6072, 0)), (14_375, 3000));
        assert_eq!(od.write(ObjectAddr::new(0x6076, 0), &1u32.to_le_bytes()), Err(ABORT_READ_ONLY));
        // Identity and the PDOs it has beyond vcan-sim's own drive.
        assert_eq!(od.int(0x1018, 1), 0x4D2);
        assert_eq!(od.int(0x1403, 1), 0x8000_0502);
        assert!(od.get(ObjectAddr::new(0x1A03, 8)).is_ok());
    }

    #[test]
    fn homing_is_where_the_data_sheet_has_its_objects_with_the_methods_the_drive_has() {
        let geared = include_str!("../../../examples/eds/example-geared-cst-drive.eds");
        let description = DriveDescription::new(Eds::parse(geared).unwrap()).unwrap();
        let mut od = ObjectDictionary::power_on(2, &od_params(), &description);
        od.write(ObjectAddr::new(0x6060, 0), &[6]).unwrap();
        for method in [0i8, 3, 4, 33, 34, 35, 37] {
            assert_eq!(od.write(ObjectAddr::new(0x6098, 0), &method.to_le_bytes()), Ok(()), "method {method}");
        }
        for method in [1i8, 2, 5, 14, 36, -3] {
            assert_eq!(od.write(ObjectAddr::new(0x6098, 0), &method.to_le_bytes()), Err(ABORT_INVALID_VALUE));
        }
        assert_eq!(od.write(ObjectAddr::new(0x609A, 0), &0u32.to_le_bytes()), Err(ABORT_INVALID_VALUE));
        // Without them, no homing mode.
        assert_eq!(self::od().write(ObjectAddr::new(0x6060, 0), &[6]), Err(ABORT_INVALID_VALUE));
        // With 0x6098, the rest of them, as the emulation types them.
        let wrong = geared.replacen(
            "ParameterName=Home offset\nObjectType=0x7\nDataType=0x0004",
            "ParameterName=Home offset\nObjectType=0x7\nDataType=0x0007",
            1,
        );
        assert_ne!(wrong, geared);
        let why = DriveDescription::new(Eds::parse(&wrong).unwrap()).unwrap_err();
        assert!(why.contains("0x607c:0"), "{why}");
    }

    fn od() -> ObjectDictionary {
        ObjectDictionary::power_on(1, &od_params(), &DriveDescription::builtin())
    }

    #[test]
    fn the_builtin_data_sheet_gives_the_documented_power_on_dictionary() {
        let mut od = od();
        // DESIGN.md §4's mapping at the predefined connection set's COB-IDs, for node 1.
        for (index, sub, value) in [
            (0x1000, 0, 0x0002_0192),
            (0x1018, 2, 0x5343_4152),
            (0x1018, 4, 1),
            (0x1400, 1, 0x201),
            (0x1400, 2, 255),
            (0x1600, 0, 2),
            (0x1600, 1, 0x6040_0010),
            (0x1600, 2, 0x6071_0010),
            (0x1800, 1, 0x181),
            (0x1A00, 0, 3),
            (0x1A00, 2, 0x6064_0020),
            (0x1801, 1, i64::from(PDO_INVALID | 0x281)),
            (0x1A01, 1, 0x606C_0020),
            (0x6007, 0, 1),
            (0x605A, 0, 2),
            (0x6076, 0, 115_000),
            (0x6085, 0, 1 << 20),
        ] {
            assert_eq!(od.int(index, sub), value, "{index:#06x}:{sub}");
        }
        assert_eq!(od.read(ObjectAddr::new(0x1008, 0)).unwrap(), b"scarad vcan-sim CiA 402 drive");
        // Access and mapping as the data sheet says.
        assert_eq!(od.write(ObjectAddr::new(0x1018, 1), &[0; 4]), Err(ABORT_READ_ONLY));
        assert!(od.entries[&(0x6071, 0)].mappable && !od.entries[&(0x6072, 0)].mappable);
        // Node 5's COB-IDs and serial number follow its node id.
        let other = ObjectDictionary::power_on(5, &od_params(), &DriveDescription::builtin());
        assert_eq!((other.int(0x1800, 1), other.int(0x1018, 4)), (0x185, 5));
    }

    #[test]
    fn a_data_sheet_without_what_the_emulation_needs_is_refused_naming_the_object() {
        let text = BUILTIN_EDS.replacen(
            "DataType=0x0004\nAccessType=ro\nDefaultValue=0\nPDOMapping=1\n\n[606C]",
            "DataType=0x0007\nAccessType=ro\nDefaultValue=0\nPDOMapping=1\n\n[606C]",
            1,
        );
        assert_ne!(text, BUILTIN_EDS);
        let why = DriveDescription::new(Eds::parse(&text).unwrap()).unwrap_err();
        assert!(why.contains("0x6064:0") && why.contains("Unsigned(32)"), "{why}");
        let without_sub = BUILTIN_EDS.replacen("SubNumber=5\n\n[1A01sub0]", "SubNumber=4\n\n[1A01sub0]", 1);
        let start = without_sub.find("[1A01sub4]").unwrap();
        let end = without_sub.find("[6007]").unwrap();
        let without_sub = format!("{}{}", &without_sub[..start], &without_sub[end..]);
        let why = DriveDescription::new(Eds::parse(&without_sub).unwrap()).unwrap_err();
        assert_eq!(why, "object 0x1a01:4 is missing");
        let real = BUILTIN_EDS.replacen(
            "DataType=0x0007\nAccessType=rw\nDefaultValue=1048576",
            "DataType=0x0008\nAccessType=rw\nDefaultValue=1.5",
            1,
        );
        let why = DriveDescription::new(Eds::parse(&real).unwrap()).unwrap_err();
        assert!(why.contains("0x6085:0"), "{why}");
    }

    #[test]
    fn missing_objects_and_sub_indices_abort_differently() {
        let od = od();
        assert_eq!(od.read(ObjectAddr::new(0x2000, 0)), Err(AbortCode::NO_OBJECT));
        assert_eq!(od.read(ObjectAddr::new(0x6041, 1)), Err(ABORT_NO_SUB));
        assert_eq!(od.read(ObjectAddr::new(0x1000, 0)).unwrap(), 0x0002_0192u32.to_le_bytes());
    }

    #[test]
    fn writes_check_access_and_length() {
        let mut od = od();
        assert_eq!(od.write(ObjectAddr::new(0x6041, 0), &[0, 0]), Err(ABORT_READ_ONLY));
        assert_eq!(od.write(ObjectAddr::new(0x6072, 0), &[1]), Err(AbortCode::LENGTH_MISMATCH));
        assert_eq!(od.write(ObjectAddr::new(0x6060, 0), &[8]), Err(ABORT_INVALID_VALUE));
        od.write(ObjectAddr::new(0x6060, 0), &[10]).unwrap();
        assert_eq!(od.int(0x6060, 0), 10);
    }

    #[test]
    fn stop_objects_take_only_the_option_codes_the_drive_has() {
        let mut od = od();
        let write = |od: &mut ObjectDictionary, index, v: i16| od.write(ObjectAddr::new(index, 0), &v.to_le_bytes());
        for (index, good, bad) in [(0x6007, [0, 3], [-1, 4]), (0x605A, [0, 6], [1, 3]), (0x605E, [0, 2], [1, 3])] {
            for v in good {
                assert_eq!(write(&mut od, index, v), Ok(()), "{index:#06x} = {v}");
                assert_eq!(od.int(index, 0), i64::from(v));
            }
            for v in bad {
                assert_eq!(write(&mut od, index, v), Err(ABORT_INVALID_VALUE), "{index:#06x} = {v}");
            }
            assert_eq!(od.write(ObjectAddr::new(index, 0), &[1]), Err(AbortCode::LENGTH_MISMATCH), "INTEGER16");
        }
        assert_eq!(od.write(ObjectAddr::new(0x6085, 0), &0u32.to_le_bytes()), Err(ABORT_INVALID_VALUE));
        od.write(ObjectAddr::new(0x6085, 0), &5000u32.to_le_bytes()).unwrap();
        // The brake output can be mapped (UNSIGNED32), its mask cannot, its count is read-only.
        od.write(ObjectAddr::new(0x1400, 1), &(PDO_INVALID | 0x201).to_le_bytes()).unwrap();
        od.write(ObjectAddr::new(0x1600, 0), &[0]).unwrap();
        assert_eq!(od.write(ObjectAddr::new(0x1600, 3), &(0x60FE_0120u32).to_le_bytes()), Ok(()));
        assert_eq!(od.write(ObjectAddr::new(0x1600, 4), &(0x60FE_0220u32).to_le_bytes()), Err(ABORT_NOT_MAPPABLE));
        assert_eq!(od.write(ObjectAddr::new(0x60FE, 0), &[3]), Err(ABORT_READ_ONLY));
    }

    #[test]
    fn remapping_follows_the_cia301_procedure() {
        let mut od = od();
        let entry = (0x6064u32 << 16 | 32).to_le_bytes();
        // While the PDO is valid, its mapping is locked.
        assert_eq!(od.write(ObjectAddr::new(0x1A00, 1), &entry), Err(ABORT_DEVICE_STATE));
        od.write(ObjectAddr::new(0x1800, 1), &(PDO_INVALID | 0x181).to_le_bytes()).unwrap();
        // With a non-zero count, entries are locked too.
        assert_eq!(od.write(ObjectAddr::new(0x1A00, 1), &entry), Err(ABORT_DEVICE_STATE));
        od.write(ObjectAddr::new(0x1A00, 0), &[0]).unwrap();
        od.write(ObjectAddr::new(0x1A00, 1), &entry).unwrap();
        let not_mappable = (0x6072u32 << 16 | 16).to_le_bytes();
        assert_eq!(od.write(ObjectAddr::new(0x1A00, 2), &not_mappable), Err(ABORT_NOT_MAPPABLE));
        let wrong_size = (0x6041u32 << 16 | 32).to_le_bytes();
        assert_eq!(od.write(ObjectAddr::new(0x1A00, 2), &wrong_size), Err(ABORT_NOT_MAPPABLE));
        od.write(ObjectAddr::new(0x1A00, 2), &(0x6064u32 << 16 | 32).to_le_bytes()).unwrap();
        od.write(ObjectAddr::new(0x1A00, 3), &(0x6041u32 << 16 | 16).to_le_bytes()).unwrap();
        assert_eq!(od.write(ObjectAddr::new(0x1A00, 0), &[3]), Err(ABORT_PDO_TOO_LONG));
        od.write(ObjectAddr::new(0x1A00, 0), &[2]).unwrap();
        od.set(0x6064, 0, Value::I32(-2));
        assert_eq!(od.pack(0x1A00).unwrap(), [0xFE, 0xFF, 0xFF, 0xFF, 0xFE, 0xFF, 0xFF, 0xFF]);
    }

    #[test]
    fn rpdo_payload_is_split_into_the_mapped_objects() {
        let mut od = od();
        od.unpack(0x1600, &[0x0F, 0x00, 0x18, 0xFC]).unwrap();
        assert_eq!(od.int(0x6040, 0), 0x0F);
        assert_eq!(od.int(0x6071, 0), -1000);
        assert_eq!(od.unpack(0x1600, &[0x0F, 0x00]), Err(AbortCode::LENGTH_MISMATCH));
        // With the brake output mapped third: 8 bytes.
        od.write(ObjectAddr::new(0x1400, 1), &(PDO_INVALID | 0x201).to_le_bytes()).unwrap();
        od.write(ObjectAddr::new(0x1600, 0), &[0]).unwrap();
        od.write(ObjectAddr::new(0x1600, 3), &(0x60FE_0120u32).to_le_bytes()).unwrap();
        od.write(ObjectAddr::new(0x1600, 0), &[3]).unwrap();
        assert_eq!(od.unpack(0x1600, &[0x0F, 0x00, 0x18, 0xFC]), Err(AbortCode::LENGTH_MISMATCH));
        od.unpack(0x1600, &[0x0F, 0x00, 0x18, 0xFC, 0x01, 0, 0, 0]).unwrap();
        assert_eq!(od.int(0x60FE, 1), 1);
    }
}
