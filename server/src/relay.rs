//! The server's way to the robots: drive commands, e-stops and gains put on their Zenoh keys,
//! and the `info` query. Every drive command put is also recorded, through the recorder's
//! [`Tap`] (not back through Zenoh: see [`crate::recorder::tap`]).
//!
//! Commands go out `express` (no batching) at interactive priority, each as it arrives, and are
//! dropped under congestion (the next one follows). E-stops and their releases go at real-time
//! priority, a queue of their own in every Zenoh transport, so no backlog of commands delays
//! them. E-stops and the safety stop ([`Relay::stop`], at the commands' priority so that it
//! cannot overtake a command sent before it) wait out congestion rather than be dropped.
//!
//! A Zenoh put runs synchronously (its future is ready at once); one that waits out
//! congestion may block for seconds, so those run on Tokio's blocking pool, never on a runtime
//! worker: a congested link can delay its own put, never the server.

use crate::recorder::Tap;
use proto::keys::KeySpace;
use proto::{DriveCommand, EstopRequest, Gains, Message, ProtoError, RobotId, RobotInfo};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

/// The priority of drive commands: below e-stops (real time), above states and logs.
const COMMAND_PRIORITY: Priority = Priority::InteractiveHigh;

/// How long to wait for a robot to answer its `info` query.
pub const INFO_TIMEOUT: Duration = Duration::from_secs(2);

/// How long an `info` answer serves the callers that asked while it was asked for, or just
/// after ([`Relay::info_shared`]): however many ask, a robot is asked at most about this often.
pub const INFO_SHARED_FOR: Duration = Duration::from_millis(250);

/// `info` answers shared between callers, per robot ([`Relay::info_shared`]).
#[derive(Debug, Default)]
struct SharedInfos {
    /// The newest answer per robot, and when it was asked for.
    answers: HashMap<RobotId, (std::time::Instant, RobotInfo)>,
    /// When each robot's answers were last made stale (its gains changed).
    stale_since: HashMap<RobotId, std::time::Instant>,
    /// One query at a time per robot.
    flights: HashMap<RobotId, Arc<tokio::sync::Mutex<()>>>,
}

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
    #[error(
        "robot {robot} did not describe itself ({why}); without its limits the server does \
         not drive it. Check that its agent runs and reaches this server over Zenoh \
         (msmr-server prints at start-up where it listens and how to join)"
    )]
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
    /// A declared publisher per robot's `cmd` key, made on its first command: a put through one
    /// skips parsing the key and resolving its routes, the largest part of a relayed command's
    /// cost in the server. One per robot commanded (ids the fleet has seen), kept while the
    /// server runs.
    commands: Arc<Mutex<HashMap<RobotId, Arc<Publisher<'static>>>>>,
    /// Where the commands put are recorded.
    tap: Tap,
    /// This server's instance id, attached to its e-stop puts: the fleet tells them from
    /// e-stops put around it (a pendant, another server).
    origin: [u8; 8],
    /// `info` answers shared between callers.
    infos: Arc<Mutex<SharedInfos>>,
}

impl Relay {
    /// A relay over `session` in key space `keys`, recording its commands through `tap`.
    pub fn new(session: Session, keys: KeySpace, tap: Tap) -> Self {
        Self {
            session,
            keys,
            commands: Arc::default(),
            tap,
            origin: proto::keys::instance_id(),
            infos: Arc::default(),
        }
    }

    /// The publisher of `robot`'s commands: express, at the commands' priority, dropped under
    /// congestion.
    fn command_publisher(&self, robot: &RobotId) -> Result<Arc<Publisher<'static>>, RelayError> {
        let mut commands = self
            .commands
            .lock()
            .map_err(|_| RelayError::Zenoh("the command publishers' lock is poisoned".into()))?;
        if let Some(publisher) = commands.get(robot) {
            return Ok(publisher.clone());
        }
        let publisher = Arc::new(
            self.session
                .declare_publisher(self.keys.cmd(robot))
                .express(true)
                .priority(COMMAND_PRIORITY)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(zerr)?,
        );
        commands.insert(robot.clone(), publisher.clone());
        Ok(publisher)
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
    /// follows within a tick of the client's). Never blocks.
    pub async fn command(&self, robot: &RobotId, cmd: &DriveCommand) -> Result<(), RelayError> {
        let payload = cmd.to_json()?;
        self.command_publisher(robot)?
            .put(payload)
            .await
            .map_err(zerr)?;
        self.tap.command(robot, cmd);
        Ok(())
    }

    /// Puts the zero command that stops a robot when its commander goes away: like
    /// [`Relay::command`], but it waits out congestion instead of being dropped.
    pub async fn stop(&self, robot: &RobotId, cmd: &DriveCommand) -> Result<(), RelayError> {
        self.put_waiting(self.keys.cmd(robot), cmd.to_json()?, COMMAND_PRIORITY, None)
            .await?;
        self.tap.command(robot, cmd);
        Ok(())
    }

    /// The attachment of this server's e-stop puts.
    pub fn origin(&self) -> &[u8] {
        &self.origin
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
        self.put_waiting(
            self.keys.estop(robot),
            request.to_json()?,
            Priority::RealTime,
            Some(self.origin.to_vec()),
        )
        .await
    }

    /// Puts new follower gains on the robot's `gains` key.
    pub async fn gains(&self, robot: &RobotId, gains: &Gains) -> Result<(), RelayError> {
        self.put_waiting(
            self.keys.gains(robot),
            gains.to_json()?,
            Priority::Data,
            None,
        )
        .await
    }

    /// A put that waits out congestion, on the blocking pool (see the module docs).
    async fn put_waiting(
        &self,
        key: String,
        payload: Vec<u8>,
        priority: Priority,
        attachment: Option<Vec<u8>>,
    ) -> Result<(), RelayError> {
        let session = self.session.clone();
        tokio::task::spawn_blocking(move || {
            session
                .put(key, payload)
                .express(true)
                .priority(priority)
                .congestion_control(CongestionControl::Block)
                .attachment(attachment)
                .wait()
        })
        .await
        .map_err(|e| RelayError::Zenoh(format!("the put's thread failed: {e}")))?
        .map_err(zerr)
    }

    /// [`Self::info`], shared: callers that ask while a query for the robot is under way, or
    /// within [`INFO_SHARED_FOR`] of when it was asked, get its answer, so that a flood of
    /// `GET /info` neither floods the robot's link nor takes the blocking pool. An answer
    /// asked for before [`Self::info_stale`] serves nobody after it.
    pub async fn info_shared(&self, robot: &RobotId) -> Result<RobotInfo, RelayError> {
        let fresh = |infos: &SharedInfos| {
            let (asked, info) = infos.answers.get(robot)?;
            let stale = infos.stale_since.get(robot).is_some_and(|s| s >= asked);
            (!stale && asked.elapsed() < INFO_SHARED_FOR).then(|| info.clone())
        };
        let flight = {
            let mut infos = self.infos.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(info) = fresh(&infos) {
                return Ok(info);
            }
            infos.flights.entry(robot.clone()).or_default().clone()
        };
        let _turn = flight.lock().await;
        // A query that was under way while this caller waited may have answered it.
        if let Some(info) = fresh(&self.infos.lock().unwrap_or_else(|e| e.into_inner())) {
            return Ok(info);
        }
        let asked = std::time::Instant::now();
        let info = self.info(robot).await?;
        self.infos
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .answers
            .insert(robot.clone(), (asked, info.clone()));
        Ok(info)
    }

    /// The robot's description changed (new gains were put): shared answers asked for before
    /// now serve nobody.
    pub fn info_stale(&self, robot: &RobotId) {
        self.infos
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .stale_since
            .insert(robot.clone(), std::time::Instant::now());
    }

    /// Asks the robot to describe itself.
    pub async fn info(&self, robot: &RobotId) -> Result<RobotInfo, RelayError> {
        let no_info = |why: String| RelayError::NoInfo {
            robot: robot.clone(),
            why,
        };
        // The query goes out as a put would, waiting out congestion: on the blocking pool.
        let (session, key) = (self.session.clone(), self.keys.info(robot));
        let replies =
            tokio::task::spawn_blocking(move || session.get(key).timeout(INFO_TIMEOUT).wait())
                .await
                .map_err(|e| RelayError::Zenoh(format!("the query's thread failed: {e}")))?
                .map_err(zerr)?;
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| no_info(format!("no reply within {INFO_TIMEOUT:?}")))?;
        let sample = reply.result().map_err(|e| {
            // Zenoh's reply errors carry a text ("Timeout"): said in words, not as bytes.
            let said = e.payload().try_to_string().map_or_else(
                |_| format!("{} bytes that are not text", e.payload().len()),
                |text| text.into_owned(),
            );
            no_info(format!("the query was answered with an error: {said}"))
        })?;
        let info = RobotInfo::from_json(&sample.payload().to_bytes())
            .map_err(|e| no_info(e.to_string()))?;
        if &info.robot != robot {
            return Err(no_info(format!("the answer names {}", info.robot)));
        }
        Ok(info)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread")]
    async fn an_error_reply_is_said_in_words() {
        // One in-process session, listening nowhere: the queryable answers its own query.
        let settings = bus::ZenohSettings::default();
        let session = bus::open(&settings).await.expect("session");
        let keys = KeySpace::new("msmr-relay-test").expect("prefix");
        let robot = RobotId::new("r1").expect("id");
        let _queryable = session
            .declare_queryable(keys.info(&robot))
            .callback(|query| {
                let _ = query.reply_err("Timeout").wait();
            })
            .await
            .expect("queryable");
        let intake = crate::recorder::Intake::default();
        let tap = intake.tap(&crate::recorder::Sessions::default());
        let relay = Relay::new(session.clone(), keys, tap);
        let error = relay
            .info(&robot)
            .await
            .expect_err("an error reply")
            .to_string();
        assert!(
            error.contains("answered with an error: Timeout") && !error.contains("ZBuf"),
            "{error}"
        );
        assert!(error.contains("does not drive it"), "{error}");
        session.close().await.expect("close");
    }
}
