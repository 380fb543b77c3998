//! The server's way to the robots: drive commands, e-stops and gains put on their Zenoh keys,
//! and the `info` query.
//!
//! Commands go out `express` (no batching) at real-time priority, each as it arrives; e-stops,
//! their releases and the safety stop ([`Relay::stop`]) also block on congestion rather than
//! be dropped.

use proto::keys::KeySpace;
use proto::{DriveCommand, EstopRequest, Gains, Message, ProtoError, RobotId, RobotInfo};
use std::time::Duration;
use zenoh::Session;
use zenoh::qos::{CongestionControl, Priority};

/// How long to wait for a robot to answer its `info` query.
pub const INFO_TIMEOUT: Duration = Duration::from_secs(2);

/// Why something could not be sent to a robot.
#[derive(Debug, thiserror::Error)]
pub enum RelayError {
    /// The message breaks the contract (it was validated upstream, so this is a bug).
    #[error("message not sent: {0}")]
    Message(#[from] ProtoError),
    /// Zenoh refused the put or the query.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The robot did not answer its info query in time, or answered garbage.
    #[error("robot {robot} did not describe itself: {why}")]
    NoInfo {
        /// The robot.
        robot: RobotId,
        /// Why.
        why: String,
    },
}

fn zerr(e: zenoh::Error) -> RelayError {
    RelayError::Zenoh(e.to_string())
}

/// Puts on robots' input keys over one session.
#[derive(Debug, Clone)]
pub struct Relay {
    session: Session,
    keys: KeySpace,
}

impl Relay {
    /// A relay over `session` in key space `keys`.
    pub fn new(session: Session, keys: KeySpace) -> Self {
        Self { session, keys }
    }

    /// The session, for declaring per-connection publishers.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The key space.
    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

    /// Puts a drive command on the robot's `cmd` key (dropped under congestion: the next one
    /// follows within a tick of the client's).
    pub async fn command(&self, robot: &RobotId, cmd: &DriveCommand) -> Result<(), RelayError> {
        self.put_cmd(robot, cmd, CongestionControl::Drop).await
    }

    /// Puts the zero command that stops a robot when its commander goes away: like
    /// [`Relay::command`], but it waits out congestion instead of being dropped.
    pub async fn stop(&self, robot: &RobotId, cmd: &DriveCommand) -> Result<(), RelayError> {
        self.put_cmd(robot, cmd, CongestionControl::Block).await
    }

    async fn put_cmd(
        &self,
        robot: &RobotId,
        cmd: &DriveCommand,
        congestion: CongestionControl,
    ) -> Result<(), RelayError> {
        self.session
            .put(self.keys.cmd(robot), cmd.to_json()?)
            .express(true)
            .priority(Priority::RealTime)
            .congestion_control(congestion)
            .await
            .map_err(zerr)
    }

    /// Engages (`true`) or releases the robot's e-stop latch.
    pub async fn estop(
        &self,
        robot: &RobotId,
        engage: bool,
        source: &str,
    ) -> Result<(), RelayError> {
        let request = EstopRequest {
            engage,
            source: source.to_owned(),
        };
        self.session
            .put(self.keys.estop(robot), request.to_json()?)
            .express(true)
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zerr)
    }

    /// Puts new follower gains on the robot's `gains` key.
    pub async fn gains(&self, robot: &RobotId, gains: &Gains) -> Result<(), RelayError> {
        self.session
            .put(self.keys.gains(robot), gains.to_json()?)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zerr)
    }

    /// Asks the robot to describe itself.
    pub async fn info(&self, robot: &RobotId) -> Result<RobotInfo, RelayError> {
        let no_info = |why: String| RelayError::NoInfo {
            robot: robot.clone(),
            why,
        };
        let replies = self
            .session
            .get(self.keys.info(robot))
            .timeout(INFO_TIMEOUT)
            .await
            .map_err(zerr)?;
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| no_info("no reply".into()))?;
        let sample = reply
            .result()
            .map_err(|e| no_info(format!("error reply: {e:?}")))?;
        let info = RobotInfo::from_json(&sample.payload().to_bytes())
            .map_err(|e| no_info(e.to_string()))?;
        if &info.robot != robot {
            return Err(no_info(format!("the answer names {}", info.robot)));
        }
        Ok(info)
    }
}
