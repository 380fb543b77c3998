//! `run.mcap`: a simulated run written with the same topics and schemas as a session log.
//!
//! States go out at the state rate (50 Hz), commands whenever the scenario's request changes,
//! and events at the start and at the turn entry. Stamps are the wall clock at the start of the
//! write plus simulated time, so a log viewer shows the run at its real pace.

use crate::link::{joint_state, module_state};
use crate::sim::{Run, Sample};
use proto::keys::RobotId;
use proto::log::{LogError, SessionWriter};
use proto::state::{CmdInForce, LastCmd, Mode};
use proto::{DriveCommand, Event, RobotState, Source};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// The robot id simulated runs are logged under.
pub const SIM_ROBOT_ID: &str = "sim";

/// Rate of the state topic, Hz (the contract's default state rate).
pub const STATE_HZ: f64 = 50.0;

/// A failure writing the log.
#[derive(Debug, thiserror::Error)]
pub enum SimLogError {
    /// The file could not be created.
    #[error("cannot create {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer failed or a message did not validate.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The robot id is invalid.
    #[error(transparent)]
    RobotId(#[from] proto::keys::RobotIdError),
}

fn to_ns(start_ns: u64, t_s: f64) -> u64 {
    start_ns + (t_s * 1e9).round() as u64
}

/// The contract's `RobotState` for one sample.
pub fn robot_state(
    robot: &RobotId,
    seq: u64,
    stamp_ns: u64,
    sample: &Sample,
    last: Option<LastCmd>,
) -> RobotState {
    RobotState {
        robot: robot.clone(),
        seq,
        stamp_ns,
        mode: Mode::Api,
        modules: sample
            .poses
            .iter()
            .enumerate()
            .map(|(i, &(x, y, theta))| {
                let pose = nalgebra::Isometry2::new(nalgebra::Vector2::new(x, y), theta);
                module_state(
                    &pose,
                    sample.twists[i],
                    sample.wheel_rad_s[i],
                    sample.wheel_cmd[i],
                )
            })
            .collect(),
        joints: sample
            .joints_rad
            .iter()
            .zip(&sample.desired_rad)
            .zip(&sample.terms)
            .map(|((&angle, &desired), t)| joint_state(angle, desired, t))
            .collect(),
        cmd: CmdInForce {
            v: sample.cmd.v_m_s,
            omega: sample.cmd.omega_rad_s,
        },
        last_cmd: last,
    }
}

/// Writes `run` to `path` as an MCAP session log.
pub fn write(run: &Run, path: &Path, start_ns: u64) -> Result<(), SimLogError> {
    let robot = RobotId::new(SIM_ROBOT_ID)?;
    let file = File::create(path).map_err(|source| SimLogError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let s = &run.scenario;
    let metadata: BTreeMap<String, String> = [
        ("source", "robot-agent sim".to_string()),
        ("plant", format!("{:?}", s.plant).to_lowercase()),
        ("law", format!("{:?}", s.strategy.law).to_lowercase()),
        (
            "anti_windup",
            format!("{:?}", s.strategy.follower().anti_windup).to_lowercase(),
        ),
        ("speed_m_s", s.speed_m_s.to_string()),
        ("radius_m", s.radius_m.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let mut log = SessionWriter::new(BufWriter::new(file), &robot, &metadata)?;
    let event = |t_s: f64, kind: &str, detail: String| Event {
        pose: None,
        robot: robot.clone(),
        stamp_ns: to_ns(start_ns, t_s),
        kind: proto::event::EventKind::from_name(kind),
        detail,
    };
    let start = event(0.0, "mode", "api: scenario started".into());
    log.write_event(&start, start.stamp_ns, start.stamp_ns)?;
    let every = (s.params.control_hz / STATE_HZ).round().max(1.0) as usize;
    let mut last_request = None;
    let mut last_cmd: Option<LastCmd> = None;
    let mut cmd_seq = 0u64;
    for (i, sample) in run.samples.iter().enumerate() {
        let applied_ns = to_ns(start_ns, sample.t_s - s.params.control_period_s());
        if last_request != Some(sample.request) {
            let cmd = DriveCommand {
                v: sample.request.v_m_s,
                omega: sample.request.omega_rad_s,
                seq: Some(cmd_seq),
                source: Source::Api,
                sent_ns: Some(applied_ns),
            };
            log.write_cmd(&cmd, applied_ns, applied_ns)?;
            if cmd_seq > 0 {
                let entry = event(
                    sample.t_s,
                    "mode",
                    format!("turn entry: omega {:.4} rad/s", cmd.omega),
                );
                log.write_event(&entry, entry.stamp_ns, entry.stamp_ns)?;
            }
            last_cmd = Some(LastCmd::from_cmd(&cmd, applied_ns, applied_ns));
            last_request = Some(sample.request);
            cmd_seq += 1;
        }
        if i % every == 0 {
            let stamp = to_ns(start_ns, sample.t_s);
            let state = robot_state(&robot, (i / every) as u64, stamp, sample, last_cmd);
            log.write_state(&state, stamp, stamp)?;
        }
    }
    log.finish()?;
    Ok(())
}
