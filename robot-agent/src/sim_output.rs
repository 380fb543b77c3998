//! What `robot-agent sim` writes, and how it keeps the writing out of the simulation's way.
//!
//! The simulation thread hands every tick, in shared batches, to one writer thread per chosen
//! file (`track.csv`, `path.svg`, `run.mcap`), so the files are written side by side on the
//! cores the loop leaves free; `metrics.json` is written at the end. With metrics alone there
//! is no writer thread at all. A bounded channel per writer keeps a few batches in flight, so
//! a run of any length records in bounded memory.

use crate::report::{self, PathSvg, TrackCsv};
use crate::sim::{self, Run, Sample, Scenario, ScenarioError};
use crate::sim_log::{SimLog, SimLogError};
use std::path::{Path, PathBuf};
use std::sync::{Arc, mpsc};

/// One of the files a run can write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum Output {
    /// `metrics.json`: the metrics and the scenario.
    Metrics,
    /// `track.csv`: one row per recorded tick.
    Track,
    /// `path.svg`: the paths as in the paper's figures.
    Svg,
    /// `run.mcap`: a session log with the server's topics.
    Mcap,
}

/// Which files a run writes, and how densely the track is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// The files.
    pub files: Vec<Output>,
    /// `track.csv` keeps one control tick in this many (1: every tick).
    pub track_every: usize,
}

impl Default for Outputs {
    fn default() -> Self {
        Self {
            files: vec![Output::Metrics, Output::Track, Output::Svg, Output::Mcap],
            track_every: 1,
        }
    }
}

impl Outputs {
    fn wants(&self, output: Output) -> bool {
        self.files.contains(&output)
    }

    /// The decimation that records `track_hz` rows a second at `control_hz`.
    pub fn track_every_for(track_hz: f64, control_hz: f64) -> Result<usize, OutputError> {
        if !(track_hz.is_finite() && track_hz > 0.0 && track_hz <= control_hz) {
            return Err(OutputError::TrackRate {
                track_hz,
                control_hz,
            });
        }
        Ok((control_hz / track_hz).round().max(1.0) as usize)
    }
}

/// A run that could not be simulated or written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The scenario is invalid or the plant refused a setpoint.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// `run.mcap` could not be written.
    #[error("cannot write run.mcap: {0}")]
    Log(#[from] SimLogError),
    /// The track rate is out of range.
    #[error(
        "--track-hz must be above 0 and at most the control rate {control_hz} Hz, got {track_hz}"
    )]
    TrackRate {
        /// Asked for.
        track_hz: f64,
        /// The control rate.
        control_hz: f64,
    },
    /// The writer thread died.
    #[error("the output writer thread failed")]
    Writer,
}

/// Ticks handed to the writers at a time.
const BATCH: usize = 256;
/// Batches in flight between the loop and each writer.
const BATCHES: usize = 4;

/// One file being written, on a thread of its own.
enum File {
    Track(TrackCsv),
    Svg(PathSvg),
    Mcap(Box<SimLog>),
}

impl File {
    fn name(&self) -> &'static str {
        match self {
            Self::Track(_) => "track.csv",
            Self::Svg(_) => "path.svg",
            Self::Mcap(_) => "run.mcap",
        }
    }

    fn record(&mut self, sample: &Sample, dir: &Path) -> Result<(), OutputError> {
        match self {
            Self::Track(t) => t.record(sample).map_err(|source| OutputError::Io {
                path: dir.join("track.csv"),
                source,
            }),
            Self::Svg(f) => {
                f.record(sample);
                Ok(())
            }
            Self::Mcap(m) => Ok(m.record(sample)?),
        }
    }

    fn finish(self, dir: &Path) -> Result<(), OutputError> {
        let path = dir.join(self.name());
        let io = |source| OutputError::Io {
            path: path.clone(),
            source,
        };
        match self {
            Self::Track(t) => t.finish().map_err(io),
            Self::Svg(f) => f.save(&path).map_err(io),
            Self::Mcap(m) => Ok(m.finish()?),
        }
    }
}

/// Creates the chosen files in `dir`.
fn open(
    scenario: &Scenario,
    outputs: &Outputs,
    dir: &Path,
    start_ns: u64,
) -> Result<Vec<File>, OutputError> {
    let mut files = Vec::new();
    if outputs.wants(Output::Track) {
        let path = dir.join("track.csv");
        let csv = TrackCsv::create(&path, outputs.track_every)
            .map_err(|source| OutputError::Io { path, source })?;
        files.push(File::Track(csv));
    }
    if outputs.wants(Output::Svg) {
        files.push(File::Svg(PathSvg::new(scenario)));
    }
    if outputs.wants(Output::Mcap) {
        let log = SimLog::create(&dir.join("run.mcap"), scenario, start_ns)?;
        files.push(File::Mcap(Box::new(log)));
    }
    Ok(files)
}

/// Runs `scenario` and writes the chosen `outputs` into `dir` (which must exist); `start_ns`
/// is the wall-clock time simulated time 0 maps to in `run.mcap`.
pub fn run(
    scenario: &Scenario,
    outputs: &Outputs,
    dir: &Path,
    start_ns: u64,
    progress: impl FnMut(f64),
) -> Result<Run, OutputError> {
    scenario.validate()?;
    let files = open(scenario, outputs, dir, start_ns)?;
    // Each file's thread takes shared batches from a channel of its own.
    let mut senders = Vec::with_capacity(files.len());
    let mut writers = Vec::with_capacity(files.len());
    for mut file in files {
        let (tx, rx) = mpsc::sync_channel::<Arc<Vec<Sample>>>(BATCHES);
        let file_dir = dir.to_path_buf();
        let writer = std::thread::Builder::new()
            .name(format!("sim-{}", file.name()))
            .spawn(move || -> Result<(), OutputError> {
                for batch in rx {
                    for sample in batch.iter() {
                        file.record(sample, &file_dir)?;
                    }
                }
                file.finish(&file_dir)
            })
            .map_err(|source| OutputError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        senders.push(tx);
        writers.push(writer);
    }
    let recording = !writers.is_empty();
    let mut batch: Vec<Sample> = Vec::new();
    // Owns the senders: dropping it closes the channels, which ends the writers.
    let mut hand_over = move |batch: Vec<Sample>| {
        let shared = Arc::new(batch);
        // A writer that stopped has an error to report, below; the others go on.
        senders.retain(|tx| tx.send(shared.clone()).is_ok());
    };
    let simulated = sim::run(
        scenario,
        |sample| {
            if !recording {
                return;
            }
            if batch.capacity() == 0 {
                batch.reserve_exact(BATCH);
            }
            batch.push(*sample);
            if batch.len() == BATCH {
                hand_over(std::mem::take(&mut batch));
            }
        },
        progress,
    );
    if !batch.is_empty() {
        hand_over(batch);
    }
    drop(hand_over);
    let mut written = Ok(());
    for writer in writers {
        let result = writer.join().map_err(|_| OutputError::Writer)?;
        if written.is_ok() {
            written = result;
        }
    }
    let run = simulated?;
    written?;
    if outputs.wants(Output::Metrics) {
        let path = dir.join("metrics.json");
        report::write_metrics(&run, &path).map_err(|source| OutputError::Io { path, source })?;
    }
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::PlantKind;

    fn short() -> Scenario {
        Scenario {
            plant: PlantKind::Kinematic,
            duration_s: Some(20.0),
            ..Scenario::default()
        }
    }

    #[test]
    fn only_the_chosen_files_are_written() {
        let dir = tempfile::tempdir().expect("temp dir");
        let outputs = Outputs {
            files: vec![Output::Metrics, Output::Track],
            track_every: 10,
        };
        let run = run(&short(), &outputs, dir.path(), 0, |_| {}).expect("runs");
        assert!(dir.path().join("metrics.json").exists());
        assert!(!dir.path().join("path.svg").exists());
        assert!(!dir.path().join("run.mcap").exists());
        // 20 s at 100 Hz, one row in ten, and the header.
        let track = std::fs::read_to_string(dir.path().join("track.csv")).expect("track");
        assert_eq!(track.lines().count(), 1 + 200);
        // The metrics do not depend on what is written.
        let alone = sim::run(&short(), |_| {}, |_| {}).expect("runs");
        let timeless = |m: sim::Metrics| sim::Metrics {
            wall_seconds: 0.0,
            ..m
        };
        assert_eq!(timeless(run.metrics), timeless(alone.metrics));
    }

    #[test]
    fn a_track_rate_off_the_control_rate_is_refused() {
        assert_eq!(Outputs::track_every_for(50.0, 100.0).expect("valid"), 2);
        assert_eq!(Outputs::track_every_for(100.0, 100.0).expect("valid"), 1);
        for bad in [0.0, -1.0, f64::NAN, 101.0] {
            assert!(Outputs::track_every_for(bad, 100.0).is_err(), "{bad}");
        }
    }

    #[test]
    fn an_unwritable_directory_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().expect("temp dir");
        let missing = dir.path().join("missing");
        let err = run(&short(), &Outputs::default(), &missing, 0, |_| {}).expect_err("fails");
        assert!(err.to_string().contains("missing"), "{err}");
    }
}
