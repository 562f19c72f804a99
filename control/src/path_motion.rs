//! A motion along a path: the geometry, the elbow it is followed on, the nominal trapezoidal
//! speed profile, and the timing the controller's mode planned for it. Planning allocates and
//! takes milliseconds, so it runs before the motion is handed to the real-time loop; the
//! result is `Copy` and sampled without allocation.

use crate::bounds::TorqueBounds;
use crate::controller::{ControllerConfig, Mode};
use crate::kinematics::Elbow;
use crate::modifier::TaskSample;
use crate::path::{Path, PathPoint};
use crate::time_scaling::{PlanError, Planner, Serd, SpeedTable};
use crate::topp::time_optimal;
use crate::trajectory::{ProfilePoint, Trapezoid};

/// How progress along the path is timed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timing {
    /// The nominal profile in time, as in the paper (`pd`, `pd-dob`, `proposed`).
    Nominal,
    /// Online time scaling under this speed limit: the SERD backward pass (`lookahead`).
    Lookahead(SpeedTable),
    /// This time-optimal profile of the nominal full model (`topp`).
    Optimal(SpeedTable),
}

/// A path to follow, ready for the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathMotion {
    /// The geometry.
    pub path: Path,
    /// The inverse-kinematics solution it is followed on.
    pub elbow: Elbow,
    /// The nominal speed profile along it; its cruise speed is also the tip-speed cap.
    pub profile: Trapezoid,
    /// What the mode planned.
    pub timing: Timing,
}

/// Why a path motion could not be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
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
                let serd = Serd { inertia_kgm2: config.dob.nominal_inertia_kgm2 };
                // The DOB's share of the torque is unknown in advance: keep a margin of τ_lim.
                let bounds = TorqueBounds::symmetric(&(config.torque_limit_nm * (1.0 - config.lookahead.brake_margin)));
                let planner = Planner::new(&path, &config.kinematics, elbow, &serd, bounds, speed_m_s)?;
                Timing::Lookahead(planner.backward()?)
            }
            Mode::Topp => {
                let model = config.nominal_model.ok_or(PathMotionError::NoModel)?;
                Timing::Optimal(time_optimal(&path, &model, elbow, &config.torque_limit_nm, speed_m_s)?.profile)
            }
        };
        Ok(PathMotion { path, elbow, profile, timing })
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

    /// The nominal reference `p_r(t)` at `t_s` after the start.
    pub fn nominal(&self, t_s: f64) -> TaskSample<2> {
        let ProfilePoint { s, speed, accel } = self.profile.sample(t_s);
        task_sample(&self.path.at(s), speed, accel)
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
