//! The controller configuration the integration tests share: DESIGN.md §2's arm with the project's
//! gains (§2.6), PD/DOB at 10 kHz, the modifier at 1 kHz, a synchronous RPDO's delay.

use scarad_control::{
    ArmModel, ControllerConfig, DobConfig, JointVector, LookaheadConfig, Mode, PdGains, RecoveryGains, TwoLink,
    VelocitySensing,
};

pub fn reference_config(mode: Mode) -> ControllerConfig {
    ControllerConfig {
        mode,
        kinematics: TwoLink { l1: 0.45, l2: 0.45 },
        torque_limit_nm: JointVector::<2>::new(115.0, 15.0),
        dob: DobConfig {
            nominal_inertia_kgm2: JointVector::<2>::new(2.28, 0.1),
            bandwidth_rad_s: JointVector::<2>::new(500.0, 500.0),
            order: 2,
        },
        gains: PdGains::critically_damped(JointVector::<2>::new(60.0, 60.0)),
        velocity: VelocitySensing::LowPass { cutoff_rad_s: JointVector::<2>::new(2000.0, 2000.0) },
        recovery: RecoveryGains { kv_per_s: 40.0, kp_per_s2: 400.0 },
        lookahead: LookaheadConfig::default(),
        nominal_model: Some(ArmModel::cicese()),
        pd_rate_hz: 10_000.0,
        modifier_rate_hz: 1_000.0,
        actuation_delay_cycles: 1,
    }
}
