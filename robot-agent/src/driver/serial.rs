//! [`SerialDrive`]: the robot's real [`Drive`], speaking the serial protocol to its MCU.
//!
//! `docs/serial-protocol.md` is the contract; this is the host's side of it.
//!
//! - [`SerialDrive::open`] opens the device (a UART, a USB CDC port, or the slave of a
//!   pseudo-terminal such as the [emulator](super::emulator)'s) with `O_NONBLOCK | O_NOCTTY`,
//!   takes an exclusive `flock` on it (a second agent on the same port fails with
//!   [`SerialError::Busy`]; unlike `TIOCEXCL` the lock dies with the process, even when the
//!   other end keeps the terminal open, as the emulator does), sets it raw 8N1 with no flow
//!   control, throws away the input queued before it was opened, and does the start-up
//!   exchange on the caller's thread:
//!   a HelloRequest every 100 ms until a Hello arrives, whose version and module count must
//!   match ([`SerialError::VersionMismatch`], [`SerialError::ModuleMismatch`]).
//! - Two threads then own the port. `serial-rx` polls it (waking at least every 20 ms to check
//!   its stop flag), feeds a [`FrameDecoder`] and publishes the newest valid telemetry through a
//!   triple buffer; its counters live in atomics. `serial-tx` writes the setpoint frame it is
//!   handed through a one-frame mailbox: a new frame replaces one not yet written, so a port
//!   that stalls for a while resumes with the newest setpoints (the zero of a halt, say), never
//!   with stale ones. It ends when the mailbox closes, after writing the frame left in it, so
//!   the control loop's final zero setpoints still go out on shutdown.
//! - [`Drive::step`] never waits on the port: it validates and encodes the setpoints, posts
//!   them to the mailbox, copies the newest telemetry into the [`Reading`], and fails with
//!   [`DriveError::Link`] when the port failed, when no valid telemetry arrived for
//!   [`SerialConfig::telemetry_timeout`], when the MCU restarted (a Hello mid-session), or when
//!   the telemetry carries a fault flag. The control loop then halts (zero setpoints keep going
//!   out) and recovers by itself once the link is healthy again. A failed port stays failed:
//!   the drive does not reopen the device.
//!
//! `WATCHDOG_TRIPPED` is expected at start-up, before the MCU has seen any setpoints of this
//! session, so it counts as a fault only once [`SerialConfig::telemetry_timeout`] has passed
//! since the first setpoints were handed over (and since the last MCU restart).
//!
//! Port access uses `rustix` (termios, `poll`, and for the emulator the pty calls): its API is
//! safe, so the workspace's `unsafe_code = "forbid"` holds; it is already in the dependency
//! graph and needs no C library such as libudev; and `poll` with a timeout is what lets each
//! I/O thread notice its stop flag. The `serialport` crate would add a second layer (and its
//! own `nix`) over the same termios calls without the pty side the emulator needs.

use crate::control::kinematics::WheelPair;
use crate::driver::protocol::{
    FrameDecoder, Hello, HelloRequest, MAX_ENCODED_FRAME_BYTES, MIN_MODULES, Message,
    PROTOCOL_VERSION, ProtocolError, Setpoints, StatusFlags, Telemetry, encode,
};
use crate::params::{MAX_MODULES, Params};
use crate::plant::{Drive, DriveError, Reading, check_setpoints};
use rustix::event::{PollFd, PollFlags, Timespec};
use rustix::fs::{FlockOperation, Mode, OFlags};
use rustix::io::Errno;
use rustix::termios::{ControlModes, InputModes, OptionalActions, QueueSelector, SpecialCodeIndex};
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Default line rate, baud: the slowest that carries 8-module telemetry above the control rate
/// (the specification's section 1); ignored by USB CDC ports and pseudo-terminals.
pub const DEFAULT_BAUD: u32 = 921_600;

/// Default telemetry timeout: ten control periods at 100 Hz, the MCU's own watchdog time.
pub const DEFAULT_TELEMETRY_TIMEOUT: Duration = Duration::from_millis(100);

/// The MCU stops the motors after this long without valid setpoints (`docs/serial-protocol.md`).
pub const MCU_WATCHDOG: Duration = Duration::from_millis(100);

/// The slowest control rate the serial drive runs at: setpoints at least twice per
/// [`MCU_WATCHDOG`], so that one late tick does not stop the motors.
pub const MIN_CONTROL_HZ: f64 = 20.0;

/// Default time to wait for the MCU's Hello at open (twenty HelloRequests).
pub const DEFAULT_HELLO_TIMEOUT: Duration = Duration::from_secs(2);

/// Interval between HelloRequests at start-up (the specification's section 8).
pub const HELLO_RETRY: Duration = Duration::from_millis(100);

/// The longest the receive thread sleeps in `poll` before it looks at its stop flag again.
const POLL_INTERVAL: Duration = Duration::from_millis(20);

/// Bytes read from the port per call: several telemetry frames.
const READ_CHUNK_BYTES: usize = 1024;

/// One encoded, delimited frame on its way to the transmit thread (no heap).
type WireFrame = heapless::Vec<u8, { MAX_ENCODED_FRAME_BYTES + 2 }>;

/// The newest setpoint frame for the transmit thread: one slot, as the MCU only ever wants the
/// newest setpoints.
#[derive(Debug, Default)]
struct Mailbox {
    slot: Mutex<Slot>,
    posted: Condvar,
}

#[derive(Debug, Default)]
struct Slot {
    frame: Option<WireFrame>,
    closed: bool,
}

impl Mailbox {
    fn lock(&self) -> MutexGuard<'_, Slot> {
        // The slot is plain data: a panic elsewhere while it was held leaves it usable.
        self.slot.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Posts `frame`; whether it replaced one not yet written.
    fn post(&self, frame: WireFrame) -> bool {
        let replaced = self.lock().frame.replace(frame).is_some();
        self.posted.notify_one();
        replaced
    }

    /// No more frames: the transmit thread ends once the one left is written.
    fn close(&self) {
        self.lock().closed = true;
        self.posted.notify_one();
    }

    /// Waits for the next frame; `None` once closed and empty.
    fn take(&self) -> Option<WireFrame> {
        let mut slot = self.lock();
        loop {
            if let Some(frame) = slot.frame.take() {
                return Some(frame);
            }
            if slot.closed {
                return None;
            }
            slot = self
                .posted
                .wait(slot)
                .unwrap_or_else(PoisonError::into_inner);
        }
    }
}

/// How the port is driven.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialConfig {
    /// Line rate, baud (ignored by USB CDC ports and pseudo-terminals).
    pub baud: u32,
    /// No valid telemetry for this long and [`Drive::step`] fails.
    pub telemetry_timeout: Duration,
    /// How long [`SerialDrive::open`] waits for the MCU's Hello.
    pub hello_timeout: Duration,
}

impl Default for SerialConfig {
    fn default() -> Self {
        Self {
            baud: DEFAULT_BAUD,
            telemetry_timeout: DEFAULT_TELEMETRY_TIMEOUT,
            hello_timeout: DEFAULT_HELLO_TIMEOUT,
        }
    }
}

/// Why the serial drive could not start.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    /// The configured module count cannot travel in the protocol.
    #[error("module count {modules} outside {MIN_MODULES}..={MAX_MODULES}")]
    BadModuleCount {
        /// The configured count.
        modules: usize,
    },
    /// The control rate would send setpoints too seldom for the MCU's watchdog.
    #[error(
        "a control rate of {hz} Hz sends setpoints every {:.0} ms: the MCU's watchdog stops \
         the motors after {} ms without them, so the serial drive needs at least {} Hz",
        1e3 / hz,
        MCU_WATCHDOG.as_millis(),
        MIN_CONTROL_HZ
    )]
    ControlRateTooLow {
        /// The configured rate, Hz.
        hz: f64,
    },
    /// The device could not be opened.
    #[error("cannot open serial device {}", path.display())]
    Open {
        /// The device.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Another process (another agent) holds the device.
    #[error("serial device {} is in use by another process", path.display())]
    Busy {
        /// The device.
        path: PathBuf,
    },
    /// The device is not a terminal, or refused the raw 8N1 settings or the line rate.
    #[error("cannot configure serial device {}", path.display())]
    Configure {
        /// The device.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Reading or writing failed during the start-up exchange.
    #[error("serial device {}", path.display())]
    Io {
        /// The device.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The device hung up during the start-up exchange.
    #[error("serial device {} hung up", path.display())]
    HungUp {
        /// The device.
        path: PathBuf,
    },
    /// No Hello arrived in time.
    #[error("no Hello from the MCU on {} within {waited_ms} ms", path.display())]
    NoHello {
        /// The device.
        path: PathBuf,
        /// How long the drive waited, ms.
        waited_ms: u64,
    },
    /// The MCU speaks another protocol version; the host refuses to drive it.
    #[error("the MCU speaks protocol version {mcu}, this agent speaks version {host}")]
    VersionMismatch {
        /// The version in the MCU's Hello.
        mcu: u8,
        /// [`PROTOCOL_VERSION`].
        host: u8,
    },
    /// The MCU drives another number of modules than the configuration says.
    #[error("the MCU drives {mcu} modules, the configuration says {configured}")]
    ModuleMismatch {
        /// Modules in the MCU's Hello.
        mcu: usize,
        /// Modules configured.
        configured: usize,
    },
    /// A start-up frame could not be encoded.
    #[error("start-up frame")]
    Protocol(#[from] ProtocolError),
    /// An I/O thread could not be started.
    #[error("cannot start the serial I/O threads")]
    Thread(#[source] std::io::Error),
}

/// What the link has seen since [`SerialDrive::open`] (the decoder's counters include the
/// start-up exchange).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Frames decoded into a message.
    pub frames_ok: u64,
    /// Frames refused by the decoder (bad COBS, CRC, version, type, length).
    pub frames_corrupt: u64,
    /// Bytes the decoder discarded.
    pub bytes_dropped: u64,
    /// Valid telemetry frames taken.
    pub telemetry_frames: u64,
    /// Telemetry frames missing from the sequence numbers (lost or corrupt on the way).
    pub telemetry_lost: u64,
    /// Valid frames refused all the same: telemetry for another module count, or a message
    /// that only a host sends.
    pub frames_refused: u64,
    /// Setpoint frames written to the port.
    pub setpoints_sent: u64,
    /// Setpoint frames dropped: superseded by a newer one before the port took them, or not
    /// written within the write timeout.
    pub setpoints_dropped: u64,
    /// Hellos received after the start-up exchange (MCU restarts).
    pub mcu_restarts: u64,
    /// Time since the newest valid telemetry (since the Hello while none has arrived).
    pub telemetry_age: Duration,
    /// Status flags of the newest telemetry.
    pub status: StatusFlags,
    /// The MCU's `last_setpoints_seq` in the newest telemetry.
    pub last_setpoints_seq: u16,
}

/// State shared by the drive and its I/O threads.
#[derive(Debug, Default)]
struct Shared {
    /// Tells the receive thread to end.
    stop: AtomicBool,
    /// The port failed; the reason is in `failure`.
    failed: AtomicBool,
    failure: Mutex<Option<String>>,
    frames_ok: AtomicU64,
    frames_corrupt: AtomicU64,
    bytes_dropped: AtomicU64,
    telemetry_frames: AtomicU64,
    telemetry_lost: AtomicU64,
    frames_refused: AtomicU64,
    setpoints_sent: AtomicU64,
    setpoints_dropped: AtomicU64,
    mcu_restarts: AtomicU64,
    /// When the newest valid telemetry arrived, ns since the drive's epoch.
    last_telemetry_ns: AtomicU64,
    status_bits: AtomicU16,
    last_setpoints_seq: AtomicU16,
}

impl Shared {
    /// Records the first failure of the port; later ones are consequences of it.
    fn fail(&self, why: String) {
        let mut failure = self.failure.lock().unwrap_or_else(PoisonError::into_inner);
        if failure.is_none() {
            *failure = Some(why);
        }
        self.failed.store(true, Ordering::Release);
    }

    fn failure(&self) -> String {
        self.failure
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
            .unwrap_or_default()
    }
}

/// The newest telemetry, handed from the receive thread to `step`.
#[derive(Debug, Clone, Default)]
struct Latest {
    telemetry: Telemetry,
    /// Telemetry frames published so far: tells `step` whether this one is new.
    count: u64,
}

/// The hardware [`Drive`]: wheel setpoints out over a serial port, MCU telemetry back.
pub struct SerialDrive {
    path: PathBuf,
    modules: usize,
    config: SerialConfig,
    hello: Hello,
    epoch: Instant,
    /// Held so that the device, and its lock, stay open for as long as the drive, even after
    /// an I/O thread ended on a failure.
    _port: Arc<OwnedFd>,
    shared: Arc<Shared>,
    telemetry: triple_buffer::Output<Latest>,
    seen_telemetry: u64,
    seen_restarts: u64,
    status: StatusFlags,
    /// The newest telemetry's `heartbeat` (the MCU control loop's tick counter), and since when
    /// it has had that value: a heartbeat that stands still while telemetry arrives is a stuck
    /// control loop.
    heartbeat: Option<u16>,
    heartbeat_since: Instant,
    setpoints: Arc<Mailbox>,
    setpoints_seq: u16,
    /// Encoding buffer, reused so that a step does not allocate.
    scratch: Vec<u8>,
    /// Why the drive is unfit to drive now, and the error that says so, made when the fault
    /// began: a lasting fault's ticks allocate nothing.
    unfit: Option<(Unfit, DriveError)>,
    reading: Reading,
    /// Until when a `WATCHDOG_TRIPPED` flag is still the MCU's state from before this session's
    /// setpoints; `None` until the first setpoints are handed over.
    watchdog_grace_until: Option<Instant>,
    receiver: Option<JoinHandle<()>>,
    transmitter: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for SerialDrive {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialDrive")
            .field("path", &self.path)
            .field("modules", &self.modules)
            .field("hello", &self.hello)
            .finish_non_exhaustive()
    }
}

impl SerialDrive {
    /// Opens `path`, checks the MCU's Hello against `params.modules` and starts the I/O
    /// threads.
    pub fn open(path: &Path, params: &Params, config: SerialConfig) -> Result<Self, SerialError> {
        let modules = params.modules;
        if !crate::params::module_count_ok(modules) {
            return Err(SerialError::BadModuleCount { modules });
        }
        if params.control_hz.is_nan() || params.control_hz < MIN_CONTROL_HZ {
            return Err(SerialError::ControlRateTooLow {
                hz: params.control_hz,
            });
        }
        let path = path.to_path_buf();
        let port = rustix::fs::open(
            &path,
            OFlags::RDWR | OFlags::NOCTTY | OFlags::NONBLOCK | OFlags::CLOEXEC,
            Mode::empty(),
        )
        .map_err(|e| SerialError::Open {
            path: path.clone(),
            source: e.into(),
        })?;
        // Exclusive: a second agent on the same port would interleave its setpoints with ours.
        match rustix::fs::flock(&port, FlockOperation::NonBlockingLockExclusive) {
            Ok(()) => {}
            Err(Errno::WOULDBLOCK) => return Err(SerialError::Busy { path }),
            Err(e) => {
                return Err(SerialError::Open {
                    path,
                    source: e.into(),
                });
            }
        }
        let configure = |result: rustix::io::Result<()>| {
            result.map_err(|e| SerialError::Configure {
                path: path.clone(),
                source: e.into(),
            })
        };
        configure(configure_raw(&port, Some(config.baud)))?;
        // Whatever the MCU sent before we listened is stale.
        configure(rustix::termios::tcflush(&port, QueueSelector::IFlush))?;

        let mut decoder = FrameDecoder::new();
        let (hello, requests_sent) = handshake(&port, &path, &mut decoder, config.hello_timeout)?;
        if hello.protocol_version != PROTOCOL_VERSION {
            return Err(SerialError::VersionMismatch {
                mcu: hello.protocol_version,
                host: PROTOCOL_VERSION,
            });
        }
        if hello.modules != modules {
            return Err(SerialError::ModuleMismatch {
                mcu: hello.modules,
                configured: modules,
            });
        }

        let epoch = Instant::now();
        let port = Arc::new(port);
        let shared = Arc::new(Shared::default());
        let (latest_in, latest_out) = triple_buffer::triple_buffer(&Latest::default());
        let mailbox = Arc::new(Mailbox::default());
        let receiver = {
            let (port, shared) = (port.clone(), shared.clone());
            std::thread::Builder::new()
                .name("serial-rx".into())
                .spawn(move || {
                    Receive {
                        port,
                        decoder,
                        shared,
                        latest: latest_in,
                        modules,
                        epoch,
                        count: 0,
                        last_seq: None,
                        last_hello_seq: hello.seq,
                        answers_pending: requests_sent,
                    }
                    .run();
                })
                .map_err(SerialError::Thread)?
        };
        let transmitter = {
            let (port, shared, mailbox) = (port.clone(), shared.clone(), mailbox.clone());
            let write_timeout = config.telemetry_timeout;
            std::thread::Builder::new()
                .name("serial-tx".into())
                .spawn(move || transmit(&port, &mailbox, &shared, write_timeout))
        };
        let transmitter = match transmitter {
            Ok(t) => t,
            Err(e) => {
                shared.stop.store(true, Ordering::Release);
                if receiver.join().is_err() {
                    tracing::error!("serial-rx thread panicked");
                }
                return Err(SerialError::Thread(e));
            }
        };
        Ok(Self {
            path,
            modules,
            config,
            hello,
            epoch,
            _port: port,
            shared,
            telemetry: latest_out,
            seen_telemetry: 0,
            seen_restarts: 0,
            status: StatusFlags::empty(),
            heartbeat: None,
            heartbeat_since: Instant::now(),
            setpoints: mailbox,
            setpoints_seq: 0,
            scratch: Vec::with_capacity(MAX_ENCODED_FRAME_BYTES + 2),
            unfit: None,
            reading: Reading::zeroed(modules),
            watchdog_grace_until: None,
            receiver: Some(receiver),
            transmitter: Some(transmitter),
        })
    }

    /// The MCU's Hello from the start-up exchange.
    pub fn hello(&self) -> Hello {
        self.hello
    }

    /// The device this drive talks to.
    pub fn device_path(&self) -> &Path {
        &self.path
    }

    /// The settings the drive was opened with.
    pub fn config(&self) -> &SerialConfig {
        &self.config
    }

    /// The link's counters and the newest telemetry's age and status.
    pub fn stats(&self) -> LinkStats {
        let s = &self.shared;
        let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LinkStats {
            frames_ok: load(&s.frames_ok),
            frames_corrupt: load(&s.frames_corrupt),
            bytes_dropped: load(&s.bytes_dropped),
            telemetry_frames: load(&s.telemetry_frames),
            telemetry_lost: load(&s.telemetry_lost),
            frames_refused: load(&s.frames_refused),
            setpoints_sent: load(&s.setpoints_sent),
            setpoints_dropped: load(&s.setpoints_dropped),
            mcu_restarts: load(&s.mcu_restarts),
            telemetry_age: self.telemetry_age(),
            status: StatusFlags::from_bits_retain(s.status_bits.load(Ordering::Relaxed)),
            last_setpoints_seq: s.last_setpoints_seq.load(Ordering::Relaxed),
        }
    }

    fn telemetry_age(&self) -> Duration {
        let last_ns = self.shared.last_telemetry_ns.load(Ordering::Acquire);
        Duration::from_nanos(nanos_since(self.epoch).saturating_sub(last_ns))
    }

    /// Encodes the setpoints and hands them to the transmit thread without waiting.
    fn hand_over(&mut self, setpoints: &[WheelPair]) -> Result<(), DriveError> {
        let refused = |e: ProtocolError| DriveError::Step(format!("setpoints not sendable: {e}"));
        let message = Setpoints::all_enabled(self.setpoints_seq, setpoints).map_err(refused)?;
        self.scratch.clear();
        encode(&Message::Setpoints(message), &mut self.scratch).map_err(refused)?;
        let frame = WireFrame::from_slice(&self.scratch).map_err(|_| {
            refused(ProtocolError::FrameTooLong {
                max_bytes: MAX_ENCODED_FRAME_BYTES,
            })
        })?;
        self.setpoints_seq = self.setpoints_seq.wrapping_add(1);
        if self.setpoints.post(frame) {
            self.shared
                .setpoints_dropped
                .fetch_add(1, Ordering::Relaxed);
        }
        if !self.shared.failed.load(Ordering::Acquire)
            && self.transmitter.as_ref().is_none_or(|t| t.is_finished())
        {
            self.shared.fail("the transmit thread ended".into());
        }
        if self.watchdog_grace_until.is_none() {
            self.watchdog_grace_until = Some(Instant::now() + self.config.telemetry_timeout);
        }
        Ok(())
    }

    /// Copies the newest telemetry, if there is a new one, into the reading.
    fn take_telemetry(&mut self) {
        let latest = self.telemetry.read();
        if latest.count != self.seen_telemetry {
            self.seen_telemetry = latest.count;
            latest.telemetry.fill_reading(&mut self.reading);
            self.status = latest.telemetry.status;
            let heartbeat = latest.telemetry.heartbeat;
            if self.heartbeat != Some(heartbeat) {
                self.heartbeat = Some(heartbeat);
                self.heartbeat_since = Instant::now();
            }
        }
    }

    /// Whether the link and the MCU are fit to drive; the error of a fault that goes on is
    /// the one made when it began.
    fn health(&mut self) -> Result<(), DriveError> {
        let Some(unfit) = self.unfit_now() else {
            self.unfit = None;
            return Ok(());
        };
        if let Some((known, error)) = &self.unfit
            && *known == unfit
        {
            return Err(error.clone());
        }
        let error = DriveError::Link(self.describe(unfit).into());
        self.unfit = Some((unfit, error.clone()));
        Err(error)
    }

    /// Why the link or the MCU is unfit to drive now, if it is.
    fn unfit_now(&mut self) -> Option<Unfit> {
        if self.shared.failed.load(Ordering::Acquire) {
            return Some(Unfit::LinkFailed);
        }
        let restarts = self.shared.mcu_restarts.load(Ordering::Acquire);
        if restarts != self.seen_restarts {
            self.seen_restarts = restarts;
            // The restarted MCU's watchdog is tripped until our setpoints reach it again.
            self.watchdog_grace_until = None;
            self.heartbeat = None;
            self.heartbeat_since = Instant::now();
            return Some(Unfit::McuRestarted { restarts });
        }
        if self.telemetry_age() > self.config.telemetry_timeout {
            return Some(Unfit::Silent);
        }
        // Telemetry is fresh (above), so the MCU's control loop must be ticking: each frame
        // comes at most once a tick (protocol section 5.3).
        if self.heartbeat_since.elapsed() > self.config.telemetry_timeout {
            return Some(Unfit::Stuck);
        }
        let mut faults = self.status & StatusFlags::FAULTS;
        let in_grace = self
            .watchdog_grace_until
            .is_none_or(|until| Instant::now() < until);
        if in_grace {
            faults.remove(StatusFlags::WATCHDOG_TRIPPED);
        }
        (!faults.is_empty()).then_some(Unfit::Faults(faults))
    }

    /// `unfit` in words, as it stands when it begins.
    fn describe(&self, unfit: Unfit) -> String {
        let path = self.path.display();
        match unfit {
            Unfit::LinkFailed => format!("{path}: {}", self.shared.failure()),
            Unfit::McuRestarted { .. } => {
                format!("{path}: the MCU restarted (Hello mid-session)")
            }
            Unfit::Silent => format!(
                "{path}: no valid telemetry for {:.1} ms (timeout {} ms)",
                self.telemetry_age().as_secs_f64() * 1e3,
                self.config.telemetry_timeout.as_millis()
            ),
            Unfit::Stuck => format!(
                "{path}: the MCU's control loop is stuck: heartbeat {} unchanged for {:.1} ms \
                 while telemetry arrives",
                self.heartbeat
                    .map_or_else(|| "none".to_owned(), |h| h.to_string()),
                self.heartbeat_since.elapsed().as_secs_f64() * 1e3
            ),
            Unfit::Faults(faults) => format!("{path}: the MCU reports {faults:?}"),
        }
    }
}

/// Why the link or the MCU is unfit to drive, without the figures that change at every tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Unfit {
    /// An I/O thread ended on a failure (for good).
    LinkFailed,
    /// The MCU said Hello again mid-session (the `restarts`-th time): one tick's fault.
    McuRestarted { restarts: u64 },
    /// No valid telemetry within the timeout.
    Silent,
    /// Telemetry arrives, but its heartbeat stands still.
    Stuck,
    /// The MCU's status flags report these faults.
    Faults(StatusFlags),
}

impl Drive for SerialDrive {
    fn modules(&self) -> usize {
        self.modules
    }

    /// Takes the newest telemetry and, if the link and the MCU are fit to drive, hands
    /// `setpoints` to the transmit thread; if not, or if the setpoints themselves cannot go out
    /// (not finite, the wrong count, past the wire's range), it hands over zeros and fails, so
    /// that the MCU never keeps an earlier tick's speeds, nor gets this one's from a restarted,
    /// faulted or silent state. `dt_s` is not used (the MCU keeps its own time).
    fn step(&mut self, setpoints: &[WheelPair], _dt_s: f64) -> Result<(), DriveError> {
        self.take_telemetry();
        let sent = check_setpoints(setpoints, self.modules)
            .and_then(|()| self.health())
            .and_then(|()| self.hand_over(setpoints));
        if sent.is_err() {
            let zero = [WheelPair::default(); MAX_MODULES];
            // The failure is what the caller must hear; a zero that cannot go out changes
            // nothing.
            let _ = self.hand_over(&zero[..self.modules]);
        }
        sent
    }

    fn reading(&self) -> &Reading {
        &self.reading
    }
}

impl Drop for SerialDrive {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        // Closing the mailbox ends the transmit thread once it has written the last frame.
        self.setpoints.close();
        for (name, thread) in [
            ("serial-tx", self.transmitter.take()),
            ("serial-rx", self.receiver.take()),
        ] {
            if let Some(t) = thread
                && t.join().is_err()
            {
                tracing::error!("{name} thread panicked");
            }
        }
    }
}

/// Sets a terminal raw: 8 data bits, no parity, 1 stop bit, no flow control, no echo and no
/// byte translation, the receiver on and the modem lines ignored; at `baud` if given.
pub(crate) fn configure_raw<Fd: AsFd>(fd: &Fd, baud: Option<u32>) -> rustix::io::Result<()> {
    let mut t = rustix::termios::tcgetattr(fd)?;
    t.make_raw();
    // Software flow control would swallow the bytes 0x11 and 0x13 of our binary frames.
    t.input_modes
        .remove(InputModes::IXON | InputModes::IXOFF | InputModes::IXANY);
    t.control_modes
        .remove(ControlModes::CSTOPB | ControlModes::CRTSCTS);
    t.control_modes
        .insert(ControlModes::CLOCAL | ControlModes::CREAD);
    // A read returns whatever has arrived; the threads wait in poll, not in read.
    t.special_codes[SpecialCodeIndex::VMIN] = 1;
    t.special_codes[SpecialCodeIndex::VTIME] = 0;
    if let Some(baud) = baud {
        t.set_speed(baud)?;
    }
    rustix::termios::tcsetattr(fd, OptionalActions::Now, &t)
}

/// Waits until `fd` reports one of `events` (or an error or hang-up) or `timeout` passes;
/// returns what it reported (empty on timeout or interruption).
pub(crate) fn wait_for<Fd: AsFd>(
    fd: &Fd,
    events: PollFlags,
    timeout: Duration,
) -> std::io::Result<PollFlags> {
    let timeout = Timespec {
        tv_sec: i64::try_from(timeout.as_secs()).unwrap_or(i64::MAX),
        tv_nsec: timeout.subsec_nanos().into(),
    };
    let mut fds = [PollFd::new(fd, events)];
    match rustix::event::poll(&mut fds, Some(&timeout)) {
        Ok(_) => Ok(fds[0].revents()),
        Err(Errno::INTR) => Ok(PollFlags::empty()),
        Err(e) => Err(e.into()),
    }
}

/// Poll results that mean the device is gone.
pub(crate) const HANG_UP: PollFlags = PollFlags::HUP.union(PollFlags::ERR).union(PollFlags::NVAL);

/// Writes all of `bytes` to a non-blocking `fd`, waiting for room until `deadline`; `Ok(false)`
/// if the deadline passed first (the rest of the frame is not written, and the receiver drops
/// the part that was as a corrupt frame).
pub(crate) fn write_frame<Fd: AsFd>(
    fd: &Fd,
    bytes: &[u8],
    deadline: Instant,
) -> std::io::Result<bool> {
    let mut rest = bytes;
    while !rest.is_empty() {
        match rustix::io::write(fd, rest) {
            Ok(written) if written > 0 => rest = rest.get(written..).unwrap_or_default(),
            Ok(_) | Err(Errno::AGAIN) => {
                let now = Instant::now();
                if now >= deadline {
                    return Ok(false);
                }
                let ready = wait_for(fd, PollFlags::OUT, deadline - now)?;
                if ready.intersects(HANG_UP) && !ready.contains(PollFlags::OUT) {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::BrokenPipe,
                        "the device hung up",
                    ));
                }
            }
            Err(Errno::INTR) => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(true)
}

/// Nanoseconds since `epoch`.
fn nanos_since(epoch: Instant) -> u64 {
    u64::try_from(epoch.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// The start-up exchange: a HelloRequest every [`HELLO_RETRY`] until a Hello arrives; returns
/// it and the number of requests sent (each of which the MCU may still answer).
fn handshake(
    port: &OwnedFd,
    path: &Path,
    decoder: &mut FrameDecoder,
    timeout: Duration,
) -> Result<(Hello, u16), SerialError> {
    let io = |source: std::io::Error| SerialError::Io {
        path: path.to_path_buf(),
        source,
    };
    let start = Instant::now();
    let deadline = start + timeout;
    let mut next_request = start;
    let mut seq = 0u16;
    let mut frame = Vec::new();
    let mut buf = [0u8; READ_CHUNK_BYTES];
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Err(SerialError::NoHello {
                path: path.to_path_buf(),
                waited_ms: u64::try_from(timeout.as_millis()).unwrap_or(u64::MAX),
            });
        }
        if now >= next_request {
            frame.clear();
            encode(&Message::HelloRequest(HelloRequest { seq }), &mut frame)?;
            seq = seq.wrapping_add(1);
            // A request that cannot be written in time is simply retried.
            write_frame(port, &frame, deadline).map_err(io)?;
            next_request += HELLO_RETRY;
        }
        let wait = next_request
            .min(deadline)
            .saturating_duration_since(Instant::now());
        let ready = wait_for(port, PollFlags::IN, wait).map_err(io)?;
        if ready.contains(PollFlags::IN) {
            match rustix::io::read(port, &mut buf[..]) {
                Ok(0) => {
                    return Err(SerialError::HungUp {
                        path: path.to_path_buf(),
                    });
                }
                Ok(n) => decoder.push(buf.get(..n).unwrap_or_default()),
                Err(Errno::AGAIN | Errno::INTR) => {}
                Err(e) => return Err(io(e.into())),
            }
        } else if ready.intersects(HANG_UP) {
            return Err(SerialError::HungUp {
                path: path.to_path_buf(),
            });
        }
        // Telemetry before the Hello is the MCU running on: not ours to act on yet.
        while let Some(frame) = decoder.next_frame() {
            if let Ok(Message::Hello(hello)) = frame {
                return Ok((hello, seq));
            }
        }
    }
}

/// The receive thread's state.
struct Receive {
    port: Arc<OwnedFd>,
    decoder: FrameDecoder,
    shared: Arc<Shared>,
    latest: triple_buffer::Input<Latest>,
    modules: usize,
    epoch: Instant,
    count: u64,
    last_seq: Option<u16>,
    /// `seq` of the newest Hello.
    last_hello_seq: u16,
    /// Start-up HelloRequests the MCU may still answer.
    answers_pending: u16,
}

impl Receive {
    /// Reads and decodes until told to stop or the port fails.
    fn run(mut self) {
        // The drive counts the Hello as the first sign of life.
        self.shared
            .last_telemetry_ns
            .store(nanos_since(self.epoch), Ordering::Release);
        let mut buf = [0u8; READ_CHUNK_BYTES];
        while !self.shared.stop.load(Ordering::Acquire) {
            let ready = match wait_for(&*self.port, PollFlags::IN, POLL_INTERVAL) {
                Ok(ready) => ready,
                Err(e) => return self.shared.fail(format!("poll: {e}")),
            };
            if ready.is_empty() {
                continue;
            }
            // Bytes that arrived before a hang-up are still read first.
            match rustix::io::read(&*self.port, &mut buf[..]) {
                Ok(0) => return self.shared.fail("the device hung up".into()),
                Ok(n) => self.decoder.push(buf.get(..n).unwrap_or_default()),
                Err(Errno::AGAIN | Errno::INTR) => {
                    if ready.intersects(HANG_UP) {
                        return self.shared.fail("the device hung up".into());
                    }
                    continue;
                }
                Err(e) => return self.shared.fail(format!("read: {e}")),
            }
            while let Some(frame) = self.decoder.next_frame() {
                match frame {
                    Ok(Message::Telemetry(telemetry)) => self.take(telemetry),
                    Ok(Message::Hello(hello)) => {
                        if let Err(why) = self.restarted(hello) {
                            self.publish_counters();
                            return self.shared.fail(why);
                        }
                    }
                    Ok(Message::Setpoints(_) | Message::HelloRequest(_)) => {
                        self.shared.frames_refused.fetch_add(1, Ordering::Relaxed);
                    }
                    // Counted by the decoder; a corrupt frame costs only itself.
                    Err(_) => {}
                }
            }
            self.publish_counters();
        }
    }

    fn take(&mut self, telemetry: Telemetry) {
        let s = &self.shared;
        if telemetry.modules.len() != self.modules {
            s.frames_refused.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if let Some(previous) = self.last_seq {
            let missing = telemetry.seq.wrapping_sub(previous).wrapping_sub(1);
            s.telemetry_lost
                .fetch_add(u64::from(missing), Ordering::Relaxed);
        }
        self.last_seq = Some(telemetry.seq);
        s.status_bits
            .store(telemetry.status.bits(), Ordering::Relaxed);
        s.last_setpoints_seq
            .store(telemetry.last_setpoints_seq, Ordering::Relaxed);
        self.count += 1;
        self.latest.write(Latest {
            telemetry,
            count: self.count,
        });
        s.telemetry_frames.fetch_add(1, Ordering::Relaxed);
        s.last_telemetry_ns
            .store(nanos_since(self.epoch), Ordering::Release);
    }

    /// A Hello after the start-up exchange. If it continues the MCU's count of Hellos within
    /// the requests still unanswered, it is a late answer to one of them (the MCU may also have
    /// sent its boot Hello just after the port was flushed). Otherwise the MCU restarted and
    /// counts from zero again: the drive faults once, and an MCU that came back speaking another
    /// version or driving another chain fails the port for good.
    fn restarted(&mut self, hello: Hello) -> Result<(), String> {
        let ahead = hello.seq.wrapping_sub(self.last_hello_seq);
        self.last_hello_seq = hello.seq;
        if (1..=self.answers_pending).contains(&ahead)
            && hello.protocol_version == PROTOCOL_VERSION
            && hello.modules == self.modules
        {
            self.answers_pending -= ahead;
            return Ok(());
        }
        self.answers_pending = 0;
        if hello.protocol_version != PROTOCOL_VERSION || hello.modules != self.modules {
            return Err(format!(
                "the MCU restarted speaking protocol version {} for {} modules (expected {} and {})",
                hello.protocol_version, hello.modules, PROTOCOL_VERSION, self.modules
            ));
        }
        self.last_seq = None;
        self.shared.mcu_restarts.fetch_add(1, Ordering::Release);
        Ok(())
    }

    fn publish_counters(&self) {
        let stats = self.decoder.stats();
        let s = &self.shared;
        s.frames_ok.store(stats.frames_ok, Ordering::Relaxed);
        s.frames_corrupt
            .store(stats.frames_corrupt, Ordering::Relaxed);
        s.bytes_dropped
            .store(stats.bytes_dropped, Ordering::Relaxed);
    }
}

/// The transmit thread: writes each frame it receives, the newest when several are queued,
/// until the channel closes.
fn transmit(port: &OwnedFd, frames: &Mailbox, shared: &Shared, write_timeout: Duration) {
    while let Some(frame) = frames.take() {
        if shared.failed.load(Ordering::Acquire) {
            continue;
        }
        match write_frame(port, &frame, Instant::now() + write_timeout) {
            Ok(true) => {
                shared.setpoints_sent.fetch_add(1, Ordering::Relaxed);
            }
            Ok(false) => {
                shared.setpoints_dropped.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => shared.fail(format!("write: {e}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(byte: u8) -> WireFrame {
        WireFrame::from_slice(&[byte]).expect("fits")
    }

    #[test]
    fn the_mailbox_keeps_only_the_newest_frame_and_drains_before_it_closes() {
        let mailbox = Mailbox::default();
        assert!(!mailbox.post(frame(1)));
        // A stalled port: newer frames replace the unwritten one, never queue behind it.
        assert!(mailbox.post(frame(2)));
        assert!(mailbox.post(frame(3)));
        assert_eq!(mailbox.take(), Some(frame(3)));
        // The last frame posted before closing still goes out, then the thread ends.
        mailbox.post(frame(0));
        mailbox.close();
        assert_eq!(mailbox.take(), Some(frame(0)));
        assert_eq!(mailbox.take(), None);
    }

    #[test]
    fn a_waiting_transmitter_wakes_for_a_frame() {
        let mailbox = Arc::new(Mailbox::default());
        let taker = {
            let mailbox = mailbox.clone();
            std::thread::spawn(move || mailbox.take())
        };
        mailbox.post(frame(7));
        assert_eq!(taker.join().expect("no panic"), Some(frame(7)));
    }
}
