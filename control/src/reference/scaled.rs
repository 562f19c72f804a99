//! A path followed on its own progress `(s, ṡ, s̈)` rather than the clock: the look-ahead time
//! scaling (`lookahead`), riding a time-optimal profile (`topp`), and the stop along a path
//! (every mode). Each modifier period chooses one `s̈` within what the torque admits at the
//! arm's state.

use super::replan::OnlineCorrection;
use super::sample::{Followed, Sample};
use crate::modifier::AlphaInterval;
use crate::online_model::CorrectionEstimate;
use crate::path_motion::{task_sample, Braking, Route};
use crate::pd::JointSetpoint;
use crate::progress::Progress;
use crate::task::{Inadmissible, Modification};
use crate::time_scaling::{accel_interval, JointPathPoint, PlanError, Serd, SerdCorrection, SpeedTable};

/// One sample on `route` at `progress`, the nominal reference running on in time; at a
/// modifier tick, `choose` sets the period's `s̈` from the interval the torque admits and
/// says what limited it.
pub fn follow_progress(
    route: &Route,
    progress: &mut Progress,
    sample: &Sample<'_>,
    choose: impl FnOnce(&mut Progress, Result<AlphaInterval, Inadmissible>) -> Modification,
) -> Followed {
    let config = sample.config;
    // Progress moves on in `step`, after this: the point now serves the period's choice of
    // s̈ and the setpoint alike.
    let point = route.path.at(progress.s);
    let here = JointPathPoint::of(&config.kinematics, route.elbow, &point);
    let modification = sample.modifier_tick.then(|| {
        let bounds = sample.servo.planning_bounds(sample.measured, config.lookahead.feedback_headroom);
        let serd = Serd::nominal(*sample.servo.nominal_inertia());
        let interval = here
            .map(|point| accel_interval(&serd, &point, progress.sdot, &bounds))
            .unwrap_or(Err(Inadmissible::SingularMap));
        choose(progress, interval)
    });
    let Progress { sdot, sddot, .. } = *progress;
    let setpoint = here.map(|p| JointSetpoint {
        position: p.q,
        velocity: p.velocity(sdot),
        acceleration: p.acceleration(sdot, sddot),
    });
    Followed {
        reference: route.nominal(sample.time_s),
        modified: task_sample(&point, sdot, sddot),
        setpoint,
        modification,
        open_loop: None,
    }
}

/// The look-ahead timing's state: progress, the braking limit, and what is identified on the
/// way to re-plan that limit with.
#[derive(Debug, Clone)]
pub struct LookaheadTiming {
    pub(super) progress: Progress,
    /// The backward pass braked on: SERD's, or a re-plan with the identified correction.
    limit: SpeedTable,
    online: OnlineCorrection,
}

impl LookaheadTiming {
    /// From rest under `limit`, identifying at every PD period `period_s`; `carried` is what
    /// earlier paths identified.
    pub fn new(limit: SpeedTable, period_s: f64, carried: SerdCorrection) -> Self {
        LookaheadTiming { progress: Progress::default(), limit, online: OnlineCorrection::new(period_s, carried) }
    }

    /// The reference at `sample` on `route`: the nominal profile's acceleration with the
    /// recovery of lost progress, within the torque and under the limit.
    pub fn follow(&mut self, route: &Route, sample: &Sample<'_>) -> Followed {
        self.online.identify(sample);
        let limit = &self.limit;
        follow_progress(route, &mut self.progress, sample, |progress, interval| {
            let (t, period_s) = (sample.time_s, sample.modifier_period_s);
            let decel = route.profile.accel();
            let wanted = if t >= route.profile.duration_s() {
                // The nominal is at rest at the end: get there as fast as the limits allow; the
                // backward pass stops the tip on the end point.
                f64::INFINITY
            } else {
                let next = route.profile.sample(t + period_s);
                let now = route.profile.sample(t);
                let w = sample.config.lookahead.progress_bandwidth_rad_s;
                let speed = now.speed + catch_up_speed(now.s - progress.s, decel, w);
                (next.speed - now.speed) / period_s + 2.0 * w * (speed - progress.sdot)
            };
            progress.scale(wanted, interval, limit, decel, period_s)
        })
    }

    /// What has been identified so far.
    pub fn identified(&self) -> Option<CorrectionEstimate> {
        self.online.estimate()
    }

    /// The speed limit braked on.
    pub fn limit(&self) -> &SpeedTable {
        &self.limit
    }

    /// The correction a new braking limit is wanted with, once.
    pub fn take_replan(&mut self) -> Option<SerdCorrection> {
        self.online.take_replan()
    }

    /// Installs the answer to a re-plan; `Err` where the path cannot be braked on with it.
    pub fn install(&mut self, braking: &Braking) -> Result<(), PlanError> {
        self.online.answered(braking.limit.is_ok().then_some(braking.correction));
        self.limit = braking.limit?;
        Ok(())
    }
}

/// Riding a time-optimal profile as fast as it allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimalTiming {
    pub(super) progress: Progress,
    profile: SpeedTable,
}

impl OptimalTiming {
    /// From rest on `profile`.
    pub fn new(profile: SpeedTable) -> Self {
        OptimalTiming { progress: Progress::default(), profile }
    }

    /// The reference at `sample` on `route`.
    pub fn follow(&mut self, route: &Route, sample: &Sample<'_>) -> Followed {
        let profile = &self.profile;
        follow_progress(route, &mut self.progress, sample, |progress, _| {
            progress.ride(profile, sample.modifier_period_s);
            Modification::Nominal
        })
    }
}

/// The speed to add to the nominal's to close a progress deficit `e` (m; negative when ahead):
/// `ω e` near zero, and `√(2 a |e|)`-like beyond `a/ω²` (the speed from which decelerating at
/// the profile's `a` closes the gap), joined with a continuous slope. A linear law alone would
/// crawl over the last of a large deficit.
fn catch_up_speed(e: f64, accel: f64, bandwidth_rad_s: f64) -> f64 {
    let linear_up_to = accel / (bandwidth_rad_s * bandwidth_rad_s);
    let magnitude = if e.abs() <= linear_up_to {
        bandwidth_rad_s * e.abs()
    } else {
        (2.0 * accel * e.abs() - accel * linear_up_to).sqrt()
    };
    magnitude.copysign(e)
}

#[cfg(test)]
mod tests {
    use super::super::bench::Bench;
    use super::super::Followed;
    use super::*;
    use crate::config::Mode;
    use crate::path_motion::{BrakingReplan, PathMotion, Timing};

    #[test]
    fn catching_up_is_linear_near_zero_and_joins_the_braking_speed_smoothly() {
        let (a, w) = (80.0, 100.0);
        let joint = a / (w * w);
        assert_eq!(catch_up_speed(0.0, a, w), 0.0);
        assert_eq!(catch_up_speed(0.5 * joint, a, w), 0.5 * w * joint);
        assert_eq!(catch_up_speed(-0.5 * joint, a, w), -0.5 * w * joint, "ahead: slow down");
        // Continuous in value and slope where the laws meet.
        let h = 1e-9 * joint;
        let (below, above) = (catch_up_speed(joint - h, a, w), catch_up_speed(joint + h, a, w));
        assert!((above - below).abs() < 3.0 * w * h, "{below} {above}");
        let slope = (catch_up_speed(joint * 1.001, a, w) - catch_up_speed(joint, a, w)) / (joint * 0.001);
        assert!((slope - w).abs() < 1e-3 * w, "{slope}");
        // Far behind, the speed from which braking at `a` closes the gap.
        let e = 1.0;
        assert!((catch_up_speed(e, a, w) - (2.0 * a * e).sqrt()).abs() < 0.01 * (2.0 * a * e).sqrt());
    }

    /// Follows `motion` on a bench in `mode` to its end; with the speed limit it rides.
    fn ride(mode: Mode) -> (PathMotion, SpeedTable, Vec<Followed>) {
        let mut bench = Bench::at_start(mode);
        let motion = bench.paper_line();
        let (Timing::Lookahead(limit) | Timing::Optimal(limit)) = motion.timing else {
            panic!("{mode} is time-scaled")
        };
        let samples = bench.run(&mut bench.start(&motion), 50_000);
        (motion, limit, samples)
    }

    #[test]
    fn lookahead_stays_under_its_braking_limit_and_stops_on_the_end() {
        let (motion, limit, samples) = ride(Mode::Lookahead);
        let path = &motion.route.path;
        for followed in &samples {
            let s = path.nearest(&followed.modified.position);
            let speed = followed.modified.velocity.norm();
            // Each modifier period chooses the acceleration that keeps the next one within.
            let at_tick = followed.modification.is_some();
            assert!(!at_tick || speed * speed <= limit.sdot_sq(s) + 1e-9, "{speed} m/s at {s} m");
        }
        let modifications: Vec<Modification> = samples.iter().filter_map(|f| f.modification).collect();
        assert!(modifications.iter().any(|m| matches!(m, Modification::Scaled { .. })), "saturated at the start");
        assert!(modifications.contains(&Modification::Braking), "braked on the limit");
        let end = samples.last().unwrap().modified;
        assert!((end.position - path.end()).norm() < 1e-6 && end.velocity.norm() < 1e-2, "{end:?}");
        assert!(samples.len() < 50_000, "ended");
    }

    #[test]
    fn topp_rides_its_profile_to_the_end() {
        let (motion, profile, samples) = ride(Mode::Topp);
        let path = &motion.route.path;
        let mut fastest: f64 = 0.0;
        for followed in &samples {
            let s = path.nearest(&followed.modified.position);
            let speed = followed.modified.velocity.norm();
            // Each modifier period chooses the acceleration that keeps the next one within.
            let at_tick = followed.modification.is_some();
            assert!(!at_tick || speed * speed <= profile.sdot_sq(s) + 1e-9, "{speed} m/s at {s} m");
            assert!(followed.modification.is_none_or(|m| m == Modification::Nominal));
            fastest = fastest.max(speed);
        }
        assert!(fastest > 1.0, "it rides the profile, {fastest} m/s at most");
        assert!((samples.last().unwrap().modified.position - path.end()).norm() < 1e-6);
    }

    #[test]
    fn a_braking_limit_is_installed_only_where_the_path_can_be_braked_on() {
        let bench = Bench::at_start(Mode::Lookahead);
        let Timing::Lookahead(limit) = bench.paper_line().timing else { panic!("lookahead") };
        let mut lookahead = LookaheadTiming::new(limit, bench.period_s(), SerdCorrection::default());
        let correction = SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg: 2.0 };
        let refused = Braking { motion_serial: 1, correction, limit: Err(PlanError::Stuck { s_m: 0.3 }) };
        assert_eq!(lookahead.install(&refused), Err(PlanError::Stuck { s_m: 0.3 }));
        assert_eq!(*lookahead.limit(), limit, "the limit it had");
        let route = bench.paper_line().route;
        let Route { path, elbow, speed_cap_m_s, .. } = route;
        let braking = BrakingReplan { motion_serial: 1, path, elbow, speed_cap_m_s, correction }.plan(&bench.config);
        assert_eq!(lookahead.install(&braking), Ok(()));
        assert_eq!(Ok(*lookahead.limit()), braking.limit);
        assert_ne!(*lookahead.limit(), limit);
    }
}
