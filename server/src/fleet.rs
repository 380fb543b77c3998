//! The fleet registry: which robots are online (Zenoh liveliness), each one's latest state and
//! self-description, and whether the server latched its e-stop.

use crate::fanout::{Fanout, Frame};
use crate::relay::Relay;
use proto::keys::{KeySpace, Topic};
use proto::{Message, Mode, RobotId, RobotInfo, RobotState};
use std::collections::BTreeMap;
use std::sync::{Arc, RwLock};
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::sample::{Sample, SampleKind};

/// What the server knows about one robot.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RobotEntry {
    /// Whether its liveliness token is present.
    pub online: bool,
    /// The newest state received, if any.
    pub state: Option<RobotState>,
    /// The robot's answer to its `info` query, once it has answered.
    pub info: Option<Arc<RobotInfo>>,
    /// Whether an e-stop was engaged through this server and not yet released.
    pub estop_latched: bool,
}

impl RobotEntry {
    /// The mode of the newest state, if any.
    pub fn mode(&self) -> Option<Mode> {
        self.state.as_ref().map(|s| s.mode)
    }

    /// Whether the robot is stopped by an e-stop: latched here, or reported by the robot.
    pub fn estopped(&self) -> bool {
        self.estop_latched || self.mode() == Some(Mode::Estop)
    }
}

/// See [`Fleet::command_view`].
#[derive(Debug, Clone)]
pub struct CommandView {
    /// Whether its liveliness token is present.
    pub online: bool,
    /// See [`RobotEntry::estopped`].
    pub estopped: bool,
    /// Its description, once it has answered.
    pub info: Option<Arc<RobotInfo>>,
}

/// Every robot seen since start-up, shared between the Zenoh task and the HTTP handlers.
///
/// The lock is a `std` one: it is only taken for a map update or a copy, never across an
/// `.await`.
#[derive(Debug, Clone, Default)]
pub struct Fleet {
    robots: Arc<RwLock<BTreeMap<RobotId, RobotEntry>>>,
}

impl Fleet {
    /// Every robot, ordered by id.
    pub fn list(&self) -> Vec<(RobotId, RobotEntry)> {
        self.read(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
    }

    /// One robot, if it has been seen.
    pub fn get(&self, robot: &str) -> Option<RobotEntry> {
        let robot = RobotId::new(robot).ok()?;
        self.read(|m| m.get(&robot).cloned())
    }

    /// Whether the robot has been seen.
    pub fn contains(&self, robot: &RobotId) -> bool {
        self.read(|m| m.contains_key(robot))
    }

    /// What commanding a robot needs to know, without copying its state: whether it is
    /// online, whether it is e-stopped, and its description. `None` for a robot never seen.
    pub fn command_view(&self, robot: &RobotId) -> Option<CommandView> {
        self.read(|m| {
            m.get(robot).map(|e| CommandView {
                online: e.online,
                estopped: e.estopped(),
                info: e.info.clone(),
            })
        })
    }

    /// Marks a robot online or offline.
    pub fn set_online(&self, robot: RobotId, online: bool) {
        self.write(|m| m.entry(robot).or_default().online = online);
    }

    /// Stores a robot's self-description.
    pub fn set_info(&self, info: RobotInfo) {
        let robot = info.robot.clone();
        self.write(|m| m.entry(robot).or_default().info = Some(Arc::new(info)));
    }

    /// Records that this server engaged (`true`) or released the robot's e-stop.
    pub fn set_estop_latched(&self, robot: RobotId, latched: bool) {
        self.write(|m| m.entry(robot).or_default().estop_latched = latched);
    }

    /// Stores a robot's newest state.
    pub fn set_state(&self, state: RobotState) {
        let robot = state.robot.clone();
        self.write(|m| m.entry(robot).or_default().state = Some(state));
    }

    fn read<T>(&self, f: impl FnOnce(&BTreeMap<RobotId, RobotEntry>) -> T) -> T {
        // A poisoned lock only means a writer panicked mid-update of plain data; keep serving.
        let guard = self.robots.read().unwrap_or_else(|e| e.into_inner());
        f(&guard)
    }

    fn write(&self, f: impl FnOnce(&mut BTreeMap<RobotId, RobotEntry>)) {
        let mut guard = self.robots.write().unwrap_or_else(|e| e.into_inner());
        f(&mut guard);
    }

    /// Applies one liveliness sample: a put is a robot coming online, a delete one leaving.
    /// Returns the robot.
    pub fn on_alive(&self, keys: &KeySpace, sample: &Sample) -> Result<RobotId, FleetError> {
        let (robot, topic) = keys
            .parse(sample.key_expr().as_str())
            .map_err(|e| FleetError::BadKey(e.to_string()))?;
        if topic != Topic::Alive {
            return Err(FleetError::BadKey(sample.key_expr().to_string()));
        }
        self.set_online(robot.clone(), sample.kind() == SampleKind::Put);
        Ok(robot)
    }

    /// Applies one state sample; the state must come from the robot its key names. Returns
    /// the robot and the state's JSON text, for the viewers.
    pub fn on_state(
        &self,
        keys: &KeySpace,
        sample: &Sample,
    ) -> Result<(RobotId, Frame), FleetError> {
        let (robot, _) = keys
            .parse(sample.key_expr().as_str())
            .map_err(|e| FleetError::BadKey(e.to_string()))?;
        let bytes = sample.payload().to_bytes();
        let state =
            RobotState::from_json(&bytes).map_err(|e| FleetError::BadState(e.to_string()))?;
        if state.robot != robot {
            return Err(FleetError::BadState(format!(
                "key names {robot} but the state is {}",
                state.robot
            )));
        }
        self.set_state(state);
        // Valid JSON is valid UTF-8; the check is for the type system.
        let text =
            Frame::try_from(bytes.into_owned()).map_err(|e| FleetError::BadState(e.to_string()))?;
        Ok((robot, text))
    }
}

/// A failure of the fleet task.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// Zenoh refused a declaration.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A sample on a key outside the key space.
    #[error("unexpected key: {0}")]
    BadKey(String),
    /// A state that does not decode or validate.
    #[error("bad state: {0}")]
    BadState(String),
}

/// Follows liveliness and state on the relay's session into `fleet` until `shutdown` fires,
/// offers each state to the viewers on `fanout`, and asks each robot that comes online for its
/// `info`. Bad samples are reported on stderr and change nothing.
pub async fn track(
    relay: Relay,
    fleet: Fleet,
    fanout: Fanout,
    shutdown: CancellationToken,
) -> Result<(), FleetError> {
    let session: &Session = relay.session();
    let keys = relay.keys().clone();
    let zerr = |e: zenoh::Error| FleetError::Zenoh(e.to_string());
    // `history(true)`: tokens declared before this subscriber arrive as puts first.
    let alive = session
        .liveliness()
        .declare_subscriber(keys.all_alive())
        .history(true)
        .await
        .map_err(zerr)?;
    let states = session
        .declare_subscriber(keys.all_state())
        .await
        .map_err(zerr)?;
    // Info queries run beside the loop, so a silent robot delays nobody; they end with it.
    let mut queries = tokio::task::JoinSet::new();
    loop {
        tokio::select! {
            () = shutdown.cancelled() => break,
            sample = alive.recv_async() => {
                let Ok(sample) = sample else { break };
                match fleet.on_alive(&keys, &sample) {
                    Ok(robot) if sample.kind() == SampleKind::Put => {
                        let (relay, fleet) = (relay.clone(), fleet.clone());
                        queries.spawn(async move {
                            // This server's e-stop latch outlives the agent: a robot that
                            // restarted (or was stopped before it was ever seen) is stopped
                            // again as it comes online, until an operator releases it.
                            if fleet.get(robot.as_str()).is_some_and(|e| e.estop_latched)
                                && let Err(e) = relay.estop(&robot, true, "msmr-server (latched)").await
                            {
                                eprintln!("fleet: cannot re-assert the e-stop of {robot}: {e}");
                            }
                            match relay.info(&robot).await {
                                Ok(info) => fleet.set_info(info),
                                Err(e) => eprintln!("fleet: {e}"),
                            }
                        });
                    }
                    Ok(_) => {}
                    Err(e) => eprintln!("fleet: ignoring liveliness sample: {e}"),
                }
            }
            sample = states.recv_async() => {
                let Ok(sample) = sample else { break };
                match fleet.on_state(&keys, &sample) {
                    Ok((robot, frame)) => fanout.publish(&robot, frame),
                    Err(e) => eprintln!("fleet: ignoring state sample: {e}"),
                }
            }
            Some(_) = queries.join_next(), if !queries.is_empty() => {}
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn online_and_state_are_kept_per_robot() {
        let fleet = Fleet::default();
        let a = RobotId::new("a").expect("id");
        fleet.set_online(a.clone(), true);
        assert_eq!(fleet.get("a").map(|e| e.online), Some(true));
        assert_eq!(fleet.get("a").and_then(|e| e.mode()), None);
        fleet.set_online(a, false);
        assert_eq!(fleet.get("a").map(|e| e.online), Some(false));
        assert!(fleet.get("b").is_none());
        assert!(fleet.get("Not An Id").is_none());
    }
}
