//! `msmr-server log info|summary|export|report FILE ...`: session logs read offline, finished
//! or cut off, in one pass and constant memory.
//!
//! - `info`: what the file holds (finished or not, metadata, channels with their counts, times).
//! - `summary`: what the robot did, as JSON: distance, time in each mode, joint angles, commands
//!   by source, events by kind.
//! - `export`: one topic's messages as JSON lines, or the states as CSV.
//! - `report --out DIR`: `summary.json`, `track.csv` and `path.svg` (front blue, rear red).

use crate::recorder::index::utc_stamp;
use proto::log::{self, FileRecord, ReadEnd};
use proto::track::TrackCsv;
use proto::{DriveCommand, Event, Message, RobotState};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// The `log` subcommands.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum LogCommand {
    /// What a session file holds: finished or not, metadata, channels and counts, times.
    Info {
        /// The MCAP file.
        file: PathBuf,
    },
    /// What the robot did, as JSON: distance, modes, joints, commands, events.
    Summary {
        /// The MCAP file.
        file: PathBuf,
    },
    /// One topic's messages as JSON lines (`{"log_time_ns", "publish_time_ns", "message"}`), or
    /// the states as CSV.
    Export {
        /// The MCAP file.
        file: PathBuf,
        /// Topic to export [default: the file's state topic].
        #[arg(long)]
        topic: Option<String>,
        /// `jsonl`, or `csv` (states only: time, poses, joints, command).
        #[arg(long, value_enum, default_value_t = ExportFormat::Jsonl)]
        format: ExportFormat,
        /// Write here instead of standard output.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// `summary.json`, `track.csv` and `path.svg` into a directory.
    Report {
        /// The MCAP file.
        file: PathBuf,
        /// Directory to write into (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
}

/// What `export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// One JSON object per message.
    Jsonl,
    /// States as CSV rows.
    Csv,
}

/// Why a log command failed.
#[derive(Debug, thiserror::Error)]
pub enum LogToolError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not a readable MCAP file.
    #[error("{path} is not a readable MCAP file: {reason}")]
    Mcap {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The file has no messages on the topic asked for.
    #[error("{0}")]
    Empty(String),
}

/// Runs one `log` subcommand, writing its text output to `stdout`.
pub fn run(command: &LogCommand, stdout: &mut dyn Write) -> Result<(), LogToolError> {
    match command {
        LogCommand::Info { file } => {
            let digest = Digest::read(file, Paths::Skipped)?;
            let text = digest.info_text(file);
            stdout.write_all(text.as_bytes()).map_err(io_at("stdout"))
        }
        LogCommand::Summary { file } => {
            let summary = Digest::read(file, Paths::Skipped)?.summary();
            write_json(stdout, &summary).map_err(io_at("stdout"))
        }
        LogCommand::Export {
            file,
            topic,
            format,
            out,
        } => match out {
            Some(path) => {
                let mut sink = BufWriter::new(create(path)?);
                export(file, topic.as_deref(), *format, &mut sink)?;
                sink.flush().map_err(io_at(path))
            }
            None => export(file, topic.as_deref(), *format, stdout),
        },
        LogCommand::Report { file, out } => {
            std::fs::create_dir_all(out).map_err(io_at(out))?;
            let digest = Digest::read(file, Paths::Kept)?;
            let summary_path = out.join("summary.json");
            let mut summary = BufWriter::new(create(&summary_path)?);
            write_json(&mut summary, &digest.summary()).map_err(io_at(&summary_path))?;
            summary.flush().map_err(io_at(&summary_path))?;
            let track_path = out.join("track.csv");
            let mut track = BufWriter::new(create(&track_path)?);
            export(file, None, ExportFormat::Csv, &mut track)?;
            track.flush().map_err(io_at(&track_path))?;
            let svg_path = out.join("path.svg");
            std::fs::write(&svg_path, digest.path_svg()).map_err(io_at(&svg_path))?;
            writeln!(
                stdout,
                "wrote {}, {} and {}",
                summary_path.display(),
                track_path.display(),
                svg_path.display()
            )
            .map_err(io_at("stdout"))
        }
    }
}

fn io_at(path: impl AsRef<Path>) -> impl FnOnce(std::io::Error) -> LogToolError {
    let path = path.as_ref().display().to_string();
    move |source| LogToolError::Io { path, source }
}

fn create(path: &Path) -> Result<File, LogToolError> {
    File::create(path).map_err(io_at(path))
}

fn write_json(out: &mut dyn Write, value: &impl Serialize) -> std::io::Result<()> {
    serde_json::to_writer_pretty(&mut *out, value).map_err(std::io::Error::other)?;
    writeln!(out)
}

/// Reads `file` through, calling `visit` for every record.
fn visit(file: &Path, visit: impl FnMut(FileRecord<'_>)) -> Result<ReadEnd, LogToolError> {
    let mut input = BufReader::new(File::open(file).map_err(io_at(file))?);
    log::visit_records(&mut input, visit).map_err(|e| LogToolError::Mcap {
        path: file.display().to_string(),
        reason: e.to_string(),
    })
}

/// The summary of a session file (what `msmr-server log summary` prints), in one pass.
pub fn summarize(file: &Path) -> Result<Summary, LogToolError> {
    Digest::read(file, Paths::Skipped).map(|d| d.summary())
}

/// Whether a [`Digest`] keeps the modules' paths, which only `path.svg` draws: a summary needs
/// no more than where the front started, and the paths of a day's session are megabytes (a
/// point every [`SVG_STEP_M`]: 0.1 m/s for 8 hours is 576,000 points a module).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
enum Paths {
    Kept,
    #[default]
    Skipped,
}

/// Least distance between two points drawn in `path.svg`, m.
const SVG_STEP_M: f64 = 0.005;

/// The summary of a file still being recorded, read on from where its last read stopped: a
/// review page refreshing a long recording every few seconds costs what the file grew, not
/// the whole file each time (every state decoded: about a second an hour here).
#[derive(Debug, Clone, Default)]
pub struct GrowingSummary {
    digest: Digest,
    point: log::ReadPoint,
}

impl GrowingSummary {
    /// Reads `file` on up to byte `end` (a record boundary: the recording's last flush) and
    /// summarizes all of it up to there; each record read is also shown to `also`. On an error
    /// `self` is left unusable: start again from a new one.
    pub fn read_on(
        &mut self,
        file: &Path,
        end: u64,
        mut also: impl FnMut(&FileRecord<'_>),
    ) -> Result<Summary, LogToolError> {
        let mut input = File::open(file).map_err(io_at(file))?;
        let digest = &mut self.digest;
        let read = log::visit_records_from(&mut input, &mut self.point, end, |record| {
            also(&record);
            digest.add(record)
        })
        .map_err(|e| LogToolError::Mcap {
            path: file.display().to_string(),
            reason: e.to_string(),
        })?;
        if read == ReadEnd::CutOff {
            return Err(LogToolError::Mcap {
                path: file.display().to_string(),
                reason: format!("a damaged record before byte {end}"),
            });
        }
        digest.end = Some(read);
        Ok(digest.summary())
    }

    /// Bytes read so far.
    pub fn bytes_read(&self) -> u64 {
        self.point.offset()
    }

    /// Where the reads so far stopped.
    pub fn point(&self) -> &log::ReadPoint {
        &self.point
    }

    /// The events read so far, by kind (the summary's `events`).
    pub fn events(&self) -> &BTreeMap<String, u64> {
        &self.digest.events
    }
}

/// One pass over a file: what `info`, `summary` and `report` need.
#[derive(Debug, Clone, Default)]
struct Digest {
    finished: bool,
    end: Option<ReadEnd>,
    messages: u64,
    log_time_range_ns: Option<(u64, u64)>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Per topic: schema name and message count.
    channels: BTreeMap<String, (String, u64)>,
    robot: Option<String>,
    states: u64,
    undecoded: u64,
    first_stamp_ns: Option<u64>,
    last: Option<RobotState>,
    front_distance_m: f64,
    mode_seconds: BTreeMap<String, f64>,
    joint_max_rad: f64,
    joint_error_sq_sum: f64,
    joint_samples: u64,
    commands: BTreeMap<String, u64>,
    events: BTreeMap<String, u64>,
    paths: Paths,
    /// Where the front module's centre was first.
    front_start: Option<(f64, f64)>,
    /// The front and last module's centres, thinned to [`SVG_STEP_M`], if [`Paths::Kept`].
    front_path: Vec<(f64, f64)>,
    rear_path: Vec<(f64, f64)>,
    /// Times the robot entered each mode (e-stops, faults, watchdog stops), from its states.
    entered: BTreeMap<String, u64>,
    /// Per joint: largest |angle|, sum of squared errors, largest |error|, samples.
    joints: Vec<(f64, f64, f64, u64)>,
    xtrack: crate::review::CrossTrack,
}

/// One joint in a [`Summary`].
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct JointSummary {
    /// Largest |angle|, rad.
    pub max_rad: f64,
    /// Root mean square of the error (angle - desired) while the chain moved, rad.
    pub error_rms_rad: f64,
    /// Largest |error| while the chain moved, rad.
    pub error_max_abs_rad: f64,
}

/// `summary`'s output, and `GET /api/sessions/{id}/summary`'s.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Summary {
    /// The robot (from the file's `msmr.session` metadata).
    pub robot: Option<String>,
    /// Whether the file has its summary (it was finished).
    pub finished: bool,
    /// Messages on every channel.
    pub messages: u64,
    /// Log time of the first message, ns.
    pub start_ns: Option<u64>,
    /// Log time of the last message, ns.
    pub end_ns: Option<u64>,
    /// Seconds between them.
    pub duration_s: f64,
    /// States read.
    pub states: u64,
    /// States that did not decode as the contract's `RobotState`.
    pub states_undecoded: u64,
    /// States a second, from their stamps.
    pub state_rate_hz: f64,
    /// Path length of the front module's centre, m.
    pub front_distance_m: f64,
    /// Straight-line distance of the front module's centre from its first position, m.
    pub front_displacement_m: f64,
    /// Seconds in each mode (each state's mode until the next state).
    pub mode_s: BTreeMap<String, f64>,
    /// Largest |angle| of any joint, rad.
    pub joint_max_rad: f64,
    /// Root mean square of every joint's error while the chain moved (front faster than
    /// 5 mm/s), rad: standing with a bent joint is not a tracking error.
    pub joint_error_rms_rad: f64,
    /// Commands by source.
    pub commands: BTreeMap<String, u64>,
    /// Events by kind (lease changes included).
    pub events: BTreeMap<String, u64>,
    /// Times the robot entered e-stop, from its states (one per stop, however many events
    /// it made).
    pub estops: u64,
    /// Times it entered fault.
    pub faults: u64,
    /// Times its watchdog stopped it.
    pub watchdog_stops: u64,
    /// Marks made.
    pub marks: u64,
    /// Each joint's figures.
    pub joints: Vec<JointSummary>,
    /// The rear module's largest cross-track error against the front's path while moving, m
    /// (null if it never moved).
    pub rear_xtrack_max_m: Option<f64>,
    /// Its mean while moving, m.
    pub rear_xtrack_mean_m: Option<f64>,
}

impl Digest {
    fn read(file: &Path, paths: Paths) -> Result<Self, LogToolError> {
        let mut digest = Digest {
            // From the summary alone: an unfinished file is read through once, below.
            finished: log::read_finished_session_file(file).is_ok_and(|info| info.is_some()),
            paths,
            ..Digest::default()
        };
        let end = visit(file, |record| digest.add(record))?;
        digest.end = Some(end);
        Ok(digest)
    }

    fn add(&mut self, record: FileRecord<'_>) {
        let (topic, schema_name, log_time_ns, data) = match record {
            FileRecord::Metadata(m) => {
                if m.name == log::SESSION_METADATA_NAME {
                    self.robot = m.metadata.get(log::METADATA_ROBOT).cloned();
                }
                self.metadata.push((m.name, m.metadata));
                return;
            }
            FileRecord::Message {
                topic,
                schema_name,
                log_time_ns,
                data,
                ..
            } => (topic, schema_name, log_time_ns, data),
        };
        self.messages += 1;
        self.log_time_range_ns = Some(match self.log_time_range_ns {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        self.channels
            .entry(topic.to_owned())
            .or_insert_with(|| (schema_name.to_owned(), 0))
            .1 += 1;
        match schema_name {
            RobotState::SCHEMA_NAME => match RobotState::from_json(data) {
                Ok(state) => self.add_state(state),
                Err(_) => self.undecoded += 1,
            },
            DriveCommand::SCHEMA_NAME => {
                if let Ok(cmd) = DriveCommand::from_json(data) {
                    *self
                        .commands
                        .entry(cmd.source.as_str().to_owned())
                        .or_default() += 1;
                }
            }
            Event::SCHEMA_NAME => {
                if let Ok(event) = Event::from_json(data) {
                    *self.events.entry(event.kind.to_string()).or_default() += 1;
                }
            }
            _ => {}
        }
    }

    fn add_state(&mut self, state: RobotState) {
        self.states += 1;
        if self.last.as_ref().is_none_or(|p| p.mode != state.mode) {
            *self.entered.entry(state.mode.to_string()).or_default() += 1;
        }
        self.first_stamp_ns.get_or_insert(state.stamp_ns);
        if let Some(previous) = &self.last {
            let dt_s = state.stamp_ns.saturating_sub(previous.stamp_ns) as f64 * 1e-9;
            *self
                .mode_seconds
                .entry(previous.mode.to_string())
                .or_default() += dt_s;
            if let (Some(a), Some(b)) = (previous.modules.first(), state.modules.first()) {
                self.front_distance_m += (b.x - a.x).hypot(b.y - a.y);
            }
        }
        if self.joints.len() < state.joints.len() {
            self.joints.resize(state.joints.len(), (0.0, 0.0, 0.0, 0));
        }
        let moving = crate::review::moving(&state);
        for (joint, figures) in state.joints.iter().zip(&mut self.joints) {
            self.joint_max_rad = self.joint_max_rad.max(joint.angle.abs());
            figures.0 = figures.0.max(joint.angle.abs());
            // Tracking errors count while moving only (see `review::moving`).
            if moving {
                self.joint_error_sq_sum += joint.error * joint.error;
                self.joint_samples += 1;
                figures.1 += joint.error * joint.error;
                figures.2 = figures.2.max(joint.error.abs());
                figures.3 += 1;
            }
        }
        self.xtrack.add(&state);
        if let (Some(front), Some(rear)) = (state.modules.first(), state.modules.last()) {
            self.front_start.get_or_insert((front.x, front.y));
            if self.paths == Paths::Kept {
                push_if_moved(&mut self.front_path, front.x, front.y);
                push_if_moved(&mut self.rear_path, rear.x, rear.y);
            }
        }
        self.last = Some(state);
    }

    fn duration_s(&self) -> f64 {
        self.log_time_range_ns
            .map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9)
    }

    fn summary(&self) -> Summary {
        let state_span_s = match (&self.first_stamp_ns, &self.last) {
            (Some(first), Some(last)) => last.stamp_ns.saturating_sub(*first) as f64 * 1e-9,
            _ => 0.0,
        };
        let displacement = match (self.front_start, &self.last) {
            (Some((x0, y0)), Some(last)) => last
                .modules
                .first()
                .map_or(0.0, |m| (m.x - x0).hypot(m.y - y0)),
            _ => 0.0,
        };
        Summary {
            robot: self.robot.clone(),
            finished: self.finished,
            messages: self.messages,
            start_ns: self.log_time_range_ns.map(|r| r.0),
            end_ns: self.log_time_range_ns.map(|r| r.1),
            duration_s: self.duration_s(),
            states: self.states,
            states_undecoded: self.undecoded,
            // n states span n - 1 periods.
            state_rate_hz: if state_span_s > 0.0 {
                (self.states - 1) as f64 / state_span_s
            } else {
                0.0
            },
            front_distance_m: self.front_distance_m,
            front_displacement_m: displacement,
            mode_s: self.mode_seconds.clone(),
            joint_max_rad: self.joint_max_rad,
            joint_error_rms_rad: if self.joint_samples > 0 {
                (self.joint_error_sq_sum / self.joint_samples as f64).sqrt()
            } else {
                0.0
            },
            commands: self.commands.clone(),
            events: self.events.clone(),
            estops: self.entered.get("estop").copied().unwrap_or(0),
            faults: self.entered.get("fault").copied().unwrap_or(0),
            watchdog_stops: self.entered.get("watchdog").copied().unwrap_or(0),
            marks: self.events.get("mark").copied().unwrap_or(0),
            joints: self
                .joints
                .iter()
                .map(|&(max, sq, err_max, n)| JointSummary {
                    max_rad: max,
                    error_rms_rad: if n > 0 { (sq / n as f64).sqrt() } else { 0.0 },
                    error_max_abs_rad: err_max,
                })
                .collect(),
            rear_xtrack_max_m: self.xtrack.max_m(),
            rear_xtrack_mean_m: self.xtrack.mean_m(),
        }
    }

    fn info_text(&self, file: &Path) -> String {
        let ending = match (self.finished, self.end) {
            (true, _) => "yes (summary and indexes)",
            (false, Some(ReadEnd::CutOff)) => "no: cut off inside a record (read up to there)",
            (false, _) => "no summary (still recording, or interrupted at a record boundary)",
        };
        let mut lines = vec![
            format!("file: {}", file.display()),
            format!("finished: {ending}"),
            match self.log_time_range_ns {
                Some((a, b)) => format!(
                    "messages: {} from {} to {} ({:.1} s)",
                    self.messages,
                    utc_stamp(a),
                    utc_stamp(b),
                    self.duration_s()
                ),
                None => "messages: 0".to_owned(),
            },
        ];
        for (name, entries) in &self.metadata {
            let pairs: Vec<String> = entries.iter().map(|(k, v)| format!("{k}={v}")).collect();
            lines.push(format!("metadata {name}: {}", pairs.join(", ")));
        }
        lines.push("channels:".to_owned());
        let width = self.channels.keys().map(String::len).max().unwrap_or(0);
        for (topic, (schema, count)) in &self.channels {
            lines.push(format!("  {topic:<width$}  {schema:<26}  {count}"));
        }
        lines.push(String::new());
        lines.join("\n")
    }

    /// The front (blue) and rear (red, on top, dashed) paths on axes in metres, with an inset of
    /// the first turn's entry ([`robot_agent::figure`]).
    fn path_svg(&self) -> String {
        use figure::{Inset, PathFigure, Trace, turn_entry};
        let figure = PathFigure {
            title: format!(
                "session of {}: front and rear paths",
                self.robot.as_deref().unwrap_or("an unknown robot")
            ),
            traces: vec![
                Trace {
                    label: "front".into(),
                    colour: "blue",
                    points: self.front_path.clone(),
                    dashed: false,
                },
                Trace {
                    label: "rear".into(),
                    colour: "red",
                    points: self.rear_path.clone(),
                    dashed: true,
                },
            ],
            inset: turn_entry(&self.front_path).map(|centre| Inset {
                centre,
                half_side_m: 0.06,
                caption: "first turn entry".into(),
            }),
        };
        figure.to_svg().to_string()
    }
}

fn push_if_moved(path: &mut Vec<(f64, f64)>, x: f64, y: f64) {
    proto::path::push_if_moved(path, (x, y), |&p| p, SVG_STEP_M);
}

/// Writes `topic`'s messages (default: the first state topic) in `format`.
fn export(
    file: &Path,
    topic: Option<&str>,
    format: ExportFormat,
    out: &mut dyn Write,
) -> Result<(), LogToolError> {
    let mut written = 0u64;
    let mut failure: Option<std::io::Error> = None;
    let mut chosen: Option<String> = topic.map(str::to_owned);
    let mut sink = match format {
        ExportFormat::Jsonl => Sink::Jsonl(out),
        ExportFormat::Csv => Sink::Csv(Box::new(TrackCsv::new(out, None, &[]))),
    };
    visit(file, |record| {
        let FileRecord::Message {
            topic,
            schema_name,
            log_time_ns,
            publish_time_ns,
            data,
        } = record
        else {
            return;
        };
        if failure.is_some() {
            return;
        }
        let wanted = match &chosen {
            Some(t) => t == topic,
            None if schema_name == RobotState::SCHEMA_NAME => {
                chosen = Some(topic.to_owned());
                true
            }
            None => false,
        };
        if !wanted {
            return;
        }
        let result = match &mut sink {
            Sink::Jsonl(out) => jsonl_line(*out, log_time_ns, publish_time_ns, data),
            Sink::Csv(track) => match RobotState::from_json(data) {
                Ok(state) => track.row(&state, &[]).map(|_| ()),
                // Not a state: nothing a state CSV can hold.
                Err(_) => Ok(()),
            },
        };
        match result {
            Ok(()) => written += 1,
            Err(e) => failure = Some(e),
        }
    })?;
    if let Sink::Csv(track) = sink
        && let Err(e) = track.finish()
    {
        failure.get_or_insert(e);
    }
    if let Some(e) = failure {
        return Err(LogToolError::Io {
            path: "output".into(),
            source: e,
        });
    }
    if written == 0 {
        return Err(LogToolError::Empty(match chosen {
            Some(t) => format!("{}: no messages on {t}", file.display()),
            None => format!("{}: no state topic", file.display()),
        }));
    }
    Ok(())
}

fn jsonl_line(
    out: &mut dyn Write,
    log_ns: u64,
    publish_ns: u64,
    data: &[u8],
) -> std::io::Result<()> {
    // A session file's messages are JSON: embedded as they are; anything else as a string.
    let message = std::str::from_utf8(data)
        .ok()
        .filter(|text| serde_json::from_str::<serde::de::IgnoredAny>(text).is_ok());
    match message {
        Some(json) => writeln!(
            out,
            "{{\"log_time_ns\":{log_ns},\"publish_time_ns\":{publish_ns},\"message\":{json}}}"
        ),
        None => writeln!(
            out,
            "{{\"log_time_ns\":{log_ns},\"publish_time_ns\":{publish_ns},\"message\":{}}}",
            serde_json::Value::String(String::from_utf8_lossy(data).into_owned())
        ),
    }
}

/// Where `export` writes: JSON lines, or the states as `track.csv` ([`proto::track`]).
enum Sink<'a> {
    Jsonl(&'a mut dyn Write),
    Csv(Box<TrackCsv<&'a mut dyn Write>>),
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::log::SessionWriter;
    use proto::{CmdInForce, EventKind, JointState, Mode, ModuleState, RobotId, Source};

    const T0_NS: u64 = 1_765_700_000_000_000_000;
    const PERIOD_NS: u64 = 20_000_000;

    /// A session writer of robot `r1` into `path`, with the Foxglove topics.
    fn writer(path: &Path) -> (RobotId, SessionWriter<BufWriter<File>>) {
        let robot = RobotId::new("r1").expect("id");
        let file = File::create(path).expect("create");
        let mut log =
            SessionWriter::new(BufWriter::new(file), &robot, &BTreeMap::new()).expect("header");
        log.enable_foxglove(proto::foxglove::ModuleShape::default())
            .expect("foxglove");
        (robot, log)
    }

    /// 51 states of a 2-module robot driving 1 m along +x in 1 s (teleop for the first half,
    /// then api), a command of each source and a lease event; finished when `finish`.
    fn session(dir: &Path, finish: bool) -> PathBuf {
        let path = dir.join("r1-test.mcap");
        let (robot, mut log) = writer(&path);
        for seq in 0..=50u64 {
            let x = seq as f64 * 0.02;
            let state = RobotState {
                robot: robot.clone(),
                seq,
                stamp_ns: T0_NS + seq * PERIOD_NS,
                mode: if seq < 25 { Mode::Teleop } else { Mode::Api },
                // The last state stands, its joint far off: not a tracking error.
                modules: vec![
                    ModuleState {
                        x,
                        v: if seq == 50 { 0.0 } else { 1.0 },
                        ..ModuleState::default()
                    },
                    ModuleState {
                        x: x - 0.258,
                        ..ModuleState::default()
                    },
                ],
                joints: vec![JointState {
                    angle: if seq == 10 { -0.3 } else { 0.1 },
                    error: if seq == 50 { 0.5 } else { 0.01 },
                    ..JointState::default()
                }],
                cmd: CmdInForce { v: 1.0, omega: 0.0 },
                last_cmd: None,
                estop_input: false,
            };
            log.write_state(&state, state.stamp_ns + 1, state.stamp_ns)
                .expect("state");
        }
        for source in [Source::Teleop, Source::Api] {
            let cmd = DriveCommand::new(1.0, 0.0, source);
            log.write_cmd(&cmd, T0_NS + 2 * PERIOD_NS, T0_NS)
                .expect("cmd");
        }
        let event = Event {
            pose: None,
            robot: robot.clone(),
            stamp_ns: T0_NS,
            kind: EventKind::Lease,
            detail: "taken".into(),
        };
        log.write_event(&event, T0_NS + 3 * PERIOD_NS, T0_NS)
            .expect("event");
        if finish {
            log.finish().expect("finish");
        } else {
            log.flush().expect("flush");
            // Dropping would finish the file: keep it as a recording would leave it.
            std::mem::forget(log);
        }
        path
    }

    fn output(command: LogCommand) -> String {
        let mut out = Vec::new();
        run(&command, &mut out).expect("command runs");
        String::from_utf8(out).expect("utf-8")
    }

    #[test]
    fn summary_adds_up_distance_modes_joints_commands_and_events() {
        let dir = tempfile::tempdir().expect("dir");
        let file = session(dir.path(), true);
        let summary: serde_json::Value =
            serde_json::from_str(&output(LogCommand::Summary { file })).expect("json");
        assert_eq!(summary["robot"], "r1");
        assert_eq!(summary["finished"], true);
        assert_eq!(summary["states"], 51);
        // 50 steps of 2 cm: 1 m of path, 1 m from the start.
        assert!((summary["front_distance_m"].as_f64().expect("m") - 1.0).abs() < 1e-9);
        assert!((summary["front_displacement_m"].as_f64().expect("m") - 1.0).abs() < 1e-9);
        // 50 periods of 20 ms; states 0..=24 are teleop (25 periods), the rest api.
        assert!((summary["state_rate_hz"].as_f64().expect("hz") - 50.0).abs() < 1e-6);
        assert!((summary["mode_s"]["teleop"].as_f64().expect("s") - 0.5).abs() < 1e-9);
        assert!((summary["mode_s"]["api"].as_f64().expect("s") - 0.5).abs() < 1e-9);
        assert_eq!(summary["joint_max_rad"], 0.3);
        // The standing state's 0.5 rad error does not count; its angle does.
        assert!((summary["joint_error_rms_rad"].as_f64().expect("rad") - 0.01).abs() < 1e-12);
        assert_eq!(summary["joints"][0]["error_max_abs_rad"], 0.01);
        assert_eq!(
            summary["commands"],
            serde_json::json!({"api": 1, "teleop": 1})
        );
        assert_eq!(summary["events"], serde_json::json!({"lease": 1}));
    }

    #[test]
    fn a_growing_summary_read_on_flush_by_flush_equals_a_summary_read_whole() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("r1-growing.mcap");
        let (robot, mut log) = writer(&path);
        log.flush().expect("flush");
        let mut growing = GrowingSummary::default();
        for seq in 0..200u64 {
            let state = RobotState {
                robot: robot.clone(),
                seq,
                stamp_ns: T0_NS + seq * PERIOD_NS,
                mode: if seq % 70 < 35 {
                    Mode::Teleop
                } else {
                    Mode::Api
                },
                modules: vec![ModuleState {
                    x: seq as f64 * 0.01,
                    v: 0.5,
                    ..ModuleState::default()
                }],
                joints: vec![],
                cmd: CmdInForce { v: 0.5, omega: 0.0 },
                last_cmd: None,
                estop_input: false,
            };
            log.write_state(&state, state.stamp_ns + 1, state.stamp_ns)
                .expect("state");
            if seq % 50 == 7 {
                let event = Event {
                    pose: None,
                    robot: robot.clone(),
                    stamp_ns: state.stamp_ns,
                    kind: EventKind::Mark,
                    detail: format!("mark {seq}"),
                };
                log.write_event(&event, state.stamp_ns + 2, state.stamp_ns)
                    .expect("event");
            }
            // Flushed at uneven steps, as the recorder's 500 ms fall between states.
            if seq % 23 == 22 || seq == 199 {
                log.flush().expect("flush");
                let end = std::fs::metadata(&path).expect("size").len();
                let read_on = growing.read_on(&path, end, |_| {}).expect("read on");
                assert_eq!(growing.bytes_read(), end);
                let prefix = dir.path().join("prefix.mcap");
                let bytes = std::fs::read(&path).expect("read");
                std::fs::write(&prefix, &bytes[..usize::try_from(end).expect("fits")])
                    .expect("write");
                let whole = summarize(&prefix).expect("summary");
                assert_eq!(
                    serde_json::to_value(&read_on).expect("json"),
                    serde_json::to_value(&whole).expect("json"),
                    "after state {seq}"
                );
            }
        }
        assert_eq!(growing.digest.states, 200);
        std::mem::forget(log);
    }

    #[test]
    fn only_the_report_keeps_the_paths() {
        let dir = tempfile::tempdir().expect("dir");
        let file = session(dir.path(), true);
        let summary = Digest::read(&file, Paths::Skipped).expect("read");
        let report = Digest::read(&file, Paths::Kept).expect("read");
        assert!(summary.front_path.is_empty() && summary.rear_path.is_empty());
        // 50 steps of 2 cm, a point every 5 mm or more: all 51.
        assert_eq!((report.front_path.len(), report.rear_path.len()), (51, 51));
        assert_eq!(summary.front_start, report.front_path.first().copied());
    }

    #[test]
    fn info_reads_a_recording_without_summary_as_well() {
        let dir = tempfile::tempdir().expect("dir");
        let file = session(dir.path(), false);
        let text = output(LogCommand::Info { file });
        assert!(text.contains("finished: no summary"), "{text}");
        assert!(
            text.contains("metadata msmr.session: proto_version="),
            "{text}"
        );
        // 51 states, 51 transforms, 2 scenes (at 0 s and 1 s of log time), 2 commands, 1 event
        // and its Foxglove log line.
        assert!(
            text.contains("messages: 108 from 20251214T081320Z"),
            "{text}"
        );
        let state_line = text
            .lines()
            .find(|l| l.contains("/robot/r1/state"))
            .expect("state channel");
        assert!(state_line.contains("msmr.RobotState") && state_line.ends_with(" 51"));
        assert!(text.contains("foxglove.FrameTransforms"), "{text}");
        assert!(text.contains("foxglove.Log"), "{text}");
    }

    #[test]
    fn export_writes_json_lines_of_any_topic_and_states_as_csv() {
        let dir = tempfile::tempdir().expect("dir");
        let file = session(dir.path(), true);
        let jsonl = output(LogCommand::Export {
            file: file.clone(),
            topic: Some("/robot/r1/cmd".into()),
            format: ExportFormat::Jsonl,
            out: None,
        });
        let lines: Vec<serde_json::Value> = jsonl
            .lines()
            .map(|l| serde_json::from_str(l).expect("a JSON line"))
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["message"]["source"], "teleop");
        assert_eq!(lines[0]["publish_time_ns"], T0_NS);
        let csv = output(LogCommand::Export {
            file: file.clone(),
            topic: None,
            format: ExportFormat::Csv,
            out: None,
        });
        let mut rows = csv.lines();
        // The contract's columns first, in its order; the added ones after them.
        let header = rows.next().expect("header");
        assert!(
            header.starts_with(
                "t_s,seq,mode,x0_m,y0_m,theta0_rad,x1_m,y1_m,theta1_rad,joint0_rad,cmd_v_m_s,\
                 cmd_omega_rad_s,desired0_rad,"
            ),
            "{header}"
        );
        let last = rows.last().expect("rows");
        assert!(
            last.starts_with("1.000000,50,api,1.000000,0.000000,0.000000,0.742"),
            "{last}"
        );
        assert_eq!(last.split(',').count(), header.split(',').count());
        let mut sink = Vec::new();
        let none = run(
            &LogCommand::Export {
                file,
                topic: Some("/robot/r9/state".into()),
                format: ExportFormat::Jsonl,
                out: None,
            },
            &mut sink,
        );
        assert!(matches!(none, Err(LogToolError::Empty(_))));
    }

    #[test]
    fn report_writes_summary_track_and_path() {
        let dir = tempfile::tempdir().expect("dir");
        let file = session(dir.path(), true);
        let out = dir.path().join("report");
        output(LogCommand::Report {
            file,
            out: out.clone(),
        });
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary"))
                .expect("json");
        assert_eq!(summary["states"], 51);
        let track = std::fs::read_to_string(out.join("track.csv")).expect("track");
        assert_eq!(track.lines().count(), 52);
        let svg = std::fs::read_to_string(out.join("path.svg")).expect("svg");
        assert!(
            svg.starts_with("<svg")
                && svg.contains("stroke=\"blue\"")
                && svg.contains("stroke=\"red\"")
        );
        assert!(svg.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn the_subcommands_parse_as_the_contract_names_them() {
        use clap::Parser;
        #[derive(Debug, Parser)]
        struct Cli {
            #[command(subcommand)]
            log: LogCommand,
        }
        let parsed = Cli::try_parse_from(["log", "export", "a.mcap", "--format", "csv"])
            .expect("export parses");
        assert!(matches!(
            parsed.log,
            LogCommand::Export {
                format: ExportFormat::Csv,
                topic: None,
                out: None,
                ..
            }
        ));
        for args in [
            &["log", "info", "a.mcap"][..],
            &["log", "summary", "a.mcap"],
            &["log", "report", "a.mcap", "--out", "dir"],
        ] {
            Cli::try_parse_from(args).expect("parses");
        }
        assert!(
            Cli::try_parse_from(["log", "report", "a.mcap"]).is_err(),
            "--out is required"
        );
    }

    #[test]
    fn a_file_that_is_not_mcap_is_a_clear_error() {
        let dir = tempfile::tempdir().expect("dir");
        let file = dir.path().join("notes.mcap");
        std::fs::write(&file, "not an mcap file").expect("write");
        let mut sink = Vec::new();
        let result = run(&LogCommand::Info { file }, &mut sink);
        assert!(
            matches!(result, Err(LogToolError::Mcap { .. })),
            "{result:?}"
        );
    }
}
