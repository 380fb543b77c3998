//! What a robot reports at the state rate: [`RobotState`] and its parts.
//!
//! Additions to the contract (optional, omitted from the JSON when absent, so the contract's
//! example still round-trips): [`JointState::terms`] (the PID terms of the follower law) and
//! [`ModuleState::wheel_cmd`] (the wheel speeds the agent commanded).

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::command::{DriveCommand, Source};
use crate::keys::RobotId;
use crate::message::{ProtoError, check_finite, impl_message};

/// What the robot is doing, as far as who is in control goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Running, no command received yet (or released); wheels at zero.
    #[default]
    Idle,
    /// Following commands from a person (`source: "teleop"`).
    Teleop,
    /// Following commands from a program (`source: "api"`).
    Api,
    /// No command within the watchdog time; wheels commanded to zero.
    Watchdog,
    /// Emergency stop latched; wheels commanded to zero until released.
    Estop,
    /// A fault (driver, sensor, limit) stopped the robot.
    Fault,
}

impl Mode {
    /// Every mode, in the contract's order.
    pub const ALL: [Mode; 6] = [
        Mode::Idle,
        Mode::Teleop,
        Mode::Api,
        Mode::Watchdog,
        Mode::Estop,
        Mode::Fault,
    ];

    /// The wire name, e.g. `"watchdog"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Mode::Idle => "idle",
            Mode::Teleop => "teleop",
            Mode::Api => "api",
            Mode::Watchdog => "watchdog",
            Mode::Estop => "estop",
            Mode::Fault => "fault",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The string is not one of the contract's modes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown mode {0:?}")]
pub struct UnknownMode(pub String);

impl FromStr for Mode {
    type Err = UnknownMode;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Mode::ALL
            .into_iter()
            .find(|mode| mode.as_str() == s)
            .ok_or_else(|| UnknownMode(s.to_owned()))
    }
}

/// Angular speeds of one module's wheels (not the motor shafts), rad/s, positive forward.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct WheelSpeeds {
    /// Right wheel, rad/s.
    pub right: f64,
    /// Left wheel, rad/s.
    pub left: f64,
}

/// One module's pose and motion in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct ModuleState {
    /// Centre x, m (ground truth in simulation, odometry on hardware).
    pub x: f64,
    /// Centre y, m.
    pub y: f64,
    /// Heading of the forward axis, rad, counter-clockwise from +x.
    pub theta: f64,
    /// Body forward speed, m/s.
    pub v: f64,
    /// Body turn rate, rad/s, positive counter-clockwise.
    pub omega: f64,
    /// Measured wheel speeds, rad/s.
    pub wheel: WheelSpeeds,
    /// Addition: the wheel speeds the agent commanded, rad/s (absent if not reported).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel_cmd: Option<WheelSpeeds>,
}

/// The follower law's PID terms for one joint, each in rad/s of follower turn rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct PidTerms {
    /// Proportional term, rad/s.
    pub p: f64,
    /// Integral term, rad/s.
    pub i: f64,
    /// Derivative term, rad/s.
    pub d: f64,
    /// The law's output after its limits, rad/s.
    pub output: f64,
}

/// One yaw joint: joint i connects module i and module i+1; its angle is
/// `theta_i - theta_{i+1}`, positive when the leader has turned left.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct JointState {
    /// Measured angle, rad.
    pub angle: f64,
    /// The controller's target angle, rad.
    pub desired: f64,
    /// `angle - desired`, rad.
    pub error: f64,
    /// Addition: the PID terms behind the follower's command (absent if not reported).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub terms: Option<PidTerms>,
}

/// The command in force after clamping, for the front module.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct CmdInForce {
    /// Forward speed, m/s.
    pub v: f64,
    /// Turn rate, rad/s, positive counter-clockwise.
    pub omega: f64,
}

/// Echo of the newest command the control loop has applied to the wheels.
///
/// `applied_ns - received_ns` is at most one control period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LastCmd {
    /// The command's `seq`, or `null` if it had none.
    pub seq: Option<u64>,
    /// The command's source.
    pub source: Source,
    /// The command's `sent_ns`, or `null` if it had none (sender's clock).
    pub sent_ns: Option<u64>,
    /// When the agent received it, ns since the Unix epoch (agent's clock).
    pub received_ns: u64,
    /// When the control loop first used it, ns since the Unix epoch (agent's clock).
    pub applied_ns: u64,
}

impl LastCmd {
    /// The echo of `cmd`, received at `received_ns` and first applied at `applied_ns`.
    pub fn from_cmd(cmd: &DriveCommand, received_ns: u64, applied_ns: u64) -> Self {
        Self {
            seq: cmd.seq,
            source: cmd.source,
            sent_ns: cmd.sent_ns,
            received_ns,
            applied_ns,
        }
    }
}

/// A robot's state, put on `{prefix}/robot/{id}/state` at the state rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotState {
    /// Which robot.
    pub robot: RobotId,
    /// Increments by one for every state the agent publishes.
    pub seq: u64,
    /// When the state was sampled, ns since the Unix epoch (agent's clock).
    pub stamp_ns: u64,
    /// Who is in control.
    pub mode: Mode,
    /// Every module, front (leader, index 0) first.
    pub modules: Vec<ModuleState>,
    /// Every joint; joint i connects module i and module i+1, so there is one fewer than modules.
    pub joints: Vec<JointState>,
    /// The command in force after clamping.
    pub cmd: CmdInForce,
    /// The newest applied command, or `null` before the first.
    pub last_cmd: Option<LastCmd>,
    /// Whether the robot's own e-stop input (a button on the robot) is asserted now; left out
    /// when it is not (and by agents whose drive has none).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub estop_input: bool,
}

impl RobotState {
    /// Checks that every number is finite and that there is one joint fewer than modules (or
    /// none of either).
    pub fn validate(&self) -> Result<(), ProtoError> {
        let expected_joints = self.modules.len().saturating_sub(1);
        if self.joints.len() != expected_joints {
            return Err(ProtoError::Invalid {
                field: "joints".to_owned(),
                reason: "must have one entry fewer than modules",
            });
        }
        for (i, m) in self.modules.iter().enumerate() {
            let path = || format!("modules[{i}]");
            check_finite(
                path,
                [
                    ("x", m.x),
                    ("y", m.y),
                    ("theta", m.theta),
                    ("v", m.v),
                    ("omega", m.omega),
                ],
            )?;
            check_finite(
                || format!("modules[{i}].wheel"),
                [("right", m.wheel.right), ("left", m.wheel.left)],
            )?;
            if let Some(wheel) = &m.wheel_cmd {
                check_finite(
                    || format!("modules[{i}].wheel_cmd"),
                    [("right", wheel.right), ("left", wheel.left)],
                )?;
            }
        }
        for (i, j) in self.joints.iter().enumerate() {
            check_finite(
                || format!("joints[{i}]"),
                [
                    ("angle", j.angle),
                    ("desired", j.desired),
                    ("error", j.error),
                ],
            )?;
            if let Some(t) = &j.terms {
                check_finite(
                    || format!("joints[{i}].terms"),
                    [("p", t.p), ("i", t.i), ("d", t.d), ("output", t.output)],
                )?;
            }
        }
        check_finite(
            || "cmd".to_owned(),
            [("v", self.cmd.v), ("omega", self.cmd.omega)],
        )
    }
}

impl_message!(RobotState, "msmr.RobotState");

#[cfg(test)]
mod tests {
    use super::*;

    fn two_modules() -> Result<RobotState, Box<dyn std::error::Error>> {
        Ok(RobotState {
            robot: RobotId::new("r1")?,
            seq: 0,
            stamp_ns: 0,
            mode: Mode::Idle,
            modules: vec![ModuleState::default(); 2],
            joints: vec![JointState::default()],
            cmd: CmdInForce::default(),
            last_cmd: None,
            estop_input: false,
        })
    }

    #[test]
    fn consistent_state_is_valid() -> Result<(), Box<dyn std::error::Error>> {
        Ok(two_modules()?.validate()?)
    }

    #[test]
    fn joint_count_must_match_modules() -> Result<(), Box<dyn std::error::Error>> {
        let mut state = two_modules()?;
        state.joints.push(JointState::default());
        let err = state.validate();
        assert!(matches!(err, Err(ProtoError::Invalid { ref field, .. }) if field == "joints"));
        Ok(())
    }

    #[test]
    fn nested_non_finite_names_its_path() -> Result<(), Box<dyn std::error::Error>> {
        let mut state = two_modules()?;
        state.modules[1].wheel.left = f64::NEG_INFINITY;
        assert!(matches!(
            state.validate(),
            Err(ProtoError::Invalid { ref field, .. }) if field == "modules[1].wheel.left"
        ));
        Ok(())
    }

    #[test]
    fn none_last_cmd_is_written_as_null() -> Result<(), Box<dyn std::error::Error>> {
        let value = serde_json::to_value(two_modules()?)?;
        assert_eq!(value.get("last_cmd"), Some(&serde_json::Value::Null));
        Ok(())
    }

    #[test]
    fn last_cmd_echoes_the_command() {
        let cmd = DriveCommand {
            seq: Some(17),
            sent_ns: Some(5),
            ..DriveCommand::new(0.1, 0.2, Source::Teleop)
        };
        let echo = LastCmd::from_cmd(&cmd, 10, 20);
        assert_eq!(
            echo,
            LastCmd {
                seq: Some(17),
                source: Source::Teleop,
                sent_ns: Some(5),
                received_ns: 10,
                applied_ns: 20
            }
        );
    }

    #[test]
    fn mode_names_round_trip() {
        for mode in Mode::ALL {
            assert_eq!(mode.as_str().parse::<Mode>(), Ok(mode));
        }
        assert!("sleep".parse::<Mode>().is_err());
    }
}
