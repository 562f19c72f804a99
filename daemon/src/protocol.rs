//! The control socket's wire format: one JSON object per line. A request is
//! `{"id": …, "method": "…", "params": {…}}`; the answer is `{"id": …, "result": …}` or
//! `{"id": …, "error": {"code": …, "message": "…"}}` with the request's id (null when the
//! line could not be read as a request).

use serde::{Deserialize, Serialize};

/// The line was not JSON.
pub const PARSE_ERROR: i64 = -32700;
/// The JSON was not a request (no `method`, wrong types).
pub const INVALID_REQUEST: i64 = -32600;
/// No such method.
pub const METHOD_NOT_FOUND: i64 = -32601;
/// The method's parameters are malformed.
pub const INVALID_PARAMS: i64 = -32602;
/// The request was understood and refused: it would leave the limits or the workspace.
pub const REJECTED: i64 = 1;
/// The arm's state does not allow it now (e.g. moving, faulted).
pub const WRONG_STATE: i64 = 2;
/// The control thread did not answer in time.
pub const TIMEOUT: i64 = 3;
/// The daemon could not do it (I/O).
pub const INTERNAL: i64 = 4;

/// A request.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Request {
    /// Echoed in the response.
    #[serde(default)]
    pub id: serde_json::Value,
    /// Which method.
    pub method: String,
    /// Its parameters.
    #[serde(default)]
    pub params: serde_json::Value,
}

/// An error object.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct ErrorObject {
    /// One of the codes above.
    pub code: i64,
    /// What went wrong and what to do.
    pub message: String,
}

impl ErrorObject {
    /// An error with a code and message.
    pub fn new(code: i64, message: impl Into<String>) -> Self {
        ErrorObject { code, message: message.into() }
    }
}

/// A response line.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Response {
    /// The request's id.
    pub id: serde_json::Value,
    /// On success.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result: Option<serde_json::Value>,
    /// On failure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorObject>,
}

impl Response {
    /// A success.
    pub fn ok(id: serde_json::Value, result: serde_json::Value) -> Self {
        Response { id, result: Some(result), error: None }
    }

    /// A failure.
    pub fn err(id: serde_json::Value, error: ErrorObject) -> Self {
        Response { id, result: None, error: Some(error) }
    }
}
