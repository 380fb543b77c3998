//! The hardware side: the serial protocol to the motor-controller microcomputer.

pub mod emulator;
pub mod protocol;
pub mod serial;
