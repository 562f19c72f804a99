//! The nominal speed profile along a path: a trapezoid in time, as in the paper.

/// Why a trajectory could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TrajectoryError {
    /// A value that must be positive and finite was not.
    #[error("{what} must be positive and finite, got {value}")]
    NotPositive {
        /// Which quantity.
        what: &'static str,
        /// The value given.
        value: f64,
    },
}

fn positive(what: &'static str, value: f64) -> Result<f64, TrajectoryError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(TrajectoryError::NotPositive { what, value })
    }
}

/// Distance, speed and acceleration along a path at one instant of a profile (m, m/s, m/s²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfilePoint {
    /// Distance from the start `s` (m).
    pub s: f64,
    /// Speed `ṡ` (m/s).
    pub speed: f64,
    /// Acceleration along the path `s̈` (m/s²).
    pub accel: f64,
}

/// Trapezoidal speed profile over a distance: accelerate at `a`, cruise at `v`, decelerate
/// at `a`. When the distance is too short to reach `v`, the profile is triangular.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    length_m: f64,
    accel_m_s2: f64,
    /// The speed actually reached (≤ the requested cruise speed).
    peak_speed_m_s: f64,
    accel_time_s: f64,
    cruise_time_s: f64,
}

impl Trapezoid {
    /// The profile over `length_m` with cruise speed `speed_m_s` and acceleration `accel_m_s2`.
    pub fn new(length_m: f64, speed_m_s: f64, accel_m_s2: f64) -> Result<Self, TrajectoryError> {
        let length_m = positive("path length (m)", length_m)?;
        let speed = positive("cruise speed (m/s)", speed_m_s)?;
        let accel_m_s2 = positive("acceleration (m/s²)", accel_m_s2)?;
        let peak_speed_m_s = speed.min((accel_m_s2 * length_m).sqrt());
        let accel_time_s = peak_speed_m_s / accel_m_s2;
        let cruise_time_s = (length_m - peak_speed_m_s * accel_time_s) / peak_speed_m_s;
        Ok(Trapezoid { length_m, accel_m_s2, peak_speed_m_s, accel_time_s, cruise_time_s })
    }

    /// Total time of the profile (s).
    pub fn duration_s(&self) -> f64 {
        2.0 * self.accel_time_s + self.cruise_time_s
    }

    /// The distance covered (m).
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// The acceleration and deceleration (m/s², or 1/s² for a normalised profile).
    pub fn accel(&self) -> f64 {
        self.accel_m_s2
    }

    /// The profile at time `t_s` after its start; before 0 it is at rest at the start, after
    /// its end at rest at the end.
    pub fn sample(&self, t_s: f64) -> ProfilePoint {
        let (a, v, ta) = (self.accel_m_s2, self.peak_speed_m_s, self.accel_time_s);
        let t_decel = ta + self.cruise_time_s;
        if t_s <= 0.0 {
            ProfilePoint { s: 0.0, speed: 0.0, accel: 0.0 }
        } else if t_s < ta {
            ProfilePoint { s: 0.5 * a * t_s * t_s, speed: a * t_s, accel: a }
        } else if t_s < t_decel {
            ProfilePoint { s: 0.5 * v * ta + v * (t_s - ta), speed: v, accel: 0.0 }
        } else if t_s < self.duration_s() {
            let r = self.duration_s() - t_s;
            ProfilePoint { s: self.length_m - 0.5 * a * r * r, speed: a * r, accel: -a }
        } else {
            ProfilePoint { s: self.length_m, speed: 0.0, accel: 0.0 }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_profile_takes_0_424_s() {
        let p = Trapezoid::new(0.8, 2.0, 82.0).unwrap();
        assert!((p.duration_s() - 0.42439).abs() < 1e-4, "{}", p.duration_s());
        assert_eq!(p.sample(p.duration_s() + 1.0).s, 0.8);
    }

    #[test]
    fn profile_is_continuous_and_integrates_consistently() {
        for (len, v, a) in [(0.8, 2.0, 82.0), (0.01, 2.0, 82.0), (0.4, 0.5, 3.0)] {
            let p = Trapezoid::new(len, v, a).unwrap();
            let dt = 1e-6;
            let (mut s, mut sd) = (0.0, 0.0);
            let mut t = 0.0;
            while t < p.duration_s() {
                let x = p.sample(t + 0.5 * dt);
                s += sd * dt + 0.5 * x.accel * dt * dt;
                sd += x.accel * dt;
                t += dt;
            }
            assert!((s - len).abs() < 1e-4 * len.max(1e-2), "{len}: {s}");
            assert!(sd.abs() < 1e-3, "{len}: ends at {sd} m/s");
            let peak = p.sample(0.5 * p.duration_s()).speed;
            assert!(peak <= v + 1e-12 && (peak - v.min((a * len).sqrt())).abs() < 1e-9);
        }
    }

    #[test]
    fn degenerate_inputs_are_rejected() {
        assert!(Trapezoid::new(0.0, 1.0, 1.0).is_err());
        let e = Trapezoid::new(1.0, f64::NAN, 1.0).unwrap_err();
        assert!(e.to_string().contains("cruise speed"), "{e}");
    }
}
