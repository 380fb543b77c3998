//! A session written with `SessionWriter` reads back with the plain `mcap` reader: the three
//! channels with JSON encoding and JSON-Schema schemas, the metadata record, and every message
//! in order, decoding into the types it was written from.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;

use proto::log::{self, LogError, SessionWriter};
use proto::schema::json_schema;
use proto::{
    CmdInForce, DriveCommand, Event, EventKind, JointState, LastCmd, Message, Mode, ModuleState,
    ProtoError, RobotId, RobotState, Source, WheelSpeeds,
};
use tempfile::NamedTempFile;

type TestResult = Result<(), Box<dyn std::error::Error>>;

const T0_NS: u64 = 1_765_700_000_000_000_000;
/// 50 Hz state period, ns.
const STATE_PERIOD_NS: u64 = 20_000_000;

fn robot() -> Result<RobotId, proto::RobotIdError> {
    RobotId::new("crawler-1")
}

fn state(robot: &RobotId, seq: u64) -> RobotState {
    let x = 0.08 * seq as f64 * 0.02;
    RobotState {
        robot: robot.clone(),
        seq,
        stamp_ns: T0_NS + seq * STATE_PERIOD_NS,
        mode: Mode::Teleop,
        modules: vec![
            ModuleState {
                x,
                v: 0.08,
                wheel: WheelSpeeds {
                    right: 1.57,
                    left: 1.57,
                },
                ..Default::default()
            },
            ModuleState {
                x: x - 0.258,
                v: 0.08,
                ..Default::default()
            },
        ],
        joints: vec![JointState::default()],
        cmd: CmdInForce {
            v: 0.08,
            omega: 0.0,
        },
        last_cmd: Some(LastCmd {
            seq: Some(seq),
            source: Source::Teleop,
            sent_ns: None,
            received_ns: T0_NS,
            applied_ns: T0_NS + 1,
        }),
        estop_input: false,
    }
}

/// What was written, in log-time order, for comparison with what is read.
#[derive(Debug, PartialEq)]
enum Written {
    State(RobotState),
    Cmd(DriveCommand),
    Event(Event),
}

fn metadata() -> BTreeMap<String, String> {
    BTreeMap::from([("writer".to_owned(), "session_log test".to_owned())])
}

/// Writes 10 states with a command after every state and an event after the 5th, returning
/// the file and what was written.
fn write_session() -> Result<(NamedTempFile, Vec<Written>), Box<dyn std::error::Error>> {
    let file = NamedTempFile::new()?;
    let robot = robot()?;
    let mut session = SessionWriter::new(BufWriter::new(file.reopen()?), &robot, &metadata())?;
    let mut written = Vec::new();
    for seq in 1..=10 {
        let s = state(&robot, seq);
        let log_ns = s.stamp_ns + 1_000;
        session.write_state(&s, log_ns, s.stamp_ns)?;
        written.push(Written::State(s));

        let cmd = DriveCommand {
            seq: Some(seq),
            sent_ns: Some(log_ns),
            ..DriveCommand::new(0.08, 0.0, Source::Teleop)
        };
        session.write_cmd(&cmd, log_ns + 1, log_ns)?;
        written.push(Written::Cmd(cmd));

        if seq == 5 {
            let event = Event {
                pose: None,
                robot: robot.clone(),
                stamp_ns: log_ns + 2,
                kind: EventKind::Lease,
                detail: "operator took the lease".to_owned(),
            };
            session.write_event(&event, log_ns + 2, event.stamp_ns)?;
            written.push(Written::Event(event));
        }
    }
    let out = session.finish()?;
    out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok((file, written))
}

#[test]
fn summary_has_the_three_json_channels_with_their_schemas() -> TestResult {
    let (file, written) = write_session()?;
    let bytes = std::fs::read(file.path())?;
    let summary = mcap::Summary::read(&bytes)?.ok_or("no summary")?;

    let mut channels: Vec<_> = summary.channels.values().collect();
    channels.sort_by(|a, b| a.topic.cmp(&b.topic));
    let expected = [
        (
            "/robot/crawler-1/cmd",
            DriveCommand::SCHEMA_NAME,
            json_schema::<DriveCommand>(),
        ),
        (
            "/robot/crawler-1/event",
            Event::SCHEMA_NAME,
            json_schema::<Event>(),
        ),
        (
            "/robot/crawler-1/state",
            RobotState::SCHEMA_NAME,
            json_schema::<RobotState>(),
        ),
    ];
    assert_eq!(channels.len(), expected.len());
    for (channel, (topic, schema_name, schema)) in channels.iter().zip(expected) {
        assert_eq!(channel.topic, topic);
        assert_eq!(channel.message_encoding, "json");
        let stored = channel.schema.as_ref().ok_or("channel without schema")?;
        assert_eq!(stored.name, schema_name);
        assert_eq!(stored.encoding, "jsonschema");
        assert_eq!(
            serde_json::from_slice::<serde_json::Value>(&stored.data)?,
            schema
        );
    }

    let stats = summary.stats.as_ref().ok_or("no statistics")?;
    assert_eq!(stats.message_count, written.len() as u64);
    assert_eq!(stats.channel_count, 3);
    assert!(!summary.chunk_indexes.is_empty());
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|chunk| chunk.compression == "zstd")
    );
    Ok(())
}

#[test]
fn session_metadata_names_the_robot_and_version() -> TestResult {
    let (file, _) = write_session()?;
    let bytes = std::fs::read(file.path())?;
    let summary = mcap::Summary::read(&bytes)?.ok_or("no summary")?;
    let index = summary
        .metadata_indexes
        .iter()
        .find(|index| index.name == log::SESSION_METADATA_NAME)
        .ok_or("no msmr.session metadata")?;
    let record = mcap::read::metadata(&bytes, index)?;
    assert_eq!(
        record.metadata.get("robot").map(String::as_str),
        Some("crawler-1")
    );
    assert_eq!(
        record.metadata.get("proto_version").map(String::as_str),
        Some(env!("CARGO_PKG_VERSION"))
    );
    assert_eq!(
        record.metadata.get("writer").map(String::as_str),
        Some("session_log test")
    );
    Ok(())
}

#[test]
fn messages_read_back_in_order_and_decode_into_the_types() -> TestResult {
    let (file, written) = write_session()?;
    let bytes = std::fs::read(file.path())?;
    let mut read = Vec::new();
    let mut last_log_ns = 0;
    for message in mcap::MessageStream::new(&bytes)? {
        let message = message?;
        assert!(message.log_time >= last_log_ns, "out of order");
        last_log_ns = message.log_time;
        let decoded = match message.channel.topic.as_str() {
            "/robot/crawler-1/state" => {
                let state = RobotState::from_json(&message.data)?;
                // The state channel carries the agent's own sequence numbers.
                assert_eq!(u64::from(message.sequence), state.seq);
                assert_eq!(message.publish_time, state.stamp_ns);
                Written::State(state)
            }
            "/robot/crawler-1/cmd" => Written::Cmd(DriveCommand::from_json(&message.data)?),
            "/robot/crawler-1/event" => Written::Event(Event::from_json(&message.data)?),
            other => return Err(format!("unexpected topic {other}").into()),
        };
        read.push(decoded);
    }
    assert_eq!(read, written);
    Ok(())
}

#[test]
fn messages_of_another_robot_or_breaking_the_contract_are_not_written() -> TestResult {
    let robot = robot()?;
    let mut session =
        SessionWriter::new(std::io::Cursor::new(Vec::new()), &robot, &BTreeMap::new())?;
    let other = state(&RobotId::new("crawler-2")?, 1);
    assert!(matches!(
        session.write_state(&other, T0_NS, T0_NS),
        Err(LogError::WrongRobot { .. })
    ));

    let mut broken = state(&robot, 1);
    broken.modules[0].theta = f64::NAN;
    assert!(matches!(
        session.write_state(&broken, T0_NS, T0_NS),
        Err(LogError::Message(ProtoError::Invalid { ref field, .. })) if field == "modules[0].theta"
    ));

    let bytes = session.finish()?.into_inner();
    let summary = mcap::Summary::read(&bytes)?.ok_or("no summary")?;
    assert_eq!(summary.stats.ok_or("no statistics")?.message_count, 0);
    Ok(())
}

#[test]
fn extra_channels_carry_raw_json() -> TestResult {
    let robot = robot()?;
    let mut session =
        SessionWriter::new(std::io::Cursor::new(Vec::new()), &robot, &BTreeMap::new())?;
    let schema = br#"{"type": "object", "properties": {"note": {"type": "string"}}}"#;
    let channel = session.add_channel("/robot/crawler-1/note", "msmr.Note", schema)?;
    assert_eq!(
        session.add_channel("/robot/crawler-1/note", "msmr.Note", schema)?,
        channel
    );
    session.write_raw(channel, br#"{"note": "hello"}"#, T0_NS, T0_NS)?;
    session.write_raw(
        session.cmd_channel(),
        br#"{"v": 0.0, "omega": 0.0}"#,
        T0_NS + 1,
        T0_NS,
    )?;

    let bytes = session.finish()?.into_inner();
    let messages: Vec<_> = mcap::MessageStream::new(&bytes)?.collect::<Result<_, _>>()?;
    assert_eq!(messages.len(), 2);
    assert_eq!(messages[0].channel.topic, "/robot/crawler-1/note");
    assert_eq!(
        messages[0].channel.schema.as_ref().map(|s| s.name.as_str()),
        Some("msmr.Note")
    );
    assert_eq!(&*messages[0].data, br#"{"note": "hello"}"#);
    assert_eq!(
        DriveCommand::from_json(&messages[1].data)?,
        DriveCommand::new(0.0, 0.0, Source::Api)
    );
    Ok(())
}

#[test]
fn flushed_messages_are_readable_before_finish() -> TestResult {
    let file = NamedTempFile::new()?;
    let robot = robot()?;
    let writer: File = file.reopen()?;
    let mut session = SessionWriter::new(writer, &robot, &BTreeMap::new())?;
    for seq in 1..=3 {
        let s = state(&robot, seq);
        session.write_state(&s, s.stamp_ns, s.stamp_ns)?;
    }
    session.flush()?;

    // The file has no summary or footer yet: a linear reader sees every flushed message and
    // then reports the truncation.
    let bytes = std::fs::read(file.path())?;
    let seqs: Vec<u64> = mcap::MessageStream::new(&bytes)?
        .map_while(Result::ok)
        .map(|message| RobotState::from_json(&message.data).map(|s| s.seq))
        .collect::<Result<_, _>>()?;
    assert_eq!(seqs, [1, 2, 3]);
    session.finish()?;
    Ok(())
}

#[test]
fn topics_follow_the_contract() -> TestResult {
    let robot = RobotId::new("sim-1")?;
    assert_eq!(log::state_topic(&robot), "/robot/sim-1/state");
    assert_eq!(log::cmd_topic(&robot), "/robot/sim-1/cmd");
    assert_eq!(log::event_topic(&robot), "/robot/sim-1/event");
    assert_eq!(log::MESSAGE_ENCODING, "json");
    assert_eq!(log::SCHEMA_ENCODING, "jsonschema");
    Ok(())
}
