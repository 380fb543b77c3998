//! Payload layouts and fixed-point scaling of every message (version 1).
//!
//! Every quantity travels as a little-endian integer of a fixed unit (the `*_LSB_PER_*`
//! constants): 16 bits carry the whole useful range of each sensor with a resolution finer than
//! the sensor's, at half the bytes of `f32`, which is what lets 8-module telemetry run at 1 kHz
//! on a 2 Mbaud link; and the MCU needs no floating point to fill or read them.

use super::message::{
    Hello, HelloRequest, ModuleTelemetry, Setpoints, StatusFlags, Telemetry, WheelEnable,
};
use super::{Header, MAX_FRAME_BYTES, MIN_MODULES, Message, MessageType, ProtocolError};
use control::kinematics::WheelPair;
use control::params::MAX_MODULES;

/// Wheel speeds, setpoint and encoder: 1 LSB = 1 mrad/s, so `i16` spans +/-32.767 rad/s
/// (six times the 5.55 rad/s no-load speed) in steps of 0.05 mm/s at the wheel rim.
pub const WHEEL_SPEED_LSB_PER_RAD_S: f64 = 1_000.0;
/// IMU yaw rate: 1 LSB = 0.1 mrad/s, so `i16` spans +/-3.2767 rad/s (188 deg/s; the chain turns
/// at most about 2 rad/s) and rounding adds less than 0.003 deg/s to the odometry's heading drift.
pub const YAW_RATE_LSB_PER_RAD_S: f64 = 10_000.0;
/// Motor currents: 1 LSB = 1 mA, so `i16` spans +/-32.767 A (stall is about 9.7 A at 14.8 V).
pub const MOTOR_CURRENT_LSB_PER_A: f64 = 1_000.0;
/// Yaw-joint angles: 1 LSB = 0.1 mrad, so `i16` spans +/-3.2767 rad (more than +/-pi), finer
/// than a 14-bit joint encoder's 0.38 mrad.
pub const JOINT_ANGLE_LSB_PER_RAD: f64 = 10_000.0;
/// Supply voltage: 1 LSB = 1 mV, unsigned, so `u16` spans 0..65.535 V.
pub const SUPPLY_LSB_PER_V: f64 = 1_000.0;

/// Setpoints payload bytes for `modules` modules: count, enable mask, a pair of `i16` each.
pub const fn setpoints_payload_bytes(modules: usize) -> usize {
    1 + 2 + 4 * modules
}

/// Bytes of the telemetry payload before the per-module blocks: count, time, status, heartbeat,
/// setpoint echo, supply.
const TELEMETRY_FIXED_BYTES: usize = 1 + 4 + 2 + 2 + 2 + 2;
/// Bytes of one module's telemetry block: wheel speeds, yaw rate, motor currents.
const TELEMETRY_MODULE_BYTES: usize = 5 * 2;
/// Bytes of one joint's telemetry: its angle.
const TELEMETRY_JOINT_BYTES: usize = 2;

/// Telemetry payload bytes for `modules` modules (`11 + 12 * modules`).
pub const fn telemetry_payload_bytes(modules: usize) -> usize {
    TELEMETRY_FIXED_BYTES + TELEMETRY_MODULE_BYTES * modules + TELEMETRY_JOINT_BYTES * (modules - 1)
}

/// Hello payload bytes in version 1: the module count.
pub const HELLO_PAYLOAD_BYTES: usize = 1;

/// A frame being built, on the stack.
pub(super) struct FrameBuf(heapless::Vec<u8, MAX_FRAME_BYTES>);

impl FrameBuf {
    pub(super) const fn new() -> Self {
        Self(heapless::Vec::new())
    }

    pub(super) fn put(&mut self, bytes: &[u8]) -> Result<(), ProtocolError> {
        self.0
            .extend_from_slice(bytes)
            .map_err(|_| ProtocolError::FrameTooLong {
                max_bytes: MAX_FRAME_BYTES,
            })
    }

    pub(super) fn as_slice(&self) -> &[u8] {
        &self.0
    }

    fn put_u8(&mut self, value: u8) -> Result<(), ProtocolError> {
        self.put(&[value])
    }

    fn put_u16(&mut self, value: u16) -> Result<(), ProtocolError> {
        self.put(&value.to_le_bytes())
    }

    fn put_i16(&mut self, value: i16) -> Result<(), ProtocolError> {
        self.put(&value.to_le_bytes())
    }

    fn put_u32(&mut self, value: u32) -> Result<(), ProtocolError> {
        self.put(&value.to_le_bytes())
    }
}

/// Writes the payload of `message` (everything after the header).
pub(super) fn write_payload(message: &Message, out: &mut FrameBuf) -> Result<(), ProtocolError> {
    match message {
        Message::Setpoints(m) => write_setpoints(m, out),
        Message::HelloRequest(_) => Ok(()),
        Message::Telemetry(m) => write_telemetry(m, out),
        Message::Hello(m) => out.put_u8(module_count(m.modules)?),
    }
}

/// The module count as its wire byte, refused outside `2..=MAX_MODULES`.
fn module_count(modules: usize) -> Result<u8, ProtocolError> {
    if control::params::module_count_ok(modules) {
        u8::try_from(modules).map_err(|_| ProtocolError::BadModuleCount { modules })
    } else {
        Err(ProtocolError::BadModuleCount { modules })
    }
}

fn write_setpoints(m: &Setpoints, out: &mut FrameBuf) -> Result<(), ProtocolError> {
    let modules = m.wheel_rad_s.len();
    out.put_u8(module_count(modules)?)?;
    let mask = m.wheel_enable.bits();
    if mask & !WheelEnable::all(modules).bits() != 0 {
        return Err(ProtocolError::EnableBeyondModules { mask, modules });
    }
    out.put_u16(mask)?;
    for (index, w) in m.wheel_rad_s.iter().enumerate() {
        out.put_i16(setpoint_lsb("wheel_rad_s.right", index, w.right)?)?;
        out.put_i16(setpoint_lsb("wheel_rad_s.left", index, w.left)?)?;
    }
    Ok(())
}

/// A wheel-speed setpoint in wire units; a command that is not finite or does not fit is refused,
/// never clamped, since it means a bug upstream.
fn setpoint_lsb(field: &'static str, index: usize, value_rad_s: f64) -> Result<i16, ProtocolError> {
    if !value_rad_s.is_finite() {
        return Err(ProtocolError::NonFinite { field, index });
    }
    let lsb = (value_rad_s * WHEEL_SPEED_LSB_PER_RAD_S).round();
    if lsb < f64::from(i16::MIN) || lsb > f64::from(i16::MAX) {
        return Err(ProtocolError::OutOfRange {
            field,
            index,
            value: value_rad_s,
            min: f64::from(i16::MIN) / WHEEL_SPEED_LSB_PER_RAD_S,
            max: f64::from(i16::MAX) / WHEEL_SPEED_LSB_PER_RAD_S,
        });
    }
    Ok(lsb as i16)
}

/// A measurement in wire units, saturating at the field's limits as a sensor does; NaN is refused.
fn measured_i16(
    field: &'static str,
    index: usize,
    value: f64,
    lsb_per_unit: f64,
) -> Result<i16, ProtocolError> {
    if value.is_nan() {
        return Err(ProtocolError::NonFinite { field, index });
    }
    // `as` saturates a float outside the integer's range (and infinities) at its limits.
    Ok((value * lsb_per_unit).round() as i16)
}

/// As [`measured_i16`], for an unsigned field.
fn measured_u16(
    field: &'static str,
    index: usize,
    value: f64,
    lsb_per_unit: f64,
) -> Result<u16, ProtocolError> {
    if value.is_nan() {
        return Err(ProtocolError::NonFinite { field, index });
    }
    Ok((value * lsb_per_unit).round() as u16)
}

fn write_telemetry(m: &Telemetry, out: &mut FrameBuf) -> Result<(), ProtocolError> {
    let modules = m.modules.len();
    out.put_u8(module_count(modules)?)?;
    if m.joint_rad.len() + 1 != modules {
        return Err(ProtocolError::BadJointCount {
            joints: m.joint_rad.len(),
            modules,
        });
    }
    out.put_u32(m.mcu_time_us)?;
    out.put_u16(m.status.bits())?;
    out.put_u16(m.heartbeat)?;
    out.put_u16(m.last_setpoints_seq)?;
    out.put_u16(measured_u16("supply_v", 0, m.supply_v, SUPPLY_LSB_PER_V)?)?;
    for (index, module) in m.modules.iter().enumerate() {
        let w = module.wheel_rad_s;
        out.put_i16(measured_i16(
            "wheel_rad_s.right",
            index,
            w.right,
            WHEEL_SPEED_LSB_PER_RAD_S,
        )?)?;
        out.put_i16(measured_i16(
            "wheel_rad_s.left",
            index,
            w.left,
            WHEEL_SPEED_LSB_PER_RAD_S,
        )?)?;
        out.put_i16(measured_i16(
            "yaw_rate_rad_s",
            index,
            module.yaw_rate_rad_s,
            YAW_RATE_LSB_PER_RAD_S,
        )?)?;
        let i = module.motor_current_a;
        out.put_i16(measured_i16(
            "motor_current_a.right",
            index,
            i.right,
            MOTOR_CURRENT_LSB_PER_A,
        )?)?;
        out.put_i16(measured_i16(
            "motor_current_a.left",
            index,
            i.left,
            MOTOR_CURRENT_LSB_PER_A,
        )?)?;
    }
    for (index, &joint) in m.joint_rad.iter().enumerate() {
        out.put_i16(measured_i16(
            "joint_rad",
            index,
            joint,
            JOINT_ANGLE_LSB_PER_RAD,
        )?)?;
    }
    Ok(())
}

/// Reads little-endian fields off a payload whose length was already checked; running short
/// still yields an error, never a panic.
struct Reader<'a> {
    bytes: &'a [u8],
    error: ProtocolError,
}

impl<'a> Reader<'a> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], ProtocolError> {
        let (head, rest) = self
            .bytes
            .split_first_chunk::<N>()
            .ok_or_else(|| self.error.clone())?;
        self.bytes = rest;
        Ok(*head)
    }

    fn u16(&mut self) -> Result<u16, ProtocolError> {
        self.take().map(u16::from_le_bytes)
    }

    fn i16(&mut self) -> Result<i16, ProtocolError> {
        self.take().map(i16::from_le_bytes)
    }

    fn u32(&mut self) -> Result<u32, ProtocolError> {
        self.take().map(u32::from_le_bytes)
    }

    /// An `i16` field as a quantity in SI units.
    fn scaled(&mut self, lsb_per_unit: f64) -> Result<f64, ProtocolError> {
        self.i16().map(|lsb| f64::from(lsb) / lsb_per_unit)
    }

    /// A pair of `i16` fields (right, left) in SI units.
    fn pair(&mut self, lsb_per_unit: f64) -> Result<WheelPair, ProtocolError> {
        Ok(WheelPair {
            right: self.scaled(lsb_per_unit)?,
            left: self.scaled(lsb_per_unit)?,
        })
    }
}

/// The module count that opens a payload, checked against `2..=MAX_MODULES`.
fn read_module_count(message_type: MessageType, payload: &[u8]) -> Result<usize, ProtocolError> {
    let modules = usize::from(*payload.first().ok_or(ProtocolError::WrongLength {
        message_type,
        expected_bytes: 1,
        received_bytes: 0,
    })?);
    if (MIN_MODULES..=MAX_MODULES).contains(&modules) {
        Ok(modules)
    } else {
        Err(ProtocolError::BadModuleCount { modules })
    }
}

/// A reader over the payload after its module count, once its length is the expected one.
fn reader(
    message_type: MessageType,
    payload: &[u8],
    expected_bytes: usize,
) -> Result<Reader<'_>, ProtocolError> {
    let error = ProtocolError::WrongLength {
        message_type,
        expected_bytes,
        received_bytes: payload.len(),
    };
    if payload.len() != expected_bytes {
        return Err(error);
    }
    let bytes = payload.get(1..).unwrap_or_default();
    Ok(Reader { bytes, error })
}

/// Reads the payload of a frame whose header, CRC and version were checked.
pub(super) fn read_payload(
    header: Header,
    message_type: MessageType,
    payload: &[u8],
) -> Result<Message, ProtocolError> {
    let seq = header.seq;
    match message_type {
        MessageType::Setpoints => {
            let modules = read_module_count(message_type, payload)?;
            let mut r = reader(message_type, payload, setpoints_payload_bytes(modules))?;
            let mask = r.u16()?;
            if mask & !WheelEnable::all(modules).bits() != 0 {
                return Err(ProtocolError::EnableBeyondModules { mask, modules });
            }
            let mut wheel_rad_s = heapless::Vec::new();
            for _ in 0..modules {
                wheel_rad_s
                    .push(r.pair(WHEEL_SPEED_LSB_PER_RAD_S)?)
                    .map_err(|_| ProtocolError::BadModuleCount { modules })?;
            }
            Ok(Message::Setpoints(Setpoints {
                seq,
                wheel_rad_s,
                wheel_enable: WheelEnable::from_bits(mask),
            }))
        }
        MessageType::HelloRequest => {
            if !payload.is_empty() {
                return Err(ProtocolError::WrongLength {
                    message_type,
                    expected_bytes: 0,
                    received_bytes: payload.len(),
                });
            }
            Ok(Message::HelloRequest(HelloRequest { seq }))
        }
        MessageType::Telemetry => {
            let modules = read_module_count(message_type, payload)?;
            let mut r = reader(message_type, payload, telemetry_payload_bytes(modules))?;
            let mut m = Telemetry {
                seq,
                mcu_time_us: r.u32()?,
                status: StatusFlags::from_bits_retain(r.u16()?),
                heartbeat: r.u16()?,
                last_setpoints_seq: r.u16()?,
                supply_v: f64::from(r.u16()?) / SUPPLY_LSB_PER_V,
                ..Telemetry::default()
            };
            for _ in 0..modules {
                let module = ModuleTelemetry {
                    wheel_rad_s: r.pair(WHEEL_SPEED_LSB_PER_RAD_S)?,
                    yaw_rate_rad_s: r.scaled(YAW_RATE_LSB_PER_RAD_S)?,
                    motor_current_a: r.pair(MOTOR_CURRENT_LSB_PER_A)?,
                };
                m.modules
                    .push(module)
                    .map_err(|_| ProtocolError::BadModuleCount { modules })?;
            }
            for _ in 1..modules {
                let joint = r.scaled(JOINT_ANGLE_LSB_PER_RAD)?;
                m.joint_rad
                    .push(joint)
                    .map_err(|_| ProtocolError::BadModuleCount { modules })?;
            }
            Ok(Message::Telemetry(m))
        }
        MessageType::Hello => {
            let modules = read_module_count(message_type, payload)?;
            // A Hello of another version may carry more after the module count (its layout only
            // grows); one of this version must be exact.
            if header.version == super::PROTOCOL_VERSION && payload.len() != HELLO_PAYLOAD_BYTES {
                return Err(ProtocolError::WrongLength {
                    message_type,
                    expected_bytes: HELLO_PAYLOAD_BYTES,
                    received_bytes: payload.len(),
                });
            }
            Ok(Message::Hello(Hello {
                seq,
                protocol_version: header.version,
                modules,
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_lengths_follow_the_module_count() {
        // 1 count + 2 mask + 4 per module.
        assert_eq!(setpoints_payload_bytes(2), 11);
        assert_eq!(setpoints_payload_bytes(8), 35);
        // 13 fixed + 10 per module + 2 per joint.
        assert_eq!(telemetry_payload_bytes(2), 35);
        assert_eq!(telemetry_payload_bytes(8), 107);
    }

    #[test]
    fn setpoints_round_to_the_nearest_millirad_per_second() {
        assert_eq!(setpoint_lsb("w", 0, 1.2344), Ok(1234));
        assert_eq!(setpoint_lsb("w", 0, 1.2346), Ok(1235));
        assert_eq!(setpoint_lsb("w", 0, -0.0005), Ok(-1));
        assert_eq!(setpoint_lsb("w", 0, 32.767), Ok(i16::MAX));
        assert!(matches!(
            setpoint_lsb("w", 3, 32.768),
            Err(ProtocolError::OutOfRange { index: 3, .. })
        ));
        assert_eq!(
            setpoint_lsb("w", 1, f64::INFINITY),
            Err(ProtocolError::NonFinite {
                field: "w",
                index: 1
            })
        );
    }

    #[test]
    fn measurements_saturate_but_nan_is_refused() {
        assert_eq!(
            measured_i16("yaw", 0, 10.0, YAW_RATE_LSB_PER_RAD_S),
            Ok(i16::MAX)
        );
        assert_eq!(
            measured_i16("yaw", 0, f64::NEG_INFINITY, YAW_RATE_LSB_PER_RAD_S),
            Ok(i16::MIN)
        );
        assert_eq!(measured_u16("supply_v", 0, -1.0, SUPPLY_LSB_PER_V), Ok(0));
        assert!(measured_i16("yaw", 2, f64::NAN, 1.0).is_err());
    }
}
