//! The real-time control loop: its own thread, absolute deadlines, the safety supervisor, the
//! controller and the drive, with lock-free hand-offs to the async (network) side.
//!
//! Data flow: the network side sends [`Input`]s into a bounded channel (never blocking: when it
//! is full the input is refused and counted); each tick the loop drains it, asks the
//! [`Supervisor`] what to do, runs the law or halts, steps the drive, and publishes a
//! [`Snapshot`] into a triple buffer (the reader always gets the newest, nobody waits) and
//! [`LoopEvent`]s into a second bounded channel. Nothing in a tick allocates, locks or touches
//! the network.
//!
//! The tick itself is [`LoopCore`], which reads time from a [`Clock`]: here the system's, in the
//! simulator ([`crate::sim`]) and the loop's tests a [`ManualClock`] that moves one period per
//! tick, so the simulator runs exactly what a robot runs, as fast as the machine allows.

pub mod clock;
pub mod loop_core;
pub mod supervisor;

pub use clock::{Clock, ManualClock, Now, SystemClock};
pub use loop_core::LoopCore;

use crate::control::controller::{Controller, Strategy};
use crate::control::kinematics::{Twist, WheelPair};
use crate::control::pid::PidTerms;
use crate::params::{Gains, MAX_MODULES, Params};
use crate::plant::Drive;
use nalgebra::Isometry2;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
pub use supervisor::{Mode, Source, Supervisor};

/// How long before each deadline the loop stops sleeping and spins (costs this much CPU per
/// tick: 2% of a core at 100 Hz, 20% at 1 kHz).
const SPIN_BEFORE_DEADLINE: Duration = Duration::from_micros(200);

/// Capacity of the input and event channels.
const CHANNEL_CAPACITY: usize = 256;
/// Capacity of the e-stop channel: e-stops waiting for the next tick.
const ESTOP_CAPACITY: usize = 64;

/// The loop's ends of the input channels.
struct Inboxes {
    inputs: Receiver<(u64, Input)>,
    estops: Receiver<(u64, bool)>,
    /// The order of the newest e-stop or release applied: a command that arrived before it
    /// (and was handed over after it, in a later tick) is stale, and is not applied.
    fence: std::cell::Cell<Option<u64>>,
}

/// The arrival order of the loop's inputs, to be taken where they arrive (in the Zenoh
/// callbacks), so that a command and an e-stop read from two inboxes in either order keep the
/// order in which they came.
#[derive(Debug, Clone)]
pub struct Arrivals(Arc<AtomicU64>);

impl Arrivals {
    /// The next input's order.
    pub fn next(&self) -> u64 {
        self.0.fetch_add(1, Ordering::Relaxed)
    }
}

/// Puts the calling thread under SCHED_FIFO at a middle priority (leaving room above for the
/// kernel's own real-time threads); `false` if the system does not allow it.
fn make_realtime() -> bool {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let Ok(value) = 50u8.try_into() else {
        return false;
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .is_ok()
}

/// Nanoseconds since the Unix epoch from the system clock (the one shared clock).
pub use proto::clock::now_ns;

/// Something for the control loop from the network side, already validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// A drive command for the front module.
    Command {
        /// Requested front twist (validated, not yet clamped).
        cmd: Twist,
        /// Who sent it.
        source: Source,
        /// The sender's sequence number.
        seq: Option<u64>,
        /// The sender's stamp, ns.
        sent_ns: Option<u64>,
        /// When the agent received it, ns since the Unix epoch (for `last_cmd`).
        received_ns: u64,
        /// When the agent received it on the loop's monotonic clock ([`Now::monotonic_ns`]):
        /// the watchdog's time, which a step of the system clock cannot stretch.
        received_monotonic_ns: u64,
    },
    /// Engage (`true`) or release an e-stop.
    Estop(bool),
    /// New follower gains (validated).
    Gains(Gains),
}

/// The newest command the loop applied, with its timing (the contract's `last_cmd`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AppliedCmd {
    /// Sender's sequence number.
    pub seq: Option<u64>,
    /// Who sent it.
    pub source: Source,
    /// Sender's stamp, ns.
    pub sent_ns: Option<u64>,
    /// When the agent received it, ns.
    pub received_ns: u64,
    /// When the control loop first used it, ns.
    pub applied_ns: u64,
}

/// One joint in a snapshot.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointSnapshot {
    /// Measured angle, rad.
    pub angle_rad: f64,
    /// Target, rad.
    pub desired_rad: f64,
    /// PID terms, rad/s.
    pub terms: PidTerms,
}

/// Timing statistics of the loop.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoopStats {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that started after the next deadline had already passed.
    pub overruns: u64,
    /// Median lateness of the wake-up behind its deadline, ns.
    pub lateness_p50_ns: u64,
    /// 99th percentile of the lateness, ns.
    pub lateness_p99_ns: u64,
    /// Largest lateness, ns.
    pub lateness_max_ns: u64,
    /// Inputs refused because the channel was full.
    pub inputs_dropped: u64,
    /// Whether the loop runs under a real-time scheduling policy (SCHED_FIFO); without the
    /// privilege it runs as a normal thread and a busy machine delays it by milliseconds.
    pub realtime: bool,
}

/// Everything the network side publishes about one tick, in fixed-size storage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    /// Tick number.
    pub seq: u64,
    /// When the tick ran, ns.
    pub stamp_ns: u64,
    /// Supervisor mode.
    pub mode: Mode,
    /// Modules in use.
    pub modules: usize,
    /// Module poses (ground truth when simulated, odometry on hardware).
    pub poses: [Isometry2<f64>; MAX_MODULES],
    /// Module body twists.
    pub twists: [Twist; MAX_MODULES],
    /// Measured wheel speeds, rad/s.
    pub wheel_rad_s: [WheelPair; MAX_MODULES],
    /// Commanded wheel speeds, rad/s.
    pub wheel_cmd_rad_s: [WheelPair; MAX_MODULES],
    /// Joints.
    pub joints: [JointSnapshot; MAX_MODULES - 1],
    /// Front command in force after clamping.
    pub cmd: Twist,
    /// Newest applied command.
    pub last_cmd: Option<AppliedCmd>,
    /// Whether the robot's own e-stop input is asserted.
    pub estop_input: bool,
    /// Loop timing.
    pub stats: LoopStats,
}

impl Default for Snapshot {
    fn default() -> Self {
        Self {
            seq: 0,
            stamp_ns: 0,
            mode: Mode::Idle,
            modules: 0,
            poses: [Isometry2::identity(); MAX_MODULES],
            twists: [Twist::default(); MAX_MODULES],
            wheel_rad_s: [WheelPair::default(); MAX_MODULES],
            wheel_cmd_rad_s: [WheelPair::default(); MAX_MODULES],
            joints: [JointSnapshot::default(); MAX_MODULES - 1],
            cmd: Twist::default(),
            last_cmd: None,
            estop_input: false,
            stats: LoopStats::default(),
        }
    }
}

/// Something that happened in the loop, for the `event` key.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopEvent {
    /// The mode changed at `stamp_ns`.
    Mode {
        /// Before.
        from: Mode,
        /// After.
        to: Mode,
        /// When, ns.
        stamp_ns: u64,
    },
    /// A fault appeared.
    Fault {
        /// What.
        reason: FaultReason,
        /// When, ns.
        stamp_ns: u64,
    },
    /// The robot's own e-stop input changed, or held a release off.
    EstopInput {
        /// What happened.
        change: EstopInputChange,
        /// When, ns.
        stamp_ns: u64,
    },
    /// Gains were applied.
    Gains {
        /// The new gains.
        gains: Gains,
        /// When, ns.
        stamp_ns: u64,
    },
}

/// What the robot's own e-stop input (see [`crate::plant::Reading::estop_input`]) did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstopInputChange {
    /// It was asserted: the loop latched an e-stop.
    Asserted,
    /// It is clear again; the latched e-stop holds until a release.
    Cleared,
    /// A release came while it was still asserted: the e-stop holds.
    ReleaseRefused,
}

impl EstopInputChange {
    /// A sentence for the event's detail.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Asserted => "engaged by the robot's own e-stop input",
            Self::Cleared => {
                "the robot's own e-stop input is clear again: the e-stop holds until released"
            }
            Self::ReleaseRefused => {
                "release refused: the robot's own e-stop input is still asserted"
            }
        }
    }
}

/// Why the loop faulted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultReason {
    /// The drive returned an error (link down, driver silent).
    Drive,
    /// A joint encoder read an angle outside the mechanical range or not a number.
    JointImplausible,
    /// A wheel encoder or IMU read not a number.
    SensorNotFinite,
}

impl FaultReason {
    /// A sentence for the event's detail.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Drive => "the drive failed or went silent",
            Self::JointImplausible => "a yaw-joint encoder reads outside the joint's range",
            Self::SensorNotFinite => "a wheel encoder or IMU reads not-a-number",
        }
    }
}

/// The network side's end of a running loop.
pub struct LoopHandle {
    inputs: SyncSender<(u64, Input)>,
    /// E-stops go through a channel of their own, so a flood of commands cannot crowd them out.
    estops: SyncSender<(u64, bool)>,
    /// Order of every input, so the loop applies e-stops and commands in the order they came
    /// (a command that came before a release must not resume the robot after it).
    order: Arrivals,
    inputs_dropped: Arc<AtomicU64>,
    /// Newest snapshot.
    pub snapshots: triple_buffer::Output<Snapshot>,
    /// Events, in order.
    pub events: Receiver<LoopEvent>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl LoopHandle {
    /// Hands an input to the loop without blocking; `false` if the loop is saturated or gone
    /// (counted as a dropped input).
    pub fn send(&self, input: Input) -> bool {
        let sent = self.offer(input);
        if !sent {
            self.inputs_dropped.fetch_add(1, Ordering::Relaxed);
        }
        sent
    }

    /// [`Self::send`] for a caller that tries again until the input is taken (an e-stop must
    /// never be lost): a refusal is not counted as a dropped input.
    pub fn offer(&self, input: Input) -> bool {
        self.offer_at(self.order.next(), input)
    }

    /// The orders to stamp inputs with where they arrive, for [`Self::send_at`] and
    /// [`Self::offer_at`].
    pub fn arrivals(&self) -> Arrivals {
        self.order.clone()
    }

    /// [`Self::send`] for an input whose order was taken when it arrived ([`Self::arrivals`]).
    pub fn send_at(&self, order: u64, input: Input) -> bool {
        let sent = self.offer_at(order, input);
        if !sent {
            self.inputs_dropped.fetch_add(1, Ordering::Relaxed);
        }
        sent
    }

    /// [`Self::offer`] for an input whose order was taken when it arrived.
    pub fn offer_at(&self, order: u64, input: Input) -> bool {
        match input {
            Input::Estop(engage) => self.estops.try_send((order, engage)).is_ok(),
            other => self.inputs.try_send((order, other)).is_ok(),
        }
    }

    /// Whether the loop's thread is still running (it ends only when asked to, or by a panic).
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Asks the loop to stop (it commands zero wheel speed first) and waits for it.
    pub fn shutdown(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("control loop thread panicked");
        }
    }
}

impl Drop for LoopHandle {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

/// Starts the control loop on its own thread at `params.control_hz`.
pub fn spawn(
    params: &Params,
    strategy: Strategy,
    drive: Box<dyn Drive>,
) -> std::io::Result<LoopHandle> {
    let (inputs, inbox) = sync_channel(CHANNEL_CAPACITY);
    let (estops, estop_inbox) = sync_channel(ESTOP_CAPACITY);
    let (event_tx, events) = sync_channel(CHANNEL_CAPACITY);
    let (writer, snapshots) = triple_buffer::triple_buffer(&Snapshot::default());
    let stop = Arc::new(AtomicBool::new(false));
    let inputs_dropped = Arc::new(AtomicU64::new(0));
    // A chain the controller cannot drive is refused before the thread starts.
    let controller = Controller::new(params, strategy, Isometry2::identity(), 0.0)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let core = LoopCore::new(params, controller, drive, SystemClock);
    let period = Duration::from_secs_f64(params.control_period_s());
    let mut runner = Runner::new(core, period, inputs_dropped.clone());
    let stop_flag = stop.clone();
    let thread = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            let inboxes = Inboxes {
                inputs: inbox,
                estops: estop_inbox,
                fence: std::cell::Cell::new(None),
            };
            let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                runner.run(&inboxes, writer, &event_tx, &stop_flag);
            }));
            if let Err(panic) = ran {
                // A panic mid-tick must not leave the last speeds on the motors: zero them
                // (the drive may panic again; then only the controller's watchdog is left),
                // then let the thread die as it would have, for the handle to see.
                let stopped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    runner.core.stop_wheels()
                }));
                if stopped.is_ok_and(|zeroed| zeroed) {
                    tracing::error!("control loop panicked; wheels commanded to zero");
                } else {
                    tracing::error!(
                        "control loop panicked and the drive refused the zero command; the motor \
                         controller's watchdog (100 ms without setpoints) must stop the wheels: \
                         check the robot"
                    );
                }
                std::panic::resume_unwind(panic);
            }
        })?;
    Ok(LoopHandle {
        inputs,
        estops,
        order: Arrivals(Arc::new(AtomicU64::new(0))),
        inputs_dropped,
        snapshots,
        events,
        stop,
        thread: Some(thread),
    })
}

/// The real-time side of a running loop, owned by its thread: deadlines, timing statistics and
/// the hand-offs around the [`LoopCore`].
struct Runner {
    core: LoopCore<SystemClock>,
    period: Duration,
    lateness: hdrhistogram::Histogram<u64>,
    inputs_dropped: Arc<AtomicU64>,
}

/// Inputs handed over before one tick, e-stops and the rest merged back into hand-off order (a
/// command that came before a release must not resume the robot after it, and one that came
/// after an e-stop must not move it before the e-stop takes hold).
struct Merged<'a> {
    estops: heapless::Deque<(u64, bool), ESTOP_CAPACITY>,
    estop_inbox: &'a Receiver<(u64, bool)>,
    inputs: &'a Receiver<(u64, Input)>,
    next: Option<(u64, Input)>,
    fence: &'a std::cell::Cell<Option<u64>>,
}

impl<'a> Merged<'a> {
    fn drain(inbox: &'a Inboxes) -> Self {
        let mut merged = Self {
            estops: heapless::Deque::new(),
            estop_inbox: &inbox.estops,
            inputs: &inbox.inputs,
            next: None,
            fence: &inbox.fence,
        };
        merged.take_estops();
        merged
    }

    /// Takes the e-stops handed over so far, as many as there is room for (the rest stay in
    /// their channel, in order, for the next call).
    fn take_estops(&mut self) {
        while !self.estops.is_full() {
            match self.estop_inbox.try_recv() {
                Ok(estop) => {
                    let _ = self.estops.push_back(estop);
                }
                Err(_) => break,
            }
        }
    }
}

impl Iterator for Merged<'_> {
    type Item = Input;

    fn next(&mut self) -> Option<Input> {
        loop {
            if self.next.is_none() {
                self.next = self.inputs.try_recv().ok();
            }
            if self.next.is_some() {
                // An e-stop handed over after the drain but before this input must still come
                // first: the link hands inputs over one at a time, so it is in its channel by
                // now.
                self.take_estops();
            }
            let estop_first = match (self.estops.front(), &self.next) {
                (Some(&(e, _)), Some((o, _))) => e < *o,
                (Some(_), None) => true,
                (None, Some(_)) => false,
                (None, None) => return None,
            };
            if estop_first {
                let (order, engage) = self.estops.pop_front()?;
                self.fence
                    .set(Some(self.fence.get().map_or(order, |f| f.max(order))));
                return Some(Input::Estop(engage));
            }
            let (order, input) = self.next.take()?;
            // A command that came before the newest e-stop or release, but was read after it
            // (the link reads its inboxes in either order), must not drive after it.
            if matches!(input, Input::Command { .. })
                && self.fence.get().is_some_and(|fence| order < fence)
            {
                continue;
            }
            return Some(input);
        }
    }
}

impl Runner {
    fn new(core: LoopCore<SystemClock>, period: Duration, inputs_dropped: Arc<AtomicU64>) -> Self {
        // 1 ns to 10 s at 3 significant digits: constant bounds that hdrhistogram accepts.
        let lateness = hdrhistogram::Histogram::new_with_bounds(1, 10_000_000_000, 3)
            .expect("constant histogram bounds are valid");
        Self {
            core,
            period,
            lateness,
            inputs_dropped,
        }
    }

    fn run(
        &mut self,
        inbox: &Inboxes,
        mut snapshots: triple_buffer::Input<Snapshot>,
        events: &SyncSender<LoopEvent>,
        stop: &AtomicBool,
    ) {
        self.core.snapshot_mut().stats.realtime = make_realtime();
        let period = self.period;
        let mut deadline = Instant::now() + period;
        while !stop.load(Ordering::Acquire) {
            // Events are best effort: a full channel never stalls the loop.
            self.core.tick(Merged::drain(inbox), |event| {
                let _ = events.try_send(event);
            });
            snapshots.write(*self.core.snapshot());
            // Absolute deadlines: the next tick is due one period after the last deadline, not
            // one period after now, so the loop does not drift.
            // Sleep to just before the deadline, then spin: the kernel's timer slack and the
            // VM's wake-up latency are 50-100 us, more than the jitter a 1 kHz loop can take.
            let now = Instant::now();
            if let Some(left) = deadline.checked_duration_since(now)
                && left > SPIN_BEFORE_DEADLINE
            {
                std::thread::sleep(left - SPIN_BEFORE_DEADLINE);
            }
            while Instant::now() < deadline {
                std::hint::spin_loop();
            }
            let woke = Instant::now();
            let late = woke.saturating_duration_since(deadline);
            let _ = self.lateness.record(late.as_nanos().max(1) as u64);
            deadline += period;
            let stats = &mut self.core.snapshot_mut().stats;
            if woke > deadline {
                stats.overruns += 1;
                deadline = woke + period;
            }
            stats.ticks += 1;
            if stats.ticks.is_multiple_of(100) {
                self.update_stats();
            }
        }
        // Shutdown: zero wheel speed before the thread ends.
        if !self.core.stop_wheels() {
            tracing::error!(
                "control loop: the final zero command failed (the drive refused it, or reported \
                 that it is not fit to drive); the motor controller's watchdog (100 ms without \
                 setpoints) must stop the wheels: check the robot"
            );
        }
    }

    fn update_stats(&mut self) {
        let s = &mut self.core.snapshot_mut().stats;
        s.lateness_p50_ns = self.lateness.value_at_quantile(0.5);
        s.lateness_p99_ns = self.lateness.value_at_quantile(0.99);
        s.lateness_max_ns = self.lateness.max();
        s.inputs_dropped = self.inputs_dropped.load(Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(seq: u64) -> Input {
        Input::Command {
            cmd: Twist::new(0.1, 0.0),
            source: Source::Teleop,
            seq: Some(seq),
            sent_ns: None,
            received_ns: 0,
            received_monotonic_ns: 0,
        }
    }

    /// What a tick takes, in order: `E`/`R` for an e-stop engaged/released, the command's seq.
    fn taken(merged: Merged<'_>) -> Vec<String> {
        merged
            .map(|input| match input {
                Input::Estop(true) => "E".to_owned(),
                Input::Estop(false) => "R".to_owned(),
                Input::Command { seq, .. } => format!("{}", seq.unwrap_or(0)),
                Input::Gains(_) => "G".to_owned(),
            })
            .collect()
    }

    /// The senders of a loop's two channels, and their receiving ends.
    type Channels = (SyncSender<(u64, Input)>, SyncSender<(u64, bool)>, Inboxes);

    fn inboxes() -> Channels {
        let (inputs, inbox) = sync_channel(CHANNEL_CAPACITY);
        let (estops, estop_inbox) = sync_channel(ESTOP_CAPACITY);
        let inboxes = Inboxes {
            inputs: inbox,
            estops: estop_inbox,
            fence: std::cell::Cell::new(None),
        };
        (inputs, estops, inboxes)
    }

    #[test]
    fn inputs_are_taken_in_hand_over_order_across_the_two_channels() {
        let (inputs, estops, inboxes) = inboxes();
        inputs.send((0, command(1))).expect("room");
        estops.send((1, true)).expect("room");
        estops.send((2, false)).expect("room");
        inputs.send((3, command(2))).expect("room");
        assert_eq!(taken(Merged::drain(&inboxes)), ["1", "E", "R", "2"]);
    }

    #[test]
    fn an_estop_handed_over_during_the_tick_still_comes_before_a_later_command() {
        let (inputs, estops, inboxes) = inboxes();
        let merged = Merged::drain(&inboxes);
        // Both arrive after the tick drained the e-stops, the e-stop first.
        estops.send((0, true)).expect("room");
        inputs.send((1, command(7))).expect("room");
        assert_eq!(taken(merged), ["E", "7"]);
    }

    #[test]
    fn a_command_that_came_before_a_release_read_after_it_does_not_drive_after_it() {
        let (inputs, estops, inboxes) = inboxes();
        // The release (order 6) is read first and applied in one tick; the command that came
        // before it (order 5) is read in the next.
        estops.send((6, false)).expect("room");
        assert_eq!(taken(Merged::drain(&inboxes)), ["R"]);
        inputs.send((5, command(1))).expect("room");
        inputs.send((7, command(2))).expect("room");
        assert_eq!(taken(Merged::drain(&inboxes)), ["2"]);
        // Within one tick, too.
        estops.send((9, false)).expect("room");
        inputs.send((8, command(3))).expect("room");
        assert_eq!(taken(Merged::drain(&inboxes)), ["3", "R"]);
    }

    #[test]
    fn more_estops_than_a_tick_holds_keep_their_order_before_a_command() {
        let (inputs, estops, inboxes) = inboxes();
        let merged = Merged::drain(&inboxes);
        let n = ESTOP_CAPACITY as u64;
        for order in 0..n {
            estops.send((order, order % 2 == 0)).expect("room");
        }
        inputs.send((n, command(9))).expect("room");
        let got = taken(merged);
        assert_eq!(got.len(), ESTOP_CAPACITY + 1);
        assert_eq!(got.last().map(String::as_str), Some("9"));
    }
}
