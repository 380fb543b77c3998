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
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fs::File;
use std::io::BufReader;
use std::ops::Range;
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

fn read<V: Into<log::Visit>>(
    file: &Path,
    visit: impl FnMut(FileRecord<'_>) -> V,
) -> Result<(), ReviewError> {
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

    /// Rows held.
    fn len(&self) -> usize {
        self.t_ns.len()
    }

    /// Forgets the rows before `start`.
    fn forget_before(&mut self, start: usize) {
        self.t_ns.drain(..start);
        self.mode.drain(..start);
        self.source.drain(..start);
        self.asked_v.drain(..start);
        self.asked_omega.drain(..start);
        let numbers = (self.x.iter_mut())
            .chain(self.y.iter_mut())
            .chain(self.theta.iter_mut())
            .chain(self.joint_angle.iter_mut())
            .chain(self.joint_desired.iter_mut())
            .chain(self.joint_error.iter_mut())
            .chain(self.wheel_right.iter_mut())
            .chain(self.wheel_left.iter_mut())
            .chain(self.wheel_cmd_right.iter_mut())
            .chain(self.wheel_cmd_left.iter_mut())
            .chain([&mut self.cmd_v, &mut self.cmd_omega]);
        for column in numbers {
            column.drain(..start);
        }
    }

    /// Adds `src`'s rows `rows` as one bucket of two rows: poses (and time, mode, source) are
    /// the bucket's first and last samples; every other number is its minimum, then its
    /// maximum.
    fn push_bucket(&mut self, src: &Track, rows: Range<usize>) {
        let (a, z) = (rows.start, rows.end - 1);
        self.t_ns.extend([src.t_ns[a], src.t_ns[z]]);
        self.mode.extend([src.mode[a], src.mode[z]]);
        self.source.extend([src.source[a], src.source[z]]);
        let poses = pairs(&mut self.x, &src.x)
            .chain(pairs(&mut self.y, &src.y))
            .chain(pairs(&mut self.theta, &src.theta));
        for (to, from) in poses {
            to.extend([from[a], from[z]]);
        }
        let signals = pairs(&mut self.joint_angle, &src.joint_angle)
            .chain(pairs(&mut self.joint_desired, &src.joint_desired))
            .chain(pairs(&mut self.joint_error, &src.joint_error))
            .chain(pairs(&mut self.wheel_right, &src.wheel_right))
            .chain(pairs(&mut self.wheel_left, &src.wheel_left))
            .chain(pairs(&mut self.wheel_cmd_right, &src.wheel_cmd_right))
            .chain(pairs(&mut self.wheel_cmd_left, &src.wheel_cmd_left))
            .chain([
                (&mut self.cmd_v, &src.cmd_v),
                (&mut self.cmd_omega, &src.cmd_omega),
            ]);
        for (to, from) in signals {
            let part = &from[a..=z];
            let lo = part.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = part.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            to.extend([lo, hi]);
        }
        for (to, from) in [
            (&mut self.asked_v, &src.asked_v),
            (&mut self.asked_omega, &src.asked_omega),
        ] {
            let part = from[a..=z].iter().flatten().copied();
            let lo = part.clone().reduce(f64::min);
            let hi = part.reduce(f64::max);
            to.extend([lo, hi]);
        }
    }
}

/// Each column of `to` beside the same column of `from`.
fn pairs<'a>(
    to: &'a mut [Vec<f64>],
    from: &'a [Vec<f64>],
) -> impl Iterator<Item = (&'a mut Vec<f64>, &'a Vec<f64>)> {
    to.iter_mut().zip(from)
}

/// The time buckets of a decimated window: `max_points / 2` of equal length, from the window's
/// first state to its last.
#[derive(Debug, Clone, Copy)]
struct Grid {
    first_ns: u64,
    /// The buckets' total length, ns (at least 2).
    span_ns: u128,
    buckets: u128,
}

impl Grid {
    fn new(first_ns: u64, last_ns: u64, max_points: usize) -> Self {
        Self {
            first_ns,
            span_ns: u128::from(last_ns.saturating_sub(first_ns).max(1)) + 1,
            buckets: (max_points as u128 / 2).max(1),
        }
    }

    /// The bucket of a row at `t_ns` (a row outside the window goes to the nearest end).
    fn bucket(&self, t_ns: u64) -> u128 {
        let offset = u128::from(t_ns.saturating_sub(self.first_ns));
        (offset * self.buckets / self.span_ns).min(self.buckets - 1)
    }

    /// The rows of `t_ns` (in time order) grouped by bucket, as index ranges.
    fn groups(&self, t_ns: &[u64]) -> Vec<Range<usize>> {
        let mut start = 0;
        t_ns.chunk_by(|a, b| self.bucket(*a) == self.bucket(*b))
            .map(|group| {
                start += group.len();
                start - group.len()..start
            })
            .collect()
    }
}

/// A track built as its messages arrive, in memory bounded by `max_points`: the rows are kept
/// whole while they fit; once they go past, they are folded into the grid's buckets, and from
/// then on each bucket is folded as soon as a row of the next one arrives, and the bucket being
/// filled is summed up every [`PARTIAL_ROWS`] rows. The grid is made before the rows are read (from the
/// window's first and last state), so a window of an 8-hour session is never held whole.
struct TrackBuilder {
    from: u64,
    to: u64,
    max_points: usize,
    grid: Grid,
    /// The newest command relayed so far.
    asked: Option<(f64, f64)>,
    /// The rows not folded yet: all of them while they fit, then the current bucket's.
    rows: Option<Track>,
    /// The buckets folded so far, once the rows went past `max_points`.
    folded: Option<Track>,
    /// Room to sum up the current bucket in.
    summed: Track,
}

/// Rows of one bucket held before they are summed up in two (see [`TrackBuilder`]).
const PARTIAL_ROWS: usize = 256;

impl TrackBuilder {
    fn new(from: u64, to: u64, grid: Grid, max_points: usize) -> Self {
        Self {
            from,
            to,
            max_points,
            grid,
            asked: None,
            rows: None,
            folded: None,
            summed: Track::default(),
        }
    }

    fn record(&mut self, record: &FileRecord<'_>) {
        let FileRecord::Message {
            schema_name,
            log_time_ns,
            data,
            ..
        } = *record
        else {
            return;
        };
        match schema_name {
            DriveCommand::SCHEMA_NAME => {
                if let Ok(cmd) = DriveCommand::from_json(data) {
                    self.asked = Some((cmd.v, cmd.omega));
                }
            }
            RobotState::SCHEMA_NAME if (self.from..=self.to).contains(&log_time_ns) => {
                if let Ok(state) = RobotState::from_json(data) {
                    self.state(log_time_ns, &state);
                }
            }
            _ => {}
        }
    }

    fn state(&mut self, t_ns: u64, state: &RobotState) {
        let rows = self
            .rows
            .get_or_insert_with(|| Track::with_chain(state.modules.len()));
        if let Some(folded) = &mut self.folded {
            if rows
                .t_ns
                .first()
                .is_some_and(|&t| self.grid.bucket(t) != self.grid.bucket(t_ns))
            {
                folded.push_bucket(rows, 0..rows.len());
                rows.forget_before(rows.len());
            } else if rows.len() >= PARTIAL_ROWS {
                // A long bucket is summed up as it fills: its two rows (first and last samples,
                // minima and maxima) fold with the rest exactly as the rows they stand for.
                let summed = &mut self.summed;
                summed.forget_before(summed.len());
                summed.push_bucket(rows, 0..rows.len());
                std::mem::swap(rows, summed);
            }
            rows.push(t_ns, state, self.asked);
            return;
        }
        rows.push(t_ns, state, self.asked);
        if rows.len() > self.max_points {
            // Past the budget: fold every full bucket; the last may still grow.
            let groups = self.grid.groups(&rows.t_ns);
            if let Some((current, full)) = groups.split_last() {
                let mut folded = Track::with_chain(rows.modules);
                for group in full {
                    folded.push_bucket(rows, group.clone());
                }
                rows.forget_before(current.start);
                self.summed = Track::with_chain(rows.modules);
                self.folded = Some(folded);
            }
        }
    }

    /// Whether the rows went past `max_points` and are being folded into the grid.
    fn folding(&self) -> bool {
        self.folded.is_some()
    }

    fn finish(self) -> Track {
        match (self.rows, self.folded) {
            (None, _) => Track::default(),
            (Some(rows), None) => rows,
            (Some(rows), Some(mut folded)) => {
                if rows.len() > 0 {
                    folded.push_bucket(&rows, 0..rows.len());
                }
                folded.decimated = true;
                folded
            }
        }
    }
}

/// The track of `file` over `[from_ns, to_ns]` (log time; `None`: from the start, to the end),
/// in at most `max_points` rows (clamped to 2..=[`MAX_POINTS`]), in memory bounded by
/// `max_points` whatever the window's length.
///
/// A finished file is read through its index: only the chunks that overlap the window, plus
/// the first and last chunk with states (the session's extent, and the window's first and last
/// state) and the last chunk with a command before the window (the command asked for at its
/// start). A file still recording, or cut off, is read through from the start (twice if it
/// holds more messages than `max_points`: once for the window's first and last state).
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
    let max_points = max_points.clamp(2, MAX_POINTS);
    let window = (from_ns.unwrap_or(0), to_ns.unwrap_or(u64::MAX));
    // A finished file is read by its index; one still recording (or cut off) through, twice.
    let finished = log::read_finished_session_file(file).map_err(|e| error(e.to_string()))?;
    let robot = finished
        .as_ref()
        .and_then(|info| info.session.get(log::METADATA_ROBOT).cloned());
    let indexed = match finished {
        Some(_) => indexed_track(file, robot.as_deref(), window, max_points).map_err(error)?,
        None => None,
    };
    let (mut track, (start_ns, end_ns), robot) = match indexed {
        Some((track, extent)) => (track, extent, robot),
        None => {
            let (track, extent, named) = linear_track(file, &Resume::Start, window, max_points)?;
            (track, extent, robot.or(named))
        }
    };
    track.robot = robot;
    track.start_ns = start_ns;
    track.end_ns = end_ns;
    track.from_ns = from_ns.or(start_ns).unwrap_or(0);
    track.to_ns = to_ns.or(end_ns).unwrap_or(0);
    Ok(track)
}

/// The track of a file still being recorded over `[from_ns, to_ns]`, as [`track`] answers it,
/// read on from `mark` (made by a read of the same file up to a point before the window) up
/// to byte `end` (a record boundary: the recording's last flush): a review page refreshing
/// the tail of a long recording costs what it asks for, not the whole file each time. A window
/// that begins before the mark's last message is read from the start instead.
pub fn track_on(
    file: &Path,
    mark: &ReadMark,
    end: u64,
    from_ns: u64,
    to_ns: Option<u64>,
    max_points: usize,
) -> Result<Track, ReviewError> {
    if from_ns <= mark.last_log_ns {
        return track(file, Some(from_ns), to_ns, max_points);
    }
    let max_points = max_points.clamp(2, MAX_POINTS);
    let window = (from_ns, to_ns.unwrap_or(u64::MAX));
    let (mut track, (start_ns, end_ns), robot) =
        linear_track(file, &Resume::At(mark, end), window, max_points)?;
    track.robot = robot;
    track.start_ns = start_ns;
    track.end_ns = end_ns;
    track.from_ns = from_ns;
    track.to_ns = to_ns.or(end_ns).unwrap_or(0);
    Ok(track)
}

/// A place to read a recording on from ([`track_on`], [`visit_events_on`]): where a read of
/// it stopped, what the track needs of what came before, and how many events of each kind
/// came before.
#[derive(Debug, Clone)]
pub struct ReadMark {
    point: log::ReadPoint,
    seen: TrackFollower,
    /// The newest log time of a message before the point: those after it are no older (the
    /// recorder keeps log times in order within a file).
    last_log_ns: u64,
    /// The events before the point, by kind (as [`EventRow::kind`] names them); `None` when
    /// there are too many kinds to keep with every mark ([`MARK_KINDS`]).
    events: Option<std::sync::Arc<BTreeMap<String, u64>>>,
}

/// Most event kinds, and bytes of their names, a mark keeps its counts of: a session has a
/// dozen kinds; a robot that makes up a kind for every event (any name is a kind) would
/// otherwise have its map copied into every mark. Beyond, events reads of that recording are
/// read from its start.
pub const MARK_KINDS: (usize, usize) = (64, 4096);

impl ReadMark {
    /// The newest log time of a message before the mark, ns.
    pub fn last_log_ns(&self) -> u64 {
        self.last_log_ns
    }

    /// Bytes before the mark.
    pub fn offset(&self) -> u64 {
        self.point.offset()
    }

    /// How many of the events after the mark an events read (those of `kinds`, `None` for
    /// every kind, in the log-time window `[from_ns, _]`, leaving out the first `offset`)
    /// leaves out when read on from the mark: `offset` less those of its events that came
    /// before the mark. `None` when that cannot be told from the mark (a window that begins
    /// before the mark's last message, other than at the session's start), or when the read
    /// leaves out fewer than the mark has before it. (A window that ends before the mark needs
    /// no rule of its own: the read leaves out at least every event of it before the mark, and
    /// none after the mark is in it, so it answers nothing, as it should.)
    pub fn events_left_out(
        &self,
        (from_ns, _): (u64, u64),
        kinds: Option<&BTreeSet<String>>,
        offset: u64,
    ) -> Option<u64> {
        let before = if from_ns > self.last_log_ns {
            0
        } else if from_ns == 0 {
            self.events
                .as_ref()?
                .iter()
                .filter(|(kind, _)| kinds.is_none_or(|k| k.contains(*kind)))
                .map(|(_, n)| n)
                .sum()
        } else {
            return None;
        };
        offset.checked_sub(before)
    }
}

/// What a track needs to know of a recording's records read so far, to read on from where
/// they stopped ([`ReadMark`]): the robot, the first and last state, the newest command.
#[derive(Debug, Clone, Default)]
pub struct TrackFollower {
    robot: Option<String>,
    extent: Extent,
    asked: Option<(f64, f64)>,
    last_log_ns: u64,
}

impl TrackFollower {
    /// Takes in the next record of the file.
    pub fn see(&mut self, record: &FileRecord<'_>) {
        match record {
            FileRecord::Metadata(m) if m.name == log::SESSION_METADATA_NAME => {
                self.robot = m.metadata.get(log::METADATA_ROBOT).cloned();
            }
            FileRecord::Metadata(_) => {}
            FileRecord::Message {
                schema_name,
                log_time_ns,
                data,
                ..
            } => {
                self.last_log_ns = self.last_log_ns.max(*log_time_ns);
                match *schema_name {
                    RobotState::SCHEMA_NAME => {
                        self.extent.0.get_or_insert(*log_time_ns);
                        self.extent.1 = Some(*log_time_ns);
                    }
                    DriveCommand::SCHEMA_NAME => {
                        if let Ok(cmd) = DriveCommand::from_json(data) {
                            self.asked = Some((cmd.v, cmd.omega));
                        }
                    }
                    _ => {}
                }
            }
        }
    }

    /// The mark of the records seen so far, which end at `point` and hold `events` by kind
    /// (the summary's count of the same records).
    pub fn mark(&self, point: &log::ReadPoint, events: &BTreeMap<String, u64>) -> ReadMark {
        let (kinds, bytes) = MARK_KINDS;
        let kept = events.len() <= kinds && events.keys().map(String::len).sum::<usize>() <= bytes;
        ReadMark {
            point: point.clone(),
            seen: self.clone(),
            last_log_ns: self.last_log_ns,
            events: kept.then(|| std::sync::Arc::new(events.clone())),
        }
    }
}

/// Where [`linear_track`] reads from.
enum Resume<'a> {
    /// The file's start, to its last complete record.
    Start,
    /// A mark, to a byte (a record boundary).
    At(&'a ReadMark, u64),
}

impl Resume<'_> {
    /// Reads the file from here, each record to `visit` (until it answers [`log::Visit::Done`]).
    fn read<V: Into<log::Visit>>(
        &self,
        file: &Path,
        mut visit: impl FnMut(FileRecord<'_>) -> V,
    ) -> Result<(), ReviewError> {
        let (mark, end) = match self {
            Resume::Start => return read(file, visit),
            Resume::At(mark, end) => (mark, *end),
        };
        let error = |reason: String| ReviewError::Read {
            path: file.display().to_string(),
            reason,
        };
        let mut input = BufReader::new(File::open(file).map_err(|e| error(e.to_string()))?);
        let mut point = mark.point.clone();
        let read = log::visit_records_from(&mut input, &mut point, end, &mut visit)
            .map_err(|e| error(e.to_string()))?;
        if read == log::ReadEnd::CutOff {
            return Err(error(format!("a damaged record before byte {end}")));
        }
        Ok(())
    }

    /// What came before: the robot, the first and last state, the newest command.
    fn before(&self) -> TrackFollower {
        match self {
            Resume::Start => TrackFollower::default(),
            Resume::At(mark, _) => mark.seen.clone(),
        }
    }
}

/// Log times of a session's first and last state, ns.
type Extent = (Option<u64>, Option<u64>);

/// The grid of a window whose first and last state are `ends` (any grid if it has none).
fn grid_of(ends: Extent, max_points: usize) -> Grid {
    let first = ends.0.unwrap_or(0);
    Grid::new(first, ends.1.unwrap_or(first), max_points)
}

/// The indexed reads of [`track`] for a finished file, with the log times of its first and
/// last state; `None` if the file has no summary after all.
fn indexed_track(
    file: &Path,
    robot: Option<&str>,
    (from, to): (u64, u64),
    max_points: usize,
) -> Result<Option<(Track, Extent)>, String> {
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
    // The first and last state between two log times: one chunk read for each.
    let mut ends = |from_ns, to_ns| -> Result<Option<Extent>, String> {
        let mut found = [None, None];
        for (slot, newest_first) in [(0, false), (1, true)] {
            let indexed = log::visit_indexed(
                &mut input,
                &query(&[&state_topic], from_ns, to_ns, newest_first),
                |record| {
                    if let FileRecord::Message { log_time_ns, .. } = record {
                        found[slot] = Some(log_time_ns);
                    }
                    log::Visit::Done
                },
            )
            .map_err(|e| e.to_string())?;
            if !indexed {
                return Ok(None);
            }
        }
        Ok(Some((found[0], found[1])))
    };
    let Some(extent) = ends(None, None)? else {
        return Ok(None);
    };
    let window_ends = if (from, to) == (0, u64::MAX) {
        extent
    } else {
        ends(Some(from), Some(to))?.unwrap_or_default()
    };
    let mut builder = TrackBuilder::new(from, to, grid_of(window_ends, max_points), max_points);
    // The command asked for as the window opens: the newest one before it.
    if from > 0 {
        log::visit_indexed(
            &mut input,
            &query(&[&cmd_topic], None, Some(from - 1), true),
            |record| {
                builder.record(&record);
                log::Visit::Done
            },
        )
        .map_err(|e| e.to_string())?;
    }
    let window = query(&[&state_topic, &cmd_topic], Some(from), Some(to), false);
    log::visit_indexed(&mut input, &window, |record| {
        builder.record(&record);
        log::Visit::More
    })
    .map_err(|e| e.to_string())?;
    Ok(Some((builder.finish(), extent)))
}

/// The reads of [`track`] for a file without an index (still recording, or cut off), from
/// `from` on: with the log times of its first and last state, and the robot its metadata
/// names. One pass, if the window's rows fit in `max_points`; else a first pass finds the
/// window's first and last state, for the grid, and a second folds the rows into it.
fn linear_track(
    file: &Path,
    from: &Resume<'_>,
    (start, mut to): (u64, u64),
    max_points: usize,
) -> Result<(Track, Extent, Option<String>), ReviewError> {
    let is_state = |record: &FileRecord<'_>| match record {
        FileRecord::Message {
            schema_name,
            log_time_ns,
            ..
        } => (*schema_name == RobotState::SCHEMA_NAME).then_some(*log_time_ns),
        FileRecord::Metadata(_) => None,
    };
    let before = from.before();
    let mut seen = before.clone();
    let mut window_ends: Extent = (None, None);
    // The rows kept whole while they fit (no grid needed); dropped once they do not.
    let mut whole = Some(TrackBuilder::new(
        start,
        to,
        grid_of((None, None), max_points),
        max_points,
    ));
    if let Some(builder) = &mut whole {
        builder.asked = before.asked;
    }
    from.read(file, |record| {
        seen.see(&record);
        if let Some(t) = is_state(&record).filter(|t| (start..=to).contains(t)) {
            window_ends.0.get_or_insert(t);
            window_ends.1 = Some(t);
        }
        if let Some(builder) = &mut whole {
            builder.record(&record);
            if builder.folding() {
                whole = None;
            }
        }
    })?;
    if let Some(builder) = whole {
        return Ok((builder.finish(), seen.extent, seen.robot));
    }
    // A recording grows while it is read: what came after the look above is left out, so the
    // rows never outgrow the grid made for them.
    if let Some(last) = window_ends.1 {
        to = to.min(last);
    }
    let mut builder = TrackBuilder::new(start, to, grid_of(window_ends, max_points), max_points);
    builder.asked = before.asked;
    let mut seen = before;
    from.read(file, |record| {
        seen.see(&record);
        builder.record(&record);
    })?;
    Ok((builder.finish(), seen.extent, seen.robot))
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

/// Every event and mark of the session whose log time is in `[from_ns, to_ns]` (inclusive),
/// in order, each handed to `visit` as it is read (a session's events are not held: a fault
/// flapping at the control rate for a day makes millions), until it answers
/// [`log::Visit::Done`] (a client gone: the rest is not read). A window of a finished file is
/// read through its index (only the chunks that overlap it); a whole session, or a file still
/// recording, from its start.
pub fn visit_events<V: Into<log::Visit>>(
    file: &Path,
    (from_ns, to_ns): (u64, u64),
    mut visit: impl FnMut(EventRow) -> V,
) -> Result<(), ReviewError> {
    let mut take = |record: FileRecord<'_>| match event_row(record, (from_ns, to_ns)) {
        Some(row) => visit(row).into(),
        None => log::Visit::More,
    };
    let error = |reason: String| ReviewError::Read {
        path: file.display().to_string(),
        reason,
    };
    if from_ns > to_ns {
        return Ok(());
    }
    if (from_ns, to_ns) != (0, u64::MAX)
        && log::read_finished_session_file(file)
            .map_err(|e| error(e.to_string()))?
            .is_some()
    {
        let mut input = File::open(file).map_err(|e| error(e.to_string()))?;
        let query = log::IndexedQuery {
            topics: Vec::new(),
            from_ns: Some(from_ns),
            to_ns: Some(to_ns),
            newest_first: false,
        };
        let indexed =
            log::visit_indexed(&mut input, &query, &mut take).map_err(|e| error(e.to_string()))?;
        if indexed {
            return Ok(());
        }
    }
    read(file, take)
}

/// The events of a file still being recorded in `[from_ns, to_ns]`, as [`visit_events`]
/// hands them over, but only those after `mark` (made by a read of the same file), read on
/// from it up to byte `end` (a record boundary: the recording's last flush). A review page
/// refreshing a long recording's events then reads what the file grew by, not all of it
/// ([`ReadMark::events_left_out`] says how many of these a read with an `offset` leaves out).
pub fn visit_events_on<V: Into<log::Visit>>(
    file: &Path,
    mark: &ReadMark,
    end: u64,
    window: (u64, u64),
    mut visit: impl FnMut(EventRow) -> V,
) -> Result<(), ReviewError> {
    if window.0 > window.1 {
        return Ok(());
    }
    Resume::At(mark, end).read(file, |record| match event_row(record, window) {
        Some(row) => visit(row).into(),
        None => log::Visit::More,
    })
}

/// The event `record` holds, if it is one whose log time is in `[from_ns, to_ns]` (an event
/// that does not parse is left out, as the summary leaves it uncounted).
fn event_row(record: FileRecord<'_>, (from_ns, to_ns): (u64, u64)) -> Option<EventRow> {
    let FileRecord::Message {
        schema_name: Event::SCHEMA_NAME,
        log_time_ns,
        data,
        ..
    } = record
    else {
        return None;
    };
    if !(from_ns..=to_ns).contains(&log_time_ns) {
        return None;
    }
    let event = Event::from_json(data).ok()?;
    Some(EventRow {
        t_ns: log_time_ns,
        stamp_ns: event.stamp_ns,
        kind: event.kind.to_string(),
        detail: event.detail,
        pose: event.pose,
    })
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

    /// A track of the rows at `times` with `values` as the joint error, built in `max_points`;
    /// also the most rows the builder held unfolded at any time. A pose tells its row: the
    /// front's `x` is the row's time.
    fn built(times: &[u64], values: &[f64], max_points: usize) -> (Track, usize) {
        let mut state: RobotState =
            serde_json::from_str(include_str!("review/state.json")).expect("a state");
        let grid = Grid::new(times[0], times[times.len() - 1], max_points);
        let mut builder = TrackBuilder::new(0, u64::MAX, grid, max_points);
        let mut held = 0;
        for (&t, &v) in times.iter().zip(values) {
            state.modules[0].x = t as f64;
            state.joints[0].error = v;
            builder.state(t, &state);
            held = held.max(builder.rows.as_ref().map_or(0, Track::len));
        }
        (builder.finish(), held)
    }

    /// A 10-minute session at 50 Hz with a command every 5 s (many chunks), finished or left
    /// as a recording leaves it.
    fn long_session(path: &Path, finish: bool) {
        recorded(path, finish, u64::MAX);
    }

    /// [`long_session`], flushed after every `flush_every` states as well: the file's length
    /// after each flush (its record boundaries, where a recording's reads stop).
    fn recorded(path: &Path, finish: bool, flush_every: u64) -> Vec<u64> {
        use proto::log::SessionWriter;
        use proto::{CmdInForce, JointState, Mode, ModuleState, RobotId, Source};
        const T0_NS: u64 = 1_765_700_000_000_000_000;
        const PERIOD_NS: u64 = 20_000_000;
        let robot = RobotId::new("r1").expect("id");
        let file = File::create(path).expect("create");
        let mut flushed = Vec::new();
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
                estop_input: false,
            };
            log.write_state(&state, t + 1, t).expect("state");
            if seq % 1000 == 500 {
                let fault = Event::new(
                    robot.clone(),
                    t,
                    proto::EventKind::Fault,
                    format!("at {seq}"),
                );
                log.write_event(&fault, t + 2, t).expect("event");
            }
            if seq % flush_every == flush_every - 1 {
                log.flush().expect("flush");
                flushed.push(std::fs::metadata(path).expect("size").len());
            }
        }
        if finish {
            log.finish().expect("finish");
        } else {
            log.flush().expect("flush");
            // Dropping would finish the file: keep it as a recording would leave it.
            std::mem::forget(log);
        }
        flushed
    }

    /// Marks where summaries of the recording at `path` stopped, one at each of `flushed`
    /// (as the server's reads leave them).
    fn marks_at(path: &Path, flushed: &[u64]) -> Vec<ReadMark> {
        let mut summary = crate::logtool::GrowingSummary::default();
        let mut follower = TrackFollower::default();
        flushed
            .iter()
            .map(|&at| {
                summary
                    .read_on(path, at, |r| follower.see(r))
                    .expect("read");
                assert_eq!(summary.bytes_read(), at);
                follower.mark(summary.point(), summary.events())
            })
            .collect()
    }

    #[test]
    fn a_recording_s_events_read_on_from_a_mark_are_those_of_a_read_from_the_start() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("r.mcap");
        // Flushed every 8 s; a fault every 20 s from 10 s on (30 in all).
        let flushed = recorded(&path, false, 400);
        let end = *flushed.last().expect("flushes");
        let marks = marks_at(&path, &flushed);
        let mut all = Vec::new();
        visit_events(&path, (0, u64::MAX), |row| all.push(row)).expect("events");
        assert_eq!(all.len(), 30);
        let t0 = 1_765_700_000_000_000_000u64;
        let s = 1_000_000_000u64;
        let faults = BTreeSet::from(["fault".to_owned()]);
        let modes = BTreeSet::from(["mode".to_owned()]);
        // (window, kinds, offset, how many marks can be read on from)
        for (window, kinds, offset, usable) in [
            // The page's refreshes: every event of a kind after those it holds.
            ((0, u64::MAX), Some(&faults), 0, 1),
            ((0, u64::MAX), Some(&faults), 10, 26),
            ((0, u64::MAX), Some(&faults), 30, 75),
            ((0, u64::MAX), Some(&faults), 31, 75),
            ((0, u64::MAX), None, 17, 43),
            // A kind the session has none of: any mark.
            ((0, u64::MAX), Some(&modes), 0, 75),
            // Windows after a mark: those before it.
            ((t0 + 300 * s, u64::MAX), Some(&faults), 2, 37),
            ((t0 + 300 * s, t0 + 400 * s), None, 0, 37),
            // From the start to a time: the marks with no more before them than the offset.
            ((0, t0 + 100 * s), Some(&faults), 3, 8),
            ((0, t0 + 100 * s), Some(&faults), 20, 51),
            // Empty: from before it.
            ((t0 + 400 * s, t0 + 300 * s), None, 0, 50),
        ] {
            let wanted: Vec<&EventRow> = all
                .iter()
                .filter(|e| (window.0..=window.1).contains(&e.t_ns))
                .filter(|e| kinds.is_none_or(|k| k.contains(&e.kind)))
                .skip(usize::try_from(offset).expect("small"))
                .collect();
            let mut read_on = 0;
            for (i, mark) in marks.iter().enumerate() {
                let Some(left_out) = mark.events_left_out(window, kinds, offset) else {
                    continue;
                };
                read_on += 1;
                let mut rows = Vec::new();
                visit_events_on(&path, mark, end, window, |row| rows.push(row)).expect("on");
                let rows: Vec<EventRow> = rows
                    .into_iter()
                    .filter(|e| kinds.is_none_or(|k| k.contains(&e.kind)))
                    .skip(usize::try_from(left_out).expect("small"))
                    .collect();
                assert_eq!(
                    rows.iter().collect::<Vec<_>>(),
                    wanted,
                    "{window:?} {kinds:?} offset {offset} from mark {i}"
                );
            }
            assert_eq!(read_on, usable, "{window:?} {kinds:?} offset {offset}");
        }
        // A window that begins before a mark's last message (and after the session's start)
        // cannot be counted from it.
        assert_eq!(
            marks[40].events_left_out((t0 + 100 * s, u64::MAX), None, 100),
            None
        );
        // A mark of too many kinds keeps no counts: only windows after it are read on from it.
        let many: BTreeMap<String, u64> =
            (0..=MARK_KINDS.0).map(|k| (format!("k{k}"), 1)).collect();
        let long = BTreeMap::from([("x".repeat(MARK_KINDS.1 + 1), 1)]);
        for counts in [many, long] {
            let mark = TrackFollower::default().mark(&log::ReadPoint::default(), &counts);
            assert!(mark.events.is_none());
            assert_eq!(mark.events_left_out((0, u64::MAX), None, 5), None);
            assert_eq!(mark.events_left_out((1, u64::MAX), None, 5), Some(5));
        }
    }

    #[test]
    fn a_recording_read_on_from_a_mark_has_the_track_of_a_read_from_the_start() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("r.mcap");
        // Flushed every 8 s (after the states at 7.98 s, 15.98 s, ...): 75 record boundaries,
        // each between two commands (every 5 s).
        let flushed = recorded(&path, false, 400);
        let end = *flushed.last().expect("flushes");
        let marks = marks_at(&path, &flushed);
        let t0 = 1_765_700_000_000_000_000u64;
        let s = 1_000_000_000u64;
        for (from, to, points, mark) in [
            // The last 5 s of the recording, from the mark before them (591.98 s).
            (t0 + 595 * s, None, 2000, 73),
            // A window in the middle, from a mark far before it; decimated.
            (t0 + 300 * s, Some(t0 + 400 * s), 100, 3),
            // At full resolution, the command at 200 s read on after the mark.
            (t0 + 200 * s + 2, Some(t0 + 260 * s), 5000, 23),
            // Just after the mark, before the next command: the one the mark saw is asked.
            (t0 + 8 * s, Some(t0 + 9 * s), 2000, 0),
            // A window before its mark: read from the start.
            (t0 + 100 * s, Some(t0 + 110 * s), 2000, 30),
        ] {
            let whole = track(&path, Some(from), to, points).expect("whole");
            let on = track_on(&path, &marks[mark], end, from, to, points).expect("on");
            assert!(!whole.t_ns.is_empty());
            assert_eq!(on, whole, "window {from}..{to:?} from mark {mark}");
        }
        let after_mark = track_on(&path, &marks[0], end, t0 + 8 * s, Some(t0 + 9 * s), 2000)
            .expect("after the mark");
        assert_eq!(after_mark.asked_v.first().copied().flatten(), Some(0.01));
        assert_eq!(after_mark.start_ns, Some(t0 + 1));
        assert_eq!(after_mark.end_ns, Some(t0 + 29_999 * 20_000_000 + 1));
        assert_eq!(after_mark.t_ns.len(), 50);
    }

    #[test]
    fn the_events_of_a_window_are_those_of_the_whole_session_in_it_indexed_or_not() {
        let dir = tempfile::tempdir().expect("dir");
        let (finished, recording) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        long_session(&finished, true);
        long_session(&recording, false);
        let events = |file: &Path, window| {
            let mut rows = Vec::new();
            visit_events(file, window, |row| rows.push(row)).expect("events");
            rows
        };
        let all = events(&finished, (0, u64::MAX));
        // A fault every 20 s, from 10 s on.
        assert_eq!(all.len(), 30);
        assert_eq!(events(&recording, (0, u64::MAX)), all);
        for (from, to) in [
            (all[3].t_ns, all[7].t_ns),
            (all[3].t_ns + 1, all[7].t_ns - 1),
            (0, all[0].t_ns),
            (all[29].t_ns, u64::MAX),
            (0, all[0].t_ns - 1),
        ] {
            let within: Vec<EventRow> = all
                .iter()
                .filter(|e| (from..=to).contains(&e.t_ns))
                .cloned()
                .collect();
            assert_eq!(
                events(&finished, (from, to)),
                within,
                "{from}..={to}, indexed"
            );
            assert_eq!(
                events(&recording, (from, to)),
                within,
                "{from}..={to}, read through"
            );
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
    fn decimation_keeps_every_spike_and_real_poses_in_bounded_memory() {
        let n = 100_000u64;
        let times: Vec<u64> = (0..n).collect();
        let mut values = vec![0.0; n as usize];
        values[43_210] = 9.0;
        values[777] = -5.0;
        values[99_998] = 7.0;
        for max_points in [100, 2] {
            let (t, held) = built(&times, &values, max_points);
            assert!(t.decimated);
            // Equal buckets of rows evenly spread: every bucket has two rows.
            assert_eq!(t.t_ns.len(), max_points);
            assert_eq!(t.t_ns.len(), t.joint_error[0].len());
            assert_eq!(t.t_ns.len(), t.x[1].len());
            let max = t.joint_error[0].iter().copied().fold(f64::MIN, f64::max);
            let min = t.joint_error[0].iter().copied().fold(f64::MAX, f64::min);
            assert_eq!((max, min), (9.0, -5.0), "no spike disappears");
            // Poses are samples that exist, the buckets' ends among them.
            assert!(
                t.x[0]
                    .iter()
                    .zip(&t.t_ns)
                    .all(|(&x, &time)| x == time as f64)
            );
            assert_eq!((t.t_ns[0], t.t_ns[max_points - 1]), (0, n - 1));
            assert!(t.t_ns.windows(2).all(|w| w[0] <= w[1]));
            // Never more than the budget (and one) held row by row, or one summed-up bucket.
            assert!(held <= max_points.max(PARTIAL_ROWS) + 1, "{held} rows held");
        }
        // Within the budget nothing changes.
        let (small, _) = built(&times[..50], &values[..50], 100);
        assert!(!small.decimated && small.t_ns.len() == 50);
        assert_eq!(small.x[0][49], 49.0);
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
