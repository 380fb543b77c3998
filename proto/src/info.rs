//! What a robot says about itself when queried on `{prefix}/robot/{id}/info`: [`RobotInfo`].

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::command::Gains;
use crate::keys::RobotId;
use crate::message::{
    MUST_BE_FINITE_POSITIVE, ProtoError, check_each, impl_message, is_finite_positive,
};

/// Hitch and wheel geometry (the paper's Table 1), the same for every module and joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Geometry {
    /// Distance from a module's centre back to the yaw joint that trails it, m.
    pub d1: f64,
    /// Distance from a yaw joint back to the centre of the module that trails it, m.
    pub d2: f64,
    /// Track width: distance between a module's right and left wheels, m.
    pub w: f64,
    /// Wheel radius, m.
    pub r_w: f64,
}

/// The limits the agent clamps commands to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Limits {
    /// Largest forward speed command, m/s.
    pub v_max: f64,
    /// Yaw joint range, +/- rad.
    pub joint_max: f64,
    /// Silence on the command key after which the agent stops the robot, ms.
    pub watchdog_ms: u64,
    /// Largest |omega / v| the agent allows the front module, 1/m: the steady turn limit that
    /// keeps every joint inside its range (Eq. 16 for the whole chain). Left out by agents that
    /// do not report it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curvature_max: Option<f64>,
    /// Largest wheel speed the agent commands, rad/s: turning may not push the outer wheel past
    /// it. Left out by agents that do not report it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel_speed_max: Option<f64>,
}

/// A robot's description, the answer of its `info` queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotInfo {
    /// Which robot.
    pub robot: RobotId,
    /// Number of modules in the chain (joints: one fewer), 1 to [`MAX_MODULES`].
    #[schemars(range(min = 1, max = 256))]
    pub modules: usize,
    /// Geometry of every module and joint.
    pub geometry: Geometry,
    /// The follower law's gains now in force.
    pub gains: Gains,
    /// Command limits.
    pub limits: Limits,
    /// Control loop rate, Hz.
    pub control_hz: f64,
    /// State publication rate, Hz.
    pub state_hz: f64,
    /// The agent's software version, e.g. `"0.1.0"`.
    pub version: String,
}

/// Most modules a robot may describe itself with: far beyond any chain on a hull (the agent
/// runs at most 8), and what a state of 64 KiB can hold. A description past it would make
/// every computation over the chain (the server's clamp of each command) as long as it says.
pub const MAX_MODULES: usize = 256;

impl RobotInfo {
    /// Checks: 1 to [`MAX_MODULES`] modules; positive, finite geometry, limits and rates;
    /// valid gains.
    pub fn validate(&self) -> Result<(), ProtoError> {
        if self.modules == 0 {
            return Err(ProtoError::Invalid {
                field: "modules".to_owned(),
                reason: "must be >= 1",
            });
        }
        if self.modules > MAX_MODULES {
            return Err(ProtoError::Invalid {
                field: "modules".to_owned(),
                reason: "must be at most 256",
            });
        }
        let g = &self.geometry;
        check_each(
            || "geometry".to_owned(),
            [("d1", g.d1), ("d2", g.d2), ("w", g.w), ("r_w", g.r_w)],
            is_finite_positive,
            MUST_BE_FINITE_POSITIVE,
        )?;
        self.gains.validate_at(|| "gains".to_owned())?;
        if self.limits.watchdog_ms == 0 {
            return Err(ProtoError::Invalid {
                field: "limits.watchdog_ms".to_owned(),
                reason: "must be >= 1",
            });
        }
        check_each(
            || "limits".to_owned(),
            [
                ("v_max", self.limits.v_max),
                ("joint_max", self.limits.joint_max),
            ],
            is_finite_positive,
            MUST_BE_FINITE_POSITIVE,
        )?;
        check_each(
            || "limits".to_owned(),
            [
                ("curvature_max", self.limits.curvature_max.unwrap_or(1.0)),
                (
                    "wheel_speed_max",
                    self.limits.wheel_speed_max.unwrap_or(1.0),
                ),
            ],
            is_finite_positive,
            MUST_BE_FINITE_POSITIVE,
        )?;
        check_each(
            String::new,
            [("control_hz", self.control_hz), ("state_hz", self.state_hz)],
            is_finite_positive,
            MUST_BE_FINITE_POSITIVE,
        )
    }
}

impl_message!(RobotInfo, "msmr.RobotInfo");
