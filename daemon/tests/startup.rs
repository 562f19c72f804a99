//! Start-up failures of the daemon in-process on the embedded simulated arm: each returns an
//! error naming its cause, before the drives are brought up.
#![cfg(feature = "sim")]

use scarad::config::Config;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;

/// Runs the daemon with the simulated-arm configuration `edit` makes (its files in `dir`) and
/// returns its error, failing if it takes more than 5 s or starts.
fn start_fails(dir: &Path, edit: impl FnOnce(&mut Config)) -> String {
    let mut config = common::lockstep_sim_config();
    config.socket.path = dir.join("scarad.sock");
    config.recording.directory = dir.into();
    config.bus.sim_control_socket = Some(dir.join("sim.sock"));
    edit(&mut config);
    // Set by nobody: a daemon that started would run on.
    let stop = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    let daemon = std::thread::spawn(move || scarad::daemon::run(config, stop));
    while !daemon.is_finished() {
        assert!(started.elapsed() < Duration::from_secs(5), "the daemon did not fail within 5 s");
        std::thread::sleep(Duration::from_millis(10));
    }
    format!("{:#}", daemon.join().unwrap().expect_err("the daemon started"))
}

#[test]
fn a_socket_in_a_missing_directory_fails_the_start_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("missing/scarad.sock");
    let e = start_fails(dir.path(), |c| c.socket.path = socket.clone());
    assert!(e.contains(&socket.display().to_string()) && e.contains("socket.path"), "{e}");
}

#[test]
fn a_recording_directory_writable_by_all_fails_the_start_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let recordings = dir.path().join("recordings");
    std::fs::create_dir(&recordings).unwrap();
    std::fs::set_permissions(&recordings, std::fs::Permissions::from_mode(0o777)).unwrap();
    let e = start_fails(dir.path(), |c| c.recording.directory = recordings.clone());
    assert!(e.contains("recording.directory") && e.contains("mode 0777"), "{e}");
    assert!(!dir.path().join("scarad.sock").exists(), "no socket is left behind");
}

#[test]
fn a_file_at_the_socket_path_is_not_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("scarad.sock");
    std::fs::write(&file, "not a socket").unwrap();
    let e = start_fails(dir.path(), |_| {});
    assert!(e.contains("is not a socket") && e.contains("socket.path"), "{e}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "not a socket");
}

#[test]
fn a_second_daemon_on_the_same_socket_fails_its_start() {
    let first = common::Daemon::start();
    let e = start_fails(first._dir.path(), |c| c.bus.sim_control_socket = Some(first._dir.path().join("sim2.sock")));
    assert!(e.contains("a daemon is serving there already"), "{e}");
    let mut c = first.client();
    common::telemetry(&mut c);
}
