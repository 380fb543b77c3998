//! `run.mcap`: a simulated run written with the same topics and schemas as a session log.
//!
//! States go out at the state rate (50 Hz), commands whenever the scenario's request changes,
//! and events at the start and at the turn entry. Stamps are the wall clock at the start of the
//! write plus simulated time, so a log viewer shows the run at its real pace.

use crate::control::kinematics::Twist;
use crate::link::{joint_state, module_state};
use crate::sim::{Sample, Scenario};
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
            .poses()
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
            .joints_rad()
            .iter()
            .zip(sample.desired_rad())
            .zip(sample.terms())
            .map(|((&angle, &desired), t)| joint_state(angle, desired, t))
            .collect(),
        cmd: CmdInForce {
            v: sample.cmd.v_m_s,
            omega: sample.cmd.omega_rad_s,
        },
        last_cmd: last,
        estop_input: false,
    }
}

/// `run.mcap`, written as the run goes.
pub struct SimLog {
    log: SessionWriter<BufWriter<File>>,
    robot: RobotId,
    start_ns: u64,
    period_s: f64,
    every: usize,
    tick: usize,
    last_request: Option<Twist>,
    last_cmd: Option<LastCmd>,
    cmd_seq: u64,
}

/// Bytes gathered before a write to the file.
const FILE_BUFFER_BYTES: usize = 1 << 20;

impl SimLog {
    /// Creates `path` for a run of `s` whose simulated time 0 is the wall-clock `start_ns`.
    pub fn create(path: &Path, s: &Scenario, start_ns: u64) -> Result<Self, SimLogError> {
        let robot = RobotId::new(SIM_ROBOT_ID)?;
        let file = File::create(path).map_err(|source| SimLogError::Io {
            path: path.display().to_string(),
            source,
        })?;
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
        let out = BufWriter::with_capacity(FILE_BUFFER_BYTES, file);
        let mut log = SessionWriter::new(out, &robot, &metadata)?;
        // The same topics as a session log: Foxglove's 3D chain and log panel too.
        log.enable_foxglove(proto::foxglove::ModuleShape::default())?;
        let start = Self::event_at(&robot, start_ns, 0.0, "mode", "api: scenario started");
        log.write_event(&start, start.stamp_ns, start.stamp_ns)?;
        Ok(Self {
            log,
            robot,
            start_ns,
            period_s: s.params.control_period_s(),
            every: (s.params.control_hz / STATE_HZ).round().max(1.0) as usize,
            tick: 0,
            last_request: None,
            last_cmd: None,
            cmd_seq: 0,
        })
    }

    fn event_at(robot: &RobotId, start_ns: u64, t_s: f64, kind: &str, detail: &str) -> Event {
        Event {
            pose: None,
            robot: robot.clone(),
            stamp_ns: to_ns(start_ns, t_s),
            kind: proto::event::EventKind::from_name(kind),
            detail: detail.to_string(),
        }
    }

    /// Records a tick: a command whenever the scenario's request changes (an event at the turn
    /// entry), a state every tick at the state rate.
    pub fn record(&mut self, sample: &Sample) -> Result<(), SimLogError> {
        let i = self.tick;
        self.tick += 1;
        if self.last_request != Some(sample.request) {
            let applied_ns = to_ns(self.start_ns, sample.t_s - self.period_s);
            let cmd = DriveCommand {
                v: sample.request.v_m_s,
                omega: sample.request.omega_rad_s,
                seq: Some(self.cmd_seq),
                source: Source::Api,
                sent_ns: Some(applied_ns),
            };
            self.log.write_cmd(&cmd, applied_ns, applied_ns)?;
            if self.cmd_seq > 0 {
                let detail = format!("turn entry: omega {:.4} rad/s", cmd.omega);
                let entry = Self::event_at(&self.robot, self.start_ns, sample.t_s, "mode", &detail);
                self.log
                    .write_event(&entry, entry.stamp_ns, entry.stamp_ns)?;
            }
            self.last_cmd = Some(LastCmd::from_cmd(&cmd, applied_ns, applied_ns));
            self.last_request = Some(sample.request);
            self.cmd_seq += 1;
        }
        if i.is_multiple_of(self.every) {
            let stamp = to_ns(self.start_ns, sample.t_s);
            // From 1, as an agent counts its states.
            let seq = (i / self.every) as u64 + 1;
            let state = robot_state(&self.robot, seq, stamp, sample, self.last_cmd);
            self.log.write_state(&state, stamp, stamp)?;
        }
        Ok(())
    }

    /// Writes the summary and the indexes.
    pub fn finish(self) -> Result<(), SimLogError> {
        self.log.finish()?;
        Ok(())
    }
}
