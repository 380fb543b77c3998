//! The gain search against the paper's simulation gains.

use robot_agent::params::Gains;
use robot_agent::sim::Scenario;
use robot_agent::sweep::optimize::{self, Objective};
use std::sync::{Arc, Mutex};

#[test]
fn the_search_finds_gains_at_least_as_good_as_the_papers_on_the_default_scenario() {
    let scenarios = [Scenario::default()];
    let steps = Arc::new(Mutex::new(Vec::new()));
    let seen = steps.clone();
    let progress: optimize::Progress = Arc::new(move |step, best| {
        if let Ok(mut s) = seen.lock() {
            s.push((step, best));
        }
    });
    let found = optimize::optimize(
        &scenarios,
        Gains::SIMULATION,
        Objective::default(),
        (12, optimize::GAIN_MAX),
        progress,
    )
    .expect("searches");
    assert_eq!(found.start, Gains::SIMULATION);
    assert!(
        found.cost <= found.start_cost,
        "{:?} costs {} against the paper's {}",
        found.gains,
        found.cost,
        found.start_cost
    );
    // The reported costs are the runs' own, and every step was reported, never getting worse.
    let objective = Objective::default();
    assert_eq!(found.cost, objective.of_runs(&found.runs));
    assert_eq!(found.start_cost, objective.of_runs(&found.start_runs));
    let steps = steps.lock().expect("steps").clone();
    assert!(!steps.is_empty() && steps.len() <= 13, "{steps:?}");
    assert!(steps.windows(2).all(|w| w[1].1 <= w[0].1), "{steps:?}");
    assert!(found.evaluations >= steps.len() as u64);
    println!(
        "paper {:?}: {:.5} m; found {:?}: {:.5} m",
        found.start, found.start_cost, found.gains, found.cost
    );
}
