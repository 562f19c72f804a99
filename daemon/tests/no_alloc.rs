//! The daemon's control cycle allocates nothing (DESIGN.md §5): assert_no_alloc's allocator
//! around `ControlLoop::cycle_once`, the commands it applies and the exchange of braking
//! re-plans with the planner thread, on the in-memory bus with the
//! simulated drives answering. Only the control thread's allocations are counted; the
//! simulated arm's thread allocates freely. Also: a bus-off reported by the bus is a fault.
#![cfg(feature = "sim")]

mod common;

use common::{control_bench, test_queues, TestQueues};
use scarad::control_loop::ControlLoop;
use scarad::messages::{ArmState, Command, Fault};
use scarad_control::identify::{Identification, IdentifySpec};
use scarad_control::Path as GeometricPath;
use scarad_control::{Cartesian, Elbow, Jog, JogSpace, JointMove, JointVector, Motion, MotionKind, PathMotion};
use scarad_drivers::bus::{BusEvent, BusFault, BusFaults, MemoryEndpoint};
use std::time::{Duration, Instant};

use assert_no_alloc::{assert_no_alloc, reset_violation_count, violation_count, AllocDisabler};

#[global_allocator]
static ALLOCATOR: AllocDisabler = AllocDisabler;

/// (De)allocations made by this thread while `f` runs.
fn count_allocations(f: impl FnOnce()) -> u32 {
    reset_violation_count();
    assert_no_alloc(f);
    violation_count()
}

fn cycle(
    control: &mut ControlLoop<MemoryEndpoint>,
    telemetry: &mut rtrb::Producer<scarad::messages::Telemetry>,
) -> ArmState {
    let t = control.cycle_once(Instant::now(), Duration::ZERO);
    let _ = telemetry.push(t);
    t.state
}

#[test]
fn the_control_cycle_does_not_allocate() {
    let (_config, _bus, sim, mut control) = control_bench();
    let (mut telemetry, _consumer) = rtrb::RingBuffer::new(100_000);
    control.apply(Command::Enable).unwrap();
    for _ in 0..100 {
        if cycle(&mut control, &mut telemetry) == ArmState::Holding {
            break;
        }
    }
    assert_eq!(cycle(&mut control, &mut telemetry), ArmState::Holding);
    let q0 = JointVector::<2>::new(-0.1057, 1.7822);
    let joint_move = JointMove::new(
        q0,
        q0 + JointVector::<2>::new(0.05, -0.05),
        &JointVector::repeat(2.0),
        &JointVector::repeat(20.0),
    )
    .unwrap();
    let jog = Jog {
        space: JogSpace::Joint,
        target: JointVector::<2>::new(0.1, 0.0),
        accel: JointVector::repeat(5.0),
        limits: scarad_control::JogLimits {
            min_rad: JointVector::repeat(-3.0),
            max_rad: JointVector::repeat(3.0),
            decel_rad_s2: JointVector::repeat(5.0),
        },
    };
    // paper-line from the simulated arm's start, planned (which allocates) before the count.
    let line = GeometricPath::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
    let path = PathMotion::plan(control.controller_config(), line, Elbow::Up, 2.0, 82.0).unwrap();
    let TestQueues { mut queues, mut replans, .. } = test_queues(1, 1);
    let identify = |start: JointVector<2>| {
        Identification::new(&IdentifySpec {
            joint: 1,
            start,
            band_hz: [5.0, 40.0],
            peak_torque_nm: 5.0,
            duration_s: 1.0,
            sample_rate_hz: 1000.0,
            inertia_guess_kgm2: 0.1,
            torque_limit_nm: 15.0,
            allowed_rad: [start[1] - 0.5, start[1] + 0.5],
        })
        .unwrap()
    };
    let mut states = Vec::with_capacity(7000);
    let mut motions = Vec::with_capacity(7000);
    let mut identification = None;
    let allocations = count_allocations(|| {
        for k in 0..6000 {
            // Every command the control thread takes, inside the count.
            let command = match k {
                0 => Some(Command::Start(Motion::Joint(joint_move))),
                50 => Some(Command::Stop),
                1200 => Some(Command::Jog {
                    motion: Motion::Jog(jog),
                    lease_until: Instant::now() + Duration::from_millis(50),
                    recover: false,
                }),
                2000 => Some(Command::Stop),
                2500 => Some(Command::EStop),
                2600 => Some(Command::Reset),
                2700 => Some(Command::Enable),
                // An identification of joint 2 from where the arm holds (building it allocates
                // nothing either): run to its end, then again and stopped.
                3000 | 4500 => identification.map(|id| Command::Start(Motion::Identify(id))),
                4800 => Some(Command::Stop),
                5000 => Some(Command::Start(Motion::Path(path))),
                // A disable of the moving arm: a controlled stop, then the torque off.
                5300 => Some(Command::Disable),
                _ => None,
            };
            if let Some(c) = command {
                let _ = control.apply(c);
            }
            let t = control.cycle_once(Instant::now(), Duration::ZERO);
            control.exchange_replans(&mut queues);
            let _ = telemetry.push(t);
            states.push(t.state);
            motions.push(t.motion);
            if k == 2990 {
                identification = Some(identify(JointVector::from(t.setpoint_rad)));
            }
        }
    });
    assert_eq!(allocations, 0, "{allocations} allocations in 6000 control cycles");
    assert!(motions[3001..4000].iter().all(|m| *m == MotionKind::Identify), "the identification ran its second");
    assert_eq!(
        [motions[4200], motions[4600], motions[4900]],
        [MotionKind::Hold, MotionKind::Identify, MotionKind::Hold]
    );
    // lookahead on the simulated arm identifies the joints' coupling and asks for a re-plan.
    assert!(replans.pop().is_ok(), "a braking re-plan went to the planner");
    assert!(count_allocations(|| drop(std::hint::black_box(vec![0u8; 64]))) > 0, "the counter counts");
    for state in [
        ArmState::Moving,
        ArmState::Stopping,
        ArmState::Jogging,
        ArmState::EStop,
        ArmState::Holding,
        ArmState::Disabled,
    ] {
        assert!(states.contains(&state), "the run went through {state:?}");
    }
    drop(control);
    sim.stop();
}

#[test]
fn a_bus_off_is_a_fault_that_takes_the_torque_off() {
    let (_config, bus, sim, mut control) = control_bench();
    let (mut telemetry, _consumer) = rtrb::RingBuffer::new(1000);
    control.apply(Command::Enable).unwrap();
    while cycle(&mut control, &mut telemetry) != ArmState::Holding {}
    bus.inject(BusEvent::Fault(BusFaults::default().with(BusFault::BusOff)));
    let t = control.cycle_once(Instant::now(), Duration::ZERO);
    assert_eq!((t.state, t.fault), (ArmState::Fault, Some(Fault::BusOff)));
    assert_eq!(t.torque_nm, [0.0, 0.0]);
    drop(control);
    sim.stop();
}

/// examples/scarad-sim.toml with joint 2 on the commercial drive's data sheet behind 8:1, its
/// encoder incremental and homed by its drive (method 37: where it is).
fn geared_incremental_joint_2() -> scarad::config::Config {
    let sheets = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/eds");
    let eds = format!("eds = [\"{sheets}/vcan-sim-drive.eds\", \"{sheets}/example-geared-cst-drive.eds\"]");
    let text = common::SIM_CONFIG
        .replacen(
            "counts_per_rev = [1048576, 1048576]",
            &format!("{eds}\ncounts_per_rev = [1048576, 131072]\ngear_ratio = [1.0, 8.0]"),
            1,
        )
        .replacen("rated_torque_nm = [115.0, 15.0]\n", "", 1)
        .replacen(
            "\n[cycle]",
            "\n[[drives.homing]]\njoint = 2\nmethod = 37\nswitch_speed_deg_s = 10.0\nzero_speed_deg_s = 1.0\n\
             acceleration_deg_s2 = 100.0\nhome_deg = 100.0\ntimeout_s = 10.0\n\n[cycle]",
            1,
        )
        .replacen(
            "\n[cycle]",
            &format!(
                "\n[bus.sim.drives]\n{eds}\ngear_ratio = [1.0, 8.0]\nmotor_rated_torque_nm = [115.0, 2.5]\n\
                 power_on_counts = [0, 5000]\nincremental = [false, true]\n\n[cycle]"
            ),
            1,
        );
    let mut config = scarad::config::Config::parse(&text, std::path::Path::new("scarad-sim.toml")).unwrap();
    config.cycle.pacing = scarad::config::Pacing::Lockstep;
    config
}

#[test]
fn the_run_loop_homes_and_serves_sdo_transfers_without_allocating() {
    use scarad::messages::Request;
    use scarad_drivers::canopen::sdo::ObjectAddr;
    use scarad_drivers::cia402::SdoWrite;
    use scarad_drivers::service_sdo::ServiceRequest;
    let config = geared_incremental_joint_2();
    let bus = scarad_drivers::MemoryBus::new();
    let sim = scarad::embedded_sim::EmbeddedSim::start(&config, &bus).unwrap();
    let mut control = scarad::daemon::control_loop(&config, bus.endpoint()).unwrap();
    control.bring_up().unwrap();
    let TestQueues { mut queues, mut commands, mut replies, mut telemetry, .. } = test_queues(4, 100_000);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    // The operator's side, on its own thread: home, read joint 2's vendor-ID, enable, a write
    // that could move the arm (refused), then stop the loop.
    let operator = {
        let stop = std::sync::Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut id = 0;
            let mut ask = |command: Command| {
                id += 1;
                commands.push(Request { id, command }).unwrap();
                let deadline = Instant::now() + Duration::from_secs(10);
                loop {
                    if let Ok(reply) = replies.pop() {
                        assert_eq!(reply.id, id);
                        return reply;
                    }
                    assert!(Instant::now() < deadline, "no reply to {command:?}");
                    std::thread::sleep(Duration::from_millis(1));
                }
            };
            let mut wait_for = |what: &str, done: &dyn Fn(&scarad::messages::Telemetry) -> bool| {
                let deadline = Instant::now() + Duration::from_secs(10);
                loop {
                    if telemetry.pop().is_ok_and(|t| done(&t)) {
                        return;
                    }
                    assert!(Instant::now() < deadline, "{what}");
                }
            };
            assert!(ask(Command::Home).result.is_ok());
            wait_for("homed", &|t| t.homed == [None, Some(true)] && t.state == ArmState::Disabled);
            let read = ServiceRequest::Read(ObjectAddr::new(0x1018, 1));
            let reply = ask(Command::Sdo { axis: 1, request: read, moves_the_arm: false });
            let value = reply.service.expect("a transfer's outcome").expect("read").expect("a value");
            assert_eq!(value.as_bytes(), &0x4D2u32.to_le_bytes());
            assert!(ask(Command::Enable).result.is_ok());
            wait_for("holding", &|t| t.state == ArmState::Holding);
            let write = SdoWrite::new(ObjectAddr::new(0x6091, 1), &8u32.to_le_bytes()).unwrap();
            let reply = ask(Command::Sdo { axis: 1, request: ServiceRequest::Write(write), moves_the_arm: true });
            assert!(reply.result.is_err() && reply.service.is_none(), "{reply:?}");
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        })
    };
    let mut master = None;
    let allocations = count_allocations(|| master = Some(control.run(&mut queues, &stop)));
    operator.join().unwrap();
    assert_eq!(allocations, 0, "{allocations} allocations in the run loop");
    drop(master);
    sim.stop();
}
