//! The DC motor's winding, `L di/dt = V - R i - K_V N omega_w`, stepped by implicit Euler.

use crate::params::Motor;

/// One implicit-Euler step of the winding over `h`:
/// `L (i_new - i) = h (V - R i_new - K_V N omega_new)`, solved for the new current:
/// `i_new = decay i + per_volt V - per_wheel_rad_s omega_new`.
///
/// The new current is linear in the new wheel speed, so the integrator eliminates it exactly
/// inside its linear solve. Implicit Euler is stable at any step although `L / R` is only
/// 0.12 ms, and it transfers exactly the right charge: the left-over of a current transient,
/// `decay^k`, sums over the steps to `h decay / (1 - decay) = L / R`, the integral of
/// `exp(-t R / L)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentStep {
    /// Share of the old current left after the step, `L / (L + h R)`.
    pub decay: f64,
    /// Current per volt of terminal voltage, `h / (L + h R)`, A / V.
    pub per_volt_a_v: f64,
    /// Current per rad/s of wheel speed (back-EMF), `h K_V N / (L + h R)`, A s / rad.
    pub per_wheel_rad_s: f64,
}

impl CurrentStep {
    /// The step of `motor`'s winding over `h_s` seconds.
    pub fn new(motor: &Motor, h_s: f64) -> Self {
        let denominator = motor.inductance_h + h_s * motor.resistance_ohm;
        Self {
            decay: motor.inductance_h / denominator,
            per_volt_a_v: h_s / denominator,
            per_wheel_rad_s: h_s * motor.back_emf_v_s_rad * motor.gear_ratio / denominator,
        }
    }

    /// The current at the end of the step, A, from the current at its start, the terminal
    /// voltage held over it and the wheel speed at its end.
    pub fn current_a(&self, current_a: f64, voltage_v: f64, wheel_rad_s: f64) -> f64 {
        self.decay * current_a + self.per_volt_a_v * voltage_v - self.per_wheel_rad_s * wheel_rad_s
    }
}

/// Current that holds a free-running wheel at `wheel_rad_s` against the wheel-side friction `b`
/// (`N K_T i = b omega`), A.
pub fn no_load_current_a(motor: &Motor, wheel_rad_s: f64) -> f64 {
    motor.wheel_friction_n_m_s_rad * wheel_rad_s / (motor.gear_ratio * motor.torque_constant_n_m_a)
}

/// Terminal voltage that holds a free-running wheel at `wheel_rad_s`, V: `R i + N K_V omega`
/// with the no-load current.
pub fn no_load_voltage_v(motor: &Motor, wheel_rad_s: f64) -> f64 {
    motor.resistance_ohm * no_load_current_a(motor, wheel_rad_s)
        + motor.gear_ratio * motor.back_emf_v_s_rad * wheel_rad_s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steady_state_is_a_fixed_point() {
        // At the no-load voltage and speed, V - R i - K_V N w = 0, so the current stays put.
        let motor = Motor::default();
        let wheel_rad_s = 3.0;
        let i = no_load_current_a(&motor, wheel_rad_s);
        let v = no_load_voltage_v(&motor, wheel_rad_s);
        let step = CurrentStep::new(&motor, 1e-3);
        assert!((step.current_a(i, v, wheel_rad_s) - i).abs() < 1e-12);
    }

    #[test]
    fn stalled_motor_settles_at_v_over_r() {
        // Locked wheel, 14.8 V: i -> 14.8 / 1.53 = 9.673 A. With h = 1 ms, h R / L = 8.23, so
        // each step keeps 1 / 9.23 of the gap; 20 steps close it to 1e-19.
        let motor = Motor::default();
        let step = CurrentStep::new(&motor, 1e-3);
        let mut i = 0.0;
        for _ in 0..20 {
            i = step.current_a(i, 14.8, 0.0);
        }
        assert!((i - 14.8 / 1.53).abs() < 1e-9);
    }

    #[test]
    fn transient_charge_is_exact_at_any_step() {
        // Sum of h * (i_k - i_final) over a decaying transient from 1 A to 0 equals L / R
        // (the integral of exp(-t R / L)) for implicit Euler, whatever the step.
        let motor = Motor::default();
        for h in [1e-5, 1e-4, 1e-3] {
            let step = CurrentStep::new(&motor, h);
            let (mut i, mut charge) = (1.0, 0.0);
            for _ in 0..200_000 {
                i = step.current_a(i, 0.0, 0.0);
                charge += h * i;
                if i < 1e-18 {
                    break;
                }
            }
            let l_over_r = motor.inductance_h / motor.resistance_ohm;
            assert!(
                (charge - l_over_r).abs() < 1e-9 * l_over_r,
                "h {h}: {charge} vs {l_over_r}"
            );
        }
    }
}
