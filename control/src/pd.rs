//! PD control on the simple equivalent robot dynamics (SERD, `M̂ q̈ = τ`), with acceleration
//! feed-forward: `τ_pd = M̂ (q̈_d + K_d (q̇_d − q̇) + K_p (q_d − q))`.

use crate::JointVector;

/// Per-joint PD gains, in SERD's units so that they set each joint's closed-loop poles
/// directly (`s² + K_d s + K_p`) whatever the joint's inertia.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdGains<const N: usize> {
    /// Position gain `K_p` (1/s²).
    pub kp_per_s2: JointVector<N>,
    /// Velocity gain `K_d` (1/s).
    pub kd_per_s: JointVector<N>,
}

impl<const N: usize> PdGains<N> {
    /// Gains that place both poles of every joint at `−ω` (critically damped).
    pub fn critically_damped(natural_frequency_rad_s: JointVector<N>) -> Self {
        PdGains {
            kp_per_s2: natural_frequency_rad_s.component_mul(&natural_frequency_rad_s),
            kd_per_s: natural_frequency_rad_s * 2.0,
        }
    }
}

/// A joint-space setpoint: position, velocity and acceleration (rad, rad/s, rad/s²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSetpoint<const N: usize> {
    /// `q_d` (rad).
    pub position: JointVector<N>,
    /// `q̇_d` (rad/s).
    pub velocity: JointVector<N>,
    /// `q̈_d` (rad/s²).
    pub acceleration: JointVector<N>,
}

impl<const N: usize> JointSetpoint<N> {
    /// Standing still at `q`.
    pub fn hold(q: JointVector<N>) -> Self {
        JointSetpoint { position: q, velocity: JointVector::zeros(), acceleration: JointVector::zeros() }
    }
}

/// The PD torque on SERD (N m) for nominal inertias `M̂_ii`.
pub fn pd_torque<const N: usize>(
    gains: &PdGains<N>,
    nominal_inertia_kgm2: &JointVector<N>,
    setpoint: &JointSetpoint<N>,
    q: &JointVector<N>,
    qd: &JointVector<N>,
) -> JointVector<N> {
    let acceleration = setpoint.acceleration
        + gains.kd_per_s.component_mul(&(setpoint.velocity - qd))
        + gains.kp_per_s2.component_mul(&(setpoint.position - q));
    nominal_inertia_kgm2.component_mul(&acceleration)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_torque_is_nominal_inertia_times_the_commanded_acceleration() {
        let gains = PdGains::critically_damped(JointVector::<2>::new(10.0, 20.0));
        assert_eq!(gains.kp_per_s2, JointVector::<2>::new(100.0, 400.0));
        assert_eq!(gains.kd_per_s, JointVector::<2>::new(20.0, 40.0));
        let m = JointVector::<2>::new(2.0, 0.1);
        let set = JointSetpoint {
            position: JointVector::<2>::new(0.01, 0.0),
            velocity: JointVector::<2>::new(0.0, 0.5),
            acceleration: JointVector::<2>::new(1.0, -1.0),
        };
        let tau = pd_torque(&gains, &m, &set, &JointVector::zeros(), &JointVector::<2>::new(0.1, 0.0));
        // joint 1: 2·(1 + 20·(−0.1) + 100·0.01) = 0; joint 2: 0.1·(−1 + 40·0.5) = 1.9
        assert!((tau[0] - 0.0).abs() < 1e-12 && (tau[1] - 1.9).abs() < 1e-12, "{tau}");
    }
}
