//! Chain kinematics (Eq. 2-8 with the errata): hitches, module poses, wheel and body speeds.
//!
//! Conventions (`docs/interface.md`; the equations and their errata: `docs/paper.md`): angles
//! counter-clockwise positive; module `i` has centre `p_i` and heading `theta_i`, forward unit
//! vector `e_i` and left unit vector `n_i`. The yaw joint behind module `i` sits `d1` behind its
//! centre and `d2` ahead of module `i+1`'s centre, and joint `i`'s angle is
//! `theta_i - theta_{i+1}`.

use crate::params::Geometry;
use nalgebra::{Isometry2, Point2, Vector2};

/// A right/left pair of wheel quantities (speeds in rad/s, currents in A, ...).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WheelPair {
    /// Right wheel.
    pub right: f64,
    /// Left wheel.
    pub left: f64,
}

/// A module's body speeds: forward speed and counter-clockwise turn rate.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Twist {
    /// Forward speed, m/s.
    pub v_m_s: f64,
    /// Turn rate, rad/s, positive counter-clockwise (left).
    pub omega_rad_s: f64,
}

impl Twist {
    /// A twist from its forward speed (m/s) and turn rate (rad/s).
    pub const fn new(v_m_s: f64, omega_rad_s: f64) -> Self {
        Self { v_m_s, omega_rad_s }
    }
}

/// Body speeds from wheel speeds (Eq. 6 and 7).
pub fn twist_from_wheels(wheels: WheelPair, g: &Geometry) -> Twist {
    Twist {
        v_m_s: g.wheel_radius_m * (wheels.right + wheels.left) / 2.0,
        omega_rad_s: g.wheel_radius_m * (wheels.right - wheels.left) / g.width_m,
    }
}

/// Wheel speeds that realise a twist: the inverse of Eq. 6 and 7 (corrected Eq. 15).
pub fn wheels_from_twist(t: Twist, g: &Geometry) -> WheelPair {
    let half_diff = g.width_m / (2.0 * g.wheel_radius_m) * t.omega_rad_s;
    let mean = t.v_m_s / g.wheel_radius_m;
    WheelPair {
        right: mean + half_diff,
        left: mean - half_diff,
    }
}

/// Signed radius of the instantaneous centre of rotation (Eq. 8), m; `None` when driving
/// straight (the radius is infinite). Positive: the centre is on the left.
pub fn icr_radius_m(t: Twist) -> Option<f64> {
    (t.omega_rad_s != 0.0).then(|| t.v_m_s / t.omega_rad_s)
}

/// Speed below which the curvature is regularised, m/s.
const CURVATURE_SPEED_FLOOR_M_S: f64 = 1e-4;

/// Signed path curvature `omega / v`, 1/m, regularised as `omega v / (v^2 + v_floor^2)` so that
/// it is finite and continuous through zero speed (where it goes to zero: a robot that does not
/// move forward has no path to follow).
pub fn curvature_per_m(t: Twist) -> f64 {
    let v = t.v_m_s;
    t.omega_rad_s * v / (v * v + CURVATURE_SPEED_FLOOR_M_S * CURVATURE_SPEED_FLOOR_M_S)
}

/// Unit vector along a heading.
pub fn forward(theta_rad: f64) -> Vector2<f64> {
    Vector2::new(theta_rad.cos(), theta_rad.sin())
}

/// Unit vector to the left of a heading.
pub fn left(theta_rad: f64) -> Vector2<f64> {
    Vector2::new(-theta_rad.sin(), theta_rad.cos())
}

/// The yaw joint behind a module: `p - d1 e`.
pub fn hitch_behind(leader: &Isometry2<f64>, g: &Geometry) -> Point2<f64> {
    Point2::from(leader.translation.vector - g.d1_m * (leader.rotation * Vector2::x()))
}

/// Pose of the module trailing `leader` with heading `theta_follower` (corrected Eq. 2):
/// `p_f = p_l - d1 e_l - d2 e_f`.
pub fn follower_pose(
    leader: &Isometry2<f64>,
    theta_follower_rad: f64,
    g: &Geometry,
) -> Isometry2<f64> {
    let joint = hitch_behind(leader, g);
    let centre = joint.coords - g.d2_m * forward(theta_follower_rad);
    Isometry2::new(centre, theta_follower_rad)
}

/// Velocity of the follower's centre in the world frame (the derivative of corrected Eq. 2,
/// i.e. corrected Eq. 3): `v_l e_l - d1 w_l n_l - d2 w_f n_f`, where the leader moves with
/// world velocity `leader_velocity` and turn rate `omega_leader`.
pub fn follower_velocity(
    leader_velocity: Vector2<f64>,
    theta_leader_rad: f64,
    omega_leader_rad_s: f64,
    theta_follower_rad: f64,
    omega_follower_rad_s: f64,
    g: &Geometry,
) -> Vector2<f64> {
    leader_velocity
        - g.d1_m * omega_leader_rad_s * left(theta_leader_rad)
        - g.d2_m * omega_follower_rad_s * left(theta_follower_rad)
}

/// Turn rate of a passive follower that rolls without lateral slip (off-axle trailer):
/// `w_f = (v_l sin(phi) - d1 w_l cos(phi)) / d2`, with `phi` the joint angle
/// `theta_l - theta_f` and `(v_l, w_l)` the leader's body twist. The rolling constraint
/// `n_f . v_f = 0` applied to corrected Eq. 3 gives it.
pub fn trailer_turn_rate_rad_s(leader: Twist, joint_rad: f64, g: &Geometry) -> f64 {
    (leader.v_m_s * joint_rad.sin() - g.d1_m * leader.omega_rad_s * joint_rad.cos()) / g.d2_m
}

/// Forward speed of a follower that rolls without lateral slip:
/// `v_f = v_l cos(phi) + d1 w_l sin(phi)` (the component of the hitch velocity along `e_f`).
pub fn trailer_speed_m_s(leader: Twist, joint_rad: f64, g: &Geometry) -> f64 {
    leader.v_m_s * joint_rad.cos() + g.d1_m * leader.omega_rad_s * joint_rad.sin()
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI { w + TAU } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: Geometry = Geometry::TABLE_1;

    #[test]
    fn wheels_and_twist_are_inverse() {
        let t = Twist::new(0.08, 0.16);
        let back = twist_from_wheels(wheels_from_twist(t, &G), &G);
        assert!((back.v_m_s - 0.08).abs() < 1e-12 && (back.omega_rad_s - 0.16).abs() < 1e-12);
        // 0.08 m/s straight is 0.08 / 0.0508 = 1.5748 rad/s on both wheels.
        let w = wheels_from_twist(Twist::new(0.08, 0.0), &G);
        assert!((w.right - 1.574_803).abs() < 1e-6 && w.right == w.left);
    }

    #[test]
    fn icr_radius_is_v_over_omega() {
        // Eq. 8 in wheel speeds: w (wr + wl) / (2 (wr - wl)).
        let wheels = WheelPair {
            right: 2.0,
            left: 1.0,
        };
        let r = icr_radius_m(twist_from_wheels(wheels, &G)).expect("turning");
        assert!((r - G.width_m * 3.0 / 2.0).abs() < 1e-12);
        assert_eq!(icr_radius_m(Twist::new(0.1, 0.0)), None);
    }

    #[test]
    fn curvature_is_finite_at_zero_speed_and_exact_when_moving() {
        assert_eq!(curvature_per_m(Twist::new(0.0, 0.5)), 0.0);
        assert!((curvature_per_m(Twist::new(0.1, 0.1)) - 1.0).abs() < 1e-3);
        assert!((curvature_per_m(Twist::new(-0.1, 0.1)) + 1.0).abs() < 1e-3);
    }

    #[test]
    fn follower_is_behind_the_leader() {
        // Erratum of Eq. 2: straight along +x, the rear is d1 + d2 behind, not ahead.
        let leader = Isometry2::new(Vector2::new(1.0, 2.0), 0.0);
        let f = follower_pose(&leader, 0.0, &G);
        assert!((f.translation.x - (1.0 - 0.2581)).abs() < 1e-12);
        assert!((f.translation.y - 2.0).abs() < 1e-12);
    }

    #[test]
    fn follower_velocity_is_the_derivative_of_the_pose() {
        let (th1, w1, th2, w2) = (0.3, 0.4, -0.2, 0.7);
        let v1 = Vector2::new(0.05, -0.02);
        let h = 1e-6;
        let pose_at = |t: f64| {
            let leader = Isometry2::new(v1 * t, th1 + w1 * t);
            follower_pose(&leader, th2 + w2 * t, &G).translation.vector
        };
        let numeric = (pose_at(h) - pose_at(-h)) / (2.0 * h);
        let analytic = follower_velocity(v1, th1, w1, th2, w2, &G);
        assert!(
            (numeric - analytic).norm() < 1e-8,
            "{numeric} vs {analytic}"
        );
    }

    #[test]
    fn trailer_rate_removes_the_follower_lateral_velocity() {
        let leader = Twist::new(0.1, 0.2);
        let (th1, phi) = (0.4, 0.25);
        let th2 = th1 - phi;
        let w2 = trailer_turn_rate_rad_s(leader, phi, &G);
        let vel = follower_velocity(
            leader.v_m_s * forward(th1),
            th1,
            leader.omega_rad_s,
            th2,
            w2,
            &G,
        );
        assert!(vel.dot(&left(th2)).abs() < 1e-12);
        assert!((vel.dot(&forward(th2)) - trailer_speed_m_s(leader, phi, &G)).abs() < 1e-12);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        use std::f64::consts::PI;
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5) - 0.5).abs() < 1e-15);
    }
}
