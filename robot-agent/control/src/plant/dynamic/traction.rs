//! Longitudinal wheel traction: a saturating function of the slip speed, and its secant slope.

use crate::params::Contact;

/// Below this `|c s / F_max|` the secant slope uses its Taylor series (`tanh x / x = 1 - x^2/3`,
/// the next term is `2 x^4 / 15`, under 1e-12 here), so the slope is exact at zero slip.
const SERIES_BELOW: f64 = 1e-3;

/// The traction law of one magnetic wheel: `F = F_max tanh(c s / F_max)`, with slip speed
/// `s = r_w omega_w - v_contact` (the wheel surface outrunning the ground pushes the module forward).
/// Linear (`F = c s`) for small slip and saturating at the adhesion limit `F_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TractionLaw {
    /// Largest traction, N.
    pub max_n: f64,
    /// Slope at zero slip, N s / m.
    pub slip_stiffness_n_s_m: f64,
}

impl TractionLaw {
    /// The law of the wheels described by `contact`.
    pub fn from_contact(contact: &Contact) -> Self {
        Self {
            max_n: contact.wheel_traction_max_n,
            slip_stiffness_n_s_m: contact.wheel_slip_stiffness_n_s_m,
        }
    }

    /// Traction force at slip speed `slip_m_s`, N, along the module's heading.
    pub fn force_n(&self, slip_m_s: f64) -> f64 {
        self.max_n * (self.slip_stiffness_n_s_m * slip_m_s / self.max_n).tanh()
    }

    /// Secant slope `F(s) / s`, N s / m: the slope of the line through the origin and the
    /// current point of the law. Always in `(0, c]`; equal to `c` at zero slip.
    ///
    /// The integrator linearises traction with this slope rather than the tangent `dF/ds`: a
    /// force `sigma s_new` through the origin never pushes against the new slip, so a step can
    /// neither overshoot the narrow linear band (`|s| < F_max / c`, 1 cm/s) nor add energy, and
    /// it still equals the law exactly at the current slip.
    pub fn secant_n_s_m(&self, slip_m_s: f64) -> f64 {
        let x = self.slip_stiffness_n_s_m * slip_m_s / self.max_n;
        if x.abs() < SERIES_BELOW {
            self.slip_stiffness_n_s_m * (1.0 - x * x / 3.0)
        } else {
            self.max_n * x.tanh() / slip_m_s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAW: TractionLaw = TractionLaw {
        max_n: 45.0,
        slip_stiffness_n_s_m: 4500.0,
    };

    #[test]
    fn small_slip_is_linear_with_the_stiffness() {
        // 1 mm/s of slip: c s = 4.5 N, and tanh(0.1) = 0.09967, so F = 4.485 N.
        assert!((LAW.force_n(1e-3) - 45.0 * 0.1f64.tanh()).abs() < 1e-12);
        // 1 um/s: x = 1e-4, so F = c s (1 - x^2 / 3) is c s to 3.3e-9 relative (1.5e-11 N).
        assert!((LAW.force_n(1e-6) - 4500.0 * 1e-6).abs() < 2e-11);
    }

    #[test]
    fn large_slip_saturates_at_the_adhesion_limit() {
        // 10 cm/s of slip is ten times the linear band: tanh(10) = 1 - 4e-9.
        assert!((LAW.force_n(0.1) - 45.0).abs() < 1e-6);
        assert!((LAW.force_n(-0.1) + 45.0).abs() < 1e-6);
    }

    #[test]
    fn secant_times_slip_is_the_force_on_both_sides_of_the_series_switch() {
        for slip in [-0.2, -0.01, -2.3e-6, 0.0, 2.2e-7, 2.3e-7, 1e-4, 0.004, 0.5] {
            let secant = LAW.secant_n_s_m(slip);
            assert!(
                (secant * slip - LAW.force_n(slip)).abs() < 1e-12,
                "slip {slip}"
            );
            assert!(secant > 0.0 && secant <= 4500.0);
        }
        assert_eq!(LAW.secant_n_s_m(0.0), 4500.0);
    }

    #[test]
    fn secant_is_continuous_at_the_series_switch() {
        // x = 1e-3 at s = 1e-3 * 45 / 4500 = 1e-5 m/s.
        let s = 1e-5;
        let below = LAW.secant_n_s_m(s * (1.0 - 1e-9));
        let above = LAW.secant_n_s_m(s * (1.0 + 1e-9));
        assert!((below - above).abs() < 1e-9);
    }
}
