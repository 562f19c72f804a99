//! Homing mode (CiA 402-2, modes of operation 6) of the emulated drives on the commercial
//! drive's data sheet, driven frame by frame by a scripted master: every frame is written out
//! from CiA 301 / CiA 402, and the expected home positions are worked out here from where the
//! switch and the index pulses are configured, not from the drive's code.

use scarad_drivers::cia402::DriveState;
use scarad_drivers::Frame;
use std::f64::consts::TAU;
use std::path::{Path, PathBuf};
use std::time::Instant;
use vcan_sim::sim::{Sim, TimeMode};
use vcan_sim::sim_config::SimConfig;

const COUNTS_PER_REV: f64 = 1_048_576.0;
/// Speeds and acceleration the master commissions (counts/s, counts/s²): the switch search at
/// 1.6 rad/s, the index search at 0.8 rad/s, 25 rad/s².
const SWITCH_SPEED: u32 = 1 << 18;
const INDEX_SPEED: u32 = 1 << 17;
const ACCELERATION: u32 = 1 << 22;
const HOME_OFFSET: [i32; 2] = [1000, -2000];
const POWER_ON: [i32; 2] = [-123_456, 7_654_321];
/// Statusword bits of homing mode: target reached, homing attained, homing error.
const TARGET_REACHED: u16 = 1 << 10;
const ATTAINED: u16 = 1 << 12;
const ERROR: u16 = 1 << 13;
const HOMING_BITS: u16 = TARGET_REACHED | ATTAINED | ERROR;

fn eds(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/eds").join(name)
}

/// Where the arm stands at power-on (rad).
fn start_rad() -> [f64; 2] {
    let sim = Sim::new(&SimConfig::default(), TimeMode::Lockstep, Instant::now(), &mut Vec::new());
    sim.plant().state().position.into()
}

/// Both joints on the commercial drive behind `gear`, with the amplifier limits of the default
/// arm at the joints, incremental encoders, the home switch's edge `switch_from_start_rad`
/// from where each joint starts, and an index pulse half-way: a method that took the switch's
/// side wrong would stop on that one.
fn config(gear: f64, switch_from_start_rad: [f64; 2]) -> SimConfig {
    let mut config = SimConfig::default();
    let q0 = start_rad();
    config.drives.eds = Some([eds("example-geared-cst-drive.eds"), eds("example-geared-cst-drive.eds")]);
    config.drives.gear_ratio = [gear; 2];
    config.drives.motor_rated_torque_nm = Some([115.0 / gear, 15.0 / gear]);
    config.drives.power_on_counts = Some(POWER_ON);
    config.drives.home_switch_rad = Some([q0[0] + switch_from_start_rad[0], q0[1] + switch_from_start_rad[1]]);
    config.drives.index_phase_counts = std::array::from_fn(|j| {
        let half_way = (q0[j] + switch_from_start_rad[j] / 2.0) * COUNTS_PER_REV / TAU;
        half_way.round().rem_euclid(COUNTS_PER_REV / gear) as u32
    });
    config.with_datasheets(Path::new("sim.toml"), "drives.eds").unwrap()
}

/// A scripted master with a virtual clock that stands still: one SYNC, one simulated ms.
struct Bench {
    sim: Sim,
    now: Instant,
    config: SimConfig,
}

impl Bench {
    fn new(config: SimConfig) -> Bench {
        let now = Instant::now();
        let sim = Sim::new(&config, TimeMode::Lockstep, now, &mut Vec::new());
        let mut b = Bench { sim, now, config };
        b.send(0x000, &[0x01, 0x00]);
        b
    }

    fn send(&mut self, id: u16, data: &[u8]) -> Vec<Frame> {
        let mut out = Vec::new();
        self.sim.handle(&Frame::from_raw(id, data).unwrap(), self.now, &mut out);
        out
    }

    fn sdo(&mut self, node: u8, request: [u8; 8]) -> [u8; 8] {
        let replies = self.send(0x600 + u16::from(node), &request);
        let reply = replies.iter().find(|f| f.id().raw() == 0x580 + u16::from(node)).expect("an SDO response");
        reply.data().try_into().unwrap()
    }

    /// An expedited download; the abort code, or 0.
    fn write(&mut self, node: u8, index: u16, sub: u8, value: &[u8]) -> u32 {
        let [i0, i1] = index.to_le_bytes();
        let mut request = [0x23 | ((4 - value.len() as u8) << 2), i0, i1, sub, 0, 0, 0, 0];
        request[4..4 + value.len()].copy_from_slice(value);
        let reply = self.sdo(node, request);
        if reply[0] == 0x80 {
            u32::from_le_bytes(reply[4..8].try_into().unwrap())
        } else {
            assert_eq!(reply[0], 0x60);
            0
        }
    }

    /// An expedited upload of up to 4 bytes, zero-extended.
    fn read(&mut self, node: u8, index: u16, sub: u8) -> u32 {
        let [i0, i1] = index.to_le_bytes();
        let reply = self.sdo(node, [0x40, i0, i1, sub, 0, 0, 0, 0]);
        assert_eq!(reply[0] & 0xF3, 0x43, "{index:#06x}:{sub}: {reply:02x?}");
        let len = 4 - usize::from((reply[0] >> 2) & 3);
        let mut bytes = [0; 4];
        bytes[..len].copy_from_slice(&reply[4..4 + len]);
        u32::from_le_bytes(bytes)
    }

    fn status(&mut self, node: u8) -> u16 {
        self.read(node, 0x6041, 0) as u16
    }

    fn position(&mut self, node: u8) -> i32 {
        self.read(node, 0x6064, 0) as i32
    }

    /// One cycle: each drive's RPDO1 (controlword, target torque), then the SYNC.
    fn cycle(&mut self, controlword: [u16; 2], torque_permille: i16) {
        for (node, cw) in [1u8, 2].into_iter().zip(controlword) {
            let [c0, c1] = cw.to_le_bytes();
            let [t0, t1] = torque_permille.to_le_bytes();
            self.send(0x200 + u16::from(node), &[c0, c1, t0, t1]);
        }
        self.send(0x080, &[]);
    }

    /// The homing objects, method `method` and homing mode, then shutdown, switch on, enable.
    fn enable_homing(&mut self, method: i8) {
        for node in [1, 2] {
            for (index, sub, value) in [
                (0x6099, 1, SWITCH_SPEED.to_le_bytes()),
                (0x6099, 2, INDEX_SPEED.to_le_bytes()),
                (0x609A, 0, ACCELERATION.to_le_bytes()),
                (0x607C, 0, HOME_OFFSET[usize::from(node - 1)].to_le_bytes()),
            ] {
                assert_eq!(self.write(node, index, sub, &value), 0, "{index:#06x}:{sub}");
            }
            assert_eq!(self.write(node, 0x6098, 0, &method.to_le_bytes()), 0);
            assert_eq!(self.write(node, 0x6060, 0, &[6]), 0);
        }
        for cw in [0x06, 0x07, 0x0F] {
            self.cycle([cw; 2], 0);
        }
        for axis in 0..2 {
            assert_eq!(self.sim.drive(axis).state(), DriveState::OperationEnabled, "enabled in homing mode");
        }
    }

    /// Cycles with `controlword` until both drives report target reached (homing over, one way
    /// or another); the number of cycles.
    fn run_until_reached(&mut self, controlword: u16) -> usize {
        for cycles in 1..20_000 {
            self.cycle([controlword; 2], 0);
            if [1, 2].iter().all(|&node| self.status(node) & TARGET_REACHED != 0) {
                return cycles;
            }
        }
        panic!("homing never ended: {:#06x} {:#06x}", self.status(1), self.status(2));
    }

    /// Joint `axis`'s true position (counts, not rounded).
    fn true_counts(&self, axis: usize) -> f64 {
        self.sim.plant().state().position[axis] * COUNTS_PER_REV / TAU
    }

    /// Index pulse spacing (counts): one motor revolution.
    fn spacing(&self, axis: usize) -> f64 {
        COUNTS_PER_REV / self.config.drives.gear_ratio[axis]
    }
}

/// Where `method` homes joint `axis` of `b` from where it stands now, from the configuration:
/// the index pulses at `phase + k spacing`, the switch active at and above its edge.
fn expected_home(b: &Bench, method: i8, axis: usize) -> f64 {
    let phase = f64::from(b.config.drives.index_phase_counts[axis]);
    let spacing = b.spacing(axis);
    let edge = b.config.drives.home_switch_rad.unwrap()[axis] * COUNTS_PER_REV / TAU;
    let here = b.true_counts(axis);
    let index = |k: f64| phase + k * spacing;
    match method {
        3 => index(((edge - phase) / spacing).ceil() - 1.0),
        4 => index(((edge - phase) / spacing).ceil()),
        33 => index(((here - phase) / spacing).floor()),
        34 => index(((here - phase) / spacing).floor() + 1.0),
        35 | 37 => here,
        _ => unreachable!(),
    }
}

/// Both joints homed with `method` from the switch's either side: checks where they rest,
/// what they read and report, and that they stay there.
fn home_and_check(method: i8, switch_from_start_rad: [f64; 2]) {
    let mut b = Bench::new(config(8.0, switch_from_start_rad));
    b.send(0x080, &[]);
    for (node, active) in [1u8, 2].into_iter().zip(switch_from_start_rad.map(|d| d <= 0.0)) {
        assert_eq!(b.position(node), POWER_ON[usize::from(node - 1)], "incremental: counts from power-on");
        assert_eq!(b.read(node, 0x60FD, 0) & 4 != 0, active, "home switch in 0x60FD bit 2");
    }
    let expected = [expected_home(&b, method, 0), expected_home(&b, method, 1)];
    b.enable_homing(method);
    let cycles = b.run_until_reached(0x1F);
    eprintln!("method {method}, switch at {switch_from_start_rad:?}: homed in {cycles} ms");
    for (axis, node) in [(0, 1u8), (1, 2)] {
        let case = format!("method {method}, switch at {switch_from_start_rad:?}, axis {axis}, {cycles} ms");
        assert_eq!(b.status(node) & HOMING_BITS, TARGET_REACHED | ATTAINED, "{case}");
        let error = b.true_counts(axis) - expected[axis];
        assert!(error.abs() <= 1.0, "{case}: rests {error} counts off the home position");
        let offset = i64::from(b.position(node)) - i64::from(HOME_OFFSET[axis]);
        assert!(offset.abs() <= 1, "{case}: 0x6064 reads {offset} counts off the home offset");
    }
    // It holds there while enabled in homing mode.
    for _ in 0..200 {
        b.cycle([0x1F; 2], 0);
    }
    for (axis, node) in [(0, 1u8), (1, 2)] {
        assert!((b.true_counts(axis) - expected[axis]).abs() <= 1.0, "method {method}: held, axis {axis}");
        assert_eq!(b.status(node) & HOMING_BITS, TARGET_REACHED | ATTAINED);
    }
}

#[test]
fn every_method_rests_on_its_index_pulse_from_either_side_of_the_switch() {
    for method in [3, 4, 33, 34, 37, 35] {
        // Joint 1 starting below the switch (inactive), joint 2 on it (active), then the other
        // way round.
        home_and_check(method, [0.05, -0.08]);
        home_and_check(method, [-0.03, 0.1]);
    }
}

#[test]
fn the_index_pulses_are_one_motor_revolution_apart() {
    for gear in [8.0, 4.0] {
        // The first pulse at and above the switch's edge (4), then the first below it (3).
        let mut b = Bench::new(config(gear, [0.05, 0.05]));
        b.enable_homing(4);
        b.run_until_reached(0x1F);
        let above = [b.true_counts(0), b.true_counts(1)];
        // Bit 4 cleared, then a new rising edge with method 3.
        b.cycle([0x0F; 2], 0);
        assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED | ATTAINED, "attained stays");
        for node in [1, 2] {
            assert_eq!(b.write(node, 0x6098, 0, &[3]), 0);
        }
        b.cycle([0x1F; 2], 0);
        assert_eq!(b.status(1) & HOMING_BITS, 0, "a new start clears attained");
        b.run_until_reached(0x1F);
        for (axis, above) in above.into_iter().enumerate() {
            let step = above - b.true_counts(axis);
            assert!((step - b.spacing(axis)).abs() <= 2.0, "gear {gear}, axis {axis}: {step} counts");
        }
    }
}

#[test]
fn a_halt_stops_homing_unattained_and_a_new_start_completes_it() {
    // Towards a switch 0.3 rad up, at the switch search speed.
    let mut b = Bench::new(config(8.0, [0.3, 0.3]));
    b.enable_homing(4);
    let mut peak_permille = 0;
    for _ in 0..100 {
        b.cycle([0x1F; 2], 0);
        assert_eq!(b.status(1) & HOMING_BITS, 0, "under way");
        // Torque actual 0x6077 is the loop's.
        let torque = b.read(1, 0x6077, 0) as i16;
        let expected = b.sim.drive(0).torque_nm() / 115.0 * 1000.0;
        assert!((f64::from(torque) - expected).abs() <= 0.5, "{torque} ‰, the loop's {expected}");
        peak_permille = peak_permille.max(torque.abs());
    }
    assert!(peak_permille > 50, "the loop accelerated joint 1: {peak_permille} ‰");
    assert!(b.sim.plant().state().velocity[0] > 0.5, "searching upwards");
    // Halt: it ramps down, then reports target reached, not attained.
    let cycles = b.run_until_reached(0x11F);
    assert!(cycles > 10, "ramped down in {cycles} ms");
    for _ in 0..100 {
        b.cycle([0x11F; 2], 0);
    }
    for (axis, node) in [(0, 1u8), (1, 2)] {
        assert_eq!(b.status(node) & HOMING_BITS, TARGET_REACHED, "halted, axis {axis}");
        assert!(b.sim.plant().state().velocity[axis].abs() < 1e-3, "at rest, axis {axis}");
    }
    // Halt released: nothing until a new rising edge of bit 4.
    b.cycle([0x1F; 2], 0);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED);
    b.cycle([0x0F; 2], 0);
    b.run_until_reached(0x1F);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED | ATTAINED);
}

#[test]
fn leaving_operation_enabled_aborts_homing_and_torque_mode_works_after_it() {
    let mut b = Bench::new(config(8.0, [0.05, 0.05]));
    b.enable_homing(34);
    for _ in 0..50 {
        b.cycle([0x1F; 2], 0);
    }
    // Switch on (out of Operation Enabled) mid-way: aborted, neither attained nor an error.
    b.cycle([0x07; 2], 0);
    assert_eq!(b.sim.drive(0).state(), DriveState::SwitchedOn);
    assert_eq!(b.sim.drive(0).torque_nm(), 0.0);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED);
    // Enabled again: it holds the joint, homing not started until bit 4 rises.
    for _ in 0..300 {
        b.cycle([0x0F; 2], 0);
    }
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED, "not started");
    assert!(b.sim.plant().state().velocity[0].abs() < 1e-3, "held");
    b.run_until_reached(0x1F);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED | ATTAINED);
    let (homed, true_homed) = (b.position(1), b.true_counts(0));
    // To cyclic synchronous torque while enabled: the target torque drives the joint, counted
    // from the home position.
    b.cycle([0x0F; 2], 0);
    assert_eq!(b.write(1, 0x6060, 0, &[10]), 0);
    assert_eq!(b.write(2, 0x6060, 0, &[10]), 0);
    for _ in 0..50 {
        b.cycle([0x0F; 2], 300);
    }
    assert_eq!(b.sim.drive(0).state(), DriveState::OperationEnabled);
    assert_eq!(b.read(1, 0x6077, 0) as i16, 300, "CST: torque actual is the target");
    assert_eq!(b.status(1) & HOMING_BITS, 0, "CST has no homing bits");
    let moved = f64::from(b.position(1) - homed);
    let true_moved = b.true_counts(0) - true_homed;
    assert!(moved > 100.0 && (moved - true_moved).abs() <= 2.0, "counted {moved}, moved {true_moved}");
    // Disabled, then back in homing mode: still attained.
    b.cycle([0x06; 2], 0);
    assert_eq!(b.write(1, 0x6060, 0, &[6]), 0);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED | ATTAINED, "attained survives CST and disabling");
}

#[test]
fn homing_is_only_where_the_data_sheet_has_it_and_only_with_the_methods_the_drive_has() {
    const INVALID_VALUE: u32 = 0x0609_0030;
    // vcan-sim's own drive has no homing objects: no homing mode.
    let mut b = Bench::new(SimConfig::default());
    assert_eq!(b.write(1, 0x6060, 0, &[6]), INVALID_VALUE);
    assert_eq!(b.write(1, 0x6060, 0, &[10]), 0);
    // The commercial drive: homing mode, and only methods 3, 4, 33, 34, 35 and 37.
    let mut b = Bench::new(config(8.0, [0.05, 0.05]));
    for method in [1i8, 2, 5, 17, 19, 32, 36, -1] {
        assert_eq!(b.write(1, 0x6098, 0, &method.to_le_bytes()), INVALID_VALUE, "method {method}");
    }
    for (index, sub) in [(0x6099, 1), (0x6099, 2), (0x609A, 0)] {
        assert_eq!(b.write(1, index, sub, &0u32.to_le_bytes()), INVALID_VALUE, "{index:#06x}:{sub} = 0");
    }
    // No method: a start fails at once, with the joint at rest.
    b.enable_homing(0);
    b.cycle([0x1F; 2], 0);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED | ERROR);
    // A failed start is cleared by the next one.
    assert_eq!(b.write(1, 0x6098, 0, &[37]), 0);
    b.cycle([0x0F; 2], 0);
    b.cycle([0x1F; 2], 0);
    b.cycle([0x1F; 2], 0);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED | ATTAINED);
    assert_eq!(b.position(1), HOME_OFFSET[0], "37: here is the home position");
}

#[test]
fn the_reference_survives_a_reset_of_communication_not_of_the_node() {
    let mut b = Bench::new(config(8.0, [0.05, 0.05]));
    b.enable_homing(37);
    b.run_until_reached(0x1F);
    b.cycle([0x1F; 2], 0);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED | ATTAINED);
    assert_eq!(b.position(1), HOME_OFFSET[0]);
    b.cycle([0x06; 2], 0);
    // Reset communication of node 1: its position reference and homing attained stay.
    b.send(0x000, &[0x82, 0x01]);
    b.send(0x000, &[0x01, 0x01]);
    b.send(0x080, &[]);
    assert_eq!(b.position(1), HOME_OFFSET[0]);
    assert_eq!(b.status(1) & ATTAINED, ATTAINED);
    // Reset node: an incremental encoder counts from its power-on value again, unhomed.
    b.send(0x000, &[0x81, 0x01]);
    assert_eq!(b.position(1), POWER_ON[0], "at power-on");
    b.send(0x000, &[0x01, 0x01]);
    b.send(0x080, &[]);
    assert_eq!(b.position(1), POWER_ON[0], "at its first reading");
    assert_eq!(b.write(1, 0x6060, 0, &[6]), 0);
    assert_eq!(b.status(1) & HOMING_BITS, TARGET_REACHED, "not homed");
}

#[test]
fn without_the_new_keys_the_encoders_are_absolute() {
    let mut b = Bench::new(SimConfig::default());
    b.send(0x080, &[]);
    let counts = b.sim.plant().encoder_counts();
    assert_eq!(i64::from(b.position(1)), counts[0]);
    assert_eq!(i64::from(b.position(2)), counts[1]);
}
