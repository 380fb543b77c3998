//! The control lease: who may command each robot.
//!
//! The rules of the interface, in one place:
//! - the first operator to command a robot holds its lease; each command renews it, and it
//!   lapses after the lease time (2 s by default) without one;
//! - a `teleop` command (a person) takes the lease from an `api` holder (an autonomy client);
//!   an `api` command gets a conflict while a person holds it;
//! - an admin takes any lease; only an admin takes an admin's; an admin's lease does not lapse
//!   (an override holds until the admin gives it up);
//! - the holder may release it at once (a teleop socket closing or falling silent does);
//! - an e-stop ends every lease on the robot.
//!
//! A claimant is a token and, for a teleop socket, the socket: two sockets opened with the same
//! token are two claimants, so they cannot both drive, and one closing does not stop the other.
//!
//! [`LeaseBook`] is the pure rule set with time passed in; [`Leases`] shares one book between
//! the handlers, keeps its time on a monotonic clock (a wall-clock step neither stretches nor
//! cuts a lease) and announces every change on a broadcast channel.

use crate::auth::Role;
use proto::{Event, EventKind, RobotId, Source};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::broadcast;

/// Who asks for a lease.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claimant {
    /// The token's name, e.g. `operator-1`.
    pub name: Arc<str>,
    /// The token's role.
    pub role: Role,
    /// Whether a person (`teleop`) or a program (`api`) is commanding.
    pub source: Source,
    /// The teleop socket the claim comes from (a number unique in this server); `None` for
    /// HTTP commands.
    pub connection: Option<u64>,
}

impl Claimant {
    /// Whether `other` is the same claimant: the same token through the same socket (or both
    /// through HTTP).
    pub fn is(&self, other: &Claimant) -> bool {
        self.name == other.name && self.connection == other.connection
    }
}

/// A robot's lease.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    /// Who holds it.
    pub holder: Claimant,
    /// When it lapses without another command, ns since the Unix epoch (an admin's lease does
    /// not: see [`Lease::until_released`]).
    pub expires_ns: u64,
}

impl Lease {
    /// Whether it holds until released: an admin's override does not lapse.
    pub fn until_released(&self) -> bool {
        self.holder.role == Role::Admin
    }

    fn live_at(&self, now_ns: u64) -> bool {
        self.until_released() || self.expires_ns > now_ns
    }
}

/// What happened to a lease.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChangeKind {
    /// Nobody held it; now someone does.
    Granted,
    /// Someone else held it and lost it to the new holder.
    TakenFrom(Claimant),
    /// The holder kept it but now commands from another source.
    SourceChanged,
    /// The holder gave it up.
    Released,
    /// It lapsed without commands.
    Expired,
    /// An e-stop ended it.
    Estop,
}

/// A change of a robot's lease.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LeaseChange {
    /// Which robot.
    pub robot: RobotId,
    /// What happened.
    pub kind: ChangeKind,
    /// The lease after the change (`None` once released or expired).
    pub lease: Option<Lease>,
    /// The holder before the change.
    pub previous: Option<Claimant>,
    /// When, ns since the Unix epoch.
    pub stamp_ns: u64,
}

impl LeaseChange {
    /// The change as a contract `Event` (kind `lease`) for the session log.
    pub fn to_event(&self) -> Event {
        let who = |c: &Claimant| format!("{} ({})", c.name, c.source.as_str());
        let detail = match (&self.kind, &self.lease, &self.previous) {
            (ChangeKind::Granted, Some(l), _) => format!("granted to {}", who(&l.holder)),
            (ChangeKind::TakenFrom(from), Some(l), _) => {
                format!("{} took it from {}", who(&l.holder), who(from))
            }
            (ChangeKind::SourceChanged, Some(l), _) => {
                format!(
                    "{} now commands as {}",
                    l.holder.name,
                    l.holder.source.as_str()
                )
            }
            (ChangeKind::Released, _, Some(p)) => format!("released by {}", who(p)),
            (ChangeKind::Expired, _, Some(p)) => format!("expired for {}", who(p)),
            (ChangeKind::Estop, _, Some(p)) => format!("ended by an e-stop for {}", who(p)),
            _ => "changed".to_owned(),
        };
        Event {
            pose: None,
            robot: self.robot.clone(),
            stamp_ns: self.stamp_ns,
            kind: EventKind::Lease,
            detail,
        }
    }
}

/// A refused claim: someone else holds the lease with priority.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{} holds the control lease ({}) until it lapses or is released; {}",
    holder.name, holder.source.as_str(), why
)]
pub struct Conflict {
    /// The holder.
    pub holder: Claimant,
    /// Why the claimant may not take it.
    pub why: &'static str,
}

/// Every robot's lease, and the rules; time is passed in, so this is pure.
///
/// ```
/// use proto::{RobotId, Source};
/// use server::auth::Role;
/// use server::lease::{Claimant, LeaseBook};
///
/// let robot = RobotId::new("sim-1").expect("a robot id");
/// let who = |name: &str, source| Claimant {
///     name: name.into(),
///     role: Role::Operator,
///     source,
///     connection: None,
/// };
/// let (autonomy, person) = (who("operator-1", Source::Api), who("operator-2", Source::Teleop));
/// let mut book = LeaseBook::new(2_000_000_000); // 2 s
/// // The first command takes the lease; a second program is refused while it is live.
/// assert!(book.claim(&robot, &autonomy, 0).expect("free").is_some());
/// let other_program = who("operator-3", Source::Api);
/// assert!(book.claim(&robot, &other_program, 1_000_000_000).is_err());
/// // A person at the teleop socket takes it from a program.
/// assert!(book.claim(&robot, &person, 1_500_000_000).is_ok());
/// assert_eq!(book.current(&robot, 1_500_000_000).map(|l| l.holder.name.clone()), Some("operator-2".into()));
/// // Without commands it lapses after 2 s, and anyone may take it again.
/// assert!(book.current(&robot, 3_600_000_000).is_none());
/// assert!(book.claim(&robot, &other_program, 3_600_000_000).is_ok());
/// ```
#[derive(Debug, Clone)]
pub struct LeaseBook {
    duration_ns: u64,
    leases: HashMap<RobotId, Lease>,
}

impl LeaseBook {
    /// How long a lease lasts after each command, ns.
    pub fn duration_ns(&self) -> u64 {
        self.duration_ns
    }

    /// Extends `claimant`'s lease on `robot` as a command of it would, but never takes a
    /// lease it does not hold now (one given up, lapsed or taken): a held command's re-send
    /// keeps the lease, and does not take it back. Whether it was renewed.
    pub fn renew(&mut self, robot: &RobotId, claimant: &Claimant, now_ns: u64) -> bool {
        let expires_ns = now_ns.saturating_add(self.duration_ns);
        let held = self
            .current(robot, now_ns)
            .is_some_and(|l| l.holder.is(claimant) && l.holder.source == claimant.source);
        if held && let Some(lease) = self.leases.get_mut(robot) {
            lease.expires_ns = lease.expires_ns.max(expires_ns);
        }
        held
    }

    /// A book whose leases last `duration_ns` after each command.
    pub fn new(duration_ns: u64) -> Self {
        Self {
            duration_ns,
            leases: HashMap::new(),
        }
    }

    /// The robot's lease if it has not lapsed at `now_ns`.
    pub fn current(&self, robot: &RobotId, now_ns: u64) -> Option<&Lease> {
        self.leases.get(robot).filter(|l| l.live_at(now_ns))
    }

    /// Claims (or renews) the lease for one command at `now_ns`. `Ok(Some(change))` when the
    /// holder or its source changed, `Ok(None)` for a renewal, `Err` when refused (nothing
    /// changes then).
    pub fn claim(
        &mut self,
        robot: &RobotId,
        claimant: &Claimant,
        now_ns: u64,
    ) -> Result<Option<LeaseChange>, Conflict> {
        let expires_ns = now_ns.saturating_add(self.duration_ns);
        let previous = self.current(robot, now_ns).map(|l| l.holder.clone());
        let kind = match &previous {
            None => ChangeKind::Granted,
            Some(holder) if holder.is(claimant) => {
                if holder.source == claimant.source && holder.role == claimant.role {
                    if let Some(lease) = self.leases.get_mut(robot) {
                        lease.expires_ns = expires_ns;
                    }
                    return Ok(None);
                }
                ChangeKind::SourceChanged
            }
            Some(holder) => {
                Self::may_take(claimant, holder)?;
                ChangeKind::TakenFrom(holder.clone())
            }
        };
        let lease = Lease {
            holder: claimant.clone(),
            expires_ns,
        };
        self.leases.insert(robot.clone(), lease.clone());
        Ok(Some(LeaseChange {
            robot: robot.clone(),
            kind,
            lease: Some(lease),
            previous,
            stamp_ns: now_ns,
        }))
    }

    /// Whether `claimant` may take a live lease from `holder` (another claimant).
    fn may_take(claimant: &Claimant, holder: &Claimant) -> Result<(), Conflict> {
        let refuse = |why| {
            Err(Conflict {
                holder: holder.clone(),
                why,
            })
        };
        if claimant.role == Role::Admin {
            return Ok(());
        }
        if holder.role == Role::Admin {
            return refuse("only an admin may take an admin's lease");
        }
        match (claimant.source, holder.source) {
            (Source::Teleop, Source::Api) => Ok(()),
            (Source::Api, Source::Teleop) => {
                refuse("a person is driving; api commands wait until the lease is free")
            }
            _ => refuse("wait until it is released or lapses, or ask an admin"),
        }
    }

    /// Gives up the lease on `robot` if its holder is one `is_holder` accepts.
    pub fn release(
        &mut self,
        robot: &RobotId,
        now_ns: u64,
        is_holder: impl FnOnce(&Claimant) -> bool,
    ) -> Option<LeaseChange> {
        let held = self
            .current(robot, now_ns)
            .is_some_and(|l| is_holder(&l.holder));
        if !held {
            return None;
        }
        let lease = self.leases.remove(robot)?;
        Some(LeaseChange {
            robot: robot.clone(),
            kind: ChangeKind::Released,
            lease: None,
            previous: Some(lease.holder),
            stamp_ns: now_ns,
        })
    }

    /// Ends the robot's lease, whoever holds it, because of an e-stop.
    pub fn end_for_estop(&mut self, robot: &RobotId, now_ns: u64) -> Option<LeaseChange> {
        let live = self.current(robot, now_ns).is_some();
        let lease = self.leases.remove(robot)?;
        live.then(|| LeaseChange {
            robot: robot.clone(),
            kind: ChangeKind::Estop,
            lease: None,
            previous: Some(lease.holder),
            stamp_ns: now_ns,
        })
    }

    /// Removes the leases that have lapsed by `now_ns` and reports each.
    pub fn sweep(&mut self, now_ns: u64) -> Vec<LeaseChange> {
        let lapsed: Vec<RobotId> = self
            .leases
            .iter()
            .filter(|(_, l)| !l.live_at(now_ns))
            .map(|(r, _)| r.clone())
            .collect();
        lapsed
            .into_iter()
            .filter_map(|robot| {
                let lease = self.leases.remove(&robot)?;
                Some(LeaseChange {
                    stamp_ns: lease.expires_ns,
                    robot,
                    kind: ChangeKind::Expired,
                    lease: None,
                    previous: Some(lease.holder),
                })
            })
            .collect()
    }
}

/// One [`LeaseBook`] shared by every handler, with every change announced.
#[derive(Debug, Clone)]
pub struct Leases {
    book: Arc<Mutex<LeaseBook>>,
    changes: broadcast::Sender<LeaseChange>,
    clock: Clock,
}

/// The leases' time: monotonic, in ns since the Unix epoch as of the server's start plus the
/// monotonic time since, so `expires_ns` still reads as a wall-clock time.
#[derive(Debug, Clone, Copy)]
struct Clock {
    start: Instant,
    wall_at_start_ns: u64,
}

impl Clock {
    fn new() -> Self {
        Self {
            start: Instant::now(),
            wall_at_start_ns: crate::command::now_ns(),
        }
    }

    fn now_ns(&self) -> u64 {
        let since = u64::try_from(self.start.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.wall_at_start_ns.saturating_add(since)
    }
}

/// How many lease changes a slow listener may fall behind before it loses the oldest.
const CHANGE_QUEUE: usize = 64;

impl Leases {
    /// Leases lasting `duration_ns` after each command.
    pub fn new(duration_ns: u64) -> Self {
        Self {
            book: Arc::new(Mutex::new(LeaseBook::new(duration_ns))),
            changes: broadcast::channel(CHANGE_QUEUE).0,
            clock: Clock::new(),
        }
    }

    /// Every change from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<LeaseChange> {
        self.changes.subscribe()
    }

    /// Runs `f` on the book at the clock's now, and announces what it changed while still
    /// holding the book, so that changes go out in the order they were made.
    fn with<T>(&self, f: impl FnOnce(&mut LeaseBook, u64) -> (T, Vec<LeaseChange>)) -> T {
        // A poisoned lock only means a panic mid-update of plain data; keep serving.
        let mut book = self.book.lock().unwrap_or_else(|e| e.into_inner());
        let now = self.clock.now_ns();
        // Leases that lapsed since the last sweep are announced first, whatever comes next (a
        // claim that finds the robot free, an e-stop): the holder hears `expired`, never
        // nothing.
        let mut changes = book.sweep(now);
        let (out, more) = f(&mut book, now);
        changes.extend(more);
        for change in changes {
            // No listener is fine: nobody is watching leases right now.
            let _ = self.changes.send(change);
        }
        out
    }

    /// The robot's live lease.
    pub fn current(&self, robot: &RobotId) -> Option<Lease> {
        self.with(|b, now| (b.current(robot, now).cloned(), Vec::new()))
    }

    /// [`LeaseBook::claim`], announcing the change.
    pub fn claim(&self, robot: &RobotId, claimant: &Claimant) -> Result<(), Conflict> {
        self.with(|b, now| match b.claim(robot, claimant, now) {
            Ok(change) => (Ok(()), change.into_iter().collect()),
            Err(conflict) => (Err(conflict), Vec::new()),
        })
    }

    /// [`LeaseBook::renew`].
    pub fn renew(&self, robot: &RobotId, claimant: &Claimant) -> bool {
        self.with(|b, now| (b.renew(robot, claimant, now), Vec::new()))
    }

    /// How long a lease lasts after each command.
    pub fn duration(&self) -> std::time::Duration {
        self.with(|b, _| (std::time::Duration::from_nanos(b.duration_ns()), Vec::new()))
    }

    /// [`LeaseBook::release`], announcing the change; whether the lease was released.
    pub fn release(&self, robot: &RobotId, is_holder: impl FnOnce(&Claimant) -> bool) -> bool {
        self.with(|b, now| match b.release(robot, now, is_holder) {
            Some(change) => (true, vec![change]),
            None => (false, Vec::new()),
        })
    }

    /// [`LeaseBook::end_for_estop`], announcing it.
    pub fn end_for_estop(&self, robot: &RobotId) {
        self.with(|b, now| ((), b.end_for_estop(robot, now).into_iter().collect()));
    }

    /// [`LeaseBook::sweep`], announcing each lapse.
    pub fn sweep(&self) {
        self.with(|b, now| ((), b.sweep(now)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn robot() -> RobotId {
        RobotId::new("r").expect("id")
    }

    fn who(name: &str, role: Role, source: Source) -> Claimant {
        Claimant {
            name: name.into(),
            role,
            source,
            connection: None,
        }
    }

    #[test]
    fn first_claim_is_granted_and_renewed_by_each_command() {
        let mut book = LeaseBook::new(2 * S);
        let op = who("operator-1", Role::Operator, Source::Api);
        let change = book.claim(&robot(), &op, 10 * S).expect("free");
        assert_eq!(change.map(|c| c.kind), Some(ChangeKind::Granted));
        assert_eq!(book.claim(&robot(), &op, 11 * S), Ok(None));
        assert_eq!(
            book.current(&robot(), 11 * S).map(|l| l.expires_ns),
            Some(13 * S)
        );
        // Lapsed after 2 s of silence.
        assert!(book.current(&robot(), 13 * S).is_none());
    }

    #[test]
    fn teleop_takes_from_api_but_api_waits_for_teleop() {
        let mut book = LeaseBook::new(2 * S);
        let autonomy = who("operator-1", Role::Operator, Source::Api);
        let person = who("operator-2", Role::Operator, Source::Teleop);
        book.claim(&robot(), &autonomy, 0).expect("free");
        let change = book.claim(&robot(), &person, S).expect("teleop over api");
        assert_eq!(
            change.map(|c| c.kind),
            Some(ChangeKind::TakenFrom(autonomy.clone()))
        );
        let refused = book.claim(&robot(), &autonomy, S + 1).expect_err("409");
        assert_eq!(refused.holder, person);
        // Once the person's lease lapses, the autonomy gets it back.
        assert!(book.claim(&robot(), &autonomy, 3 * S + 1).is_ok());
    }

    #[test]
    fn two_people_or_two_programs_do_not_take_from_each_other() {
        let mut book = LeaseBook::new(2 * S);
        for source in [Source::Teleop, Source::Api] {
            let mut book2 = book.clone();
            book2
                .claim(&robot(), &who("operator-1", Role::Operator, source), 0)
                .expect("free");
            assert!(
                book2
                    .claim(&robot(), &who("operator-2", Role::Operator, source), 1)
                    .is_err()
            );
        }
        book.claim(
            &robot(),
            &who("operator-1", Role::Operator, Source::Teleop),
            0,
        )
        .expect("free");
        assert!(book.current(&robot(), 1).is_some());
    }

    #[test]
    fn admins_take_any_lease_and_only_admins_take_theirs() {
        let mut book = LeaseBook::new(2 * S);
        let person = who("operator-1", Role::Operator, Source::Teleop);
        let admin = who("admin-1", Role::Admin, Source::Api);
        book.claim(&robot(), &person, 0).expect("free");
        assert!(book.claim(&robot(), &admin, 1).is_ok());
        let refused = book
            .claim(&robot(), &person, 2)
            .expect_err("admin holds it");
        assert_eq!(refused.why, "only an admin may take an admin's lease");
        assert!(
            book.claim(&robot(), &who("admin-2", Role::Admin, Source::Api), 3)
                .is_ok()
        );
    }

    #[test]
    fn only_the_holder_releases_and_sweep_reports_lapses() {
        let mut book = LeaseBook::new(2 * S);
        let op = who("operator-1", Role::Operator, Source::Teleop);
        book.claim(&robot(), &op, 0).expect("free");
        assert!(
            book.release(&robot(), 1, |h| &*h.name == "operator-2")
                .is_none()
        );
        let released = book
            .release(&robot(), 1, |h| &*h.name == "operator-1")
            .expect("held");
        assert_eq!(released.kind, ChangeKind::Released);
        assert!(released.to_event().detail.contains("operator-1"));
        assert!(book.current(&robot(), 1).is_none());

        book.claim(&robot(), &op, 10 * S).expect("free");
        assert!(book.sweep(11 * S).is_empty());
        let lapsed = book.sweep(12 * S);
        assert_eq!(lapsed.len(), 1);
        assert_eq!(lapsed[0].kind, ChangeKind::Expired);
        assert_eq!(lapsed[0].to_event().kind, EventKind::Lease);
        assert!(book.sweep(13 * S).is_empty());
    }

    #[test]
    fn a_holder_switching_source_is_a_change_not_a_conflict() {
        let mut book = LeaseBook::new(2 * S);
        book.claim(&robot(), &who("operator-1", Role::Operator, Source::Api), 0)
            .expect("free");
        let change = book
            .claim(
                &robot(),
                &who("operator-1", Role::Operator, Source::Teleop),
                1,
            )
            .expect("own lease");
        assert_eq!(change.map(|c| c.kind), Some(ChangeKind::SourceChanged));
    }

    #[test]
    fn two_sockets_of_one_token_are_two_claimants() {
        let mut book = LeaseBook::new(2 * S);
        let socket = |n| Claimant {
            connection: Some(n),
            ..who("operator-1", Role::Operator, Source::Teleop)
        };
        book.claim(&robot(), &socket(1), 0).expect("free");
        let refused = book.claim(&robot(), &socket(2), 1).expect_err("held");
        assert_eq!(refused.holder, socket(1));
        // The second socket cannot give up the first one's lease.
        assert!(book.release(&robot(), 1, |h| h.is(&socket(2))).is_none());
        assert!(book.release(&robot(), 1, |h| h.is(&socket(1))).is_some());
        // An HTTP command of the same token is a program: it waits while a socket drives.
        book.claim(&robot(), &socket(2), 2).expect("free");
        let api = who("operator-1", Role::Operator, Source::Api);
        assert!(book.claim(&robot(), &api, 3).is_err());
    }

    #[test]
    fn changes_are_announced_in_order_with_monotonic_stamps() {
        let leases = Leases::new(2 * S);
        let mut changes = leases.subscribe();
        let program = who("operator-1", Role::Operator, Source::Api);
        let person = who("operator-2", Role::Operator, Source::Teleop);
        leases.claim(&robot(), &program).expect("free");
        leases.claim(&robot(), &person).expect("teleop over api");
        assert!(leases.release(&robot(), |h| h.is(&person)));
        let kinds: Vec<_> = std::iter::from_fn(|| changes.try_recv().ok()).collect();
        assert_eq!(
            kinds.iter().map(|c| c.kind.clone()).collect::<Vec<_>>(),
            [
                ChangeKind::Granted,
                ChangeKind::TakenFrom(program),
                ChangeKind::Released
            ]
        );
        assert!(kinds.windows(2).all(|w| w[0].stamp_ns <= w[1].stamp_ns));
        assert!(leases.current(&robot()).is_none());
    }

    #[test]
    fn a_lease_that_lapsed_before_the_sweep_is_announced_expired_before_anything_else() {
        // 5 ms leases; no sweep runs here.
        let leases = Leases::new(5_000_000);
        let mut changes = leases.subscribe();
        let (one, two) = (
            who("operator-1", Role::Operator, Source::Teleop),
            who("operator-2", Role::Operator, Source::Teleop),
        );
        let lapse = || {
            let lapsed = std::time::Instant::now() + std::time::Duration::from_millis(10);
            while std::time::Instant::now() < lapsed {
                std::thread::yield_now();
            }
        };
        leases.claim(&robot(), &one).expect("free");
        lapse();
        leases.claim(&robot(), &two).expect("lapsed, so free");
        // An e-stop after the lease lapsed: it expired (no lease was ended by the e-stop).
        lapse();
        leases.end_for_estop(&robot());
        let kinds: Vec<_> = std::iter::from_fn(|| changes.try_recv().ok())
            .map(|c| (c.kind, c.previous.map(|p| p.name.to_string())))
            .collect();
        assert_eq!(
            kinds,
            [
                (ChangeKind::Granted, None),
                (ChangeKind::Expired, Some("operator-1".to_owned())),
                (ChangeKind::Granted, None),
                (ChangeKind::Expired, Some("operator-2".to_owned())),
            ]
        );
    }

    #[test]
    fn an_admin_override_holds_until_released_and_an_estop_ends_any_lease() {
        let mut book = LeaseBook::new(2 * S);
        let person = who("operator-1", Role::Operator, Source::Teleop);
        let admin = who("admin-1", Role::Admin, Source::Api);
        book.claim(&robot(), &person, 0).expect("free");
        book.claim(&robot(), &admin, S).expect("override");
        // Long after the lease time, the person's stream still cannot take it back.
        assert!(book.sweep(100 * S).is_empty());
        assert!(book.claim(&robot(), &person, 100 * S).is_err());
        let ended = book.end_for_estop(&robot(), 101 * S).expect("held");
        assert_eq!(ended.kind, ChangeKind::Estop);
        assert_eq!(ended.previous, Some(admin));
        assert!(book.current(&robot(), 101 * S).is_none());
        assert!(
            book.end_for_estop(&robot(), 101 * S).is_none(),
            "nothing left to end"
        );
        book.claim(&robot(), &person, 102 * S).expect("free again");
        assert!(book.end_for_estop(&robot(), 103 * S).is_some());
    }
}
