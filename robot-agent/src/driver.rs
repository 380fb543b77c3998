//! The hardware side: the motor-controller microcomputer behind the [`crate::plant::Drive`] trait.
//!
//! - [`protocol`]: the framed, CRC-checked, versioned serial protocol (`docs/serial-protocol.md`),
//!   its own crate (`motor-protocol`) so that the MCU side and the fuzz targets take it alone.
//! - [`serial`]: [`serial::SerialDrive`], the robot's real drive over a serial device.
//! - [`emulator`]: the MCU emulated on a pseudo-terminal, driven by a simulated plant
//!   (`robot-agent emulate-mcu`), so the hardware path is tested end to end without hardware.
//! - [`live_plant`]: [`live_plant::LivePlant`], a simulated plant stepped in real time, the drive
//!   of `robot-agent run --sim` (a stand-in for the robot that keeps pace with the clock).

pub mod emulator;
pub mod live_plant;
pub use motor_protocol as protocol;
pub mod serial;
