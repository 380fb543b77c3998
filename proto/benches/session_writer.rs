//! Session-writer throughput: states per second and bytes per state through `SessionWriter`,
//! as the server's recorder writes them (decode, write the JSON as received, derive Foxglove's
//! messages) and the plainer paths, into a sink that only counts bytes (so the figure is the
//! writer's CPU: JSON, MCAP framing, zstd; not the disk).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use proto::foxglove::ModuleShape;
use proto::log::SessionWriter;
use proto::{
    CmdInForce, JointState, LastCmd, Message, Mode, ModuleState, PidTerms, RobotId, RobotState,
    Source, WheelSpeeds,
};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::io::{Seek, SeekFrom, Write};

/// A `Write + Seek` that keeps nothing: it tracks the position and the length written.
#[derive(Default)]
struct CountingSink {
    position: u64,
    len: u64,
}

impl Write for CountingSink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.position += buf.len() as u64;
        self.len = self.len.max(self.position);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for CountingSink {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.position = match to {
            SeekFrom::Start(n) => n,
            SeekFrom::End(d) => self.len.saturating_add_signed(d),
            SeekFrom::Current(d) => self.position.saturating_add_signed(d),
        };
        Ok(self.position)
    }
}

/// 50 Hz state period, ns.
const PERIOD_NS: u64 = 20_000_000;
/// States in the cycle the benchmark writes (20 s of driving on a 1 m circle).
const CYCLE: u64 = 1_000;

/// State `seq` of a `modules`-module chain driving a 1 m circle at 8 cm/s, with every optional
/// field the agent fills in (wheel commands, PID terms, the last command).
fn state(robot: &RobotId, modules: usize, seq: u64) -> RobotState {
    let t_s = seq as f64 * PERIOD_NS as f64 * 1e-9;
    let stamp_ns = 1_765_700_000_000_000_000 + seq * PERIOD_NS;
    RobotState {
        robot: robot.clone(),
        seq,
        stamp_ns,
        mode: Mode::Teleop,
        modules: (0..modules)
            .map(|i| {
                let angle = 0.08 * t_s - 0.258 * i as f64;
                ModuleState {
                    x: angle.sin(),
                    y: 1.0 - angle.cos(),
                    theta: angle,
                    v: 0.08,
                    omega: 0.08,
                    wheel: WheelSpeeds {
                        right: 1.63 + 0.01 * (seq % 7) as f64,
                        left: 1.51 - 0.01 * (seq % 5) as f64,
                    },
                    wheel_cmd: Some(WheelSpeeds {
                        right: 1.63,
                        left: 1.51,
                    }),
                }
            })
            .collect(),
        joints: (1..modules)
            .map(|_| JointState {
                angle: 0.129 + 1e-4 * (seq % 11) as f64,
                desired: 0.129,
                error: 1e-4 * (seq % 11) as f64,
                terms: Some(PidTerms {
                    p: 1e-4,
                    i: 2e-5,
                    d: 0.0,
                    output: 1.2e-4,
                }),
            })
            .collect(),
        cmd: CmdInForce {
            v: 0.08,
            omega: 0.08,
        },
        last_cmd: Some(LastCmd {
            seq: Some(seq / 5),
            source: Source::Teleop,
            sent_ns: Some(stamp_ns - 3_000_000),
            received_ns: stamp_ns - 2_000_000,
            applied_ns: stamp_ns - 1_000_000,
        }),
        estop_input: false,
    }
}

/// How a state is written.
#[derive(Clone, Copy, Debug)]
enum Path {
    /// `write_state`: serialise the struct.
    Serialise,
    /// `write_state_json`: the received bytes as they are.
    Verbatim,
    /// What the recorder does per state: decode and validate, write verbatim, Foxglove on.
    Recorder,
}

fn writer(robot: &RobotId, foxglove: bool) -> SessionWriter<CountingSink> {
    let mut writer =
        SessionWriter::new(CountingSink::default(), robot, &BTreeMap::new()).expect("header");
    if foxglove {
        writer
            .enable_foxglove(ModuleShape::default())
            .expect("channels");
    }
    writer
}

fn write_one(
    writer: &mut SessionWriter<CountingSink>,
    path: Path,
    state: &RobotState,
    json: &[u8],
    log_ns: u64,
) {
    let written = match path {
        Path::Serialise => writer.write_state(state, log_ns, state.stamp_ns),
        Path::Verbatim => writer.write_state_json(state, json, log_ns, state.stamp_ns),
        Path::Recorder => {
            let decoded = RobotState::from_json(json).expect("valid");
            writer.write_state_json(&decoded, json, log_ns, decoded.stamp_ns)
        }
    };
    written.expect("written");
}

fn session_writer(c: &mut Criterion) {
    let robot = RobotId::new("bench-1").expect("id");
    let mut group = c.benchmark_group("session_writer");
    for (modules, path, foxglove) in [
        (2, Path::Serialise, false),
        (2, Path::Verbatim, false),
        (2, Path::Verbatim, true),
        (2, Path::Recorder, true),
        (8, Path::Recorder, true),
    ] {
        let states: Vec<RobotState> = (0..CYCLE).map(|s| state(&robot, modules, s)).collect();
        let jsons: Vec<Vec<u8>> = states.iter().map(|s| s.to_json().expect("json")).collect();
        let json_bytes = jsons.iter().map(Vec::len).sum::<usize>() as u64 / CYCLE;

        // Bytes per state after compression, from one cycle written and finished.
        let mut once = writer(&robot, foxglove);
        for (s, json) in states.iter().zip(&jsons) {
            write_one(&mut once, path, s, json, s.stamp_ns + 1_000);
        }
        let sink = once.finish().expect("finished");
        eprintln!(
            "session_writer {modules} modules {path:?} foxglove={foxglove}: {json_bytes} B of \
             state JSON, {:.1} B per state in the file",
            sink.len as f64 / CYCLE as f64
        );

        let name = format!(
            "{modules}_modules/{path:?}{}",
            if foxglove { "+foxglove" } else { "" }
        )
        .to_lowercase();
        group.throughput(Throughput::Bytes(json_bytes));
        let mut w = writer(&robot, foxglove);
        let mut seq = 0u64;
        group.bench_function(name, |b| {
            b.iter(|| {
                let i = (seq % CYCLE) as usize;
                // Log time keeps going up across cycles, as a recording's does.
                let log_ns = 1_765_700_000_000_000_000 + seq * PERIOD_NS + 1_000;
                write_one(&mut w, path, &states[i], black_box(&jsons[i]), log_ns);
                seq += 1;
            })
        });
    }
    group.finish();
}

criterion_group!(benches, session_writer);
criterion_main!(benches);
