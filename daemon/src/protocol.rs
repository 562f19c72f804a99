//! The control socket's wire format: one JSON object per line. A request is
//! `{"id": …, "method": "…", "params": {…}}`; the answer is `{"id": …, "result": …}` or
//! `{"id": …, "error": {"code": …, "message": "…"}}` with the request's id (null when the
//! line could not be read as a request). `subscribe` answers with a result line per update.
//!
//! Each method's params are a type here that implements [`Method`], which names the method
//! and the type of its reply. The daemon reads its requests into these types and writes its
//! replies from them; scaractl and the tests write and read the same types, so that renaming
//! a field or a state on one side does not compile on the other, and `daemon/tests/protocol.rs`
//! pins the JSON they make.

mod envelope;
mod error;
mod methods;
mod status;
mod telemetry;

pub use envelope::{Request, Response};
pub use error::{ErrorCode, ErrorObject};
pub use methods::{
    Disable, Done, EStop, Enable, GetStatus, Home, IdentifyParams, IdentifyPlan, JogParams, JogSpaceName, LineParams,
    MoveParams, PathParams, PlanIdentify, ProgramPlan, RecordAction, RecordParams, Recording, Reset, RunParams,
    SdoReadParams, SdoValue, SdoWriteParams, SetModeParams, Stop, SubscribeParams, TaughtZero, ZeroParams,
};
pub use status::{BusStatus, EncoderZero, LatencySummary, PathProgress, ProgramState, ProgramStatus, Status};
pub use telemetry::{ArmState, Fault, HomingError, StopCategory, Telemetry};

use serde::de::DeserializeOwned;
use serde::Serialize;

/// A method of the control socket, implemented by the type of its params: a request of it is
/// `{"method": NAME, "params": <the params>}`, and its result is a [`Method::Reply`].
pub trait Method: Serialize + DeserializeOwned {
    /// The request's `method`.
    const NAME: &'static str;
    /// The `result` of a request that succeeded.
    type Reply: Serialize + DeserializeOwned;
}
