//! A session file read for review in the browser: the track (every state's columns over a time
//! window, decimated by min/max buckets so that no spike disappears), the events, and the rear
//! module's cross-track error against the front's path (for the summary, which
//! [`crate::logtool`] shares with `msmr-server log summary`).
//!
//! Reading is one pass over the file, finished or still recording (up to its last complete
//! record); the caller runs it off the async runtime.

pub mod layout;

use proto::log::{self, FileRecord};
use proto::{DriveCommand, Event, Message, RobotState};
use serde::Serialize;
use std::collections::VecDeque;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

/// Rows a track answers by default.
pub const DEFAULT_POINTS: usize = 2000;
/// Most rows a track answers.
pub const MAX_POINTS: usize = 20_000;

/// Why a session file could not be read for review.
#[derive(Debug, thiserror::Error)]
pub enum ReviewError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {reason}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
}

fn read(file: &Path, visit: impl FnMut(FileRecord<'_>)) -> Result<(), ReviewError> {
    let error = |reason: String| ReviewError::Read {
        path: file.display().to_string(),
        reason,
    };
    let mut input = BufReader::new(File::open(file).map_err(|e| error(e.to_string()))?);
    log::visit_records(&mut input, visit).map_err(|e| error(e.to_string()))?;
    Ok(())
}

/// A session's states as columns over a time window (see the module docs for decimation). All
/// arrays have the length of `t_ns`; per-module and per-joint columns are one array each.
#[derive(Debug, Clone, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Track {
    /// The robot.
    pub robot: Option<String>,
    /// Modules of the chain (from the first state).
    pub modules: usize,
    /// Joints (one fewer).
    pub joints: usize,
    /// Log time of the session's first and last state, ns.
    pub start_ns: Option<u64>,
    /// See `start_ns`.
    pub end_ns: Option<u64>,
    /// The window asked for, ns (log time).
    pub from_ns: u64,
    /// See `from_ns`.
    pub to_ns: u64,
    /// Whether rows were merged into min/max buckets.
    pub decimated: bool,
    /// Each row's log time (when the server received the state), ns.
    pub t_ns: Vec<u64>,
    /// The robot's mode.
    #[schema(value_type = Vec<String>)]
    pub mode: Vec<proto::Mode>,
    /// Who the newest applied command came from (`teleop`, `api`), or null.
    #[schema(value_type = Vec<Option<String>>)]
    pub source: Vec<Option<proto::Source>>,
    /// Module centres, m, and headings, rad: one array per module.
    pub x: Vec<Vec<f64>>,
    /// See `x`.
    pub y: Vec<Vec<f64>>,
    /// See `x`.
    pub theta: Vec<Vec<f64>>,
    /// Each joint's measured angle, its target and the error, rad.
    pub joint_angle: Vec<Vec<f64>>,
    /// See `joint_angle`.
    pub joint_desired: Vec<Vec<f64>>,
    /// See `joint_angle`.
    pub joint_error: Vec<Vec<f64>>,
    /// The command in force on the robot (after clamping and shaping), m/s and rad/s.
    pub cmd_v: Vec<f64>,
    /// See `cmd_v`.
    pub cmd_omega: Vec<f64>,
    /// The newest command relayed to the robot at or before the row, or null before the first.
    pub asked_v: Vec<Option<f64>>,
    /// See `asked_v`.
    pub asked_omega: Vec<Option<f64>>,
    /// Measured wheel speeds, rad/s, per module.
    pub wheel_right: Vec<Vec<f64>>,
    /// See `wheel_right`.
    pub wheel_left: Vec<Vec<f64>>,
    /// Commanded wheel speeds, rad/s, per module (0 where the state did not say).
    pub wheel_cmd_right: Vec<Vec<f64>>,
    /// See `wheel_cmd_right`.
    pub wheel_cmd_left: Vec<Vec<f64>>,
}

impl Track {
    fn with_chain(modules: usize) -> Self {
        let joints = modules.saturating_sub(1);
        let per = |n: usize| vec![Vec::new(); n];
        Self {
            modules,
            joints,
            x: per(modules),
            y: per(modules),
            theta: per(modules),
            joint_angle: per(joints),
            joint_desired: per(joints),
            joint_error: per(joints),
            wheel_right: per(modules),
            wheel_left: per(modules),
            wheel_cmd_right: per(modules),
            wheel_cmd_left: per(modules),
            ..Self::default()
        }
    }

    fn push(&mut self, t_ns: u64, s: &RobotState, asked: Option<(f64, f64)>) {
        if s.modules.len() != self.modules {
            // A chain that changed mid-file cannot share the columns; such states are skipped.
            return;
        }
        self.t_ns.push(t_ns);
        self.mode.push(s.mode);
        self.source.push(s.last_cmd.as_ref().map(|c| c.source));
        for (k, m) in s.modules.iter().enumerate() {
            self.x[k].push(m.x);
            self.y[k].push(m.y);
            self.theta[k].push(m.theta);
            self.wheel_right[k].push(m.wheel.right);
            self.wheel_left[k].push(m.wheel.left);
            let cmd = m.wheel_cmd.unwrap_or_default();
            self.wheel_cmd_right[k].push(cmd.right);
            self.wheel_cmd_left[k].push(cmd.left);
        }
        for (k, j) in s.joints.iter().enumerate().take(self.joints) {
            self.joint_angle[k].push(j.angle);
            self.joint_desired[k].push(j.desired);
            self.joint_error[k].push(j.error);
        }
        self.cmd_v.push(s.cmd.v);
        self.cmd_omega.push(s.cmd.omega);
        self.asked_v.push(asked.map(|a| a.0));
        self.asked_omega.push(asked.map(|a| a.1));
    }

    /// Merges the rows into `max_points / 2` time buckets of two rows each (see the module
    /// docs); a track within `max_points` is left whole.
    fn decimate(&mut self, max_points: usize) {
        let n = self.t_ns.len();
        let buckets = (max_points / 2).max(1);
        if n <= max_points || n < 2 {
            return;
        }
        let (first, last) = (self.t_ns[0], self.t_ns[n - 1]);
        let span = (last - first).max(1);
        // Each bucket's rows, as an index range.
        let mut ranges: Vec<(usize, usize)> = Vec::with_capacity(buckets);
        let mut start = 0;
        while start < n {
            let b =
                ((self.t_ns[start] - first) as u128 * buckets as u128 / (span as u128 + 1)) as u64;
            let edge = first + ((b + 1) as u128 * (span as u128 + 1) / buckets as u128) as u64;
            let mut end = start + 1;
            while end < n && self.t_ns[end] < edge {
                end += 1;
            }
            ranges.push((start, end));
            start = end;
        }
        let pick = |v: &[u64]| {
            ranges
                .iter()
                .flat_map(|&(a, b)| [v[a], v[b - 1]])
                .collect::<Vec<_>>()
        };
        let ends = |v: &[f64]| {
            ranges
                .iter()
                .flat_map(|&(a, b)| [v[a], v[b - 1]])
                .collect::<Vec<_>>()
        };
        let envelope = |v: &[f64]| {
            ranges
                .iter()
                .flat_map(|&(a, b)| {
                    let part = &v[a..b];
                    let lo = part.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = part.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    [lo, hi]
                })
                .collect::<Vec<_>>()
        };
        let envelope_opt = |v: &[Option<f64>]| {
            ranges
                .iter()
                .flat_map(|&(a, b)| {
                    let part = v[a..b].iter().flatten().copied();
                    let lo = part
                        .clone()
                        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))));
                    let hi = part.fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))));
                    [lo, hi]
                })
                .collect::<Vec<_>>()
        };
        let at_ends = |v: &[proto::Mode]| {
            ranges
                .iter()
                .flat_map(|&(a, b)| [v[a], v[b - 1]])
                .collect::<Vec<_>>()
        };
        let sources = |v: &[Option<proto::Source>]| {
            ranges
                .iter()
                .flat_map(|&(a, b)| [v[a], v[b - 1]])
                .collect::<Vec<_>>()
        };
        let each = |cols: &mut Vec<Vec<f64>>, f: &dyn Fn(&[f64]) -> Vec<f64>| {
            for c in cols.iter_mut() {
                *c = f(c);
            }
        };
        self.t_ns = pick(&self.t_ns);
        self.mode = at_ends(&self.mode);
        self.source = sources(&self.source);
        // Poses are real samples: the bucket's first and last.
        each(&mut self.x, &ends);
        each(&mut self.y, &ends);
        each(&mut self.theta, &ends);
        // Signals carry the bucket's minimum, then its maximum.
        for cols in [
            &mut self.joint_angle,
            &mut self.joint_desired,
            &mut self.joint_error,
            &mut self.wheel_right,
            &mut self.wheel_left,
            &mut self.wheel_cmd_right,
            &mut self.wheel_cmd_left,
        ] {
            each(cols, &envelope);
        }
        self.cmd_v = envelope(&self.cmd_v);
        self.cmd_omega = envelope(&self.cmd_omega);
        self.asked_v = envelope_opt(&self.asked_v);
        self.asked_omega = envelope_opt(&self.asked_omega);
        self.decimated = true;
    }
}

/// Rows of a track as messages arrive: the command asked for so far, and the states in the
/// window.
struct TrackBuilder {
    from: u64,
    to: u64,
    out: Option<Track>,
    asked: Option<(f64, f64)>,
}

impl TrackBuilder {
    fn message(&mut self, schema_name: &str, log_time_ns: u64, data: &[u8]) {
        match schema_name {
            DriveCommand::SCHEMA_NAME => {
                if let Ok(cmd) = DriveCommand::from_json(data) {
                    self.asked = Some((cmd.v, cmd.omega));
                }
            }
            RobotState::SCHEMA_NAME if (self.from..=self.to).contains(&log_time_ns) => {
                let Ok(state) = RobotState::from_json(data) else {
                    return;
                };
                let asked = self.asked;
                self.out
                    .get_or_insert_with(|| Track::with_chain(state.modules.len()))
                    .push(log_time_ns, &state, asked);
            }
            _ => {}
        }
    }
}

/// The track of `file` over `[from_ns, to_ns]` (log time; `None`: from the start, to the end),
/// in at most `max_points` rows (clamped to 2..=[`MAX_POINTS`]).
///
/// A finished file is read through its index: only the chunks that overlap the window, plus
/// the first and last chunk with states (the session's extent) and the last chunk with a
/// command before the window (the command asked for at its start). A file still recording,
/// or cut off, is read through from the start.
pub fn track(
    file: &Path,
    from_ns: Option<u64>,
    to_ns: Option<u64>,
    max_points: usize,
) -> Result<Track, ReviewError> {
    let error = |reason: String| ReviewError::Read {
        path: file.display().to_string(),
        reason,
    };
    let mut builder = TrackBuilder {
        from: from_ns.unwrap_or(0),
        to: to_ns.unwrap_or(u64::MAX),
        out: None,
        asked: None,
    };
    let info = log::read_session_file(file).map_err(|e| error(e.to_string()))?;
    let robot = info.session.get(log::METADATA_ROBOT).cloned();
    let indexed = if info.finished {
        indexed_track(file, robot.as_deref(), &mut builder).map_err(error)?
    } else {
        None
    };
    let (start_ns, end_ns) = match indexed {
        Some(extent) => extent,
        None => {
            builder = TrackBuilder {
                out: None,
                asked: None,
                ..builder
            };
            let (mut start_ns, mut end_ns) = (None, None);
            read(file, |record| {
                if let FileRecord::Message {
                    schema_name,
                    log_time_ns,
                    data,
                    ..
                } = record
                {
                    if schema_name == RobotState::SCHEMA_NAME {
                        start_ns.get_or_insert(log_time_ns);
                        end_ns = Some(log_time_ns);
                    }
                    builder.message(schema_name, log_time_ns, data);
                }
            })?;
            (start_ns, end_ns)
        }
    };
    let mut track = builder.out.unwrap_or_default();
    track.robot = robot;
    track.start_ns = start_ns;
    track.end_ns = end_ns;
    track.from_ns = from_ns.or(start_ns).unwrap_or(0);
    track.to_ns = to_ns.or(end_ns).unwrap_or(0);
    track.decimate(max_points.clamp(2, MAX_POINTS));
    Ok(track)
}

/// Log times of a session's first and last state, ns.
type Extent = (Option<u64>, Option<u64>);

/// The indexed reads of [`track`] for a finished file; the log times of its first and last
/// state, or `None` if the file has no summary after all.
fn indexed_track(
    file: &Path,
    robot: Option<&str>,
    builder: &mut TrackBuilder,
) -> Result<Option<Extent>, String> {
    let Some(robot) = robot.and_then(|r| proto::RobotId::new(r).ok()) else {
        return Ok(None);
    };
    let (state_topic, cmd_topic) = (log::state_topic(&robot), log::cmd_topic(&robot));
    let mut input = File::open(file).map_err(|e| e.to_string())?;
    let query = |topics: &[&String], from_ns, to_ns, newest_first| log::IndexedQuery {
        topics: topics.iter().map(|t| (*t).clone()).collect(),
        from_ns,
        to_ns,
        newest_first,
    };
    // The session's extent: its first and its last state.
    let mut extent = [None, None];
    for (slot, newest_first) in [(0, false), (1, true)] {
        let found = log::visit_indexed(
            &mut input,
            &query(&[&state_topic], None, None, newest_first),
            |record| {
                if let FileRecord::Message { log_time_ns, .. } = record {
                    extent[slot] = Some(log_time_ns);
                }
                log::Visit::Done
            },
        )
        .map_err(|e| e.to_string())?;
        if !found {
            return Ok(None);
        }
    }
    // The command asked for as the window opens: the newest one before it.
    if builder.from > 0 {
        log::visit_indexed(
            &mut input,
            &query(&[&cmd_topic], None, Some(builder.from - 1), true),
            |record| {
                if let FileRecord::Message {
                    schema_name,
                    log_time_ns,
                    data,
                    ..
                } = record
                {
                    builder.message(schema_name, log_time_ns, data);
                }
                log::Visit::Done
            },
        )
        .map_err(|e| e.to_string())?;
    }
    let window = query(
        &[&state_topic, &cmd_topic],
        Some(builder.from),
        Some(builder.to),
        false,
    );
    log::visit_indexed(&mut input, &window, |record| {
        if let FileRecord::Message {
            schema_name,
            log_time_ns,
            data,
            ..
        } = record
        {
            builder.message(schema_name, log_time_ns, data);
        }
        log::Visit::More
    })
    .map_err(|e| e.to_string())?;
    Ok(Some((extent[0], extent[1])))
}

/// One event of a session, on the track's time axis.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct EventRow {
    /// When the server received (or made) it, ns: the track's time axis.
    pub t_ns: u64,
    /// The event's own stamp, ns (its sender's clock).
    pub stamp_ns: u64,
    /// Its kind (`mode`, `estop`, `fault`, `watchdog`, `lease`, `gains`, `mark`, ...).
    pub kind: String,
    /// What happened, in words.
    pub detail: String,
    /// Where, for a mark.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub pose: Option<proto::EventPose>,
}

/// Every event and mark of `file`, in file order.
pub fn events(file: &Path) -> Result<Vec<EventRow>, ReviewError> {
    let mut rows = Vec::new();
    read(file, |record| {
        if let FileRecord::Message {
            schema_name: Event::SCHEMA_NAME,
            log_time_ns,
            data,
            ..
        } = record
            && let Ok(event) = Event::from_json(data)
        {
            rows.push(EventRow {
                t_ns: log_time_ns,
                stamp_ns: event.stamp_ns,
                kind: event.kind.to_string(),
                detail: event.detail,
                pose: event.pose,
            });
        }
    })?;
    Ok(rows)
}

/// The rear module's cross-track error against the path its front module traced: the distance
/// of the rear centre from the front's path over its last [`CrossTrack::MEMORY_M`] (and the
/// straight line behind where it started), counted only while the front moves (a robot
/// standing bent is not tracking badly).
#[derive(Debug, Clone, Default)]
pub struct CrossTrack {
    /// The front's path, thinned to [`CrossTrack::STEP_M`], its last `MEMORY_M` only.
    path: VecDeque<(f64, f64)>,
    length_m: f64,
    max_m: f64,
    sum_m: f64,
    samples: u64,
}

/// Whether the chain is moving: its front module faster than [`CrossTrack::MOVING_M_S`].
/// Tracking figures count only such states: a robot standing with its joint bent is not
/// "tracking badly".
pub fn moving(state: &RobotState) -> bool {
    state
        .modules
        .first()
        .is_some_and(|front| front.v.abs() >= CrossTrack::MOVING_M_S)
}

impl CrossTrack {
    /// How much of the front's path counts, m.
    pub const MEMORY_M: f64 = 1.5;
    /// Spacing of the remembered path, m.
    pub const STEP_M: f64 = 0.01;
    /// Below this front speed the robot counts as standing, m/s.
    pub const MOVING_M_S: f64 = 0.005;

    /// Adds one state.
    pub fn add(&mut self, state: &RobotState) {
        let (Some(front), Some(rear)) = (state.modules.first(), state.modules.last()) else {
            return;
        };
        if state.modules.len() < 2 {
            return;
        }
        match self.path.back() {
            Some(&(x, y)) if (front.x - x).hypot(front.y - y) < Self::STEP_M => {}
            Some(&(x, y)) => {
                self.length_m += (front.x - x).hypot(front.y - y);
                self.path.push_back((front.x, front.y));
            }
            None => {
                // Before the first state the front came straight along its heading: the rear
                // starts on that line, not off the end of an empty path.
                let (dx, dy) = (front.theta.cos(), front.theta.sin());
                self.path
                    .push_back((front.x - Self::MEMORY_M * dx, front.y - Self::MEMORY_M * dy));
                self.path.push_back((front.x, front.y));
                self.length_m = Self::MEMORY_M;
            }
        }
        // Forget the oldest piece only while what is left still spans the memory.
        while self.path.len() > 2 {
            let (a, b) = (self.path[0], self.path[1]);
            let first = (b.0 - a.0).hypot(b.1 - a.1);
            if self.length_m - first < Self::MEMORY_M {
                break;
            }
            self.length_m -= first;
            self.path.pop_front();
        }
        if !moving(state) || self.path.len() < 2 {
            return;
        }
        let distance = self
            .path
            .iter()
            .zip(self.path.iter().skip(1))
            .map(|(&a, &b)| segment_distance((rear.x, rear.y), a, b))
            .fold(f64::INFINITY, f64::min);
        if distance.is_finite() {
            self.max_m = self.max_m.max(distance);
            self.sum_m += distance;
            self.samples += 1;
        }
    }

    /// The largest error while moving, m; `None` if it never moved.
    pub fn max_m(&self) -> Option<f64> {
        (self.samples > 0).then_some(self.max_m)
    }

    /// The mean error while moving, m; `None` if it never moved.
    pub fn mean_m(&self) -> Option<f64> {
        (self.samples > 0).then(|| self.sum_m / self.samples as f64)
    }
}

/// Distance of `p` from the segment `a`-`b`.
fn segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p.0 - (a.0 + t * dx)).hypot(p.1 - (a.1 + t * dy))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track_of(times: &[u64], values: &[f64]) -> Track {
        let mut t = Track::with_chain(2);
        for (&time, &v) in times.iter().zip(values) {
            t.t_ns.push(time);
            t.mode.push(proto::Mode::Teleop);
            t.source.push(None);
            for k in 0..2 {
                t.x[k].push(time as f64);
                t.y[k].push(0.0);
                t.theta[k].push(0.0);
                t.wheel_right[k].push(0.0);
                t.wheel_left[k].push(0.0);
                t.wheel_cmd_right[k].push(0.0);
                t.wheel_cmd_left[k].push(0.0);
            }
            t.joint_angle[0].push(v);
            t.joint_desired[0].push(0.0);
            t.joint_error[0].push(v);
            t.cmd_v.push(v);
            t.cmd_omega.push(0.0);
            t.asked_v.push(None);
            t.asked_omega.push(None);
        }
        t
    }

    /// A 10-minute session at 50 Hz with a command every 5 s (many chunks), finished or left
    /// as a recording leaves it.
    fn long_session(path: &Path, finish: bool) {
        use proto::log::SessionWriter;
        use proto::{CmdInForce, JointState, Mode, ModuleState, RobotId, Source};
        const T0_NS: u64 = 1_765_700_000_000_000_000;
        const PERIOD_NS: u64 = 20_000_000;
        let robot = RobotId::new("r1").expect("id");
        let file = File::create(path).expect("create");
        let mut log = SessionWriter::new(
            std::io::BufWriter::new(file),
            &robot,
            &std::collections::BTreeMap::new(),
        )
        .expect("header");
        log.enable_foxglove(proto::foxglove::ModuleShape::default())
            .expect("foxglove");
        for seq in 0..30_000u64 {
            let t = T0_NS + seq * PERIOD_NS;
            if seq % 250 == 0 {
                let mut cmd = DriveCommand::new(0.01 * (seq / 250) as f64, -0.1, Source::Api);
                cmd.seq = Some(seq);
                log.write_cmd(&cmd, t, t).expect("cmd");
            }
            let x = seq as f64 * 0.001;
            let state = RobotState {
                robot: robot.clone(),
                seq,
                stamp_ns: t,
                mode: Mode::Api,
                modules: vec![
                    ModuleState {
                        x,
                        ..ModuleState::default()
                    },
                    ModuleState {
                        x: x - 0.258,
                        ..ModuleState::default()
                    },
                ],
                joints: vec![JointState {
                    angle: (seq as f64 * 0.01).sin(),
                    ..JointState::default()
                }],
                cmd: CmdInForce { v: 0.1, omega: 0.0 },
                last_cmd: None,
            };
            log.write_state(&state, t + 1, t).expect("state");
        }
        if finish {
            log.finish().expect("finish");
        } else {
            log.flush().expect("flush");
            // Dropping would finish the file: keep it as a recording would leave it.
            std::mem::forget(log);
        }
    }

    #[test]
    fn a_window_read_through_the_index_equals_one_read_from_the_start() {
        let dir = tempfile::tempdir().expect("dir");
        let (finished, recording) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        long_session(&finished, true);
        long_session(&recording, false);
        assert!(log::read_session_file(&finished).expect("read").finished);
        assert!(!log::read_session_file(&recording).expect("read").finished);
        let t0 = 1_765_700_000_000_000_000u64;
        let s = 1_000_000_000u64;
        for (from, to, points) in [
            (None, None, 2000),
            (Some(t0 + 100 * s + 7), Some(t0 + 160 * s), 2000),
            (Some(t0 + 299 * s), Some(t0 + 301 * s), 50),
            (Some(t0 + 1_000 * s), None, 2000),
        ] {
            let indexed = track(&finished, from, to, points).expect("indexed");
            let linear = track(&recording, from, to, points).expect("linear");
            assert_eq!(indexed, linear, "window {from:?}..{to:?}");
        }
        let window =
            track(&finished, Some(t0 + 100 * s + 7), Some(t0 + 160 * s), 5000).expect("window");
        // One minute at 50 Hz (the state at 100 s is 6 ns early, the one at 160 s 1 ns late);
        // the command asked as the window opens came just before it, at 100 s.
        assert_eq!(window.t_ns.len(), 2999);
        assert_eq!(window.asked_v.first().copied().flatten(), Some(0.2));
        assert_eq!(window.start_ns, Some(t0 + 1));
        assert_eq!(window.end_ns, Some(t0 + 29_999 * 20_000_000 + 1));
    }

    #[test]
    fn decimation_keeps_every_spike_and_real_poses() {
        let n = 10_000u64;
        let times: Vec<u64> = (0..n).collect();
        let mut values = vec![0.0; n as usize];
        values[4321] = 9.0;
        values[777] = -5.0;
        let mut t = track_of(&times, &values);
        t.decimate(100);
        assert!(t.decimated);
        assert!(t.t_ns.len() <= 100, "{}", t.t_ns.len());
        assert_eq!(t.t_ns.len(), t.joint_error[0].len());
        let max = t.joint_error[0].iter().copied().fold(f64::MIN, f64::max);
        let min = t.joint_error[0].iter().copied().fold(f64::MAX, f64::min);
        assert_eq!((max, min), (9.0, -5.0), "no spike disappears");
        // Poses are samples that exist: x equals the row's time here.
        assert!(
            t.x[0]
                .iter()
                .zip(&t.t_ns)
                .all(|(&x, &time)| x == time as f64)
        );
        assert!(t.t_ns.windows(2).all(|w| w[0] <= w[1]));
        // Within the budget nothing changes.
        let mut small = track_of(&times[..50], &values[..50]);
        small.decimate(100);
        assert!(!small.decimated && small.t_ns.len() == 50);
    }

    #[test]
    fn the_rear_on_the_front_path_has_no_error_and_standing_does_not_count() {
        let state = |front: (f64, f64), rear: (f64, f64), v: f64| {
            let mut s: RobotState =
                serde_json::from_str(include_str!("review/state.json")).expect("a state");
            s.modules[0].x = front.0;
            s.modules[0].y = front.1;
            s.modules[0].v = v;
            s.modules[1].x = rear.0;
            s.modules[1].y = rear.1;
            s
        };
        let mut on_path = CrossTrack::default();
        for k in 0..200 {
            let x = k as f64 * 0.005;
            on_path.add(&state((x, 0.0), (x - 0.26, 0.0), 0.1));
        }
        assert!(
            on_path.max_m().is_some_and(|m| m < 1e-9),
            "{:?}",
            on_path.max_m()
        );
        let mut off = CrossTrack::default();
        for k in 0..200 {
            let x = k as f64 * 0.005;
            off.add(&state((x, 0.0), (x - 0.26, 0.02), 0.1));
        }
        assert!(off.max_m().is_some_and(|m| (m - 0.02).abs() < 1e-9));
        let mut standing = CrossTrack::default();
        for _ in 0..10 {
            standing.add(&state((0.0, 0.0), (-0.2, 0.1), 0.0));
        }
        assert_eq!(standing.max_m(), None);
    }
}
