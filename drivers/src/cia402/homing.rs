//! CiA 402 homing mode (modes of operation 6): what the master configures for a drive whose
//! incremental encoder does not know where it is at power-on, and the objects and bits the
//! homing run uses. The run itself is the master's ([`Master::start_homing`](crate::Master::start_homing)).

use super::scaling::{PositionScale, ScaleError};
use crate::canopen::sdo::ObjectAddr;

/// Modes of operation 0x6060 = 6: homing.
pub const MODE_HOMING: i8 = 6;
/// Homing method 0x6098.
pub const HOMING_METHOD: ObjectAddr = ObjectAddr::new(0x6098, 0);
/// Homing speeds 0x6099: :01 during the search for the switch, :02 for the index.
pub const HOMING_SPEEDS: u16 = 0x6099;
/// Homing acceleration 0x609A.
pub const HOMING_ACCELERATION: ObjectAddr = ObjectAddr::new(0x609A, 0);
/// Home offset 0x607C: the position actual value the drive sets at its home position.
pub const HOME_OFFSET: ObjectAddr = ObjectAddr::new(0x607C, 0);
/// Controlword bit 4 in homing mode: homing operation start (on its rising edge).
pub const HOMING_START: u16 = 1 << 4;
/// Statusword bit 10 in homing mode: target reached (homing ended, or halted).
pub const TARGET_REACHED: u16 = 1 << 10;
/// Statusword bit 12 in homing mode: homing attained.
pub const HOMING_ATTAINED: u16 = 1 << 12;
/// Statusword bit 13 in homing mode: homing error.
pub const HOMING_ERROR: u16 = 1 << 13;

/// A joint's homing in SI units, as configured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HomingSpec {
    /// The method 0x6098 (CiA 402: e.g. 3 or 4, positive home switch and index pulse; 33 or 34,
    /// the index pulse; 37, the current position).
    pub method: i8,
    /// Joint speed while the drive searches for its home switch (rad/s, > 0).
    pub switch_speed_rad_s: f64,
    /// Joint speed while it searches for the index pulse (rad/s, > 0).
    pub zero_speed_rad_s: f64,
    /// Its acceleration (rad/s², > 0).
    pub acceleration_rad_s2: f64,
    /// The joint angle at the home position (rad): the drive then reads its count there.
    pub home_rad: f64,
}

/// A joint's homing in the drive's units: what the master writes at bring-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Homing {
    /// 0x6098.
    pub method: i8,
    /// 0x6099:01 (counts/s).
    pub switch_speed_counts_s: u32,
    /// 0x6099:02 (counts/s).
    pub zero_speed_counts_s: u32,
    /// 0x609A (counts/s²).
    pub acceleration_counts_s2: u32,
    /// 0x607C (counts).
    pub home_offset_counts: i32,
}

impl Homing {
    /// `spec` in the units of `position`.
    pub fn new(spec: &HomingSpec, position: &PositionScale) -> Result<Homing, ScaleError> {
        let speed = |rad_s: f64| {
            let counts = position.velocity_to_counts(rad_s)?.unsigned_abs();
            if rad_s > 0.0 && counts > 0 {
                Ok(counts)
            } else {
                Err(ScaleError::InvalidParameter("a homing speed must be positive and at least one count/s"))
            }
        };
        Ok(Homing {
            method: spec.method,
            switch_speed_counts_s: speed(spec.switch_speed_rad_s)?,
            zero_speed_counts_s: speed(spec.zero_speed_rad_s)?,
            acceleration_counts_s2: position.acceleration_to_counts(spec.acceleration_rad_s2)?,
            home_offset_counts: position.to_counts(spec.home_rad)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::Direction;

    #[test]
    fn a_homing_is_written_in_the_drives_counts() {
        // 131 072 counts per motor revolution, gear 8: 1 048 576 counts per joint revolution.
        let position = PositionScale::geared(131_072, 8.0, 0, Direction::Reversed).unwrap();
        let tau = std::f64::consts::TAU;
        let spec = HomingSpec {
            method: 3,
            switch_speed_rad_s: tau / 8.0,
            zero_speed_rad_s: tau / 64.0,
            acceleration_rad_s2: tau,
            home_rad: tau / 4.0,
        };
        let h = Homing::new(&spec, &position).unwrap();
        assert_eq!(
            (h.switch_speed_counts_s, h.zero_speed_counts_s, h.acceleration_counts_s2),
            (131_072, 16_384, 1_048_576)
        );
        assert_eq!(h.home_offset_counts, -262_144, "a reversed encoder counts down");
        for bad in [0.0, -1.0, f64::NAN, 1e-9] {
            assert!(Homing::new(&HomingSpec { zero_speed_rad_s: bad, ..spec }, &position).is_err(), "{bad}");
        }
    }
}
