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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::ErrorCode;
    use serde_json::json;

    #[test]
    fn a_request_without_id_or_params_reads_with_nulls() {
        let r: Request = serde_json::from_str(r#"{"method":"status"}"#).unwrap();
        assert_eq!((r.id, r.method.as_str(), r.params), (Value::Null, "status", Value::Null));
        assert!(serde_json::from_str::<Request>(r#"{"id":1}"#).is_err(), "a request names its method");
    }

    #[test]
    fn an_answer_carries_either_its_result_or_its_error() {
        let ok = serde_json::to_value(Response::ok(json!(3), json!({}))).unwrap();
        assert_eq!(ok, json!({"id": 3, "result": {}}));
        let err = Response::err(Value::Null, ErrorObject::new(ErrorCode::WrongState, "moving"));
        assert_eq!(serde_json::to_value(err).unwrap(), json!({"id": null, "error": {"code": 2, "message": "moving"}}));
    }
}
