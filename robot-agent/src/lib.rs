//! The MSMR robot agent: the leader-follower control core, the plants it drives, and the
//! headless simulator that reproduces the paper's figures.
//!
//! Map:
//! - [`params`]: Table 1, gains and limits, loadable from TOML.
//! - [`control`]: the pure core (kinematics, desired joint angle, PID, follower laws, command
//!   shaping, odometry): functions of (state, params, dt), no I/O, no clock, no allocation.
//! - [`plant`]: the [`plant::Drive`] trait and the simulated plants behind it.

pub mod control;
pub mod params;
pub mod plant;
