//! Scenarios per second of `robot-agent sweep` on this machine's cores, and the speed-up over
//! one core: 16 kinematic scenarios (four speeds, four radii), each 60 s of simulated time.
//!
//! Run: `cargo bench -p robot-agent --bench sweep`.

use robot_agent::params::Params;
use robot_agent::plant::PlantKind;
use robot_agent::sweep::{self, SweepSpec};
use std::time::Instant;

fn main() {
    // `cargo bench` passes `--bench`; anything else (e.g. `cargo test --benches`) runs briefly.
    let full = std::env::args().any(|a| a == "--bench");
    let spec = SweepSpec {
        plants: vec![PlantKind::Kinematic],
        speeds: vec![0.05, 0.1, 0.15, 0.2],
        radii: vec![0.8, 1.0, 1.5, 2.0],
        duration_s: Some(if full { 60.0 } else { 2.0 }),
        ..SweepSpec::default()
    };
    let scenarios = match spec.scenarios(&Params::default()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut one = None;
    for threads in [1, cores] {
        let Ok(pool) = rayon::ThreadPoolBuilder::new().num_threads(threads).build() else {
            eprintln!("cannot start {threads} threads");
            std::process::exit(1);
        };
        let start = Instant::now();
        let runs = pool.install(|| sweep::run_all(&scenarios, || {}));
        let wall = start.elapsed().as_secs_f64();
        let refused = runs.iter().filter(|r| r.outcome.is_err()).count();
        let rate = runs.len() as f64 / wall;
        let base = *one.get_or_insert(rate);
        println!(
            "{threads} thread(s): {} scenarios in {wall:.3} s, {rate:.1} scenarios/s, speed-up {:.2}x{}",
            runs.len(),
            rate / base,
            if refused > 0 {
                format!(" ({refused} refused)")
            } else {
                String::new()
            }
        );
    }
}
