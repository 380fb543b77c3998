//! Every JSON message decoder (`proto::parse_json`, the one gate of Zenoh payloads, HTTP bodies
//! such as the command API's `CmdRequest`, and teleop frames) on the same bytes. Nothing may
//! panic; whatever is accepted must validate, encode, and decode back to itself; an accepted
//! `DriveCommand` is always finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proto::{
    CmdRequest, DriveCommand, EstopRequest, Event, Gains, MAX_PAYLOAD_BYTES, MarkRequest, Message,
    MissionStart, PreviewRequest, RobotInfo, RobotState, parse_json,
};
use std::fmt::Debug;

fn accepted_means_valid<T: Message + PartialEq + Debug>(bytes: &[u8]) {
    let Ok(message) = parse_json::<T>(bytes, MAX_PAYLOAD_BYTES) else {
        return;
    };
    assert!(
        message.validate().is_ok(),
        "accepted but invalid: {message:?}"
    );
    let encoded = message.to_json().expect("an accepted message encodes");
    let back = parse_json::<T>(&encoded, MAX_PAYLOAD_BYTES).expect("its own encoding decodes");
    assert_eq!(back, message);
}

fuzz_target!(|bytes: &[u8]| {
    accepted_means_valid::<DriveCommand>(bytes);
    accepted_means_valid::<CmdRequest>(bytes);
    accepted_means_valid::<PreviewRequest>(bytes);
    accepted_means_valid::<EstopRequest>(bytes);
    accepted_means_valid::<Gains>(bytes);
    accepted_means_valid::<RobotState>(bytes);
    accepted_means_valid::<RobotInfo>(bytes);
    accepted_means_valid::<Event>(bytes);
    accepted_means_valid::<MarkRequest>(bytes);
    accepted_means_valid::<MissionStart>(bytes);
    if let Ok(cmd) = parse_json::<DriveCommand>(bytes, MAX_PAYLOAD_BYTES) {
        assert!(cmd.v.is_finite() && cmd.omega.is_finite(), "{cmd:?}");
    }
});
