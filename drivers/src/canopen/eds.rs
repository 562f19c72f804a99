//! CiA 306 electronic data sheets (EDS): a drive's object dictionary as its vendor describes
//! it, the file the master checks a drive against at bring-up.
//!
//! The format is INI-like text (CiA 306-1 §4): `[section]` headers and `key=value` lines, `;`
//! comments, keys and section names case-insensitive. An object is a section named by its
//! index in hexadecimal (`[6041]`), its sub-indices sections `[6041subN]` (N hexadecimal).
//! An `ARRAY` may instead give `CompactSubObj=N`: sub-index 0 holds N and sub-indices 1…N share
//! the object's type and access, named and valued by the optional `[indexName]` and
//! `[indexValue]` sections. `[MandatoryObjects]`, `[OptionalObjects]` and
//! `[ManufacturerObjects]` list every object (`SupportedObjects=n`, `1=0x1000`, …).
//!
//! The parser is strict where a mistake would mislead the master and says where: every error
//! names the line (a syntax error, an unknown data, object or access type, a value that does not
//! fit its type, a duplicate section, key or object, an object the lists and the sections
//! disagree on). Files are ASCII or ISO 8859-1 (CiA 306); bytes that are not UTF-8 are read as
//! ISO 8859-1, so a vendor's name never stops a parse.

use std::collections::BTreeMap;
use std::path::Path;
use thiserror::Error;

/// A CiA 301 data type, by its index in the object dictionary's data type area (§7.4.7.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum DataType {
    /// BOOLEAN (0x0001).
    Boolean,
    /// INTEGER8, INTEGER16, INTEGER24, INTEGER32, INTEGER40, INTEGER48, INTEGER56, INTEGER64,
    /// by their width in bits.
    Integer(u8),
    /// UNSIGNED8 … UNSIGNED64, by their width in bits.
    Unsigned(u8),
    /// REAL32 (0x0008).
    Real32,
    /// REAL64 (0x0011).
    Real64,
    /// VISIBLE_STRING (0x0009).
    VisibleString,
    /// OCTET_STRING (0x000A).
    OctetString,
    /// UNICODE_STRING (0x000B).
    UnicodeString,
    /// TIME_OF_DAY (0x000C).
    TimeOfDay,
    /// TIME_DIFFERENCE (0x000D).
    TimeDifference,
    /// DOMAIN (0x000F).
    Domain,
}

impl DataType {
    /// The type of data type index `code`, `None` for an index CiA 301 does not define.
    pub fn from_code(code: u16) -> Option<DataType> {
        Some(match code {
            0x01 => DataType::Boolean,
            0x02 => DataType::Integer(8),
            0x03 => DataType::Integer(16),
            0x04 => DataType::Integer(32),
            0x05 => DataType::Unsigned(8),
            0x06 => DataType::Unsigned(16),
            0x07 => DataType::Unsigned(32),
            0x08 => DataType::Real32,
            0x09 => DataType::VisibleString,
            0x0A => DataType::OctetString,
            0x0B => DataType::UnicodeString,
            0x0C => DataType::TimeOfDay,
            0x0D => DataType::TimeDifference,
            0x0F => DataType::Domain,
            0x10 => DataType::Integer(24),
            0x11 => DataType::Real64,
            0x12 => DataType::Integer(40),
            0x13 => DataType::Integer(48),
            0x14 => DataType::Integer(56),
            0x15 => DataType::Integer(64),
            0x16 => DataType::Unsigned(24),
            0x18 => DataType::Unsigned(40),
            0x19 => DataType::Unsigned(48),
            0x1A => DataType::Unsigned(56),
            0x1B => DataType::Unsigned(64),
            _ => return None,
        })
    }

    /// Its width in bits where it has one (what a PDO mapping entry gives), `None` for the
    /// strings and DOMAIN.
    pub fn bits(self) -> Option<u32> {
        match self {
            DataType::Boolean => Some(1),
            DataType::Integer(bits) | DataType::Unsigned(bits) => Some(bits.into()),
            DataType::Real32 => Some(32),
            DataType::Real64 => Some(64),
            DataType::TimeOfDay | DataType::TimeDifference => Some(48),
            DataType::VisibleString | DataType::OctetString | DataType::UnicodeString | DataType::Domain => None,
        }
    }

    /// The values an integer type holds, `None` for the others.
    fn integer_range(self) -> Option<(i128, i128)> {
        match self {
            DataType::Boolean => Some((0, 1)),
            DataType::Integer(bits) => Some((-(1i128 << (bits - 1)), (1i128 << (bits - 1)) - 1)),
            DataType::Unsigned(bits) => Some((0, (1i128 << bits) - 1)),
            _ => None,
        }
    }
}

/// Who may read and write an object over SDO (CiA 306 `AccessType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    /// `ro`: read only (the device may change it).
    ReadOnly,
    /// `wo`: write only.
    WriteOnly,
    /// `rw`: read and write.
    ReadWrite,
    /// `rwr`: read and write, mapped into a TPDO if at all.
    ReadWriteOnProcessInput,
    /// `rww`: read and write, mapped into an RPDO if at all.
    ReadWriteOnProcessOutput,
    /// `const`: read only, never changes.
    Const,
}

impl Access {
    fn parse(text: &str) -> Option<Access> {
        Some(match text.to_ascii_lowercase().as_str() {
            "ro" => Access::ReadOnly,
            "wo" => Access::WriteOnly,
            "rw" => Access::ReadWrite,
            "rwr" => Access::ReadWriteOnProcessInput,
            "rww" => Access::ReadWriteOnProcessOutput,
            "const" => Access::Const,
            _ => return None,
        })
    }

    /// Whether an SDO download may write it.
    pub fn writable(self) -> bool {
        !matches!(self, Access::ReadOnly | Access::Const)
    }

    /// Whether an SDO upload may read it.
    pub fn readable(self) -> bool {
        self != Access::WriteOnly
    }
}

/// The kind of an object (CiA 301 §7.4.3, the EDS `ObjectType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectKind {
    /// 0x2: a large block of data.
    Domain,
    /// 0x5: a data type definition.
    DefType,
    /// 0x6: a record type definition.
    DefStruct,
    /// 0x7: one value (the default).
    Var,
    /// 0x8: sub-indices of one type.
    Array,
    /// 0x9: sub-indices of their own types.
    Record,
}

impl ObjectKind {
    fn from_code(code: u64) -> Option<ObjectKind> {
        Some(match code {
            0x2 => ObjectKind::Domain,
            0x5 => ObjectKind::DefType,
            0x6 => ObjectKind::DefStruct,
            0x7 => ObjectKind::Var,
            0x8 => ObjectKind::Array,
            0x9 => ObjectKind::Record,
            _ => return None,
        })
    }

    /// Whether its values live in sub-index sections.
    fn has_sub_indices(self) -> bool {
        matches!(self, ObjectKind::Array | ObjectKind::Record | ObjectKind::DefStruct)
    }
}

/// An entry's `DefaultValue`, as far as the file can tell it without the node.
#[derive(Clone, Debug, PartialEq)]
pub enum DefaultValue {
    /// An integer (decimal, `0x` hexadecimal or `0`-led octal in the file), plus the node id
    /// where the file writes `$NODEID+…` (a COB-ID).
    Integer {
        /// The value, or the offset added to the node id.
        value: i128,
        /// Whether the node id is added.
        plus_node_id: bool,
    },
    /// A REAL32 or REAL64.
    Real(f64),
    /// A string, octet string or domain, as written.
    Text(String),
}

impl DefaultValue {
    /// The integer it stands for on node `node_id` (`None` for a real or a text).
    pub fn integer_on(&self, node_id: u8) -> Option<i128> {
        match *self {
            DefaultValue::Integer { value, plus_node_id } => {
                Some(value + if plus_node_id { i128::from(node_id) } else { 0 })
            }
            _ => None,
        }
    }
}

/// One value of an object: a `VAR`, or one sub-index of an `ARRAY` or `RECORD`.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// `ParameterName`.
    pub name: String,
    /// `DataType`.
    pub data_type: DataType,
    /// `AccessType`.
    pub access: Access,
    /// `DefaultValue`, where the file gives one.
    pub default: Option<DefaultValue>,
    /// `PDOMapping`: whether a PDO may map it.
    pub pdo_mappable: bool,
    /// The line its section (or, for a compact array, its object's section) starts on.
    pub line: usize,
}

/// One object of the dictionary.
#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    /// Its index.
    pub index: u16,
    /// `ParameterName`.
    pub name: String,
    /// `ObjectType`.
    pub kind: ObjectKind,
    /// Its values by sub-index: a `VAR` has sub-index 0 only.
    pub entries: BTreeMap<u8, Entry>,
    /// The line its section starts on.
    pub line: usize,
}

/// What `[DeviceInfo]` says of the device.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DeviceInfo {
    /// `VendorName`.
    pub vendor_name: String,
    /// `VendorNumber`: the vendor-ID of 0x1018:1.
    pub vendor_number: Option<u32>,
    /// `ProductName`.
    pub product_name: String,
    /// `ProductNumber`: the product code of 0x1018:2.
    pub product_number: Option<u32>,
    /// `RevisionNumber`: 0x1018:3.
    pub revision_number: Option<u32>,
    /// `NrOfRXPDO`: receive PDOs the device has.
    pub receive_pdos: u16,
    /// `NrOfTXPDO`: transmit PDOs the device has.
    pub transmit_pdos: u16,
}

/// A parsed EDS.
#[derive(Clone, Debug, PartialEq)]
pub struct Eds {
    /// `[DeviceInfo]`.
    pub device: DeviceInfo,
    objects: BTreeMap<u16, Object>,
}

/// Why an EDS was refused, with the line it was found on (1-based).
#[derive(Clone, Debug, PartialEq, Eq, Error)]
#[error("line {line}: {kind}")]
pub struct EdsError {
    /// The line.
    pub line: usize,
    /// What is wrong there.
    pub kind: EdsErrorKind,
}

/// What is wrong with an EDS.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum EdsErrorKind {
    /// A line that is neither a section header, a `key=value` nor a comment.
    #[error("expected `[section]`, `key=value` or a `;` comment, got {0:?}")]
    Syntax(String),
    /// A `key=value` before the first section.
    #[error("`{0}` comes before any section")]
    KeyOutsideSection(String),
    /// A section given twice.
    #[error("section [{name}] again (first on line {first})")]
    DuplicateSection {
        /// Its name.
        name: String,
        /// Where it was first.
        first: usize,
    },
    /// A key given twice in one section.
    #[error("key {key} again in its section (first on line {first})")]
    DuplicateKey {
        /// The key.
        key: String,
        /// Where it was first.
        first: usize,
    },
    /// An object or sub-index described twice (by two spellings of its section).
    #[error("object {index:#06x} sub-index {sub} again (first on line {first})")]
    DuplicateObject {
        /// The index.
        index: u16,
        /// The sub-index.
        sub: u8,
        /// Where it was first.
        first: usize,
    },
    /// A key that is not a number, or out of its range.
    #[error("{key}={value:?} is not {expected}")]
    BadValue {
        /// The key.
        key: String,
        /// What the file says.
        value: String,
        /// What it must be.
        expected: &'static str,
    },
    /// A data type index CiA 301 does not define.
    #[error("unknown data type {0:#06x}")]
    UnknownDataType(u16),
    /// A required key that is missing.
    #[error("[{section}] has no {key}")]
    MissingKey {
        /// The section.
        section: String,
        /// The key.
        key: &'static str,
    },
    /// A sub-index section without its object's section, or for an object without sub-indices.
    #[error("[{section}]: object {index:#06x} {why}")]
    StraySubIndex {
        /// The section.
        section: String,
        /// The object.
        index: u16,
        /// Why it does not belong.
        why: &'static str,
    },
    /// An object whose `SubNumber` is not the number of its sub-index sections.
    #[error("object {index:#06x} has SubNumber={declared} but {found} sub-index sections")]
    SubNumberMismatch {
        /// The object.
        index: u16,
        /// What `SubNumber` says.
        declared: u64,
        /// What the file has.
        found: usize,
    },
    /// An object list entry without a section, or an object section no list names.
    #[error("object {index:#06x} {why}")]
    ListMismatch {
        /// The object.
        index: u16,
        /// What is wrong.
        why: &'static str,
    },
    /// An object CiA 301 requires of every device that the file does not describe.
    #[error("the mandatory object {0:#06x} is missing")]
    MissingMandatory(u16),
}

/// A section as read: its name, what the name makes it, its header line and keys (lower case)
/// with their lines.
struct Section {
    name: String,
    role: SectionRole,
    line: usize,
    keys: BTreeMap<String, (String, usize)>,
}

impl Section {
    fn get(&self, key: &str) -> Option<(&str, usize)> {
        self.keys.get(key).map(|(value, line)| (value.as_str(), *line))
    }

    fn error(&self, line: usize, kind: EdsErrorKind) -> EdsError {
        EdsError { line: if line == 0 { self.line } else { line }, kind }
    }

    /// An unsigned key, if given.
    fn unsigned(&self, key: &str) -> Result<Option<u64>, EdsError> {
        self.get(key)
            .map(|(value, line)| {
                parse_integer(value)
                    .and_then(|v| u64::try_from(v).ok())
                    .ok_or_else(|| self.error(line, bad_value(key, value, "an unsigned number")))
            })
            .transpose()
    }

    fn required(&self, key: &'static str) -> Result<(&str, usize), EdsError> {
        self.get(key).ok_or_else(|| self.error(0, EdsErrorKind::MissingKey { section: self.name.clone(), key }))
    }
}

fn bad_value(key: &str, value: &str, expected: &'static str) -> EdsErrorKind {
    EdsErrorKind::BadValue { key: key.to_string(), value: value.to_string(), expected }
}

/// An integer as CiA 306 writes them: decimal, `0x` hexadecimal, or octal with a leading `0`,
/// optionally negative.
fn parse_integer(text: &str) -> Option<i128> {
    let text = text.trim();
    let (negative, digits) = match text.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, text),
    };
    let (radix, digits) = if let Some(hex) = digits.strip_prefix("0x").or_else(|| digits.strip_prefix("0X")) {
        (16, hex)
    } else if digits.len() > 1 && digits.starts_with('0') {
        (8, &digits[1..])
    } else {
        (10, digits)
    };
    // Digits only: `from_str_radix` would take a sign of its own.
    if digits.is_empty() || !digits.chars().all(|c| c.is_digit(radix)) {
        return None;
    }
    let magnitude = i128::from_str_radix(digits, radix).ok()?;
    Some(if negative { -magnitude } else { magnitude })
}

/// The sections of an EDS text, in file order, with the lines they start on.
fn sections(text: &str) -> Result<Vec<Section>, EdsError> {
    let mut sections: Vec<Section> = Vec::new();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for (number, raw) in text.lines().enumerate() {
        let line = number + 1;
        let trimmed = raw.trim_start_matches('\u{feff}').trim();
        if trimmed.is_empty() || trimmed.starts_with(';') {
            continue;
        }
        if let Some(header) = trimmed.strip_prefix('[') {
            let name = header
                .strip_suffix(']')
                .map(str::trim)
                .filter(|n| !n.is_empty() && !n.contains(['[', ']']))
                .ok_or_else(|| EdsError { line, kind: EdsErrorKind::Syntax(raw.to_string()) })?;
            let normalised = name.to_ascii_lowercase();
            if let Some(&first) = seen.get(&normalised) {
                return Err(EdsError { line, kind: EdsErrorKind::DuplicateSection { name: name.to_string(), first } });
            }
            seen.insert(normalised, line);
            sections.push(Section { name: name.to_string(), role: role(name), line, keys: BTreeMap::new() });
            continue;
        }
        let Some((key, value)) = trimmed.split_once('=').filter(|(key, _)| !key.trim().is_empty()) else {
            return Err(EdsError { line, kind: EdsErrorKind::Syntax(raw.to_string()) });
        };
        let key = key.trim().to_ascii_lowercase();
        let section =
            sections.last_mut().ok_or_else(|| EdsError { line, kind: EdsErrorKind::KeyOutsideSection(key.clone()) })?;
        if let Some((_, first)) = section.keys.get(&key) {
            return Err(EdsError { line, kind: EdsErrorKind::DuplicateKey { key, first: *first } });
        }
        section.keys.insert(key, (value.trim().to_string(), line));
    }
    Ok(sections)
}

/// What a section's name makes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum SectionRole {
    Object(u16),
    SubIndex(u16, u8),
    CompactNames(u16),
    CompactValues(u16),
    Other,
}

fn hex_u16(text: &str) -> Option<u16> {
    (1..=4).contains(&text.len()).then(|| u16::from_str_radix(text, 16).ok()).flatten()
}

fn role(name: &str) -> SectionRole {
    let lower = name.to_ascii_lowercase();
    if lower.chars().all(|c| c.is_ascii_hexdigit()) {
        return hex_u16(&lower).map_or(SectionRole::Other, SectionRole::Object);
    }
    if let Some((index, sub)) = lower.split_once("sub") {
        if let (Some(index), true) = (hex_u16(index), (1..=2).contains(&sub.len())) {
            if let Ok(sub) = u8::from_str_radix(sub, 16) {
                return SectionRole::SubIndex(index, sub);
            }
        }
    }
    for (suffix, compact) in
        [("name", SectionRole::CompactNames as fn(u16) -> SectionRole), ("value", SectionRole::CompactValues)]
    {
        if let Some(index) = lower.strip_suffix(suffix).and_then(hex_u16) {
            return compact(index);
        }
    }
    SectionRole::Other
}

/// The lists of objects a file must name, in CiA 306's order.
const OBJECT_LISTS: [&str; 3] = ["mandatoryobjects", "optionalobjects", "manufacturerobjects"];

/// The objects CiA 301 requires of every device.
const MANDATORY: [u16; 3] = [0x1000, 0x1001, 0x1018];

impl Eds {
    /// Reads and parses the EDS at `path`; an error names the file and the line.
    pub fn load(path: &Path) -> Result<Eds, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Eds::parse_bytes(&bytes).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Parses EDS bytes: UTF-8, else ISO 8859-1.
    pub fn parse_bytes(bytes: &[u8]) -> Result<Eds, EdsError> {
        match std::str::from_utf8(bytes) {
            Ok(text) => Eds::parse(text),
            Err(_) => Eds::parse(&bytes.iter().map(|&b| char::from(b)).collect::<String>()),
        }
    }

    /// Parses EDS text.
    pub fn parse(text: &str) -> Result<Eds, EdsError> {
        let sections = sections(text)?;
        check_spellings(&sections)?;
        let mut objects: BTreeMap<u16, Object> = BTreeMap::new();
        let mut compact = Vec::new();
        for section in sections.iter() {
            if let SectionRole::Object(index) = section.role {
                objects.insert(index, object(section, index, &sections)?);
                if section.get("compactsubobj").is_some() {
                    compact.push(index);
                }
            }
        }
        for section in sections.iter() {
            let index = match section.role {
                SectionRole::SubIndex(index, _)
                | SectionRole::CompactNames(index)
                | SectionRole::CompactValues(index) => index,
                _ => continue,
            };
            let stray =
                |why| section.error(0, EdsErrorKind::StraySubIndex { section: section.name.clone(), index, why });
            let Some(object) = objects.get(&index) else { return Err(stray("has no section of its own")) };
            let compact = compact.contains(&index);
            match section.role {
                SectionRole::SubIndex(..) if !object.kind.has_sub_indices() => return Err(stray("has no sub-indices")),
                SectionRole::SubIndex(..) if compact => return Err(stray("gives CompactSubObj")),
                SectionRole::CompactNames(_) | SectionRole::CompactValues(_) if !compact => {
                    return Err(stray("does not give CompactSubObj"))
                }
                _ => {}
            }
        }
        let device = device_info(&sections)?;
        check_lists(&sections, &objects)?;
        for index in MANDATORY {
            if !objects.contains_key(&index) {
                let line =
                    sections.iter().find(|s| s.name.eq_ignore_ascii_case("MandatoryObjects")).map_or(1, |s| s.line);
                return Err(EdsError { line, kind: EdsErrorKind::MissingMandatory(index) });
            }
        }
        Ok(Eds { device, objects })
    }

    /// Every object, by index.
    pub fn objects(&self) -> impl Iterator<Item = &Object> {
        self.objects.values()
    }

    /// The object at `index`.
    pub fn object(&self, index: u16) -> Option<&Object> {
        self.objects.get(&index)
    }

    /// The entry at `index`, `sub`.
    pub fn entry(&self, index: u16, sub: u8) -> Option<&Entry> {
        self.objects.get(&index)?.entries.get(&sub)
    }
}

/// No object, sub-index or compact companion is written twice (e.g. `[1018sub1]` and
/// `[1018sub01]`, `[100]` and `[0100]`).
fn check_spellings(sections: &[Section]) -> Result<(), EdsError> {
    let mut seen: BTreeMap<SectionRole, usize> = BTreeMap::new();
    for section in sections {
        if section.role == SectionRole::Other {
            continue;
        }
        if let Some(&first) = seen.get(&section.role) {
            let kind = match section.role {
                SectionRole::Object(index) => EdsErrorKind::DuplicateObject { index, sub: 0, first },
                SectionRole::SubIndex(index, sub) => EdsErrorKind::DuplicateObject { index, sub, first },
                _ => EdsErrorKind::DuplicateSection { name: section.name.clone(), first },
            };
            return Err(section.error(0, kind));
        }
        seen.insert(section.role, section.line);
    }
    Ok(())
}

/// The object of section `section`, with its sub-indices from the other `sections`.
fn object(section: &Section, index: u16, sections: &[Section]) -> Result<Object, EdsError> {
    let kind = match section.get("objecttype") {
        None => ObjectKind::Var,
        Some((value, line)) => parse_integer(value)
            .and_then(|code| u64::try_from(code).ok())
            .and_then(ObjectKind::from_code)
            .ok_or_else(|| section.error(line, bad_value("ObjectType", value, "0x2, 0x5, 0x6, 0x7, 0x8 or 0x9")))?,
    };
    let name = section.get("parametername").map_or_else(String::new, |(n, _)| n.to_string());
    let mut entries = BTreeMap::new();
    if !kind.has_sub_indices() {
        entries.insert(0, entry(section, kind)?);
        return Ok(Object { index, name, kind, entries, line: section.line });
    }
    if let Some(count) = section.unsigned("compactsubobj")? {
        if kind != ObjectKind::Array {
            return Err(section.error(0, bad_value("CompactSubObj", &count.to_string(), "given for an ARRAY only")));
        }
        let count = u8::try_from(count)
            .ok()
            .filter(|&c| c > 0)
            .ok_or_else(|| section.error(0, bad_value("CompactSubObj", &count.to_string(), "1 to 254")))?;
        entries = compact_entries(section, index, count, sections)?;
        return Ok(Object { index, name, kind, entries, line: section.line });
    }
    for sub_section in sections {
        let SectionRole::SubIndex(of, sub) = sub_section.role else { continue };
        if of != index {
            continue;
        }
        entries.insert(sub, entry(sub_section, ObjectKind::Var)?);
    }
    let (declared, line) = section.required("subnumber")?;
    let declared_count = parse_integer(declared)
        .and_then(|v| u64::try_from(v).ok())
        .ok_or_else(|| section.error(line, bad_value("SubNumber", declared, "an unsigned number")))?;
    if declared_count != entries.len() as u64 {
        return Err(section
            .error(line, EdsErrorKind::SubNumberMismatch { index, declared: declared_count, found: entries.len() }));
    }
    Ok(Object { index, name, kind, entries, line: section.line })
}

/// The entries of a compact array: sub-index 0 holds `count`, 1…`count` the object's type.
fn compact_entries(
    section: &Section,
    index: u16,
    count: u8,
    sections: &[Section],
) -> Result<BTreeMap<u8, Entry>, EdsError> {
    let element = entry(section, ObjectKind::Var)?;
    let mut entries = BTreeMap::new();
    entries.insert(
        0,
        Entry {
            name: "Highest sub-index supported".into(),
            data_type: DataType::Unsigned(8),
            access: Access::ReadOnly,
            default: Some(DefaultValue::Integer { value: count.into(), plus_node_id: false }),
            pdo_mappable: false,
            line: section.line,
        },
    );
    for sub in 1..=count {
        entries.insert(sub, Entry { name: format!("{}{sub}", element.name), ..element.clone() });
    }
    for (role_of, values) in [(SectionRole::CompactNames(index), false), (SectionRole::CompactValues(index), true)] {
        let Some(companion) = sections.iter().find(|s| s.role == role_of) else { continue };
        for (key, (text, line)) in &companion.keys {
            if key == "nrofentries" {
                continue;
            }
            let sub = parse_integer(key)
                .and_then(|s| u8::try_from(s).ok())
                .filter(|&s| (1..=count).contains(&s))
                .ok_or_else(|| companion.error(*line, bad_value(key, text, "a sub-index from 1 to CompactSubObj")))?;
            let entry = entries.get_mut(&sub).expect("1 to count exist");
            if values {
                entry.default = Some(default_value(text, entry.data_type).ok_or_else(|| {
                    companion.error(*line, bad_value(key, text, "a value of the object's data type"))
                })?);
            } else {
                entry.name = text.clone();
            }
        }
    }
    Ok(entries)
}

/// The value of a `VAR` or a sub-index section (`kind` its object's kind).
fn entry(section: &Section, kind: ObjectKind) -> Result<Entry, EdsError> {
    let data_type = match section.get("datatype") {
        None if kind == ObjectKind::Domain => DataType::Domain,
        None => {
            return Err(section.error(0, EdsErrorKind::MissingKey { section: section.name.clone(), key: "DataType" }))
        }
        Some((value, line)) => {
            let code = parse_integer(value)
                .and_then(|c| u16::try_from(c).ok())
                .ok_or_else(|| section.error(line, bad_value("DataType", value, "a data type index")))?;
            DataType::from_code(code).ok_or_else(|| section.error(line, EdsErrorKind::UnknownDataType(code)))?
        }
    };
    let access = match section.get("accesstype") {
        None if kind == ObjectKind::Domain => Access::ReadWrite,
        None => {
            return Err(section.error(0, EdsErrorKind::MissingKey { section: section.name.clone(), key: "AccessType" }))
        }
        Some((value, line)) => Access::parse(value)
            .ok_or_else(|| section.error(line, bad_value("AccessType", value, "ro, wo, rw, rwr, rww or const")))?,
    };
    let pdo_mappable = match section.unsigned("pdomapping")? {
        None | Some(0) => false,
        Some(1) => true,
        Some(other) => return Err(section.error(0, bad_value("PDOMapping", &other.to_string(), "0 or 1"))),
    };
    let default = match section.get("defaultvalue") {
        None | Some(("", _)) => None,
        Some((text, line)) => Some(
            default_value(text, data_type)
                .ok_or_else(|| section.error(line, bad_value("DefaultValue", text, "a value of its data type")))?,
        ),
    };
    let name = section.get("parametername").map_or_else(String::new, |(n, _)| n.to_string());
    Ok(Entry { name, data_type, access, default, pdo_mappable, line: section.line })
}

/// A `DefaultValue` of `data_type`, `None` where it is not one.
fn default_value(text: &str, data_type: DataType) -> Option<DefaultValue> {
    if let Some((low, high)) = data_type.integer_range() {
        let lower = text.to_ascii_lowercase().replace(' ', "");
        let (value, plus_node_id) = match lower.split_once("$nodeid") {
            None => (parse_integer(&lower)?, false),
            Some(("", "")) => (0, true),
            Some(("", rest)) => (parse_integer(rest.strip_prefix('+')?)?, true),
            Some((before, "")) => (parse_integer(before.strip_suffix('+')?)?, true),
            Some(_) => return None,
        };
        // With the node id added the value may reach node 127.
        let highest = value + if plus_node_id { 127 } else { 0 };
        return (value >= low && highest <= high).then_some(DefaultValue::Integer { value, plus_node_id });
    }
    match data_type {
        DataType::Real32 | DataType::Real64 => text.trim().parse().ok().map(DefaultValue::Real),
        _ => Some(DefaultValue::Text(text.to_string())),
    }
}

fn device_info(sections: &[Section]) -> Result<DeviceInfo, EdsError> {
    let Some(section) = sections.iter().find(|s| s.name.eq_ignore_ascii_case("DeviceInfo")) else {
        return Ok(DeviceInfo::default());
    };
    let text = |key: &str| section.get(key).map_or_else(String::new, |(v, _)| v.to_string());
    let u32_of = |key: &str| -> Result<Option<u32>, EdsError> {
        section
            .unsigned(key)?
            .map(|v| u32::try_from(v).map_err(|_| section.error(0, bad_value(key, &v.to_string(), "a 32-bit number"))))
            .transpose()
    };
    let u16_of = |key: &str| -> Result<u16, EdsError> {
        section.unsigned(key)?.map_or(Ok(0), |v| {
            u16::try_from(v).map_err(|_| section.error(0, bad_value(key, &v.to_string(), "a 16-bit number")))
        })
    };
    Ok(DeviceInfo {
        vendor_name: text("vendorname"),
        vendor_number: u32_of("vendornumber")?,
        product_name: text("productname"),
        product_number: u32_of("productnumber")?,
        revision_number: u32_of("revisionnumber")?,
        receive_pdos: u16_of("nrofrxpdo")?,
        transmit_pdos: u16_of("nroftxpdo")?,
    })
}

/// Every object the lists name has a section, every object section is named once.
fn check_lists(sections: &[Section], objects: &BTreeMap<u16, Object>) -> Result<(), EdsError> {
    let mut listed: BTreeMap<u16, usize> = BTreeMap::new();
    let mut any_list = false;
    for list in sections.iter().filter(|s| OBJECT_LISTS.contains(&s.name.to_ascii_lowercase().as_str())) {
        any_list = true;
        let (count_text, count_line) = list.required("supportedobjects")?;
        let count = parse_integer(count_text)
            .and_then(|v| u16::try_from(v).ok())
            .ok_or_else(|| list.error(count_line, bad_value("SupportedObjects", count_text, "a number of objects")))?;
        for k in 1..=count {
            let key = k.to_string();
            let (value, line) = list.get(&key).ok_or_else(|| {
                list.error(count_line, bad_value("SupportedObjects", count_text, "the number of entries that follow"))
            })?;
            let index = parse_integer(value)
                .and_then(|v| u16::try_from(v).ok())
                .ok_or_else(|| list.error(line, bad_value(&key, value, "an object index")))?;
            if let Some(&first) = listed.get(&index) {
                return Err(list.error(line, EdsErrorKind::DuplicateObject { index, sub: 0, first }));
            }
            if !objects.contains_key(&index) {
                return Err(list.error(line, EdsErrorKind::ListMismatch { index, why: "is listed but has no section" }));
            }
            listed.insert(index, line);
        }
        let extra = list.keys.keys().filter(|k| *k != "supportedobjects").count();
        if extra != usize::from(count) {
            return Err(
                list.error(count_line, bad_value("SupportedObjects", count_text, "the number of entries that follow"))
            );
        }
    }
    if any_list {
        if let Some(object) = objects.values().find(|o| !listed.contains_key(&o.index)) {
            return Err(EdsError {
                line: object.line,
                kind: EdsErrorKind::ListMismatch {
                    index: object.index,
                    why: "has a section but no object list names it",
                },
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small but complete EDS in the syntax real tools write: lists, a VAR, a RECORD with
    /// sub-index sections, a compact ARRAY with names and values, `$NODEID`, hexadecimal,
    /// octal and negative numbers, comments, mixed case.
    const SAMPLE: &str = "; written for scarad's tests
[FileInfo]
FileName=sample.eds
[DeviceInfo]
VendorName=Example Motion GmbH
VendorNumber=0x000000AB
ProductName=CST servo
ProductNumber=0x00001234
RevisionNumber=0x00010002
NrOfRXPDO=4
NrOfTXPDO=4

[MandatoryObjects]
SupportedObjects=3
1=0x1000
2=0x1001
3=0x1018

[OptionalObjects]
SupportedObjects=3
1=0x1016
2=0x1800
3=0x6071

[1000]
ParameterName=Device type
ObjectType=0x7
DataType=0x0007
AccessType=ro
DefaultValue=0x00020192

[1001]
ParameterName=Error register
DataType=0x0005
AccessType=RO
PDOMapping=1

[1016]
ParameterName=Consumer heartbeat time
ObjectType=0x8
DataType=0x0007
AccessType=rw
CompactSubObj=2

[1016Value]
NrOfEntries=1
2=0x00010064

[1018]
ParameterName=Identity object
ObjectType=0x9
SubNumber=3
[1018sub0]
ParameterName=Highest sub-index supported
DataType=0x0005
AccessType=const
DefaultValue=2
[1018sub1]
ParameterName=Vendor-ID
DataType=0x0007
AccessType=ro
DefaultValue=0xAB
[1018sub2]
ParameterName=Product code
DataType=0x0007
AccessType=ro
DefaultValue=010

[1800]
ParameterName=TPDO communication parameter
ObjectType=0x9
SubNumber=2
[1800sub0]
ParameterName=Highest sub-index supported
DataType=0x0005
AccessType=ro
DefaultValue=2
[1800sub1]
ParameterName=COB-ID used by TPDO
DataType=0x0007
AccessType=rw
DefaultValue=$NODEID+0x180

[6071]
ParameterName=Target torque
DataType=0x0003
AccessType=rww
PDOMapping=1
DefaultValue=-12
";

    #[test]
    fn a_complete_file_gives_every_object_with_its_type_access_and_default() {
        let eds = Eds::parse(SAMPLE).unwrap();
        assert_eq!(eds.device.vendor_number, Some(0xAB));
        assert_eq!(eds.device.product_number, Some(0x1234));
        assert_eq!(eds.device.revision_number, Some(0x0001_0002));
        assert_eq!((eds.device.receive_pdos, eds.device.transmit_pdos), (4, 4));
        assert_eq!(
            eds.objects().map(|o| o.index).collect::<Vec<_>>(),
            [0x1000, 0x1001, 0x1016, 0x1018, 0x1800, 0x6071]
        );
        let device_type = eds.entry(0x1000, 0).unwrap();
        assert_eq!((device_type.data_type, device_type.access), (DataType::Unsigned(32), Access::ReadOnly));
        assert_eq!(device_type.default.as_ref().and_then(|d| d.integer_on(1)), Some(0x0002_0192));
        assert!(eds.entry(0x1001, 0).unwrap().pdo_mappable && !device_type.pdo_mappable);
        // The compact array: sub-index 0 holds the count, the rest the object's type, with the
        // value its [1016Value] gives.
        let heartbeat = eds.object(0x1016).unwrap();
        assert_eq!(heartbeat.kind, ObjectKind::Array);
        assert_eq!(heartbeat.entries.len(), 3);
        assert_eq!(heartbeat.entries[&0].default, Some(DefaultValue::Integer { value: 2, plus_node_id: false }));
        assert_eq!(heartbeat.entries[&1].default, None);
        assert_eq!(heartbeat.entries[&2].default.as_ref().and_then(|d| d.integer_on(5)), Some(0x0001_0064));
        assert_eq!(heartbeat.entries[&2].access, Access::ReadWrite);
        // A record's sub-indices; octal 010 is 8; the node id added to a COB-ID.
        assert_eq!(eds.object(0x1018).unwrap().kind, ObjectKind::Record);
        assert_eq!(eds.entry(0x1018, 0).unwrap().access, Access::Const);
        assert_eq!(eds.entry(0x1018, 2).unwrap().default.as_ref().and_then(|d| d.integer_on(1)), Some(8));
        assert_eq!(eds.entry(0x1800, 1).unwrap().default.as_ref().and_then(|d| d.integer_on(3)), Some(0x183));
        let torque = eds.entry(0x6071, 0).unwrap();
        assert_eq!(
            (torque.data_type, torque.access, torque.pdo_mappable),
            (DataType::Integer(16), Access::ReadWriteOnProcessOutput, true)
        );
        assert_eq!(torque.default, Some(DefaultValue::Integer { value: -12, plus_node_id: false }));
        assert!(torque.access.writable() && !Access::Const.writable() && !Access::WriteOnly.readable());
    }

    /// The sample with `from` replaced by `to`, parsed; the error it gives.
    fn refused(from: &str, to: &str) -> EdsError {
        assert!(SAMPLE.contains(from), "{from}");
        Eds::parse(&SAMPLE.replacen(from, to, 1)).unwrap_err()
    }

    /// The 1-based line of the first line of the sample that starts with `text`.
    fn line_of(text: &str) -> usize {
        SAMPLE.lines().position(|l| l.starts_with(text)).unwrap() + 1
    }

    #[test]
    fn a_syntax_error_names_its_line() {
        let e = refused("ParameterName=Error register", "ParameterName Error register");
        assert_eq!(e.line, line_of("ParameterName=Error register"));
        assert!(matches!(e.kind, EdsErrorKind::Syntax(_)), "{e}");
        let e = refused("[1001]", "[1001");
        assert_eq!(
            (e.line, e.to_string().starts_with(&format!("line {}:", line_of("[1001]")))),
            (line_of("[1001]"), true)
        );
        let e = Eds::parse("VendorName=x\n[DeviceInfo]\n").unwrap_err();
        assert_eq!((e.line, e.kind), (1, EdsErrorKind::KeyOutsideSection("vendorname".into())));
    }

    #[test]
    fn an_unknown_data_object_or_access_type_names_its_line() {
        let e = refused("DataType=0x0003", "DataType=0x0017");
        assert_eq!((e.line, e.kind), (line_of("DataType=0x0003"), EdsErrorKind::UnknownDataType(0x17)));
        let e = refused("ObjectType=0x8", "ObjectType=0x4");
        assert_eq!(e.line, line_of("ObjectType=0x8"));
        let e = refused("AccessType=rww", "AccessType=rx");
        assert_eq!(e.line, line_of("AccessType=rww"));
        assert!(e.to_string().contains("AccessType=\"rx\""), "{e}");
    }

    #[test]
    fn a_duplicate_section_key_or_object_names_its_line_and_the_first() {
        let with_twice = SAMPLE.replacen("[6071]", "[1001]\nDataType=0x0005\nAccessType=ro\n[6071]", 1);
        let e = Eds::parse(&with_twice).unwrap_err();
        assert_eq!(e.kind, EdsErrorKind::DuplicateSection { name: "1001".into(), first: line_of("[1001]") });
        let e = refused("PDOMapping=1\n\n[1016]", "PDOMapping=1\npdomapping=0\n\n[1016]");
        assert_eq!(e.kind, EdsErrorKind::DuplicateKey { key: "pdomapping".into(), first: line_of("PDOMapping=1") });
        // [1018sub01] is [1018sub1] written again, [01001] is no index at all, [0x1001] neither.
        let e = refused("[1018sub2]", "[1018sub01]\nDataType=0x0007\nAccessType=ro\n[1018sub2]");
        assert_eq!(e.kind, EdsErrorKind::DuplicateObject { index: 0x1018, sub: 1, first: line_of("[1018sub1]") });
        assert_eq!(e.line, line_of("[1018sub2]"));
        let e =
            refused("[6071]", "[0100]\nDataType=0x0005\nAccessType=ro\n[100]\nDataType=0x0005\nAccessType=ro\n[6071]");
        assert_eq!(e.kind, EdsErrorKind::DuplicateObject { index: 0x100, sub: 0, first: line_of("[6071]") });
        // Listed twice.
        let e = refused("3=0x6071", "3=0x1016");
        assert!(matches!(e.kind, EdsErrorKind::DuplicateObject { index: 0x1016, .. }), "{e}");
    }

    #[test]
    fn lists_sections_and_sub_indices_must_agree() {
        let e = refused("3=0x6071", "3=0x6072");
        assert_eq!(
            (e.line, e.kind.to_string()),
            (line_of("3=0x6071"), "object 0x6072 is listed but has no section".into())
        );
        let e = refused("SupportedObjects=3\n1=0x1016", "SupportedObjects=2\n1=0x1016");
        assert_eq!(e.line, line_of("[OptionalObjects]") + 1);
        let e = refused("SubNumber=3", "SubNumber=4");
        assert_eq!(
            (e.line, e.kind),
            (line_of("SubNumber=3"), EdsErrorKind::SubNumberMismatch { index: 0x1018, declared: 4, found: 3 })
        );
        let e = refused("[6071]", "[1019sub1]\nDataType=0x0005\nAccessType=ro\n[6071]");
        assert!(matches!(e.kind, EdsErrorKind::StraySubIndex { index: 0x1019, .. }), "{e}");
        let e = refused("[1016Value]", "[1000Value]");
        assert!(matches!(e.kind, EdsErrorKind::StraySubIndex { index: 0x1000, .. }), "{e}");
        let e = refused(
            "DataType=0x0007\nAccessType=ro\nDefaultValue=0x00020192",
            "AccessType=ro\nDefaultValue=0x00020192",
        );
        assert_eq!(
            (e.line, e.kind),
            (line_of("[1000]"), EdsErrorKind::MissingKey { section: "1000".into(), key: "DataType" })
        );
    }

    #[test]
    fn a_default_must_fit_its_type_and_the_mandatory_objects_must_be_there() {
        let e = refused("DefaultValue=-12", "DefaultValue=40000");
        assert_eq!(e.line, line_of("DefaultValue=-12"));
        assert!(refused("DefaultValue=-12", "DefaultValue=12x").to_string().contains("DefaultValue"));
        // A COB-ID plus the highest node id must still fit UNSIGNED32.
        assert!(Eds::parse(&SAMPLE.replacen("$NODEID+0x180", "$NODEID+0xFFFFFF80", 1)).is_ok());
        refused("$NODEID+0x180", "$NODEID+0xFFFFFF81");
        let (start, end) = (SAMPLE.find("[1018]").unwrap(), SAMPLE.find("[1800]").unwrap());
        let without = format!("{}{}", &SAMPLE[..start], &SAMPLE[end..]).replacen(
            "SupportedObjects=3\n1=0x1000\n2=0x1001\n3=0x1018",
            "SupportedObjects=2\n1=0x1000\n2=0x1001",
            1,
        );
        let e = Eds::parse(&without).unwrap_err();
        assert_eq!((e.line, e.kind), (line_of("[MandatoryObjects]"), EdsErrorKind::MissingMandatory(0x1018)));
    }

    #[test]
    fn iso_8859_1_bytes_are_read_and_integers_take_every_cia_306_form() {
        let latin = SAMPLE.replacen("GmbH", "Gm\u{fc}H", 1);
        let bytes: Vec<u8> = latin.chars().map(|c| u8::try_from(u32::from(c)).unwrap()).collect();
        assert!(std::str::from_utf8(&bytes).is_err());
        assert_eq!(Eds::parse_bytes(&bytes).unwrap().device.vendor_name, "Example Motion Gm\u{fc}H");
        for (text, value) in
            [("0x1A", Some(26)), ("017", Some(15)), ("0", Some(0)), ("-5", Some(-5)), ("-0x10", Some(-16))]
        {
            assert_eq!(parse_integer(text), value, "{text}");
        }
        for text in ["", "0x", "08", "--1", "0x-1", "+-1", "1.5", "x"] {
            assert_eq!(parse_integer(text), None, "{text}");
        }
    }
}
