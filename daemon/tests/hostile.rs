//! Hostile clients of the control socket, against the daemon in-process on the embedded
//! simulated arm: while each attack goes on the control thread keeps cycling, the process's
//! memory stays put, and a new client's `estop` is answered at once.
#![cfg(feature = "sim")]

use scarad::client::{Client, ClientError};
use scarad::protocol::{ArmState, EStop, ErrorCode, ErrorObject, GetStatus, RecordParams, Request, Response};
use scarad::server::{ESTOP_WINDOW, ESTOP_WINDOWS, MAX_CONNECTIONS};
use std::io::{BufRead, BufReader, ErrorKind, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

mod common;
use common::*;

/// The tests measure the whole process (its memory, its file descriptors): one at a time.
static ALONE: Mutex<()> = Mutex::new(());

fn alone() -> std::sync::MutexGuard<'static, ()> {
    ALONE.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Resident memory of this process, the daemon's (bytes).
fn rss_bytes() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
}

fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").unwrap().count()
}

/// How long a new client's `estop` takes to be answered.
fn estop_answer(socket: &Path) -> Duration {
    let started = Instant::now();
    Client::connect(socket).unwrap().request(&EStop {}).unwrap();
    started.elapsed()
}

fn refused<T: std::fmt::Debug>(r: Result<T, ClientError>) -> ErrorObject {
    match r {
        Err(ClientError::Refused(e)) => e,
        other => panic!("expected a refusal, got {other:?}"),
    }
}

/// Runs `attack` on `threads` threads (each until told to stop) and checks that meanwhile the
/// control thread keeps cycling (seen through `c`), the memory grows by less than 5 MB and a
/// new client's `estop` is answered within 50 ms. The arm is Holding before, and still
/// Holding before that `estop`.
fn withstands(daemon: &Daemon, c: &mut Client, threads: usize, attack: impl Fn(&Path, &AtomicBool) + Sync) {
    enable(c);
    let stop = AtomicBool::new(false);
    let start = std::sync::Barrier::new(threads + 1);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                start.wait();
                attack(&daemon.socket, &stop);
            });
        }
        // The threads are there (their stacks locked with the daemon's memory) before the baseline.
        std::thread::sleep(Duration::from_millis(100));
        let rss_before = rss_bytes();
        start.wait();
        std::thread::sleep(Duration::from_millis(500));
        let cycle = telemetry(c).cycle;
        std::thread::sleep(Duration::from_millis(200));
        let cycles = telemetry(c).cycle - cycle;
        assert_eq!(state(c), ArmState::Holding, "the attack changed the arm's state");
        let estop = estop_answer(&daemon.socket);
        let rss_growth = rss_bytes().saturating_sub(rss_before);
        stop.store(true, Ordering::Relaxed);
        eprintln!("under attack: {cycles} cycles in 200 ms, resident memory +{rss_growth} bytes, e-stop answered in {estop:?}");
        assert!(cycles > 20, "the control thread ran {cycles} cycles in 200 ms");
        assert!(rss_growth < 5_000_000, "the resident memory grew by {rss_growth} bytes");
        assert!(estop < Duration::from_millis(50), "the e-stop took {estop:?}");
    });
}

/// Sends `bytes` as one line with no newline, in 64 KiB pieces, until the daemon closes the
/// connection; what was sent and the answer.
fn stream_line(socket: &Path, bytes: usize) -> (usize, Option<Response>) {
    static PIECE: [u8; 64 * 1024] = [b' '; 64 * 1024];
    let mut stream = UnixStream::connect(socket).unwrap();
    let mut sent = 0;
    while sent < bytes {
        match stream.write(&PIECE[..PIECE.len().min(bytes - sent)]) {
            Ok(n) => sent += n,
            Err(_) => break,
        }
    }
    let mut answer = String::new();
    let _ = BufReader::new(stream).read_line(&mut answer);
    (sent, serde_json::from_str(&answer).ok())
}

#[test]
fn a_100_mb_line_is_cut_off_at_the_bound() {
    let _alone = alone();
    let daemon = Daemon::start();
    let cut_at = Mutex::new(Vec::new());
    withstands(&daemon, &mut daemon.client(), 2, |socket, stop| {
        while !stop.load(Ordering::Relaxed) {
            cut_at.lock().unwrap().push(stream_line(socket, 100_000_000));
        }
    });
    let cut_at = cut_at.into_inner().unwrap();
    assert!(!cut_at.is_empty());
    for (sent, answer) in &cut_at {
        // The bound, and what the socket buffers take before the daemon reads (about 200 KiB each way).
        assert!(*sent < 2_000_000, "{sent} bytes went in before the daemon closed the connection");
        let error = answer.as_ref().and_then(|a| a.error.clone()).expect("an answer");
        assert_eq!(error.code, ErrorCode::InvalidRequest);
        assert!(error.message.contains(&Request::MAX_LINE_BYTES.to_string()), "{}", error.message);
    }
    eprintln!(
        "{} connections cut off, the most sent {} bytes",
        cut_at.len(),
        cut_at.iter().map(|c| c.0).max().unwrap()
    );
    // A line of the bound itself is read (and is not JSON); one byte more is not.
    for (bytes, code) in
        [(Request::MAX_LINE_BYTES, ErrorCode::ParseError), (Request::MAX_LINE_BYTES + 1, ErrorCode::InvalidRequest)]
    {
        let mut line = vec![b'x'; bytes];
        line.push(b'\n');
        let mut stream = connect_raw(&daemon.socket);
        stream.get_mut().write_all(&line).unwrap();
        let mut answer = String::new();
        stream.read_line(&mut answer).unwrap();
        let answer: Response = serde_json::from_str(&answer).unwrap();
        assert_eq!(answer.error.map(|e| e.code), Some(code), "a line of {bytes} bytes");
    }
}

#[test]
fn connections_beyond_the_bound_get_an_estop_window_and_are_closed() {
    let _alone = alone();
    raise_fd_limit(4096);
    let daemon = Daemon::start();
    let mut c = daemon.client();
    let fds_before = open_fds();
    let idle = Mutex::new(Vec::new());
    withstands(&daemon, &mut c, 1, |socket, _| {
        for _ in 0..1100 {
            idle.lock().unwrap().push(UnixStream::connect(socket).unwrap());
        }
    });
    let idle = idle.into_inner().unwrap();
    // Over the bound a connection may only `estop`.
    let e = refused(Client::connect(&daemon.socket).unwrap().request(&GetStatus {}));
    assert!(e.code == ErrorCode::WrongState && e.message.contains("serves 32 connections"), "{}", e.message);
    // After their window the daemon has closed all but the served ones (`c` is one more).
    std::thread::sleep(ESTOP_WINDOW + Duration::from_millis(300));
    let open = idle.iter().filter(|s| still_open(s)).count();
    assert_eq!(open, MAX_CONNECTIONS - 1, "of 1100");
    // This process holds both ends: the 1100 clients' and the daemon's of the served ones.
    let fds = open_fds() - fds_before;
    assert!(fds <= 1100 + MAX_CONNECTIONS + ESTOP_WINDOWS, "{fds} more file descriptors open");
    eprintln!("{open} of 1100 idle connections served, {fds} more descriptors, windows at most {ESTOP_WINDOWS}");
}

/// Whether the daemon still holds the other end (it wrote nothing and did not close it).
fn still_open(stream: &UnixStream) -> bool {
    stream.set_nonblocking(true).unwrap();
    let mut byte = [0; 1];
    matches!((&*stream).read(&mut byte), Err(e) if e.kind() == ErrorKind::WouldBlock)
}

fn raise_fd_limit(want: u64) {
    let mut limit = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit and setrlimit with a valid rlimit pointer.
    unsafe {
        assert_eq!(libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit), 0);
        if limit.rlim_cur < want {
            limit.rlim_cur = want.min(limit.rlim_max);
            assert_eq!(libc::setrlimit(libc::RLIMIT_NOFILE, &limit), 0);
        }
    }
    assert!(limit.rlim_cur >= 2400, "RLIMIT_NOFILE's hard limit {} is too low for the test", limit.rlim_max);
}

/// A line, sent raw, and its answer.
fn exchange(stream: &mut BufReader<UnixStream>, line: &[u8]) -> Response {
    stream.get_mut().write_all(line).unwrap();
    stream.get_mut().write_all(b"\n").unwrap();
    let mut answer = String::new();
    stream.read_line(&mut answer).unwrap();
    serde_json::from_str(&answer).unwrap()
}

fn connect_raw(socket: &Path) -> BufReader<UnixStream> {
    BufReader::new(UnixStream::connect(socket).unwrap())
}

#[test]
fn lines_that_are_not_utf8_are_answered_and_the_connection_goes_on() {
    let _alone = alone();
    let daemon = Daemon::start();
    let answered = std::sync::atomic::AtomicU64::new(0);
    withstands(&daemon, &mut daemon.client(), 2, |socket, stop| {
        let mut stream = connect_raw(socket);
        while !stop.load(Ordering::Relaxed) {
            let error = exchange(&mut stream, b"{\"id\":1,\"method\":\"st\xff\xfeatus\"}").error.unwrap();
            assert_eq!(error.code, ErrorCode::ParseError);
            assert!(error.message.contains("not UTF-8"), "{}", error.message);
            // The same connection answers the next request.
            assert!(exchange(&mut stream, br#"{"id":2,"method":"status"}"#).result.is_some());
            answered.fetch_add(1, Ordering::Relaxed);
        }
    });
    assert!(answered.into_inner() > 10);
}

#[test]
fn a_key_given_twice_runs_nothing() {
    let _alone = alone();
    let daemon = Daemon::start();
    let answered = std::sync::atomic::AtomicU64::new(0);
    withstands(&daemon, &mut daemon.client(), 2, |socket, stop| {
        let mut stream = connect_raw(socket);
        while !stop.load(Ordering::Relaxed) {
            for (line, key) in [
                (&br#"{"id":1,"method":"status","method":"estop"}"#[..], "`method`"),
                (br#"{"id":1,"method":"estop","params":{"a":1,"a":1}}"#, "`a`"),
                (br#"{"id":1,"id":2,"method":"estop"}"#, "`id`"),
            ] {
                let error = exchange(&mut stream, line).error.unwrap();
                assert_eq!(error.code, ErrorCode::InvalidRequest);
                assert!(error.message.contains(&format!("duplicate key {key}")), "{}", error.message);
            }
            answered.fetch_add(1, Ordering::Relaxed);
        }
    });
    // `withstands` found the arm still Holding before its own `estop`.
    assert!(answered.into_inner() > 10);
}

#[test]
fn a_recording_never_replaces_a_file_nor_follows_a_link() {
    let _alone = alone();
    let daemon = Daemon::start();
    let dir = daemon._dir.path();
    let mut c = daemon.client();
    let start = |name: &str| RecordParams::start(Some(name.into()));
    let stop = RecordParams::stop();
    c.request(&start("run.csv")).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let rows = c.request(&stop).unwrap().rows.unwrap();
    let written = std::fs::read(dir.join("run.csv")).unwrap();
    assert_eq!(String::from_utf8_lossy(&written).lines().count() as u64, rows + 1);

    let e = refused(c.request(&start("run.csv")));
    assert!(e.code == ErrorCode::Rejected && e.message.contains("run.csv exists"), "{}", e.message);
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(std::fs::read(dir.join("run.csv")).unwrap(), written, "the file changed");

    let target = dir.join("elsewhere.txt");
    std::fs::write(&target, "precious").unwrap();
    std::os::unix::fs::symlink(&target, dir.join("link.csv")).unwrap();
    let e = refused(c.request(&start("link.csv")));
    assert!(e.code == ErrorCode::Rejected && e.message.contains("link.csv exists"), "{}", e.message);
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "precious");

    for name in ["../up.csv", "sub/run.csv", "..", "", "a.svg", "run.csv.txt", ".csv"] {
        let e = refused(c.request(&start(name)));
        assert!(
            e.code == ErrorCode::InvalidParams && e.message.contains("not a plain .csv file name"),
            "{name}: {e:?}"
        );
    }
    for (duration_s, decimate) in
        [(Some(0.0), None), (Some(-1.0), None), (Some(1e9), None), (None, Some(0)), (None, Some(10_001))]
    {
        let e = refused(c.request(&RecordParams { duration_s, decimate, ..start("other.csv") }));
        assert_eq!(e.code, ErrorCode::InvalidParams, "{duration_s:?} {decimate:?}: {e:?}");
    }
    assert!(!dir.join("other.csv").exists(), "a refused recording creates no file");
    assert!(c.request(&GetStatus {}).unwrap().recording.is_none(), "nothing is recording");
}
