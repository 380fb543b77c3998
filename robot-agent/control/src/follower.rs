//! The follower laws: how a module turns so that it follows the module ahead of it.
//!
//! - [`Law::Paper`]: Eq. 11-15. Desired angle from the leader's wheel *commands* (Fig. 5),
//!   error `e = theta_j - theta_d` (Eq. 11), its rate from the encoders (Eq. 12), PID (Eq. 13),
//!   follower speed equal to the leader's (Eq. 14), wheels from the inverse of Eq. 6-7 (Eq. 15).
//! - [`Law::Feedforward`]: the turn rate a follower rolling without slip needs at the measured
//!   joint angle (trailer kinematics), plus the same PID as a correction; the speed is the
//!   rolling follower's speed. In steady state the feedforward alone holds the exact angle, so
//!   the PID has nothing left to integrate and a pure-P controller has no steady error.
//!   Backing up, the leader's turn rate is fed forward instead, since trailer kinematics is
//!   unstable in reverse.
//! - [`Law::Path`]: the follower aims at the path the leader actually traced. The caller finds
//!   the point of that path `d2` behind the hitch; the heading from there to the hitch is the
//!   heading the follower must have to sit on the path, which fixes the desired joint angle.
//!   Its rate is fed forward and the PID corrects the rest. It enters a curve where the leader
//!   did, not when.
//!
//! The sign convention (`docs/paper.md`, Errata): `u = +PID(e)` turns the follower toward the
//! leader's heading when it lags (`e > 0`), which is the stable sign.
//!
//! Anti-windup ([`AntiWindup`]): the paper's law keeps only what Eq. 13 names, an integral that
//! is bounded and held while the output saturates. The better laws add back-calculation from
//! the IMU by default, since on a hull a rear whose wheels slip does not turn as commanded and
//! an integral that never hears of it winds up; any law can be run with either.

use crate::desired::{DesiredModel, desired_rad};
use crate::kinematics::{
    Twist, WheelPair, curvature_per_m, trailer_speed_m_s, trailer_turn_rate_rad_s,
    twist_from_wheels, wheels_from_twist, wrap_angle,
};
use crate::params::{Gains, Geometry};
use crate::pid::{self, PidBounds, PidState, PidTerms};

/// Which follower law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Law {
    /// The paper's Eq. 11-15.
    #[default]
    Paper,
    /// Rolling-without-slip feedforward plus PID (`ff` for short).
    #[serde(alias = "ff")]
    Feedforward,
    /// Path following: aim at the leader's traced path, with feedforward of the target's rate.
    Path,
}

impl std::str::FromStr for Law {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        crate::parse_name(s, "law", "paper, feedforward or path")
    }
}

impl Law {
    /// The anti-windup the law runs with unless told otherwise: the paper's law exactly as
    /// published, the better laws with IMU tracking.
    pub fn default_anti_windup(self) -> AntiWindup {
        match self {
            Self::Paper => AntiWindup::Hold,
            Self::Feedforward | Self::Path => AntiWindup::Tracking,
        }
    }
}

/// How the PID's integral is kept from winding up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AntiWindup {
    /// The paper's (Eq. 13): the integral term is bounded, and held while the output is
    /// saturated in the direction the error pushes it ([`pid::step`]).
    #[default]
    Hold,
    /// `Hold`, plus back-calculation: each step the integral gives back, with the time
    /// constant [`TRACKING_TIME_S`], what the follower's IMU says it did not achieve of the
    /// last command. It keeps a rear that cannot turn (wheels slipping against the chain) from
    /// winding up, but it also acts without saturation: the wheels' lag makes a shortfall at
    /// every turn entry, so it changes the transient and leaves a bias a tiny `Ki` never
    /// removes. That is why the paper's law does not use it by default.
    Tracking,
}

impl std::str::FromStr for AntiWindup {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        crate::parse_name(s, "anti-windup", "hold or tracking")
    }
}

/// Which follower runs: the law, its desired-angle model and its anti-windup.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Setup {
    /// The follower law.
    pub law: Law,
    /// Desired-angle model (for the paper and feedforward laws).
    pub desired: DesiredModel,
    /// Anti-windup of the PID's integral.
    pub anti_windup: AntiWindup,
}

/// A follower's memory between steps.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FollowerState {
    /// The PID's integral.
    pub pid: PidState,
    /// The path law's target heading at the previous step, rad (for its rate).
    pub previous_target_heading_rad: Option<f64>,
    /// The turn rate commanded at the previous step, rad/s (for [`AntiWindup::Tracking`]).
    pub previous_turn_rate_rad_s: f64,
}

/// Time constant of [`AntiWindup::Tracking`], s: how fast the integral gives up what the
/// follower did not achieve (on a magnetic hull the rear cannot always turn as commanded, its
/// wheels just slip).
pub const TRACKING_TIME_S: f64 = 0.3;

/// Where the path law wants the follower: headings in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathTarget {
    /// Heading from the path point behind the hitch to the hitch, rad.
    pub target_heading_rad: f64,
    /// The leader's heading, rad.
    pub leader_heading_rad: f64,
}

/// What one follower step needs to know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerInput {
    /// The leader's commanded twist (the front's shaped command, or the previous follower's
    /// command down the chain).
    pub leader_cmd: Twist,
    /// Measured joint angle, rad.
    pub joint_rad: f64,
    /// Leader's wheel encoder speeds, rad/s.
    pub leader_wheels: WheelPair,
    /// Follower's wheel encoder speeds, rad/s.
    pub follower_wheels: WheelPair,
    /// Follower's IMU yaw rate, rad/s: the turn rate it actually achieved.
    pub follower_yaw_rate_rad_s: f64,
    /// The path law's target; `None` falls back to the feedforward law with the exact angle.
    pub path: Option<PathTarget>,
    /// Window the follower's turn-rate command must stay in, rad/s (speed, wheel and joint
    /// limits, set by the caller).
    pub turn_rate_min_rad_s: f64,
    /// Upper end of that window, rad/s.
    pub turn_rate_max_rad_s: f64,
    /// Bound on the PID's integral term, rad/s.
    pub integral_max_rad_s: f64,
    /// Bound on |desired joint angle|, rad.
    pub desired_max_rad: f64,
}

/// What one follower step decided, with the breakdown telemetry wants.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FollowerOutput {
    /// The follower's commanded twist `(v_2c, u)`.
    pub cmd: Twist,
    /// The follower's wheel speed commands, rad/s.
    pub wheels: WheelPair,
    /// Desired joint angle, rad.
    pub desired_rad: f64,
    /// Joint-angle error `angle - desired`, rad.
    pub error_rad: f64,
    /// Feedforward part of the turn rate, rad/s (0 for the paper's law).
    pub feedforward_rad_s: f64,
    /// The PID's terms.
    pub terms: PidTerms,
}

/// One follower step for the joint between a leader and its follower.
pub fn step(
    setup: Setup,
    state: FollowerState,
    input: &FollowerInput,
    gains: &Gains,
    g: &Geometry,
    dt_s: f64,
) -> (FollowerState, FollowerOutput) {
    // Eq. 12: the joint angle's rate from the encoders.
    let joint_rate = twist_from_wheels(input.leader_wheels, g).omega_rad_s
        - twist_from_wheels(input.follower_wheels, g).omega_rad_s;
    let (law, model) = (setup.law, setup.desired);
    let leader = input.leader_cmd;
    let (desired, error_rate, feedforward, v_follower, next_heading) = match (law, input.path) {
        (Law::Paper, _) => {
            let desired = desired_rad(model, curvature_per_m(leader), g);
            (desired, joint_rate, 0.0, leader.v_m_s, None)
        }
        (Law::Path, Some(target)) => {
            let desired = wrap_angle(target.leader_heading_rad - target.target_heading_rad);
            let target_rate = state.previous_target_heading_rad.map_or(0.0, |prev| {
                wrap_angle(target.target_heading_rad - prev) / dt_s
            });
            // e_dot = joint rate - desired rate = (w_l - w_f) - (w_l - target rate).
            let follower_rate = twist_from_wheels(input.follower_wheels, g).omega_rad_s;
            let v = trailer_speed_m_s(leader, input.joint_rad, g);
            (
                desired,
                target_rate - follower_rate,
                target_rate,
                v,
                Some(target.target_heading_rad),
            )
        }
        (Law::Feedforward | Law::Path, _) => {
            let model = if law == Law::Path {
                DesiredModel::Exact
            } else {
                model
            };
            let desired = desired_rad(model, curvature_per_m(leader), g);
            // Backing up, trailer kinematics is unstable (jackknifing): feeding it forward
            // would drive the joint into its stop. Then the leader's own turn rate is fed
            // forward instead (equal to the trailer rate in steady state).
            let ff = if leader.v_m_s >= 0.0 {
                trailer_turn_rate_rad_s(leader, input.joint_rad, g)
            } else {
                leader.omega_rad_s
            };
            (
                desired,
                joint_rate,
                ff,
                trailer_speed_m_s(leader, input.joint_rad, g),
                None,
            )
        }
    };
    // A target outside the joint's range is unreachable; down a chain in transients the
    // leader's curvature can ask for one.
    let desired = desired.clamp(-input.desired_max_rad, input.desired_max_rad);
    let error = input.joint_rad - desired; // Eq. 11
    let bounds = PidBounds {
        output_min: input.turn_rate_min_rad_s - feedforward,
        output_max: input.turn_rate_max_rad_s - feedforward,
        integral_max: input.integral_max_rad_s,
    };
    let pid_before = match setup.anti_windup {
        AntiWindup::Hold => state.pid,
        AntiWindup::Tracking => {
            // The integral gives back what the follower did not achieve of the last command.
            let shortfall = input.follower_yaw_rate_rad_s - state.previous_turn_rate_rad_s;
            PidState {
                integral_rad_s: (state.pid.integral_rad_s + shortfall * dt_s / TRACKING_TIME_S)
                    .clamp(-input.integral_max_rad_s, input.integral_max_rad_s),
            }
        }
    };
    let (pid_state, terms) = pid::step(pid_before, error, error_rate, dt_s, gains, &bounds);
    let u = feedforward + terms.output; // Eq. 13, plus the feedforward of the better laws
    let cmd = Twist::new(v_follower, u); // Eq. 14 (paper) or the rolling follower's speed
    let wheels = wheels_from_twist(cmd, g); // Eq. 15 (corrected)
    let next = FollowerState {
        pid: pid_state,
        previous_target_heading_rad: next_heading,
        previous_turn_rate_rad_s: u,
    };
    (
        next,
        FollowerOutput {
            cmd,
            wheels,
            desired_rad: desired,
            error_rad: error,
            feedforward_rad_s: feedforward,
            terms,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: Geometry = Geometry::TABLE_1;

    fn setup(law: Law, desired: DesiredModel) -> Setup {
        Setup {
            law,
            desired,
            anti_windup: law.default_anti_windup(),
        }
    }

    fn input(leader: Twist, joint: f64) -> FollowerInput {
        let wheels = wheels_from_twist(leader, &G);
        FollowerInput {
            leader_cmd: leader,
            joint_rad: joint,
            leader_wheels: wheels,
            follower_wheels: wheels,
            follower_yaw_rate_rad_s: 0.0,
            path: None,
            turn_rate_min_rad_s: -2.0,
            turn_rate_max_rad_s: 2.0,
            integral_max_rad_s: 1.0,
            desired_max_rad: 0.7,
        }
    }

    #[test]
    fn paper_law_at_turn_entry_yaws_the_rear_the_wrong_way() {
        // The front starts a left turn of R = 1 m at 8 cm/s with the joint still straight:
        // theta_d = 0.2581 rad, e = -0.2581 rad, so P = -0.2581 rad/s (a right turn).
        let (_, out) = step(
            setup(Law::Paper, DesiredModel::Paper),
            FollowerState::default(),
            &input(Twist::new(0.08, 0.08), 0.0),
            &Gains::SIMULATION,
            &G,
            0.01,
        );
        assert!((out.desired_rad - 0.2581).abs() < 1e-3);
        assert!((out.terms.p + 0.2581).abs() < 1e-3);
        assert!(out.cmd.omega_rad_s < 0.0);
        // Eq. 14: same speed as the leader; Eq. 15: right wheel slower than left.
        assert_eq!(out.cmd.v_m_s, 0.08);
        assert!(out.wheels.right < out.wheels.left);
    }

    #[test]
    fn straight_driving_keeps_the_joint_straight() {
        let (_, out) = step(
            setup(Law::Paper, DesiredModel::Exact),
            FollowerState::default(),
            &input(Twist::new(0.2, 0.0), 0.0),
            &Gains::SIMULATION,
            &G,
            0.01,
        );
        assert_eq!(out.cmd.omega_rad_s, 0.0);
        assert_eq!(out.wheels.right, out.wheels.left);
    }

    #[test]
    fn feedforward_holds_the_exact_angle_without_pid() {
        // At the exact steady angle the rolling follower turns exactly as fast as the leader,
        // so the feedforward alone holds the joint and the PID sees no error.
        let leader = Twist::new(0.08, 0.08);
        let phi = crate::desired::exact_rad(1.0, &G);
        let (_, out) = step(
            setup(Law::Feedforward, DesiredModel::Exact),
            FollowerState::default(),
            &input(leader, phi),
            &Gains::SIMULATION,
            &G,
            0.01,
        );
        assert!(out.error_rad.abs() < 1e-6, "{}", out.error_rad);
        assert!(
            (out.cmd.omega_rad_s - 0.08).abs() < 1e-6,
            "{}",
            out.cmd.omega_rad_s
        );
    }

    #[test]
    fn output_respects_the_window() {
        let mut i = input(Twist::new(0.08, 0.08), 0.7);
        i.turn_rate_max_rad_s = 0.1;
        let (_, out) = step(
            setup(Law::Feedforward, DesiredModel::Exact),
            FollowerState::default(),
            &i,
            &Gains {
                kp: 100.0,
                ki: 0.0,
                kd: 0.0,
            },
            &G,
            0.01,
        );
        assert!((out.cmd.omega_rad_s - 0.1).abs() < 1e-12);
    }

    #[test]
    fn path_law_feeds_forward_the_target_rate() {
        let mut i = input(Twist::new(0.1, 0.0), 0.0);
        i.path = Some(PathTarget {
            target_heading_rad: 0.01,
            leader_heading_rad: 0.01,
        });
        let state = FollowerState {
            previous_target_heading_rad: Some(0.0),
            ..FollowerState::default()
        };
        let (next, out) = step(
            setup(Law::Path, DesiredModel::Paper),
            state,
            &i,
            &Gains {
                kp: 0.0,
                ki: 0.0,
                kd: 0.0,
            },
            &G,
            0.01,
        );
        // The target turned 0.01 rad in 10 ms: 1 rad/s fed forward.
        assert!((out.feedforward_rad_s - 1.0).abs() < 1e-12);
        assert_eq!(next.previous_target_heading_rad, Some(0.01));
    }

    #[test]
    fn tracking_integral_gives_back_what_the_follower_did_not_achieve() {
        // Last tick asked for 0.5 rad/s and the rear turned at 0.2 (its wheels slipped): the
        // integral gives back (0.2 - 0.5) * 0.01 / 0.3 = -0.01 rad/s before this step's update.
        let mut i = input(Twist::new(0.1, 0.0), 0.0);
        i.follower_yaw_rate_rad_s = 0.2;
        let state = FollowerState {
            pid: PidState {
                integral_rad_s: 0.5,
            },
            previous_turn_rate_rad_s: 0.5,
            ..FollowerState::default()
        };
        let gains = Gains {
            kp: 0.0,
            ki: 0.0,
            kd: 0.0,
        };
        let tracking = Setup {
            anti_windup: AntiWindup::Tracking,
            ..setup(Law::Paper, DesiredModel::Paper)
        };
        let (next, _) = step(tracking, state, &i, &gains, &G, 0.01);
        assert!(
            (next.pid.integral_rad_s - 0.49).abs() < 1e-12,
            "{}",
            next.pid.integral_rad_s
        );
        // The paper's law as published keeps its integral: nothing saturated.
        let paper = setup(Law::Paper, DesiredModel::Paper);
        assert_eq!(paper.anti_windup, AntiWindup::Hold);
        let (next, _) = step(paper, state, &i, &gains, &G, 0.01);
        assert_eq!(next.pid.integral_rad_s, 0.5);
    }
}
