//! The whole control step for a chain: shaping, front wheels, and one follower per joint.
//!
//! [`Controller`] holds the state of the pure pieces (shaper, PIDs, path histories, odometry)
//! in fixed-size storage, so [`Controller::step`] never allocates. It also owns the joint
//! guard: near the end of its range a joint's follower may not turn so as to drive it further
//! (a rate barrier `|d phi / dt| <= gamma (phi_max - |phi|)` toward the stop), which is a limit
//! of the loop around the law rather than part of any law. The joint's leader (the front
//! module, or a middle module for the joint behind it) has a looser barrier of its own, the
//! second line for when the follower has no room left to hold the joint.

use crate::desired::DesiredModel;
use crate::follower::{
    self, AntiWindup, FollowerInput, FollowerOutput, FollowerState, Law, PathTarget,
};
use crate::kinematics::{Twist, WheelPair, hitch_behind, twist_from_wheels, wheels_from_twist};
use crate::odometry;
use crate::params::{self, Gains, MAX_MODULES, Params, ParamsError};
use crate::path::PathHistory;
use crate::plant::Reading;
use crate::shaping::{self, ShaperState, ShapingLimits};
use nalgebra::{Isometry2, Point2};

/// How the controller is set up: which law, which desired angle, shaping on or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Strategy {
    /// Follower law.
    pub law: Law,
    /// Desired-angle model (for the paper and feedforward laws).
    pub desired: DesiredModel,
    /// Whether commands are shaped (rate limits); with `false` they still get clamped.
    pub shaping: bool,
    /// Anti-windup of the followers' integrals; `None`: the law's own
    /// ([`Law::default_anti_windup`]).
    pub anti_windup: Option<AntiWindup>,
}

impl Strategy {
    /// The followers' setup this strategy runs.
    pub fn follower(&self) -> follower::Setup {
        follower::Setup {
            law: self.law,
            desired: self.desired,
            anti_windup: self
                .anti_windup
                .unwrap_or_else(|| self.law.default_anti_windup()),
        }
    }
}

/// Rate (1/s) at which the joint guard lets a joint approach its end stop.
const JOINT_GUARD_RATE_PER_S: f64 = 4.0;

/// The same for the joint's leader, the second line: looser than the follower's guard, so it
/// stays out of the way while the follower holds the joint (the follower's measured rate lags
/// its command by the wheels' time constant, which a guard as tight as the follower's reads as
/// a violation, slowing the operator's turn for nothing), and acts when the follower cannot:
/// when its wheels or the joint behind it leave it no room, as when a long chain reverses into
/// a jackknife. Through the wheels' first-order lag `tau` the guarded approach obeys
/// `tau phi'' + phi' = gamma (phi_max - phi)`, which does not overshoot while
/// `gamma tau <= 1/4`: 8/s with tau = 30 ms gives 0.24.
const LEADER_GUARD_RATE_PER_S: f64 = 8.0;

/// The guard's barrier sits this far inside the end stop, rad, so that the wheels' lag cannot
/// carry the joint onto the stop while it approaches the barrier.
const JOINT_GUARD_MARGIN_RAD: f64 = 0.03;

/// The output of one control step: the command in force, every wheel command, every joint.
#[derive(Debug, Clone, Copy)]
pub struct ControlOutput {
    /// Number of modules in use.
    pub modules: usize,
    /// The front command after shaping and clamping.
    pub cmd: Twist,
    /// Wheel speed commands, rad/s (first `modules` entries).
    pub wheels: [WheelPair; MAX_MODULES],
    /// Each joint's follower step (first `modules - 1` entries).
    pub joints: [FollowerOutput; MAX_MODULES - 1],
    /// Odometry estimate of every module's pose (first `modules` entries).
    pub poses: [Isometry2<f64>; MAX_MODULES],
}

impl ControlOutput {
    fn new(modules: usize) -> Self {
        Self {
            modules,
            cmd: Twist::default(),
            wheels: [WheelPair::default(); MAX_MODULES],
            joints: [FollowerOutput::default(); MAX_MODULES - 1],
            poses: [Isometry2::identity(); MAX_MODULES],
        }
    }

    /// Wheel commands of the modules in use.
    pub fn wheels(&self) -> &[WheelPair] {
        &self.wheels[..self.modules]
    }

    /// Follower outputs of the joints in use.
    pub fn joints(&self) -> &[FollowerOutput] {
        &self.joints[..self.modules - 1]
    }

    /// Pose estimates of the modules in use.
    pub fn poses(&self) -> &[Isometry2<f64>] {
        &self.poses[..self.modules]
    }
}

/// The leader-follower controller of one chain.
///
/// Each step takes the operator's command for the front and the drive's reading, and gives
/// every module's wheel commands: the front's from the (shaped) command, each follower's from
/// its law.
///
/// ```
/// use nalgebra::Isometry2;
/// use control::controller::{Controller, Strategy};
/// use control::kinematics::Twist;
/// use control::params::Params;
/// use control::plant::{self, Drive, PlantKind};
///
/// // Two modules of Table 1 at 100 Hz, the paper's law and gains, on the paper's plant.
/// let params = Params::default();
/// let mut controller = Controller::new(&params, Strategy::default(), Isometry2::identity(), 0.0)?;
/// let mut robot = plant::build(PlantKind::Kinematic, &params, 0.0);
/// let dt = params.control_period_s();
/// // A 1 m left circle at 8 cm/s for 30 s.
/// for _ in 0..3000 {
///     let out = controller.step(Twist::new(0.08, 0.08), robot.reading(), dt);
///     robot.step(out.wheels(), dt)?;
/// }
/// // The joint has settled at Eq. 10's angle, (d1 + d2) / R = 0.2581 rad.
/// let joint = controller.output().joints()[0];
/// assert!((joint.desired_rad - 0.2581).abs() < 1e-4);
/// assert!((robot.reading().joint_rad[0] - joint.desired_rad).abs() < 1e-3);
/// // A chain it cannot drive is refused, not changed.
/// let single = Params { modules: 1, ..Params::default() };
/// assert!(Controller::new(&single, Strategy::default(), Isometry2::identity(), 0.0).is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone)]
pub struct Controller {
    params: Params,
    strategy: Strategy,
    limits: ShapingLimits,
    shaper: ShaperState,
    followers: [FollowerState; MAX_MODULES - 1],
    paths: Box<[PathHistory; MAX_MODULES - 1]>,
    output: ControlOutput,
}

impl Controller {
    /// A controller for `params` (otherwise validated by the caller) that believes the chain
    /// is straight at `front` and moving at `v_m_s` (the command in force starts there, so a
    /// robot already in steady motion is not jolted). A module count it cannot drive is
    /// refused, never changed.
    pub fn new(
        params: &Params,
        strategy: Strategy,
        front: Isometry2<f64>,
        v_m_s: f64,
    ) -> Result<Self, ParamsError> {
        let modules = params.modules;
        params::check_module_count(modules)?;
        let mut c = Self {
            params: params.clone(),
            strategy,
            limits: ShapingLimits::from_params(params),
            shaper: ShaperState {
                cmd: Twist::new(v_m_s, 0.0),
            },
            followers: [FollowerState::default(); MAX_MODULES - 1],
            paths: Box::new(std::array::from_fn(|_| PathHistory::default())),
            output: ControlOutput::new(modules),
        };
        c.output.poses[0] = front;
        let straight = [0.0; MAX_MODULES - 1];
        odometry::chain_from_front(&mut c.output.poses[..modules], &straight, &params.geometry);
        for k in 0..modules - 1 {
            c.paths[k].seed_straight(&c.output.poses[k]);
        }
        Ok(c)
    }

    /// The shaping limits in force (turn limit included).
    pub fn limits(&self) -> &ShapingLimits {
        &self.limits
    }

    /// The gains in use.
    pub fn gains(&self) -> Gains {
        self.params.gains
    }

    /// Replaces the gains (validated by the caller); the integral term carries over bumplessly.
    pub fn set_gains(&mut self, gains: Gains) {
        self.params.gains = gains;
    }

    /// The output of the last step.
    pub fn output(&self) -> &ControlOutput {
        &self.output
    }

    /// Forgets the integrators and the command in force, and commands zero wheel speed: for
    /// e-stop, watchdog and faults. Odometry keeps running from the next step.
    pub fn halt(&mut self) -> &ControlOutput {
        self.shaper = ShaperState::default();
        for f in &mut self.followers {
            *f = FollowerState::default();
        }
        self.output.cmd = Twist::default();
        self.output.wheels = [WheelPair::default(); MAX_MODULES];
        &self.output
    }

    /// A chain told to stand still stands still: every wheel at zero. No law may steer a
    /// follower in place to correct its joint while the front stands (that only scrubs the
    /// wheels on the hull and pushes the front along); the integrators hold, and each joint's
    /// error is reported against the last desired angle.
    fn stand_still(&mut self, reading: &Reading) -> &ControlOutput {
        self.output.wheels = [WheelPair::default(); MAX_MODULES];
        for k in 0..self.output.modules - 1 {
            let joint = reading.joint_rad.get(k).copied().unwrap_or(0.0);
            let desired = self.output.joints[k].desired_rad;
            self.output.joints[k] = FollowerOutput {
                desired_rad: desired,
                error_rad: joint - desired,
                ..FollowerOutput::default()
            };
            self.followers[k].previous_turn_rate_rad_s = 0.0;
            // The path target's heading may drift while standing (the IMU, the hull pushing):
            // on moving again its rate starts afresh, not as that drift over one tick.
            self.followers[k].previous_target_heading_rad = None;
        }
        &self.output
    }

    /// Updates the odometry from a reading without commanding anything (while halted).
    pub fn observe(&mut self, reading: &Reading, dt_s: f64) {
        let dt_s = self.usable_dt(dt_s);
        self.update_odometry(reading, dt_s);
    }

    /// `dt_s`, or the nominal control period if it is no positive, finite number.
    fn usable_dt(&self, dt_s: f64) -> f64 {
        if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            self.params.control_period_s()
        }
    }

    fn update_odometry(&mut self, reading: &Reading, dt_s: f64) {
        let g = &self.params.geometry;
        let n = self.output.modules;
        self.output.poses[0] = odometry::advance_front(&self.output.poses[0], reading, dt_s, g);
        odometry::chain_from_front(&mut self.output.poses[..n], &reading.joint_rad, g);
        for k in 0..n - 1 {
            self.paths[k].record(Point2::from(self.output.poses[k].translation.vector));
        }
    }

    /// One control step: `raw` is the operator's (validated) request for the front module,
    /// `reading` the newest sensor reading, `dt_s` the control period (a `dt_s` that is not a
    /// positive number is taken as the nominal period: rates divide by it).
    pub fn step(&mut self, raw: Twist, reading: &Reading, dt_s: f64) -> &ControlOutput {
        let dt_s = self.usable_dt(dt_s);
        self.update_odometry(reading, dt_s);
        let cmd = if self.strategy.shaping {
            self.shaper = shaping::step(self.shaper, raw, dt_s, &self.limits);
            self.shaper.cmd
        } else {
            let clamped = shaping::clamp_only(raw, &self.limits);
            self.shaper = ShaperState { cmd: clamped };
            clamped
        };
        if cmd == Twist::default() {
            // Before the leader's guard: standing, nothing drives the joint, so it has nothing
            // to guard against.
            self.output.cmd = cmd;
            return self.stand_still(reading);
        }
        let g = self.params.geometry;
        // The front module leads joint 0: near that joint's stop, the operator's turn may not
        // drive it further than the guard allows (whatever the follower can do, e.g. when
        // reversing into a jackknife). The shaper keeps its own state, so the command resumes
        // smoothly once the joint is clear.
        let cmd = if self.output.modules > 1 {
            let joint = reading.joint_rad.first().copied().unwrap_or(0.0);
            let follower_rate = reading
                .wheel_rad_s
                .get(1)
                .map_or(0.0, |w| twist_from_wheels(*w, &g).omega_rad_s);
            let (lo, hi) = self.leader_guard(joint, follower_rate);
            Twist::new(cmd.v_m_s, cmd.omega_rad_s.clamp(lo.min(hi), hi.max(lo)))
        } else {
            cmd
        };
        let wheel_max = self.params.limits.wheel_speed_max_rad_s;
        let asked = wheels_from_twist(cmd, &g);
        let front = clamp_wheels(asked, wheel_max);
        self.output.wheels[0] = front;
        // The command in force is what the front's wheels do: slower, if they were saturated.
        let cmd = if front == asked {
            cmd
        } else {
            twist_from_wheels(front, &g)
        };
        self.output.cmd = cmd;
        let mut leader_cmd = cmd;
        for k in 0..self.output.modules - 1 {
            let joint = reading.joint_rad.get(k).copied().unwrap_or(0.0);
            let leader_wheels = reading.wheel_rad_s.get(k).copied().unwrap_or_default();
            let follower_wheels = reading.wheel_rad_s.get(k + 1).copied().unwrap_or_default();
            let path = (self.strategy.law == Law::Path && leader_cmd.v_m_s > 0.0)
                .then(|| self.path_target(k))
                .flatten();
            // The follower's turn-rate window: the law's bound, what the wheels have left after
            // the forward speed, and the joint guard.
            let v_follower = leader_cmd.v_m_s;
            let by_wheels = ((wheel_max - v_follower.abs() / g.wheel_radius_m).max(0.0))
                * 2.0
                * g.wheel_radius_m
                / g.width_m;
            let u_max = self
                .params
                .limits
                .follower_turn_rate_max_rad_s
                .min(by_wheels);
            let leader_rate = twist_from_wheels(leader_wheels, &g).omega_rad_s;
            let (mut guard_min, mut guard_max) = self.joint_guard(joint, leader_rate);
            // The follower is also the leader of the next joint: it may not turn so as to
            // drive that joint into its stop either.
            if k + 2 < self.output.modules {
                let next_joint = reading.joint_rad.get(k + 1).copied().unwrap_or(0.0);
                let next_rate = reading
                    .wheel_rad_s
                    .get(k + 2)
                    .map_or(0.0, |w| twist_from_wheels(*w, &g).omega_rad_s);
                let (lo, hi) = self.leader_guard(next_joint, next_rate);
                (guard_min, guard_max) = (guard_min.max(lo), guard_max.min(hi));
                if guard_min > guard_max {
                    let mid = 0.5 * (guard_min + guard_max);
                    (guard_min, guard_max) = (mid, mid);
                }
            }
            let input = FollowerInput {
                leader_cmd,
                joint_rad: joint,
                leader_wheels,
                follower_wheels,
                follower_yaw_rate_rad_s: reading.yaw_rate_rad_s.get(k + 1).copied().unwrap_or(0.0),
                path,
                turn_rate_min_rad_s: (-u_max).max(guard_min).min(guard_max),
                turn_rate_max_rad_s: u_max.min(guard_max).max(guard_min),
                integral_max_rad_s: self.params.limits.integral_max_rad_s,
                desired_max_rad: self.params.limits.joint_max_rad
                    * self.params.limits.turn_limit_share,
            };
            let (state, out) = follower::step(
                self.strategy.follower(),
                self.followers[k],
                &input,
                &self.params.gains,
                &g,
                dt_s,
            );
            self.followers[k] = state;
            self.output.joints[k] = out;
            let wheels = clamp_wheels(out.wheels, wheel_max);
            self.output.wheels[k + 1] = wheels;
            // The next follower follows what this module does: slower, if its wheels were
            // saturated (the turn is kept, the speed given up).
            leader_cmd = if wheels == out.wheels {
                out.cmd
            } else {
                twist_from_wheels(wheels, &g)
            };
        }
        &self.output
    }

    /// Bounds on the follower turn rate `u` that keep `phi_dot = w_leader - u` from driving the
    /// joint into its stop faster than the guard rate allows.
    fn joint_guard(&self, joint_rad: f64, leader_rate_rad_s: f64) -> (f64, f64) {
        let max = self.params.limits.joint_max_rad - JOINT_GUARD_MARGIN_RAD;
        let gamma = JOINT_GUARD_RATE_PER_S;
        // phi_dot <= gamma (max - phi)  <=>  u >= w_l - gamma (max - phi)
        let u_min = leader_rate_rad_s - gamma * (max - joint_rad);
        // phi_dot >= -gamma (max + phi)  <=>  u <= w_l + gamma (max + phi)
        let u_max = leader_rate_rad_s + gamma * (max + joint_rad);
        (u_min, u_max)
    }

    /// Bounds on a module's turn rate `u` as the *leader* of a joint whose follower turns at
    /// `follower_rate`: `phi_dot = u - w_f` must respect the same barrier.
    fn leader_guard(&self, joint_rad: f64, follower_rate_rad_s: f64) -> (f64, f64) {
        let max = self.params.limits.joint_max_rad - JOINT_GUARD_MARGIN_RAD;
        let gamma = LEADER_GUARD_RATE_PER_S;
        (
            follower_rate_rad_s - gamma * (max + joint_rad),
            follower_rate_rad_s + gamma * (max - joint_rad),
        )
    }

    fn path_target(&self, joint: usize) -> Option<PathTarget> {
        let g = &self.params.geometry;
        let leader = &self.output.poses[joint];
        let hitch = hitch_behind(leader, g);
        let current = Point2::from(leader.translation.vector);
        let point = self.paths[joint].point_behind(current, hitch, g.d2_m)?;
        let to_hitch = hitch - point;
        Some(PathTarget {
            target_heading_rad: to_hitch.y.atan2(to_hitch.x),
            leader_heading_rad: leader.rotation.angle(),
        })
    }
}

/// Wheel speeds within `±max` that keep the turn rate asked for and give up forward speed
/// instead (both wheels shifted alike): the turn is what keeps the joints off their stops
/// (the guard's rate may exceed the wheel budget the turn limit leaves). Clipping each wheel
/// on its own would cut the turn and the speed both. A turn beyond the budget altogether is
/// the fastest spin in place, in its direction.
fn clamp_wheels(w: WheelPair, max: f64) -> WheelPair {
    let over = w.right.abs().max(w.left.abs()) > max;
    if !over {
        return w;
    }
    let half_difference = 0.5 * (w.right - w.left);
    if half_difference.abs() >= max {
        let spin = max.copysign(half_difference);
        return WheelPair {
            right: spin,
            left: -spin,
        };
    }
    let mean = (max - half_difference.abs()).copysign(w.right + w.left);
    WheelPair {
        right: mean + half_difference,
        left: mean - half_difference,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{self, PlantKind};

    #[test]
    fn a_step_of_no_time_is_a_step_of_the_nominal_period() {
        let params = Params::default();
        let robot = plant::build(PlantKind::Kinematic, &params, 0.0);
        for law in [Law::Paper, Law::Feedforward, Law::Path] {
            for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
                let strategy = Strategy {
                    law,
                    ..Strategy::default()
                };
                let mut c = Controller::new(&params, strategy, Isometry2::identity(), 0.0)
                    .expect("valid parameters");
                for _ in 0..3 {
                    let out = c.step(Twist::new(0.1, 0.2), robot.reading(), dt);
                    assert!(
                        out.wheels()
                            .iter()
                            .all(|w| w.right.is_finite() && w.left.is_finite()),
                        "{law:?}, dt {dt}: {:?}",
                        out.wheels()
                    );
                }
            }
        }
    }

    #[test]
    fn saturated_wheels_keep_the_turn_and_give_up_speed() {
        let max = 5.5;
        let turn = |w: WheelPair| w.right - w.left;
        // Within the budget: untouched.
        let within = WheelPair {
            right: 5.0,
            left: -2.0,
        };
        assert_eq!(clamp_wheels(within, max), within);
        // The review's case: 0.2 m/s and a guard turn of 0.9 rad/s on the Table 1 robot ask
        // 6.32 and 1.98 rad/s; clipping the right wheel alone cut the turn by a fifth.
        for asked in [
            WheelPair {
                right: 6.32,
                left: 1.98,
            },
            WheelPair {
                right: -1.98,
                left: -6.32,
            },
            WheelPair {
                right: 7.0,
                left: 5.0,
            },
        ] {
            let got = clamp_wheels(asked, max);
            assert!(got.right.abs() <= max && got.left.abs() <= max, "{got:?}");
            assert!(
                (turn(got) - turn(asked)).abs() < 1e-12,
                "{asked:?} -> {got:?}"
            );
            assert!(
                (got.right.abs().max(got.left.abs()) - max).abs() < 1e-12,
                "as much speed as the budget leaves: {got:?}"
            );
            assert!(
                (got.right + got.left) * (asked.right + asked.left) >= 0.0,
                "never reversed: {asked:?} -> {got:?}"
            );
        }
        // A turn beyond the budget: the fastest spin, its way.
        let spin = clamp_wheels(
            WheelPair {
                right: -4.0,
                left: 9.0,
            },
            max,
        );
        assert_eq!(
            spin,
            WheelPair {
                right: -max,
                left: max
            }
        );
    }

    #[test]
    fn after_standing_while_the_heading_drifts_the_path_law_does_not_kick() {
        let params = Params::default();
        let dt = params.control_period_s();
        let strategy = Strategy {
            law: Law::Path,
            ..Strategy::default()
        };
        let mut c = Controller::new(&params, strategy, Isometry2::identity(), 0.0)
            .expect("valid parameters");
        let mut robot = plant::build(PlantKind::Kinematic, &params, 0.0);
        for _ in 0..300 {
            let out = c.step(Twist::new(0.1, 0.0), robot.reading(), dt);
            robot.step(out.wheels(), dt).expect("steps");
        }
        // A minute standing while the front's IMU drifts at 0.005 rad/s (0.3 rad in all).
        let mut standing = robot.reading().clone();
        standing.wheel_rad_s.fill(WheelPair::default());
        standing.yaw_rate_rad_s.fill(0.0);
        standing.yaw_rate_rad_s[0] = 0.005;
        for _ in 0..(60.0 / dt) as usize {
            c.step(Twist::default(), &standing, dt);
        }
        // Moving again: no turn rate from the drift divided by one tick.
        standing.yaw_rate_rad_s[0] = 0.0;
        let out = c.step(Twist::new(0.1, 0.0), &standing, dt);
        let ff = out.joints()[0].feedforward_rad_s;
        assert!(
            ff.abs() < 0.1,
            "a feed-forward of {ff} rad/s after standing"
        );
    }

    #[test]
    fn told_to_stand_still_no_module_moves_even_with_the_joint_bent() {
        let params = Params::default();
        let dt = params.control_period_s();
        for law in [Law::Paper, Law::Feedforward, Law::Path] {
            let strategy = Strategy {
                law,
                ..Strategy::default()
            };
            let mut c = Controller::new(&params, strategy, Isometry2::identity(), 0.0)
                .expect("valid parameters");
            let mut robot = plant::build(PlantKind::Dynamic, &params, 0.0);
            // Into a tight turn, then stop dead while the joint is bent.
            for _ in 0..300 {
                let out = c.step(Twist::new(0.1, 0.25), robot.reading(), dt);
                robot.step(out.wheels(), dt).expect("steps");
            }
            let bent = robot.reading().joint_rad[0];
            assert!(bent.abs() > 0.05, "{law:?}: joint {bent}");
            let stopped_at = robot.truth().expect("truth").poses[0].translation.vector;
            for _ in 0..500 {
                let out = c.step(Twist::default(), robot.reading(), dt);
                assert!(
                    out.wheels().iter().all(|w| *w == WheelPair::default()),
                    "{law:?}: {:?}",
                    out.wheels()
                );
                robot.step(out.wheels(), dt).expect("steps");
            }
            let truth = robot.truth().expect("truth");
            // The wheels' lag and the chain coast a few millimetres, then nothing moves.
            let drift = (truth.poses[0].translation.vector - stopped_at).norm();
            assert!(drift < 0.01, "{law:?}: the front moved {drift} m");
            assert!(
                truth
                    .twists
                    .iter()
                    .all(|t| t.v_m_s.abs() < 1e-3 && t.omega_rad_s.abs() < 1e-3),
                "{law:?}: {:?}",
                truth.twists
            );
        }
    }
}
