//! Every key of the contract builds and parses back; malformed keys and prefixes are refused.

use proto::RobotId;
use proto::keys::{KeyError, KeySpace, Topic};

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn every_topic_builds_the_contract_key_and_parses_back() -> TestResult {
    let keys = KeySpace::default();
    let robot = RobotId::new("crawler-1")?;
    let built = [
        (
            keys.state(&robot),
            Topic::State,
            "msmr/robot/crawler-1/state",
        ),
        (keys.cmd(&robot), Topic::Cmd, "msmr/robot/crawler-1/cmd"),
        (
            keys.alive(&robot),
            Topic::Alive,
            "msmr/robot/crawler-1/alive",
        ),
        (keys.info(&robot), Topic::Info, "msmr/robot/crawler-1/info"),
        (
            keys.event(&robot),
            Topic::Event,
            "msmr/robot/crawler-1/event",
        ),
        (
            keys.estop(&robot),
            Topic::Estop,
            "msmr/robot/crawler-1/estop",
        ),
        (
            keys.gains(&robot),
            Topic::Gains,
            "msmr/robot/crawler-1/gains",
        ),
    ];
    assert_eq!(built.len(), Topic::ALL.len());
    for (key, topic, expected) in built {
        assert_eq!(key, expected);
        assert_eq!(keys.key(&robot, topic), expected);
        assert_eq!(keys.parse(&key)?, (robot.clone(), topic));
    }
    Ok(())
}

#[test]
fn wildcards_cover_every_robot() {
    let keys = KeySpace::default();
    assert_eq!(keys.all_state(), "msmr/robot/*/state");
    assert_eq!(keys.all_alive(), "msmr/robot/*/alive");
    assert_eq!(keys.all_event(), "msmr/robot/*/event");
    assert_eq!(keys.all_estop(), "msmr/robot/*/estop");
    assert_eq!(keys.all(Topic::Info), "msmr/robot/*/info");
}

#[test]
fn a_configured_prefix_is_used_everywhere() -> TestResult {
    let keys = KeySpace::new("lab")?;
    let robot = RobotId::new("sim_2")?;
    assert_eq!(keys.cmd(&robot), "lab/robot/sim_2/cmd");
    assert_eq!(keys.all_state(), "lab/robot/*/state");
    assert_eq!(keys.parse("lab/robot/sim_2/estop")?, (robot, Topic::Estop));
    assert!(matches!(
        keys.parse("msmr/robot/sim_2/estop"),
        Err(KeyError::Malformed { .. })
    ));
    Ok(())
}

#[test]
fn topic_names_round_trip() -> TestResult {
    for topic in Topic::ALL {
        assert_eq!(topic.as_str().parse::<Topic>()?, topic);
    }
    Ok(())
}

#[test]
fn keys_with_bad_parts_are_refused() {
    let keys = KeySpace::default();
    assert!(matches!(
        keys.parse("msmr/robot/crawler-1/teleport"),
        Err(KeyError::UnknownTopic { ref topic }) if topic == "teleport"
    ));
    assert!(matches!(
        keys.parse("msmr/robot/Crawler/state"),
        Err(KeyError::RobotId(_))
    ));
    assert!(matches!(
        keys.parse("msmr/robot/*/state"),
        Err(KeyError::RobotId(_))
    ));
    assert!(matches!(
        keys.parse("msmr/robot//state"),
        Err(KeyError::RobotId(_))
    ));
    assert!(matches!(
        keys.parse("msmr/robots/crawler-1/state"),
        Err(KeyError::Malformed { .. })
    ));
    assert!(matches!(keys.parse(""), Err(KeyError::Malformed { .. })));
}

#[test]
fn prefixes_with_empty_chunks_or_wildcards_are_refused() {
    for prefix in [
        "", "/msmr", "msmr/", "a//b", "msmr/*", "**", "a$*b", "what?", "a#b",
    ] {
        assert!(
            matches!(KeySpace::new(prefix), Err(KeyError::InvalidPrefix { .. })),
            "{prefix:?} accepted"
        );
    }
    assert!(KeySpace::new("site-a/msmr").is_ok());
}

#[test]
fn robot_id_serde_validates() -> TestResult {
    let robot: RobotId = serde_json::from_str(r#""sim-1""#)?;
    assert_eq!(robot.to_string(), "sim-1");
    assert_eq!(serde_json::to_string(&robot)?, r#""sim-1""#);
    assert!(serde_json::from_str::<RobotId>(r#""Sim-1""#).is_err());
    assert!(serde_json::from_str::<RobotId>("17").is_err());
    Ok(())
}
