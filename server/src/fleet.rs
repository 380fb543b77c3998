//! The fleet registry: which robots are online (Zenoh liveliness), each one's latest state and
//! self-description, and the server's e-stop latch of each (who engaged it, and an epoch that
//! every engagement advances, so that a teleop socket armed before it knows it is disarmed).
//!
//! Robots never seen online (an e-stop sent to an id nobody answers to) are kept, latched, so
//! the latch holds when the robot does come online; but at most [`MAX_GHOSTS`] of them, each
//! for [`GHOST_TTL`], so that a client e-stopping random ids cannot grow the list forever.

use crate::fanout::{Fanout, Frame};
use crate::relay::Relay;
use bus::inbox::drop_oldest;
use proto::keys::{KeySpace, Topic};
use proto::{Message, Mode, RobotId, RobotInfo, RobotState};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::sample::{Sample, SampleKind};

/// Robots never seen online that are kept at most (released ones go first, then the oldest).
pub const MAX_GHOSTS: usize = 256;
/// How long a robot never seen online is kept once its e-stop is released (a latched one is
/// kept until its release).
pub const GHOST_TTL: Duration = Duration::from_secs(600);
/// How often at most the server re-asserts its latch on a robot that reports another mode.
const REASSERT_PERIOD: Duration = Duration::from_millis(200);
/// States a slow fleet task may fall behind by before the oldest are dropped.
const STATE_INBOX: usize = 4096;
/// Liveliness changes queued for the fleet task.
const ALIVE_INBOX: usize = 4096;
/// E-stop requests seen on the wire that may wait for the tracker.
const ESTOP_INBOX: usize = 1024;
/// E-stop notices a slow listener may fall behind by.
const NOTICE_QUEUE: usize = 256;

/// The server's e-stop latch of a robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Latch {
    /// Who engaged it: a token name (`operator-1`). (An e-stop only the robot reported is
    /// no latch: see `RobotEntry::reported_estop`.)
    pub by: Arc<str>,
}

/// What the server knows about one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotEntry {
    /// Whether its liveliness token is present.
    pub online: bool,
    /// Whether it has ever been online (else it is a ghost: only an e-stop named it).
    pub seen_online: bool,
    /// The newest state received, if any.
    pub state: Option<RobotState>,
    /// The robot's answer to its `info` query, once it has answered.
    pub info: Option<Arc<RobotInfo>>,
    /// The e-stop engaged through this server and not yet released.
    pub latch: Option<Latch>,
    /// Advances with every e-stop engagement (through the server, or reported by the robot).
    pub estop_epoch: u64,
    /// When the entry was made.
    pub created: Instant,
    /// When the latch was last re-asserted on the robot.
    reasserted: Option<Instant>,
    /// An e-stop the robot reported itself (engaged around this server) and has not reported
    /// released since: the agent instance that reported it. If another instance (its agent
    /// restarted) reports another mode first, the server e-stops the robot again.
    reported_estop: Option<Vec<u8>>,
    /// The agent instances heard publishing its states, and when each was last heard.
    instances: Vec<(Vec<u8>, Instant)>,
    /// When an engage put around this server was last heard: the state that reports it is the
    /// same e-stop, not another (the epoch advances once for the two).
    estop_put_at: Option<Instant>,
    /// When a release through this server last cleared the robot's e-stop.
    released_at: Option<Instant>,
}

impl Default for RobotEntry {
    fn default() -> Self {
        Self {
            online: false,
            seen_online: false,
            state: None,
            info: None,
            latch: None,
            estop_epoch: 0,
            created: Instant::now(),
            reasserted: None,
            reported_estop: None,
            instances: Vec::new(),
            estop_put_at: None,
            released_at: None,
        }
    }
}

impl RobotEntry {
    /// The mode of the newest state, if any.
    pub fn mode(&self) -> Option<Mode> {
        self.state.as_ref().map(|s| s.mode)
    }

    /// Whether the server latched an e-stop on it.
    pub fn estop_latched(&self) -> bool {
        self.latch.is_some()
    }

    /// Whether the robot is stopped by an e-stop: latched here, or reported by the robot (and,
    /// if its agent restarted since, not released).
    pub fn estopped(&self) -> bool {
        self.estop_held() || self.mode() == Some(Mode::Estop)
    }

    /// Whether an e-stop is to be held on the robot whatever it reports: latched here, or
    /// reported by the robot and not released before its agent restarted.
    pub fn estop_held(&self) -> bool {
        self.latch.is_some() || self.reported_estop.is_some()
    }

    /// Agents heard publishing this robot's states within [`DUPLICATE_WINDOW`] (0 if its
    /// agent attaches no instance id): more than one means two agents claim its id.
    pub fn publishers(&self) -> usize {
        self.publishers_at(Instant::now())
    }

    /// [`Self::publishers`] at `now`: the agents heard in the window before it (one that has
    /// gone quiet counts no more, even while no other state comes to prune it).
    fn publishers_at(&self, now: Instant) -> usize {
        self.instances
            .iter()
            .filter(|(_, at)| now.duration_since(*at) < DUPLICATE_WINDOW)
            .count()
    }

    /// Notes a state from agent `instance` at `now`; whether that makes the robot claimed by
    /// more than one agent where it was not before.
    fn heard(&mut self, instance: Option<&[u8]>, now: Instant) -> bool {
        let before = self.instances.len();
        self.instances
            .retain(|(_, at)| now.duration_since(*at) < DUPLICATE_WINDOW);
        let Some(instance) = instance.filter(|i| i.len() <= proto::keys::INSTANCE_ID_MAX_BYTES)
        else {
            return false;
        };
        match self.instances.iter_mut().find(|(i, _)| i == instance) {
            Some((_, at)) => *at = now,
            None => self.instances.push((instance.to_vec(), now)),
        }
        self.instances.len() > 1 && (before <= 1 || self.instances.len() > before)
    }
}

/// How recently an agent must have published a robot's states to count as one of its
/// publishers (a restarted agent's old instance is forgotten after this).
pub const DUPLICATE_WINDOW: std::time::Duration = std::time::Duration::from_secs(2);

/// A robot's state entering its e-stop this soon after an engage put on its key is heard is
/// that e-stop reported (a robot reports its state at some tens of hertz).
const PUT_REPORTED_WITHIN: std::time::Duration = std::time::Duration::from_secs(1);

/// After a release through this server, how long the e-stop states of a robot that two agents
/// claim are taken as from before it.
const RELEASE_SETTLE: std::time::Duration = std::time::Duration::from_millis(500);

/// See [`Fleet::command_view`].
#[derive(Debug, Clone)]
pub struct CommandView {
    /// Whether its liveliness token is present.
    pub online: bool,
    /// See [`RobotEntry::estopped`].
    pub estopped: bool,
    /// See [`RobotEntry::estop_epoch`].
    pub estop_epoch: u64,
    /// Its description, once it has answered.
    pub info: Option<Arc<RobotInfo>>,
    /// See [`RobotEntry::publishers`].
    pub publishers: usize,
}

/// An e-stop engagement, announced to whoever drives the robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EstopNotice {
    /// The robot.
    pub robot: RobotId,
    /// Its epoch after the engagement.
    pub epoch: u64,
    /// Who engaged it.
    pub by: Arc<str>,
}

/// Every robot seen since start-up, shared between the Zenoh task and the HTTP handlers.
///
/// The lock is a `std` one: it is only taken for a map update or a copy, never across an
/// `.await`.
#[derive(Debug, Clone)]
pub struct Fleet {
    robots: Arc<RwLock<BTreeMap<RobotId, RobotEntry>>>,
    notices: broadcast::Sender<EstopNotice>,
    /// Orders the e-stop puts of a release and of a re-assertion (see [`Fleet::estop_gate`]).
    estop_gates: Arc<std::sync::Mutex<HashMap<RobotId, Arc<tokio::sync::Mutex<()>>>>>,
    /// Woken whenever a robot reports that it has left its e-stop (rare: no cost per state).
    estop_left: Arc<tokio::sync::Notify>,
}

impl Default for Fleet {
    fn default() -> Self {
        Self {
            robots: Arc::default(),
            notices: broadcast::channel(NOTICE_QUEUE).0,
            estop_gates: Arc::default(),
            estop_left: Arc::default(),
        }
    }
}

impl Fleet {
    /// Every robot, ordered by id (ghosts past their time are forgotten first).
    pub fn list(&self) -> Vec<(RobotId, RobotEntry)> {
        self.write(|m| prune_ghosts(m, Instant::now()));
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
                estop_epoch: e.estop_epoch,
                info: e.info.clone(),
                publishers: e.publishers(),
            })
        })
    }

    /// E-stop engagements from now on.
    pub fn estop_notices(&self) -> broadcast::Receiver<EstopNotice> {
        self.notices.subscribe()
    }

    /// Marks a robot online or offline.
    pub fn set_online(&self, robot: RobotId, online: bool) {
        self.write(|m| {
            let entry = m.entry(robot).or_default();
            entry.online = online;
            entry.seen_online |= online;
            if !online {
                // No agent holds its token: none is publishing, and an agent that restarts is
                // not a second claimant of the id.
                entry.instances.clear();
            }
        });
    }

    /// Stores a robot's self-description.
    pub fn set_info(&self, info: RobotInfo) {
        let robot = info.robot.clone();
        self.write(|m| m.entry(robot).or_default().info = Some(Arc::new(info)));
    }

    /// Latches the robot's e-stop for `by` (a robot never seen is listed, as a ghost) and
    /// announces it; returns the new epoch. A later engagement by someone else takes over the
    /// latch: the newest engager (or an admin) releases it.
    pub fn engage_estop(&self, robot: RobotId, by: Arc<str>) -> u64 {
        let epoch = self.write(|m| {
            let now = Instant::now();
            let entry = m.entry(robot.clone()).or_default();
            entry.latch = Some(Latch { by: by.clone() });
            entry.estop_epoch += 1;
            let epoch = entry.estop_epoch;
            prune_ghosts(m, now);
            epoch
        });
        // No listener is fine: nobody drives it now.
        let _ = self.notices.send(EstopNotice { robot, epoch, by });
        epoch
    }

    /// An engage put on the robot's `estop` key by someone other than this server (a pendant,
    /// another service): an e-stop, however short, even before (or without) the robot
    /// reporting it. Advances the epoch and announces it, also while this server holds the
    /// robot's latch (a release decided before it must not end it). A robot never seen
    /// changes nothing. Returns whether it was announced.
    pub fn estop_put_seen(&self, robot: &RobotId, by: &str) -> bool {
        let epoch = self.write(|m| {
            let entry = m.get_mut(robot)?;
            entry.estop_put_at = Some(Instant::now());
            entry.estop_epoch += 1;
            Some(entry.estop_epoch)
        });
        let Some(epoch) = epoch else {
            return false;
        };
        // No listener is fine: nobody drives it now.
        let _ = self.notices.send(EstopNotice {
            robot: robot.clone(),
            epoch,
            by: by.into(),
        });
        true
    }

    /// The robot's e-stop gate: a release (clear the latch, then put the release) and a
    /// re-assertion (check the latch, then put an engage) each hold it throughout, so a
    /// re-assertion decided before a release can never reach the robot after it and latch it
    /// again behind the operator's back.
    /// A gate nobody holds or waits for is dropped when another robot's is made, so that ids
    /// asked for once (a robot long gone, a release of an id never seen) are not kept.
    pub fn estop_gate(&self, robot: &RobotId) -> Arc<tokio::sync::Mutex<()>> {
        let mut gates = self.estop_gates.lock().unwrap_or_else(|e| e.into_inner());
        if !gates.contains_key(robot) {
            // Only this map holds it: no release or re-assertion has it now.
            gates.retain(|_, gate| Arc::strong_count(gate) > 1);
        }
        gates.entry(robot.clone()).or_default().clone()
    }

    /// [`Self::release_estop`] for a release decided at e-stop `epoch`: if the robot's epoch is
    /// another (an e-stop came since), nothing is cleared and `Err` says who engaged the newest
    /// and its epoch.
    pub fn release_estop_at(&self, robot: &RobotId, epoch: u64) -> Result<bool, (Arc<str>, u64)> {
        self.write(|m| {
            let Some(e) = m.get_mut(robot) else {
                return Ok(false);
            };
            if e.estop_epoch != epoch {
                let by = e
                    .latch
                    .as_ref()
                    .map_or_else(|| "robot".into(), |l| l.by.clone());
                return Err((by, e.estop_epoch));
            }
            e.reported_estop = None;
            e.released_at = Some(Instant::now());
            Ok(e.latch.take().is_some())
        })
    }

    /// Clears the server's latch, and any e-stop the robot reported that it holds; whether the
    /// server had a latch.
    pub fn release_estop(&self, robot: &RobotId) -> bool {
        self.write(|m| {
            m.get_mut(robot).is_some_and(|e| {
                e.reported_estop = None;
                e.released_at = Some(Instant::now());
                e.latch.take().is_some()
            })
        })
    }

    /// Waits until the robot is no longer e-stopped (neither latched here nor reporting it), at
    /// most `within`; whether it is out. A release answers after it, so that a command sent
    /// once the release has answered is not refused for a state that predates the release.
    pub async fn until_out_of_estop(&self, robot: &RobotId, within: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + within;
        loop {
            // Listening before looking: a state that comes between the two still wakes us.
            let left = self.estop_left.notified();
            tokio::pin!(left);
            left.as_mut().enable();
            if !self.command_view(robot).is_some_and(|v| v.estopped) {
                return true;
            }
            if tokio::time::timeout_at(deadline, left).await.is_err() {
                return false;
            }
        }
    }

    /// Stores a robot's newest state. A robot reporting an e-stop it was not in advances its
    /// epoch (and is announced) as if engaged here. Returns whether the e-stop should be
    /// re-asserted: the robot is latched here but reports another mode (it restarted, or a
    /// client bypassing the server released it), or it reported an e-stop itself and now
    /// another agent instance reports another mode with no release between (its agent
    /// restarted and forgot the e-stop).
    pub fn set_state(&self, state: RobotState) -> bool {
        self.set_state_from(state, None).0
    }

    /// [`Self::set_state`] for a state the agent `instance` published (its Zenoh attachment);
    /// also whether the robot has just become claimed by more than one agent.
    pub fn set_state_from(&self, state: RobotState, instance: Option<&[u8]>) -> (bool, bool) {
        let robot = state.robot.clone();
        let now = Instant::now();
        let (reassert, notice, duplicate, left_estop) = self.write(|m| {
            let entry = m.entry(robot.clone()).or_default();
            let duplicate = entry.heard(instance, now);
            let entered_estop = state.mode == Mode::Estop && entry.mode() != Some(Mode::Estop);
            let left_estop = state.mode != Mode::Estop && entry.mode() == Some(Mode::Estop);
            let mut notice = None;
            let mut restarted_unreleased = false;
            let instance = instance.filter(|i| i.len() <= proto::keys::INSTANCE_ID_MAX_BYTES);
            // Two agents claiming the robot (driving it is refused) each take a release at
            // their own time: a state of one from before it, just after a release, is no
            // e-stop of the robot's own (the other's next state would e-stop them both again).
            let stale_after_release = entry.publishers_at(now) > 1
                && entry
                    .released_at
                    .is_some_and(|at| now.duration_since(at) < RELEASE_SETTLE);
            if state.mode == Mode::Estop {
                if entry.latch.is_none()
                    && !stale_after_release
                    && let Some(instance) = instance
                {
                    entry.reported_estop = Some(instance.to_vec());
                }
            } else if let Some(reported_by) = &entry.reported_estop {
                match instance {
                    // Released on the robot, by whoever: that release stands.
                    Some(i) if i == reported_by.as_slice() => entry.reported_estop = None,
                    Some(_) => restarted_unreleased = true,
                    // A state without its agent's id cannot tell a restart from a release.
                    None => entry.reported_estop = None,
                }
            }
            // The state that reports an engage put seen just before is that e-stop, not a
            // newer one.
            let reports_put = entered_estop
                && entry
                    .estop_put_at
                    .take()
                    .is_some_and(|at| now.duration_since(at) < PUT_REPORTED_WITHIN);
            // The robot's own e-stop button pressed is a newer e-stop, even while latched here
            // or already reported (a release decided before it must not end it).
            let button_pressed =
                state.estop_input && !entry.state.as_ref().is_some_and(|s| s.estop_input);
            if (entered_estop && entry.latch.is_none() && !reports_put) || button_pressed {
                entry.estop_epoch += 1;
                notice = Some(EstopNotice {
                    robot: robot.clone(),
                    epoch: entry.estop_epoch,
                    by: "robot".into(),
                });
            }
            let reassert = (entry.latch.is_some() || restarted_unreleased)
                && state.mode != Mode::Estop
                && entry
                    .reasserted
                    .is_none_or(|at| now.duration_since(at) >= REASSERT_PERIOD);
            if reassert {
                entry.reasserted = Some(now);
            }
            entry.state = Some(state);
            (reassert, notice, duplicate, left_estop)
        });
        if let Some(notice) = notice {
            let _ = self.notices.send(notice);
        }
        if left_estop {
            self.estop_left.notify_waiters();
        }
        (reassert, duplicate)
    }

    fn read<T>(&self, f: impl FnOnce(&BTreeMap<RobotId, RobotEntry>) -> T) -> T {
        // A poisoned lock only means a writer panicked mid-update of plain data; keep serving.
        let guard = self.robots.read().unwrap_or_else(|e| e.into_inner());
        f(&guard)
    }

    fn write<T>(&self, f: impl FnOnce(&mut BTreeMap<RobotId, RobotEntry>) -> T) -> T {
        let mut guard = self.robots.write().unwrap_or_else(|e| e.into_inner());
        f(&mut guard)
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
    /// the robot, the state's JSON text for the viewers, whether the server's latch is to be
    /// re-asserted (see [`Fleet::set_state`]) and whether a second agent has just been heard
    /// claiming the robot (see [`RobotEntry::publishers`]).
    pub fn on_state(
        &self,
        keys: &KeySpace,
        sample: &Sample,
    ) -> Result<(RobotId, Frame, bool, bool), FleetError> {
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
        let instance = sample.attachment().map(|a| a.to_bytes());
        let (reassert, duplicate) = self.set_state_from(state, instance.as_deref());
        // Valid JSON is valid UTF-8; the check is for the type system.
        let text =
            Frame::try_from(bytes.into_owned()).map_err(|e| FleetError::BadState(e.to_string()))?;
        Ok((robot, text, reassert, duplicate))
    }
}

/// Forgets ghosts (robots never seen online) older than [`GHOST_TTL`] whose e-stop was
/// released, then, beyond [`MAX_GHOSTS`], released ones before latched ones, oldest first.
fn prune_ghosts(m: &mut BTreeMap<RobotId, RobotEntry>, now: Instant) {
    // A ghost's e-stop holds until it is released, however long the robot takes to come.
    m.retain(|_, e| {
        e.seen_online || e.latch.is_some() || now.duration_since(e.created) < GHOST_TTL
    });
    let ghosts = m.values().filter(|e| !e.seen_online).count();
    if ghosts > MAX_GHOSTS {
        // Released ones first, then the oldest.
        let mut by_age: Vec<(bool, Instant, RobotId)> = m
            .iter()
            .filter(|(_, e)| !e.seen_online)
            .map(|(id, e)| (e.latch.is_some(), e.created, id.clone()))
            .collect();
        by_age.sort();
        for (_, _, id) in by_age.into_iter().take(ghosts - MAX_GHOSTS) {
            m.remove(&id);
        }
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

/// An e-stop request seen on the wire: an engage is an e-stop ([`Fleet::estop_put_seen`]); a
/// release changes nothing here (the robot's states tell whether it left its e-stop).
fn on_estop_put(
    fleet: &Fleet,
    keys: &KeySpace,
    sample: &Sample,
    origin: &[u8],
) -> Result<(), FleetError> {
    // This server's own puts (engages, re-assertions, releases) are known already.
    if sample
        .attachment()
        .is_some_and(|a| a.to_bytes().as_ref() == origin)
    {
        return Ok(());
    }
    let (robot, topic) = keys
        .parse(sample.key_expr().as_str())
        .map_err(|e| FleetError::BadKey(e.to_string()))?;
    if topic != Topic::Estop {
        return Err(FleetError::BadKey(sample.key_expr().to_string()));
    }
    let request = proto::parse_json::<proto::EstopRequest>(
        &sample.payload().to_bytes(),
        proto::MAX_PAYLOAD_BYTES,
    )
    .map_err(|e| FleetError::BadState(format!("e-stop request: {e}")))?;
    if request.engage {
        let by = if request.source.is_empty() {
            "robot".to_owned()
        } else {
            request.source.chars().take(64).collect()
        };
        fleet.estop_put_seen(&robot, &by);
    }
    Ok(())
}

/// Follows liveliness and state on the relay's session into `fleet` until `shutdown` fires,
/// offers each state to the viewers on `fanout`, and asks each robot that comes online for its
/// `info`. Bad samples are reported on stderr and change nothing.
pub async fn track(
    relay: Relay,
    fleet: Fleet,
    fanout: Fanout,
    events: broadcast::Sender<proto::Event>,
    shutdown: CancellationToken,
) -> Result<(), FleetError> {
    let session: &Session = relay.session();
    let keys = relay.keys().clone();
    let zerr = |e: zenoh::Error| FleetError::Zenoh(e.to_string());
    // `history(true)`: tokens declared before this subscriber arrive as puts first.
    let mut alive = session
        .liveliness()
        .declare_subscriber(keys.all_alive())
        .history(true)
        .with(drop_oldest(ALIVE_INBOX))
        .await
        .map_err(zerr)?;
    let mut states = session
        .declare_subscriber(keys.all_state())
        .with(drop_oldest(STATE_INBOX))
        .await
        .map_err(zerr)?;
    // E-stops put around the server: known at once, however short (a robot reports its state
    // at some tens of hertz; a tap on a pendant can be over between two states).
    let mut estops = session
        .declare_subscriber(keys.all_estop())
        .with(drop_oldest(ESTOP_INBOX))
        .await
        .map_err(zerr)?;
    // Info queries run beside the loop, so a silent robot delays nobody; they end with it.
    let mut queries = tokio::task::JoinSet::new();
    loop {
        tokio::select! {
            () = shutdown.cancelled() => break,
            sample = alive.recv() => {
                let Some(sample) = sample else { break };
                match fleet.on_alive(&keys, &sample) {
                    Ok(robot) if sample.kind() == SampleKind::Put => {
                        let (relay, fleet) = (relay.clone(), fleet.clone());
                        queries.spawn(async move {
                            // This server's e-stop latch outlives the agent: a robot that
                            // restarted (or was stopped before it was ever seen) is stopped
                            // again as it comes online, until an operator releases it.
                            // Under the gate, as every re-assertion: a release that got in
                            // first stands.
                            let gate = fleet.estop_gate(&robot);
                            let held = gate.lock().await;
                            if fleet.get(robot.as_str()).is_some_and(|e| e.estop_latched())
                                && let Err(e) = relay.estop(&robot, true, "msmr-server (latched)").await
                            {
                                tracing::error!(robot = %robot, "fleet: cannot re-assert the e-stop of {robot}: {e}");
                            }
                            drop(held);
                            match relay.info(&robot).await {
                                Ok(info) => fleet.set_info(info),
                                Err(e) => tracing::warn!("fleet: {e}"),
                            }
                        });
                    }
                    Ok(_) => {}
                    Err(e) => tracing::warn!("fleet: ignoring liveliness sample: {e}"),
                }
            }
            sample = states.recv() => {
                let Some(sample) = sample else { break };
                match fleet.on_state(&keys, &sample) {
                    Ok((robot, frame, reassert, duplicate)) => {
                        fanout.publish(&robot, frame);
                        if duplicate {
                            let detail = format!(
                                "two agents publish states as `{robot}`: their states are mixed \
                                 and each command reaches both, so the server refuses to drive \
                                 it (e-stops still reach both). Stop one of them, or start it \
                                 with another --id"
                            );
                            tracing::warn!("fleet: {detail}");
                            let event = proto::Event::new(
                                robot.clone(),
                                crate::command::now_ns(),
                                proto::EventKind::Fault,
                                detail,
                            );
                            // No listener is fine: nothing records right now.
                            let _ = events.send(event);
                        }
                        if reassert {
                            // Latched here but the robot says otherwise: it restarted, or a
                            // client went around the server; or its own e-stop was lost in a
                            // restart. Stop it again.
                            let (relay, fleet) = (relay.clone(), fleet.clone());
                            queries.spawn(async move {
                                let gate = fleet.estop_gate(&robot);
                                let _held = gate.lock().await;
                                // Released meanwhile: the operator's release stands.
                                let Some(entry) = fleet.get(robot.as_str()).filter(|e| e.estop_held()) else {
                                    return;
                                };
                                let source = if entry.estop_latched() {
                                    "msmr-server (latched)"
                                } else {
                                    "msmr-server (the robot's own e-stop, not released before its agent restarted)"
                                };
                                if let Err(e) = relay.estop(&robot, true, source).await {
                                    tracing::error!(robot = %robot, "fleet: cannot re-assert the e-stop of {robot}: {e}");
                                }
                            });
                        }
                    }
                    Err(e) => tracing::warn!("fleet: ignoring state sample: {e}"),
                }
            }
            sample = estops.recv() => {
                let Some(sample) = sample else { break };
                if let Err(e) = on_estop_put(&fleet, &keys, &sample, relay.origin()) {
                    tracing::warn!("fleet: ignoring e-stop sample: {e}");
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
    fn e_stop_gates_are_kept_while_held_and_forgotten_once_free() {
        let fleet = Fleet::default();
        let held_id = RobotId::new("held").expect("id");
        let held = fleet.estop_gate(&held_id);
        for k in 0..1000 {
            drop(fleet.estop_gate(&RobotId::new(&format!("gone-{k}")).expect("id")));
        }
        let gates = || fleet.estop_gates.lock().expect("gates").len();
        // The held one, and the last one asked for.
        assert_eq!(gates(), 2);
        assert!(Arc::ptr_eq(&held, &fleet.estop_gate(&held_id)));
        drop(held);
        drop(fleet.estop_gate(&RobotId::new("next").expect("id")));
        assert_eq!(gates(), 1);
    }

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

    #[test]
    fn a_second_agent_claiming_a_robot_is_noticed_once_and_forgotten_when_silent() {
        let fleet = Fleet::default();
        let (a, b) = (b"agent-a".as_slice(), b"agent-b".as_slice());
        let s = || state("r", Mode::Idle);
        assert_eq!(fleet.set_state_from(s(), Some(a)), (false, false));
        assert_eq!(fleet.set_state_from(s(), Some(a)), (false, false));
        // The second agent: noticed once, not on each of its states.
        assert_eq!(fleet.set_state_from(s(), Some(b)), (false, true));
        assert_eq!(fleet.set_state_from(s(), Some(a)), (false, false));
        assert_eq!(fleet.set_state_from(s(), Some(b)), (false, false));
        let r = RobotId::new("r").expect("id");
        assert_eq!(fleet.command_view(&r).map(|v| v.publishers), Some(2));
        // An agent that attaches nothing, or an oversized attachment, counts as no one.
        let huge = vec![7u8; proto::keys::INSTANCE_ID_MAX_BYTES + 1];
        assert_eq!(fleet.set_state_from(s(), Some(&huge)), (false, false));
        assert_eq!(fleet.set_state_from(s(), None), (false, false));
        // Once one has been silent for the window, it is forgotten.
        fleet.write(|m| {
            let entry = m.get_mut(&r).expect("entry");
            for (_, at) in &mut entry.instances {
                *at -= DUPLICATE_WINDOW;
            }
        });
        assert_eq!(fleet.set_state_from(s(), Some(a)), (false, false));
        assert_eq!(fleet.get("r").map(|e| e.publishers()), Some(1));
    }

    fn state(robot: &str, mode: Mode) -> RobotState {
        RobotState {
            robot: RobotId::new(robot).expect("id"),
            seq: 1,
            stamp_ns: 1,
            mode,
            modules: Vec::new(),
            joints: Vec::new(),
            cmd: proto::state::CmdInForce { v: 0.0, omega: 0.0 },
            last_cmd: None,
            estop_input: false,
        }
    }

    #[test]
    fn robots_never_seen_online_are_capped_oldest_first() {
        let fleet = Fleet::default();
        let online = RobotId::new("real").expect("id");
        fleet.set_online(online.clone(), true);
        fleet.set_online(online, false);
        for n in 0..MAX_GHOSTS + 10 {
            fleet.engage_estop(
                RobotId::new(&format!("ghost-{n}")).expect("id"),
                "op".into(),
            );
        }
        let list = fleet.list();
        assert_eq!(
            list.len(),
            MAX_GHOSTS + 1,
            "the ghosts are capped, the real robot kept"
        );
        assert!(fleet.get("real").is_some());
        assert!(
            fleet.get("ghost-0").is_none(),
            "the oldest ghost went first"
        );
        assert!(fleet.get(&format!("ghost-{}", MAX_GHOSTS + 9)).is_some());
    }

    #[test]
    fn an_engage_put_around_the_server_is_an_e_stop_even_while_latched_here() {
        let fleet = Fleet::default();
        let r = RobotId::new("r").expect("id");
        let mut notices = fleet.estop_notices();
        // A robot never seen: nothing to disarm, nothing kept.
        assert!(!fleet.estop_put_seen(&r, "pendant"));
        assert!(fleet.get("r").is_none());
        fleet.set_online(r.clone(), true);
        assert!(fleet.estop_put_seen(&r, "pendant"));
        assert_eq!(fleet.get("r").map(|e| e.estop_epoch), Some(1));
        let notice = notices.try_recv().expect("announced");
        assert_eq!((notice.epoch, &*notice.by), (1, "pendant"));
        // Latched here, then a pendant's engage: a newer e-stop (a release decided before it
        // must not end it). (This server's own puts never get here: `on_estop_put` knows them
        // by their attachment.)
        fleet.engage_estop(r.clone(), "op".into());
        let _ = notices.try_recv();
        assert!(fleet.estop_put_seen(&r, "pendant"));
        assert_eq!(fleet.get("r").map(|e| e.estop_epoch), Some(3));
        assert_eq!(notices.try_recv().map(|n| n.epoch).ok(), Some(3));
        assert_eq!(fleet.release_estop_at(&r, 2).map_err(|(_, n)| n), Err(3));
    }

    #[test]
    fn two_claimants_taking_a_release_one_after_the_other_are_not_e_stopped_again() {
        let fleet = Fleet::default();
        let r = RobotId::new("r").expect("id");
        fleet.set_online(r.clone(), true);
        let epoch = fleet.engage_estop(r.clone(), "operator-1".into());
        fleet.set_state_from(state("r", Mode::Estop), Some(b"agent-a"));
        fleet.set_state_from(state("r", Mode::Estop), Some(b"agent-b"));
        assert_eq!(fleet.release_estop_at(&r, epoch), Ok(true));
        // b's state from before the release comes after it, then a's out of its e-stop.
        fleet.set_state_from(state("r", Mode::Estop), Some(b"agent-b"));
        let (reassert, _) = fleet.set_state_from(state("r", Mode::Idle), Some(b"agent-a"));
        assert!(
            !reassert,
            "e-stopped again after a release that reached both"
        );
        fleet.set_state_from(state("r", Mode::Idle), Some(b"agent-b"));
        assert!(fleet.get("r").is_some_and(|e| !e.estopped()));
    }

    #[test]
    fn the_robots_own_button_pressed_while_latched_is_a_newer_e_stop() {
        let fleet = Fleet::default();
        let r = RobotId::new("r").expect("id");
        fleet.set_online(r.clone(), true);
        let latched = fleet.engage_estop(r.clone(), "operator-1".into());
        fleet.set_state(state("r", Mode::Estop));
        assert_eq!(fleet.get("r").map(|e| e.estop_epoch), Some(latched));
        let pressed = RobotState {
            estop_input: true,
            ..state("r", Mode::Estop)
        };
        fleet.set_state(pressed.clone());
        fleet.set_state(pressed);
        assert_eq!(
            fleet.get("r").map(|e| e.estop_epoch),
            Some(latched + 1),
            "once per press"
        );
        // Twisted out: still the newer e-stop, and a release decided before it is refused.
        fleet.set_state(state("r", Mode::Estop));
        assert_eq!(
            fleet.release_estop_at(&r, latched).map_err(|(_, n)| n),
            Err(latched + 1)
        );
    }

    #[test]
    fn a_pendant_e_stop_and_the_state_that_reports_it_are_one_e_stop() {
        let fleet = Fleet::default();
        let r = RobotId::new("r").expect("id");
        fleet.set_online(r.clone(), true);
        fleet.set_state(state("r", Mode::Teleop));
        assert!(fleet.estop_put_seen(&r, "pendant"));
        fleet.set_state(state("r", Mode::Estop));
        assert_eq!(fleet.get("r").map(|e| e.estop_epoch), Some(1));
        // The robot released around the server, then e-stopped by its own button: a new one.
        fleet.set_state(state("r", Mode::Idle));
        fleet.set_state(state("r", Mode::Estop));
        assert_eq!(fleet.get("r").map(|e| e.estop_epoch), Some(2));
    }

    #[test]
    fn a_ghost_e_stop_holds_past_the_ghost_time_until_released() {
        let fleet = Fleet::default();
        let (held, released) = (
            RobotId::new("held").expect("id"),
            RobotId::new("gone").expect("id"),
        );
        fleet.engage_estop(held.clone(), "op".into());
        fleet.engage_estop(released.clone(), "op".into());
        assert!(fleet.release_estop(&released));
        let later = Instant::now() + GHOST_TTL + Duration::from_secs(1);
        fleet.write(|m| prune_ghosts(m, later));
        assert!(
            fleet.get("held").and_then(|e| e.latch).is_some(),
            "the latch of a robot never seen was forgotten"
        );
        assert!(fleet.get("gone").is_none(), "a released ghost is kept");
        // Over the cap, a released ghost goes before any latched one.
        fleet.engage_estop(released.clone(), "op".into());
        assert!(fleet.release_estop(&released));
        for n in 0..MAX_GHOSTS - 1 {
            fleet.engage_estop(
                RobotId::new(&format!("ghost-{n}")).expect("id"),
                "op".into(),
            );
        }
        assert!(fleet.get("gone").is_none());
        assert!(fleet.get("held").is_some());
    }

    #[test]
    fn a_latched_robot_reporting_another_mode_is_to_be_stopped_again() {
        let fleet = Fleet::default();
        let a = RobotId::new("a").expect("id");
        fleet.set_online(a.clone(), true);
        assert!(!fleet.set_state(state("a", Mode::Teleop)));
        let mut notices = fleet.estop_notices();
        assert_eq!(fleet.engage_estop(a.clone(), "operator-1".into()), 1);
        assert_eq!(notices.try_recv().map(|n| n.epoch), Ok(1));
        // Still teleop (the e-stop is on its way): re-assert, but not on every state.
        assert!(fleet.set_state(state("a", Mode::Teleop)));
        assert!(!fleet.set_state(state("a", Mode::Teleop)));
        assert!(!fleet.set_state(state("a", Mode::Estop)));
        assert!(fleet.release_estop(&a));
        assert!(!fleet.set_state(state("a", Mode::Idle)));
        // An e-stop the robot reports itself advances the epoch too.
        fleet.set_state(state("a", Mode::Estop));
        assert_eq!(fleet.get("a").map(|e| e.estop_epoch), Some(2));
        assert_eq!(
            notices.try_recv().map(|n| n.by.to_string()),
            Ok("robot".into())
        );
    }

    #[test]
    fn a_robots_own_estop_outlives_its_agent_until_released() {
        let fleet = Fleet::default();
        let a = RobotId::new("a").expect("id");
        fleet.set_online(a.clone(), true);
        let (first, second, third) = (b"agent-1".as_slice(), b"agent-2".as_slice(), b"agent-3");
        let reassert = |mode, instance| fleet.set_state_from(state("a", mode), instance).0;
        let estopped = || fleet.get("a").is_some_and(|e| e.estopped());
        // Engaged around the server: the robot reports it, nothing to re-assert.
        assert!(!reassert(Mode::Teleop, Some(first)));
        assert!(!reassert(Mode::Estop, Some(first)));
        assert!(estopped());
        assert!(fleet.get("a").is_some_and(|e| !e.estop_latched()));
        // Its agent restarts and comes up idle, the e-stop forgotten: stop it again, and
        // refuse commands meanwhile.
        assert!(reassert(Mode::Idle, Some(second)));
        assert!(estopped());
        // The new agent took the e-stop; released on the robot itself, the release stands.
        assert!(!reassert(Mode::Estop, Some(second)));
        assert!(!reassert(Mode::Idle, Some(second)));
        assert!(!estopped());
        // Released through the server before a restart: nothing held either.
        reassert(Mode::Estop, Some(second));
        assert!(!fleet.release_estop(&a), "no latch of the server's");
        assert!(!reassert(Mode::Idle, Some(third)));
        assert!(!estopped());
        // A robot whose states carry no agent id cannot tell a restart from a release.
        reassert(Mode::Estop, None);
        assert!(!reassert(Mode::Idle, Some(third)));
    }

    #[test]
    fn a_release_decided_before_a_newer_estop_leaves_it_latched() {
        let fleet = Fleet::default();
        let a = RobotId::new("a").expect("id");
        fleet.set_online(a.clone(), true);
        let first = fleet.engage_estop(a.clone(), "operator-1".into());
        // operator-1's release is decided at `first`; operator-2 engages before it lands.
        fleet.engage_estop(a.clone(), "operator-2".into());
        assert_eq!(
            fleet
                .release_estop_at(&a, first)
                .map_err(|(by, newest)| (by.to_string(), newest)),
            Err(("operator-2".to_owned(), first + 1))
        );
        assert!(fleet.get("a").is_some_and(|e| e.estop_latched()));
        // Decided at the newest epoch, it releases.
        let now = fleet.get("a").map_or(0, |e| e.estop_epoch);
        assert_eq!(fleet.release_estop_at(&a, now), Ok(true));
        assert!(fleet.get("a").is_some_and(|e| !e.estop_latched()));
    }

    #[test]
    fn an_agent_that_restarts_is_not_a_second_claimant() {
        let fleet = Fleet::default();
        let a = RobotId::new("a").expect("id");
        fleet.set_online(a.clone(), true);
        fleet.set_state_from(state("a", Mode::Idle), Some(b"agent-1"));
        // Another agent while the first still publishes: two claimants.
        assert!(
            fleet
                .set_state_from(state("a", Mode::Idle), Some(b"agent-2"))
                .1
        );
        assert_eq!(fleet.get("a").map(|e| e.publishers()), Some(2));
        // Both gone (the token with them), then one back: one claimant.
        fleet.set_online(a.clone(), false);
        fleet.set_online(a.clone(), true);
        assert!(
            !fleet
                .set_state_from(state("a", Mode::Idle), Some(b"agent-3"))
                .1
        );
        assert_eq!(fleet.get("a").map(|e| e.publishers()), Some(1));
    }

    #[test]
    fn two_claimants_that_both_went_quiet_count_no_more() {
        let fleet = Fleet::default();
        let a = RobotId::new("a").expect("id");
        fleet.set_online(a.clone(), true);
        fleet.set_state_from(state("a", Mode::Idle), Some(b"agent-1"));
        fleet.set_state_from(state("a", Mode::Idle), Some(b"agent-2"));
        let entry = fleet.get("a").expect("listed");
        let now = Instant::now();
        assert_eq!(entry.publishers_at(now), 2);
        // No state since (the token still there): after the window, nobody claims it twice.
        assert_eq!(entry.publishers_at(now + DUPLICATE_WINDOW), 0);
    }

    #[tokio::test]
    async fn a_release_waits_for_the_robot_to_leave_its_estop() {
        let fleet = Fleet::default();
        let a = RobotId::new("a").expect("id");
        fleet.set_online(a.clone(), true);
        fleet.engage_estop(a.clone(), "operator-1".into());
        fleet.set_state(state("a", Mode::Estop));
        fleet.release_estop(&a);
        // Its last state still says e-stop: waiting, until a state says otherwise.
        let later = fleet.clone();
        let reporter = tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(20)).await;
            later.set_state(state("a", Mode::Estop));
            tokio::time::sleep(Duration::from_millis(20)).await;
            later.set_state(state("a", Mode::Idle));
        });
        assert!(fleet.until_out_of_estop(&a, Duration::from_secs(10)).await);
        assert_eq!(fleet.get("a").and_then(|e| e.mode()), Some(Mode::Idle));
        reporter.await.expect("reporter");
        // Out already: at once.
        assert!(fleet.until_out_of_estop(&a, Duration::ZERO).await);
        // A robot that never leaves it, or one latched here: no longer than asked.
        fleet.set_state(state("a", Mode::Estop));
        let started = Instant::now();
        assert!(
            !fleet
                .until_out_of_estop(&a, Duration::from_millis(100))
                .await
        );
        assert!(started.elapsed() >= Duration::from_millis(100));
        fleet.set_state(state("a", Mode::Idle));
        fleet.engage_estop(a.clone(), "operator-1".into());
        assert!(
            !fleet
                .until_out_of_estop(&a, Duration::from_millis(10))
                .await
        );
    }
}
