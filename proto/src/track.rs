//! `track.csv`: the one CSV layout of a robot's states, written by `msmr-server log export
//! --format csv` and `log report` from a session log, and by `robot-agent sim` from its run.
//!
//! One row per state; the columns are fixed by the chain length of the first state (a row of
//! another length is skipped): `t_s` (seconds from the first state, or from a given origin),
//! `seq`, `mode`, each module's `x{i}_m`, `y{i}_m`, `theta{i}_rad`, each joint's
//! `joint{j}_rad`, then `cmd_v_m_s` and `cmd_omega_rad_s` (the contract's first columns, in
//! their order); then, added, each joint's `desired{j}_rad` and `error{j}_rad`, each module's
//! `wheel{i}_right_cmd_rad_s` and `wheel{i}_left_cmd_rad_s` (empty when the state has no
//! command) and `wheel{i}_right_rad_s` and `wheel{i}_left_rad_s` (measured); then whatever
//! extra columns the writer was made with. Numbers have six decimals (micrometres,
//! microradians, microseconds).

use crate::RobotState;
use std::fmt::Write as _;
use std::io::{self, Write};

/// Bytes gathered before a write to the underlying writer.
const BUFFER_BYTES: usize = 1 << 20;

/// Decimals of every number.
const DECIMALS: usize = 6;

/// A `track.csv` being written.
pub struct TrackCsv<W: Write> {
    out: csv::Writer<W>,
    extra: Vec<String>,
    /// Modules and joints of the chain, the time origin, once the first state fixed them.
    layout: Option<(usize, usize, u64)>,
    origin_ns: Option<u64>,
    field: String,
}

impl<W: Write> TrackCsv<W> {
    /// A writer into `out` whose times count from `origin_ns` (`None`: the first state's
    /// stamp), with `extra` columns after the standard ones, filled by [`TrackCsv::row`].
    pub fn new(out: W, origin_ns: Option<u64>, extra: &[&str]) -> Self {
        Self {
            out: csv::WriterBuilder::new()
                .buffer_capacity(BUFFER_BYTES)
                .from_writer(out),
            extra: extra.iter().map(|s| s.to_string()).collect(),
            layout: None,
            origin_ns,
            field: String::with_capacity(32),
        }
    }

    fn header(&mut self, modules: usize, joints: usize) -> io::Result<()> {
        let mut h: Vec<String> = vec!["t_s".into(), "seq".into(), "mode".into()];
        for i in 0..modules {
            h.extend([
                format!("x{i}_m"),
                format!("y{i}_m"),
                format!("theta{i}_rad"),
            ]);
        }
        h.extend((0..joints).map(|j| format!("joint{j}_rad")));
        h.extend(["cmd_v_m_s".into(), "cmd_omega_rad_s".into()]);
        for j in 0..joints {
            h.extend([format!("desired{j}_rad"), format!("error{j}_rad")]);
        }
        for i in 0..modules {
            h.extend([
                format!("wheel{i}_right_cmd_rad_s"),
                format!("wheel{i}_left_cmd_rad_s"),
            ]);
        }
        for i in 0..modules {
            h.extend([
                format!("wheel{i}_right_rad_s"),
                format!("wheel{i}_left_rad_s"),
            ]);
        }
        h.extend(self.extra.iter().cloned());
        self.out.write_record(&h).map_err(io::Error::other)
    }

    fn text(&mut self, text: &str) -> io::Result<()> {
        self.out.write_field(text).map_err(io::Error::other)
    }

    fn number(&mut self, value: f64) -> io::Result<()> {
        self.field.clear();
        let _ = write!(self.field, "{value:.DECIMALS$}");
        self.out
            .write_field(self.field.as_bytes())
            .map_err(io::Error::other)
    }

    /// Writes `state` as a row with `extra` (one value per extra column; `None` is empty).
    /// Returns `false` for a state whose chain length differs from the first's (skipped).
    pub fn row(&mut self, state: &RobotState, extra: &[Option<f64>]) -> io::Result<bool> {
        let (modules, joints, origin_ns) = match self.layout {
            Some(layout) => layout,
            None => {
                let layout = (
                    state.modules.len(),
                    state.joints.len(),
                    self.origin_ns.unwrap_or(state.stamp_ns),
                );
                self.header(layout.0, layout.1)?;
                self.layout = Some(layout);
                layout
            }
        };
        if state.modules.len() != modules || state.joints.len() != joints {
            return Ok(false);
        }
        self.number(state.stamp_ns.saturating_sub(origin_ns) as f64 * 1e-9)?;
        self.field.clear();
        let _ = write!(self.field, "{}", state.seq);
        let seq = std::mem::take(&mut self.field);
        self.text(&seq)?;
        self.field = seq;
        self.text(state.mode.as_str())?;
        for m in &state.modules {
            for v in [m.x, m.y, m.theta] {
                self.number(v)?;
            }
        }
        for j in &state.joints {
            self.number(j.angle)?;
        }
        self.number(state.cmd.v)?;
        self.number(state.cmd.omega)?;
        for j in &state.joints {
            self.number(j.desired)?;
            self.number(j.error)?;
        }
        for m in &state.modules {
            match m.wheel_cmd {
                Some(w) => {
                    self.number(w.right)?;
                    self.number(w.left)?;
                }
                None => {
                    self.text("")?;
                    self.text("")?;
                }
            }
        }
        for m in &state.modules {
            self.number(m.wheel.right)?;
            self.number(m.wheel.left)?;
        }
        for k in 0..self.extra.len() {
            match extra.get(k).copied().flatten() {
                Some(v) => self.number(v)?,
                None => self.text("")?,
            }
        }
        self.out
            .write_record(None::<&[u8]>)
            .map_err(io::Error::other)?;
        Ok(true)
    }

    /// Flushes the last rows and gives the writer back.
    pub fn finish(self) -> io::Result<W> {
        self.out
            .into_inner()
            .map_err(|e| io::Error::other(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RobotId;
    use crate::state::{CmdInForce, JointState, Mode, ModuleState, WheelSpeeds};

    fn state(seq: u64, stamp_ns: u64, modules: usize) -> RobotState {
        let module = |i: usize| ModuleState {
            x: i as f64,
            y: 0.5,
            theta: 0.25,
            v: 0.1,
            omega: 0.0,
            wheel: WheelSpeeds {
                right: 2.0,
                left: 1.0,
            },
            wheel_cmd: (i == 0).then_some(WheelSpeeds {
                right: 2.5,
                left: 1.5,
            }),
        };
        RobotState {
            robot: RobotId::new("r").expect("id"),
            seq,
            stamp_ns,
            mode: Mode::Teleop,
            modules: (0..modules).map(module).collect(),
            joints: (1..modules)
                .map(|_| JointState {
                    angle: 0.2,
                    desired: 0.25,
                    error: -0.05,
                    terms: None,
                })
                .collect(),
            cmd: CmdInForce { v: 0.1, omega: 0.3 },
            last_cmd: None,
            estop_input: false,
        }
    }

    #[test]
    fn the_contracts_columns_come_first_then_the_added_ones() {
        let mut t = TrackCsv::new(Vec::new(), None, &["rear_xtrack_m"]);
        assert!(
            t.row(&state(7, 1_000_000_000, 2), &[Some(0.001)])
                .expect("row")
        );
        assert!(t.row(&state(8, 1_020_000_000, 2), &[None]).expect("row"));
        // Another chain length is skipped.
        assert!(!t.row(&state(9, 1_040_000_000, 3), &[None]).expect("row"));
        let text = String::from_utf8(t.finish().expect("flush")).expect("utf-8");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "t_s,seq,mode,x0_m,y0_m,theta0_rad,x1_m,y1_m,theta1_rad,joint0_rad,cmd_v_m_s,\
             cmd_omega_rad_s,desired0_rad,error0_rad,wheel0_right_cmd_rad_s,\
             wheel0_left_cmd_rad_s,wheel1_right_cmd_rad_s,wheel1_left_cmd_rad_s,\
             wheel0_right_rad_s,wheel0_left_rad_s,wheel1_right_rad_s,wheel1_left_rad_s,\
             rear_xtrack_m"
        );
        assert_eq!(
            lines[1],
            "0.000000,7,teleop,0.000000,0.500000,0.250000,1.000000,0.500000,0.250000,\
             0.200000,0.100000,0.300000,0.250000,-0.050000,2.500000,1.500000,,,2.000000,\
             1.000000,2.000000,1.000000,0.001000"
        );
        assert!(lines[2].starts_with("0.020000,8,teleop,") && lines[2].ends_with(",1.000000,"));
        assert_eq!(lines.len(), 3);
    }

    #[test]
    fn times_count_from_a_given_origin() {
        let mut t = TrackCsv::new(Vec::new(), Some(500_000_000), &[]);
        t.row(&state(0, 1_000_000_000, 2), &[]).expect("row");
        let text = String::from_utf8(t.finish().expect("flush")).expect("utf-8");
        assert!(
            text.lines()
                .nth(1)
                .expect("row")
                .starts_with("0.500000,0,teleop,")
        );
    }
}
