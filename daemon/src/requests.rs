//! Motion requests from clients, validated before anything moves: inside the workspace, away
//! from singularities by the margin, inside the joint soft limits, speeds and accelerations
//! within the limits. A rejected request says why and changes nothing.
//!
//! A joint outside its soft limits (pushed there unpowered, or after the limits changed) may
//! only be moved back inside, by a recovery jog (LinuxCNC's limit override): no path, move or
//! identification starts from there.

use crate::config::Config;
use crate::messages::Command;
use crate::protocol::{IdentifyParams, JogParams, JogSpaceName, LineParams, MoveParams, PathParams};
use scarad_control::identify::{Identification, IdentifyError, IdentifySpec, EXCURSION_SAFETY};
use scarad_control::{
    Cartesian, ControllerConfig, Elbow, Jog, JogLimits, JogSpace, JointMove, JointVector, Mode, Motion, Path,
    PathMotion, PathSpec, TwoLink,
};
use std::f64::consts::PI;
use std::time::{Duration, Instant};

/// The speed scale of a move that gives none: the full limits.
const DEFAULT_SPEED_SCALE: f64 = 1.0;
/// The lease of a continuous jog that gives none (ms).
pub const DEFAULT_LEASE_MS: u64 = 300;

/// The default band of an identification (Hz): from where a 10 s run still averages nine
/// periods to where a 1 kHz cycle's sampling is still well resolved.
pub const DEFAULT_BAND_HZ: [f64; 2] = [2.0, 40.0];
/// The default duration of an identification (s).
pub const DEFAULT_IDENTIFY_S: f64 = 10.0;
/// The default amplitude as a fraction of the joint's torque limit: well above its Coulomb
/// friction on the reference arm (1.7 of 15 N m on joint 2), well inside the limits.
pub const DEFAULT_AMPLITUDE_FRACTION: f64 = 0.5;
/// A default band or amplitude adapted to fit the limits is this much inside them.
const DEFAULT_FIT_MARGIN: f64 = 0.9;
/// ... after at most this many adaptations.
const DEFAULT_FIT_TRIES: usize = 4;
/// An identification ends before its joint comes this close to a soft limit (rad, 1°).
const IDENTIFY_LIMIT_MARGIN_RAD: f64 = 0.017_453_292_519_943_295;
/// ... or goes further from its start than this fraction of the following-error limit.
const IDENTIFY_FOLLOWING_FRACTION: f64 = 0.8;

/// The limits and the arm geometry requests are checked against.
#[derive(Debug, Clone, Copy)]
pub struct Validator {
    kinematics: TwoLink,
    joint_min: JointVector<2>,
    joint_max: JointVector<2>,
    joint_speed: JointVector<2>,
    joint_accel: JointVector<2>,
    tip_speed: f64,
    tip_accel: f64,
    singularity_margin_rad: f64,
    following_error: JointVector<2>,
    /// Paths are planned for the controller's mode with its nominal model and limits.
    controller: ControllerConfig,
}

fn degrees(v: [f64; 2]) -> JointVector<2> {
    JointVector::<2>::new(v[0].to_radians(), v[1].to_radians())
}

/// The tip must be this close to a path's start for the path to be accepted (m).
const START_TOLERANCE_M: f64 = 1e-3;
/// Lines are checked at this spacing (m).
const LINE_CHECK_STEP_M: f64 = 1e-3;

impl Validator {
    /// From the daemon's configuration.
    pub fn new(config: &Config) -> Self {
        let l = &config.limits;
        Validator {
            kinematics: config.kinematics(),
            joint_min: degrees(l.joint_min_deg),
            joint_max: degrees(l.joint_max_deg),
            joint_speed: JointVector::from(l.joint_speed_rad_s),
            joint_accel: JointVector::from(l.joint_accel_rad_s2),
            tip_speed: l.tip_speed_m_s,
            tip_accel: l.tip_accel_m_s2,
            singularity_margin_rad: l.singularity_margin_deg.to_radians(),
            following_error: JointVector::from(l.following_error_rad),
            controller: config.controller_config(),
        }
    }

    /// The soft limits (rad).
    pub fn soft_limits(&self) -> (JointVector<2>, JointVector<2>) {
        (self.joint_min, self.joint_max)
    }

    /// Whether joint `j` at `angle` (rad) is outside its soft limits, and which way: the sign
    /// of the way back in (−1 above the upper limit, +1 below the lower one).
    fn way_back_in(&self, j: usize, angle: f64) -> Option<f64> {
        if angle > self.joint_max[j] {
            Some(-1.0)
        } else if angle < self.joint_min[j] {
            Some(1.0)
        } else {
            None
        }
    }

    fn outside_limits(&self, j: usize, angle: f64) -> String {
        format!(
            "joint {} at {:.2}° is outside its soft limits [{:.1}°, {:.1}°]",
            j + 1,
            angle.to_degrees(),
            self.joint_min[j].to_degrees(),
            self.joint_max[j].to_degrees()
        )
    }

    /// Refuses `q` outside the soft limits or the singularity margin; `what()` names it, and
    /// is only called for the error (a path names each millimetre it checks).
    fn check_configuration(&self, q: &JointVector<2>, what: impl FnOnce() -> String) -> Result<(), String> {
        if let Some(j) = (0..2).find(|&j| self.way_back_in(j, q[j]).is_some()) {
            return Err(format!("{}: {}", what(), self.outside_limits(j, q[j])));
        }
        self.kinematics
            .check_away_from_singularity(q, self.singularity_margin_rad)
            .map_err(|e| format!("{}: {e}", what()))
    }

    /// Refuses any motion but a recovery jog from `from` (rad) with a joint outside its soft
    /// limits, saying how to bring it back.
    pub fn check_inside(&self, from: &JointVector<2>) -> Result<(), String> {
        match (0..2).find_map(|j| self.way_back_in(j, from[j]).map(|sign| (j, sign))) {
            None => Ok(()),
            Some((j, sign)) => Err(format!(
                "{}: only a recovery jog back inside may move it: `scaractl jog --joint {} --velocity {}V --recover`",
                self.outside_limits(j, from[j]),
                j + 1,
                if sign < 0.0 { "-" } else { "" }
            )),
        }
    }

    /// The joint range a jog from `from` (rad) keeps to in `space`: the soft limits, widened to
    /// take in a joint outside them (which may then only move back in); in Cartesian space the
    /// elbow also stays the singularity margin away from 0 and ±π, in the half-turn it is in.
    fn jog_limits(&self, space: JogSpace, from: &JointVector<2>) -> JogLimits {
        let mut limits = JogLimits { min_rad: self.joint_min, max_rad: self.joint_max, decel_rad_s2: self.joint_accel };
        if space == JogSpace::Cartesian {
            let (half_turn, margin) = ((from[1] / PI).floor() * PI, self.singularity_margin_rad);
            limits.min_rad[1] = limits.min_rad[1].max(half_turn + margin);
            limits.max_rad[1] = limits.max_rad[1].min(half_turn + PI - margin);
        }
        limits.containing(from)
    }

    /// A joint-space move from `from` (the current setpoint, rad).
    pub fn move_to(&self, p: &MoveParams, from: &JointVector<2>) -> Result<Command, String> {
        self.check_inside(from)?;
        let scale = p.speed_scale.unwrap_or(DEFAULT_SPEED_SCALE);
        if !(scale > 0.0 && scale <= 1.0) {
            return Err(format!("speed_scale {scale} must be in (0, 1]"));
        }
        let target = match (p.joint, p.joint_deg, p.xy) {
            (Some(q), None, None) => JointVector::from(q),
            (None, Some(q), None) => degrees(q),
            (None, None, Some(xy)) => {
                self.kinematics.inverse(&Cartesian::from(xy), Elbow::of(from)).map_err(|e| format!("target: {e}"))?
            }
            _ => return Err("give exactly one of `joint`, `joint_deg` or `xy`".into()),
        };
        if target.iter().any(|v| !v.is_finite()) {
            return Err("the target must be finite".into());
        }
        self.check_configuration(&target, || "target".into())?;
        // The elbow moves linearly: it must not pass through 0 or ±180° on the way.
        if Elbow::of(&target) != Elbow::of(from) {
            return Err("the move would pass the elbow through a singularity (other elbow); not allowed".into());
        }
        let m = JointMove::new(*from, target, &(self.joint_speed * scale), &(self.joint_accel * scale))
            .map_err(|e| e.to_string())?;
        Ok(Command::Start(Motion::Joint(m)))
    }

    /// A line from the current tip, for the controller in `mode`.
    pub fn line(&self, p: &LineParams, from: &JointVector<2>, mode: Mode) -> Result<Command, String> {
        let start = self.kinematics.forward(from);
        let end = Cartesian::from(p.to);
        let path = PathParams {
            path: PathSpec::line(start, end - start, (end - start).norm(), Elbow::of(from)),
            speed_m_s: p.speed_m_s.unwrap_or(0.5 * self.tip_speed),
            accel_m_s2: p.accel_m_s2.unwrap_or(0.5 * self.tip_accel),
        };
        self.path(&path, from, mode)
    }

    /// A path starting where the tip is, planned for the controller in `mode`.
    pub fn path(&self, p: &PathParams, from: &JointVector<2>, mode: Mode) -> Result<Command, String> {
        self.check_inside(from)?;
        let path = p.path.build().map_err(|e| e.to_string())?;
        let elbow = p.path.elbow;
        let tip = self.kinematics.forward(from);
        let start = path.start();
        if (tip - start).norm() > START_TOLERANCE_M {
            return Err(format!(
                "the path starts at ({:.4}, {:.4}) m but the tip is at ({:.4}, {:.4}) m: move there first",
                start.x, start.y, tip.x, tip.y
            ));
        }
        if elbow != Elbow::of(from) {
            return Err(format!("the path is for elbow {:?} but the arm is elbow {:?}", elbow, Elbow::of(from)));
        }
        let motion = self.plan_route(path, elbow, p.speed_m_s, p.accel_m_s2, mode, &|s| {
            if s < path.length_m() {
                format!("at {s:.3} m along the path")
            } else {
                "end point".into()
            }
        })?;
        Ok(Command::Start(Motion::Path(motion)))
    }

    /// Checks `path`, followed on `elbow` at `speed_m_s` and `accel_m_s2`, against the limits
    /// and plans it for `mode`. The path's start is not checked against the arm's position:
    /// the caller knows where the arm will be. `at(s)` names the place at arc length `s` in
    /// an error (`s` = the length: the end point).
    pub fn plan_route(
        &self,
        path: Path,
        elbow: Elbow,
        speed_m_s: f64,
        accel_m_s2: f64,
        mode: Mode,
        at: &dyn Fn(f64) -> String,
    ) -> Result<PathMotion, String> {
        if !(speed_m_s > 0.0 && speed_m_s <= self.tip_speed && accel_m_s2 > 0.0 && accel_m_s2 <= self.tip_accel) {
            return Err(format!(
                "speed {speed_m_s} m/s and acceleration {accel_m_s2} m/s² must be positive and within the limits {} m/s \
                 and {} m/s²",
                self.tip_speed, self.tip_accel
            ));
        }
        // The end first: an unreachable target is named as such, not by what fails on the way.
        let length = path.length_m();
        let end = self.kinematics.inverse(&path.end(), elbow).map_err(|e| format!("{}: {e}", at(length)))?;
        self.check_configuration(&end, || at(length))?;
        let steps = (length / LINE_CHECK_STEP_M).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let s = length * k as f64 / steps as f64;
            let point = path.at(s);
            let q = self.kinematics.inverse(&point.position, elbow).map_err(|e| format!("{}: {e}", at(s)))?;
            self.check_configuration(&q, || at(s))?;
            // At the cruise speed, the joints turn at q'(s) ṡ = J⁻¹ p'(s) ṡ.
            if let Some(j_inv) = self.kinematics.jacobian(&q).try_inverse() {
                let rates = j_inv * point.tangent * speed_m_s;
                for j in 0..2 {
                    if rates[j].abs() > self.joint_speed[j] {
                        return Err(format!(
                            "{}: joint {} would turn at {:.2} rad/s, over its limit {:.2} rad/s; go slower",
                            at(s),
                            j + 1,
                            rates[j].abs(),
                            self.joint_speed[j]
                        ));
                    }
                }
            }
        }
        let config = ControllerConfig { mode, ..self.controller };
        PathMotion::plan(&config, path, elbow, speed_m_s, accel_m_s2).map_err(|e| e.to_string())
    }

    /// The arm's kinematics.
    pub fn kinematics(&self) -> &TwoLink {
        &self.kinematics
    }

    /// The tip's speed and acceleration limits (m/s, m/s²).
    pub fn tip_limits(&self) -> (f64, f64) {
        (self.tip_speed, self.tip_accel)
    }

    /// The controller's configuration (rates, nominal inertias, limits).
    pub fn controller(&self) -> &ControllerConfig {
        &self.controller
    }

    /// An identification of joint `p.joint` from `from` (the current setpoint, rad): the
    /// band measurable at the cycle rate, enough periods in the duration, the predicted
    /// excursion (on the configured nominal inertia) inside the soft limits and the
    /// following-error limit.
    pub fn identify(&self, p: &IdentifyParams, from: &JointVector<2>) -> Result<Identification, String> {
        self.check_inside(from)?;
        let j = match p.joint {
            1 | 2 => usize::from(p.joint - 1),
            other => return Err(format!("joint {other}: there are joints 1 and 2")),
        };
        let c = &self.controller;
        let limit = c.torque_limit_nm[j];
        let reach = IDENTIFY_FOLLOWING_FRACTION * self.following_error[j];
        let allowed_rad = [
            (self.joint_min[j] + IDENTIFY_LIMIT_MARGIN_RAD).max(from[j] - reach),
            (self.joint_max[j] - IDENTIFY_LIMIT_MARGIN_RAD).min(from[j] + reach),
        ];
        let spec = IdentifySpec {
            joint: j,
            start: *from,
            band_hz: p.band_hz.unwrap_or(DEFAULT_BAND_HZ),
            peak_torque_nm: p.amplitude_nm.unwrap_or(DEFAULT_AMPLITUDE_FRACTION * limit),
            duration_s: p.duration_s.unwrap_or(DEFAULT_IDENTIFY_S),
            sample_rate_hz: c.pd_rate_hz,
            inertia_guess_kgm2: c.dob.nominal_inertia_kgm2[j],
            torque_limit_nm: limit,
            allowed_rad,
        };
        // A default that does not fit is adapted: the excursion goes about as the amplitude over
        // the square of the lower edge. The edge goes up rather than the amplitude down, which
        // would leave the joint's Coulomb friction dominant.
        let mut spec = spec;
        let mut result = Identification::new(&spec);
        for _ in 0..DEFAULT_FIT_TRIES {
            let Err(IdentifyError::TooFar { excursion_rad, room_rad, .. }) = result else { break };
            let scale = DEFAULT_FIT_MARGIN * room_rad / (EXCURSION_SAFETY * excursion_rad);
            if p.band_hz.is_none() {
                spec.band_hz[0] /= scale.sqrt();
            } else if p.amplitude_nm.is_none() {
                spec.peak_torque_nm *= scale;
            } else {
                break;
            }
            result = Identification::new(&spec);
        }
        result.map_err(|e| format!("identify joint {}: {e}", j + 1))
    }

    /// A jog: continuous or incremental; or, with a joint outside its soft limits, a
    /// recovery jog that brings it back inside.
    pub fn jog(&self, p: &JogParams, from: &JointVector<2>, now: Instant) -> Result<Command, String> {
        if p.recover == Some(true) {
            self.check_recovery(p, from)?;
        } else {
            self.check_inside(from)?;
        }
        match (p.velocity, p.increment) {
            (Some(v), None) => {
                let v = JointVector::from(v);
                let (space, accel, within) = match p.space {
                    JogSpaceName::Joint => {
                        (JogSpace::Joint, self.joint_accel, (0..2).all(|j| v[j].abs() <= self.joint_speed[j]))
                    }
                    JogSpaceName::Cartesian => {
                        (JogSpace::Cartesian, JointVector::repeat(self.tip_accel), v.norm() <= self.tip_speed)
                    }
                };
                if !within || v.iter().any(|x| !x.is_finite()) {
                    let limit = match p.space {
                        JogSpaceName::Joint => format!(
                            "the joint speed limits {:.3}, {:.3} rad/s ({:.1}, {:.1} °/s)",
                            self.joint_speed[0],
                            self.joint_speed[1],
                            self.joint_speed[0].to_degrees(),
                            self.joint_speed[1].to_degrees()
                        ),
                        JogSpaceName::Cartesian => format!("the tip speed limit {:.3} m/s", self.tip_speed),
                    };
                    return Err(format!("jog velocity {:?} exceeds {limit}", [v[0], v[1]]));
                }
                let lease_ms = p.lease_ms.unwrap_or(DEFAULT_LEASE_MS);
                if lease_ms == 0 || lease_ms > 5000 {
                    return Err(format!("lease_ms {lease_ms} must be in 1..=5000"));
                }
                let limits = self.jog_limits(space, from);
                Ok(Command::Jog {
                    motion: Motion::Jog(Jog { space, target: v, accel, limits }),
                    lease_until: now + Duration::from_millis(lease_ms),
                    recover: p.recover == Some(true),
                })
            }
            // An increment is a short point-to-point move, joint-interpolated, in either space.
            (None, Some(d)) => {
                let (joint, xy) = match p.space {
                    JogSpaceName::Joint => (Some((from + JointVector::from(d)).into()), None),
                    JogSpaceName::Cartesian => {
                        (None, Some((self.kinematics.forward(from) + Cartesian::from(d)).into()))
                    }
                };
                self.move_to(&MoveParams { joint, joint_deg: None, xy, speed_scale: Some(0.25) }, from)
            }
            _ => Err("give exactly one of `velocity` (continuous) or `increment`".into()),
        }
    }

    /// A recovery jog is a continuous joint jog, from a configuration with a joint outside its
    /// soft limits, that moves only the joints outside and each only back inwards.
    fn check_recovery(&self, p: &JogParams, from: &JointVector<2>) -> Result<(), String> {
        let (JogSpaceName::Joint, Some(v), None) = (p.space, p.velocity, p.increment) else {
            return Err("a recovery jog is a continuous joint jog: `space` joint with a `velocity`".into());
        };
        if (0..2).all(|j| self.way_back_in(j, from[j]).is_none()) {
            return Err("recover: every joint is inside its soft limits; jog without `recover`".into());
        }
        for j in 0..2 {
            match self.way_back_in(j, from[j]) {
                Some(sign) if v[j] * sign < 0.0 => {
                    return Err(format!(
                        "recover: {}; it may only move back in ({} velocity), not {} rad/s",
                        self.outside_limits(j, from[j]),
                        if sign < 0.0 { "a negative" } else { "a positive" },
                        v[j]
                    ))
                }
                None if v[j] != 0.0 => {
                    return Err(format!(
                        "recover: joint {} is inside its soft limits and must keep still (velocity 0, not {} rad/s)",
                        j + 1,
                        v[j]
                    ))
                }
                _ => {}
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn validator() -> Validator {
        let text = include_str!("../../systemd/scarad.toml");
        Validator::new(&Config::parse(text, Path::new("scarad.toml")).unwrap())
    }

    fn jog(velocity: [f64; 2], recover: Option<bool>) -> JogParams {
        JogParams { space: JogSpaceName::Joint, velocity: Some(velocity), lease_ms: None, increment: None, recover }
    }

    /// Joint 1 at 175°, past its upper soft limit of 170°.
    fn outside() -> JointVector<2> {
        JointVector::<2>::new(175f64.to_radians(), 90f64.to_radians())
    }

    #[test]
    fn a_jog_over_the_speed_limits_says_the_limits() {
        let (v, now) = (validator(), Instant::now());
        let inside = JointVector::<2>::new(0.0, 1.0);
        let e = v.jog(&jog([100.0, 0.0], None), &inside, now).unwrap_err();
        let limit = v.joint_speed;
        let says = format!(
            "jog velocity [100.0, 0.0] exceeds the joint speed limits {:.3}, {:.3} rad/s ({:.1}, {:.1} °/s)",
            limit[0],
            limit[1],
            limit[0].to_degrees(),
            limit[1].to_degrees()
        );
        assert_eq!(e, says);
        let tip = JogParams { space: JogSpaceName::Cartesian, ..jog([5.0, 0.0], None) };
        let e = v.jog(&tip, &inside, now).unwrap_err();
        assert_eq!(e, format!("jog velocity [5.0, 0.0] exceeds the tip speed limit {:.3} m/s", v.tip_speed));
    }

    #[test]
    fn a_joint_outside_its_limits_refuses_every_motion_but_a_recovery_jog_inwards() {
        let (v, from, now) = (validator(), outside(), Instant::now());
        let hint = "joint 1 at 175.00° is outside its soft limits [-170.0°, 170.0°]: only a recovery jog back inside \
                    may move it: `scaractl jog --joint 1 --velocity -V --recover`";
        let to = MoveParams { joint_deg: Some([0.0, 90.0]), ..MoveParams::default() };
        assert_eq!(v.move_to(&to, &from).unwrap_err(), hint);
        let line = LineParams { to: [0.4, 0.0], speed_m_s: None, accel_m_s2: None };
        assert_eq!(v.line(&line, &from, Mode::Lookahead).unwrap_err(), hint);
        let identify = IdentifyParams { joint: 2, amplitude_nm: None, band_hz: None, duration_s: None };
        assert_eq!(v.identify(&identify, &from).unwrap_err(), hint);
        assert_eq!(v.jog(&jog([-0.1, 0.0], None), &from, now).unwrap_err(), hint);

        let Ok(Command::Jog { motion: Motion::Jog(recovery), .. }) = v.jog(&jog([-0.1, 0.0], Some(true)), &from, now)
        else {
            panic!("a recovery jog inwards is accepted")
        };
        // Back in as far as the lower limit; out no further than where it is.
        let limits = recovery.limits;
        assert_eq!((limits.min_rad[0], limits.max_rad[0]), (-170f64.to_radians(), from[0]));
        assert_eq!(limits.decel_rad_s2, JointVector::<2>::new(35.0, 100.0));
        for (velocity, refusal) in [
            ([0.1, 0.0], "it may only move back in (a negative velocity), not 0.1 rad/s"),
            ([-0.1, 0.1], "joint 2 is inside its soft limits and must keep still (velocity 0, not 0.1 rad/s)"),
        ] {
            let e = v.jog(&jog(velocity, Some(true)), &from, now).unwrap_err();
            assert!(e.ends_with(refusal), "{e}");
        }
        let cartesian = JogParams { space: JogSpaceName::Cartesian, ..jog([-0.1, 0.0], Some(true)) };
        assert!(v.jog(&cartesian, &from, now).unwrap_err().starts_with("a recovery jog is a continuous joint jog"));
        let inside = JointVector::<2>::new(0.0, 1.0);
        let e = v.jog(&jog([-0.1, 0.0], Some(true)), &inside, now).unwrap_err();
        assert_eq!(e, "recover: every joint is inside its soft limits; jog without `recover`");
    }

    #[test]
    fn a_cartesian_jog_keeps_the_elbow_the_singularity_margin_from_0_and_180_degrees() {
        let v = validator();
        let from = JointVector::<2>::new(0.0, 90f64.to_radians());
        let cartesian = JogParams { space: JogSpaceName::Cartesian, ..jog([0.1, 0.0], None) };
        let Ok(Command::Jog { motion: Motion::Jog(j), .. }) = v.jog(&cartesian, &from, Instant::now()) else {
            panic!("accepted")
        };
        assert!((j.limits.min_rad[1] - 5f64.to_radians()).abs() < 1e-12, "{:?}", j.limits);
        assert!((j.limits.max_rad[1] - 150f64.to_radians()).abs() < 1e-12, "the soft limit is inside the margin");
        let down = v.jog_limits(JogSpace::Cartesian, &JointVector::<2>::new(0.0, -90f64.to_radians()));
        assert!(
            (down.min_rad[1] + 150f64.to_radians()).abs() < 1e-12
                && (down.max_rad[1] + 5f64.to_radians()).abs() < 1e-12
        );
        let joint = v.jog_limits(JogSpace::Joint, &from);
        assert_eq!((joint.min_rad[1], joint.max_rad[1]), (-150f64.to_radians(), 150f64.to_radians()));
    }
}
