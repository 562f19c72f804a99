//! The error of a request that failed: a code, on the wire the JSON-RPC number, and a message.

use serde::de::{Error as _, Unexpected};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// What kind of failure: JSON-RPC's codes for lines that are not a request the daemon can
/// read, small positive numbers for requests it refused. On the wire, the number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// The line was not JSON.
    ParseError = -32700,
    /// The JSON was not a request (no `method`, wrong types).
    InvalidRequest = -32600,
    /// No such method.
    MethodNotFound = -32601,
    /// The method's parameters are malformed.
    InvalidParams = -32602,
    /// The request was understood and refused: it would leave the limits or the workspace.
    Rejected = 1,
    /// The arm's state does not allow it now (e.g. moving, faulted).
    WrongState = 2,
    /// The control thread did not answer in time.
    Timeout = 3,
    /// The daemon could not do it (I/O).
    Internal = 4,
}

impl ErrorCode {
    /// Every code.
    pub const ALL: [ErrorCode; 8] = [
        ErrorCode::ParseError,
        ErrorCode::InvalidRequest,
        ErrorCode::MethodNotFound,
        ErrorCode::InvalidParams,
        ErrorCode::Rejected,
        ErrorCode::WrongState,
        ErrorCode::Timeout,
        ErrorCode::Internal,
    ];

    /// Its number on the wire.
    pub fn number(self) -> i64 {
        self as i64
    }

    /// The code with this number, if there is one.
    pub fn from_number(number: i64) -> Option<ErrorCode> {
        ErrorCode::ALL.into_iter().find(|c| c.number() == number)
    }
}

impl Serialize for ErrorCode {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_i64(self.number())
    }
}

impl<'de> Deserialize<'de> for ErrorCode {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let number = i64::deserialize(d)?;
        ErrorCode::from_number(number)
            .ok_or_else(|| D::Error::invalid_value(Unexpected::Signed(number), &"a scarad error code"))
    }
}

/// An error object.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct ErrorObject {
    /// What kind of failure.
    pub code: ErrorCode,
    /// What went wrong and what to do.
    pub message: String,
}

impl ErrorObject {
    /// An error with a code and message.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        ErrorObject { code, message: message.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_is_its_number_on_the_wire_and_back() {
        for code in ErrorCode::ALL {
            let wire = serde_json::to_value(code).unwrap();
            assert_eq!(wire, serde_json::json!(code as i64));
            assert_eq!(serde_json::from_value::<ErrorCode>(wire).unwrap(), code);
        }
        let numbers: std::collections::HashSet<i64> = ErrorCode::ALL.iter().map(|c| c.number()).collect();
        assert_eq!(numbers.len(), ErrorCode::ALL.len(), "two codes share a number");
    }

    #[test]
    fn a_number_that_is_no_code_is_refused_by_name() {
        let e = serde_json::from_str::<ErrorCode>("7").unwrap_err().to_string();
        assert!(e.contains("7") && e.contains("a scarad error code"), "{e}");
        assert_eq!(ErrorCode::from_number(-32601), Some(ErrorCode::MethodNotFound));
    }
}
