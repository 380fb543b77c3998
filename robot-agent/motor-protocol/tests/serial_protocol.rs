//! The serial protocol against its specification (`docs/serial-protocol.md`): golden frames,
//! round trips of every message, corrupt frames, garbage and arbitrary chunking, bounded memory.
//!
//! Hand-made frames are built here with the `cobs` and `crc` crates directly, not with the
//! protocol's encoder, so that they test the decoder against the specification.

#[cfg(debug_assertions)]
use assert_no_alloc::{AllocDisabler, assert_no_alloc};
use control::kinematics::WheelPair;
use control::plant::Reading;
use motor_protocol::{
    DecoderStats, FrameDecoder, Hello, HelloRequest, INPUT_CAPACITY_BYTES, JOINT_ANGLE_LSB_PER_RAD,
    MAX_ENCODED_FRAME_BYTES, MOTOR_CURRENT_LSB_PER_A, Message, MessageType, ModuleTelemetry,
    PROTOCOL_VERSION, ProtocolError, SUPPLY_LSB_PER_V, Setpoints, StatusFlags, Telemetry,
    WHEEL_SPEED_LSB_PER_RAD_S, Wheel, WheelEnable, YAW_RATE_LSB_PER_RAD_S, decode_frame, encode,
};
use proptest::prelude::*;

// The allocation check only exists in builds with debug assertions.
#[cfg(debug_assertions)]
#[global_allocator]
static ALLOCATOR: AllocDisabler = AllocDisabler;

const SPEC: &str = include_str!("../../../docs/serial-protocol.md");

/// The example frames of the specification's section 9.
const GOLDEN_SETPOINTS: &str = "00 04 01 01 07 03 02 0f 07 dc 05 e8 03 06 ff 01 05 97 19 fd 02 00";
const GOLDEN_HELLO: &str = "00 03 01 82 01 06 04 04 64 7f bb 00";
const GOLDEN_HELLO_REQUEST: &str = "00 04 01 02 01 05 56 5d 67 83 00";

fn hex(text: &str) -> Vec<u8> {
    text.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).expect("hex byte"))
        .collect()
}

fn encoded(message: &Message) -> Vec<u8> {
    let mut out = Vec::new();
    encode(message, &mut out).expect("encodable message");
    out
}

/// A delimited frame built from raw parts: header, payload, CRC-32/ISO-HDLC, COBS.
fn raw_frame(version: u8, message_type: u8, seq: u16, payload: &[u8]) -> Vec<u8> {
    let mut frame = vec![version, message_type];
    frame.extend_from_slice(&seq.to_le_bytes());
    frame.extend_from_slice(payload);
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(&frame);
    frame.extend_from_slice(&crc.to_le_bytes());
    let mut out = vec![0];
    out.extend(cobs::encode_vec(&frame));
    out.push(0);
    out
}

/// Everything the decoder yields for `bytes` pushed in one go.
fn decode_all(bytes: &[u8]) -> (Vec<Result<Message, ProtocolError>>, DecoderStats) {
    let mut decoder = FrameDecoder::new();
    decoder.push(bytes);
    let results = decoder.frames().collect();
    (results, decoder.stats())
}

fn oks(results: &[Result<Message, ProtocolError>]) -> Vec<Message> {
    results.iter().filter_map(|r| r.clone().ok()).collect()
}

fn golden_setpoints() -> Message {
    let wheels = [
        WheelPair {
            right: 1.5,
            left: 1.0,
        },
        WheelPair {
            right: -0.25,
            left: 0.0,
        },
    ];
    Message::Setpoints(Setpoints::all_enabled(7, &wheels).expect("2 modules"))
}

fn hello_request(seq: u16) -> Message {
    Message::HelloRequest(HelloRequest { seq })
}

// ---------------------------------------------------------------- golden frames

#[test]
fn golden_frames_are_the_specification_examples() {
    for golden in [GOLDEN_SETPOINTS, GOLDEN_HELLO, GOLDEN_HELLO_REQUEST] {
        assert!(
            SPEC.contains(golden),
            "docs/serial-protocol.md lacks `{golden}`"
        );
    }
    assert!(
        SPEC.contains("`0xCBF43926`"),
        "the CRC check value is specified"
    );
}

#[test]
fn golden_setpoints_frame_encodes_and_decodes() {
    assert_eq!(encoded(&golden_setpoints()), hex(GOLDEN_SETPOINTS));
    // The hand-built frame of section 9's table is the same bytes.
    let payload = hex("02 0f 00 dc 05 e8 03 06 ff 00 00");
    assert_eq!(raw_frame(1, 0x01, 7, &payload), hex(GOLDEN_SETPOINTS));
    let (results, stats) = decode_all(&hex(GOLDEN_SETPOINTS));
    assert_eq!(results, [Ok(golden_setpoints())]);
    assert_eq!(
        stats,
        DecoderStats {
            frames_ok: 1,
            frames_corrupt: 0,
            bytes_dropped: 0
        }
    );
}

#[test]
fn golden_hello_frames_encode_and_decode() {
    let hello = Message::Hello(Hello {
        seq: 0,
        protocol_version: PROTOCOL_VERSION,
        modules: 4,
    });
    assert_eq!(encoded(&hello), hex(GOLDEN_HELLO));
    assert_eq!(decode_all(&hex(GOLDEN_HELLO)).0, [Ok(hello)]);
    assert_eq!(encoded(&hello_request(1)), hex(GOLDEN_HELLO_REQUEST));
    assert_eq!(
        decode_all(&hex(GOLDEN_HELLO_REQUEST)).0,
        [Ok(hello_request(1))]
    );
}

#[test]
fn golden_crc_is_the_zlib_crc() {
    // Section 9: CRC-32 of header and payload is 0x02FD1997, sent little-endian.
    let body = hex("01 01 07 00 02 0f 00 dc 05 e8 03 06 ff 00 00");
    assert_eq!(
        crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(&body),
        0x02FD_1997
    );
}

// ---------------------------------------------------------------- round trips

/// Values that the wire carries exactly: raw integers divided by their scale, as the decoder does.
fn scaled(raw: i16, lsb_per_unit: f64) -> f64 {
    f64::from(raw) / lsb_per_unit
}

fn raw_pair(lsb_per_unit: f64) -> impl Strategy<Value = WheelPair> {
    (any::<i16>(), any::<i16>()).prop_map(move |(r, l)| WheelPair {
        right: scaled(r, lsb_per_unit),
        left: scaled(l, lsb_per_unit),
    })
}

fn setpoints_strategy() -> impl Strategy<Value = Setpoints> {
    (2usize..=8).prop_flat_map(|modules| {
        (
            any::<u16>(),
            prop::collection::vec(raw_pair(WHEEL_SPEED_LSB_PER_RAD_S), modules),
            any::<u16>(),
        )
            .prop_map(move |(seq, wheels, mask)| {
                let enable = WheelEnable::from_bits(mask & WheelEnable::all(modules).bits());
                Setpoints::new(seq, &wheels, enable).expect("2..=8 modules")
            })
    })
}

fn module_strategy() -> impl Strategy<Value = ModuleTelemetry> {
    (
        raw_pair(WHEEL_SPEED_LSB_PER_RAD_S),
        any::<i16>(),
        raw_pair(MOTOR_CURRENT_LSB_PER_A),
    )
        .prop_map(|(wheel_rad_s, yaw, motor_current_a)| ModuleTelemetry {
            wheel_rad_s,
            yaw_rate_rad_s: scaled(yaw, YAW_RATE_LSB_PER_RAD_S),
            motor_current_a,
        })
}

fn telemetry_strategy() -> impl Strategy<Value = Telemetry> {
    (2usize..=8).prop_flat_map(|modules| {
        (
            (
                any::<u16>(),
                any::<u32>(),
                any::<u16>(),
                any::<u16>(),
                any::<u16>(),
                any::<u16>(),
            ),
            prop::collection::vec(module_strategy(), modules),
            prop::collection::vec(any::<i16>(), modules - 1),
        )
            .prop_map(
                |((seq, time, status, heartbeat, echo, supply), module_list, joints)| Telemetry {
                    seq,
                    mcu_time_us: time,
                    modules: heapless::Vec::from_slice(&module_list).expect("at most 8 modules"),
                    joint_rad: joints
                        .iter()
                        .map(|&j| scaled(j, JOINT_ANGLE_LSB_PER_RAD))
                        .collect(),
                    supply_v: f64::from(supply) / SUPPLY_LSB_PER_V,
                    // Reserved bits too: they are kept on decode.
                    status: StatusFlags::from_bits_retain(status),
                    last_setpoints_seq: echo,
                    heartbeat,
                },
            )
    })
}

fn message_strategy() -> impl Strategy<Value = Message> {
    prop_oneof![
        setpoints_strategy().prop_map(Message::Setpoints),
        any::<u16>().prop_map(hello_request),
        telemetry_strategy().prop_map(Message::Telemetry),
        (any::<u16>(), 2usize..=8).prop_map(|(seq, modules)| Message::Hello(Hello {
            seq,
            protocol_version: PROTOCOL_VERSION,
            modules
        })),
    ]
}

proptest! {
    #[test]
    fn every_message_round_trips(message in message_strategy()) {
        let bytes = encoded(&message);
        prop_assert!(bytes.len() <= MAX_ENCODED_FRAME_BYTES + 2);
        let (results, stats) = decode_all(&bytes);
        prop_assert_eq!(results, vec![Ok(message)]);
        prop_assert_eq!(stats, DecoderStats { frames_ok: 1, frames_corrupt: 0, bytes_dropped: 0 });
    }

    #[test]
    fn setpoints_arrive_within_half_a_step(
        wheels in prop::collection::vec((-32.7f64..32.7, -32.7f64..32.7), 2..=8),
    ) {
        let pairs: Vec<_> = wheels.iter().map(|&(right, left)| WheelPair { right, left }).collect();
        let sent = Message::Setpoints(Setpoints::all_enabled(0, &pairs).expect("2..=8 modules"));
        let Ok(Message::Setpoints(got)) = decode_frame(inner(&encoded(&sent))) else {
            return Err(TestCaseError::fail("not decoded as setpoints"));
        };
        let half_step_rad_s = 0.5 / WHEEL_SPEED_LSB_PER_RAD_S + 1e-12;
        for (g, w) in got.wheel_rad_s.iter().zip(&pairs) {
            prop_assert!((g.right - w.right).abs() <= half_step_rad_s);
            prop_assert!((g.left - w.left).abs() <= half_step_rad_s);
        }
    }

    #[test]
    fn frames_split_at_any_chunk_boundaries_decode_the_same(
        messages in prop::collection::vec(message_strategy(), 1..6),
        cuts in prop::collection::vec(any::<prop::sample::Index>(), 0..20),
    ) {
        let stream: Vec<u8> = messages.iter().flat_map(encoded).collect();
        let mut cut_at: Vec<usize> = cuts.iter().map(|i| i.index(stream.len() + 1)).collect();
        cut_at.push(0);
        cut_at.push(stream.len());
        cut_at.sort_unstable();
        let mut decoder = FrameDecoder::new();
        let mut got = Vec::new();
        for window in cut_at.windows(2) {
            decoder.push(&stream[window[0]..window[1]]);
            got.extend(decoder.frames());
        }
        prop_assert_eq!(got, messages.into_iter().map(Ok).collect::<Vec<_>>());
        prop_assert_eq!(decoder.stats().frames_corrupt, 0);
        prop_assert_eq!(decoder.buffered_bytes(), 0);
    }

    #[test]
    fn a_bit_flip_anywhere_is_rejected_and_the_next_frame_survives(
        message in message_strategy(),
        bit in any::<prop::sample::Index>(),
    ) {
        let mut corrupt = encoded(&message);
        let bit = bit.index(corrupt.len() * 8);
        corrupt[bit / 8] ^= 1 << (bit % 8);
        let good = hello_request(0xBEEF);
        let stream = [corrupt, encoded(&good)].concat();
        let (results, stats) = decode_all(&stream);
        // Whatever the flip did (a damaged byte, a new delimiter splitting the frame, a lost
        // delimiter merging it with the gap), nothing but the good frame is accepted.
        prop_assert_eq!(oks(&results), vec![good]);
        prop_assert!(stats.frames_corrupt >= 1, "{:?}", results);
        prop_assert_eq!(stats.frames_ok, 1);
    }

    #[test]
    fn garbage_between_frames_costs_no_good_frame(
        messages in prop::collection::vec(message_strategy(), 1..5),
        garbage in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..400), 5),
    ) {
        let mut stream = Vec::new();
        for (message, junk) in messages.iter().zip(&garbage) {
            stream.extend_from_slice(junk);
            stream.extend(encoded(message));
        }
        stream.extend_from_slice(&garbage[4]);
        stream.push(0);
        let (results, stats) = decode_all(&stream);
        prop_assert_eq!(oks(&results), messages.clone());
        prop_assert_eq!(stats.frames_ok, messages.len() as u64);
        prop_assert_eq!(stats.frames_corrupt, (results.len() - messages.len()) as u64);
    }
}

/// The COBS bytes of a delimited frame from [`encode`].
fn inner(frame: &[u8]) -> &[u8] {
    &frame[1..frame.len() - 1]
}

// ---------------------------------------------------------------- corrupt frames

/// Pushes `bad` then a good frame; checks the bad one is refused with `expected`, counted, and the
/// good one still arrives.
fn assert_refused_then_recovers(bad: &[u8], expected: ProtocolError) {
    let good = hello_request(42);
    let stream = [bad, &encoded(&good)].concat();
    let (results, stats) = decode_all(&stream);
    assert_eq!(results, [Err(expected), Ok(good)]);
    assert_eq!((stats.frames_ok, stats.frames_corrupt), (1, 1));
    // The bad frame's bytes, less its two delimiters, are counted as dropped.
    assert_eq!(stats.bytes_dropped, bad.len() as u64 - 2);
}

#[test]
fn truncated_frames_are_refused_at_every_length() {
    let full = encoded(&golden_setpoints());
    for kept in 1..full.len() - 2 {
        // The frame loses its tail; its delimiter still comes (the next frame's leading one).
        let mut cut = full[..=kept].to_vec();
        cut.push(0);
        let good = hello_request(1);
        let (results, stats) = decode_all(&[cut, encoded(&good)].concat());
        assert_eq!(results.len(), 2, "kept {kept}: {results:?}");
        assert!(results[0].is_err(), "kept {kept}");
        assert_eq!(results[1], Ok(good));
        assert_eq!(stats.frames_corrupt, 1);
    }
    // Shorter than header and CRC, though valid COBS.
    let short = [vec![0], cobs::encode_vec(&[1, 1, 7, 0, 9]), vec![0]].concat();
    assert_refused_then_recovers(
        &short,
        ProtocolError::Truncated {
            len_bytes: 5,
            min_bytes: 8,
        },
    );
}

#[test]
fn bad_crc_is_refused() {
    let mut frame = hex(GOLDEN_SETPOINTS);
    // Last CRC byte: 0x02 becomes 0x03.
    frame[20] ^= 0x01;
    assert_refused_then_recovers(
        &frame,
        ProtocolError::BadCrc {
            received: 0x03FD_1997,
            computed: 0x02FD_1997,
        },
    );
}

#[test]
fn invalid_cobs_is_refused() {
    // A code byte promising 9 bytes where only 3 follow.
    assert_refused_then_recovers(&[0, 9, 1, 2, 3, 0], ProtocolError::Cobs);
}

#[test]
fn wrong_version_is_refused_but_a_hello_still_tells_the_version() {
    let payload = hex("02 0f 00 dc 05 e8 03 06 ff 00 00");
    assert_refused_then_recovers(
        &raw_frame(2, 0x01, 7, &payload),
        ProtocolError::VersionMismatch {
            received: 2,
            supported: PROTOCOL_VERSION,
        },
    );
    assert_refused_then_recovers(
        &raw_frame(0, 0x81, 7, &[]),
        ProtocolError::VersionMismatch {
            received: 0,
            supported: PROTOCOL_VERSION,
        },
    );
    // A version-3 Hello with a field version 1 does not know: the module count is read.
    let (results, _) = decode_all(&raw_frame(3, 0x82, 5, &[6, 0xAA, 0xBB]));
    assert_eq!(
        results,
        [Ok(Message::Hello(Hello {
            seq: 5,
            protocol_version: 3,
            modules: 6
        }))]
    );
    // A version-1 Hello must be exact.
    assert_refused_then_recovers(
        &raw_frame(1, 0x82, 5, &[6, 0xAA]),
        ProtocolError::WrongLength {
            message_type: MessageType::Hello,
            expected_bytes: 1,
            received_bytes: 2,
        },
    );
}

#[test]
fn unknown_type_is_refused() {
    assert_refused_then_recovers(
        &raw_frame(1, 0x42, 0, &[1, 2, 3]),
        ProtocolError::UnknownType { message_type: 0x42 },
    );
}

#[test]
fn wrong_module_count_is_refused() {
    // One module, with a length consistent for one: the count itself is refused.
    assert_refused_then_recovers(
        &raw_frame(1, 0x01, 0, &hex("01 03 00 00 00 00 00")),
        ProtocolError::BadModuleCount { modules: 1 },
    );
    let nine = [vec![9, 0xFF, 0xFF], vec![0; 36]].concat();
    assert_refused_then_recovers(
        &raw_frame(1, 0x01, 0, &nine),
        ProtocolError::BadModuleCount { modules: 9 },
    );
    // Three modules announced, two sent.
    assert_refused_then_recovers(
        &raw_frame(1, 0x01, 0, &hex("03 0f 00 dc 05 e8 03 06 ff 00 00")),
        ProtocolError::WrongLength {
            message_type: MessageType::Setpoints,
            expected_bytes: 15,
            received_bytes: 11,
        },
    );
    // Telemetry of 2 modules is 35 bytes; one short.
    let short = [vec![2], vec![0; 33]].concat();
    assert_refused_then_recovers(
        &raw_frame(1, 0x81, 0, &short),
        ProtocolError::WrongLength {
            message_type: MessageType::Telemetry,
            expected_bytes: 35,
            received_bytes: 34,
        },
    );
    assert_refused_then_recovers(
        &raw_frame(1, 0x81, 0, &[]),
        ProtocolError::WrongLength {
            message_type: MessageType::Telemetry,
            expected_bytes: 1,
            received_bytes: 0,
        },
    );
    assert_refused_then_recovers(
        &raw_frame(1, 0x82, 0, &[0]),
        ProtocolError::BadModuleCount { modules: 0 },
    );
}

#[test]
fn enable_bits_beyond_the_modules_are_refused() {
    // Two modules, but bit 4 (module 2 right) set.
    assert_refused_then_recovers(
        &raw_frame(1, 0x01, 0, &hex("02 1f 00 00 00 00 00 00 00 00 00")),
        ProtocolError::EnableBeyondModules {
            mask: 0x1F,
            modules: 2,
        },
    );
    let mut setpoints = Setpoints::all_enabled(0, &[WheelPair::default(); 2]).expect("2 modules");
    setpoints.wheel_enable = setpoints.wheel_enable.with(2, Wheel::Left, true);
    let mut out = Vec::new();
    assert_eq!(
        encode(&Message::Setpoints(setpoints), &mut out),
        Err(ProtocolError::EnableBeyondModules {
            mask: 0x2F,
            modules: 2
        })
    );
    assert!(out.is_empty());
}

// ---------------------------------------------------------------- memory bounds

#[test]
fn a_flood_of_garbage_keeps_the_buffer_bounded() {
    const FLOOD_BYTES: usize = 1 << 20;
    let mut decoder = FrameDecoder::new();
    let chunk: Vec<u8> = (0..1000u32).map(|i| (i % 255 + 1) as u8).collect();
    let mut pushed = 0;
    let mut errors = Vec::new();
    while pushed < FLOOD_BYTES {
        let n = chunk.len().min(FLOOD_BYTES - pushed);
        decoder.push(&chunk[..n]);
        pushed += n;
        errors.extend(decoder.frames());
        assert!(
            decoder.buffered_bytes() <= MAX_ENCODED_FRAME_BYTES,
            "{} buffered",
            decoder.buffered_bytes()
        );
    }
    // One report for the whole run, every byte of it dropped.
    assert_eq!(
        errors,
        [Err(ProtocolError::FrameTooLong {
            max_bytes: MAX_ENCODED_FRAME_BYTES
        })]
    );
    assert_eq!(decoder.stats().bytes_dropped, FLOOD_BYTES as u64);
    decoder.push(&encoded(&golden_setpoints()));
    assert_eq!(
        decoder.frames().collect::<Vec<_>>(),
        [Ok(golden_setpoints())]
    );
    assert_eq!(
        decoder.stats(),
        DecoderStats {
            frames_ok: 1,
            frames_corrupt: 1,
            bytes_dropped: FLOOD_BYTES as u64
        }
    );
}

#[test]
fn an_undrained_flood_is_capped() {
    let mut decoder = FrameDecoder::new();
    for _ in 0..100 {
        decoder.push(&[0x5A; 1000]);
        assert!(decoder.buffered_bytes() <= INPUT_CAPACITY_BYTES);
    }
    assert!(matches!(
        decoder.next_frame(),
        Some(Err(ProtocolError::InputOverflow { .. }))
    ));
    decoder.push(&encoded(&golden_setpoints()));
    assert_eq!(
        oks(&decoder.frames().collect::<Vec<_>>()),
        [golden_setpoints()]
    );
    assert_eq!(decoder.stats().bytes_dropped, 100 * 1000);
}

#[cfg(debug_assertions)]
#[test]
fn encoding_into_a_reused_buffer_and_decoding_do_not_allocate() {
    let telemetry =
        Message::Telemetry(Telemetry::from_reading(&Reading::zeroed(8)).expect("8 modules"));
    let mut out = Vec::with_capacity(4096);
    let mut decoder = FrameDecoder::new();
    assert_no_alloc(|| {
        for _ in 0..10 {
            out.clear();
            encode(&golden_setpoints(), &mut out).expect("encodable");
            encode(&telemetry, &mut out).expect("encodable");
            decoder.push(&out);
            while let Some(result) = decoder.next_frame() {
                assert!(result.is_ok());
            }
        }
    });
    assert_eq!(decoder.stats().frames_ok, 20);
}

// ---------------------------------------------------------------- values and conversions

#[test]
fn non_finite_setpoints_are_refused_at_encode_time() {
    let mut out = vec![0xEE];
    for (module, value) in [(1, f64::NAN), (0, f64::INFINITY), (1, f64::NEG_INFINITY)] {
        let mut wheels = [WheelPair {
            right: 1.0,
            left: 1.0,
        }; 3];
        wheels[module].left = value;
        let message = Message::Setpoints(Setpoints::all_enabled(0, &wheels).expect("3 modules"));
        assert_eq!(
            encode(&message, &mut out),
            Err(ProtocolError::NonFinite {
                field: "wheel_rad_s.left",
                index: module
            })
        );
    }
    let wheels = [WheelPair {
        right: 40.0,
        left: 0.0,
    }; 2];
    let message = Message::Setpoints(Setpoints::all_enabled(0, &wheels).expect("2 modules"));
    assert!(matches!(
        encode(&message, &mut out),
        Err(ProtocolError::OutOfRange {
            field: "wheel_rad_s.right",
            index: 0,
            ..
        })
    ));
    assert_eq!(out, [0xEE], "a refused message writes nothing");
}

#[test]
fn telemetry_saturates_like_a_sensor_and_refuses_nan() {
    let mut reading = Reading::zeroed(2);
    reading.yaw_rate_rad_s[0] = 10.0;
    reading.joint_rad[0] = -4.0;
    reading.supply_v = 70.0;
    let telemetry = Telemetry::from_reading(&reading).expect("2 modules");
    let Ok(Message::Telemetry(got)) = decode_frame(inner(&encoded(&Message::Telemetry(telemetry))))
    else {
        panic!("not decoded as telemetry");
    };
    assert_eq!(got.modules[0].yaw_rate_rad_s, 3.2767);
    assert_eq!(got.joint_rad[0], -3.2768);
    assert_eq!(got.supply_v, 65.535);

    reading.motor_current_a[1].right = f64::NAN;
    let telemetry = Telemetry::from_reading(&reading).expect("2 modules");
    assert_eq!(
        encode(&Message::Telemetry(telemetry), &mut Vec::new()),
        Err(ProtocolError::NonFinite {
            field: "motor_current_a.right",
            index: 1
        })
    );
}

#[test]
fn telemetry_fills_a_reading() {
    // What an MCU would send for a 3-module chain turning left.
    let mut reading = Reading::zeroed(3);
    reading.wheel_rad_s = [1.6, 1.7, 1.8]
        .map(|right| WheelPair { right, left: 1.4 })
        .to_vec();
    reading.yaw_rate_rad_s = vec![0.0375, 0.03, 0.0215];
    reading.motor_current_a = vec![
        WheelPair {
            right: 0.512,
            left: 0.498
        };
        3
    ];
    reading.joint_rad = vec![0.1234, -0.0567];
    reading.supply_v = 14.812;
    let mut telemetry = Telemetry::from_reading(&reading).expect("3 modules");
    telemetry.seq = 99;
    telemetry.status = StatusFlags::WATCHDOG_TRIPPED;
    let Ok(Message::Telemetry(got)) = decode_frame(inner(&encoded(&Message::Telemetry(telemetry))))
    else {
        panic!("not decoded as telemetry");
    };
    assert_eq!((got.seq, got.status), (99, StatusFlags::WATCHDOG_TRIPPED));
    assert!(got.status.has_fault());
    let mut filled = Reading::default();
    got.fill_reading(&mut filled);
    // Every value above is a whole number of steps, so it arrives exactly.
    assert_eq!(filled, reading);
}
