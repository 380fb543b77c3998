//! Fuzzing the decoders of every message that crosses a process boundary (`proto::parse_json`,
//! the one gate of Zenoh payloads, HTTP bodies and teleop frames): arbitrary bytes, arbitrary
//! JSON, the contract's examples with one value replaced by arbitrary JSON, and byte edits of
//! them. Nothing may panic, and whatever is accepted must satisfy the contract: it validates,
//! encodes, and decodes back to itself.
//!
//! The test command runs 256 cases per property (seconds). Longer runs:
//! `PROPTEST_CASES=100000 cargo nextest run -p msmr-tests --test decode_fuzz --release`.

use msmr_tests::fuzz::{EXAMPLES, damaged, golden};
use proptest::prelude::*;
use proto::{
    CmdRequest, DriveCommand, EstopRequest, Event, Gains, MAX_PAYLOAD_BYTES, MarkRequest, Message,
    MissionStart, PreviewRequest, RobotInfo, RobotState, parse_json,
};
use serde_json::Value;
use std::fmt::Debug;

/// Decodes `bytes` as `T`; when accepted, the message must validate and round-trip.
fn accepted_means_valid<T: Message + PartialEq + Debug>(bytes: &[u8]) -> Result<(), TestCaseError> {
    let Ok(message) = parse_json::<T>(bytes, MAX_PAYLOAD_BYTES) else {
        return Ok(());
    };
    prop_assert!(
        message.validate().is_ok(),
        "accepted but invalid: {message:?}"
    );
    let encoded = message
        .to_json()
        .map_err(|e| TestCaseError::fail(format!("accepted but cannot encode: {e}")))?;
    let back = parse_json::<T>(&encoded, MAX_PAYLOAD_BYTES)
        .map_err(|e| TestCaseError::fail(format!("its own encoding is refused: {e}")))?;
    prop_assert_eq!(back, message);
    Ok(())
}

/// Every decoder the system has, on the same bytes.
fn every_decoder(bytes: &[u8]) -> Result<(), TestCaseError> {
    accepted_means_valid::<DriveCommand>(bytes)?;
    accepted_means_valid::<CmdRequest>(bytes)?;
    accepted_means_valid::<PreviewRequest>(bytes)?;
    accepted_means_valid::<EstopRequest>(bytes)?;
    accepted_means_valid::<Gains>(bytes)?;
    accepted_means_valid::<RobotState>(bytes)?;
    accepted_means_valid::<RobotInfo>(bytes)?;
    accepted_means_valid::<Event>(bytes)?;
    accepted_means_valid::<MarkRequest>(bytes)?;
    accepted_means_valid::<MissionStart>(bytes)?;
    // A DriveCommand that is accepted never carries a number the motors cannot take.
    if let Ok(cmd) = parse_json::<DriveCommand>(bytes, MAX_PAYLOAD_BYTES) {
        prop_assert!(cmd.v.is_finite() && cmd.omega.is_finite(), "{cmd:?}");
    }
    Ok(())
}

fn example(name: &str) -> Value {
    serde_json::from_str(golden(name)).unwrap_or(Value::Null)
}

proptest! {
    #[test]
    fn a_damaged_drive_command(bytes in damaged(example("drive-command"))) {
        every_decoder(&bytes)?;
    }

    #[test]
    fn a_damaged_robot_state(bytes in damaged(example("robot-state"))) {
        every_decoder(&bytes)?;
    }

    #[test]
    fn any_damaged_example(
        bytes in prop::sample::select(EXAMPLES.to_vec()).prop_flat_map(|n| damaged(example(n)))
    ) {
        every_decoder(&bytes)?;
    }
}

#[test]
fn the_examples_themselves_are_accepted() {
    // Otherwise the damage above would start from nothing the decoders take.
    for name in EXAMPLES {
        assert!(!example(name).is_null(), "example {name} is not JSON");
    }
    assert!(DriveCommand::from_json(golden("drive-command").as_bytes()).is_ok());
    assert!(RobotState::from_json(golden("robot-state").as_bytes()).is_ok());
    assert!(EstopRequest::from_json(golden("estop").as_bytes()).is_ok());
    assert!(Gains::from_json(golden("gains").as_bytes()).is_ok());
    assert!(Event::from_json(golden("event").as_bytes()).is_ok());
    assert!(RobotInfo::from_json(golden("robot-info").as_bytes()).is_ok());
}
