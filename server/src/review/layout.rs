//! The Foxglove layout of a session: the repository's layout file
//! (`docs/foxglove/msmr-layout.json`, written for robot `sim-1`) with its topics and frames
//! renamed for the session's robot, so that Foxglove opens the file with the chain in the 3D
//! panel, the joint and command plots and the event log, and no setup.

use proto::RobotId;
use serde_json::Value;

/// The layout file as it is in the repository.
pub const TEMPLATE: &str = include_str!("../../../docs/foxglove/msmr-layout.json");
/// The robot the template is written for.
const TEMPLATE_ROBOT: &str = "sim-1";

/// The layout for `robot`: every topic `/robot/sim-1/...` and frame `sim-1/...` renamed.
pub fn for_robot(robot: &RobotId) -> Result<Value, serde_json::Error> {
    let mut layout: Value = serde_json::from_str(TEMPLATE)?;
    rename(&mut layout, robot.as_str());
    Ok(layout)
}

fn rename(value: &mut Value, robot: &str) {
    let topic = format!("/robot/{TEMPLATE_ROBOT}/");
    let frame = format!("{TEMPLATE_ROBOT}/");
    match value {
        Value::String(s) => {
            if let Some(rest) = s.strip_prefix(&topic) {
                *s = format!("/robot/{robot}/{rest}");
            } else if let Some(rest) = s.strip_prefix(&frame) {
                *s = format!("{robot}/{rest}");
            }
        }
        Value::Array(items) => items.iter_mut().for_each(|v| rename(v, robot)),
        Value::Object(map) => {
            // Topic names are also keys (the 3D panel's per-topic settings).
            let renamed: serde_json::Map<String, Value> = std::mem::take(map)
                .into_iter()
                .map(|(k, mut v)| {
                    rename(&mut v, robot);
                    let k = match k.strip_prefix(&topic) {
                        Some(rest) => format!("/robot/{robot}/{rest}"),
                        None => k,
                    };
                    (k, v)
                })
                .collect();
            *map = renamed;
        }
        _ => {}
    }
}

/// Every topic the layout reads (message paths cut at their first `.`), and every frame it
/// follows.
pub fn references(layout: &Value) -> (Vec<String>, Vec<String>) {
    fn walk(v: &Value, key: Option<&str>, topics: &mut Vec<String>, frames: &mut Vec<String>) {
        match v {
            Value::String(s) if s.starts_with("/robot/") => {
                let topic = s.split('.').next().unwrap_or(s);
                topics.push(topic.to_owned());
            }
            Value::String(s) if key == Some("followTf") => frames.push(s.clone()),
            Value::Array(items) => items.iter().for_each(|i| walk(i, None, topics, frames)),
            Value::Object(map) => {
                for (k, v) in map {
                    if k.starts_with("/robot/") {
                        topics.push(k.clone());
                    }
                    walk(v, Some(k), topics, frames);
                }
            }
            _ => {}
        }
    }
    let (mut topics, mut frames) = (Vec::new(), Vec::new());
    walk(layout, None, &mut topics, &mut frames);
    topics.sort();
    topics.dedup();
    frames.sort();
    frames.dedup();
    (topics, frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layout_is_renamed_for_the_robot_everywhere() {
        let robot = RobotId::new("crawler-7").expect("id");
        let layout = for_robot(&robot).expect("the template parses");
        let text = layout.to_string();
        assert!(!text.contains("sim-1"), "{text}");
        let (topics, frames) = references(&layout);
        assert_eq!(
            topics,
            [
                "/robot/crawler-7/cmd",
                "/robot/crawler-7/log",
                "/robot/crawler-7/scene",
                "/robot/crawler-7/state"
            ]
        );
        assert_eq!(frames, ["crawler-7/module_0"]);
        // Every panel the layout tree names is configured.
        let panels = layout["configById"].as_object().expect("panels");
        let tree = layout["layout"].to_string();
        for id in panels.keys() {
            assert!(tree.contains(&format!("\"{id}\"")), "{id} not placed");
        }
    }
}
