//! Homing mode (CiA 402-2, modes of operation 6) of the emulated drive: the positive home
//! switch and the motor encoder's index pulses it references its position against, the
//! methods it has (3, 4: the index pulse beside the switch's edge; 33, 34: the next index pulse;
//! 35 and 37: here), and the position loop that moves the joint meanwhile.
//!
//! Everything here counts in the joint's true counts (the plant's, before the drive's own
//! offset): the switch and the index pulses are where the hardware is, whatever an incremental
//! counter happened to read at power-on.

/// The homing sensors and the position loop, as commissioned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingParams {
    /// The home switch's edge (joint counts): it reads active at and above it (a positive home
    /// switch). `None`: no switch is wired, and methods 3 and 4 fail at once.
    pub home_switch_counts: Option<f64>,
    /// The index pulses sit at joint counts congruent to this modulo one motor revolution.
    pub index_phase_counts: u32,
    /// The position loop's stiffness (N m/rad); the velocity loop's gain damps it.
    pub stiffness_nm_per_rad: f64,
}

/// Where the joint is at a cycle of the drive's loops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Joint {
    /// Position (joint counts, not rounded).
    pub position_counts: f64,
    /// Velocity (counts/s).
    pub velocity_counts_s: f64,
}

/// What one cycle of the loop works with: the homing objects and the loop's gains now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// 0x6099:01, speed during the search for the switch (counts/s).
    pub switch_speed_counts_s: f64,
    /// 0x6099:02, speed during the search for the index pulse, and of the final approach.
    pub index_speed_counts_s: f64,
    /// 0x609A, homing acceleration (counts/s²).
    pub acceleration_counts_s2: f64,
    /// Max torque 0x6072 at the joint (N m).
    pub max_torque_nm: f64,
    /// The position loop's stiffness (N m per count of error).
    pub stiffness_nm_per_count: f64,
    /// The velocity loop's gain (N m per count/s of error).
    pub damping_nm_per_count_s: f64,
}

/// Whether `code` is a homing method 0x6098 this drive has.
pub fn is_method(code: i64) -> bool {
    Method::of(code).is_some()
}

/// A homing method; directions are +1.0 (positive) or −1.0 (negative).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Method {
    /// 3 and 4: the first index pulse beyond the home switch's edge in `direction`, the final
    /// approach's (3: −1, the inactive side; 4: +1, the active side).
    SwitchAndIndex { direction: f64 },
    /// 33 and 34: the next index pulse in `direction`.
    Index { direction: f64 },
    /// 35 and 37 (35 is 37's number before CiA 402-2 v4): the current position.
    CurrentPosition,
}

impl Method {
    fn of(code: i64) -> Option<Method> {
        Some(match code {
            3 => Method::SwitchAndIndex { direction: -1.0 },
            4 => Method::SwitchAndIndex { direction: 1.0 },
            33 => Method::Index { direction: -1.0 },
            34 => Method::Index { direction: 1.0 },
            35 | 37 => Method::CurrentPosition,
            _ => return None,
        })
    }
}

/// Which homing speed a stage moves at.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Speed {
    Switch,
    Index,
}

/// Where a procedure stands; `direction` is always its final approach's.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    /// Methods 3 and 4 started on the home side of the edge: away from it, over it, to come
    /// back over it in the final direction.
    LeaveHomeSide { direction: f64 },
    /// Towards the edge until the switch reads as on the home side.
    SeekEdge { direction: f64, speed: Speed },
    /// On until the next index pulse.
    SeekIndex { direction: f64 },
    /// Back (or on) to the index pulse passed, to come to rest on it.
    Approach { home_counts: i64 },
    /// Ramping down to a standstill and holding there: before any start, once attained, after
    /// a halt or an interruption.
    Hold,
}

/// Within this of the index pulse (counts) and slower than [`SETTLED_COUNTS_S`], the joint
/// rests on it.
const SETTLED_COUNTS: f64 = 0.5;
/// Slower than a count in 50 ms: at rest (counts/s).
const SETTLED_COUNTS_S: f64 = 20.0;

/// The position and velocity the loop follows (counts, counts/s).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Profile {
    position_counts: f64,
    velocity_counts_s: f64,
}

impl Profile {
    /// Ramps the velocity towards `velocity_counts_s` at `acceleration`, and moves on at it.
    fn jog(&mut self, velocity_counts_s: f64, acceleration_counts_s2: f64, dt_s: f64) {
        let step = acceleration_counts_s2 * dt_s;
        self.velocity_counts_s += (velocity_counts_s - self.velocity_counts_s).clamp(-step, step);
        self.position_counts += self.velocity_counts_s * dt_s;
    }

    /// Towards `target_counts` at up to `speed_counts_s`, braking at `acceleration` to stop on
    /// it; true once stopped there.
    fn approach(&mut self, target_counts: f64, speed_counts_s: f64, acceleration_counts_s2: f64, dt_s: f64) -> bool {
        let gap = target_counts - self.position_counts;
        let step = acceleration_counts_s2 * dt_s;
        // The speed from which braking by `step` a cycle covers `gap` exactly: the discrete
        // braking curve, `v²/2a + v dt/2 = gap`, which lands on the target at the speed `step`.
        let braking = 0.5 * (-step + (step * step + 8.0 * acceleration_counts_s2 * gap.abs()).sqrt());
        self.jog(gap.signum() * speed_counts_s.min(braking), acceleration_counts_s2, dt_s);
        let passed = (target_counts - self.position_counts) * gap <= 0.0;
        // Stop on the target when reaching it at the curve's end (a margin for a cycle time
        // that varies); faster, overshoot and come back.
        if passed && self.velocity_counts_s.abs() <= 2.0 * step {
            *self = Profile { position_counts: target_counts, velocity_counts_s: 0.0 };
        }
        *self == Profile { position_counts: target_counts, velocity_counts_s: 0.0 }
    }
}

/// The loop, from its first cycle in homing mode.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Motion {
    stage: Stage,
    reference: Profile,
    torque_nm: f64,
}

/// Homing mode's procedure, its result, and the sensors it uses.
#[derive(Debug, Clone, PartialEq)]
pub struct Homing {
    params: HomingParams,
    index_spacing_counts: i64,
    /// The joint at the loop's last cycle (counts), to see an index pulse pass.
    last_counts: Option<f64>,
    /// Homing attained (statusword bit 12): the position is referenced, until a new start.
    attained: bool,
    /// The last start failed (bit 13).
    error: bool,
    /// A start the controlword asked for, taken up at the loop's next cycle (where the joint is
    /// known).
    pending: Option<Method>,
    motion: Option<Motion>,
}

impl Homing {
    /// Not homed, with the index pulses `index_spacing_counts` (one motor revolution) apart.
    pub fn new(params: HomingParams, index_spacing_counts: i64) -> Self {
        Homing {
            params,
            index_spacing_counts,
            last_counts: None,
            attained: false,
            error: false,
            pending: None,
            motion: None,
        }
    }

    /// Controlword bit 4's rising edge with homing method `code` (0x6098): the procedure starts
    /// at the loop's next cycle; without a method (0), or with 3 or 4 and no switch wired, it
    /// fails at once.
    pub fn start(&mut self, code: i64) {
        let needs_switch = |m: &Method| matches!(m, Method::SwitchAndIndex { .. });
        let method = Method::of(code).filter(|m| !needs_switch(m) || self.params.home_switch_counts.is_some());
        (self.attained, self.error, self.pending) = (false, method.is_none(), method);
    }

    /// Halt (bit 8) or bit 4 cleared: a procedure under way ramps down and holds, not attained.
    pub fn interrupt(&mut self) {
        self.pending = None;
        if let Some(motion) = &mut self.motion {
            motion.stage = Stage::Hold;
        }
    }

    /// The drive left homing mode (another mode, or not Operation Enabled), or enters it: a
    /// procedure under way ends unattained, and the loop starts afresh at its next cycle.
    pub fn leave(&mut self) {
        (self.pending, self.motion) = (None, None);
    }

    /// A cycle of the drive outside homing mode, the joint at `position_counts`: the loop is
    /// off, the sensors still read.
    pub fn idle(&mut self, position_counts: f64) {
        self.leave();
        self.last_counts = Some(position_counts);
    }

    /// Whether the home switch was active at the last cycle.
    pub fn home_switch_active(&self) -> bool {
        self.last_counts.is_some_and(|x| self.switch_active(x))
    }

    fn switch_active(&self, position_counts: f64) -> bool {
        self.params.home_switch_counts.is_some_and(|edge| position_counts >= edge)
    }

    /// The index pulse the joint passed in `direction` from `from` to `to` (counts), if any.
    fn index_passed(&self, from: f64, to: f64, direction: f64) -> Option<i64> {
        let phase = i64::from(self.params.index_phase_counts);
        let period = |x: f64| ((x - phase as f64) / self.index_spacing_counts as f64).floor() as i64;
        let (before, after) = (period(from), period(to));
        let passed =
            if direction > 0.0 { (after > before).then_some(before + 1) } else { (after < before).then_some(before) };
        passed.map(|k| phase + k * self.index_spacing_counts)
    }

    /// The torque of the loop's last cycle (N m); zero before its first.
    pub fn torque_nm(&self) -> f64 {
        self.motion.map_or(0.0, |m| m.torque_nm)
    }

    /// Whether a procedure is under way (started, moving, or ramping down after a halt).
    fn running(&self) -> bool {
        self.pending.is_some()
            || self.motion.is_some_and(|m| m.stage != Stage::Hold || m.reference.velocity_counts_s != 0.0)
    }

    /// Statusword bits 10 (target reached: not running), 12 (homing attained) and 13 (homing
    /// error), `enabled` in Operation Enabled (elsewhere nothing runs).
    pub fn status_bits(&self, enabled: bool) -> u16 {
        let running = enabled && self.running();
        u16::from(!running) << 10 | u16::from(self.attained) << 12 | u16::from(self.error) << 13
    }

    /// One cycle of the loop in homing mode, the joint at `joint`, for `dt_s`: returns the home
    /// position (joint counts) at the cycle homing is attained.
    pub fn cycle(&mut self, joint: Joint, settings: &Settings, dt_s: f64) -> Option<i64> {
        let x = joint.position_counts;
        let previous = self.last_counts.replace(x).unwrap_or(x);
        let mut motion = self.motion.unwrap_or(Motion {
            stage: Stage::Hold,
            reference: Profile { position_counts: x, velocity_counts_s: joint.velocity_counts_s },
            torque_nm: 0.0,
        });
        let mut home = None;
        if let Some(method) = self.pending.take() {
            motion.stage = self.first_stage(method, x);
            if method == Method::CurrentPosition {
                home = Some(x.floor() as i64);
            }
        }
        motion.stage = self.next_stage(motion.stage, previous, x);
        let Settings { switch_speed_counts_s: fast, index_speed_counts_s: slow, acceleration_counts_s2: a, .. } =
            *settings;
        let speed = |s: Speed| if s == Speed::Switch { fast } else { slow };
        match motion.stage {
            Stage::LeaveHomeSide { direction } => motion.reference.jog(-direction * fast, a, dt_s),
            Stage::SeekEdge { direction, speed: s } => motion.reference.jog(direction * speed(s), a, dt_s),
            Stage::SeekIndex { direction } => motion.reference.jog(direction * slow, a, dt_s),
            Stage::Approach { home_counts } => {
                let arrived = motion.reference.approach(home_counts as f64, slow, a, dt_s);
                let error = home_counts as f64 - x;
                if arrived && error.abs() <= SETTLED_COUNTS && joint.velocity_counts_s.abs() <= SETTLED_COUNTS_S {
                    (motion.stage, home) = (Stage::Hold, Some(home_counts));
                }
            }
            Stage::Hold => motion.reference.jog(0.0, a, dt_s),
        }
        motion.torque_nm = loop_torque_nm(&motion.reference, joint, settings);
        self.motion = Some(motion);
        self.attained |= home.is_some();
        home
    }

    /// Where `method` starts with the joint at `x`.
    fn first_stage(&self, method: Method, x: f64) -> Stage {
        match method {
            Method::SwitchAndIndex { direction } if self.switch_active(x) == (direction > 0.0) => {
                Stage::LeaveHomeSide { direction }
            }
            Method::SwitchAndIndex { direction } => Stage::SeekEdge { direction, speed: Speed::Switch },
            Method::Index { direction } => Stage::SeekIndex { direction },
            Method::CurrentPosition => Stage::Hold,
        }
    }

    /// The stage after the joint moved from `from` to `to` in `stage`.
    fn next_stage(&self, stage: Stage, from: f64, to: f64) -> Stage {
        let on_home_side = |direction: f64| self.switch_active(to) == (direction > 0.0);
        match stage {
            // Back over the edge after a reversal: slowly, the index pulse follows.
            Stage::LeaveHomeSide { direction } if !on_home_side(direction) => {
                Stage::SeekEdge { direction, speed: Speed::Index }
            }
            Stage::SeekEdge { direction, .. } if on_home_side(direction) => Stage::SeekIndex { direction },
            Stage::SeekIndex { direction } => match self.index_passed(from, to, direction) {
                Some(home_counts) => Stage::Approach { home_counts },
                None => stage,
            },
            stage => stage,
        }
    }
}

/// The drive's position loop on the reference, with the velocity loop's damping, within max
/// torque (N m).
fn loop_torque_nm(reference: &Profile, joint: Joint, settings: &Settings) -> f64 {
    let stiffness = settings.stiffness_nm_per_count * (reference.position_counts - joint.position_counts);
    let damping = settings.damping_nm_per_count_s * (reference.velocity_counts_s - joint.velocity_counts_s);
    (stiffness + damping).clamp(-settings.max_torque_nm, settings.max_torque_nm)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn homing(phase: u32) -> Homing {
        let params =
            HomingParams { home_switch_counts: Some(1000.0), index_phase_counts: phase, stiffness_nm_per_rad: 1.0 };
        Homing::new(params, 4096)
    }

    #[test]
    fn the_reference_stops_exactly_on_its_target_whichever_way_it_comes() {
        for (from, velocity) in [(0.0, 0.0), (0.0, 5000.0), (3000.0, 8000.0), (-20.0, -9000.0), (999.9, 0.0)] {
            let mut profile = Profile { position_counts: from, velocity_counts_s: velocity };
            let mut cycles = 0;
            while !profile.approach(1000.0, 4000.0, 1e5, 1e-4) {
                assert!(profile.velocity_counts_s.abs() <= 8000f64.max(velocity.abs()) + 10.0);
                cycles += 1;
                assert!(cycles < 100_000, "from {from} at {velocity}: {profile:?}");
            }
            assert_eq!(profile, Profile { position_counts: 1000.0, velocity_counts_s: 0.0 });
        }
    }

    #[test]
    fn index_pulses_are_seen_passing_in_the_direction_of_travel_only() {
        let h = homing(100);
        assert_eq!(h.index_passed(99.5, 100.0, 1.0), Some(100));
        assert_eq!(h.index_passed(4195.0, 4197.0, 1.0), Some(4196));
        assert_eq!(h.index_passed(100.5, 99.5, -1.0), Some(100));
        assert_eq!(h.index_passed(-3995.5, -3996.5, -1.0), Some(-3996));
        assert_eq!(h.index_passed(100.5, 99.5, 1.0), None, "passed backwards");
        assert_eq!(h.index_passed(101.0, 4000.0, 1.0), None);
        assert!(!h.switch_active(999.9) && h.switch_active(1000.0));
    }

    #[test]
    fn a_start_without_a_method_or_a_switch_fails_at_once() {
        let mut h = homing(0);
        h.start(0);
        assert_eq!(h.status_bits(true), 1 << 10 | 1 << 13);
        let mut no_switch = Homing::new(HomingParams { home_switch_counts: None, ..h.params }, 4096);
        no_switch.start(4);
        assert_eq!(no_switch.status_bits(true), 1 << 10 | 1 << 13);
        no_switch.start(34);
        assert_eq!(no_switch.status_bits(true), 0, "under way");
        assert_eq!(no_switch.status_bits(false), 1 << 10, "nothing runs outside Operation Enabled");
    }
}
