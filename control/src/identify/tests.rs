//! The whole chain against a synthetic joint with a known answer.

use super::fit::MeasurementChain;
use super::*;

/// One joint `M q̈ = τ − B q̇ − F_c tanh(q̇/v_s)` behind a one-period actuation delay, its
/// encoder quantised to `counts_per_rev`, under the identification's command at 1 kHz.
struct Joint {
    inertia: f64,
    viscous: f64,
    coulomb: f64,
    counts_per_rev: Option<f64>,
}

const RATE_HZ: f64 = 1000.0;

fn spec(band_hz: [f64; 2], peak_nm: f64, duration_s: f64) -> IdentifySpec {
    IdentifySpec {
        joint: 1,
        start: JointVector::<2>::new(0.0, 1.0),
        band_hz,
        peak_torque_nm: peak_nm,
        duration_s,
        sample_rate_hz: RATE_HZ,
        inertia_guess_kgm2: 0.1,
        torque_limit_nm: 15.0,
        allowed_rad: [0.5, 1.5],
    }
}

impl Joint {
    /// Runs `id` and returns what the controller would record.
    fn run(&self, id: &Identification) -> RunRecord {
        let dt = 1.0 / RATE_HZ;
        let substeps = 100;
        let h = dt / f64::from(substeps);
        let (mut q, mut qd) = (id.start[id.joint], 0.0);
        let measure = |q: f64| match self.counts_per_rev {
            Some(c) => (q / TAU * c).round() / c * TAU,
            None => q,
        };
        let (mut applied, mut previous_q, mut filtered_velocity) = (0.0, measure(q), 0.0);
        let (mut positions, mut torques) = (Vec::new(), Vec::new());
        for k in 0..id.samples() {
            let measured = measure(q);
            let raw_velocity = (measured - previous_q) / dt;
            previous_q = measured;
            filtered_velocity += (raw_velocity - filtered_velocity) * 0.5;
            let command = id.torque_nm(k, 0.1, measured, filtered_velocity).clamp(-15.0, 15.0);
            positions.push(measured);
            torques.push(command);
            // The command acts from the next sample on (synchronous RPDO).
            for _ in 0..substeps {
                let friction = self.viscous * qd + self.coulomb * (qd / 1e-3).tanh();
                let qdd = (applied - friction) / self.inertia;
                q += qd * h + 0.5 * qdd * h * h;
                qd += qdd * h;
            }
            applied = command;
        }
        RunRecord::from_positions(positions[0], &positions, &torques, dt)
    }
}

fn identify(joint: &Joint, id: &Identification) -> Analysis {
    let chain = MeasurementChain { sample_period_s: 1.0 / RATE_HZ, delay_samples: 1 };
    let band = [id.excitation.frequency_hz(id.excitation.harmonics()[0]), 40.0];
    analyse(&joint.run(id), id.excitation.period_samples() as usize, band, &chain).unwrap()
}

#[test]
fn a_linear_joint_is_recovered_exactly() {
    let id = Identification::new(&spec([2.0, 40.0], 3.0, 6.0)).unwrap();
    let joint = Joint { inertia: 0.1019, viscous: 0.175, coulomb: 0.0, counts_per_rev: None };
    let a = identify(&joint, &id);
    let fit = &a.fit;
    assert!((fit.inertia_kgm2 / 0.1019 - 1.0).abs() < 1e-3 && fit.coulomb_nm.abs() < 1e-2, "{fit:?}");
    assert!((fit.damping_nms_per_rad / 0.175 - 1.0).abs() < 0.05, "{fit:?}");
    assert!(fit.relative_error < 1e-2 && fit.coherence_min > 0.999, "{fit:?}");
    assert!(fit.lines >= 15 && fit.band_used_hz[0] == 2.0 && fit.band_used_hz[1] <= 40.0, "{fit:?}");
}

#[test]
fn friction_and_quantisation_leave_the_inertia_within_a_few_percent() {
    let id = Identification::new(&spec([2.0, 40.0], 9.0, 10.0)).unwrap();
    let joint = Joint { inertia: 0.1019, viscous: 0.175, coulomb: 1.734, counts_per_rev: Some(1048576.0) };
    let fit = identify(&joint, &id).fit;
    assert!((fit.inertia_kgm2 / 0.1019 - 1.0).abs() < 0.01, "{fit:?}");
    assert!((fit.damping_nms_per_rad - 0.175).abs() < 0.05 && (fit.coulomb_nm / 1.734 - 1.0).abs() < 0.02, "{fit:?}");
    assert!(fit.relative_error < 0.05, "{fit:?}");
}

#[test]
fn the_excursion_stays_inside_the_prediction() {
    let id = Identification::new(&spec([2.0, 40.0], 7.5, 6.0)).unwrap();
    let joint = Joint { inertia: 0.1019, viscous: 0.0, coulomb: 0.0, counts_per_rev: None };
    let record = joint.run(&id);
    let mut q = 0.0f64;
    let mut worst = 0.0f64;
    for v in &record.velocity_rad_s {
        q += v / RATE_HZ;
        worst = worst.max(q.abs());
    }
    let bound = id.excitation.excursion_bound_rad(0.1019);
    assert!(worst > 0.1 * bound && worst <= bound, "{worst} vs the bound {bound}");
}

#[test]
fn requests_the_cycle_cannot_measure_or_the_joint_cannot_take_are_refused() {
    let err = |s: IdentifySpec| Identification::new(&s).unwrap_err();
    assert!(matches!(err(spec([2.0, 150.0], 3.0, 10.0)), IdentifyError::TooFast { max_hz, .. } if max_hz == 100.0));
    let short = err(spec([0.5, 40.0], 3.0, 5.0));
    assert!(matches!(short, IdentifyError::TooShort { periods: 2, needed: 5, .. }), "{short}");
    assert!(short.to_string().contains("10.00 s"), "{short}");
    assert!(matches!(err(spec([2.0, 40.0], 10.0, 10.0)), IdentifyError::TooMuchTorque { .. }));
    let far = err(IdentifySpec { allowed_rad: [0.99, 1.01], ..spec([2.0, 40.0], 3.0, 10.0) });
    assert!(matches!(far, IdentifyError::TooFar { .. }), "{far}");
    assert!(matches!(err(spec([40.0, 2.0], 3.0, 10.0)), IdentifyError::EmptyBand(_)));
    assert!(matches!(err(spec([2.0, 40.0], -1.0, 10.0)), IdentifyError::NotPositive { .. }));
    assert!(matches!(err(spec([30.0, 40.0], 3.0, 10.0)), IdentifyError::TooFewLines { .. }));
    assert!(matches!(err(IdentifySpec { joint: 2, ..spec([2.0, 40.0], 3.0, 10.0) }), IdentifyError::Joint(2)));
}

#[test]
fn the_controller_excites_only_the_tested_joint_and_ends_at_the_guard() {
    use crate::common::reference_config;
    use crate::config::{ControllerConfig, Mode};
    use crate::controller::Controller;
    use crate::motion::{Motion, MotionKind};
    let config = ControllerConfig { pd_rate_hz: RATE_HZ, modifier_rate_hz: RATE_HZ, ..reference_config(Mode::PdDob) };
    let id = Identification::new(&spec([2.0, 40.0], 3.0, 6.0)).unwrap();
    let mut controller = Controller::new(config, id.start).unwrap();
    controller.start(Motion::Identify(id));
    // The arm does not move: the weak loop adds nothing, the tested joint's torque is the
    // excitation's, its DOB's estimate is not applied.
    let mut q = id.start;
    for k in 0..100 {
        let out = controller.step(&q);
        assert_eq!((out.motion, out.guard_stop, out.disturbance_nm[1]), (MotionKind::Identify, false, 0.0));
        assert!((out.torque_nm[1] - id.excitation_nm(k)).abs() < 1e-12, "{k}: {}", out.torque_nm[1]);
    }
    // Out of where it may be (0.5..1.5 rad): the identification ends there, and the joint holds.
    q[1] = 1.6;
    let out = controller.step(&q);
    assert!(out.guard_stop && out.motion == MotionKind::Hold, "{out:?}");
    assert!(!controller.step(&q).guard_stop);
}
