//! The MSMR robot agent: the leader-follower control core, the plants it drives, and the
//! headless simulator that reproduces the paper's figures.
//!
//! Map:
//! - [`params`]: Table 1, gains and limits, loadable from TOML.
//! - [`control`]: the pure core (kinematics, desired joint angle, PID, follower laws, command
//!   shaping, odometry, the chain controller): functions of (state, params, dt), no I/O, no
//!   clock, no allocation per step.
//! - [`plant`]: the [`plant::Drive`] trait and the simulated plants behind it.
//! - [`preview`]: where the chain will go under a held command, from a robot's state (pure).
//! - [`driver`]: the hardware side: the serial protocol, [`driver::serial::SerialDrive`] and the
//!   MCU emulator on a pseudo-terminal.
//! - [`agent`], [`config`], [`link`]: `robot-agent run`: its typed configuration and the Zenoh
//!   side (state, events, liveliness, info; cmd, estop, gains in).
//! - [`inbox`]: non-blocking, drop-oldest hand-offs from Zenoh subscribers to tasks.
//! - [`runtime`]: the real-time control loop (deadlines, supervisor: watchdog, e-stop,
//!   faults) and its lock-free hand-offs to the network side.
//! - [`shutdown`]: the signals that end the binaries cleanly.
//! - [`sim`], [`metrics`], [`report`], [`sim_log`]: headless scenarios, their metrics and output
//!   files (`run.mcap` with the session log's topics).

pub mod agent;
pub mod config;
pub mod control;
pub mod driver;
pub mod figure;
pub mod inbox;
pub mod link;
pub mod metrics;
pub mod params;
pub mod plant;
pub mod preview;
pub mod report;
pub mod runtime;
pub mod shutdown;
pub mod sim;
pub mod sim_log;
pub mod sim_output;
pub mod sweep;
