//! The motor controller's own wheel-speed PI loop, with its tuning and anti-windup.

use crate::params::Motor;

/// Gains of the speed loop that the motor controller runs on each wheel.
///
/// Tuning (pole cancellation). With the winding's electrical lag neglected (`L / R` = 0.12 ms
/// against tens of ms), a free wheel answers the terminal voltage as a first-order lag:
/// `J_eff w' = N K_T (V - N K_V w) / R - b w`, i.e. `w / V = G / (tau_m s + 1)` with
/// `G = N K_T / (N^2 K_T K_V + R b)` and `tau_m = J_eff R / (N^2 K_T K_V + R b)`.
/// The PI `V = Kp (e + (1 / Ti) int e)` with `Ti = tau_m` cancels that pole, leaving the loop
/// `Kp G / (Ti s)` and the closed loop `1 / (tau_c s + 1)` with `tau_c = Ti / (Kp G)`. So
/// `Kp = tau_m / (G tau_c)` for the time constant `tau_c` the controller is tuned for
/// (`motor.speed_loop_time_constant_s`). Table 1: `tau_m` = 51.9 ms, `G` = 0.375 rad/s per V,
/// `Kp` = 4.61 V per rad/s for `tau_c` = 30 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedLoopGains {
    /// Proportional gain, V per rad/s of wheel-speed error.
    pub kp_v_s_rad: f64,
    /// Integral time, s.
    pub integral_time_s: f64,
    /// Output limit (the supply), V.
    pub supply_v: f64,
}

impl SpeedLoopGains {
    /// Gains that give `motor` a first-order closed loop with its `speed_loop_time_constant_s`.
    pub fn tuned(motor: &Motor) -> Self {
        let n = motor.gear_ratio;
        let damping = n * n * motor.torque_constant_n_m_a * motor.back_emf_v_s_rad
            + motor.resistance_ohm * motor.wheel_friction_n_m_s_rad;
        let gain_rad_s_v = n * motor.torque_constant_n_m_a / damping;
        let mechanical_s = motor.reflected_inertia_kg_m2() * motor.resistance_ohm / damping;
        Self {
            kp_v_s_rad: mechanical_s / (gain_rad_s_v * motor.speed_loop_time_constant_s),
            integral_time_s: mechanical_s,
            supply_v: motor.supply_v,
        }
    }
}

/// What one update of the speed loop decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedLoopOutput {
    /// Terminal voltage to hold until the next update, within `+/- supply_v`, V.
    pub voltage_v: f64,
    /// Proportional term, V.
    pub proportional_v: f64,
    /// Integral state after the update, V (within `+/- supply_v`).
    pub integral_v: f64,
}

/// One update of the PI speed loop: `V = sat(Kp e + I)` with `e = setpoint - measured`, then
/// `I += (Kp / Ti) e dt` (forward Euler, as the microcontroller does it).
///
/// Anti-windup by conditional integration: while the output is saturated the integral only
/// moves in the direction that leaves saturation, and it never exceeds the supply itself, so
/// the loop recovers at once when the setpoint comes back within reach.
pub fn speed_loop(
    gains: &SpeedLoopGains,
    integral_v: f64,
    setpoint_rad_s: f64,
    measured_rad_s: f64,
    dt_s: f64,
) -> SpeedLoopOutput {
    let error = setpoint_rad_s - measured_rad_s;
    let proportional_v = gains.kp_v_s_rad * error;
    let unsaturated_v = proportional_v + integral_v;
    let voltage_v = unsaturated_v.clamp(-gains.supply_v, gains.supply_v);
    let pushes_further = (unsaturated_v > gains.supply_v && error > 0.0)
        || (unsaturated_v < -gains.supply_v && error < 0.0);
    let integral_v = if pushes_further {
        integral_v
    } else {
        (integral_v + gains.kp_v_s_rad / gains.integral_time_s * error * dt_s)
            .clamp(-gains.supply_v, gains.supply_v)
    };
    SpeedLoopOutput {
        voltage_v,
        proportional_v,
        integral_v,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_1_tuning() {
        // N^2 K_T K_V + R b = 16384 * 0.0208^2 + 1.53 * 0.01 = 7.0884 + 0.0153 = 7.1037 N m s;
        // J_eff = 16384 * 1.47e-5 = 0.24084 kg m^2; tau_m = 0.24084 * 1.53 / 7.1037 = 51.87 ms;
        // G = 128 * 0.0208 / 7.1037 = 0.37479; Kp = 0.05187 / (0.37479 * 0.03) = 4.613.
        let g = SpeedLoopGains::tuned(&Motor::default());
        assert!(
            (g.integral_time_s - 0.051_873).abs() < 1e-5,
            "{}",
            g.integral_time_s
        );
        assert!((g.kp_v_s_rad - 4.6135).abs() < 1e-3, "{}", g.kp_v_s_rad);
    }

    #[test]
    fn closed_loop_on_the_model_plant_has_the_tuned_time_constant() {
        // Simulate the free wheel the tuning assumes (no inductance) from rest to a 1 rad/s step:
        // a first-order loop reaches 1 - 1/e = 63.2 % at tau_c = 30 ms.
        let m = Motor::default();
        let g = SpeedLoopGains::tuned(&m);
        let n = m.gear_ratio;
        let dt = 1e-5;
        let (mut w, mut integral) = (0.0, 0.0);
        let mut t = 0.0;
        while w < 1.0 - (-1.0f64).exp() {
            let out = speed_loop(&g, integral, 1.0, w, dt);
            integral = out.integral_v;
            let current = (out.voltage_v - n * m.back_emf_v_s_rad * w) / m.resistance_ohm;
            let torque = n * m.torque_constant_n_m_a * current - m.wheel_friction_n_m_s_rad * w;
            w += dt * torque / m.reflected_inertia_kg_m2();
            t += dt;
        }
        assert!((t - 0.030).abs() < 2e-4, "63 % rise at {t} s");
    }

    #[test]
    fn output_never_exceeds_the_supply_and_integral_does_not_wind_up() {
        let g = SpeedLoopGains::tuned(&Motor::default());
        let mut integral = 0.0;
        // A setpoint far out of reach for 10 s: the output pins at 14.8 V ...
        for _ in 0..10_000 {
            let out = speed_loop(&g, integral, 20.0, 5.0, 1e-3);
            assert!(out.voltage_v.abs() <= 14.8);
            integral = out.integral_v;
        }
        assert!(integral <= 14.8);
        // ... and the moment the error reverses, the output leaves saturation: with the
        // integral at most 14.8 V, an error of -1 rad/s gives at most 14.8 - 4.61 = 10.2 V.
        let out = speed_loop(&g, integral, 4.0, 5.0, 1e-3);
        assert!(out.voltage_v < 10.3, "{}", out.voltage_v);
    }

    #[test]
    fn zero_error_holds_the_integral_as_the_output() {
        let g = SpeedLoopGains::tuned(&Motor::default());
        let out = speed_loop(&g, 4.2, 1.5, 1.5, 1e-3);
        assert_eq!(
            (out.voltage_v, out.integral_v, out.proportional_v),
            (4.2, 4.2, 0.0)
        );
    }
}
