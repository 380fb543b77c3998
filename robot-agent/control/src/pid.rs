//! PID on the joint-angle error (Eq. 13) with anti-windup, returning its term breakdown.
//!
//! The integral is stored as the integral *term* (`Ki * int(e) dt`, rad/s), not as `int(e)`,
//! so a live change of `Ki` does not make the output jump. Anti-windup is twofold: the term is
//! bounded, and it stops integrating while the output is saturated in the direction the error
//! would push it (conditional integration).

use crate::params::Gains;

/// The PID's memory between steps.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PidState {
    /// Integral term `Ki * int(e dt)`, rad/s.
    pub integral_rad_s: f64,
}

/// What the PID computed this step; `output` is what the law uses.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PidTerms {
    /// Proportional term `Kp e`, rad/s.
    pub p: f64,
    /// Integral term, rad/s.
    pub i: f64,
    /// Derivative term `Kd e_dot`, rad/s.
    pub d: f64,
    /// Sum of the terms, clamped to the output window, rad/s.
    pub output: f64,
}

/// The window the PID output must stay in and the bound on its integral term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidBounds {
    /// Lowest output, rad/s.
    pub output_min: f64,
    /// Highest output, rad/s.
    pub output_max: f64,
    /// Bound on |integral term|, rad/s.
    pub integral_max: f64,
}

/// One PID step: `u = Kp e + Ki int(e) + Kd e_dot` (Eq. 13), with the error `e` (rad), its rate
/// `e_dot` (rad/s, measured rather than differenced, Eq. 12) and the step `dt_s`.
///
/// ```
/// use control::pid::{PidBounds, PidState, step};
/// use control::params::Gains;
///
/// let gains = Gains { kp: 1.0, ki: 2.0, kd: 0.5 };
/// let bounds = PidBounds { output_min: -0.5, output_max: 0.5, integral_max: 0.2 };
/// // 0.1 rad of error, closing at 0.05 rad/s, over one 10 ms tick.
/// let (state, terms) = step(PidState::default(), 0.1, -0.05, 0.01, &gains, &bounds);
/// assert_eq!(terms.p, 0.1);
/// assert!((terms.i - 0.002).abs() < 1e-12); // Ki e dt
/// assert_eq!(terms.d, -0.025);
/// assert!((terms.output - 0.077).abs() < 1e-12);
/// // A large error saturates the output, and the integral stops growing (anti-windup).
/// let (held, big) = step(state, 5.0, 0.0, 0.01, &gains, &bounds);
/// assert_eq!(big.output, 0.5);
/// assert_eq!(held, state);
/// ```
pub fn step(
    state: PidState,
    error_rad: f64,
    error_rate_rad_s: f64,
    dt_s: f64,
    gains: &Gains,
    bounds: &PidBounds,
) -> (PidState, PidTerms) {
    let p = gains.kp * error_rad;
    let d = gains.kd * error_rate_rad_s;
    let candidate = (state.integral_rad_s + gains.ki * error_rad * dt_s)
        .clamp(-bounds.integral_max, bounds.integral_max);
    let unsaturated = p + candidate + d;
    // Conditional integration: keep the old integral if the new one would push an already
    // saturated output further out.
    let winds_up = (unsaturated > bounds.output_max && candidate > state.integral_rad_s)
        || (unsaturated < bounds.output_min && candidate < state.integral_rad_s);
    let i = if winds_up {
        state.integral_rad_s
    } else {
        candidate
    };
    let sum = p + i + d;
    // Opposite infinities (gains far beyond sense, or a non-finite measurement) sum to NaN,
    // which `clamp` would pass through: no correction then, rather than a NaN wheel speed.
    let output = if sum.is_nan() {
        0.0
    } else {
        sum.clamp(bounds.output_min, bounds.output_max)
    };
    (PidState { integral_rad_s: i }, PidTerms { p, i, d, output })
}

#[cfg(test)]
mod tests {
    use super::*;

    const WIDE: PidBounds = PidBounds {
        output_min: -10.0,
        output_max: 10.0,
        integral_max: 5.0,
    };

    #[test]
    fn opposite_infinities_give_no_correction_not_nan() {
        let huge = Gains {
            kp: f64::MAX,
            ki: 0.0,
            kd: f64::MAX,
        };
        // P = +inf, D = -inf: their sum is NaN, which clamp would let through.
        let (_, t) = step(PidState::default(), 10.0, -10.0, 0.01, &huge, &WIDE);
        assert_eq!(t.output, 0.0);
    }

    #[test]
    fn terms_add_up() {
        let gains = Gains {
            kp: 1.0,
            ki: 2.0,
            kd: 0.5,
        };
        // e = 0.1 rad, e_dot = 0.2 rad/s, dt = 0.01 s: P = 0.1, I = 2 * 0.1 * 0.01 = 0.002,
        // D = 0.5 * 0.2 = 0.1, output = 0.202.
        let (s, t) = step(PidState::default(), 0.1, 0.2, 0.01, &gains, &WIDE);
        assert!(
            (t.p - 0.1).abs() < 1e-15 && (t.i - 0.002).abs() < 1e-15 && (t.d - 0.1).abs() < 1e-15
        );
        assert!((t.output - 0.202).abs() < 1e-15);
        assert_eq!(s.integral_rad_s, t.i);
    }

    #[test]
    fn integral_does_not_wind_up_while_saturated() {
        let gains = Gains {
            kp: 1.0,
            ki: 1.0,
            kd: 0.0,
        };
        let bounds = PidBounds {
            output_min: -0.5,
            output_max: 0.5,
            integral_max: 5.0,
        };
        let mut s = PidState::default();
        for _ in 0..1000 {
            (s, _) = step(s, 1.0, 0.0, 0.01, &gains, &bounds);
        }
        // P alone (1.0) saturates the output at 0.5, so the integral never starts.
        assert_eq!(s.integral_rad_s, 0.0);
        // When the error reverses, the output leaves saturation at once.
        let (_, t) = step(s, -0.2, 0.0, 0.01, &gains, &bounds);
        assert!((t.output + 0.2 + 0.002).abs() < 1e-12, "{}", t.output);
    }

    #[test]
    fn integral_term_is_bounded() {
        let gains = Gains {
            kp: 0.0,
            ki: 1.0,
            kd: 0.0,
        };
        let bounds = PidBounds {
            integral_max: 0.3,
            ..WIDE
        };
        let mut s = PidState::default();
        for _ in 0..10_000 {
            (s, _) = step(s, 1.0, 0.0, 0.01, &gains, &bounds);
        }
        assert!((s.integral_rad_s - 0.3).abs() < 1e-12);
    }
}
