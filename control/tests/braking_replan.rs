//! The exchange of braking re-plans between the controller and whoever plans outside its
//! loop: an answer reaches only the motion it was made for, and what one path identified is
//! planned for from the start of the next.

mod common;

use common::reference_config;
use scarad_control::{
    Braking, BrakingInstall, BrakingReplan, Cartesian, Controller, Elbow, Mode, Motion, Path, PathMotion,
    SerdCorrection, Timing,
};

#[test]
fn a_replan_reaches_its_own_motion_and_the_next_path_starts_from_it() {
    let config = reference_config(Mode::Lookahead);
    let start = Cartesian::new(0.4, 0.4);
    let line = Path::line(start, Cartesian::new(18.0, -80.0), 0.8).unwrap();
    let motion = PathMotion::plan(&config, line, Elbow::Up, 2.0, 82.0).unwrap();
    let mut controller = Controller::new(config, config.kinematics.inverse(&start, Elbow::Up).unwrap()).unwrap();
    assert!(controller.start(Motion::Path(motion)));
    assert_eq!(controller.take_braking_replan(), None, "nothing identified yet");

    let payload = SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg: 2.0 };
    let request = |serial| BrakingReplan {
        motion_serial: serial,
        path: line,
        elbow: Elbow::Up,
        speed_cap_m_s: 2.0,
        correction: payload,
    };
    let braking = request(controller.motion_serial()).plan(&config);
    let stale = Braking { motion_serial: controller.motion_serial().wrapping_sub(1), ..braking };
    assert_eq!(controller.install_braking(&stale), BrakingInstall::Stale, "an answer for another motion is ignored");
    assert_ne!(controller.install_braking(&braking), BrakingInstall::Stale);
    let limit = controller.braking_limit().expect("a lookahead path brakes on a limit");
    assert_eq!(Ok(*limit), braking.limit);
    // A payload must brake earlier: near the end the limit with it is below SERD's.
    let Timing::Lookahead(serd) = motion.timing else { panic!() };
    let s = 0.7;
    assert!(limit.sdot_sq(s) < serd.sdot_sq(s), "{} vs {}", limit.sdot_sq(s), serd.sdot_sq(s));

    // The next path asks for a plan with what was identified, at once, for itself.
    assert!(controller.start(Motion::Path(motion)));
    let next = controller.take_braking_replan().expect("the payload is carried over");
    assert_eq!(next.correction, payload);
    assert_eq!(next.motion_serial, controller.motion_serial());
    assert_eq!(controller.take_braking_replan(), None, "asked once");
}
