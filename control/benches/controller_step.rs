//! One controller step in each mode, at the paper's rates (PD/DOB 10 kHz, modifier 1 kHz),
//! in the middle of paper-line's saturated start.

use criterion::{criterion_group, criterion_main, Criterion};
use scarad_control::controller::{Controller, ControllerConfig, Mode};
use scarad_control::dob::DobConfig;
use scarad_control::kinematics::{Elbow, TwoLink};
use scarad_control::modifier::RecoveryGains;
use scarad_control::pd::PdGains;
use scarad_control::trajectory::LineTrajectory;
use scarad_control::{Cartesian, JointVector};
use std::hint::black_box;

fn config(mode: Mode) -> ControllerConfig {
    ControllerConfig {
        mode,
        kinematics: TwoLink { l1: 0.45, l2: 0.45 },
        elbow: Elbow::Up,
        torque_limit_nm: JointVector::<2>::new(115.0, 15.0),
        dob: DobConfig {
            nominal_inertia_kgm2: JointVector::<2>::new(2.28, 0.1),
            bandwidth_rad_s: JointVector::<2>::new(500.0, 500.0),
            order: 1,
        },
        gains: PdGains::critically_damped(JointVector::<2>::new(60.0, 60.0)),
        velocity_filter_rad_s: JointVector::<2>::new(2000.0, 2000.0),
        recovery: RecoveryGains { kv_per_s: 40.0, kp_per_s2: 400.0 },
        pd_rate_hz: 10_000.0,
        modifier_rate_hz: 1_000.0,
    }
}

fn bench(c: &mut Criterion) {
    let kin = TwoLink { l1: 0.45, l2: 0.45 };
    let trajectory =
        LineTrajectory::new(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8, 2.0, 82.0).unwrap();
    let q0 = kin.inverse(&Cartesian::new(0.4, 0.4), Elbow::Up).unwrap();
    let mut group = c.benchmark_group("controller_step");
    for mode in Mode::ALL {
        let mut controller = Controller::new(config(mode), q0).unwrap();
        controller.start(trajectory);
        // Each iteration sees a slightly different measurement, as on the arm; the sequence
        // stays near the start so every iteration runs the same branches.
        let mut k = 0u32;
        group.bench_function(mode.name(), |b| {
            b.iter(|| {
                k = k.wrapping_add(1);
                let dq = f64::from(k % 64) * 1e-6;
                black_box(controller.step(black_box(&(q0 + JointVector::<2>::new(-dq, dq)))))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
