//! The controller step must not allocate (DESIGN.md §5): assert_no_alloc's allocator around
//! thousands of steps in every mode, through every kind of motion and its stop, saturation,
//! recovery, the end of the move and the exchange of a braking re-plan.

mod common;

use common::reference_config;
use scarad_control::identify::{Identification, IdentifySpec};
use scarad_control::{
    Braking, BrakingInstall, BrakingReplan, Cartesian, Controller, ControllerConfig, Elbow, EstimatorConfig, Jog,
    JogSpace, JointMove, JointVector, Mode, Motion, Path, PathMotion, SerdCorrection, TwoLink, VelocitySensing,
};

use assert_no_alloc::{assert_no_alloc, reset_violation_count, violation_count, AllocDisabler};

#[global_allocator]
static ALLOCATOR: AllocDisabler = AllocDisabler;

/// (De)allocations made by this thread while `f` runs.
fn count_allocations(f: impl FnOnce()) -> u32 {
    reset_violation_count();
    assert_no_alloc(f);
    violation_count()
}

#[test]
fn controller_step_does_not_allocate() {
    let kin = TwoLink { l1: 0.45, l2: 0.45 };
    let line = Path::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
    let arc = Path::arc(Cartesian::new(0.4, 0.4), Cartesian::new(0.4, 0.2), -1.5).unwrap();
    // The encoder difference through a low-pass, and the state estimator with its holding and
    // its noise adaptation.
    let estimating = VelocitySensing::Estimator {
        estimator: EstimatorConfig {
            bandwidth_rad_s: JointVector::repeat(1500.0),
            holding_bandwidth_rad_s: JointVector::repeat(300.0),
            feedback_bandwidth_rad_s: JointVector::repeat(1200.0),
        },
        hold_window_rad: JointVector::repeat(2e-5),
        reference_noise_rad: Some(JointVector::repeat(6e-6)),
    };
    let sensings = [reference_config(Mode::Pd).velocity, estimating];
    for (mode, velocity) in Mode::ALL.into_iter().flat_map(|m| sensings.map(|v| (m, v))) {
        let config = ControllerConfig { velocity, ..reference_config(mode) };
        let q0 = kin.inverse(&Cartesian::new(0.4, 0.4), Elbow::Up).unwrap();
        let mut controller = Controller::new(config, q0).unwrap();
        // Planning allocates; it happens before the motion reaches the real-time loop.
        let along_line = Motion::Path(PathMotion::plan(&config, line, Elbow::Up, 2.0, 82.0).unwrap());
        let along_arc = Motion::Path(PathMotion::plan(&config, arc, Elbow::Up, 1.5, 30.0).unwrap());
        // A braking re-plan, made outside the loop, to install in it.
        let replan = BrakingReplan {
            motion_serial: 0,
            path: line,
            elbow: Elbow::Up,
            speed_cap_m_s: 2.0,
            correction: SerdCorrection { coupling_kgm2: 0.07, tip_mass_kg: 2.0 },
        };
        let braking = replan.plan(&config);
        controller.start(along_line);
        // A crude stand-in for the arm: the measured position follows the setpoint one step
        // late, so the controller sees motion, saturation and the end of the move.
        let mut q = q0;
        let mut saturated = 0;
        let joint_move = JointMove::new(
            q0,
            q0 + JointVector::<2>::new(0.1, -0.1),
            &JointVector::repeat(1.0),
            &JointVector::repeat(5.0),
        )
        .unwrap();
        let jog = Jog {
            space: JogSpace::Cartesian,
            target: JointVector::<2>::new(0.05, 0.0),
            accel: JointVector::repeat(1.0),
            limits: scarad_control::JogLimits {
                min_rad: JointVector::repeat(-3.0),
                max_rad: JointVector::repeat(3.0),
                decel_rad_s2: JointVector::repeat(5.0),
            },
        };
        let identification = Identification::new(&IdentifySpec {
            joint: 1,
            start: q0,
            band_hz: [5.0, 40.0],
            peak_torque_nm: 3.0,
            duration_s: 1.0,
            sample_rate_hz: config.pd_rate_hz,
            inertia_guess_kgm2: 0.1,
            torque_limit_nm: 15.0,
            allowed_rad: [q0[1] - 1.0, q0[1] + 1.0],
        })
        .unwrap();
        // Which kinds of motion (`MotionKind as usize`) the run followed.
        let mut followed = [false; 6];
        let allocations = count_allocations(|| {
            for k in 0..7_000 {
                // Every motion and every command the real-time thread may give, inside the count.
                let started = match k {
                    2_000 => controller.start(Motion::Joint(joint_move)),
                    3_000 => controller.start(Motion::Jog(jog)),
                    4_500 => controller.start(along_arc),
                    5_200 => controller.start(along_line),
                    6_000 => controller.start(Motion::Identify(identification)),
                    _ => true,
                };
                assert!(started, "every motion is for this controller");
                match k {
                    1_000 | 2_500 | 5_000 | 6_500 => controller.stop(),
                    4_000 => controller.set_jog_target(JointVector::zeros()),
                    5_300 if mode == Mode::Lookahead => {
                        let current = Braking { motion_serial: controller.motion_serial(), ..braking };
                        let installed = controller.install_braking(&current);
                        assert_ne!(installed, BrakingInstall::Stale, "the re-plan is for this motion");
                    }
                    _ => {}
                }
                std::hint::black_box(controller.take_braking_replan());
                let out = controller.step(&q);
                saturated += usize::from(out.modification.is_saturated());
                followed[out.motion as usize] = true;
                q = out.setpoint.position;
            }
        });
        assert_eq!(allocations, 0, "{mode}: {allocations} allocations in 7000 steps");
        assert_eq!(followed, [true; 6], "{mode}: the run must follow every kind of motion");
        if matches!(mode, Mode::Proposed | Mode::Lookahead) {
            assert!(saturated > 0, "the run must exercise the modifier's saturated branch");
        }
    }
    assert!(count_allocations(|| drop(std::hint::black_box(vec![0u8; 64]))) > 0, "the counter counts");
}
