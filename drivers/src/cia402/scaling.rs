//! Unit scaling between drive units and SI: encoder counts ↔ rad, ‰ of rated torque ↔ N m,
//! at the joint. A drive sees its motor: on a geared joint (`gear_ratio` motor revolutions per
//! joint revolution) one joint revolution is `gear_ratio` times the motor encoder's counts per
//! revolution, and a joint torque is `gear_ratio` times the motor's (losses in the gear are the
//! DOB's to compensate).
//!
//! Conversions to drive units round to the nearest unit and fail with [`ScaleError`] when the
//! result does not fit or exceeds the configured limit; nothing wraps or saturates silently.

use std::f64::consts::TAU;

use thiserror::Error;

/// A scaling failure.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
#[non_exhaustive]
pub enum ScaleError {
    /// The input is NaN or infinite.
    #[error("{quantity} is not finite")]
    NotFinite {
        /// What was being converted.
        quantity: &'static str,
    },
    /// The input converts to a value outside the representable or permitted range.
    #[error("{quantity} {value} {unit} is outside [{min}, {max}] {unit}")]
    OutOfRange {
        /// What was being converted.
        quantity: &'static str,
        /// The input.
        value: f64,
        /// Lowest permitted input.
        min: f64,
        /// Highest permitted input.
        max: f64,
        /// The unit of the input.
        unit: &'static str,
    },
    /// The scaling parameters themselves are invalid.
    #[error("invalid scaling: {0}")]
    InvalidParameter(&'static str),
}

/// Whether positive drive counts are positive joint angles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Direction {
    /// Counts and radians increase together.
    #[default]
    Normal,
    /// The encoder counts the other way.
    Reversed,
}

impl Direction {
    const fn sign(self) -> i64 {
        match self {
            Direction::Normal => 1,
            Direction::Reversed => -1,
        }
    }
}

/// Encoder counts (0x6064, 0x606C) ↔ joint radians.
///
/// A 2^20-count encoder that reads 1000 at the joint's zero and counts down as the angle grows:
///
/// ```
/// use scarad_drivers::cia402::{Direction, PositionScale};
/// let scale = PositionScale::new(1 << 20, 1000, Direction::Reversed).unwrap();
/// assert_eq!(scale.to_rad(1000), 0.0);
/// // A quarter turn forward is 2^18 counts down from the offset.
/// assert_eq!(scale.to_counts(std::f64::consts::FRAC_PI_2).unwrap(), 1000 - (1 << 18));
/// assert!((scale.to_rad(1000 - (1 << 18)) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
/// // One count per second backwards is a positive joint speed.
/// assert!(scale.velocity_to_rad_s(-1) > 0.0);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionScale {
    /// Counts per joint revolution: the motor encoder's per motor revolution times the gear.
    counts_per_joint_rev: f64,
    offset: i32,
    direction: Direction,
}

/// The largest gear ratio a scale takes (motor revolutions per joint revolution).
pub const MAX_GEAR_RATIO: f64 = 10_000.0;

/// A gear ratio a scale takes: finite, positive (a reversing gear is a [`Direction`]) and at
/// most [`MAX_GEAR_RATIO`].
fn check_gear(gear_ratio: f64) -> Result<(), ScaleError> {
    if gear_ratio.is_finite() && gear_ratio > 0.0 && gear_ratio <= MAX_GEAR_RATIO {
        Ok(())
    } else {
        Err(ScaleError::InvalidParameter("gear ratio not in (0, 10000]"))
    }
}

impl PositionScale {
    /// A direct drive: `counts_per_rev` encoder counts per joint revolution (> 0); `offset` is
    /// the count reading at 0 rad.
    pub fn new(counts_per_rev: u32, offset: i32, direction: Direction) -> Result<Self, ScaleError> {
        Self::geared(counts_per_rev, 1.0, offset, direction)
    }

    /// A motor encoder of `counts_per_motor_rev` (> 0) behind a gear of `gear_ratio` motor
    /// revolutions per joint revolution (in (0, [`MAX_GEAR_RATIO`]]); `offset` is the count
    /// reading at 0 rad.
    ///
    /// ```
    /// use scarad_drivers::cia402::{Direction, PositionScale};
    /// // 10 000 counts per motor revolution (2500 lines, quadrature) behind a 50:1 gear.
    /// let scale = PositionScale::geared(10_000, 50.0, 0, Direction::Normal).unwrap();
    /// assert_eq!(scale.to_counts(std::f64::consts::TAU).unwrap(), 500_000);
    /// ```
    pub fn geared(
        counts_per_motor_rev: u32,
        gear_ratio: f64,
        offset: i32,
        direction: Direction,
    ) -> Result<Self, ScaleError> {
        if counts_per_motor_rev == 0 {
            return Err(ScaleError::InvalidParameter("zero counts per revolution"));
        }
        check_gear(gear_ratio)?;
        Ok(Self { counts_per_joint_rev: f64::from(counts_per_motor_rev) * gear_ratio, offset, direction })
    }

    /// Encoder counts per joint revolution.
    pub fn counts_per_joint_rev(&self) -> f64 {
        self.counts_per_joint_rev
    }

    fn rad_per_count(&self) -> f64 {
        TAU / self.counts_per_joint_rev
    }

    /// Joint angle in rad of a position reading.
    pub fn to_rad(&self, counts: i32) -> f64 {
        let rel = (i64::from(counts) - i64::from(self.offset)) * self.direction.sign();
        rel as f64 * self.rad_per_count()
    }

    /// The position reading for a joint angle, rounded to the nearest count.
    pub fn to_counts(&self, rad: f64) -> Result<i32, ScaleError> {
        let rel = to_units("position", rad, self.rad_per_count())?;
        let counts = self.offset as f64 + rel * self.direction.sign() as f64;
        fit_i32(counts).ok_or_else(|| {
            // The angles that map into i32, whichever way the encoder counts.
            let a = self.to_rad(i32::MIN);
            let b = self.to_rad(i32::MAX);
            ScaleError::OutOfRange { quantity: "position", value: rad, min: a.min(b), max: a.max(b), unit: "rad" }
        })
    }

    /// The offset (the count at 0 rad) with which position reading `counts` is joint angle
    /// `rad` (rounded to the nearest count): teaching an absolute encoder's zero.
    pub fn offset_for(&self, counts: i32, rad: f64) -> Result<i32, ScaleError> {
        let rel = to_units("position", rad, self.rad_per_count())?;
        let offset = f64::from(counts) - rel * self.direction.sign() as f64;
        fit_i32(offset).ok_or(ScaleError::OutOfRange {
            quantity: "zero offset",
            value: offset,
            min: f64::from(i32::MIN),
            max: f64::from(i32::MAX),
            unit: "counts",
        })
    }

    /// This scale with the zero at `offset` counts.
    pub fn with_offset(self, offset: i32) -> Self {
        Self { offset, ..self }
    }

    /// Joint velocity in rad/s of a velocity reading in counts/s.
    pub fn velocity_to_rad_s(&self, counts_per_s: i32) -> f64 {
        (i64::from(counts_per_s) * self.direction.sign()) as f64 * self.rad_per_count()
    }

    /// The velocity in counts/s for a joint velocity, rounded to the nearest count/s.
    pub fn velocity_to_counts(&self, rad_s: f64) -> Result<i32, ScaleError> {
        let v = to_units("velocity", rad_s, self.rad_per_count())? * self.direction.sign() as f64;
        fit_i32(v).ok_or_else(|| {
            let lim = self.velocity_to_rad_s(i32::MAX);
            ScaleError::OutOfRange { quantity: "velocity", value: rad_s, min: -lim, max: lim, unit: "rad/s" }
        })
    }

    /// An acceleration magnitude in counts/s² (e.g. quick stop deceleration 0x6085, UNSIGNED32),
    /// rounded; it must be positive and fit.
    pub fn acceleration_to_counts(&self, rad_s2: f64) -> Result<u32, ScaleError> {
        let a = to_units("acceleration", rad_s2, self.rad_per_count())?;
        if a >= 1.0 && a <= f64::from(u32::MAX) {
            return Ok(a as u32);
        }
        let per_count = self.rad_per_count();
        Err(ScaleError::OutOfRange {
            quantity: "acceleration",
            value: rad_s2,
            min: 0.5 * per_count,
            max: f64::from(u32::MAX) * per_count,
            unit: "rad/s²",
        })
    }
}

/// Torque in ‰ of rated torque (0x6071, 0x6077) ↔ N m at the joint, limited by max torque
/// 0x6072.
///
/// Joint 1 of the reference arm: 50 N m rated (0x6076 = 50 000 mN m), 2300 ‰ max torque:
///
/// ```
/// use scarad_drivers::cia402::TorqueScale;
/// let scale = TorqueScale::new(50_000, 2300).unwrap();
/// assert!((scale.limit_nm() - 115.0).abs() < 1e-9);
/// assert_eq!(scale.to_permille(-12.5).unwrap(), -250);
/// assert!((scale.to_nm(-250) + 12.5).abs() < 1e-12);
/// // Beyond the drive's own clip is an error, not a silent saturation.
/// assert!(scale.to_permille(116.0).is_err());
/// // A 1.27 N m motor behind a 50:1 gear, limited to 115 N m at the joint: 1811 ‰.
/// let geared = TorqueScale::for_joint_limit(1_270, 50.0, 115.0).unwrap();
/// assert_eq!(geared.max_permille(), 1811);
/// assert!((geared.to_nm(1000) - 63.5).abs() < 1e-9);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorqueScale {
    rated_mnm: u32,
    max_permille: u16,
    gear_ratio: f64,
    /// The joint limit asked for (N m): [`TorqueScale::limit_nm`] is it rounded down to a ‰.
    asked_limit_nm: f64,
}

impl TorqueScale {
    /// A direct drive: `rated_mnm` is object 0x6076 (rated torque, mN m, > 0); `max_permille`
    /// object 0x6072 (max torque, ‰ of rated, at most `i16::MAX` since target torque is an
    /// i16).
    pub fn new(rated_mnm: u32, max_permille: u16) -> Result<Self, ScaleError> {
        if rated_mnm == 0 {
            return Err(ScaleError::InvalidParameter("zero rated torque"));
        }
        if max_permille > i16::MAX as u16 {
            return Err(ScaleError::InvalidParameter("max torque above i16::MAX per mille"));
        }
        let asked_limit_nm = f64::from(max_permille) * f64::from(rated_mnm) * 1e-6;
        Ok(Self { rated_mnm, max_permille, gear_ratio: 1.0, asked_limit_nm })
    }

    /// A motor of rated torque `rated_mnm` (0x6076, mN m, > 0) behind a gear of `gear_ratio`,
    /// with the largest max torque 0x6072 (whole ‰) that keeps the joint within `limit_nm`
    /// (> 0, at least 1 ‰ and at most `i16::MAX` ‰ of the rated torque at the joint).
    pub fn for_joint_limit(rated_mnm: u32, gear_ratio: f64, limit_nm: f64) -> Result<Self, ScaleError> {
        check_gear(gear_ratio)?;
        if rated_mnm == 0 {
            return Err(ScaleError::InvalidParameter("zero rated torque"));
        }
        let permille = limit_nm / (f64::from(rated_mnm) * 1e-6 * gear_ratio);
        if !(permille >= 1.0 && permille < f64::from(i16::MAX) + 1.0) {
            let rated_at_joint = f64::from(rated_mnm) * 1e-3 * gear_ratio;
            return Err(ScaleError::OutOfRange {
                quantity: "torque limit",
                value: limit_nm,
                min: rated_at_joint * 1e-3,
                max: rated_at_joint * f64::from(i16::MAX) * 1e-3,
                unit: "N m",
            });
        }
        Ok(Self { rated_mnm, max_permille: permille.floor() as u16, gear_ratio, asked_limit_nm: limit_nm })
    }

    /// The same joint limit for a drive whose rated torque turned out to be `rated_mnm`.
    pub fn with_rated(&self, rated_mnm: u32) -> Result<Self, ScaleError> {
        Self::for_joint_limit(rated_mnm, self.gear_ratio, self.asked_limit_nm)
    }

    /// Rated torque 0x6076 in mN m.
    pub const fn rated_mnm(&self) -> u32 {
        self.rated_mnm
    }

    /// Max torque 0x6072 in ‰ of rated.
    pub const fn max_permille(&self) -> u16 {
        self.max_permille
    }

    fn nm_per_permille(&self) -> f64 {
        f64::from(self.rated_mnm) * 1e-6 * self.gear_ratio
    }

    /// The drive's torque limit at the joint in N m (symmetric).
    pub fn limit_nm(&self) -> f64 {
        f64::from(self.max_permille) * self.nm_per_permille()
    }

    /// N m at the joint of a torque in ‰ of rated.
    pub fn to_nm(&self, permille: i16) -> f64 {
        f64::from(permille) * self.nm_per_permille()
    }

    /// The target torque in ‰ of rated for `nm`, rounded; an error beyond ± max torque
    /// (the controller clips before commanding, so it knows the applied torque).
    pub fn to_permille(&self, nm: f64) -> Result<i16, ScaleError> {
        let p = to_units("torque", nm, self.nm_per_permille())?;
        if p.abs() > f64::from(self.max_permille) {
            let lim = self.limit_nm();
            return Err(ScaleError::OutOfRange { quantity: "torque", value: nm, min: -lim, max: lim, unit: "N m" });
        }
        // |p| <= max_permille <= i16::MAX, checked above and in `new`.
        Ok(p as i16)
    }
}

// `value / per_unit` rounded to the nearest integer (ties away from zero), as f64.
fn to_units(quantity: &'static str, value: f64, per_unit: f64) -> Result<f64, ScaleError> {
    if !value.is_finite() {
        return Err(ScaleError::NotFinite { quantity });
    }
    Ok((value / per_unit).round())
}

fn fit_i32(x: f64) -> Option<i32> {
    (x >= f64::from(i32::MIN) && x <= f64::from(i32::MAX)).then_some(x as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_offset_direction_and_rounding() {
        let s = PositionScale::new(4096, 1000, Direction::Reversed).unwrap();
        assert_eq!(s.to_rad(1000), 0.0);
        assert!((s.to_rad(0) - TAU * 1000.0 / 4096.0).abs() < 1e-12);
        assert_eq!(s.to_counts(TAU / 4.0), Ok(1000 - 1024));
        // 0.6 count rounds up, 0.4 rounds down.
        assert_eq!(s.to_counts(-0.6 * TAU / 4096.0), Ok(1001));
        assert_eq!(s.to_counts(-0.4 * TAU / 4096.0), Ok(1000));
        assert!(matches!(s.to_counts(f64::NAN), Err(ScaleError::NotFinite { .. })));
        assert!(matches!(s.to_counts(1e9), Err(ScaleError::OutOfRange { .. })));
        assert!(PositionScale::new(0, 0, Direction::Normal).is_err());
    }

    #[test]
    fn a_taught_offset_reads_the_taught_angle_at_the_taught_count() {
        for direction in [Direction::Normal, Direction::Reversed] {
            let s = PositionScale::geared(131_072, 8.0, 12_345, direction).unwrap();
            for (counts, rad) in [(0, 0.0), (-7_000_000, 1.25), (2_000_000_000, -2.5), (77, 1e-7)] {
                let taught = s.with_offset(s.offset_for(counts, rad).unwrap());
                assert!((taught.to_rad(counts) - rad).abs() <= 0.5 * s.rad_per_count(), "{direction:?} {counts} {rad}");
                assert_eq!(taught.to_counts(rad), Ok(counts));
            }
        }
        let s = PositionScale::new(1 << 20, 0, Direction::Normal).unwrap();
        assert!(matches!(s.offset_for(i32::MAX, -1.0), Err(ScaleError::OutOfRange { .. })));
        assert!(matches!(s.offset_for(0, f64::NAN), Err(ScaleError::NotFinite { .. })));
    }

    #[test]
    fn acceleration_is_a_positive_magnitude_in_counts() {
        let s = PositionScale::new(4096, 1000, Direction::Reversed).unwrap();
        // 2π rad/s² is one revolution per s², whichever way the encoder counts.
        assert_eq!(s.acceleration_to_counts(TAU), Ok(4096));
        assert_eq!(s.acceleration_to_counts(0.6 * TAU / 4096.0), Ok(1));
        for bad in [0.0, -1.0, 0.4 * TAU / 4096.0, 1e12] {
            assert!(matches!(s.acceleration_to_counts(bad), Err(ScaleError::OutOfRange { .. })), "{bad}");
        }
        assert!(matches!(s.acceleration_to_counts(f64::INFINITY), Err(ScaleError::NotFinite { .. })));
    }

    #[test]
    fn torque_limit_is_an_error_not_a_clip() {
        // 50 N m rated, 2300 per mille max = 115 N m (joint 1 of the reference arm).
        let t = TorqueScale::new(50_000, 2300).unwrap();
        assert!((t.limit_nm() - 115.0).abs() < 1e-9);
        assert_eq!(t.to_permille(10.0), Ok(200));
        assert_eq!(t.to_permille(-0.026), Ok(-1));
        assert_eq!(t.to_permille(115.0), Ok(2300));
        assert!(matches!(t.to_permille(115.03), Err(ScaleError::OutOfRange { .. })));
        assert!((t.to_nm(-2300) + 115.0).abs() < 1e-9);
        assert!(TorqueScale::new(0, 1000).is_err());
        assert!(TorqueScale::new(1, 40_000).is_err());
    }

    #[test]
    fn a_gear_multiplies_the_counts_of_a_joint_revolution_and_the_torque_at_the_joint() {
        // 10 000 counts per motor revolution behind 50:1: a joint revolution is 500 000 counts,
        // and reads back, both ways round.
        for direction in [Direction::Normal, Direction::Reversed] {
            let s = PositionScale::geared(10_000, 50.0, -7, direction).unwrap();
            assert_eq!(s.counts_per_joint_rev(), 500_000.0);
            let sign = if direction == Direction::Normal { 1 } else { -1 };
            assert_eq!(s.to_counts(TAU / 4.0), Ok(-7 + sign * 125_000));
            assert!((s.to_rad(-7 + sign * 125_000) - TAU / 4.0).abs() < 1e-12);
            assert!((s.velocity_to_rad_s(sign * 500_000) - TAU).abs() < 1e-12);
        }
        // A non-integer belt ratio.
        let belt = PositionScale::geared(4096, 3.5, 0, Direction::Normal).unwrap();
        assert_eq!(belt.to_counts(TAU), Ok(14_336));
        for bad in [0.0, -2.0, f64::NAN, f64::INFINITY, 1e5] {
            assert!(PositionScale::geared(4096, bad, 0, Direction::Normal).is_err(), "{bad}");
            assert!(TorqueScale::for_joint_limit(1000, bad, 10.0).is_err(), "{bad}");
        }
        // 1.27 N m rated behind 50:1, at most 115 N m at the joint: 1811 ‰ (114.999 N m).
        let t = TorqueScale::for_joint_limit(1_270, 50.0, 115.0).unwrap();
        assert_eq!((t.rated_mnm(), t.max_permille()), (1_270, 1811));
        assert!(t.limit_nm() <= 115.0 && t.limit_nm() > 115.0 - 0.0635);
        assert_eq!(t.to_permille(63.5), Ok(1000));
        assert!(matches!(t.to_permille(115.05), Err(ScaleError::OutOfRange { .. })));
        // The same limit on a drive that reports another rated torque: the ‰ follow.
        let read = t.with_rated(2_000).unwrap();
        assert_eq!((read.rated_mnm(), read.max_permille()), (2_000, 1150));
        // A limit that no whole ‰ of the rated torque can express.
        assert!(TorqueScale::for_joint_limit(1_270, 50.0, 0.01).is_err());
        assert!(TorqueScale::for_joint_limit(1_270, 50.0, 3000.0).is_err());
        assert!(TorqueScale::for_joint_limit(0, 50.0, 10.0).is_err());
    }
}
