//! What `robot-agent sim` writes, and how it keeps the writing out of the simulation's way.
//!
//! The simulation thread hands every tick, in batches, to one writer thread that owns the
//! chosen files (`track.csv`, `path.svg`, `run.mcap`); `metrics.json` is written at the end.
//! With metrics alone there is no writer thread at all. Batches go back to the loop once
//! written, so a run of any length records through a few fixed buffers.

use crate::report::{self, PathSvg, TrackCsv};
use crate::sim::{self, Run, Sample, Scenario, ScenarioError};
use crate::sim_log::{SimLog, SimLogError};
use std::path::{Path, PathBuf};
use std::sync::mpsc;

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

/// Ticks handed to the writer at a time.
const BATCH: usize = 256;
/// Batches in flight between the loop and the writer.
const BATCHES: usize = 4;

/// The files being written, owned by the writer thread.
struct Files {
    dir: PathBuf,
    track: Option<TrackCsv>,
    svg: Option<PathSvg>,
    mcap: Option<SimLog>,
}

impl Files {
    fn open(
        scenario: &Scenario,
        outputs: &Outputs,
        dir: &Path,
        start_ns: u64,
    ) -> Result<Self, OutputError> {
        let track = if outputs.wants(Output::Track) {
            let path = dir.join("track.csv");
            let modules = scenario.params.modules;
            let csv = TrackCsv::create(&path, modules, outputs.track_every)
                .map_err(|source| OutputError::Io { path, source })?;
            Some(csv)
        } else {
            None
        };
        let mcap = if outputs.wants(Output::Mcap) {
            Some(SimLog::create(&dir.join("run.mcap"), scenario, start_ns)?)
        } else {
            None
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            track,
            svg: outputs.wants(Output::Svg).then(|| PathSvg::new(scenario)),
            mcap,
        })
    }

    fn is_empty(&self) -> bool {
        self.track.is_none() && self.svg.is_none() && self.mcap.is_none()
    }

    fn record(&mut self, sample: &Sample) -> Result<(), OutputError> {
        if let Some(track) = &mut self.track {
            track.record(sample).map_err(|source| OutputError::Io {
                path: self.dir.join("track.csv"),
                source,
            })?;
        }
        if let Some(svg) = &mut self.svg {
            svg.record(sample);
        }
        if let Some(mcap) = &mut self.mcap {
            mcap.record(sample)?;
        }
        Ok(())
    }

    fn finish(self) -> Result<(), OutputError> {
        let io = |name: &str| {
            let path = self.dir.join(name);
            move |source| OutputError::Io { path, source }
        };
        if let Some(track) = self.track {
            track.finish().map_err(io("track.csv"))?;
        }
        if let Some(svg) = self.svg {
            svg.save(&self.dir.join("path.svg"))
                .map_err(io("path.svg"))?;
        }
        if let Some(mcap) = self.mcap {
            mcap.finish()?;
        }
        Ok(())
    }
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
    let mut files = Files::open(scenario, outputs, dir, start_ns)?;
    let run = if files.is_empty() {
        sim::run(scenario, |_| {}, progress)?
    } else {
        let (full_tx, full_rx) = mpsc::sync_channel::<Vec<Sample>>(BATCHES);
        let (empty_tx, empty_rx) = mpsc::sync_channel::<Vec<Sample>>(BATCHES + 1);
        let writer = std::thread::Builder::new()
            .name("sim-output".into())
            .spawn(move || -> Result<(), OutputError> {
                for batch in full_rx {
                    for sample in &batch {
                        files.record(sample)?;
                    }
                    let mut batch = batch;
                    batch.clear();
                    // The loop may have finished; a batch nobody takes back is just dropped.
                    let _ = empty_tx.try_send(batch);
                }
                files.finish()
            })
            .map_err(|source| OutputError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        let mut batch: Vec<Sample> = Vec::with_capacity(BATCH);
        let mut writer_gone = false;
        let simulated = sim::run(
            scenario,
            |sample| {
                if writer_gone {
                    return;
                }
                batch.push(*sample);
                if batch.len() == BATCH {
                    let next = empty_rx
                        .try_recv()
                        .unwrap_or_else(|_| Vec::with_capacity(BATCH));
                    let full = std::mem::replace(&mut batch, next);
                    // A writer that stopped has an error to report, below.
                    writer_gone = full_tx.send(full).is_err();
                }
            },
            progress,
        );
        if !batch.is_empty() && !writer_gone {
            let _ = full_tx.send(batch);
        }
        drop(full_tx);
        let written = writer.join().map_err(|_| OutputError::Writer)?;
        let run = simulated?;
        written?;
        run
    };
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
