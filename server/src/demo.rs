//! The demo's simulated robots, in the server's process (`sim_robots`, default 2): real agents
//! on the dynamic plant, stepped in real time ([`LivePlant`]), started through the agent's
//! public API ([`robot_agent::agent::run_on`]) on the server's own Zenoh session, so the
//! README's one command drives something. Built only with the `sim` cargo feature (on by
//! default); a fleet server can leave it out (`--no-default-features`) and then does not build
//! the agent at all.

use crate::ServerError;
use robot_agent::config::AgentConfig;
use robot_agent::driver::live_plant::LivePlant;
use robot_agent::plant::{self, PlantKind};
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;

/// Starts robots `sim-1` .. `sim-{count}` under `prefix`; each stops when `stop` fires.
pub fn spawn(
    tasks: &mut JoinSet<Result<(), ServerError>>,
    session: &zenoh::Session,
    prefix: &str,
    count: usize,
    stop: &CancellationToken,
) {
    for n in 1..=count {
        let agent = AgentConfig {
            robot_id: format!("sim-{n}"),
            prefix: prefix.to_owned(),
            ..AgentConfig::default()
        };
        let plant = plant::build(PlantKind::Dynamic, &agent.robot, 0.0);
        let drive = Box::new(LivePlant::new(plant));
        let session = session.clone();
        let stop = stop.clone();
        tasks.spawn(async move {
            robot_agent::agent::run_on(&session, &agent, drive, stop)
                .await
                .map(|_stats| ())
                .map_err(|source| ServerError::Sim {
                    robot: agent.robot_id.clone(),
                    source: Box::new(source),
                })
        });
    }
}
