//! The MSMR robot agent: `robot-agent run` (the real-time loop over a drive, on Zenoh), the
//! hardware driver, and the headless simulator that reproduces the paper's figures.
//!
//! The control core and the plants are the `control` crate (re-exported here as [`control`],
//! [`params`], [`plant`], [`preview`]), the figures the `figure` crate ([`figure`]), and the
//! Zenoh plumbing shared with the server the `bus` crate.
//!
//! Map:
//! - [`driver`]: the hardware side: the serial protocol, [`driver::serial::SerialDrive`] and the
//!   MCU emulator on a pseudo-terminal.
//! - [`agent`], [`config`], [`link`]: `robot-agent run`: its typed configuration and the Zenoh
//!   side (state, events, liveliness, info; cmd, estop, gains in).
//! - [`runtime`]: the control loop: one tick ([`runtime::LoopCore`]: supervisor with watchdog,
//!   e-stop and faults, then the law and the drive) on an injected clock, and the real-time
//!   thread with its lock-free hand-offs to the network side.
//! - [`sim`], [`metrics`], [`report`], [`sim_log`], [`sim_output`], [`sweep`]: headless
//!   scenarios on the same tick, their metrics and output files (`run.mcap` with the session
//!   log's topics), and sweeps and gain searches over many of them.

/// The control core (the `control` crate).
pub use ::control;
/// Parameters: Table 1, gains and limits.
pub use ::control::params;
/// The drive trait and the simulated plants.
pub use ::control::plant;
/// Where the chain will go under a held command.
pub use ::control::preview;
/// Path figures and heat maps (the `figure` crate).
pub use ::figure;

pub mod agent;
pub mod config;
pub mod driver;
pub mod link;
pub mod metrics;
pub mod report;
pub mod runtime;
pub mod sim;
pub mod sim_log;
pub mod sim_output;
pub mod sweep;
