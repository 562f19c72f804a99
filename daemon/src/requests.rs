//! Motion requests from clients, validated before anything moves: inside the workspace, away
//! from singularities by the margin, inside the joint soft limits, speeds and accelerations
//! within the limits. A rejected request says why and changes nothing.

use crate::config::Config;
use crate::messages::Command;
use crate::protocol::{IdentifyParams, JogParams, JogSpaceName, LineParams, MoveParams, PathParams};
use scarad_control::identify::{Identification, IdentifyError, IdentifySpec, EXCURSION_SAFETY};
use scarad_control::{
    Cartesian, ControllerConfig, Elbow, Jog, JogSpace, JointMove, JointVector, Mode, Motion, PathMotion, PathSpec,
    TwoLink,
};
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

    fn check_configuration(&self, q: &JointVector<2>, what: &str) -> Result<(), String> {
        for j in 0..2 {
            if q[j] < self.joint_min[j] || q[j] > self.joint_max[j] {
                return Err(format!(
                    "{what}: joint {} at {:.2}° is outside its soft limits [{:.1}°, {:.1}°]",
                    j + 1,
                    q[j].to_degrees(),
                    self.joint_min[j].to_degrees(),
                    self.joint_max[j].to_degrees()
                ));
            }
        }
        self.kinematics.check_away_from_singularity(q, self.singularity_margin_rad).map_err(|e| format!("{what}: {e}"))
    }

    /// A joint-space move from `from` (the current setpoint, rad).
    pub fn move_to(&self, p: &MoveParams, from: &JointVector<2>) -> Result<Command, String> {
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
        self.check_configuration(&target, "target")?;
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
        if !(p.speed_m_s > 0.0 && p.speed_m_s <= self.tip_speed && p.accel_m_s2 > 0.0 && p.accel_m_s2 <= self.tip_accel)
        {
            return Err(format!(
                "speed {} m/s and acceleration {} m/s² must be positive and within the limits {} m/s and {} m/s²",
                p.speed_m_s, p.accel_m_s2, self.tip_speed, self.tip_accel
            ));
        }
        // The end first: an unreachable target is named as such, not by what fails on the way.
        let end = self.kinematics.inverse(&path.end(), elbow).map_err(|e| format!("end point: {e}"))?;
        self.check_configuration(&end, "end point")?;
        let steps = (path.length_m() / LINE_CHECK_STEP_M).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let s = path.length_m() * k as f64 / steps as f64;
            let what = format!("at {s:.3} m along the path");
            let point = path.at(s);
            let q = self.kinematics.inverse(&point.position, elbow).map_err(|e| format!("{what}: {e}"))?;
            self.check_configuration(&q, &what)?;
            // At the cruise speed, the joints turn at q'(s) ṡ = J⁻¹ p'(s) ṡ.
            if let Some(j_inv) = self.kinematics.jacobian(&q).try_inverse() {
                let rates = j_inv * point.tangent * p.speed_m_s;
                for j in 0..2 {
                    if rates[j].abs() > self.joint_speed[j] {
                        return Err(format!(
                            "{what}: joint {} would turn at {:.2} rad/s, over its limit {:.2} rad/s; go slower",
                            j + 1,
                            rates[j].abs(),
                            self.joint_speed[j]
                        ));
                    }
                }
            }
        }
        let config = ControllerConfig { mode, ..self.controller };
        let motion = PathMotion::plan(&config, path, elbow, p.speed_m_s, p.accel_m_s2).map_err(|e| e.to_string())?;
        Ok(Command::Start(Motion::Path(motion)))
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

    /// A jog: continuous or incremental.
    pub fn jog(&self, p: &JogParams, from: &JointVector<2>, now: Instant) -> Result<Command, String> {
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
                    return Err(format!("jog velocity {:?} exceeds the {:?} speed limits", [v[0], v[1]], p.space));
                }
                let lease_ms = p.lease_ms.unwrap_or(DEFAULT_LEASE_MS);
                if lease_ms == 0 || lease_ms > 5000 {
                    return Err(format!("lease_ms {lease_ms} must be in 1..=5000"));
                }
                Ok(Command::Jog {
                    motion: Motion::Jog(Jog { space, target: v, accel }),
                    lease_until: now + Duration::from_millis(lease_ms),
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
}
