//! The lines themselves: a request with its method's params, and the answer with its result
//! or error. Params and results stay JSON values here; [`Method`](super::Method) gives them
//! their types.

use super::ErrorObject;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// A request.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Request {
    /// Echoed in the response.
    #[serde(default)]
    pub id: Value,
    /// Which method.
    pub method: String,
    /// Its parameters.
    #[serde(default)]
    pub params: Value,
}

/// A response line.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Response {
    /// The request's id.
    pub id: Value,
    /// On success.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result: Option<Value>,
    /// On failure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorObject>,
}

impl Response {
    /// A success.
    pub fn ok(id: Value, result: Value) -> Self {
        Response { id, result: Some(result), error: None }
    }

    /// A failure.
    pub fn err(id: Value, error: ErrorObject) -> Self {
        Response { id, result: None, error: Some(error) }
    }
}
