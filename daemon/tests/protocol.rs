//! The control socket's wire format, without a daemon: every method's params and reply go to
//! JSON and back unchanged, and their JSON is pinned here, so that renaming a field, a state,
//! a method or an error code fails a test (the vcan suite and users' scripts read this JSON);
//! the params are as strict as the daemon has always been; and the client writes and reads
//! the lines as pinned.

use scarad::client::{Client, ClientError};
use scarad::config::SdoType;
use scarad::identify::{IdentifyReport, RawSamples, ResponsePoint};
use scarad::protocol::{
    ArmState, BusStatus, Disable, Done, EStop, Enable, EncoderZero, ErrorCode, ErrorObject, Fault, GetStatus, Home,
    IdentifyParams, JogParams, JogSpaceName, LatencySummary, LineParams, Method, MoveParams, PathParams, PathProgress,
    ProgramPlan, ProgramState, ProgramStatus, RecordParams, Recording, Request, Reset, Response, RunParams,
    SdoReadParams, SdoValue, SdoWriteParams, SetModeParams, Status, Stop, StopCategory, SubscribeParams, TaughtZero,
    Telemetry, ZeroParams,
};
use scarad_control::identify::JointFit;
use scarad_control::{Cartesian, Elbow, Mode, MotionKind, PathSpec};
use scarad_drivers::cia402::DriveState;
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixListener;

/// `value` as JSON, asserting that it reads back into its type and writes the same JSON again.
fn round_trip<T: Serialize + DeserializeOwned>(value: &T) -> Value {
    let json = serde_json::to_value(value).expect("serialises");
    let back: T = serde_json::from_value(json.clone()).unwrap_or_else(|e| panic!("{json} does not read back: {e}"));
    assert_eq!(serde_json::to_value(&back).expect("serialises"), json, "changed on the way back");
    json
}

/// Method `M` is called `name`, and its params and reply round-trip to the JSON given.
fn method<M: Method>(name: &str, params: M, params_json: Value, reply: M::Reply, reply_json: Value) {
    assert_eq!(M::NAME, name);
    assert_eq!(round_trip(&params), params_json, "{name}'s params");
    assert_eq!(round_trip(&reply), reply_json, "{name}'s reply");
}

fn latency(samples: u64) -> LatencySummary {
    LatencySummary { samples, min_us: 1.5, mean_us: 3.25, p50_us: 3.0, p99_us: 8.0, p999_us: 12.0, max_us: 20.5 }
}

fn latency_json(samples: u64) -> Value {
    json!({ "samples": samples, "min_us": 1.5, "mean_us": 3.25, "p50_us": 3.0, "p99_us": 8.0, "p999_us": 12.0,
            "max_us": 20.5 })
}

/// A status with every field set, and its JSON.
fn status() -> (Status, Value) {
    let telemetry = Telemetry {
        cycle: 1200,
        t_s: 1.2,
        state: ArmState::Fault,
        fault: Some(Fault::MissingTpdo { node: 2, cycles: 3 }),
        stop_category: Some(StopCategory::Zero),
        mode: Mode::PdDob,
        motion: MotionKind::Joint,
        q_rad: [0.5, 1.5],
        q_est_rad: [0.5, 1.5],
        qd_rad_s: [0.25, -0.25],
        holding: [false, true],
        torque_nm: [0.0, 0.0],
        disturbance_nm: [1.25, -0.5],
        setpoint_rad: [0.5, 1.25],
        reference_m: [0.4, 0.3],
        modified_m: [0.375, 0.3],
        modified_speed_m_s: 0.75,
        reference_speed_m_s: 1.0,
        modified_accel_m_s2: [2.5, -2.5],
        tip_m: [0.45, 0.3],
        alpha: 0.5,
        saturated: true,
        at_limit: [false, true],
        guard_stop: false,
        drive_state: [Some(DriveState::OperationEnabled), None],
        position_counts: [Some(-123_456), None],
        drive_velocity_rad_s: [Some(0.125), None],
        homed: [None, Some(false)],
        missing: [false, true],
        brake_engaged: [Some(true), None],
        latency_us: 4.5,
        compute_us: 120.25,
        tpdo_wait_us: 100.0,
        bus_bits: 618_000,
        overrun: false,
        telemetry_drops: 2,
        identified_tip_mass_kg: Some(2.0),
        identified_coupling_kgm2: None,
    };
    let status = Status {
        telemetry: Some(telemetry),
        fault_text: Some("drive 2: TPDO missing for 3 cycles".into()),
        overruns: 1,
        latency: Some(latency(1200)),
        compute: Some(latency(1200)),
        work: None,
        bus: BusStatus {
            bitrate_bit_s: 1_000_000,
            expected_bits_per_cycle: 516.95,
            expected_load_percent: 51.695,
            measured_bits_per_cycle: Some(515.0),
            measured_load_percent: None,
            max_cycle_rate_hz: 1934.5,
        },
        recording: Some("/tmp/run.csv".into()),
        zero: [
            EncoderZero { offset_counts: 1000, taught: true, next_start_offset_counts: Some(-7) },
            EncoderZero::default(),
        ],
        path: Some(PathProgress { length_m: 0.5, along_m: 0.25, deviation_m: 1e-4, max_deviation_m: 2.5e-4 }),
        program: Some(ProgramStatus {
            name: "square.ngc".into(),
            step: 2,
            steps: 3,
            line: 7,
            state: ProgramState::Failed,
            message: Some("ended at line 7: the arm is fault".into()),
            max_deviation_m: 2.5e-4,
        }),
    };
    let json = json!({
        "telemetry": {
            "cycle": 1200,
            "t_s": 1.2,
            "state": "fault",
            "fault": { "kind": "missing-tpdo", "node": 2, "cycles": 3 },
            "stop_category": "0",
            "mode": "pd-dob",
            "motion": "joint move",
            "q_rad": [0.5, 1.5],
            "q_est_rad": [0.5, 1.5],
            "qd_rad_s": [0.25, -0.25],
            "holding": [false, true],
            "torque_nm": [0.0, 0.0],
            "disturbance_nm": [1.25, -0.5],
            "setpoint_rad": [0.5, 1.25],
            "reference_m": [0.4, 0.3],
            "modified_m": [0.375, 0.3],
            "modified_speed_m_s": 0.75,
            "reference_speed_m_s": 1.0,
            "modified_accel_m_s2": [2.5, -2.5],
            "tip_m": [0.45, 0.3],
            "alpha": 0.5,
            "saturated": true,
            "at_limit": [false, true],
            "guard_stop": false,
            "drive_state": ["operation-enabled", null],
            "position_counts": [-123_456, null],
            "drive_velocity_rad_s": [0.125, null],
            "homed": [null, false],
            "missing": [false, true],
            "brake_engaged": [true, null],
            "latency_us": 4.5,
            "compute_us": 120.25,
            "tpdo_wait_us": 100.0,
            "bus_bits": 618_000,
            "overrun": false,
            "telemetry_drops": 2,
            "identified_tip_mass_kg": 2.0,
            "identified_coupling_kgm2": null,
        },
        "fault_text": "drive 2: TPDO missing for 3 cycles",
        "overruns": 1,
        "latency": latency_json(1200),
        "compute": latency_json(1200),
        "work": null,
        "bus": {
            "bitrate_bit_s": 1_000_000,
            "expected_bits_per_cycle": 516.95,
            "expected_load_percent": 51.695,
            "measured_bits_per_cycle": 515.0,
            "measured_load_percent": null,
            "max_cycle_rate_hz": 1934.5,
        },
        "recording": "/tmp/run.csv",
        "zero": [
            { "offset_counts": 1000, "taught": true, "next_start_offset_counts": -7 },
            { "offset_counts": 0, "taught": false },
        ],
        "path": { "length_m": 0.5, "along_m": 0.25, "deviation_m": 1e-4, "max_deviation_m": 2.5e-4 },
        "program": {
            "name": "square.ngc", "step": 2, "steps": 3, "line": 7, "state": "failed",
            "message": "ended at line 7: the arm is fault", "max_deviation_m": 2.5e-4,
        },
    });
    (status, json)
}

/// An identification report with one line and one sample, and its JSON.
fn identify_report() -> (IdentifyReport, Value) {
    let report = IdentifyReport {
        joint: 2,
        band_hz: [2.0, 40.0],
        duration_s: 10.5,
        period_s: 0.5,
        peak_torque_nm: 7.5,
        excursion_rad: 0.0625,
        configured_inertia_kgm2: Some(0.1),
        fit: JointFit {
            inertia_kgm2: 0.102,
            damping_nms_per_rad: 0.25,
            coulomb_nm: 1.75,
            relative_error: 0.03125,
            band_used_hz: [2.0, 38.0],
            lines: 19,
            coherence_min: 0.875,
            coherence_mean: 0.9375,
            used: Vec::new(),
        },
        response: vec![ResponsePoint {
            frequency_hz: 2.0,
            magnitude_db: 13.5,
            phase_deg: -88.5,
            coherence: 0.99,
            linear_magnitude_db: 13.75,
            linear_phase_deg: -89.0,
            model_magnitude_db: 13.8,
            model_phase_deg: -89.25,
            used: true,
        }],
        samples: RawSamples { t_s: vec![0.001], torque_nm: vec![0.5], q_rad: vec![1.5], velocity_rad_s: vec![-0.125] },
    };
    let json = json!({
        "joint": 2,
        "band_hz": [2.0, 40.0],
        "duration_s": 10.5,
        "period_s": 0.5,
        "peak_torque_nm": 7.5,
        "excursion_rad": 0.0625,
        "configured_inertia_kgm2": 0.1,
        "fit": {
            "inertia_kgm2": 0.102,
            "damping_nms_per_rad": 0.25,
            "coulomb_nm": 1.75,
            "relative_error": 0.03125,
            "band_used_hz": [2.0, 38.0],
            "lines": 19,
            "coherence_min": 0.875,
            "coherence_mean": 0.9375,
        },
        "response": [{
            "frequency_hz": 2.0,
            "magnitude_db": 13.5,
            "phase_deg": -88.5,
            "coherence": 0.99,
            "linear_magnitude_db": 13.75,
            "linear_phase_deg": -89.0,
            "model_magnitude_db": 13.8,
            "model_phase_deg": -89.25,
            "used": true,
        }],
        "samples": { "t_s": [0.001], "torque_nm": [0.5], "q_rad": [1.5], "velocity_rad_s": [-0.125] },
    });
    (report, json)
}

fn paper_line() -> PathParams {
    let path = PathSpec::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8, Elbow::Up);
    PathParams { path, speed_m_s: 2.0, accel_m_s2: 82.0 }
}

#[test]
fn every_method_round_trips_with_its_json() {
    let (status, status_json) = status();
    let (report, report_json) = identify_report();
    method("status", GetStatus {}, json!({}), status.clone(), status_json.clone());
    method("enable", Enable {}, json!({}), Done {}, json!({}));
    method("disable", Disable {}, json!({}), Done {}, json!({}));
    method("stop", Stop {}, json!({}), Done {}, json!({}));
    method("estop", EStop {}, json!({}), Done {}, json!({}));
    method("reset", Reset {}, json!({}), Done {}, json!({}));
    method("set_mode", SetModeParams { mode: Mode::PdDob }, json!({ "mode": "pd-dob" }), Done {}, json!({}));
    let to_xy = MoveParams { xy: Some([0.45, 0.3]), ..MoveParams::default() };
    method("move", to_xy, json!({ "xy": [0.45, 0.3] }), Done {}, json!({}));
    let to_joints = MoveParams { joint: Some([0.5, 1.5]), speed_scale: Some(0.5), ..MoveParams::default() };
    method("move", to_joints, json!({ "joint": [0.5, 1.5], "speed_scale": 0.5 }), Done {}, json!({}));
    let to_degrees = MoveParams { joint_deg: Some([0.0, 90.0]), ..MoveParams::default() };
    method("move", to_degrees, json!({ "joint_deg": [0.0, 90.0] }), Done {}, json!({}));
    let line = LineParams { to: [0.5, 0.1], speed_m_s: Some(0.5), accel_m_s2: None };
    method("line", line, json!({ "to": [0.5, 0.1], "speed_m_s": 0.5 }), Done {}, json!({}));
    let path_json = json!({
        "path": { "kind": "line", "elbow": "up", "start_m": [0.4, 0.4], "direction": [18.0, -80.0], "length_m": 0.8 },
        "speed_m_s": 2.0,
        "accel_m_s2": 82.0,
    });
    method("path", paper_line(), path_json, Done {}, json!({}));
    let jog = JogParams {
        space: JogSpaceName::Cartesian,
        velocity: Some([0.02, 0.0]),
        lease_ms: Some(300),
        increment: None,
        recover: None,
    };
    method("jog", jog, json!({ "space": "cartesian", "velocity": [0.02, 0.0], "lease_ms": 300 }), Done {}, json!({}));
    let recover = JogParams { velocity: Some([-0.1, 0.0]), space: JogSpaceName::Joint, recover: Some(true), ..jog };
    let recover_json = json!({ "space": "joint", "velocity": [-0.1, 0.0], "lease_ms": 300, "recover": true });
    method("jog", recover, recover_json, Done {}, json!({}));
    let step = JogParams {
        space: JogSpaceName::Joint,
        velocity: None,
        lease_ms: None,
        increment: Some([0.0, -0.1]),
        recover: None,
    };
    method("jog", step, json!({ "space": "joint", "increment": [0.0, -0.1] }), Done {}, json!({}));
    let identify =
        IdentifyParams { joint: 2, amplitude_nm: Some(6.0), band_hz: Some([2.0, 40.0]), duration_s: Some(5.0) };
    let identify_json = json!({ "joint": 2, "amplitude_nm": 6.0, "band_hz": [2.0, 40.0], "duration_s": 5.0 });
    method("identify", identify, identify_json, report, report_json);
    let start = RecordParams::start(Some("run.csv".into()));
    let started = Recording { file: "/tmp/run.csv".into(), rows: None };
    method(
        "record",
        start,
        json!({ "action": "start", "name": "run.csv" }),
        started,
        json!({ "file": "/tmp/run.csv" }),
    );
    let stop = RecordParams::stop();
    let stopped = Recording { file: "/tmp/run.csv".into(), rows: Some(1200) };
    method("record", stop, json!({ "action": "stop" }), stopped, json!({ "file": "/tmp/run.csv", "rows": 1200 }));
    method("home", Home {}, json!({}), Done {}, json!({}));
    let run = RunParams {
        name: "square.ngc".into(),
        program: "G1 X400 F3000\nM2\n".into(),
        rapid_speed_m_s: None,
        accel_m_s2: Some(2.0),
        check_only: true,
    };
    let run_json =
        json!({ "name": "square.ngc", "program": "G1 X400 F3000\nM2\n", "accel_m_s2": 2.0, "check_only": true });
    let plan = ProgramPlan { steps: 3, motions: 2, length_m: 0.6, dwell_s: 0.5 };
    let plan_json = json!({ "steps": 3, "motions": 2, "length_m": 0.6, "dwell_s": 0.5 });
    method("run", run, run_json, plan, plan_json);
    let taught = TaughtZero {
        joint: 2,
        raw_counts: 52_000,
        offset_counts: 61_000,
        offset_counts_now: 0,
        file: "/var/lib/scarad/zero.toml".into(),
    };
    let taught_json = json!({ "joint": 2, "raw_counts": 52_000, "offset_counts": 61_000, "offset_counts_now": 0,
                              "file": "/var/lib/scarad/zero.toml" });
    method("zero", ZeroParams { joint: 2, at_deg: -3.0 }, json!({ "joint": 2, "at_deg": -3.0 }), taught, taught_json);
    let read = SdoReadParams { node: 1, index: 0x1018, sub: 1 };
    let value = SdoValue {
        node: 1,
        index: 0x1018,
        sub: 1,
        data_type: Some("Unsigned(32)".into()),
        bytes: "d2040000".into(),
        value: Some(1234),
        text: None,
    };
    let value_json = json!({ "node": 1, "index": 4120, "sub": 1, "type": "Unsigned(32)", "bytes": "d2040000",
                             "value": 1234 });
    method("sdo_read", read, json!({ "node": 1, "index": 4120, "sub": 1 }), value, value_json);
    let write = SdoWriteParams { node: 2, index: 0x2010, sub: 3, value: -5, data_type: Some(SdoType::I16) };
    let write_json = json!({ "node": 2, "index": 8208, "sub": 3, "value": -5, "type": "i16" });
    method("sdo_write", write, write_json, Done {}, json!({}));
    method("subscribe", SubscribeParams { rate_hz: 50.0 }, json!({ "rate_hz": 50.0 }), status, status_json);
}

#[test]
fn arm_states_are_named_on_the_wire_as_by_name_and_display() {
    use ArmState::*;
    for (state, name) in [
        (Disabled, "disabled"),
        (Enabling, "enabling"),
        (Holding, "holding"),
        (Moving, "moving"),
        (Jogging, "jogging"),
        (Stopping, "stopping"),
        (Disabling, "disabling"),
        (Homing, "homing"),
        (Fault, "fault"),
        (EStop, "e-stop"),
    ] {
        assert_eq!(round_trip(&state), json!(name));
        assert_eq!((state.name(), state.to_string()), (name, name.to_string()));
    }
    assert!(serde_json::from_value::<ArmState>(json!("estop")).is_err(), "only the wire names are states");
}

#[test]
fn error_codes_are_the_json_rpc_numbers_and_the_daemons_own() {
    let numbers = [
        (ErrorCode::ParseError, -32700),
        (ErrorCode::InvalidRequest, -32600),
        (ErrorCode::MethodNotFound, -32601),
        (ErrorCode::InvalidParams, -32602),
        (ErrorCode::Rejected, 1),
        (ErrorCode::WrongState, 2),
        (ErrorCode::Timeout, 3),
        (ErrorCode::Internal, 4),
    ];
    assert_eq!(numbers.map(|(code, _)| code), ErrorCode::ALL, "every code is pinned");
    for (code, number) in numbers {
        assert_eq!(round_trip(&code), json!(number));
    }
    assert!(serde_json::from_value::<ErrorCode>(json!(5)).is_err(), "an unknown code is not read as another");
}

#[test]
fn faults_are_tagged_by_kind() {
    for (fault, json) in [
        (Fault::DriveFault { node: 1, code: 0x2310 }, json!({ "kind": "drive-fault", "node": 1, "code": 0x2310 })),
        (Fault::DriveLost { node: 2 }, json!({ "kind": "drive-lost", "node": 2 })),
        (Fault::MissingTpdo { node: 2, cycles: 3 }, json!({ "kind": "missing-tpdo", "node": 2, "cycles": 3 })),
        (Fault::BusOff, json!({ "kind": "bus-off" })),
        (Fault::ErrorPassive, json!({ "kind": "error-passive" })),
        (Fault::BusSend, json!({ "kind": "bus-send" })),
        (
            Fault::FollowingError { joint: 1, error_rad: 0.125 },
            json!({ "kind": "following-error", "joint": 1, "error_rad": 0.125 }),
        ),
        (
            Fault::SoftLimit { joint: 2, position_rad: 2.5 },
            json!({ "kind": "soft-limit", "joint": 2, "position_rad": 2.5 }),
        ),
        (Fault::EnableTimeout, json!({ "kind": "enable-timeout" })),
    ] {
        assert_eq!(round_trip(&fault), json, "{fault}");
    }
}

#[test]
fn motions_drive_states_and_modes_are_named_on_the_wire_as_by_name() {
    use MotionKind::*;
    for (kind, name) in [
        (Hold, "hold"),
        (Path, "path"),
        (Joint, "joint move"),
        (Jog, "jog"),
        (Stopping, "stopping"),
        (Identify, "identify"),
    ] {
        assert_eq!((round_trip(&kind), kind.name()), (json!(name), name));
    }
    use DriveState::*;
    for (state, name) in [
        (NotReadyToSwitchOn, "not-ready-to-switch-on"),
        (SwitchOnDisabled, "switch-on-disabled"),
        (ReadyToSwitchOn, "ready-to-switch-on"),
        (SwitchedOn, "switched-on"),
        (OperationEnabled, "operation-enabled"),
        (QuickStopActive, "quick-stop-active"),
        (FaultReactionActive, "fault-reaction-active"),
        (Fault, "fault"),
    ] {
        assert_eq!((round_trip(&state), state.name()), (json!(name), name));
    }
    for mode in Mode::ALL {
        assert_eq!(round_trip(&mode), json!(mode.name()));
    }
}

#[test]
fn params_refuse_unknown_keys_and_null_where_a_default_stands() {
    let unknown = |params: Value, read: fn(Value) -> Result<(), serde_json::Error>| {
        let e = read(params.clone()).expect_err("an unknown key is refused").to_string();
        assert!(e.contains("unknown field `bogus`"), "{params}: {e}");
    };
    fn read<T: DeserializeOwned>(params: Value) -> Result<(), serde_json::Error> {
        serde_json::from_value::<T>(params).map(drop)
    }
    unknown(json!({ "mode": "pd", "bogus": 1 }), read::<SetModeParams>);
    unknown(json!({ "xy": [0.4, 0.3], "bogus": 1 }), read::<MoveParams>);
    unknown(json!({ "to": [0.4, 0.3], "bogus": 1 }), read::<LineParams>);
    let mut path = serde_json::to_value(paper_line()).unwrap();
    path["bogus"] = json!(1);
    unknown(path, read::<PathParams>);
    unknown(json!({ "space": "joint", "increment": [0.0, 0.1], "bogus": 1 }), read::<JogParams>);
    unknown(json!({ "joint": 2, "bogus": 1 }), read::<IdentifyParams>);
    unknown(json!({ "action": "stop", "bogus": 1 }), read::<RecordParams>);
    unknown(json!({ "rate_hz": 10.0, "bogus": 1 }), read::<SubscribeParams>);
    // Keys with a default may be left out, not set to null.
    for refused in [
        read::<MoveParams>(json!({ "xy": [0.4, 0.3], "speed_scale": null })),
        read::<JogParams>(json!({ "space": "joint", "velocity": [0.1, 0.0], "lease_ms": null })),
        read::<JogParams>(json!({ "space": "joint", "velocity": [0.1, 0.0], "recover": null })),
        read::<SubscribeParams>(json!({ "rate_hz": null })),
    ] {
        assert!(refused.is_err());
    }
    let defaults: MoveParams = serde_json::from_value(json!({ "xy": [0.4, 0.3] })).unwrap();
    assert_eq!(defaults.speed_scale, None);
    assert_eq!(serde_json::from_value::<SubscribeParams>(json!({})).unwrap().rate_hz, 10.0);
    // Wrong values and types are refused.
    assert!(read::<SetModeParams>(json!({ "mode": "fast" })).is_err());
    assert!(read::<JogParams>(json!({ "space": "polar", "increment": [0.0, 0.1] })).is_err());
    assert!(read::<RecordParams>(json!({ "action": "pause" })).is_err());
    assert!(read::<MoveParams>(json!({ "xy": [0.4] })).is_err());
    // The methods without params never read them, whatever is sent.
    for params in [json!({ "verbose": true }), json!(5), json!([1, 2])] {
        read::<GetStatus>(params.clone()).unwrap();
        read::<Enable>(params.clone()).unwrap();
        read::<Stop>(params).unwrap();
    }
    // A request needs its method.
    assert!(serde_json::from_value::<Request>(json!({ "id": 7, "params": {} })).is_err());
}

#[test]
fn the_client_writes_the_request_lines_and_reads_the_replies_as_pinned() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("scarad.sock");
    let listener = UnixListener::bind(&socket).unwrap();
    let (status, status_json) = status();
    let status_line = serde_json::to_string(&Response::ok(json!(2), status_json)).unwrap();
    let error = ErrorObject::new(ErrorCode::Rejected, "the target is outside the workspace");
    let error_line = serde_json::to_string(&Response::err(json!(3), error.clone())).unwrap();
    assert_eq!(error_line, r#"{"id":3,"error":{"code":1,"message":"the target is outside the workspace"}}"#);
    let replies = [r#"{"id":1,"result":{}}"#.to_string(), status_line, error_line];
    let daemon = std::thread::spawn(move || {
        let (stream, _) = listener.accept().unwrap();
        let mut writer = stream.try_clone().unwrap();
        let mut lines = BufReader::new(stream).lines();
        let mut requests = Vec::new();
        for reply in replies {
            requests.push(lines.next().unwrap().unwrap());
            writeln!(writer, "{reply}").unwrap();
        }
        requests
    });
    let mut client = Client::connect(&socket).unwrap();
    client.request(&MoveParams { xy: Some([0.45, 0.3]), ..MoveParams::default() }).unwrap();
    assert_eq!(client.request(&GetStatus {}).unwrap(), status);
    let refused = client.request(&LineParams { to: [5.0, 5.0], speed_m_s: None, accel_m_s2: None });
    assert!(matches!(refused, Err(ClientError::Refused(e)) if e == error));
    assert_eq!(
        daemon.join().unwrap(),
        [
            r#"{"id":1,"method":"move","params":{"xy":[0.45,0.3]}}"#,
            r#"{"id":2,"method":"status","params":{}}"#,
            r#"{"id":3,"method":"line","params":{"to":[5.0,5.0]}}"#,
        ]
    );
}

#[test]
fn a_drive_fault_says_its_emcy_codes_meaning() {
    let shown = |code| Fault::DriveFault { node: 2, code }.to_string();
    assert_eq!(shown(0x2310), "drive 2 fault: EMCY 0x2310 continuous over-current (motor side)");
    assert_eq!(shown(0x8250), "drive 2 fault: EMCY 0x8250 RPDO timeout");
    assert_eq!(shown(0x4381), "drive 2 fault: EMCY 0x4381 temperature error", "its class where the code is not listed");
    assert_eq!(shown(0), "drive 2 fault: it left Operation Enabled by itself (no EMCY)");
}
