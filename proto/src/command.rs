//! What clients send a robot: [`DriveCommand`], [`EstopRequest`] and [`Gains`].

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::message::{
    MUST_BE_FINITE_NON_NEGATIVE, ProtoError, check_each, check_finite, impl_message,
    is_finite_non_negative,
};

/// Who sent a command. A `teleop` source (a person) may take the control lease from an `api`
/// source (an autonomy client), not the other way round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// A person at a joystick or keyboard (`"teleop"`).
    Teleop,
    /// A program (`"api"`); the default when a command names no source.
    #[default]
    Api,
}

impl Source {
    /// The wire name, `"teleop"` or `"api"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Source::Teleop => "teleop",
            Source::Api => "api",
        }
    }
}

/// A drive command for the front module, put on `{prefix}/robot/{id}/cmd`.
///
/// The agent clamps it to the robot's limits (speed, acceleration, and the turn rate the joint
/// range allows) and stops the robot when no command arrives for the watchdog time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DriveCommand {
    /// Forward speed of the front module, m/s, positive forward.
    pub v: f64,
    /// Turn rate of the front module, rad/s, positive counter-clockwise (turning left).
    pub omega: f64,
    /// Sender's sequence number, so that a sender can match echoes (`last_cmd.seq`).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::message::whole_u64"
    )]
    pub seq: Option<u64>,
    /// Who sent it; `"api"` when absent.
    #[serde(default)]
    pub source: Source,
    /// When the sender sent it, ns since the Unix epoch (sender's clock).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::message::whole_u64"
    )]
    pub sent_ns: Option<u64>,
}

impl DriveCommand {
    /// A command from `source` with no sequence number or send stamp.
    pub fn new(v: f64, omega: f64, source: Source) -> Self {
        Self {
            v,
            omega,
            seq: None,
            source,
            sent_ns: None,
        }
    }

    /// Checks that `v` and `omega` are finite (limits are the agent's business: it clamps).
    pub fn validate(&self) -> Result<(), ProtoError> {
        check_finite(String::new, [("v", self.v), ("omega", self.omega)])
    }
}

impl_message!(DriveCommand, "msmr.DriveCommand");

/// An emergency-stop request, put on `{prefix}/robot/{id}/estop`. Engaging latches until a
/// request with `engage: false`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct EstopRequest {
    /// `true` stops the robot and latches; `false` releases the latch.
    pub engage: bool,
    /// Free text naming who asked (an operator, a service). Optional on input, so that a bare
    /// `{"engage": true}` from any client still stops the robot.
    #[serde(default)]
    pub source: String,
}

impl EstopRequest {
    /// Nothing to check beyond the types; present for symmetry with the other messages.
    pub fn validate(&self) -> Result<(), ProtoError> {
        Ok(())
    }
}

impl_message!(EstopRequest, "msmr.EstopRequest");

/// PID gains of the follower law, put on `{prefix}/robot/{id}/gains` and applied without a
/// restart. The law maps joint-angle error (rad) to a follower turn rate (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Gains {
    /// Proportional gain, (rad/s) per rad.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub kp: f64,
    /// Integral gain, (rad/s) per (rad s).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub ki: f64,
    /// Derivative gain, (rad/s) per (rad/s).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub kd: f64,
}

impl Gains {
    /// The largest gain accepted. Table 1's are of order 1; a gain far beyond this only
    /// saturates the follower, and products of huge gains overflow to infinities.
    pub const MAX: f64 = 1_000.0;

    /// Checks that every gain is finite, `>= 0` and at most [`Gains::MAX`].
    pub fn validate(&self) -> Result<(), ProtoError> {
        self.validate_at(String::new)
    }

    /// [`Self::validate`] with a field-path prefix, for gains nested in another message.
    pub(crate) fn validate_at(&self, path: impl Fn() -> String) -> Result<(), ProtoError> {
        let fields = [("kp", self.kp), ("ki", self.ki), ("kd", self.kd)];
        check_each(
            &path,
            fields,
            is_finite_non_negative,
            MUST_BE_FINITE_NON_NEGATIVE,
        )?;
        check_each(path, fields, |g| g <= Self::MAX, "must be <= 1000")
    }
}

impl_message!(Gains, "msmr.Gains");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Message;

    #[test]
    fn missing_optional_fields_default() -> Result<(), ProtoError> {
        let cmd = DriveCommand::from_json(br#"{"v": 0.1, "omega": -0.2}"#)?;
        assert_eq!(cmd, DriveCommand::new(0.1, -0.2, Source::Api));
        Ok(())
    }

    #[test]
    fn absent_optionals_are_omitted_on_output() -> Result<(), ProtoError> {
        let json = DriveCommand::new(0.1, 0.0, Source::Teleop).to_json()?;
        assert_eq!(json, br#"{"v":0.1,"omega":0.0,"source":"teleop"}"#);
        Ok(())
    }

    #[test]
    fn serialising_refuses_non_finite_instead_of_writing_null() {
        let err = DriveCommand::new(f64::NAN, 0.0, Source::Api).to_json();
        assert!(matches!(err, Err(ProtoError::Invalid { ref field, .. }) if field == "v"));
    }

    #[test]
    fn absurd_gains_are_refused() {
        let err = Gains::from_json(br#"{"kp": 1.7e308, "ki": 0, "kd": 1.7e308}"#)
            .expect_err("beyond Gains::MAX");
        assert!(err.to_string().contains("kp"), "{err}");
        assert!(Gains::from_json(br#"{"kp": 1000, "ki": 0, "kd": 0}"#).is_ok());
    }

    #[test]
    fn zero_gains_are_allowed() {
        assert!(
            Gains {
                kp: 0.0,
                ki: 0.0,
                kd: 0.0
            }
            .validate()
            .is_ok()
        );
    }

    #[test]
    fn infinite_gain_is_refused() {
        let err = Gains {
            kp: 1.0,
            ki: f64::INFINITY,
            kd: 0.0,
        }
        .validate();
        assert!(matches!(err, Err(ProtoError::Invalid { ref field, .. }) if field == "ki"));
    }

    #[test]
    fn bare_estop_engages() -> Result<(), ProtoError> {
        let req = EstopRequest::from_json(br#"{"engage": true}"#)?;
        assert!(req.engage);
        assert_eq!(req.source, "");
        Ok(())
    }
}

/// The body of `POST /api/robots/{id}/preview`: a command to imagine held, and for how long.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PreviewRequest {
    /// Forward speed of the front module, m/s (clamped to the robot's limits, as a command).
    pub v: f64,
    /// Turn rate of the front module, rad/s (clamped too).
    pub omega: f64,
    /// How far ahead, s (default 3, at most 10).
    #[serde(default)]
    #[schemars(range(max = 10.0), extend("exclusiveMinimum" = 0.0))]
    pub horizon_s: Option<f64>,
}

impl PreviewRequest {
    /// The default horizon, s.
    pub const HORIZON_S: f64 = 3.0;
    /// The longest horizon, s.
    pub const MAX_HORIZON_S: f64 = 10.0;

    /// Finite speeds; a horizon, if given, positive and at most [`Self::MAX_HORIZON_S`].
    pub fn validate(&self) -> Result<(), ProtoError> {
        check_finite(String::new, [("v", self.v), ("omega", self.omega)])?;
        if let Some(h) = self.horizon_s
            && !(h.is_finite() && h > 0.0 && h <= Self::MAX_HORIZON_S)
        {
            return Err(ProtoError::Invalid {
                field: "horizon_s".to_owned(),
                reason: "must be > 0 and <= 10",
            });
        }
        Ok(())
    }
}

impl_message!(PreviewRequest, "msmr.PreviewRequest");

/// The body of `POST /api/robots/{id}/cmd`: a [`DriveCommand`] and, optionally, how long the
/// server is to hold it (re-sending it within the robot's watchdog time, then stopping the
/// robot), so that an autonomy computer need not stream commands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CmdRequest {
    /// The command.
    #[serde(flatten)]
    pub cmd: DriveCommand,
    /// How long to hold it, ms, 1 to [`CmdRequest::MAX_DURATION_MS`]; without it the command
    /// is sent once and the robot's watchdog stops it if no other follows.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::message::whole_u64"
    )]
    #[schemars(range(min = 1, max = 10_000))]
    pub duration_ms: Option<u64>,
}

impl CmdRequest {
    /// The longest hold, ms.
    pub const MAX_DURATION_MS: u64 = 10_000;

    /// A valid command; a duration, if given, within 1 ms to [`Self::MAX_DURATION_MS`].
    pub fn validate(&self) -> Result<(), ProtoError> {
        self.cmd.validate()?;
        if let Some(d) = self.duration_ms
            && !(1..=Self::MAX_DURATION_MS).contains(&d)
        {
            return Err(ProtoError::Invalid {
                field: "duration_ms".to_owned(),
                reason: "must be 1 to 10000 (ms)",
            });
        }
        Ok(())
    }
}

impl_message!(CmdRequest, "msmr.CmdRequest");
