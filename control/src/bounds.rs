//! Torque bounds: the amplifier limit `τ_lim`, and the bound left for the PD after the DOB's
//! share, `τ_max = τ_lim − δ̂` (the paper's eq. 12), taken per sign.

use crate::JointVector;

/// A box `lower ≤ τ ≤ upper` per joint (N m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueBounds<const N: usize> {
    /// Lowest admissible torque per joint (N m).
    pub lower: JointVector<N>,
    /// Highest admissible torque per joint (N m).
    pub upper: JointVector<N>,
}

impl<const N: usize> TorqueBounds<N> {
    /// `−τ_lim ≤ τ ≤ τ_lim`.
    pub fn symmetric(limit_nm: &JointVector<N>) -> Self {
        TorqueBounds { lower: -limit_nm, upper: *limit_nm }
    }

    /// What the PD may use once the DOB has added `δ̂`: `−τ_lim − δ̂ ≤ τ_pd ≤ τ_lim − δ̂`.
    pub fn after_disturbance(limit_nm: &JointVector<N>, delta_hat_nm: &JointVector<N>) -> Self {
        TorqueBounds { lower: -limit_nm - delta_hat_nm, upper: limit_nm - delta_hat_nm }
    }

    /// Clamps each joint into its bounds.
    pub fn clip(&self, tau: &JointVector<N>) -> JointVector<N> {
        JointVector::from_fn(|i, _| tau[i].clamp(self.lower[i], self.upper[i]))
    }

    /// Which joints of `tau` sit on (or beyond) a bound, within `tolerance_nm`.
    pub fn at_bound(&self, tau: &JointVector<N>, tolerance_nm: f64) -> [bool; N] {
        std::array::from_fn(|i| tau[i] >= self.upper[i] - tolerance_nm || tau[i] <= self.lower[i] + tolerance_nm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_bound_plus_disturbance_stays_inside_the_amplifier_limit() {
        let lim = JointVector::<2>::new(115.0, 15.0);
        let delta = JointVector::<2>::new(20.0, -3.0);
        let b = TorqueBounds::after_disturbance(&lim, &delta);
        assert_eq!(b.upper, JointVector::<2>::new(95.0, 18.0));
        assert_eq!(b.lower, JointVector::<2>::new(-135.0, -12.0));
        let total = b.clip(&JointVector::<2>::new(500.0, -500.0)) + delta;
        assert_eq!(total, JointVector::<2>::new(115.0, -15.0));
        assert_eq!(b.at_bound(&JointVector::<2>::new(95.0, 0.0), 1e-9), [true, false]);
    }
}
