//! The lines themselves: a request with its method's params, and the answer with its result
//! or error. Params and results stay JSON values here; [`Method`](super::Method) gives them
//! their types.

use super::{ErrorCode, ErrorObject};
use serde::de::{Error as _, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::{Map, Number, Value};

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

impl Request {
    /// The longest line the daemon reads (bytes, without its newline): a request is a few
    /// hundred bytes, a path of many waypoints a few KiB. The daemon answers a longer line
    /// with an [`ErrorCode::InvalidRequest`] and closes the connection, having buffered no
    /// more than this.
    pub const MAX_LINE_BYTES: usize = 64 * 1024;

    /// Reads one line (without its newline) as a request: [`ErrorCode::ParseError`] if it is
    /// not UTF-8 or not JSON, [`ErrorCode::InvalidRequest`] if it is not a request or an
    /// object in it, params included, has a key twice.
    pub fn from_line(line: &[u8]) -> Result<Request, ErrorObject> {
        let text = std::str::from_utf8(line).map_err(|e| {
            ErrorObject::new(ErrorCode::ParseError, format!("not UTF-8: invalid byte at offset {}", e.valid_up_to()))
        })?;
        let Unique(value) = serde_json::from_str(text).map_err(|e| match e.classify() {
            serde_json::error::Category::Data => {
                ErrorObject::new(ErrorCode::InvalidRequest, format!("not a request: {e}"))
            }
            _ => ErrorObject::new(ErrorCode::ParseError, format!("not JSON: {e}")),
        })?;
        serde_json::from_value(value)
            .map_err(|e| ErrorObject::new(ErrorCode::InvalidRequest, format!("not a request: {e}")))
    }
}

/// A JSON value whose objects have each key once. JSON allows a key twice and serde_json keeps
/// the last, so `{"method":"status","method":"estop"}` would run whichever came last, unseen by
/// a client or a log that reads the first.
struct Unique(Value);

impl<'de> Deserialize<'de> for Unique {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UniqueVisitor).map(Unique)
    }
}

struct UniqueVisitor;

impl<'de> Visitor<'de> for UniqueVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }

    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }

    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(v.into())
    }

    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(v.into())
    }

    fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Value, E> {
        Number::from_f64(v).map(Value::Number).ok_or_else(|| E::custom("a number that is not finite"))
    }

    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.into()))
    }

    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut items = Vec::new();
        while let Some(Unique(item)) = seq.next_element()? {
            items.push(item);
        }
        Ok(Value::Array(items))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut object = Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if object.contains_key(&key) {
                return Err(A::Error::custom(format!("duplicate key `{key}`")));
            }
            let Unique(value) = map.next_value()?;
            object.insert(key, value);
        }
        Ok(Value::Object(object))
    }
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

    fn refusal(line: &[u8]) -> ErrorObject {
        Request::from_line(line).unwrap_err()
    }

    #[test]
    fn a_line_reads_as_the_request_it_spells() {
        let r = Request::from_line(br#"{"id":7,"method":"move","params":{"xy":[0.4,-0.1],"speed":1e-1}}"#).unwrap();
        assert_eq!((r.id, r.method.as_str()), (json!(7), "move"));
        assert_eq!(r.params, json!({"xy": [0.4, -0.1], "speed": 0.1}));
    }

    #[test]
    fn a_key_given_twice_is_refused_by_name_at_any_depth() {
        let e = refusal(br#"{"method":"status","method":"estop"}"#);
        assert_eq!(e.code, ErrorCode::InvalidRequest);
        assert!(e.message.contains("duplicate key `method`"), "{}", e.message);
        let e = refusal(br#"{"method":"move","params":{"xy":[0.4,0.1],"xy":[0.5,0.0]}}"#);
        assert!(e.code == ErrorCode::InvalidRequest && e.message.contains("`xy`"), "{e:?}");
        let e = refusal(br#"{"method":"path","params":{"points":[{"a":1,"a":2}]}}"#);
        assert!(e.message.contains("`a`"), "{e:?}");
        // The same key in two objects is no duplicate.
        assert!(Request::from_line(br#"{"method":"path","params":{"p":[{"a":1},{"a":2}]}}"#).is_ok());
    }

    #[test]
    fn a_line_that_is_not_utf8_or_not_json_is_a_parse_error() {
        let e = refusal(b"{\"method\":\"st\xffatus\"}");
        assert_eq!(e.code, ErrorCode::ParseError);
        assert!(e.message.contains("not UTF-8") && e.message.contains("offset 13"), "{}", e.message);
        let e = refusal(b"{\"method\":");
        assert!(e.code == ErrorCode::ParseError && e.message.contains("not JSON"), "{e:?}");
        let e = refusal(b"[1,2]");
        assert!(e.code == ErrorCode::InvalidRequest && e.message.contains("not a request"), "{e:?}");
    }

    #[test]
    fn an_answer_carries_either_its_result_or_its_error() {
        let ok = serde_json::to_value(Response::ok(json!(3), json!({}))).unwrap();
        assert_eq!(ok, json!({"id": 3, "result": {}}));
        let err = Response::err(Value::Null, ErrorObject::new(ErrorCode::WrongState, "moving"));
        assert_eq!(serde_json::to_value(err).unwrap(), json!({"id": null, "error": {"code": 2, "message": "moving"}}));
    }
}
