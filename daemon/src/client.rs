//! A blocking client of the control socket (scaractl and the demo use it): typed requests of
//! the [`protocol`](crate::protocol)'s methods, and untyped ones for what has no type (the
//! tests of malformed requests).

use crate::protocol::{ErrorObject, Method, Request, Response};
use serde::{Deserialize, Serialize};
use serde_json::Value;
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

    /// Sends a request of method `M` and waits for its reply.
    pub fn request<M: Method>(&mut self, params: &M) -> Result<M::Reply, ClientError> {
        self.request_document(params).map(|(_, reply)| reply)
    }

    /// Sends a request of method `M` and waits for its reply: the result as the daemon wrote
    /// it, and read.
    pub fn request_document<M: Method>(&mut self, params: &M) -> Result<(Value, M::Reply), ClientError> {
        let result = self.call(M::NAME, params)?;
        read_reply::<M>(result)
    }

    /// The next reply of a stream of method `M` (`subscribe`), as written and read.
    pub fn next_document<M: Method>(&mut self) -> Result<(Value, M::Reply), ClientError> {
        let result = outcome(self.read()?)?;
        read_reply::<M>(result)
    }

    /// Sends a request of any method with any params and waits for its result.
    pub fn call(&mut self, method: &str, params: impl Serialize) -> Result<Value, ClientError> {
        let id = self.next_id;
        self.next_id += 1;
        let params = serde_json::to_value(params).expect("params serialise");
        let request = Request { id: id.into(), method: method.into(), params };
        writeln!(self.writer, "{}", serde_json::to_string(&request).expect("requests serialise"))?;
        loop {
            let response = self.read()?;
            if response.id == id {
                return outcome(response);
            }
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

/// A response's result, or its error.
fn outcome(response: Response) -> Result<Value, ClientError> {
    match (response.result, response.error) {
        (Some(result), None) => Ok(result),
        (None, Some(error)) => Err(ClientError::Refused(error)),
        _ => Err(ClientError::Malformed("neither result nor error".into())),
    }
}

/// A result read as method `M`'s reply, kept as written too.
fn read_reply<M: Method>(result: Value) -> Result<(Value, M::Reply), ClientError> {
    match M::Reply::deserialize(&result) {
        Ok(reply) => Ok((result, reply)),
        Err(e) => Err(ClientError::Malformed(format!("not a `{}` reply: {e}: {result}", M::NAME))),
    }
}
