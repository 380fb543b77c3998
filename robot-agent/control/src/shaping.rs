//! Command shaping: speed and acceleration limits, the turn limit from the joint range
//! (Eq. 16 and its N-module form) and a turn-rate rate limit.
//!
//! Eq. 16 is a steady-state limit: it keeps the *settled* joint angle inside the range. At turn
//! entry the joint overshoots that, so the shaper also limits how fast the turn-rate command may
//! change, and the steady limit only uses `limits.turn_limit_share` of the range.

use crate::desired::chain_curvature_max_per_m;
use crate::kinematics::Twist;
use crate::params::{Geometry, Params};

/// The shaper's memory: the command in force after the previous step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ShaperState {
    /// Command in force, after shaping.
    pub cmd: Twist,
}

/// Limits the shaper enforces, derived once from the parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapingLimits {
    /// Largest |v|, m/s.
    pub v_max_m_s: f64,
    /// Largest |dv/dt|, m/s^2.
    pub a_max_m_s2: f64,
    /// Largest |omega / v| of the front module, 1/m (the N-module turn limit).
    pub curvature_max_per_m: f64,
    /// Largest |d omega / dt|, rad/s^2.
    pub omega_rate_max_rad_s2: f64,
    /// Largest front wheel speed, rad/s: turning may not push the outer wheel past it.
    pub wheel_speed_max_rad_s: f64,
    /// Half track over wheel radius, `w / (2 r_w)`: wheel speed per unit of turn rate.
    pub half_track_per_radius: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
}

impl ShapingLimits {
    /// The limits for a robot: the turn limit keeps every joint's steady-state angle within
    /// `turn_limit_share` of `joint_max_rad`.
    pub fn from_params(p: &Params) -> Self {
        let l = &p.limits;
        let curvature_max_per_m =
            chain_curvature_max_per_m(l.joint_max_rad * l.turn_limit_share, p.modules, &p.geometry);
        Self {
            a_max_m_s2: l.a_max_m_s2,
            omega_rate_max_rad_s2: l.omega_rate_max_rad_s2,
            ..Self::with_wheels(
                l.v_max_m_s,
                curvature_max_per_m,
                l.wheel_speed_max_rad_s,
                &p.geometry,
            )
        }
    }

    /// The speed and turn limits of wheels that turn at most `wheel_speed_max_rad_s` (the
    /// forward speed cannot exceed what they give), with the rate limits unbounded.
    fn with_wheels(
        v_max_m_s: f64,
        curvature_max_per_m: f64,
        wheel_speed_max_rad_s: f64,
        g: &Geometry,
    ) -> Self {
        Self {
            v_max_m_s: v_max_m_s.min(wheel_speed_max_rad_s * g.wheel_radius_m),
            a_max_m_s2: f64::INFINITY,
            curvature_max_per_m,
            omega_rate_max_rad_s2: f64::INFINITY,
            wheel_speed_max_rad_s,
            half_track_per_radius: g.width_m / (2.0 * g.wheel_radius_m),
            wheel_radius_m: g.wheel_radius_m,
        }
    }

    /// The clamping limits a robot reports in its `RobotInfo`, for a client (the server) that
    /// must know what the agent will make of a command. Agents that do not report
    /// `curvature_max` get the whole joint range as the limit; those that do not report
    /// `wheel_speed_max` get no wheel budget. The acceleration and turn-rate rate limits are
    /// not reported and are left unbounded: [`clamp_only`] does not use them.
    pub fn from_info(info: &proto::RobotInfo) -> Self {
        let g = Geometry {
            d1_m: info.geometry.d1,
            d2_m: info.geometry.d2,
            width_m: info.geometry.w,
            wheel_radius_m: info.geometry.r_w,
        };
        let curvature_max_per_m = info
            .limits
            .curvature_max
            .unwrap_or_else(|| chain_curvature_max_per_m(info.limits.joint_max, info.modules, &g));
        Self::with_wheels(
            info.limits.v_max,
            curvature_max_per_m,
            info.limits.wheel_speed_max.unwrap_or(f64::INFINITY),
            &g,
        )
    }

    /// Largest |omega| allowed at forward speed `v`, rad/s: the turn limit, and what the outer
    /// wheel has left after the forward speed.
    pub fn omega_max_rad_s(&self, v_m_s: f64) -> f64 {
        let by_joint = self.curvature_max_per_m * v_m_s.abs();
        let wheel_left = (self.wheel_speed_max_rad_s - v_m_s.abs() / self.wheel_radius_m).max(0.0);
        by_joint.min(wheel_left / self.half_track_per_radius)
    }
}

fn slew(from: f64, to: f64, max_step: f64) -> f64 {
    from + (to - from).clamp(-max_step, max_step)
}

/// One shaping step from the previous command toward the raw request `raw` over `dt_s`.
/// Non-finite requests count as zero (validation upstream rejects them; this is the last line).
pub fn step(state: ShaperState, raw: Twist, dt_s: f64, limits: &ShapingLimits) -> ShaperState {
    let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
    let v_target = finite(raw.v_m_s).clamp(-limits.v_max_m_s, limits.v_max_m_s);
    let v = slew(state.cmd.v_m_s, v_target, limits.a_max_m_s2 * dt_s);
    let omega_target = finite(raw.omega_rad_s).clamp(
        -limits.omega_max_rad_s(v_target),
        limits.omega_max_rad_s(v_target),
    );
    let omega_limit = limits.omega_max_rad_s(v);
    let omega = slew(
        state.cmd.omega_rad_s,
        omega_target,
        limits.omega_rate_max_rad_s2 * dt_s,
    )
    .clamp(-omega_limit, omega_limit);
    ShaperState {
        cmd: Twist::new(v, omega),
    }
}

/// With shaping off (the paper's step input) only the hard turn and wheel limits remain, so that
/// nothing unclamped reaches the motors even then.
pub fn clamp_only(raw: Twist, limits: &ShapingLimits) -> Twist {
    let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
    let v = finite(raw.v_m_s).clamp(-limits.v_max_m_s, limits.v_max_m_s);
    let omega_limit = limits.omega_max_rad_s(v);
    Twist::new(v, finite(raw.omega_rad_s).clamp(-omega_limit, omega_limit))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> ShapingLimits {
        ShapingLimits::from_params(&Params::default())
    }

    #[test]
    fn speed_is_clamped_and_slewed() {
        let l = limits();
        let mut s = ShaperState::default();
        s = step(s, Twist::new(5.0, 0.0), 0.01, &l);
        // a_max 0.5 m/s^2 over 10 ms: 5 mm/s.
        assert!((s.cmd.v_m_s - 0.005).abs() < 1e-12);
        for _ in 0..1000 {
            s = step(s, Twist::new(5.0, 0.0), 0.01, &l);
        }
        assert!((s.cmd.v_m_s - l.v_max_m_s).abs() < 1e-12);
    }

    #[test]
    fn turn_limit_follows_speed() {
        let l = limits();
        let mut s = ShaperState {
            cmd: Twist::new(0.1, 0.0),
        };
        for _ in 0..1000 {
            s = step(s, Twist::new(0.1, 10.0), 0.01, &l);
        }
        assert!((s.cmd.omega_rad_s - l.curvature_max_per_m * 0.1).abs() < 1e-12);
        // Stopping removes the turn: no turning in place with a passive joint.
        for _ in 0..1000 {
            s = step(s, Twist::new(0.0, 10.0), 0.01, &l);
        }
        assert_eq!(s.cmd, Twist::new(0.0, 0.0));
    }

    #[test]
    fn no_turning_at_top_speed() {
        let l = limits();
        assert!(l.omega_max_rad_s(l.v_max_m_s) < 1e-9);
    }

    #[test]
    fn nan_counts_as_zero() {
        let s = step(
            ShaperState {
                cmd: Twist::new(0.1, 0.0),
            },
            Twist::new(f64::NAN, f64::INFINITY),
            0.01,
            &limits(),
        );
        assert!(s.cmd.v_m_s.is_finite() && s.cmd.omega_rad_s.is_finite());
        assert!(s.cmd.v_m_s < 0.1);
    }
}
