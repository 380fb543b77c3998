//! The pure control core: kinematics, desired joint angle, PID, follower laws, command shaping,
//! odometry, and the controller that strings them together for a chain.
//!
//! Nothing here reads a clock, touches the network or allocates per step: every function takes
//! its state, its parameters and `dt`, and returns what it decided.

pub mod controller;
pub mod desired;
pub mod follower;
pub mod kinematics;
pub mod odometry;
pub mod path;
pub mod pid;
pub mod shaping;
