//! The one path every drive command takes, from the HTTP API and the teleop socket alike:
//! known robot, online, not e-stopped, armed, lease, clamp, relay; and the e-stop, which wins
//! over all of it.
//!
//! Arming: resetting an e-stop must not restart anything (ISO 13850). Every e-stop advances
//! the robot's epoch ([`crate::fleet::RobotEntry::estop_epoch`]); a teleop socket is armed for
//! the epoch current when it connected or last sent an arm frame, and its commands are
//! refused once an e-stop has come since, released or not. An HTTP command arms itself: it is
//! a new command by definition.
//!
//! The server clamps with the limits the robot reported ([`ShapingLimits::from_info`]), so the
//! caller learns what will be in force; the agent clamps again (and slews), so a stale or
//! missing description can never let a raw command reach the motors.

use crate::error::ApiError;
use crate::fleet::Fleet;
use crate::lease::{Claimant, Conflict, Leases};
use crate::relay::{Relay, RelayError};
use control::kinematics::Twist;
use control::shaping::{ShapingLimits, clamp_only};
use proto::{DriveCommand, RobotId, RobotInfo, Source};
use std::sync::Arc;

/// Why a command was refused; nothing was sent then.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    /// No robot by that id has been seen.
    #[error("unknown robot `{0}`")]
    UnknownRobot(String),
    /// The robot's liveliness token is gone.
    #[error("robot `{0}` is offline")]
    Offline(RobotId),
    /// Two agents publish states under the robot's id.
    #[error(
        "two agents claim robot `{0}` (GET /api/robots shows `publishers`); driving it is \
         refused until one of them stops or takes another id. E-stops still reach both"
    )]
    Claimed(RobotId),
    /// The robot is e-stopped.
    #[error(
        "robot `{0}` is e-stopped; commands are refused until POST /api/robots/{0}/estop/release"
    )]
    Estopped(RobotId),
    /// An e-stop came since the sender armed; released or not, it must arm again.
    #[error(
        "robot `{0}` was e-stopped since this socket armed: nothing moves after an e-stop until \
         the operator re-arms; send {{\"type\": \"arm\"}} (or reconnect), then drive again"
    )]
    Disarmed(RobotId),
    /// Another holder has the lease.
    #[error(transparent)]
    Lease(#[from] Conflict),
    /// The robot could not be reached.
    #[error(transparent)]
    Relay(#[from] RelayError),
    /// The server is shutting down: it starts nothing more (it stops what it drove).
    #[error("the server is stopping: no command is taken any more")]
    Stopping,
    /// A held command's re-send found its lease gone (given up, lapsed or taken): a hold
    /// keeps the lease, and never takes it back.
    #[error("the lease on `{0}` is no longer the held command's")]
    LeaseGone(RobotId),
    /// A held command's re-send found its hold ended by something newer.
    #[error("the held command of `{0}` was ended by something newer")]
    Superseded(RobotId),
}

impl From<CommandError> for ApiError {
    fn from(e: CommandError) -> Self {
        match e {
            CommandError::UnknownRobot(id) => ApiError::UnknownRobot(id),
            CommandError::Offline(_) | CommandError::Relay(_) | CommandError::Stopping => {
                ApiError::Unavailable(e.to_string())
            }
            CommandError::Estopped(_)
            | CommandError::Disarmed(_)
            | CommandError::Claimed(_)
            | CommandError::Lease(_)
            | CommandError::LeaseGone(_)
            | CommandError::Superseded(_) => ApiError::Conflict(e.to_string()),
        }
    }
}

/// Nanoseconds since the Unix epoch, now (the one shared clock).
pub use proto::clock::now_ns;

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

/// How a command is armed (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arming {
    /// Each command arms itself (HTTP).
    PerCommand,
    /// Armed for this e-stop epoch (a teleop socket).
    Epoch(u64),
}

/// A command [`Commander::send`] relayed.
struct Sent {
    /// As sent: clamped, with its source.
    sent: DriveCommand,
    /// Its robot.
    id: RobotId,
    /// The robot's description it was clamped with.
    info: Arc<RobotInfo>,
    /// For a command that took over the robot's driving: the count a hold of it must find.
    takeover: Option<crate::hold::Takeover>,
}

/// How long an e-stop request waits for Zenoh to take it before the answer says so (it is
/// latched in the server at once, and keeps being sent).
pub const ESTOP_SEND_PATIENCE: std::time::Duration = std::time::Duration::from_secs(1);

/// A robot's control parameters as its description gives them (the rest at the agent's
/// defaults), for computing what the robot will do (a preview); `Err` says why a description
/// is outside what the control core models (then no preview stands for the robot).
pub fn params_of(info: &RobotInfo) -> Result<control::params::Params, String> {
    let mut p = control::params::Params {
        modules: info.modules,
        control_hz: info.control_hz,
        ..control::params::Params::default()
    };
    p.geometry.d1_m = info.geometry.d1;
    p.geometry.d2_m = info.geometry.d2;
    p.geometry.width_m = info.geometry.w;
    p.geometry.wheel_radius_m = info.geometry.r_w;
    p.gains = control::params::Gains {
        kp: info.gains.kp,
        ki: info.gains.ki,
        kd: info.gains.kd,
    };
    p.limits.v_max_m_s = info.limits.v_max;
    p.limits.joint_max_rad = info.limits.joint_max;
    if let Some(w) = info.limits.wheel_speed_max {
        p.limits.wheel_speed_max_rad_s = w;
    }
    // A description out of range (from a newer or broken agent) is refused; so is a control
    // rate no live agent runs at (a preview takes one step per tick of its horizon: a billion
    // a second would hold a runtime worker for minutes).
    p.validate().map_err(|e| e.to_string())?;
    if !control::params::LIVE_CONTROL_HZ.contains(&p.control_hz) {
        return Err(format!(
            "a control rate of {} Hz, outside the {}-{} Hz agents run at",
            p.control_hz,
            control::params::LIVE_CONTROL_HZ.start(),
            control::params::LIVE_CONTROL_HZ.end()
        ));
    }
    Ok(p)
}

/// The agent's default control strategy (the core's default law and desired-angle model,
/// shaping on): what a robot runs unless configured otherwise (a description does not say).
pub fn default_strategy() -> control::controller::Strategy {
    control::controller::Strategy {
        shaping: true,
        ..control::controller::Strategy::default()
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
    /// Commands held for a duration.
    pub holds: crate::hold::Holds,
    /// Fires when the server begins to shut down: from then on no command is taken (one that
    /// came in before, still being answered, would otherwise reach a robot after its last
    /// zero).
    pub stopping: tokio_util::sync::CancellationToken,
}

impl Commander {
    /// The robot, if it has been seen, is online, is not e-stopped, and (for a socket) has not
    /// been e-stopped since it armed.
    fn commandable(
        &self,
        robot: &str,
        arming: Arming,
    ) -> Result<(RobotId, Option<Arc<RobotInfo>>), CommandError> {
        if self.stopping.is_cancelled() {
            return Err(CommandError::Stopping);
        }
        let unknown = || CommandError::UnknownRobot(robot.to_owned());
        let id = RobotId::new(robot).map_err(|_| unknown())?;
        let view = self.fleet.command_view(&id).ok_or_else(unknown)?;
        if !view.online {
            return Err(CommandError::Offline(id));
        }
        if view.estopped {
            return Err(CommandError::Estopped(id));
        }
        if view.publishers > 1 {
            return Err(CommandError::Claimed(id));
        }
        if let Arming::Epoch(armed) = arming
            && armed != view.estop_epoch
        {
            return Err(CommandError::Disarmed(id));
        }
        Ok((id, view.info))
    }

    /// The robot's current e-stop epoch, to arm a socket with; refused while it is e-stopped.
    pub fn arm(&self, robot: &RobotId) -> Result<u64, CommandError> {
        let view = self
            .fleet
            .command_view(robot)
            .ok_or_else(|| CommandError::UnknownRobot(robot.to_string()))?;
        if view.estopped {
            return Err(CommandError::Estopped(robot.clone()));
        }
        Ok(view.estop_epoch)
    }

    /// Validated `cmd` from `who`: checks the robot, its arming and the lease, clamps, relays;
    /// returns the command as sent. An accepted command ends the robot's held command, if any
    /// (a refused one changes nothing).
    pub async fn drive(
        &self,
        who: &Claimant,
        robot: &str,
        cmd: &DriveCommand,
        arming: Arming,
    ) -> Result<DriveCommand, CommandError> {
        Ok(self.send(who, robot, cmd, arming, None).await?.sent)
    }

    /// [`Self::drive`], then holds the command for `duration`: re-sent within the robot's
    /// watchdog time until then, and the robot stopped at the end (see [`crate::hold`]).
    /// Returns the command as sent and when the hold ends, ns since the Unix epoch.
    ///
    /// The hold is armed for the robot's e-stop epoch as it begins, as a teleop socket is:
    /// an e-stop this server learns of in any way (engaged here, or reported by the robot,
    /// however short) refuses its next re-send and ends it, released or not.
    pub async fn drive_for(
        &self,
        who: &Claimant,
        robot: &str,
        cmd: &DriveCommand,
        duration: std::time::Duration,
    ) -> Result<(DriveCommand, u64), CommandError> {
        let epoch = self.epoch_of(robot)?;
        let arming = Arming::Epoch(epoch);
        let Sent {
            sent,
            id,
            info,
            takeover,
        } = self.send(who, robot, cmd, arming, None).await?;
        let until_ns =
            now_ns().saturating_add(u64::try_from(duration.as_nanos()).unwrap_or(u64::MAX));
        // Something newer (a stop, another command, an e-stop) was relayed while this one was
        // on its way: it stands, and this command is not held.
        let Some(hold) = takeover.and_then(|after| self.holds.begin(&id, after)) else {
            return Ok((sent, until_ns));
        };
        // Often enough for the robot's watchdog, and for the lease (a short `lease_ms` would
        // lapse between re-sends).
        let period = crate::hold::resend_period(info.limits.watchdog_ms, self.leases.duration());
        let (this, who, robot) = (self.clone(), who.clone(), robot.to_owned());
        tokio::spawn(async move {
            let deadline = tokio::time::Instant::now() + duration;
            let mut resend = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
            resend.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tokio::select! {
                    () = hold.ended.cancelled() => break,
                    () = tokio::time::sleep_until(deadline) => {
                        this.end_hold(&id, &who, epoch, &sent, "its duration is up").await;
                        break;
                    }
                    _ = resend.tick() => {
                        let again = DriveCommand { sent_ns: Some(now_ns()), ..sent };
                        // An e-stop, or something newer: the hold just ends (the robot is
                        // stopped, or the newer thing drives it). Any other refusal (its lease
                        // gone, two agents claiming the robot, the robot gone offline, the
                        // network): it ends with its stop, unless another holds the lease.
                        match this.send(&who, &robot, &again, arming, Some(&hold.ended)).await {
                            Ok(_) => {}
                            Err(
                                CommandError::Estopped(_)
                                | CommandError::Disarmed(_)
                                | CommandError::Superseded(_),
                            ) => break,
                            Err(_) => {
                                this.end_hold(&id, &who, epoch, &sent, "a re-send was refused").await;
                                break;
                            }
                        }
                    }
                }
            }
            this.holds.finished(&id, hold.id);
        });
        Ok((sent, until_ns))
    }

    /// The end of `who`'s hold of `robot` that did not end by something newer: one zero command
    /// that waits out congestion (as a teleop socket's stop), whatever else the robot's view
    /// says (two agents claiming it, say: a zero is safe to both), unless another holds the
    /// lease now or an e-stop came since `epoch` (someone else drives it, or it is stopped). A
    /// lease given up or lapsed still gets the zero: nobody drives the robot then.
    async fn end_hold(
        &self,
        robot: &RobotId,
        who: &Claimant,
        epoch: u64,
        held: &DriveCommand,
        why: &str,
    ) {
        let zero = DriveCommand {
            v: 0.0,
            omega: 0.0,
            sent_ns: Some(now_ns()),
            ..*held
        };
        if !self.leased_to_another(robot, who)
            && self.epoch_of(robot.as_str()).ok() == Some(epoch)
            && let Err(e) = self.relay.stop(robot, &zero).await
        {
            tracing::warn!(
                "command: a held command ended ({why}) but could not stop {robot} ({e}); its \
                 watchdog stops it within its watchdog time"
            );
        }
    }

    /// The e-stop epoch of `robot` now (whatever its state; the checks come with the command).
    fn epoch_of(&self, robot: &str) -> Result<u64, CommandError> {
        let unknown = || CommandError::UnknownRobot(robot.to_owned());
        let id = RobotId::new(robot).map_err(|_| unknown())?;
        Ok(self
            .fleet
            .command_view(&id)
            .ok_or_else(unknown)?
            .estop_epoch)
    }

    /// An e-stop of `robot` that this server learned of otherwise than through
    /// [`Self::estop`] (the robot reported it: a pendant, another client on its `estop` key):
    /// as for one engaged here, its held command ends and every lease on it.
    pub fn estop_seen(&self, robot: &RobotId) {
        self.holds.end(robot);
        self.leases.end_for_estop(robot);
    }

    /// Whether someone other than `who` holds `robot`'s lease now.
    fn leased_to_another(&self, robot: &RobotId, who: &Claimant) -> bool {
        self.leases
            .current(robot)
            .is_some_and(|lease| !lease.holder.is(who))
    }

    /// `DELETE /lease`: gives up the lease of the caller named `name`, and ends a held command
    /// of theirs with its zero (whoever gives up the control stops what it left running);
    /// whether they held it.
    pub async fn give_up_lease(&self, robot: &RobotId, name: &str) -> bool {
        let released = self.leases.release(robot, |holder| &*holder.name == name);
        if released && self.holds.is_held(robot) {
            self.holds.end(robot);
            if let Err(e) = self.zero(robot, Source::Api).await {
                tracing::warn!(
                    "command: the lease on {robot} was given up during a held command, which \
                     could not be stopped ({e}); its watchdog stops it"
                );
            }
        }
        released
    }

    /// The checks, clamping and relaying of [`Self::drive`]. `resend_of` is `None` for
    /// commands that take over from a held one (every one but the hold's own re-sends); for a
    /// re-send, the token that ends its hold: a re-send renews the lease it has (never takes
    /// one), and is not relayed once its hold has ended.
    async fn send(
        &self,
        who: &Claimant,
        robot: &str,
        cmd: &DriveCommand,
        arming: Arming,
        resend_of: Option<&tokio_util::sync::CancellationToken>,
    ) -> Result<Sent, CommandError> {
        let (id, info) = self.commandable(robot, arming)?;
        let info = match info {
            Some(info) => info,
            None => {
                let info = self.relay.info(&id).await?;
                self.fleet.set_info(info.clone());
                Arc::new(info)
            }
        };
        match resend_of {
            None => self.leases.claim(&id, who)?,
            // Ended meanwhile (the lease given up ends it too, with its own zero): nothing more.
            Some(ended) if ended.is_cancelled() => return Err(CommandError::Superseded(id)),
            Some(_) if !self.leases.renew(&id, who) => return Err(CommandError::LeaseGone(id)),
            Some(_) => {}
        }
        let sent = DriveCommand {
            source: who.source,
            ..clamp(cmd, &info, self.v_cap)
        };
        // An e-stop may have come in while the robot's info was fetched, or while the lease
        // was claimed: it wins, and it ends every lease, the one just claimed too.
        if let Err(refused) = self.commandable(robot, arming) {
            if matches!(
                refused,
                CommandError::Estopped(_) | CommandError::Disarmed(_)
            ) {
                self.leases.end_for_estop(&id);
            }
            return Err(refused);
        }
        if resend_of.is_some_and(|ended| ended.is_cancelled()) {
            return Err(CommandError::Superseded(id));
        }
        let takeover = resend_of.is_none().then(|| self.holds.take_over(&id));
        self.relay.command(&id, &sent).await?;
        Ok(Sent {
            sent,
            id,
            info,
            takeover,
        })
    }

    /// Engages the robot's e-stop for `by`: latched in the server first (from then on no
    /// command of this server reaches the robot, and every socket armed before is disarmed),
    /// every lease on it ended, then sent. Works for a robot never seen (it may be on the
    /// network unnoticed). `Err` only when the network did not take the request within
    /// [`ESTOP_SEND_PATIENCE`]; it is latched anyway, and re-asserted when the robot reports.
    pub async fn estop(&self, robot: &RobotId, by: &Arc<str>) -> Result<(), CommandError> {
        self.fleet.engage_estop(robot.clone(), by.clone());
        self.holds.end(robot);
        self.leases.end_for_estop(robot);
        let relay = self.relay.clone();
        let (robot, by) = (robot.clone(), by.clone());
        let send = tokio::spawn(async move { relay.estop(&robot, true, &by).await });
        match tokio::time::timeout(ESTOP_SEND_PATIENCE, send).await {
            Ok(Ok(sent)) => Ok(sent?),
            Ok(Err(e)) => Err(RelayError::Zenoh(format!("the e-stop task failed: {e}")).into()),
            Err(_) => Err(RelayError::Zenoh(format!(
                "the network has not taken the e-stop within {} ms; it is latched in the server \
                 and still being sent",
                ESTOP_SEND_PATIENCE.as_millis()
            ))
            .into()),
        }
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
    fn a_description_the_core_does_not_model_has_no_params() {
        let agent = robot_agent::config::AgentConfig::default();
        let info = robot_agent::agent::robot_info(&agent, &RobotId::new("r1").expect("id"));
        assert_eq!(params_of(&info).map(|p| p.control_hz), Ok(info.control_hz));
        for rate in [1e9, 5.0] {
            let odd = RobotInfo {
                control_hz: rate,
                ..info.clone()
            };
            let refused = params_of(&odd).expect_err("a rate no agent runs at");
            assert!(refused.contains("control rate"), "{refused}");
        }
        // Proto allows up to 256 modules; the core models fewer, and no defaults stand in.
        let long = RobotInfo {
            modules: 40,
            ..info.clone()
        };
        assert!(params_of(&long).is_err());
    }

    #[test]
    fn the_preview_assumes_the_strategy_an_agent_runs_by_default() {
        let agent = robot_agent::config::AgentConfig::default();
        let assumed = default_strategy();
        assert_eq!(
            (
                assumed.law,
                assumed.desired,
                assumed.anti_windup,
                assumed.shaping
            ),
            (agent.law, agent.desired, agent.anti_windup, true)
        );
    }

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
