//! The hardware side: the serial protocol to the motor-controller microcomputer.

pub mod protocol;
