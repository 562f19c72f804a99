//! The category-1 stop (`Controller::controlled_stop`) on the full rigid-body arm with friction:
//! a joint moving at 2 rad/s comes to rest within the distance its torque limit allows, from
//! where the arm is; with a payload it cannot brake as planned, it still comes to rest without
//! swinging back past where it stopped.

mod common;

use common::reference_config;
use scarad_control::{ArmModel, Controller, JointMove, JointVector, Mode, Motion, MotionKind};

/// A joint-1 move at 2 rad/s on the arm `plant`, stopped under control once it cruises. Returns
/// the distance joint 1 went on from the stop's start (rad), the largest swing back from the
/// farthest point (rad), the speed it stopped from, its inertia then, and whether the stop ended.
fn stop_at_cruise(plant: ArmModel) -> (f64, f64, f64, f64, bool) {
    let config = reference_config(Mode::Lookahead);
    let dt = 1.0 / config.pd_rate_hz;
    let (mut q, mut qd) = (JointVector::<2>::new(-1.0, 1.6), JointVector::<2>::zeros());
    let mut controller = Controller::new(config, q).unwrap();
    let end = JointVector::<2>::new(2.0, 1.6);
    let m = JointMove::new(q, end, &JointVector::<2>::new(2.0, 2.0), &JointVector::<2>::new(40.0, 100.0)).unwrap();
    assert!(controller.start(Motion::Joint(m)));
    let mut in_flight = JointVector::zeros();
    let mut step = |controller: &mut Controller, q: &mut JointVector<2>, qd: &mut JointVector<2>| {
        let out = controller.step(q);
        // One period of actuation delay, as the reference configuration says.
        let qdd = plant.forward_dynamics(q, qd, &in_flight);
        in_flight = out.torque_nm;
        *q += *qd * dt + qdd * (0.5 * dt * dt);
        *qd += qdd * dt;
        out
    };
    while qd[0] < 1.99 {
        step(&mut controller, &mut q, &mut qd);
    }
    let (q0, v0, inertia) = (q[0], qd[0], plant.mass_matrix(&q)[(0, 0)]);
    controller.controlled_stop(false);
    let (mut farthest, mut swing, mut ended) = (q0, 0.0f64, false);
    for _ in 0..(3.0 / dt) as usize {
        let out = step(&mut controller, &mut q, &mut qd);
        farthest = farthest.max(q[0]);
        swing = swing.max(farthest - q[0]);
        ended |= out.motion == MotionKind::Hold;
    }
    let allowed = v0 * v0 * inertia / (2.0 * 115.0);
    println!(
        "from {v0:.3} rad/s: {:.5} rad ({:.3} × the torque limit's {allowed:.5}), swung back {swing:.2e}",
        farthest - q0,
        (farthest - q0) / allowed
    );
    (farthest - q0, swing, v0, inertia, ended)
}

#[test]
fn a_joint_at_2_rad_s_stops_within_the_braking_distance_of_its_torque_limit() {
    let (travelled, swing, v0, inertia, ended) = stop_at_cruise(ArmModel::cicese());
    let allowed = v0 * v0 * inertia / (2.0 * 115.0);
    assert!(ended, "the stop ended in a hold");
    assert!(travelled <= 1.2 * allowed, "{travelled} rad, {allowed} rad allowed");
    // Not a soft stop either: at the admissible deceleration, within 10 % of the torque's.
    assert!(travelled >= 0.8 * allowed, "{travelled} rad, {allowed} rad allowed");
    assert!(swing < 1e-3, "swung back {swing} rad");
}

#[test]
fn a_payload_the_stop_cannot_brake_as_planned_still_comes_to_rest_where_it_can() {
    let plant = ArmModel { payload_kg: 20.0, ..ArmModel::cicese() };
    let (travelled, swing, v0, inertia, ended) = stop_at_cruise(plant);
    let allowed = v0 * v0 * inertia / (2.0 * 115.0);
    assert!(ended, "the stop ended in a hold");
    assert!(travelled <= 1.2 * allowed, "{travelled} rad, {allowed} rad allowed");
    // The setpoint goes with the arm where it runs ahead: nothing pulls it back.
    assert!(swing < 0.01 * travelled, "swung back {swing} rad of {travelled}");
}
