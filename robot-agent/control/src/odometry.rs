//! Chain odometry: the front pose from its wheel encoders and IMU, the others from the joints.
//!
//! The front module's forward speed comes from its encoders (Eq. 6) and its turn rate from its
//! IMU (which, unlike Eq. 7, is right even while the wheels slip); the pose is integrated with
//! the midpoint heading. Every other module's pose follows from the rigid chain (corrected
//! Eq. 2) and the joint encoders, so the chain estimate never breaks its own geometry.

use crate::kinematics::twist_from_wheels;
use crate::params::Geometry;
use crate::plant::Reading;
use nalgebra::{Isometry2, Translation2, UnitComplex, Vector2};

/// Advances the front pose by one step of `dt_s` from a sensor reading.
///
/// Headings stay unit complex numbers: one rotation per step (a single sine and cosine), and the
/// midpoint heading is the bisector of the old and new headings, which is exact for a constant
/// turn rate.
pub fn advance_front(
    front: &Isometry2<f64>,
    reading: &Reading,
    dt_s: f64,
    g: &Geometry,
) -> Isometry2<f64> {
    let (Some(wheels), Some(yaw_rate)) =
        (reading.wheel_rad_s.first(), reading.yaw_rate_rad_s.first())
    else {
        return *front;
    };
    let v = twist_from_wheels(*wheels, g).v_m_s;
    let mut rotation = front.rotation * UnitComplex::new(yaw_rate * dt_s);
    rotation.renormalize();
    let mid = (front.rotation * Vector2::x() + rotation * Vector2::x()).normalize();
    let position = front.translation.vector + v * dt_s * mid;
    Isometry2::from_parts(Translation2::from(position), rotation)
}

/// Fills `poses[1..]` from `poses[0]` and the joint encoder angles (corrected Eq. 2:
/// `p_f = p_l - d1 e_l - d2 e_f`, `theta_f = theta_l - joint`).
pub fn chain_from_front(poses: &mut [Isometry2<f64>], joint_rad: &[f64], g: &Geometry) {
    for k in 1..poses.len() {
        let Some(joint) = joint_rad.get(k - 1) else {
            return;
        };
        let leader = poses[k - 1];
        let rotation = leader.rotation * UnitComplex::new(-joint);
        let centre = leader.translation.vector
            - g.d1_m * (leader.rotation * Vector2::x())
            - g.d2_m * (rotation * Vector2::x());
        poses[k] = Isometry2::from_parts(Translation2::from(centre), rotation);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{Twist, follower_pose, wheels_from_twist};

    #[test]
    fn a_circle_closes() {
        // 8 cm/s on a 1 m circle for one lap (2 pi / 0.08 s) comes back to the start.
        let g = Geometry::default();
        let mut reading = Reading::zeroed(2);
        reading.wheel_rad_s[0] = wheels_from_twist(Twist::new(0.08, 0.08), &g);
        reading.yaw_rate_rad_s[0] = 0.08;
        let mut pose = Isometry2::identity();
        let dt = 0.01;
        let steps = (std::f64::consts::TAU / 0.08 / dt).round() as usize;
        for _ in 0..steps {
            pose = advance_front(&pose, &reading, dt, &g);
        }
        assert!(
            pose.translation.vector.norm() < 2e-3,
            "{}",
            pose.translation.vector
        );
    }

    #[test]
    fn chain_follows_the_joints() {
        let g = Geometry::default();
        let mut poses = [Isometry2::identity(); 3];
        chain_from_front(&mut poses, &[0.0, 0.0], &g);
        assert!((poses[2].translation.x + 2.0 * 0.2581).abs() < 1e-12);
        chain_from_front(&mut poses, &[0.3, -0.1], &g);
        assert!((poses[1].rotation.angle() + 0.3).abs() < 1e-12);
        assert!((poses[2].rotation.angle() + 0.2).abs() < 1e-12);
        // The same as corrected Eq. 2 written with angles.
        let expected = follower_pose(&poses[1], -0.2, &g);
        assert!((expected.translation.vector - poses[2].translation.vector).norm() < 1e-12);
    }
}
