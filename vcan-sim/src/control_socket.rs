//! The fault-injection control socket: a Unix stream socket taking one JSON object per line,
//! tagged by `fault` (see [`Injection`]), and answering `{"ok":true}` or
//! `{"error":"…"}` per line. Example:
//!
//! ```text
//! {"fault":"drop_tpdo","node":1,"probability":0.01}
//! {"fault":"silence","node":2,"silenced":true}
//! {"fault":"drive_fault","node":1,"code":8977}
//! {"fault":"encoder_jump","node":2,"counts":1000}
//! {"fault":"payload","kg":2.0}
//! {"fault":"error_frame","error":"bus_off"}
//! ```
//!
//! and one query, `{"query":"drives"}`, answered with each drive's CiA 402 state, latched
//! fault code and applied torque: `{"ok":true,"time_s":…,"drives":[{"node":1,"state":"Fault",
//! "fault":33072,"torque_nm":0.0},…]}`.

use crate::runner::{ControlRequest, InjectionRequest};
use crate::sim::Injection;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Sender};

/// The listening socket; removes its file when dropped.
pub struct ControlSocket {
    path: PathBuf,
}

impl Drop for ControlSocket {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Binds `path` (replacing a stale socket file) and serves it on a background thread, sending
/// every well-formed request to `requests`.
pub fn serve(path: &Path, requests: Sender<InjectionRequest>) -> std::io::Result<ControlSocket> {
    if path.exists() {
        std::fs::remove_file(path)?;
    }
    let listener = UnixListener::bind(path)?;
    std::thread::Builder::new().name("control-socket".into()).spawn(move || {
        for stream in listener.incoming().flatten() {
            let requests = requests.clone();
            let _ =
                std::thread::Builder::new().name("control-client".into()).spawn(move || serve_client(stream, requests));
        }
    })?;
    Ok(ControlSocket { path: path.into() })
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Query {
    query: QueryKind,
}

#[derive(serde::Deserialize)]
#[serde(rename_all = "lowercase")]
enum QueryKind {
    Drives,
}

fn parse(line: &str) -> Result<ControlRequest, serde_json::Error> {
    if let Ok(Query { query: QueryKind::Drives }) = serde_json::from_str::<Query>(line) {
        return Ok(ControlRequest::Drives);
    }
    serde_json::from_str::<Injection>(line).map(ControlRequest::Inject)
}

fn serve_client(stream: UnixStream, requests: Sender<InjectionRequest>) {
    let Ok(mut writer) = stream.try_clone() else { return };
    for line in BufReader::new(stream).lines() {
        let Ok(line) = line else { return };
        if line.trim().is_empty() {
            continue;
        }
        let reply = match parse(&line) {
            Ok(request) => {
                let (tx, rx) = channel();
                if requests.send((request, tx)).is_err() {
                    return;
                }
                match rx.recv() {
                    Ok(Ok(answer)) => answer,
                    Ok(Err(e)) => serde_json::json!({ "error": e }),
                    Err(_) => return,
                }
            }
            Err(e) => serde_json::json!({ "error": format!("malformed request: {e}") }),
        };
        if writeln!(writer, "{reply}").is_err() {
            return;
        }
    }
}
