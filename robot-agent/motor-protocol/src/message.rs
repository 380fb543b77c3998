//! The protocol's messages in SI units, and their conversions from and to the agent's types.
//!
//! Per-module data lives in fixed-capacity vectors ([`heapless::Vec`] of [`MAX_MODULES`]), so a
//! message is built, sent and decoded without touching the heap; their length is the chain's
//! module count, checked against `2..=MAX_MODULES` when the message is encoded or decoded.

use super::{MIN_MODULES, ProtocolError};
use control::kinematics::WheelPair;
use control::params::MAX_MODULES;
use control::plant::Reading;

/// Most yaw joints a chain has.
pub const MAX_JOINTS: usize = MAX_MODULES - 1;

/// Host to MCU: the wheel-speed setpoints of every module, held by the MCU's speed loops until
/// the next setpoints or its 100 ms watchdog (which stops the motors).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Setpoints {
    /// Sequence number; the MCU echoes the last one it applied in [`Telemetry::last_setpoints_seq`].
    pub seq: u16,
    /// Wheel-speed setpoints, rad/s, one pair per module (front first); sent in 1 mrad/s steps.
    pub wheel_rad_s: heapless::Vec<WheelPair, MAX_MODULES>,
    /// Which motors are powered; a disabled wheel's setpoint is ignored.
    pub wheel_enable: WheelEnable,
}

impl Setpoints {
    /// Setpoints for one pair per module, with the given wheels enabled.
    pub fn new(
        seq: u16,
        wheel_rad_s: &[WheelPair],
        wheel_enable: WheelEnable,
    ) -> Result<Self, ProtocolError> {
        let modules = wheel_rad_s.len();
        if modules < MIN_MODULES {
            return Err(ProtocolError::BadModuleCount { modules });
        }
        let wheel_rad_s = heapless::Vec::from_slice(wheel_rad_s)
            .map_err(|_| ProtocolError::BadModuleCount { modules })?;
        Ok(Self {
            seq,
            wheel_rad_s,
            wheel_enable,
        })
    }

    /// Setpoints for one pair per module with every wheel enabled: what the control loop sends.
    pub fn all_enabled(seq: u16, wheel_rad_s: &[WheelPair]) -> Result<Self, ProtocolError> {
        Self::new(seq, wheel_rad_s, WheelEnable::all(wheel_rad_s.len()))
    }
}

/// One wheel of a module.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Wheel {
    /// The right wheel.
    Right,
    /// The left wheel.
    Left,
}

/// Which wheel motors are enabled: bit `2 i` is module `i`'s right wheel, bit `2 i + 1` its left.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct WheelEnable(u16);

impl WheelEnable {
    /// Every motor off.
    pub const NONE: Self = Self(0);

    /// Both wheels of the first `modules` modules enabled (at most [`MAX_MODULES`]).
    pub const fn all(modules: usize) -> Self {
        let wheels = if modules > MAX_MODULES {
            2 * MAX_MODULES
        } else {
            2 * modules
        };
        // 2 * MAX_MODULES = 16 wheels fill the u16 exactly.
        Self(((1u32 << wheels) - 1) as u16)
    }

    /// From the wire mask.
    pub const fn from_bits(bits: u16) -> Self {
        Self(bits)
    }

    /// The wire mask.
    pub const fn bits(self) -> u16 {
        self.0
    }

    const fn bit(module: usize, wheel: Wheel) -> u32 {
        let offset = match wheel {
            Wheel::Right => 0,
            Wheel::Left => 1,
        };
        1u32 << (2 * module + offset)
    }

    /// Whether a wheel is enabled (false for a module beyond [`MAX_MODULES`]).
    pub const fn is_enabled(self, module: usize, wheel: Wheel) -> bool {
        module < MAX_MODULES && (self.0 as u32) & Self::bit(module, wheel) != 0
    }

    /// Enables or disables a wheel; a module beyond [`MAX_MODULES`] is ignored.
    pub const fn with(self, module: usize, wheel: Wheel, enabled: bool) -> Self {
        if module >= MAX_MODULES {
            return self;
        }
        let bit = Self::bit(module, wheel) as u16;
        if enabled {
            Self(self.0 | bit)
        } else {
            Self(self.0 & !bit)
        }
    }
}

bitflags::bitflags! {
    /// The MCU's status word. Bits not named here are reserved: sent as zero, kept on decode.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct StatusFlags: u16 {
        /// The hardware emergency-stop input is asserted; the motors are off.
        const ESTOP_INPUT = 1 << 0;
        /// A motor driver reports a fault (over-current, over-temperature, bridge fault).
        const MOTOR_FAULT = 1 << 1;
        /// A wheel or joint encoder reads implausibly or not at all.
        const ENCODER_FAULT = 1 << 2;
        /// The supply is below the MCU's undervoltage threshold.
        const UNDERVOLTAGE = 1 << 3;
        /// No valid setpoints for 100 ms: the MCU stopped the motors. Cleared by the next valid
        /// setpoints.
        const WATCHDOG_TRIPPED = 1 << 4;
        /// An IMU does not answer or reports an error.
        const IMU_FAULT = 1 << 5;
    }
}

impl StatusFlags {
    /// The flags that mean the robot cannot drive as commanded.
    pub const FAULTS: Self = Self::ESTOP_INPUT
        .union(Self::MOTOR_FAULT)
        .union(Self::ENCODER_FAULT)
        .union(Self::UNDERVOLTAGE)
        .union(Self::WATCHDOG_TRIPPED)
        .union(Self::IMU_FAULT);

    /// Whether any fault flag is set.
    pub const fn has_fault(self) -> bool {
        self.intersects(Self::FAULTS)
    }
}

/// What one module's sensors report.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ModuleTelemetry {
    /// Wheel encoder speeds, rad/s (1 mrad/s steps).
    pub wheel_rad_s: WheelPair,
    /// IMU yaw rate, rad/s, counter-clockwise positive (0.1 mrad/s steps).
    pub yaw_rate_rad_s: f64,
    /// Motor currents, A (1 mA steps).
    pub motor_current_a: WheelPair,
}

/// MCU to host: every sensor of the chain, sampled at `mcu_time_us`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Telemetry {
    /// Sequence number of this telemetry frame (a gap means frames were lost).
    pub seq: u16,
    /// MCU clock at sampling, us, wrapping every 71.6 minutes.
    pub mcu_time_us: u32,
    /// Per-module sensors, front first; the length is the module count.
    pub modules: heapless::Vec<ModuleTelemetry, MAX_MODULES>,
    /// Yaw-joint encoder angles, rad (0.1 mrad steps), joint `i` behind module `i`:
    /// `theta_i - theta_{i+1}`; one fewer than the modules.
    pub joint_rad: heapless::Vec<f64, MAX_JOINTS>,
    /// Supply voltage, V (1 mV steps).
    pub supply_v: f64,
    /// Status and fault flags.
    pub status: StatusFlags,
    /// Sequence number of the last setpoints the MCU applied (round-trip and loss check).
    pub last_setpoints_seq: u16,
    /// The MCU's control-loop tick counter, wrapping: a value that stops advancing while frames
    /// still arrive means the control loop is stuck.
    pub heartbeat: u16,
}

impl Telemetry {
    /// Telemetry carrying a sensor reading (seq, time, status and counters zero: set them).
    /// Refuses a reading whose per-module vectors disagree in length or hold more than
    /// [`MAX_MODULES`] modules.
    pub fn from_reading(reading: &Reading) -> Result<Self, ProtocolError> {
        let modules = reading.wheel_rad_s.len();
        if !control::params::module_count_ok(modules)
            || reading.yaw_rate_rad_s.len() != modules
            || reading.motor_current_a.len() != modules
        {
            return Err(ProtocolError::BadModuleCount { modules });
        }
        if reading.joint_rad.len() + 1 != modules {
            return Err(ProtocolError::BadJointCount {
                joints: reading.joint_rad.len(),
                modules,
            });
        }
        let mut telemetry = Self {
            supply_v: reading.supply_v,
            ..Self::default()
        };
        for ((&wheel_rad_s, &yaw_rate_rad_s), &motor_current_a) in reading
            .wheel_rad_s
            .iter()
            .zip(&reading.yaw_rate_rad_s)
            .zip(&reading.motor_current_a)
        {
            let module = ModuleTelemetry {
                wheel_rad_s,
                yaw_rate_rad_s,
                motor_current_a,
            };
            telemetry
                .modules
                .push(module)
                .map_err(|_| ProtocolError::BadModuleCount { modules })?;
        }
        telemetry
            .joint_rad
            .extend_from_slice(&reading.joint_rad)
            .map_err(|_| ProtocolError::BadModuleCount { modules })?;
        Ok(telemetry)
    }

    /// Writes the sensor values into `reading`, resizing its vectors to the module count (no
    /// allocation once they have the capacity).
    pub fn fill_reading(&self, reading: &mut Reading) {
        reading.wheel_rad_s.clear();
        reading
            .wheel_rad_s
            .extend(self.modules.iter().map(|m| m.wheel_rad_s));
        reading.yaw_rate_rad_s.clear();
        reading
            .yaw_rate_rad_s
            .extend(self.modules.iter().map(|m| m.yaw_rate_rad_s));
        reading.motor_current_a.clear();
        reading
            .motor_current_a
            .extend(self.modules.iter().map(|m| m.motor_current_a));
        reading.joint_rad.clear();
        reading.joint_rad.extend_from_slice(&self.joint_rad);
        reading.supply_v = self.supply_v;
        reading.estop_input = self.status.contains(StatusFlags::ESTOP_INPUT);
    }
}

/// Host to MCU: asks the MCU to send its [`Hello`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HelloRequest {
    /// Sequence number.
    pub seq: u16,
}

/// MCU to host, at boot and on request: which protocol version it speaks and how many modules
/// it drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hello {
    /// Sequence number.
    pub seq: u16,
    /// The sender's protocol version (the frame header's version byte).
    pub protocol_version: u8,
    /// Modules the MCU drives, `2..=MAX_MODULES`.
    pub modules: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wheel_enable_bits_are_right_then_left_per_module() {
        let enable = WheelEnable::NONE
            .with(0, Wheel::Left, true)
            .with(2, Wheel::Right, true);
        // Module 0 left is bit 1, module 2 right is bit 4.
        assert_eq!(enable.bits(), 0b1_0010);
        assert!(enable.is_enabled(2, Wheel::Right) && !enable.is_enabled(2, Wheel::Left));
        assert_eq!(enable.with(0, Wheel::Left, false).bits(), 0b1_0000);
        assert_eq!(WheelEnable::all(3).bits(), 0b11_1111);
        assert_eq!(WheelEnable::all(MAX_MODULES).bits(), u16::MAX);
        assert_eq!(WheelEnable::all(MAX_MODULES + 1).bits(), u16::MAX);
        assert!(!WheelEnable::all(MAX_MODULES).is_enabled(MAX_MODULES, Wheel::Right));
    }

    #[test]
    fn setpoints_need_2_to_8_modules() {
        let pair = WheelPair::default();
        assert!(matches!(
            Setpoints::all_enabled(0, &[pair]),
            Err(ProtocolError::BadModuleCount { modules: 1 })
        ));
        assert!(matches!(
            Setpoints::all_enabled(0, &[pair; 9]),
            Err(ProtocolError::BadModuleCount { modules: 9 })
        ));
        assert_eq!(
            Setpoints::all_enabled(0, &[pair; 8]).map(|s| s.wheel_enable),
            Ok(WheelEnable::all(8))
        );
    }

    #[test]
    fn reading_round_trips_through_telemetry() {
        let mut reading = Reading::zeroed(3);
        reading.wheel_rad_s[1] = WheelPair {
            right: 1.5,
            left: -0.5,
        };
        reading.joint_rad[1] = 0.25;
        reading.yaw_rate_rad_s[2] = -0.1;
        reading.motor_current_a[0] = WheelPair {
            right: 0.7,
            left: 0.6,
        };
        reading.supply_v = 14.8;
        let telemetry = Telemetry::from_reading(&reading).expect("consistent reading");
        let mut back = Reading::zeroed(5);
        telemetry.fill_reading(&mut back);
        assert_eq!(back, reading);
    }

    #[test]
    fn inconsistent_reading_is_refused() {
        let mut reading = Reading::zeroed(3);
        reading.joint_rad.pop();
        assert!(matches!(
            Telemetry::from_reading(&reading),
            Err(ProtocolError::BadJointCount {
                joints: 1,
                modules: 3
            })
        ));
        assert!(Telemetry::from_reading(&Reading::zeroed(9)).is_err());
    }

    #[test]
    fn watchdog_and_estop_are_faults() {
        assert!(StatusFlags::WATCHDOG_TRIPPED.has_fault());
        assert!((StatusFlags::ESTOP_INPUT | StatusFlags::from_bits_retain(1 << 15)).has_fault());
        assert!(!StatusFlags::from_bits_retain(1 << 15).has_fault());
        assert!(!StatusFlags::empty().has_fault());
    }
}
