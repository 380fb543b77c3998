//! The binary serial protocol between the agent and the motor-controller microcomputer (MCU).
//!
//! Every frame on the wire is `0x00, COBS(header ‖ payload ‖ CRC), 0x00`:
//! - the header is four bytes, `version: u8, message_type: u8, seq: u16`;
//! - the payload is the message's fields, little-endian, fixed-point integers with their
//!   units in the names of the constants below (`*_LSB_PER_*`);
//! - the CRC is CRC-32/ISO-HDLC (the zlib/Ethernet CRC) of header and payload, little-endian;
//! - COBS removes every `0x00` from the frame, so `0x00` delimits frames and a receiver
//!   resynchronises at the next one after garbage or a lost byte.
//!
//! `docs/serial-protocol.md` is the byte-exact specification, with the versioning rules, the
//! rates and timeouts, and an example frame; this module implements it.
//!
//! Map:
//! - [`message`]: the messages ([`Setpoints`], [`HelloRequest`] host to MCU; [`Telemetry`],
//!   [`Hello`] MCU to host) and their conversions from and to the agent's types.
//! - `codec` (private): the payload layouts and the fixed-point scaling, whose constants are
//!   re-exported here.
//! - [`decoder`]: [`FrameDecoder`], the streaming decoder for bytes as a serial port delivers
//!   them.
//! - here: the header, the error type, [`encode`] and [`decode_frame`].

mod codec;
pub mod decoder;
pub mod message;

pub use codec::{
    HELLO_PAYLOAD_BYTES, JOINT_ANGLE_LSB_PER_RAD, MOTOR_CURRENT_LSB_PER_A, SUPPLY_LSB_PER_V,
    WHEEL_SPEED_LSB_PER_RAD_S, YAW_RATE_LSB_PER_RAD_S, setpoints_payload_bytes,
    telemetry_payload_bytes,
};
pub use decoder::{DecoderStats, FrameDecoder, INPUT_CAPACITY_BYTES};
pub use message::{
    Hello, HelloRequest, MAX_JOINTS, ModuleTelemetry, Setpoints, StatusFlags, Telemetry, Wheel,
    WheelEnable,
};

use control::params::MAX_MODULES;

/// The protocol version this implementation speaks (the header's first byte).
pub const PROTOCOL_VERSION: u8 = 1;

/// The frame delimiter: COBS guarantees it appears nowhere inside a frame.
pub const DELIMITER: u8 = 0x00;

/// Header length: version, message type, sequence number.
pub const HEADER_BYTES: usize = 4;

/// CRC length: CRC-32/ISO-HDLC, little-endian, after the payload.
pub const CRC_BYTES: usize = 4;

/// The largest frame (header, payload, CRC; before COBS) any version of the protocol may send.
/// Larger than any message of version 1 so that a newer version's frame is reported as a
/// version mismatch rather than as line noise.
pub const MAX_FRAME_BYTES: usize = 256;

// The largest message of this version (8-module telemetry) must fit the limit of all versions.
const _: () = assert!(
    HEADER_BYTES + codec::telemetry_payload_bytes(MAX_MODULES) + CRC_BYTES <= MAX_FRAME_BYTES
);

/// The largest COBS-encoded frame, without its delimiters.
pub const MAX_ENCODED_FRAME_BYTES: usize = cobs::max_encoding_length(MAX_FRAME_BYTES);

pub use control::params::MIN_MODULES;

/// The frame check: CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF),
/// the CRC of zlib and Ethernet, so that any tool (`zlib.crc32`) can check a captured frame.
pub const FRAME_CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The kinds of message, by their code in the header. Codes with the high bit set travel from
/// the MCU to the host, the others from the host to the MCU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageType {
    /// Host to MCU: wheel-speed setpoints and enables, at the control rate.
    Setpoints = 0x01,
    /// Host to MCU: asks the MCU to answer with its [`Hello`].
    HelloRequest = 0x02,
    /// MCU to host: sensor readings and status.
    Telemetry = 0x81,
    /// MCU to host: protocol version and module count, at boot and on request.
    Hello = 0x82,
}

impl MessageType {
    /// The message type of a header code, `None` for a code this version does not define.
    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            0x01 => Some(Self::Setpoints),
            0x02 => Some(Self::HelloRequest),
            0x81 => Some(Self::Telemetry),
            0x82 => Some(Self::Hello),
            _ => None,
        }
    }

    /// The header code.
    pub const fn code(self) -> u8 {
        self as u8
    }
}

/// The four bytes that open every frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Protocol version of the sender.
    pub version: u8,
    /// Message type code (see [`MessageType`]); kept raw so that an unknown code can be reported.
    pub message_type: u8,
    /// Sequence number: the sender counts its frames of each type, wrapping at 65535.
    pub seq: u16,
}

impl Header {
    /// The header's wire form.
    pub const fn to_bytes(self) -> [u8; HEADER_BYTES] {
        let seq = self.seq.to_le_bytes();
        [self.version, self.message_type, seq[0], seq[1]]
    }

    /// Reads a header from its wire form.
    pub const fn from_bytes(bytes: [u8; HEADER_BYTES]) -> Self {
        Self {
            version: bytes[0],
            message_type: bytes[1],
            seq: u16::from_le_bytes([bytes[2], bytes[3]]),
        }
    }
}

/// One message of the protocol, either direction.
#[derive(Debug, Clone, PartialEq)]
#[allow(
    clippy::large_enum_variant,
    reason = "telemetry stays inline so that decoding never allocates; 424 bytes per frame to move is nothing"
)]
pub enum Message {
    /// Host to MCU: wheel-speed setpoints.
    Setpoints(Setpoints),
    /// Host to MCU: asks for a [`Hello`].
    HelloRequest(HelloRequest),
    /// MCU to host: sensor readings and status.
    Telemetry(Telemetry),
    /// MCU to host: version and module count.
    Hello(Hello),
}

impl Message {
    /// The message's type code.
    pub const fn message_type(&self) -> MessageType {
        match self {
            Self::Setpoints(_) => MessageType::Setpoints,
            Self::HelloRequest(_) => MessageType::HelloRequest,
            Self::Telemetry(_) => MessageType::Telemetry,
            Self::Hello(_) => MessageType::Hello,
        }
    }

    /// The message's sequence number.
    pub const fn seq(&self) -> u16 {
        match self {
            Self::Setpoints(m) => m.seq,
            Self::HelloRequest(m) => m.seq,
            Self::Telemetry(m) => m.seq,
            Self::Hello(m) => m.seq,
        }
    }
}

impl From<Setpoints> for Message {
    fn from(m: Setpoints) -> Self {
        Self::Setpoints(m)
    }
}

impl From<HelloRequest> for Message {
    fn from(m: HelloRequest) -> Self {
        Self::HelloRequest(m)
    }
}

impl From<Telemetry> for Message {
    fn from(m: Telemetry) -> Self {
        Self::Telemetry(m)
    }
}

impl From<Hello> for Message {
    fn from(m: Hello) -> Self {
        Self::Hello(m)
    }
}

/// Why a frame was refused, received or about to be sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// The bytes between two delimiters are not a valid COBS encoding.
    #[error("frame is not valid COBS")]
    Cobs,
    /// The frame is shorter than a header and a CRC.
    #[error("frame of {len_bytes} bytes is shorter than header and CRC ({min_bytes} bytes)")]
    Truncated {
        /// Decoded length of the frame.
        len_bytes: usize,
        /// Header plus CRC.
        min_bytes: usize,
    },
    /// The frame is longer than any frame of the protocol; its bytes were dropped.
    #[error("frame longer than {max_bytes} bytes dropped")]
    FrameTooLong {
        /// The limit (encoded bytes for a received frame, decoded bytes for one being built).
        max_bytes: usize,
    },
    /// The CRC does not match the frame's header and payload.
    #[error("bad CRC: frame says {received:#010x}, bytes give {computed:#010x}")]
    BadCrc {
        /// The CRC carried by the frame.
        received: u32,
        /// The CRC of the received header and payload.
        computed: u32,
    },
    /// The sender speaks another protocol version.
    #[error("protocol version {received} received, this side speaks {supported}")]
    VersionMismatch {
        /// Version in the frame's header.
        received: u8,
        /// [`PROTOCOL_VERSION`].
        supported: u8,
    },
    /// The message type code is not defined by this protocol version.
    #[error("unknown message type {message_type:#04x}")]
    UnknownType {
        /// The code in the header.
        message_type: u8,
    },
    /// The payload length does not match its message type and module count.
    #[error("{message_type:?} payload of {received_bytes} bytes, expected {expected_bytes}")]
    WrongLength {
        /// The message type in the header.
        message_type: MessageType,
        /// Length the type and module count require.
        expected_bytes: usize,
        /// Length received.
        received_bytes: usize,
    },
    /// The module count is outside `2..=MAX_MODULES`.
    #[error("module count {modules} outside {MIN_MODULES}..={MAX_MODULES}")]
    BadModuleCount {
        /// The count in the frame or given to a constructor.
        modules: usize,
    },
    /// The joint angles of a telemetry message are not one fewer than its modules.
    #[error("{joints} joint angles for {modules} modules (expected modules - 1)")]
    BadJointCount {
        /// Joint angles given.
        joints: usize,
        /// Modules given.
        modules: usize,
    },
    /// A wheel-enable bit is set for a module the setpoints do not have.
    #[error("wheel enable mask {mask:#06x} has bits beyond {modules} modules")]
    EnableBeyondModules {
        /// The mask.
        mask: u16,
        /// Modules of the setpoints.
        modules: usize,
    },
    /// A value to be sent is NaN or infinite.
    #[error("{field}[{index}] is not finite")]
    NonFinite {
        /// The field, with its unit.
        field: &'static str,
        /// The module (or joint) it belongs to.
        index: usize,
    },
    /// A setpoint to be sent is outside what its wire field can carry.
    #[error("{field}[{index}] = {value} outside the wire range {min}..={max}")]
    OutOfRange {
        /// The field, with its unit.
        field: &'static str,
        /// The module it belongs to.
        index: usize,
        /// The value.
        value: f64,
        /// Smallest value the field carries.
        min: f64,
        /// Largest value the field carries.
        max: f64,
    },
    /// The decoder's input buffer overflowed because it was not drained; the oldest bytes were
    /// dropped.
    #[error("decoder input overflow: {dropped_bytes} bytes dropped")]
    InputOverflow {
        /// Bytes dropped.
        dropped_bytes: usize,
    },
}

/// Appends one delimited frame carrying `message` to `out`: `0x00`, the COBS-encoded frame,
/// `0x00`. The frame is built in a stack buffer, so `out` is the only allocation, and none
/// when it has room. On error `out` is left as it was.
///
/// Refuses (with [`ProtocolError::NonFinite`] or [`ProtocolError::OutOfRange`]) setpoints
/// that are not finite or do not fit their wire field; telemetry values beyond their field
/// saturate, as a sensor does, but NaN is refused. Also refuses inconsistent module counts.
pub fn encode(message: &Message, out: &mut Vec<u8>) -> Result<(), ProtocolError> {
    let mut frame = codec::FrameBuf::new();
    let version = match message {
        Message::Hello(hello) => hello.protocol_version,
        _ => PROTOCOL_VERSION,
    };
    let header = Header {
        version,
        message_type: message.message_type().code(),
        seq: message.seq(),
    };
    frame.put(&header.to_bytes())?;
    codec::write_payload(message, &mut frame)?;
    let crc = FRAME_CRC.checksum(frame.as_slice());
    frame.put(&crc.to_le_bytes())?;

    let bytes = frame.as_slice();
    out.reserve(cobs::max_encoding_length(bytes.len()) + 2);
    out.push(DELIMITER);
    let start = out.len();
    out.resize(start + cobs::max_encoding_length(bytes.len()), 0);
    // The destination was sized with `max_encoding_length`, so the encoder cannot run out of room.
    let encoded_len = cobs::encode(bytes, &mut out[start..]);
    out.truncate(start + encoded_len);
    out.push(DELIMITER);
    Ok(())
}

/// Decodes one frame: the COBS-encoded bytes between two delimiters (without them).
///
/// Checks, in order: COBS, length, CRC, version, type, payload length against the module count.
/// A [`Hello`] is decoded whatever its version (its layout is frozen, see the specification) so
/// that a host can tell which version the MCU speaks.
pub fn decode_frame(encoded: &[u8]) -> Result<Message, ProtocolError> {
    if encoded.len() > MAX_ENCODED_FRAME_BYTES {
        return Err(ProtocolError::FrameTooLong {
            max_bytes: MAX_ENCODED_FRAME_BYTES,
        });
    }
    let mut buf = [0u8; MAX_FRAME_BYTES];
    let len = match cobs::decode(encoded, &mut buf) {
        Ok(report) => report.frame_size(),
        Err(cobs::DecodeError::TargetBufTooSmall) => {
            return Err(ProtocolError::FrameTooLong {
                max_bytes: MAX_ENCODED_FRAME_BYTES,
            });
        }
        Err(_) => return Err(ProtocolError::Cobs),
    };
    let frame = buf.get(..len).ok_or(ProtocolError::Cobs)?;
    let min_bytes = HEADER_BYTES + CRC_BYTES;
    if frame.len() < min_bytes {
        return Err(ProtocolError::Truncated {
            len_bytes: frame.len(),
            min_bytes,
        });
    }
    let (body, crc_bytes) = frame.split_at(frame.len() - CRC_BYTES);
    let received = u32::from_le_bytes(first_array(crc_bytes).ok_or(ProtocolError::Cobs)?);
    let computed = FRAME_CRC.checksum(body);
    if received != computed {
        return Err(ProtocolError::BadCrc { received, computed });
    }
    let (header_bytes, payload) = body.split_at(HEADER_BYTES);
    let header = Header::from_bytes(first_array(header_bytes).ok_or(ProtocolError::Cobs)?);
    let message_type = MessageType::from_code(header.message_type);
    if header.version != PROTOCOL_VERSION && message_type != Some(MessageType::Hello) {
        return Err(ProtocolError::VersionMismatch {
            received: header.version,
            supported: PROTOCOL_VERSION,
        });
    }
    let message_type = message_type.ok_or(ProtocolError::UnknownType {
        message_type: header.message_type,
    })?;
    codec::read_payload(header, message_type, payload)
}

/// The first `N` bytes of a slice as an array.
fn first_array<const N: usize>(bytes: &[u8]) -> Option<[u8; N]> {
    bytes.first_chunk::<N>().copied()
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::kinematics::WheelPair;

    #[test]
    fn crc_is_iso_hdlc() {
        // The catalogue's check value for CRC-32/ISO-HDLC over "123456789".
        assert_eq!(FRAME_CRC.checksum(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn header_is_version_type_then_little_endian_seq() {
        let header = Header {
            version: 1,
            message_type: 0x81,
            seq: 0x1234,
        };
        assert_eq!(header.to_bytes(), [0x01, 0x81, 0x34, 0x12]);
        assert_eq!(Header::from_bytes(header.to_bytes()), header);
    }

    #[test]
    fn message_type_codes_round_trip() {
        for t in [
            MessageType::Setpoints,
            MessageType::HelloRequest,
            MessageType::Telemetry,
            MessageType::Hello,
        ] {
            assert_eq!(MessageType::from_code(t.code()), Some(t));
        }
        assert_eq!(MessageType::from_code(0x7F), None);
    }

    #[test]
    fn encoded_frame_is_delimited_and_zero_free_inside() {
        let wheels = [WheelPair {
            right: 1.0,
            left: 0.0,
        }; 3];
        let message = Message::Setpoints(Setpoints::all_enabled(0, &wheels).expect("3 modules"));
        let mut out = Vec::new();
        encode(&message, &mut out).expect("finite setpoints");
        assert_eq!(out.first(), Some(&DELIMITER));
        assert_eq!(out.last(), Some(&DELIMITER));
        let inner = &out[1..out.len() - 1];
        assert!(!inner.contains(&DELIMITER));
        assert_eq!(decode_frame(inner), Ok(message));
    }

    #[test]
    fn encode_error_leaves_output_untouched() {
        let wheels = [WheelPair {
            right: f64::NAN,
            left: 0.0,
        }; 2];
        let message = Message::Setpoints(Setpoints::all_enabled(0, &wheels).expect("2 modules"));
        let mut out = vec![0xAA];
        assert!(encode(&message, &mut out).is_err());
        assert_eq!(out, [0xAA]);
    }

    #[test]
    fn largest_version_1_frame_fits() {
        // Telemetry of 8 modules: 4 header + (13 + 10 * 8 + 2 * 7) payload + 4 CRC = 115 bytes.
        assert_eq!(
            HEADER_BYTES + codec::telemetry_payload_bytes(MAX_MODULES) + CRC_BYTES,
            115
        );
    }
}
