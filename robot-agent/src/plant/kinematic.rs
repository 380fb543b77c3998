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
//! round with its leader. Fixed-step RK4 at 1 ms for the pose, with the wheels' lag solved
//! exactly at the stage times (it is linear and held setpoints make it exact); setpoints are held
//! over a `step` call.

use crate::control::kinematics::{Twist, WheelPair, follower_pose, forward};
use crate::params::{Geometry, Params};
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

/// How far below the stop's sine a joint's counts as at the stop. A joint projected onto its
/// stop has a sine that rounds to either side of the stop's; without this allowance, whether
/// the follower then reads as dragged round (its turn rate and slip) would be left to rounding.
const STOP_ROUNDING: f64 = 1e-12;

/// The continuous state: front position, every module's heading as a unit vector
/// `e = (cos theta, sin theta)`, wheel speeds. Headings as vectors make the derivative free of
/// trigonometry (`de/dt = omega n`), which is most of the plant's speed; they are renormalised
/// after every step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct State<const N: usize> {
    position_m: Vector2<f64>,
    heading: [Vector2<f64>; N],
}

impl<const N: usize> State<N> {
    fn axpy(&self, h: f64, d: &Self) -> Self {
        let mut s = *self;
        s.position_m += h * d.position_m;
        for k in 0..N {
            s.heading[k] += h * d.heading[k];
        }
        s
    }
}

/// A kinematic plant for `params.modules` modules (2..=8), sized at compile time so the hot
/// loop carries no unused modules; `step_s` overrides the RK4 step.
pub fn boxed(
    params: &Params,
    followers: Followers,
    speed_m_s: f64,
    step_s: Option<f64>,
) -> Box<dyn Drive> {
    fn make<const N: usize>(p: &Params, f: Followers, v: f64, step: Option<f64>) -> Box<dyn Drive> {
        let plant = KinematicPlant::<N>::new(p, f, v);
        Box::new(match step {
            Some(h) => plant.with_step(h),
            None => plant,
        })
    }
    match params.modules {
        0..=2 => make::<2>(params, followers, speed_m_s, step_s),
        3 => make::<3>(params, followers, speed_m_s, step_s),
        4 => make::<4>(params, followers, speed_m_s, step_s),
        5 => make::<5>(params, followers, speed_m_s, step_s),
        6 => make::<6>(params, followers, speed_m_s, step_s),
        7 => make::<7>(params, followers, speed_m_s, step_s),
        _ => make::<8>(params, followers, speed_m_s, step_s),
    }
}

/// The wheel lag's decay over half a step and a whole step `h`.
fn decays(h: f64, tau_s: f64) -> (f64, f64) {
    ((-h / (2.0 * tau_s)).exp(), (-h / tau_s).exp())
}

/// The left unit vector of a heading vector.
fn left_of(e: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(-e.y, e.x)
}

/// `(cos phi, sin phi)` of the joint angle `phi = theta_leader - theta_follower`.
fn joint_cos_sin(leader: &Vector2<f64>, follower: &Vector2<f64>) -> (f64, f64) {
    (
        leader.dot(follower),
        follower.x * leader.y - follower.y * leader.x,
    )
}

/// The kinematic plants (see the module docs).
#[derive(Debug, Clone)]
pub struct KinematicPlant<const N: usize> {
    followers: Followers,
    geometry: Geometry,
    /// The speed loop's time constant, s.
    tau_s: f64,
    /// `exp(-h / (2 tau))` and `exp(-h / tau)` for the RK4 step `h`: the wheels' first-order lag
    /// is solved exactly at the stage times, so only the pose goes through RK4.
    decay_half_full: (f64, f64),
    /// Wheel speeds, rad/s.
    wheel_rad_s: [WheelPair; N],
    /// `r_w / 2`, m.
    half_radius_m: f64,
    /// `r_w / w`.
    radius_over_width: f64,
    /// `1 / d2`, 1/m.
    inv_d2_per_m: f64,
    joint_max_rad: f64,
    sin_joint_max: f64,
    /// The sine of the joint angle from which the end stop drags a follower: the stop's, less
    /// [`STOP_ROUNDING`].
    sin_stop: f64,
    step_s: f64,
    state: State<N>,
    setpoints: [WheelPair; N],
    time_s: f64,
    reading: Reading,
    truth: Truth,
}

/// Turn rates and world velocities of every module, alongside a derivative.
type Rates<const N: usize> = ([f64; N], [Vector2<f64>; N]);

impl<const N: usize> KinematicPlant<N> {
    /// A chain of `N` modules (whatever `params.modules` says: [`boxed`] picks `N` from it)
    /// straight along +x with the front centre at the origin, rolling at `speed_m_s`.
    pub fn new(params: &Params, followers: Followers, speed_m_s: f64) -> Self {
        let w0 = speed_m_s / params.geometry.wheel_radius_m;
        let wheels = WheelPair {
            right: w0,
            left: w0,
        };
        let mut plant = Self {
            followers,
            geometry: params.geometry,
            tau_s: params.motor.speed_loop_time_constant_s,
            decay_half_full: decays(STEP_S, params.motor.speed_loop_time_constant_s),
            wheel_rad_s: [wheels; N],
            half_radius_m: params.geometry.wheel_radius_m / 2.0,
            radius_over_width: params.geometry.wheel_radius_m / params.geometry.width_m,
            inv_d2_per_m: 1.0 / params.geometry.d2_m,
            joint_max_rad: params.limits.joint_max_rad,
            sin_joint_max: params.limits.joint_max_rad.sin(),
            sin_stop: params.limits.joint_max_rad.sin() - STOP_ROUNDING,
            step_s: STEP_S,
            state: State {
                position_m: Vector2::zeros(),
                heading: [Vector2::x(); N],
            },
            setpoints: [wheels; N],
            time_s: 0.0,
            reading: Reading::zeroed(N),
            truth: Truth::zeroed(N),
        };
        plant.observe();
        plant
    }

    /// The same plant integrated with RK4 steps of `step_s` (positive; others keep the default).
    pub fn with_step(mut self, step_s: f64) -> Self {
        if step_s.is_finite() && step_s > 0.0 {
            self.step_s = step_s;
            self.decay_half_full = decays(step_s, self.tau_s);
        }
        self
    }

    /// Time derivative of the state, with each module's turn rate and world velocity.
    /// `all_velocities`: also the followers' world velocities (the trailer model and the
    /// outputs need them; the steered model's RK4 stages do not).
    fn derivative(
        &self,
        s: &State<N>,
        wheels: &[WheelPair; N],
        all_velocities: bool,
    ) -> (State<N>, Rates<N>) {
        let g = &self.geometry;
        let mut d = State {
            position_m: Vector2::zeros(),
            heading: [Vector2::zeros(); N],
        };
        let mut rate = [0.0; N];
        let mut vel = [Vector2::zeros(); N];
        // Eq. 6 and 7 with the constants folded.
        let w0 = wheels[0];
        vel[0] = (self.half_radius_m * (w0.right + w0.left)) * s.heading[0];
        rate[0] = self.radius_over_width * (w0.right - w0.left);
        for k in 1..N {
            let (cos_j, sin_j) = joint_cos_sin(&s.heading[k - 1], &s.heading[k]);
            let mut r = match self.followers {
                Followers::Steered => self.radius_over_width * (wheels[k].right - wheels[k].left),
                Followers::Passive => {
                    // Trailer kinematics: (v_l sin(phi) - d1 w_l cos(phi)) / d2.
                    let v_leader = vel[k - 1].dot(&s.heading[k - 1]);
                    (v_leader * sin_j - g.d1_m * rate[k - 1] * cos_j) * self.inv_d2_per_m
                }
            };
            // End stop: the joint may not open further, so the follower turns with its leader.
            let opening = rate[k - 1] - r;
            if (sin_j >= self.sin_stop && opening > 0.0)
                || (sin_j <= -self.sin_stop && opening < 0.0)
            {
                r = rate[k - 1];
            }
            rate[k] = r;
            if !all_velocities {
                continue;
            }
            // Corrected Eq. 3: v_f = v_l - d1 w_l n_l - d2 w_f n_f.
            vel[k] = vel[k - 1]
                - g.d1_m * rate[k - 1] * left_of(&s.heading[k - 1])
                - g.d2_m * r * left_of(&s.heading[k]);
        }
        d.position_m = vel[0];
        for ((dh, h), r) in d.heading.iter_mut().zip(&s.heading).zip(&rate) {
            *dh = *r * left_of(h);
        }
        (d, (rate, vel))
    }

    fn rk4(&mut self, h: f64) {
        let (half, full) = if h == self.step_s {
            self.decay_half_full
        } else {
            decays(h, self.tau_s)
        };
        let lag = |decay: f64| {
            let mut w = self.wheel_rad_s;
            for (w, sp) in w.iter_mut().zip(&self.setpoints) {
                w.right = sp.right + (w.right - sp.right) * decay;
                w.left = sp.left + (w.left - sp.left) * decay;
            }
            w
        };
        let (w_mid, w_end) = (lag(half), lag(full));
        let s = self.state;
        let vel = self.followers == Followers::Passive;
        let (k1, _) = self.derivative(&s, &self.wheel_rad_s, vel);
        let (k2, _) = self.derivative(&s.axpy(h / 2.0, &k1), &w_mid, vel);
        let (k3, _) = self.derivative(&s.axpy(h / 2.0, &k2), &w_mid, vel);
        let (k4, _) = self.derivative(&s.axpy(h, &k3), &w_end, vel);
        self.wheel_rad_s = w_end;
        let mut next = s
            .axpy(h / 6.0, &k1)
            .axpy(h / 3.0, &k2)
            .axpy(h / 3.0, &k3)
            .axpy(h / 6.0, &k4);
        // Project each joint back into its range (RK4 stages may step past a stop).
        for k in 1..N {
            let (_, sin_j) = joint_cos_sin(&next.heading[k - 1], &next.heading[k]);
            if sin_j.abs() > self.sin_joint_max {
                let lead = next.heading[k - 1].y.atan2(next.heading[k - 1].x);
                let clamped = self.joint_max_rad.copysign(sin_j);
                next.heading[k] = forward(lead - clamped);
            }
        }
        self.state = next;
        self.time_s += h;
    }

    /// Fills the reading and the truth from the state.
    #[allow(clippy::needless_range_loop)] // k indexes poses, velocities, wheels and joints alike
    fn observe(&mut self) {
        let g = self.geometry;
        let s = self.state;
        let (_, (rate, vel)) = self.derivative(&s, &self.wheel_rad_s, true);
        let theta = |k: usize| s.heading[k].y.atan2(s.heading[k].x);
        self.truth.time_s = self.time_s;
        self.truth.poses[0] = Isometry2::new(s.position_m, theta(0));
        for k in 0..N {
            if k > 0 {
                self.truth.poses[k] = follower_pose(&self.truth.poses[k - 1], theta(k), &g);
                let (cos_j, sin_j) = joint_cos_sin(&s.heading[k - 1], &s.heading[k]);
                let joint = sin_j.atan2(cos_j);
                self.reading.joint_rad[k - 1] = joint;
                self.truth.joint_at_stop[k - 1] = joint.abs() >= self.joint_max_rad - 1e-9;
            }
            self.truth.twists[k] = Twist::new(vel[k].dot(&s.heading[k]), rate[k]);
            self.truth.lateral_slip_m_s[k] = vel[k].dot(&left_of(&s.heading[k]));
            self.reading.wheel_rad_s[k] = self.wheel_rad_s[k];
            self.reading.yaw_rate_rad_s[k] = rate[k];
        }
    }
}

impl<const N: usize> Drive for KinematicPlant<N> {
    fn modules(&self) -> usize {
        N
    }

    fn step(&mut self, setpoints: &[WheelPair], dt_s: f64) -> Result<(), DriveError> {
        check_setpoints(setpoints, N)?;
        self.setpoints[..N].copy_from_slice(setpoints);
        let mut remaining = dt_s;
        while remaining > 1e-12 {
            let h = remaining.min(self.step_s);
            self.rk4(h);
            remaining -= h;
        }
        // RK4 keeps the headings' length to O(h^5) per step: renormalising once per call is
        // enough, and saves a square root per module per step.
        for e in &mut self.state.heading {
            *e = e.normalize();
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

    fn run(plant: &mut KinematicPlant<2>, setpoints: &[WheelPair], seconds: f64) {
        for _ in 0..(seconds / 0.01).round() as usize {
            plant.step(setpoints, 0.01).expect("valid setpoints");
        }
    }

    #[test]
    fn steady_front_radius_is_v_over_omega() {
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Passive, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.2), &p.geometry);
        run(&mut plant, &[front, front], 5.0);
        // After the lag has settled the front turns at exactly 0.2 rad/s at 0.1 m/s: R = 0.5 m.
        let t = plant.truth().expect("simulated").twists[0];
        assert!((t.v_m_s / t.omega_rad_s - 0.5).abs() < 1e-9);
    }

    #[test]
    fn trailer_settles_at_the_exact_angle_without_slip() {
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Passive, 0.1);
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
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Steered, 0.1);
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
    fn a_follower_dragged_along_its_stop_turns_with_its_leader() {
        // The front turns left while the rear steers right: the joint opens onto its stop and the
        // rear is dragged round. Projected onto the stop, the joint's sine rounds to either side
        // of the stop's; on every tick the rear must read as turning with the front.
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Steered, 0.1);
        let front = wheels_from_twist(Twist::new(0.1, 0.3), &p.geometry);
        let rear = wheels_from_twist(Twist::new(0.1, -0.5), &p.geometry);
        run(&mut plant, &[front, rear], 2.0);
        for _ in 0..400 {
            plant.step(&[front, rear], 0.01).expect("valid setpoints");
            let (reading, truth) = (plant.reading(), plant.truth().expect("simulated"));
            assert!(truth.joint_at_stop[0], "{}", reading.joint_rad[0]);
            assert_eq!(reading.yaw_rate_rad_s[1], reading.yaw_rate_rad_s[0]);
            assert_eq!(truth.twists[1].omega_rad_s, truth.twists[0].omega_rad_s);
        }
    }

    #[test]
    fn bad_setpoints_are_refused() {
        let p = Params::default();
        let mut plant = KinematicPlant::<2>::new(&p, Followers::Steered, 0.0);
        assert!(plant.step(&[WheelPair::default()], 0.01).is_err());
        let nan = WheelPair {
            right: f64::NAN,
            left: 0.0,
        };
        assert!(plant.step(&[nan, nan], 0.01).is_err());
    }
}
