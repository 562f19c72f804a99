//! A path timed by its nominal profile, as in the paper: the reference `p_r(t)`, in `proposed`
//! modified by the Cartesian acceleration modifier into `p_m` (eq. 13–24).

use super::sample::{joint_setpoint, Followed, Sample};
use crate::config::{ControllerConfig, Mode};
use crate::modifier::AccelerationModifier;
use crate::path_motion::Route;
use crate::progress::Progress;
use crate::task::{Modification, TaskSample};
use crate::JointMatrix;

/// The time-indexed timing's state: the modified trajectory where the mode modifies.
#[derive(Debug, Clone)]
pub struct NominalTiming {
    /// `p_m` and its rule (`proposed`); `None`: the setpoint follows `p_r`.
    modifier: Option<AccelerationModifier<2>>,
}

impl NominalTiming {
    /// At the start of `route`, modified if `config` is `proposed`.
    pub fn new(route: &Route, config: &ControllerConfig) -> Self {
        let modifier = (config.mode == Mode::Proposed).then(|| {
            let start = route.nominal(0.0);
            let mut modifier = AccelerationModifier::new(config.recovery, start.position);
            modifier.restart(start);
            modifier
        });
        NominalTiming { modifier }
    }

    /// The reference at `sample` on `route`.
    pub fn follow(&mut self, route: &Route, sample: &Sample<'_>) -> Followed {
        let t = sample.time_s;
        let reference = route.nominal(t);
        let mut modification = None;
        let modified = match &mut self.modifier {
            Some(modifier) => {
                if sample.modifier_tick {
                    // The modifier holds its acceleration for the period: ask for the period's
                    // mean `p̈_r`, or a profile corner inside it would leave a velocity deficit
                    // that a velocity-only recovery turns into a permanent position error.
                    let period_s = sample.modifier_period_s;
                    let next = route.nominal(t + period_s);
                    let request =
                        TaskSample { acceleration: (next.velocity - reference.velocity) / period_s, ..reference };
                    modification = Some(modify(sample, modifier, &request));
                }
                *modifier.modified()
            }
            None => reference,
        };
        let setpoint = joint_setpoint(&sample.config.kinematics, &modified, route.elbow);
        Followed { reference, modified, setpoint, modification, open_loop: None }
    }

    /// Integrates the modified trajectory over `period_s`.
    pub fn advance(&mut self, period_s: f64) {
        if let Some(modifier) = &mut self.modifier {
            modifier.advance(period_s);
        }
    }

    /// Past the profile's end `time_s` after the start, with the last reference `modified` at
    /// rest: neither moving nor accelerating.
    pub fn is_done(route: &Route, time_s: f64, modified: &TaskSample<2>) -> bool {
        // At rest, not at a turning point: a recovery of lost position passes through zero
        // speed as it turns back.
        time_s >= route.profile.duration_s() && modified.velocity.norm() < 1e-5 && modified.acceleration.norm() < 1e-3
    }

    /// Where along `route` the reference is `time_s` after the start, for a stop to brake
    /// from: the nearest path point, at the reference's speed along the path.
    pub fn progress_at(&self, route: &Route, time_s: f64) -> Progress {
        let now = self.modifier.as_ref().map_or_else(|| route.nominal(time_s), |modifier| *modifier.modified());
        let s = route.path.nearest(&now.position);
        let sdot = now.velocity.dot(&route.path.at(s).tangent).max(0.0);
        Progress { s, sdot, sddot: 0.0 }
    }
}

/// Eq. 13–24 at the arm's measured state: `c = J̇(q,q̇)q̇`, `D = J(q) M̂⁻¹`, within the PD's
/// bound `τ_max = τ_lim − δ̂`.
fn modify(sample: &Sample<'_>, modifier: &mut AccelerationModifier<2>, reference: &TaskSample<2>) -> Modification {
    let kin = &sample.config.kinematics;
    let (q, velocity) = (&sample.measured.position, &sample.measured.velocity_rad_s);
    let inverse_inertia = JointMatrix::<2>::from_diagonal(&sample.servo.nominal_inertia().map(|m| 1.0 / m));
    let c = kin.jdot_qdot(q, velocity);
    let d = kin.jacobian(q) * inverse_inertia;
    modifier.update(reference, &c, &d, &sample.measured.pd_bounds)
}

#[cfg(test)]
mod tests {
    use super::super::bench::Bench;
    use super::super::Reference;
    use super::*;

    fn paper_line(bench: &Bench) -> (Route, Reference) {
        let motion = bench.paper_line();
        (motion.route, bench.start(&motion))
    }

    #[test]
    fn without_the_modifier_the_setpoint_follows_the_nominal_in_time() {
        let mut bench = Bench::at_start(Mode::PdDob);
        let (route, mut reference) = paper_line(&bench);
        let samples = bench.run(&mut reference, 20_000);
        for (k, followed) in samples.iter().enumerate().step_by(97) {
            assert_eq!((followed.modified, followed.modification), (followed.reference, None));
            let q = followed.setpoint.unwrap().position;
            assert!((bench.config.kinematics.forward(&q) - followed.reference.position).norm() < 1e-9, "{k}");
        }
        // Done at the end of the profile, at rest on the end point.
        let t = samples.len() as f64 * bench.period_s();
        assert!((t - route.profile.duration_s()).abs() < 2.0 * bench.period_s(), "{t} s");
        assert!((samples.last().unwrap().reference.position - route.path.end()).norm() < 1e-9);
    }

    #[test]
    fn the_modifier_scales_a_saturating_request_at_its_ticks_and_holds_it_between() {
        let mut bench = Bench::at_start(Mode::Proposed);
        let (route, mut reference) = paper_line(&bench);
        let samples = bench.run(&mut reference, 30);
        // DESIGN.md §2: the line's start acceleration is more than joint 1 can give.
        let Some(Modification::Scaled { alpha, binding_joint: Some(0) }) = samples[0].modification else {
            panic!("{:?}", samples[0].modification)
        };
        assert!(alpha > 0.0 && alpha < 1.0, "{alpha}");
        assert!(samples[1..10].iter().all(|f| f.modification.is_none()) && samples[10].modification.is_some());
        // p_m lags p_r, at the scaled acceleration.
        let (lagging, nominal) = (samples[9].modified, samples[9].reference);
        assert!(lagging.velocity.norm() < nominal.velocity.norm());
        assert_eq!(lagging.acceleration, samples[1].modified.acceleration);
        assert_eq!(route.nominal(0.0), samples[0].reference);
    }

    #[test]
    fn a_stop_brakes_from_where_the_reference_is() {
        let bench = Bench::at_start(Mode::PdDob);
        let (route, _) = paper_line(&bench);
        let nominal = NominalTiming::new(&route, &bench.config);
        let t = 0.5 * route.profile.duration_s();
        let progress = nominal.progress_at(&route, t);
        let expected = route.profile.sample(t);
        assert!(
            (progress.s - expected.s).abs() < 1e-9 && (progress.sdot - expected.speed).abs() < 1e-9,
            "{progress:?}"
        );
        assert_eq!(progress.sddot, 0.0);
    }
}
