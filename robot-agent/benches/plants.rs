//! Real-time factor of each plant: simulated seconds per second of this thread's CPU time (so
//! that other load on the machine does not count), for the plant alone (fixed setpoints in a
//! turn) and in closed loop with the controller at 100 Hz; wall-clock figures beside them.
//! Goals on one core: dynamic at least 1,000x, kinematic at least 20,000x.
//!
//! Run: `cargo bench -p robot-agent --bench plants`.

use cpu_time::ThreadTime;
use nalgebra::Isometry2;
use robot_agent::control::controller::{Controller, Strategy};
use robot_agent::control::kinematics::{Twist, wheels_from_twist};
use robot_agent::params::Params;
use robot_agent::plant::{self, PlantKind};
use std::time::Instant;

fn main() {
    // `cargo bench` passes `--bench`; anything else (e.g. `cargo test --benches`) runs briefly.
    let full = std::env::args().any(|a| a == "--bench");
    let sim_s = if full { 200.0 } else { 2.0 };
    let params = Params::default();
    let dt = params.control_period_s();
    let ticks = (sim_s / dt) as usize;
    println!(
        "plant      open-loop RTF (cpu / wall)   closed-loop RTF (cpu / wall)   ({sim_s} s simulated, 2 modules)"
    );
    for kind in [PlantKind::Kinematic, PlantKind::Trailer, PlantKind::Dynamic] {
        let setpoint = wheels_from_twist(Twist::new(0.1, 0.1), &params.geometry);
        let mut drive = plant::build(kind, &params, 0.1);
        let (start, cpu) = (Instant::now(), ThreadTime::now());
        for _ in 0..ticks {
            if drive.step(&[setpoint, setpoint], dt).is_err() {
                eprintln!("{kind:?}: plant refused a setpoint");
                return;
            }
        }
        let open = (
            sim_s / cpu.elapsed().as_secs_f64(),
            sim_s / start.elapsed().as_secs_f64(),
        );

        let mut drive = plant::build(kind, &params, 0.1);
        let mut controller = Controller::new(
            &params,
            Strategy {
                shaping: true,
                ..Strategy::default()
            },
            Isometry2::identity(),
            0.1,
        )
        .expect("valid parameters");
        let (start, cpu) = (Instant::now(), ThreadTime::now());
        for _ in 0..ticks {
            let out = controller.step(Twist::new(0.1, 0.1), drive.reading(), dt);
            if drive.step(out.wheels(), dt).is_err() {
                eprintln!("{kind:?}: plant refused a setpoint");
                return;
            }
        }
        let closed = (
            sim_s / cpu.elapsed().as_secs_f64(),
            sim_s / start.elapsed().as_secs_f64(),
        );
        println!(
            "{:<10} {:>12.0}x / {:>7.0}x {:>17.0}x / {:>7.0}x",
            format!("{kind:?}").to_lowercase(),
            open.0,
            open.1,
            closed.0,
            closed.1
        );
    }
}
