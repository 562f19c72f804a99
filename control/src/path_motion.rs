//! A motion along a path: the geometry, the elbow it is followed on, the nominal trapezoidal
//! speed profile, and the timing the controller's mode planned for it. Planning allocates and
//! takes milliseconds, so it runs before the motion is handed to the real-time loop; the
//! result is `Copy` and sampled without allocation.

use crate::bounds::TorqueBounds;
use crate::config::{ControllerConfig, Mode};
use crate::kinematics::Elbow;
use crate::path::{Path, PathPoint};
use crate::task::TaskSample;
use crate::time_scaling::{PathTorque, PlanError, Planner, Serd, SerdCorrection, SpeedTable};
use crate::topp::time_optimal;
use crate::trajectory::{ProfilePoint, Trapezoid};

/// How progress along the path is timed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timing {
    /// The nominal profile in time, as in the paper (`pd`, `pd-dob`, `proposed`).
    Nominal,
    /// Online time scaling under this speed limit: the backward pass of SERD, corrected by
    /// what the controller identifies on the way (`lookahead`).
    Lookahead(SpeedTable),
    /// This time-optimal profile of the nominal full model (`topp`).
    Optimal(SpeedTable),
}

/// What a path motion follows whatever its timing: the geometry, the elbow, the nominal
/// profile and the speed cap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Route {
    /// The geometry.
    pub path: Path,
    /// The inverse-kinematics solution it is followed on.
    pub elbow: Elbow,
    /// The nominal speed profile along it.
    pub profile: Trapezoid,
    /// The tip-speed cap of the time scaling (m/s): the profile's cruise speed.
    pub speed_cap_m_s: f64,
}

impl Route {
    /// The nominal reference `p_r(t)` at `t_s` after the start.
    pub fn nominal(&self, t_s: f64) -> TaskSample<2> {
        let ProfilePoint { s, speed, accel } = self.profile.sample(t_s);
        task_sample(&self.path.at(s), speed, accel)
    }
}

/// A path to follow, ready for the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathMotion {
    /// The path, its elbow and nominal profile.
    pub route: Route,
    /// What the mode planned.
    pub timing: Timing,
}

/// Why a path motion could not be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PathMotionError {
    /// The speed profile's values.
    #[error(transparent)]
    Profile(#[from] crate::trajectory::TrajectoryError),
    /// The time scaling.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// `topp` needs a full model of the arm.
    #[error("the topp mode needs the controller's nominal arm model, and none is configured")]
    NoModel,
}

impl PathMotion {
    /// Plans `path` on `elbow` with a nominal profile of `speed_m_s` cruise and `accel_m_s2`,
    /// timed the way `config.mode` needs.
    pub fn plan(
        config: &ControllerConfig,
        path: Path,
        elbow: Elbow,
        speed_m_s: f64,
        accel_m_s2: f64,
    ) -> Result<PathMotion, PathMotionError> {
        let profile = Trapezoid::new(path.length_m(), speed_m_s, accel_m_s2)?;
        let timing = match config.mode {
            Mode::Pd | Mode::PdDob | Mode::Proposed => Timing::Nominal,
            Mode::Lookahead => {
                let serd = Serd::nominal(config.dob.nominal_inertia_kgm2);
                Timing::Lookahead(braking_limit(config, &path, elbow, speed_m_s, &serd)?)
            }
            Mode::Topp => {
                let model = config.nominal_model.ok_or(PathMotionError::NoModel)?;
                Timing::Optimal(time_optimal(&path, &model, elbow, &config.torque_limit_nm, speed_m_s)?.profile)
            }
        };
        Ok(PathMotion { route: Route { path, elbow, profile, speed_cap_m_s: speed_m_s }, timing })
    }

    /// Whether this motion's timing is the one `mode` plans.
    pub fn planned_for(&self, mode: Mode) -> bool {
        matches!(
            (mode, &self.timing),
            (Mode::Pd | Mode::PdDob | Mode::Proposed, Timing::Nominal)
                | (Mode::Lookahead, Timing::Lookahead(_))
                | (Mode::Topp, Timing::Optimal(_))
        )
    }
}

/// The look-ahead mode's speed limit along `path`: the backward pass of `torque` within
/// `τ_lim` less the configured brake margin (the share of the torque the DOB will need beyond
/// the model is not known in advance).
fn braking_limit(
    config: &ControllerConfig,
    path: &Path,
    elbow: Elbow,
    speed_cap_m_s: f64,
    torque: &impl PathTorque,
) -> Result<SpeedTable, PlanError> {
    let bounds = TorqueBounds::symmetric(&(config.torque_limit_nm * (1.0 - config.lookahead.brake_margin)));
    Planner::new(path, &config.kinematics, elbow, torque, bounds, speed_cap_m_s)?.backward()
}

/// How long a re-plan of the braking limit takes to reach the controller in simulated time (s).
/// `scarad` plans on a thread beside the control loop, in a few milliseconds of the wall clock;
/// where simulated time does not follow the wall clock (offline, and the daemon in lockstep)
/// the plan is installed this much after it was asked for, so the runs see the delay the arm
/// would, and see it the same every time.
pub const REPLAN_LATENCY_S: f64 = 0.02;

/// The controller's request to re-plan the braking of the path it is on, with what it has
/// identified of the arm beyond SERD ([`CorrectionEstimator`](crate::CorrectionEstimator)). Planning takes milliseconds and
/// allocates, so it runs outside the real-time loop; the answer goes back through
/// [`crate::controller::Controller::install_braking`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrakingReplan {
    /// Which motion it is for (the controller numbers its motions).
    pub motion_serial: u32,
    /// That motion's path.
    pub path: Path,
    /// The elbow the path is followed on.
    pub elbow: Elbow,
    /// Tip-speed cap (m/s).
    pub speed_cap_m_s: f64,
    /// The correction of SERD to plan with.
    pub correction: SerdCorrection,
}

/// A re-planned braking limit for one motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Braking {
    /// The motion it is for.
    pub motion_serial: u32,
    /// The correction of SERD it was planned with.
    pub correction: SerdCorrection,
    /// The new speed limit, or why the path cannot be braked on with that model.
    pub limit: Result<SpeedTable, PlanError>,
}

impl BrakingReplan {
    /// Plans it on SERD with the correction (allocates; milliseconds).
    pub fn plan(&self, config: &ControllerConfig) -> Braking {
        let serd = Serd { inertia_kgm2: config.dob.nominal_inertia_kgm2, correction: self.correction };
        Braking {
            motion_serial: self.motion_serial,
            correction: self.correction,
            limit: braking_limit(config, &self.path, self.elbow, self.speed_cap_m_s, &serd),
        }
    }
}

/// The tip's position, velocity and acceleration at a path point moving at `ṡ`, `s̈`:
/// `ṗ = p' ṡ`, `p̈ = p' s̈ + p'' ṡ²`.
pub fn task_sample(point: &PathPoint, sdot: f64, sddot: f64) -> TaskSample<2> {
    TaskSample {
        position: point.position,
        velocity: point.tangent * sdot,
        acceleration: point.tangent * sddot + point.curvature * (sdot * sdot),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::reference_config;
    use crate::Cartesian;

    fn plan(config: &ControllerConfig) -> Result<PathMotion, PathMotionError> {
        let line = Path::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
        PathMotion::plan(config, line, Elbow::Up, 2.0, 82.0)
    }

    #[test]
    fn each_mode_plans_its_own_timing_and_follows_only_that() {
        for mode in Mode::ALL {
            let motion = plan(&reference_config(mode)).unwrap();
            let timing = match motion.timing {
                Timing::Nominal => "nominal",
                Timing::Lookahead(_) => "lookahead",
                Timing::Optimal(_) => "optimal",
            };
            let expected = match mode {
                Mode::Pd | Mode::PdDob | Mode::Proposed => "nominal",
                Mode::Lookahead => "lookahead",
                Mode::Topp => "optimal",
            };
            assert_eq!(timing, expected, "{mode}");
            let followed_in: Vec<Mode> = Mode::ALL.into_iter().filter(|m| motion.planned_for(*m)).collect();
            let nominal = [Mode::Pd, Mode::PdDob, Mode::Proposed];
            assert_eq!(followed_in, if expected == "nominal" { nominal.to_vec() } else { vec![mode] }, "{mode}");
        }
        let without_model = ControllerConfig { nominal_model: None, ..reference_config(Mode::Topp) };
        assert_eq!(plan(&without_model), Err(PathMotionError::NoModel));
    }

    #[test]
    fn the_nominal_reference_runs_from_rest_at_the_start_to_rest_at_the_end() {
        let route = plan(&reference_config(Mode::Pd)).unwrap().route;
        let (start, end) = (route.nominal(0.0), route.nominal(route.profile.duration_s()));
        assert_eq!(start, TaskSample::at_rest(route.path.start()));
        assert!((end.position - route.path.end()).norm() < 1e-12 && end.velocity.norm() < 1e-12, "{end:?}");
        // Cruising at the cap halfway, along the line.
        let half = route.nominal(0.5 * route.profile.duration_s());
        assert!((half.velocity.norm() - route.speed_cap_m_s).abs() < 1e-12 && half.acceleration.norm() < 1e-9);
    }
}
