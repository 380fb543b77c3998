//! The kinematic chain plants: `kinematic` (wheel-steered followers that slide sideways, the
//! model the paper's controller assumes) and `trailer` (passive followers that roll).
//!
//! State: the front module's pose, every follower's heading, and every wheel's speed. Each
//! wheel follows its setpoint through a first-order lag (the motor controller's speed loop,
//! `tau` = 30 ms). The front moves as its wheels say (Eq. 5-7). A follower's heading turns at
//! the rate its own wheels set (Eq. 7, `Steered`) or at the rate a rolling trailer would
//! (`Passive`); its position follows from the rigid joint (corrected Eq. 2), so a steered
//! follower whose heading disagrees with the chain slides sideways, and the plant reports that
//! lateral slip speed. The joints' end stops are enforced: at a stop, the follower is dragged
//! round with its leader. Fixed-step RK4 at 1 ms; setpoints are held over a `step` call.

use crate::control::kinematics::{
    Twist, WheelPair, follower_pose, follower_velocity, forward, left, trailer_turn_rate_rad_s,
    twist_from_wheels,
};
use crate::params::{Geometry, MAX_MODULES, Params};
use crate::plant::{Drive, DriveError, Reading, Truth, check_setpoints};
use nalgebra::{Isometry2, Vector2};

/// How the followers' headings evolve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Followers {
    /// By their own wheels (Eq. 7); they slide sideways when that disagrees with the chain.
    Steered,
    /// As rolling trailers; their wheels do nothing.
    Passive,
}

/// Default integration step, s.
pub const STEP_S: f64 = 1e-3;

/// The continuous state: front pose, follower headings, wheel speeds.
#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    x_m: f64,
    y_m: f64,
    /// Heading of every module, rad.
    theta_rad: [f64; MAX_MODULES],
    wheel_rad_s: [WheelPair; MAX_MODULES],
}

impl State {
    fn axpy(&self, h: f64, d: &State, modules: usize) -> State {
        let mut s = *self;
        s.x_m += h * d.x_m;
        s.y_m += h * d.y_m;
        for k in 0..modules {
            s.theta_rad[k] += h * d.theta_rad[k];
            s.wheel_rad_s[k].right += h * d.wheel_rad_s[k].right;
            s.wheel_rad_s[k].left += h * d.wheel_rad_s[k].left;
        }
        s
    }
}

/// The kinematic plants (see the module docs).
#[derive(Debug, Clone)]
pub struct KinematicPlant {
    modules: usize,
    followers: Followers,
    geometry: Geometry,
    tau_s: f64,
    joint_max_rad: f64,
    step_s: f64,
    state: State,
    setpoints: [WheelPair; MAX_MODULES],
    time_s: f64,
    reading: Reading,
    truth: Truth,
}

impl KinematicPlant {
    /// A chain straight along +x with the front centre at the origin, rolling at `speed_m_s`.
    pub fn new(params: &Params, followers: Followers, speed_m_s: f64) -> Self {
        let modules = params.modules.clamp(2, MAX_MODULES);
        let w0 = speed_m_s / params.geometry.wheel_radius_m;
        let wheels = WheelPair {
            right: w0,
            left: w0,
        };
        let mut plant = Self {
            modules,
            followers,
            geometry: params.geometry,
            tau_s: params.motor.speed_loop_time_constant_s,
            joint_max_rad: params.limits.joint_max_rad,
            step_s: STEP_S,
            state: State {
                x_m: 0.0,
                y_m: 0.0,
                theta_rad: [0.0; MAX_MODULES],
                wheel_rad_s: [wheels; MAX_MODULES],
            },
            setpoints: [wheels; MAX_MODULES],
            time_s: 0.0,
            reading: Reading::zeroed(modules),
            truth: Truth::zeroed(modules),
        };
        plant.observe();
        plant
    }

    /// The same plant integrated with RK4 steps of `step_s` (positive; others keep the default).
    pub fn with_step(mut self, step_s: f64) -> Self {
        if step_s.is_finite() && step_s > 0.0 {
            self.step_s = step_s;
        }
        self
    }

    /// Time derivative of the state, and each module's world velocity.
    fn derivative(&self, s: &State, velocities: &mut [Vector2<f64>; MAX_MODULES]) -> State {
        let g = &self.geometry;
        let mut d = State {
            x_m: 0.0,
            y_m: 0.0,
            theta_rad: [0.0; MAX_MODULES],
            wheel_rad_s: [WheelPair::default(); MAX_MODULES],
        };
        for k in 0..self.modules {
            d.wheel_rad_s[k] = WheelPair {
                right: (self.setpoints[k].right - s.wheel_rad_s[k].right) / self.tau_s,
                left: (self.setpoints[k].left - s.wheel_rad_s[k].left) / self.tau_s,
            };
        }
        let front = twist_from_wheels(s.wheel_rad_s[0], g);
        velocities[0] = front.v_m_s * forward(s.theta_rad[0]);
        d.x_m = velocities[0].x;
        d.y_m = velocities[0].y;
        d.theta_rad[0] = front.omega_rad_s;
        for k in 1..self.modules {
            let joint = s.theta_rad[k - 1] - s.theta_rad[k];
            let leader = Twist::new(
                velocities[k - 1].dot(&forward(s.theta_rad[k - 1])),
                d.theta_rad[k - 1],
            );
            let mut rate = match self.followers {
                Followers::Steered => twist_from_wheels(s.wheel_rad_s[k], g).omega_rad_s,
                Followers::Passive => trailer_turn_rate_rad_s(leader, joint, g),
            };
            // End stop: the joint may not open further, so the follower turns with its leader.
            let opening = d.theta_rad[k - 1] - rate;
            if (joint >= self.joint_max_rad && opening > 0.0)
                || (joint <= -self.joint_max_rad && opening < 0.0)
            {
                rate = d.theta_rad[k - 1];
            }
            d.theta_rad[k] = rate;
            velocities[k] = follower_velocity(
                velocities[k - 1],
                s.theta_rad[k - 1],
                d.theta_rad[k - 1],
                s.theta_rad[k],
                rate,
                g,
            );
        }
        d
    }

    fn rk4(&mut self, h: f64) {
        let n = self.modules;
        let mut v = [Vector2::zeros(); MAX_MODULES];
        let s = self.state;
        let k1 = self.derivative(&s, &mut v);
        let k2 = self.derivative(&s.axpy(h / 2.0, &k1, n), &mut v);
        let k3 = self.derivative(&s.axpy(h / 2.0, &k2, n), &mut v);
        let k4 = self.derivative(&s.axpy(h, &k3, n), &mut v);
        let mut next = s
            .axpy(h / 6.0, &k1, n)
            .axpy(h / 3.0, &k2, n)
            .axpy(h / 3.0, &k3, n)
            .axpy(h / 6.0, &k4, n);
        // Project each joint back into its range (RK4 stages may step past a stop).
        for k in 1..n {
            let joint = next.theta_rad[k - 1] - next.theta_rad[k];
            let clamped = joint.clamp(-self.joint_max_rad, self.joint_max_rad);
            next.theta_rad[k] = next.theta_rad[k - 1] - clamped;
        }
        self.state = next;
        self.time_s += h;
    }

    /// Fills the reading and the truth from the state.
    #[allow(clippy::needless_range_loop)] // k indexes poses, velocities, wheels and joints alike
    fn observe(&mut self) {
        let g = self.geometry;
        let mut v = [Vector2::zeros(); MAX_MODULES];
        let s = self.state;
        let d = self.derivative(&s, &mut v);
        self.truth.time_s = self.time_s;
        self.truth.poses[0] = Isometry2::new(Vector2::new(s.x_m, s.y_m), s.theta_rad[0]);
        for k in 0..self.modules {
            if k > 0 {
                self.truth.poses[k] = follower_pose(&self.truth.poses[k - 1], s.theta_rad[k], &g);
                let joint = s.theta_rad[k - 1] - s.theta_rad[k];
                self.reading.joint_rad[k - 1] = joint;
                self.truth.joint_at_stop[k - 1] = joint.abs() >= self.joint_max_rad - 1e-9;
            }
            self.truth.twists[k] = Twist::new(v[k].dot(&forward(s.theta_rad[k])), d.theta_rad[k]);
            self.truth.lateral_slip_m_s[k] = v[k].dot(&left(s.theta_rad[k]));
            self.reading.wheel_rad_s[k] = s.wheel_rad_s[k];
            self.reading.yaw_rate_rad_s[k] = d.theta_rad[k];
        }
    }
}

impl Drive for KinematicPlant {
    fn modules(&self) -> usize {
        self.modules
    }

    fn step(&mut self, setpoints: &[WheelPair], dt_s: f64) -> Result<(), DriveError> {
        check_setpoints(setpoints, self.modules)?;
        self.setpoints[..self.modules].copy_from_slice(setpoints);
        let mut remaining = dt_s;
        while remaining > 1e-12 {
            let h = remaining.min(self.step_s);
            self.rk4(h);
            remaining -= h;
        }
        self.observe();
        Ok(())
    }

    fn reading(&self) -> &Reading {
        &self.reading
    }

    fn truth(&self) -> Option<&Truth> {
        Some(&self.truth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::kinematics::wheels_from_twist;

    fn run(plant: &mut KinematicPlant, setpoints: &[WheelPair], seconds: f64) {
        for _ in 0..(seconds / 0.01).round() as usize {
            plant.step(setpoints, 0.01).expect("valid setpoints");
        }
    }

    #[test]
    fn steady_front_radius_is_v_over_omega() {
        let p = Params::default();
        let mut plant = KinematicPlant::new(&p, Followers::Passive, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.2), &p.geometry);
        run(&mut plant, &[front, front], 5.0);
        // After the lag has settled the front turns at exactly 0.2 rad/s at 0.1 m/s: R = 0.5 m.
        let t = plant.truth().expect("simulated").twists[0];
        assert!((t.v_m_s / t.omega_rad_s - 0.5).abs() < 1e-9);
    }

    #[test]
    fn trailer_settles_at_the_exact_angle_without_slip() {
        let p = Params::default();
        let mut plant = KinematicPlant::new(&p, Followers::Passive, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.1), &p.geometry);
        run(&mut plant, &[front, front], 60.0);
        let exact = crate::control::desired::exact_rad(1.0, &p.geometry);
        assert!(
            (plant.reading().joint_rad[0] - exact).abs() < 1e-6,
            "{}",
            plant.reading().joint_rad[0]
        );
        assert!(plant.truth().expect("simulated").lateral_slip_m_s[1].abs() < 1e-9);
    }

    #[test]
    fn steered_follower_that_disagrees_slides_and_the_joint_holds() {
        let p = Params::default();
        let mut plant = KinematicPlant::new(&p, Followers::Steered, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.0), &p.geometry);
        let rear = wheels_from_twist(Twist::new(0.1, 1.0), &p.geometry);
        run(&mut plant, &[front, rear], 0.3);
        let truth = plant.truth().expect("simulated");
        assert!(
            truth.lateral_slip_m_s[1].abs() > 0.01,
            "{}",
            truth.lateral_slip_m_s[1]
        );
        // The joint constraint holds exactly: the rear pose is the chain's.
        let expected = follower_pose(
            &truth.poses[0],
            truth.poses[1].rotation.angle(),
            &p.geometry,
        );
        assert!((expected.translation.vector - truth.poses[1].translation.vector).norm() < 1e-12);
        // Driven on, the joint reaches its stop and stays there.
        run(&mut plant, &[front, rear], 5.0);
        assert!((plant.reading().joint_rad[0] + p.limits.joint_max_rad).abs() < 1e-9);
        assert!(plant.truth().expect("simulated").joint_at_stop[0]);
    }

    #[test]
    fn bad_setpoints_are_refused() {
        let p = Params::default();
        let mut plant = KinematicPlant::new(&p, Followers::Steered, 0.0);
        assert!(plant.step(&[WheelPair::default()], 0.01).is_err());
        let nan = WheelPair {
            right: f64::NAN,
            left: 0.0,
        };
        assert!(plant.step(&[nan, nan], 0.01).is_err());
    }
}
