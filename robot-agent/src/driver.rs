//! The hardware side: the motor-controller microcomputer behind the [`crate::plant::Drive`] trait.
//!
//! - [`protocol`]: the framed, CRC-checked, versioned serial protocol (`docs/serial-protocol.md`).
//! - [`serial`]: [`serial::SerialDrive`], the robot's real drive over a serial device.
//! - [`emulator`]: the MCU emulated on a pseudo-terminal, driven by a simulated plant
//!   (`robot-agent emulate-mcu`), so the hardware path is tested end to end without hardware.

pub mod emulator;
pub mod protocol;
pub mod serial;
