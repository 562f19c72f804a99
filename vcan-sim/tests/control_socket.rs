//! The fault-injection control socket: JSON lines in, one reply per line, malformed input
//! answered with an error and nothing changed.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::time::Instant;
use vcan_sim::control_socket;
use vcan_sim::sim::Sim;
use vcan_sim::sim_config::SimConfig;

#[test]
fn injections_over_the_socket_reach_the_sim() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sim.sock");
    let (requests, injections) = std::sync::mpsc::channel();
    let socket = control_socket::serve(&path, requests).unwrap();
    let applier = std::thread::spawn(move || {
        let mut out = Vec::new();
        let mut sim = Sim::new(&SimConfig::default(), vcan_sim::sim::TimeMode::Lockstep, Instant::now(), &mut out);
        for _ in 0..3 {
            let (request, reply): (vcan_sim::runner::ControlRequest, _) = injections.recv().unwrap();
            let vcan_sim::runner::ControlRequest::Inject(injection) = request else { panic!("{request:?}") };
            let _ = reply.send(sim.inject(&injection, &mut out).map(|()| serde_json::json!({ "ok": true })));
        }
        sim.plant().model().payload_kg
    });
    let stream = UnixStream::connect(&path).unwrap();
    let mut writer = stream.try_clone().unwrap();
    let mut lines = BufReader::new(stream).lines();
    let mut ask = |line: &str| -> serde_json::Value {
        writeln!(writer, "{line}").unwrap();
        serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap()
    };
    assert_eq!(ask(r#"{"fault":"payload","kg":1.5}"#), serde_json::json!({"ok": true}));
    let reply = ask(r#"{"fault":"drop_tpdo","node":9,"probability":0.1}"#);
    assert!(reply["error"].as_str().unwrap().contains("node id 9"), "{reply}");
    let reply = ask(r#"{"fault":"payload","kilograms":1}"#);
    assert!(reply["error"].as_str().unwrap().contains("malformed"), "{reply}");
    let reply = ask("not json");
    assert!(reply["error"].as_str().unwrap().contains("malformed"), "{reply}");
    assert_eq!(ask(r#"{"fault":"silence","node":2,"silenced":true}"#), serde_json::json!({"ok": true}));
    assert_eq!(applier.join().unwrap(), 1.5);
    drop(socket);
    assert!(!path.exists(), "the socket file is removed");
}

#[test]
fn the_drive_emulator_needs_an_interface_and_says_so() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vcan-sim")).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--iface"));
    let out =
        std::process::Command::new(env!("CARGO_BIN_EXE_vcan-sim")).args(["--iface", "nosuchcan7"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nosuchcan7"), "{err}");
}
