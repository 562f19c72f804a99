//! A blocking client of the control socket (scaractl and the demo use it).

use crate::protocol::{ErrorObject, Request, Response};
use scarad_config::Scenario;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;

/// A connection to the daemon.
pub struct Client {
    writer: UnixStream,
    reader: BufReader<UnixStream>,
    next_id: u64,
}

/// A request that failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The socket failed.
    #[error("control socket: {0}")]
    Io(#[from] std::io::Error),
    /// The daemon answered something that is not a response.
    #[error("the daemon sent a malformed response: {0}")]
    Malformed(String),
    /// The daemon refused the request.
    #[error("{}", .0.message)]
    Refused(ErrorObject),
}

impl Client {
    /// Connects to the socket at `path`.
    pub fn connect(path: &Path) -> std::io::Result<Client> {
        let stream = UnixStream::connect(path)?;
        Ok(Client { writer: stream.try_clone()?, reader: BufReader::new(stream), next_id: 1 })
    }

    /// Sends a request and waits for its response.
    pub fn call(&mut self, method: &str, params: Value) -> Result<Value, ClientError> {
        let id = self.next_id;
        self.next_id += 1;
        let request = Request { id: id.into(), method: method.into(), params };
        writeln!(self.writer, "{}", serde_json::to_string(&request).expect("requests serialise"))?;
        loop {
            let response = self.read()?;
            if response.id != id {
                continue;
            }
            return match (response.result, response.error) {
                (Some(result), None) => Ok(result),
                (None, Some(error)) => Err(ClientError::Refused(error)),
                _ => Err(ClientError::Malformed("neither result nor error".into())),
            };
        }
    }

    /// Reads the next response line (for `subscribe` streams).
    pub fn read(&mut self) -> Result<Response, ClientError> {
        let mut line = String::new();
        if self.reader.read_line(&mut line)? == 0 {
            return Err(ClientError::Io(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                "the daemon closed the connection",
            )));
        }
        serde_json::from_str(&line).map_err(|e| ClientError::Malformed(format!("{e}: {line}")))
    }

    /// Sends a raw line (tests of malformed input).
    pub fn send_raw(&mut self, line: &str) -> std::io::Result<()> {
        writeln!(self.writer, "{line}")
    }
}

/// The `path` method's params for a scenario's `[path]` and `[profile]` (`scaractl path` sends
/// the same).
pub fn path_params(scenario: &Scenario) -> Value {
    json!({
        "path": scenario.path,
        "speed_m_s": scenario.profile.speed_m_s,
        "accel_m_s2": scenario.profile.accel_m_s2,
    })
}
