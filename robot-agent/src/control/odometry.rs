//! Chain odometry: the front pose from its wheel encoders and IMU, the others from the joints.
//!
//! The front module's forward speed comes from its encoders (Eq. 6) and its turn rate from its
//! IMU (which, unlike Eq. 7, is right even while the wheels slip); the pose is integrated with
//! the midpoint heading. Every other module's pose follows from the rigid chain (corrected
//! Eq. 2) and the joint encoders, so the chain estimate never breaks its own geometry.

use crate::control::kinematics::{follower_pose, forward, twist_from_wheels, wrap_angle};
use crate::params::Geometry;
use crate::plant::Reading;
use nalgebra::Isometry2;

/// Advances the front pose by one step of `dt_s` from a sensor reading.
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
    let theta = front.rotation.angle();
    let mid = theta + 0.5 * yaw_rate * dt_s;
    let position = front.translation.vector + v * dt_s * forward(mid);
    Isometry2::new(position, wrap_angle(theta + yaw_rate * dt_s))
}

/// Fills `poses[1..]` from `poses[0]` and the joint encoder angles.
pub fn chain_from_front(poses: &mut [Isometry2<f64>], joint_rad: &[f64], g: &Geometry) {
    for k in 1..poses.len() {
        let Some(joint) = joint_rad.get(k - 1) else {
            return;
        };
        let leader = poses[k - 1];
        poses[k] = follower_pose(&leader, leader.rotation.angle() - joint, g);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::kinematics::{Twist, wheels_from_twist};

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
    }
}
