//! The pure control core: kinematics, desired joint angle, PID, follower laws, command shaping.

pub mod kinematics;
