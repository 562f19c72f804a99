//! The `candump -L` log format of can-utils, one frame a line:
//! `(1797443346.486433) vcan0 181#500214BBFFFF0000`, i.e. `(seconds.micros) interface frame`
//! with the frame as `ID#DATA` (hex id, two hex digits a data byte) or, for a remote frame,
//! `ID#R` with an optional DLC digit. Only 11-bit ids: this bus has no other kind, and an
//! extended id, an error frame (its flag sets bit 29 of the id) or a CAN FD frame (`ID##…`)
//! is refused rather than misread.

use scarad_drivers::{CanId, Frame};

/// One logged frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// 1-based line number in the log.
    pub line: usize,
    /// The capture time, seconds since the epoch.
    pub time_s: f64,
    /// The interface it was captured on.
    pub iface: String,
    /// The frame.
    pub frame: Logged,
}

/// What the line carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Logged {
    /// A data frame.
    Data(Frame),
    /// A remote (RTR) frame asking for `len` bytes (`ID#R` is `len` 0).
    Remote {
        /// The identifier.
        id: CanId,
        /// The requested DLC.
        len: u8,
    },
}

/// Parses a whole log; the error names the line. Empty lines are skipped.
pub fn parse(text: &str) -> Result<Vec<Record>, String> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| parse_line(i + 1, l).map_err(|e| format!("line {}: {e}: {l:?}", i + 1)))
        .collect()
}

fn parse_line(line: usize, text: &str) -> Result<Record, String> {
    let mut fields = text.split_whitespace();
    let (Some(time), Some(iface), Some(frame), None) = (fields.next(), fields.next(), fields.next(), fields.next())
    else {
        return Err("expected `(time) interface frame`".into());
    };
    let time_s =
        time.strip_prefix('(').and_then(|t| t.strip_suffix(')')).and_then(|t| t.parse().ok()).ok_or("bad timestamp")?;
    let (id, payload) = frame.split_once('#').ok_or("no `#` in the frame")?;
    if id.len() != 3 {
        return Err("not an 11-bit id (3 hex digits)".into());
    }
    let id = u16::from_str_radix(id, 16).map_err(|e| format!("id: {e}"))?;
    let id = CanId::new(id).map_err(|e| e.to_string())?;
    let frame = match payload.strip_prefix('R') {
        Some("") => Logged::Remote { id, len: 0 },
        Some(dlc) => {
            let len = dlc.parse().ok().filter(|&n| n <= 8).ok_or("bad remote frame DLC")?;
            Logged::Remote { id, len }
        }
        None => Logged::Data(Frame::new(id, &hex_bytes(payload)?).map_err(|e| e.to_string())?),
    };
    Ok(Record { line, time_s, iface: iface.to_owned(), frame })
}

fn hex_bytes(hex: &str) -> Result<Vec<u8>, String> {
    if hex.len() % 2 != 0 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err("data is not whole hex bytes".into());
    }
    (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).map_err(|e| e.to_string())).collect()
}
