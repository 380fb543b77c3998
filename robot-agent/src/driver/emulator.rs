//! [`Emulator`]: the MCU's side of the serial protocol, with a simulated plant, behind a
//! pseudo-terminal.
//!
//! The emulator opens a pseudo-terminal pair and offers its slave device (`/dev/pts/N`) as the
//! robot's serial port: a [`SerialDrive`](super::serial::SerialDrive) pointed at it cannot tell
//! it from the motor controller. Its thread runs in real time at [`EmulatorConfig::tick_hz`]
//! (1 kHz by default), as the firmware's control loop would:
//! - it decodes what the host wrote; valid Setpoints for its module count are applied (a
//!   disabled wheel gets zero) and held; a HelloRequest is answered with a Hello;
//! - its watchdog zeroes every wheel after [`EmulatorConfig::watchdog`] (100 ms) without valid
//!   Setpoints and sets `WATCHDOG_TRIPPED` until the next ones;
//! - it steps the plant ([`plant::build`]) by the real time elapsed since the previous tick;
//! - at [`EmulatorConfig::telemetry_hz`] (200 Hz by default) it sends the plant's
//!   [`Reading`] as Telemetry, with its sequence number, clock, heartbeat, the last applied
//!   setpoints' `seq` and the status flags.
//!
//! It sends one Hello at boot, as the firmware does. It keeps its own descriptor of the slave
//! open, so that a host closing the port does not hang up the master: the next host can open
//! it again, and it finds its stale input flushed by [`SerialDrive::open`](super::serial::SerialDrive::open).
//! While no host reads, frames that do not fit the terminal's buffer are dropped, as a UART
//! with nobody listening would lose them.
//!
//! Fault injection for tests: [`Emulator::corrupt_every`] flips one byte of every Nth
//! telemetry frame, [`Emulator::set_silent`] cuts the link both ways (nothing sent, everything
//! received discarded, so the watchdog trips too), [`Emulator::set_status`] raises status flags,
//! [`Emulator::reboot`] restarts the MCU mid-session, and [`EmulatorConfig::protocol_version`]
//! makes it speak another version.

use super::protocol::{
    FrameDecoder, Hello, MIN_MODULES, Message, PROTOCOL_VERSION, StatusFlags, Telemetry, Wheel,
    encode,
};
use super::serial::{HANG_UP, configure_raw, wait_for, write_frame};
use crate::control::kinematics::WheelPair;
use crate::params::{MAX_MODULES, Params};
use crate::plant::{self, Drive, PlantKind, Reading};
use rustix::event::PollFlags;
use rustix::fs::{Mode, OFlags};
use rustix::io::Errno;
use rustix::pty::OpenptFlags;
use std::ffi::OsString;
use std::os::fd::OwnedFd;
use std::os::unix::ffi::OsStringExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The MCU's watchdog time (the specification's section 8).
pub const WATCHDOG: Duration = Duration::from_millis(100);

/// Default telemetry rate, Hz: twice the agent's control rate.
pub const DEFAULT_TELEMETRY_HZ: f64 = 200.0;

/// Default rate of the emulated control loop, Hz.
pub const DEFAULT_TICK_HZ: f64 = 1_000.0;

/// The longest real-time gap the plant is stepped over at once, s: after a longer stall of the
/// emulator's thread the simulated robot loses time rather than jumping.
const MAX_STEP_S: f64 = 0.05;

/// Bytes read from the master per call.
const READ_CHUNK_BYTES: usize = 1024;

/// How the emulated MCU behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// The simulated plant behind the MCU.
    pub plant: PlantKind,
    /// The robot (its `modules` is the MCU's module count).
    pub params: Params,
    /// Telemetry frames per second.
    pub telemetry_hz: f64,
    /// Control-loop ticks per second (setpoints read, watchdog checked, plant stepped).
    pub tick_hz: f64,
    /// No valid setpoints for this long and the wheels are stopped.
    pub watchdog: Duration,
    /// The protocol version in the Hello (another than [`PROTOCOL_VERSION`] to test a
    /// mismatched host).
    pub protocol_version: u8,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            plant: PlantKind::Kinematic,
            params: Params::default(),
            telemetry_hz: DEFAULT_TELEMETRY_HZ,
            tick_hz: DEFAULT_TICK_HZ,
            watchdog: WATCHDOG,
            protocol_version: PROTOCOL_VERSION,
        }
    }
}

/// Why the emulator could not start.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    /// The module count cannot travel in the protocol.
    #[error("module count {modules} outside {MIN_MODULES}..={MAX_MODULES}")]
    BadModuleCount {
        /// The configured count.
        modules: usize,
    },
    /// A rate is not a positive finite number, or the telemetry is faster than the loop.
    #[error("{field} = {value} Hz must be finite, > 0 and telemetry_hz <= tick_hz")]
    BadRate {
        /// The field.
        field: &'static str,
        /// Its value, Hz.
        value: f64,
    },
    /// The pseudo-terminal could not be opened or configured.
    #[error("cannot open a pseudo-terminal")]
    Pty(#[source] std::io::Error),
    /// The emulator's thread could not be started.
    #[error("cannot start the emulator thread")]
    Thread(#[source] std::io::Error),
}

/// What the emulated MCU has done, refreshed with every telemetry frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EmulatorStatus {
    /// Valid setpoints applied.
    pub setpoints_applied: u64,
    /// `seq` of the last applied setpoints.
    pub last_setpoints_seq: u16,
    /// The wheel speeds in force (after enables and watchdog), rad/s, one pair per module.
    pub applied_rad_s: Vec<WheelPair>,
    /// Whether the watchdog has stopped the wheels.
    pub watchdog_tripped: bool,
    /// Valid frames refused: setpoints for another module count, or messages only an MCU sends.
    pub frames_refused: u64,
    /// Received frames the decoder refused (corrupt, or another protocol version).
    pub frames_corrupt: u64,
    /// Telemetry frames written whole.
    pub telemetry_sent: u64,
    /// Telemetry frames deliberately corrupted ([`Emulator::corrupt_every`]).
    pub telemetry_corrupted: u64,
    /// Telemetry frames not written whole because the terminal's buffer was full.
    pub telemetry_unsent: u64,
    /// Hellos sent (at boot and in answer to HelloRequests).
    pub hellos_sent: u64,
    /// Plant steps that failed (reported as `MOTOR_FAULT`).
    pub plant_errors: u64,
    /// Why the newest failed plant step failed.
    pub plant_error: Option<String>,
    /// The newest sensor reading of the plant.
    pub reading: Reading,
    /// Emulated MCU time since boot, s.
    pub mcu_time_s: f64,
    /// Why the emulator stopped by itself, if it did.
    pub failure: Option<String>,
}

/// The knobs a test turns while the emulator runs.
#[derive(Debug, Default)]
struct Controls {
    stop: AtomicBool,
    corrupt_every: AtomicU32,
    silent: AtomicBool,
    injected_status: AtomicU16,
    reboot: AtomicBool,
    stuck: AtomicBool,
}

/// A running MCU emulator on a pseudo-terminal; stopped (and the terminal closed, which hangs
/// up the host's side) on [`Emulator::stop`] or drop.
#[derive(Debug)]
pub struct Emulator {
    device_path: PathBuf,
    controls: Arc<Controls>,
    status: Arc<Mutex<EmulatorStatus>>,
    thread: Option<JoinHandle<()>>,
}

impl Emulator {
    /// Opens a pseudo-terminal pair and starts the emulated MCU on its own thread.
    pub fn start(config: EmulatorConfig) -> Result<Self, EmulatorError> {
        let modules = config.params.modules;
        if !(MIN_MODULES..=MAX_MODULES).contains(&modules) {
            return Err(EmulatorError::BadModuleCount { modules });
        }
        for (field, value) in [
            ("tick_hz", config.tick_hz),
            ("telemetry_hz", config.telemetry_hz),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(EmulatorError::BadRate { field, value });
            }
        }
        // Telemetry goes out from the control loop, at most once a tick.
        if config.telemetry_hz > config.tick_hz {
            return Err(EmulatorError::BadRate {
                field: "telemetry_hz",
                value: config.telemetry_hz,
            });
        }
        let (master, slave, device_path) = open_pty().map_err(EmulatorError::Pty)?;
        let controls = Arc::new(Controls::default());
        let status = Arc::new(Mutex::new(EmulatorStatus {
            applied_rad_s: vec![WheelPair::default(); modules],
            watchdog_tripped: true,
            ..EmulatorStatus::default()
        }));
        let mcu = Mcu::new(config, master, slave, controls.clone(), status.clone());
        let thread = std::thread::Builder::new()
            .name("mcu-emulator".into())
            .spawn(move || mcu.run())
            .map_err(EmulatorError::Thread)?;
        Ok(Self {
            device_path,
            controls,
            status,
            thread: Some(thread),
        })
    }

    /// The slave device to open as the robot's serial port (`/dev/pts/N`).
    pub fn device_path(&self) -> &Path {
        &self.device_path
    }

    /// Flips one byte of every `nth` telemetry frame from now on (`0`: none).
    pub fn corrupt_every(&self, nth: u32) {
        self.controls.corrupt_every.store(nth, Ordering::Relaxed);
    }

    /// Cuts the link (`true`: nothing sent, everything received discarded) or restores it.
    pub fn set_silent(&self, silent: bool) {
        self.controls.silent.store(silent, Ordering::Relaxed);
    }

    /// Status flags raised in every telemetry frame from now on, besides the emulator's own
    /// (`WATCHDOG_TRIPPED`, and `MOTOR_FAULT` when the plant fails).
    pub fn set_status(&self, flags: StatusFlags) {
        self.controls
            .injected_status
            .store(flags.bits(), Ordering::Relaxed);
    }

    /// Freezes the control loop's `heartbeat` (`true`) while telemetry keeps going out, as a
    /// hung control loop would under telemetry that a timer or DMA still sends; or lets it
    /// count again.
    pub fn set_stuck(&self, stuck: bool) {
        self.controls.stuck.store(stuck, Ordering::Relaxed);
    }

    /// Restarts the emulated MCU, as a brown-out would: its setpoints, watchdog, clock and
    /// sequence numbers start again from boot and it sends its boot Hello; the plant (the
    /// robot itself) carries on. The counters in [`EmulatorStatus`] are the emulator's and keep
    /// counting.
    pub fn reboot(&self) {
        self.controls.reboot.store(true, Ordering::Release);
    }

    /// What the emulator has done so far.
    pub fn status(&self) -> EmulatorStatus {
        self.status
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// Whether the emulator's thread still runs (it ends by itself only on a terminal error).
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the emulator and closes the terminal; returns why it had stopped by itself, if it
    /// had.
    pub fn stop(mut self) -> Option<String> {
        self.stop_and_join();
        self.status().failure
    }

    fn stop_and_join(&mut self) {
        self.controls.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("mcu-emulator thread panicked");
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

/// Opens a pseudo-terminal pair: the master (non-blocking) and the slave, both raw, and the
/// slave's path.
fn open_pty() -> std::io::Result<(OwnedFd, OwnedFd, PathBuf)> {
    let master =
        rustix::pty::openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY | OpenptFlags::CLOEXEC)?;
    rustix::pty::grantpt(&master)?;
    rustix::pty::unlockpt(&master)?;
    let name = rustix::pty::ptsname(&master, Vec::new())?;
    let path = PathBuf::from(OsString::from_vec(name.into_bytes()));
    let slave = rustix::fs::open(
        &path,
        OFlags::RDWR | OFlags::NOCTTY | OFlags::NONBLOCK | OFlags::CLOEXEC,
        Mode::empty(),
    )?;
    // Raw from the start: in the default cooked mode the line discipline would echo the
    // telemetry back to the master and hold the host's input until a newline.
    configure_raw(&slave, None)?;
    let flags = rustix::fs::fcntl_getfl(&master)?;
    rustix::fs::fcntl_setfl(&master, flags | OFlags::NONBLOCK)?;
    Ok((master, slave, path))
}

/// The emulated MCU, owned by its thread.
struct Mcu {
    config: EmulatorConfig,
    modules: usize,
    master: OwnedFd,
    /// Held open so that the master never sees a hang-up between hosts.
    _slave: OwnedFd,
    plant: Box<dyn Drive>,
    decoder: FrameDecoder,
    controls: Arc<Controls>,
    shared_status: Arc<Mutex<EmulatorStatus>>,
    /// This thread's copy of the status, published with each telemetry frame.
    status: EmulatorStatus,
    applied: [WheelPair; MAX_MODULES],
    last_valid_setpoints: Option<Instant>,
    plant_failed: bool,
    telemetry_seq: u16,
    hello_seq: u16,
    heartbeat: u16,
    /// Telemetry frames built, for `corrupt_every`.
    telemetry_built: u64,
    boot: Instant,
    out: Vec<u8>,
}

impl Mcu {
    fn new(
        config: EmulatorConfig,
        master: OwnedFd,
        slave: OwnedFd,
        controls: Arc<Controls>,
        shared_status: Arc<Mutex<EmulatorStatus>>,
    ) -> Self {
        let modules = config.params.modules;
        let plant = plant::build(config.plant, &config.params, 0.0);
        let status = EmulatorStatus {
            applied_rad_s: vec![WheelPair::default(); modules],
            watchdog_tripped: true,
            reading: plant.reading().clone(),
            ..EmulatorStatus::default()
        };
        Self {
            config,
            modules,
            master,
            _slave: slave,
            plant,
            decoder: FrameDecoder::new(),
            controls,
            shared_status,
            status,
            applied: [WheelPair::default(); MAX_MODULES],
            last_valid_setpoints: None,
            plant_failed: false,
            telemetry_seq: 0,
            hello_seq: 0,
            heartbeat: 0,
            telemetry_built: 0,
            boot: Instant::now(),
            out: Vec::with_capacity(256),
        }
    }

    /// The control loop, on absolute deadlines, until told to stop or the terminal fails.
    fn run(mut self) {
        let tick = Duration::from_secs_f64(1.0 / self.config.tick_hz);
        let telemetry_period = Duration::from_secs_f64(1.0 / self.config.telemetry_hz);
        let mut next_tick = self.boot;
        let mut next_telemetry = self.boot;
        let mut last_step = self.boot;
        if let Err(why) = self.send_hello() {
            return self.fail(why);
        }
        while !self.controls.stop.load(Ordering::Acquire) {
            let now = Instant::now();
            if self.controls.reboot.swap(false, Ordering::AcqRel) {
                self.boot = now;
                next_telemetry = now;
                self.applied.fill(WheelPair::default());
                self.last_valid_setpoints = None;
                self.telemetry_seq = 0;
                self.hello_seq = 0;
                self.heartbeat = 0;
                if let Err(why) = self.send_hello() {
                    return self.fail(why);
                }
            }
            if let Err(why) = self.receive(now) {
                return self.fail(why);
            }
            self.watchdog(now);
            let dt_s = (now - last_step).as_secs_f64().min(MAX_STEP_S);
            last_step = now;
            match self.plant.step(&self.applied[..self.modules], dt_s) {
                Ok(()) => self.plant_failed = false,
                Err(e) => {
                    self.plant_failed = true;
                    self.status.plant_errors += 1;
                    self.status.plant_error = Some(e.to_string());
                }
            }
            if !self.controls.stuck.load(Ordering::Relaxed) {
                self.heartbeat = self.heartbeat.wrapping_add(1);
            }
            if now >= next_telemetry {
                if let Err(why) = self.send_telemetry(now) {
                    return self.fail(why);
                }
                self.publish(now);
                next_telemetry += telemetry_period;
                if next_telemetry < now {
                    next_telemetry = now + telemetry_period;
                }
            }
            next_tick += tick;
            let now = Instant::now();
            if next_tick > now {
                std::thread::sleep(next_tick - now);
            } else {
                // Overrun: start again from now rather than racing to catch up.
                next_tick = now;
            }
        }
    }

    fn fail(&mut self, why: String) {
        self.status.failure = Some(why);
        self.publish(Instant::now());
    }

    fn publish(&mut self, now: Instant) {
        let watchdog_tripped = self.is_watchdog_tripped(now);
        let s = &mut self.status;
        s.applied_rad_s.clear();
        s.applied_rad_s
            .extend_from_slice(&self.applied[..self.modules]);
        s.watchdog_tripped = watchdog_tripped;
        s.frames_corrupt = self.decoder.stats().frames_corrupt;
        s.reading.clone_from(self.plant.reading());
        s.mcu_time_s = (now - self.boot).as_secs_f64();
        self.shared_status
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone_from(s);
    }

    fn is_watchdog_tripped(&self, now: Instant) -> bool {
        self.last_valid_setpoints
            .is_none_or(|at| now.saturating_duration_since(at) > self.config.watchdog)
    }

    fn watchdog(&mut self, now: Instant) {
        if self.is_watchdog_tripped(now) {
            // Zero speed, held by the speed loops: a crawler on a steel wall must not coast.
            self.applied.fill(WheelPair::default());
        }
    }

    /// Reads what the host wrote and acts on every valid frame.
    fn receive(&mut self, now: Instant) -> Result<(), String> {
        let silent = self.controls.silent.load(Ordering::Relaxed);
        let mut buf = [0u8; READ_CHUNK_BYTES];
        loop {
            match rustix::io::read(&self.master, &mut buf[..]) {
                Ok(0) | Err(Errno::AGAIN) => break,
                // A cut link: the bytes never arrive.
                Ok(_) if silent => {}
                Ok(n) => self.decoder.push(buf.get(..n).unwrap_or_default()),
                Err(Errno::INTR) => {}
                Err(e) => return Err(format!("reading the pseudo-terminal: {e}")),
            }
        }
        while let Some(frame) = self.decoder.next_frame() {
            match frame {
                Ok(Message::Setpoints(setpoints)) => {
                    if setpoints.wheel_rad_s.len() != self.modules {
                        // Refused like a corrupt frame: it does not feed the watchdog.
                        self.status.frames_refused += 1;
                        continue;
                    }
                    let enable = setpoints.wheel_enable;
                    for (k, (applied, wanted)) in self
                        .applied
                        .iter_mut()
                        .zip(&setpoints.wheel_rad_s)
                        .enumerate()
                    {
                        let or_zero = |on: bool, value: f64| if on { value } else { 0.0 };
                        *applied = WheelPair {
                            right: or_zero(enable.is_enabled(k, Wheel::Right), wanted.right),
                            left: or_zero(enable.is_enabled(k, Wheel::Left), wanted.left),
                        };
                    }
                    self.last_valid_setpoints = Some(now);
                    self.status.setpoints_applied += 1;
                    self.status.last_setpoints_seq = setpoints.seq;
                }
                Ok(Message::HelloRequest(_)) => self.send_hello()?,
                Ok(Message::Telemetry(_) | Message::Hello(_)) => self.status.frames_refused += 1,
                // Counted by the decoder.
                Err(_) => {}
            }
        }
        Ok(())
    }

    fn send_hello(&mut self) -> Result<(), String> {
        let hello = Hello {
            seq: self.hello_seq,
            protocol_version: self.config.protocol_version,
            modules: self.modules,
        };
        self.hello_seq = self.hello_seq.wrapping_add(1);
        self.out.clear();
        encode(&Message::Hello(hello), &mut self.out).map_err(|e| format!("Hello: {e}"))?;
        if self.write_out()? {
            self.status.hellos_sent += 1;
        }
        Ok(())
    }

    fn send_telemetry(&mut self, now: Instant) -> Result<(), String> {
        let mut status =
            StatusFlags::from_bits_retain(self.controls.injected_status.load(Ordering::Relaxed));
        if self.is_watchdog_tripped(now) {
            status |= StatusFlags::WATCHDOG_TRIPPED;
        }
        if self.plant_failed {
            status |= StatusFlags::MOTOR_FAULT;
        }
        let mut telemetry = match Telemetry::from_reading(self.plant.reading()) {
            Ok(t) => t,
            Err(e) => return Err(format!("the plant's reading does not fit telemetry: {e}")),
        };
        telemetry.seq = self.telemetry_seq;
        // The MCU's microsecond clock wraps every 71.6 minutes: keep the low 32 bits.
        telemetry.mcu_time_us = (now - self.boot).as_micros() as u32;
        telemetry.status = status;
        telemetry.heartbeat = self.heartbeat;
        telemetry.last_setpoints_seq = self.status.last_setpoints_seq;
        self.telemetry_seq = self.telemetry_seq.wrapping_add(1);
        self.out.clear();
        if let Err(e) = encode(&Message::Telemetry(telemetry), &mut self.out) {
            // A NaN from the plant: an encoder that reads nothing sends nothing.
            self.status.plant_errors += 1;
            return Err(format!("telemetry: {e}"));
        }
        if self.controls.silent.load(Ordering::Relaxed) {
            return Ok(());
        }
        self.telemetry_built += 1;
        let nth = u64::from(self.controls.corrupt_every.load(Ordering::Relaxed));
        if nth > 0 && self.telemetry_built.is_multiple_of(nth) {
            corrupt(&mut self.out);
            self.status.telemetry_corrupted += 1;
        }
        if self.write_out()? {
            self.status.telemetry_sent += 1;
        } else {
            self.status.telemetry_unsent += 1;
        }
        Ok(())
    }

    /// Writes `out` without waiting: `Ok(false)` if the terminal had no room for all of it.
    fn write_out(&mut self) -> Result<bool, String> {
        if self.controls.silent.load(Ordering::Relaxed) {
            return Ok(false);
        }
        // A deadline of now: a full buffer drops the frame rather than stall the control loop.
        match write_frame(&self.master, &self.out, Instant::now()) {
            Ok(whole) => Ok(whole),
            Err(e) => {
                let gone = wait_for(&self.master, PollFlags::empty(), Duration::ZERO)
                    .is_ok_and(|r| r.intersects(HANG_UP));
                Err(format!(
                    "writing the pseudo-terminal{}: {e}",
                    if gone { " (hung up)" } else { "" }
                ))
            }
        }
    }
}

/// Flips one byte in the middle of an encoded frame (never a delimiter, never into one), so
/// that the receiver sees exactly one corrupt frame.
fn corrupt(frame: &mut [u8]) {
    let middle = frame.len() / 2;
    if let Some(byte) = frame.get_mut(middle) {
        let flipped = *byte ^ 0x55;
        *byte = if flipped == 0 { *byte ^ 0xAA } else { flipped };
    }
}
