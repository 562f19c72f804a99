//! A path as it is followed, in the timing its mode planned, and its controlled stop.

use super::nominal::NominalTiming;
use super::sample::{Followed, Sample};
use super::scaled::{follow_progress, LookaheadTiming, OptimalTiming};
use crate::config::ControllerConfig;
use crate::online_model::CorrectionEstimate;
use crate::path_motion::{Braking, BrakingReplan, PathMotion, Route, Timing};
use crate::progress::Progress;
use crate::task::{Modification, TaskSample};
use crate::time_scaling::{PlanError, SerdCorrection, SpeedTable};

/// A path being followed.
#[derive(Debug, Clone)]
pub struct PathReference {
    route: Route,
    timing: PathTiming,
}

/// How progress along the path is made, with its state.
// The look-ahead timing carries its speed table inline (see `Reference`).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum PathTiming {
    /// Time-indexed, as in the paper (`pd`, `pd-dob`, `proposed`).
    Nominal(NominalTiming),
    /// Online time scaling (`lookahead`).
    Lookahead(LookaheadTiming),
    /// Riding a time-optimal profile (`topp`).
    Optimal(OptimalTiming),
}

impl PathReference {
    /// `motion` from its start in a controller configured with `config`, with `carried` the
    /// correction of SERD that earlier paths identified; `None` if the motion was planned for
    /// another mode.
    pub fn start(motion: &PathMotion, config: &ControllerConfig, carried: SerdCorrection) -> Option<Self> {
        if !motion.planned_for(config.mode) {
            return None;
        }
        let route = motion.route;
        let timing = match motion.timing {
            Timing::Nominal => PathTiming::Nominal(NominalTiming::new(&route, config)),
            Timing::Lookahead(limit) => {
                PathTiming::Lookahead(LookaheadTiming::new(limit, config.pd_period_s(), carried))
            }
            Timing::Optimal(profile) => PathTiming::Optimal(OptimalTiming::new(profile)),
        };
        Some(PathReference { route, timing })
    }

    /// The reference at `sample`.
    pub fn follow(&mut self, sample: &Sample<'_>) -> Followed {
        let route = &self.route;
        match &mut self.timing {
            PathTiming::Nominal(nominal) => nominal.follow(route, sample),
            PathTiming::Lookahead(lookahead) => lookahead.follow(route, sample),
            PathTiming::Optimal(optimal) => optimal.follow(route, sample),
        }
    }

    /// Integrates the progress or the modified trajectory over `period_s`.
    pub fn advance(&mut self, period_s: f64) {
        match &mut self.timing {
            PathTiming::Nominal(nominal) => nominal.advance(period_s),
            PathTiming::Lookahead(LookaheadTiming { progress, .. })
            | PathTiming::Optimal(OptimalTiming { progress, .. }) => progress.advance(period_s),
        }
    }

    /// At rest at the end, `time_s` after the start with `modified` the last reference.
    pub fn is_done(&self, time_s: f64, modified: &TaskSample<2>) -> bool {
        match &self.timing {
            PathTiming::Nominal(_) => NominalTiming::is_done(&self.route, time_s, modified),
            PathTiming::Lookahead(LookaheadTiming { progress, .. })
            | PathTiming::Optimal(OptimalTiming { progress, .. }) => {
                progress.sdot == 0.0 && progress.s >= self.route.path.length_m() - 1e-9
            }
        }
    }

    /// A controlled stop along the path from where it is `time_s` after the start.
    pub fn stop(&self, time_s: f64) -> PathStop {
        let progress = match &self.timing {
            PathTiming::Nominal(nominal) => nominal.progress_at(&self.route, time_s),
            PathTiming::Lookahead(LookaheadTiming { progress, .. })
            | PathTiming::Optimal(OptimalTiming { progress, .. }) => *progress,
        };
        PathStop { route: self.route, progress, identified: self.identified() }
    }

    /// What the path has identified of the arm beyond SERD so far (`lookahead`).
    pub fn identified(&self) -> Option<CorrectionEstimate> {
        match &self.timing {
            PathTiming::Lookahead(lookahead) => lookahead.identified(),
            PathTiming::Nominal(_) | PathTiming::Optimal(_) => None,
        }
    }

    /// The speed limit the time scaling brakes on (`lookahead`).
    pub fn braking_limit(&self) -> Option<&SpeedTable> {
        match &self.timing {
            PathTiming::Lookahead(lookahead) => Some(lookahead.limit()),
            PathTiming::Nominal(_) | PathTiming::Optimal(_) => None,
        }
    }

    /// The re-plan of the braking limit that what was identified calls for, once, as motion
    /// `motion_serial`'s.
    pub fn take_braking_replan(&mut self, motion_serial: u32) -> Option<BrakingReplan> {
        let PathTiming::Lookahead(lookahead) = &mut self.timing else { return None };
        let correction = lookahead.take_replan()?;
        let Route { path, elbow, speed_cap_m_s, .. } = self.route;
        Some(BrakingReplan { motion_serial, path, elbow, speed_cap_m_s, correction })
    }

    /// Installs a re-planned braking limit (`Some(Err)`: the path cannot be braked on with the
    /// identified model); `None` where the timing brakes on no limit.
    pub fn install_braking(&mut self, braking: &Braking) -> Option<Result<(), PlanError>> {
        let PathTiming::Lookahead(lookahead) = &mut self.timing else { return None };
        Some(lookahead.install(braking))
    }
}

/// Braking to rest along a path at its profile's deceleration, inside the torque bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathStop {
    route: Route,
    progress: Progress,
    /// What the path had identified when the stop began.
    identified: Option<CorrectionEstimate>,
}

impl PathStop {
    /// The reference at `sample`: the nominal one runs on in time, the setpoint brakes.
    pub fn follow(&mut self, sample: &Sample<'_>) -> Followed {
        let decel = self.route.profile.accel();
        follow_progress(&self.route, &mut self.progress, sample, |progress, interval| {
            progress.brake(decel, interval);
            Modification::Braking
        })
    }

    /// Integrates the progress over `period_s`.
    pub fn advance(&mut self, period_s: f64) {
        self.progress.advance(period_s);
    }

    /// At rest.
    pub fn is_done(&self) -> bool {
        self.progress.sdot == 0.0
    }

    /// What the path had identified of the arm beyond SERD.
    pub fn identified(&self) -> Option<CorrectionEstimate> {
        self.identified
    }
}

#[cfg(test)]
mod tests {
    use super::super::bench::Bench;
    use super::super::Reference;
    use super::*;
    use crate::config::Mode;
    use crate::motion::MotionKind;

    #[test]
    fn a_path_is_followed_only_in_a_mode_it_was_planned_for() {
        let lookahead = Bench::at_start(Mode::Lookahead).paper_line();
        let nominal = Bench::at_start(Mode::Proposed).paper_line();
        for mode in Mode::ALL {
            let config = Bench::at_start(mode).config;
            for motion in [lookahead, nominal] {
                let started = PathReference::start(&motion, &config, SerdCorrection::default());
                assert_eq!(started.is_some(), motion.planned_for(mode), "{mode}");
            }
        }
    }

    #[test]
    fn only_a_lookahead_path_brakes_on_a_limit_and_asks_for_re_plans() {
        let carried = SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg: 2.0 };
        for mode in Mode::ALL {
            let bench = Bench::at_start(mode);
            let motion = bench.paper_line();
            let mut path = PathReference::start(&motion, &bench.config, carried).unwrap();
            let braking = Braking { motion_serial: 7, correction: carried, limit: Err(PlanError::SpeedCap(0.0)) };
            if mode != Mode::Lookahead {
                assert_eq!(path.braking_limit(), None, "{mode}");
                assert_eq!(path.take_braking_replan(7), None, "{mode}");
                assert_eq!(path.install_braking(&braking), None, "{mode}");
                continue;
            }
            let Timing::Lookahead(limit) = motion.timing else { panic!("planned for lookahead") };
            assert_eq!(path.braking_limit(), Some(&limit));
            // What earlier paths identified is asked for at once, as this motion's, once.
            let Route { path: geometry, elbow, speed_cap_m_s, .. } = motion.route;
            let expected =
                BrakingReplan { motion_serial: 7, path: geometry, elbow, speed_cap_m_s, correction: carried };
            assert_eq!(path.take_braking_replan(7), Some(expected));
            assert_eq!(path.take_braking_replan(7), None);
            assert_eq!(path.install_braking(&braking), Some(Err(PlanError::SpeedCap(0.0))));
        }
    }

    #[test]
    fn a_stop_brakes_along_the_path_at_the_profiles_deceleration() {
        for mode in [Mode::PdDob, Mode::Lookahead, Mode::Topp] {
            let mut bench = Bench::at_start(mode);
            let motion = bench.paper_line();
            let mut reference = bench.start(&motion);
            bench.run(&mut reference, 1_500);
            let Reference::Path(path) = &reference else { panic!("{mode}: on the path") };
            let stop = path.stop(bench.time_s);
            let (s0, v0) = (stop.progress.s, stop.progress.sdot);
            assert!(v0 > 0.5, "{mode}: moving at {v0} m/s");
            let mut reference = Reference::PathStop(stop);
            assert_eq!(reference.kind(), MotionKind::Stopping);
            let samples = bench.run(&mut reference, 50_000);
            let Reference::PathStop(stopped) = reference else { panic!("{mode}: still stopping") };
            assert!(stopped.is_done());
            assert!(samples.iter().filter_map(|f| f.modification).all(|m| m == Modification::Braking), "{mode}");
            // At most the profile's deceleration: no shorter than v²/2a, on the path.
            let a = motion.route.profile.accel();
            let travelled = stopped.progress.s - s0;
            assert!(travelled >= v0 * v0 / (2.0 * a) - 1e-3 && travelled < 0.8 - s0, "{mode}: {travelled} m");
            let end = samples.last().unwrap().modified.position;
            assert!(motion.route.path.distance(&end) < 1e-9, "{mode}");
        }
    }
}
