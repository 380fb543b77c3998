//! The one path every drive command takes, from the HTTP API and the teleop socket alike:
//! known robot, online, not e-stopped, lease, clamp, relay.
//!
//! The server clamps with the limits the robot reported ([`ShapingLimits::from_info`]), so the
//! caller learns what will be in force; the agent clamps again (and slews), so a stale or
//! missing description can never let a raw command reach the motors.

use crate::error::ApiError;
use crate::fleet::Fleet;
use crate::lease::{Claimant, Conflict, Leases};
use crate::relay::{Relay, RelayError};
use proto::{DriveCommand, RobotId, RobotInfo, Source};
use robot_agent::control::kinematics::Twist;
use robot_agent::control::shaping::{ShapingLimits, clamp_only};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

/// Why a command was refused; nothing was sent then.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    /// No robot by that id has been seen.
    #[error("unknown robot `{0}`")]
    UnknownRobot(String),
    /// The robot's liveliness token is gone.
    #[error("robot `{0}` is offline")]
    Offline(RobotId),
    /// The robot is e-stopped.
    #[error(
        "robot `{0}` is e-stopped; commands are refused until POST /api/robots/{0}/estop/release"
    )]
    Estopped(RobotId),
    /// Another holder has the lease.
    #[error(transparent)]
    Lease(#[from] Conflict),
    /// The robot could not be reached.
    #[error(transparent)]
    Relay(#[from] RelayError),
}

impl From<CommandError> for ApiError {
    fn from(e: CommandError) -> Self {
        match e {
            CommandError::UnknownRobot(id) => ApiError::UnknownRobot(id),
            CommandError::Offline(_) | CommandError::Relay(_) => {
                ApiError::Unavailable(e.to_string())
            }
            CommandError::Estopped(_) | CommandError::Lease(_) => ApiError::Conflict(e.to_string()),
        }
    }
}

/// Nanoseconds since the Unix epoch, now.
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Clamps `cmd` to the site-wide speed cap `v_cap` and to what the robot reported it allows
/// (the turn limit then follows the capped speed).
pub fn clamp(cmd: &DriveCommand, info: &RobotInfo, v_cap: f64) -> DriveCommand {
    let limits = ShapingLimits::from_info(info);
    let twist = clamp_only(Twist::new(cmd.v.clamp(-v_cap, v_cap), cmd.omega), &limits);
    DriveCommand {
        v: twist.v_m_s,
        omega: twist.omega_rad_s,
        ..*cmd
    }
}

/// Sends drive commands for callers; clones share everything.
#[derive(Debug, Clone)]
pub struct Commander {
    /// The way to the robots.
    pub relay: Relay,
    /// What is known of them.
    pub fleet: Fleet,
    /// Who may command them.
    pub leases: Leases,
    /// The site-wide cap on |v|, m/s (`f64::INFINITY` for none).
    pub v_cap: f64,
}

impl Commander {
    /// The robot, if it has been seen, is online and is not e-stopped.
    fn commandable(&self, robot: &str) -> Result<(RobotId, Option<Arc<RobotInfo>>), CommandError> {
        let unknown = || CommandError::UnknownRobot(robot.to_owned());
        let id = RobotId::new(robot).map_err(|_| unknown())?;
        let view = self.fleet.command_view(&id).ok_or_else(unknown)?;
        if !view.online {
            return Err(CommandError::Offline(id));
        }
        if view.estopped {
            return Err(CommandError::Estopped(id));
        }
        Ok((id, view.info))
    }

    /// Validated `cmd` from `who`: checks the robot and the lease, clamps, relays; returns the
    /// command as sent.
    pub async fn drive(
        &self,
        who: &Claimant,
        robot: &str,
        cmd: &DriveCommand,
    ) -> Result<DriveCommand, CommandError> {
        let (id, info) = self.commandable(robot)?;
        let info = match info {
            Some(info) => info,
            None => {
                let info = self.relay.info(&id).await?;
                self.fleet.set_info(info.clone());
                Arc::new(info)
            }
        };
        self.leases.claim(&id, who)?;
        let sent = DriveCommand {
            source: who.source,
            ..clamp(cmd, &info, self.v_cap)
        };
        // An e-stop may have come in while the robot's info was fetched: it wins.
        if self.fleet.command_view(&id).is_some_and(|v| v.estopped) {
            return Err(CommandError::Estopped(id));
        }
        self.relay.command(&id, &sent).await?;
        Ok(sent)
    }

    /// One zero command to `robot` from `source`, whatever the lease: used when the commander
    /// itself goes away (a teleop socket closing, the server stopping).
    pub async fn zero(&self, robot: &RobotId, source: Source) -> Result<(), RelayError> {
        let mut stop = DriveCommand::new(0.0, 0.0, source);
        stop.sent_ns = Some(now_ns());
        self.relay.stop(robot, &stop).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamping_keeps_seq_and_stamps_and_bounds_speed_and_turn() {
        let config = robot_agent::config::AgentConfig::default();
        let info = robot_agent::agent::robot_info(&config, &RobotId::new("r").expect("id"));
        let cmd = DriveCommand {
            v: 5.0,
            omega: -5.0,
            seq: Some(7),
            source: Source::Teleop,
            sent_ns: Some(42),
        };
        let out = clamp(&cmd, &info, f64::INFINITY);
        // The speed limit is v_max, or less when the wheels cannot reach it.
        assert_eq!(out.v, ShapingLimits::from_info(&info).v_max_m_s);
        assert!(out.v <= info.limits.v_max && out.v > 0.9 * info.limits.v_max);
        // At top speed the outer wheel has nothing left for turning.
        assert_eq!(out.omega, 0.0);
        let turning = clamp(&DriveCommand { v: 0.1, ..cmd }, &info, f64::INFINITY);
        assert!(turning.omega < 0.0 && turning.omega > -5.0, "{turning:?}");
        assert_eq!(
            (out.seq, out.source, out.sent_ns),
            (Some(7), Source::Teleop, Some(42))
        );
        let gentle = DriveCommand::new(0.05, 0.01, Source::Api);
        assert_eq!(clamp(&gentle, &info, f64::INFINITY), gentle);
        // A site cap below the robot's limit wins, in both directions.
        let capped = clamp(&DriveCommand { v: -0.2, ..gentle }, &info, 0.1);
        assert_eq!(capped.v, -0.1);
    }
}
