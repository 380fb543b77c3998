//! Control-loop timing: how late each tick wakes behind its absolute deadline (p50, p99, max)
//! and how many ticks overran, at 100 Hz and 1 kHz, on an idle machine and with every core
//! kept busy by spinning threads. Goal: p99 under 100 us at 1 kHz.
//!
//! Run: `cargo bench -p robot-agent --bench loop_jitter` (10,000 ticks per case: 100 s at
//! 100 Hz). `LOOP_TICKS=2000` shortens it.

use robot_agent::control::controller::Strategy;
use robot_agent::params::Params;
use robot_agent::plant::{self, PlantKind};
use robot_agent::runtime;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn measure(control_hz: f64, ticks: u64) -> runtime::LoopStats {
    let params = Params {
        control_hz,
        ..Params::default()
    };
    let drive = plant::build(PlantKind::Dynamic, &params, 0.0);
    let strategy = Strategy {
        shaping: true,
        ..Strategy::default()
    };
    let Ok(mut handle) = runtime::spawn(&params, strategy, drive) else {
        eprintln!("cannot start the control thread");
        std::process::exit(1);
    };
    // Wait for the ticks: the loop reports its own counters.
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let s = *handle.snapshots.read();
        if s.stats.ticks >= ticks {
            handle.shutdown();
            return s.stats;
        }
    }
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        return; // `cargo test --benches` only checks that it builds
    }
    let ticks: u64 = std::env::var("LOOP_TICKS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(10_000);
    let cores = std::thread::available_parallelism().map_or(2, usize::from);
    println!("rate     load    ticks   lateness p50   p99       max       overruns  SCHED_FIFO");
    for loaded in [false, true] {
        let stop = Arc::new(AtomicBool::new(false));
        let spinners: Vec<_> = (0..if loaded { cores } else { 0 })
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        for hz in [100.0, 1000.0] {
            let s = measure(hz, ticks);
            println!(
                "{:>5.0} Hz  {:<6} {:>6}   {:>8.1} us  {:>7.1} us  {:>7.1} us  {:<9} {}",
                hz,
                if loaded { "busy" } else { "idle" },
                s.ticks,
                s.lateness_p50_ns as f64 / 1e3,
                s.lateness_p99_ns as f64 / 1e3,
                s.lateness_max_ns as f64 / 1e3,
                s.overruns,
                s.realtime
            );
        }
        stop.store(true, Ordering::Relaxed);
        for t in spinners {
            let _ = t.join();
        }
    }
}
