//! The MSMR server: the fleet registry and the HTTP API over a Zenoh network of robot agents,
//! with simulated robots in-process for the demo.
//!
//! Map:
//! - [`config`]: [`ServerConfig`], from TOML, the environment and flags; token generation.
//! - [`auth`]: roles ([`auth::Role`]), the token table, the [`auth::Caller`] extractor.
//! - [`error`]: [`error::ApiError`], the one HTTP error type (`{"error": "..."}`).
//! - [`fleet`]: which robots are online and their newest states, from Zenoh.
//! - [`api`]: the router ([`api::app`]) and its OpenAPI description.
//!
//! [`start`] brings everything up and returns a [`Running`] server; [`run`] also prints the
//! URL and waits for shutdown.

pub mod api;
pub mod auth;
pub mod config;
pub mod error;
pub mod fleet;

pub use config::ServerConfig;

use proto::keys::KeySpace;
use robot_agent::config::AgentConfig;
use robot_agent::plant::{self, PlantKind};
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// Zenoh could not open.
    #[error(transparent)]
    Link(#[from] robot_agent::link::LinkError),
    /// The HTTP address could not be bound or served.
    #[error("http on {addr}: {source}")]
    Http {
        /// The address.
        addr: String,
        /// Why.
        source: std::io::Error,
    },
    /// A simulated robot failed.
    #[error("simulated robot {robot}: {source}")]
    Sim {
        /// Its id.
        robot: String,
        /// Why (boxed: the agent's error is large and this variant is rare).
        source: Box<robot_agent::agent::AgentError>,
    },
    /// The fleet task failed.
    #[error(transparent)]
    Fleet(#[from] fleet::FleetError),
    /// A task panicked.
    #[error("a server task panicked: {0}")]
    Panic(String),
}

/// A started server.
#[derive(Debug)]
pub struct Running {
    /// The address HTTP is served on (the real port when the config asked for port 0).
    pub local_addr: SocketAddr,
    /// The operator token generated because none was configured, if any.
    pub generated_token: Option<String>,
    /// The fleet registry.
    pub fleet: fleet::Fleet,
    tasks: JoinSet<Result<(), ServerError>>,
    stop: CancellationToken,
}

impl Running {
    /// Waits until every task has ended (after the shutdown token fires, or the first failure,
    /// which stops the others), and returns the first error.
    pub async fn wait(mut self) -> Result<(), ServerError> {
        let mut first = Ok(());
        while let Some(done) = self.tasks.join_next().await {
            let outcome = done
                .map_err(|e| ServerError::Panic(e.to_string()))
                .and_then(|r| r);
            if let Err(e) = outcome {
                self.stop.cancel();
                if first.is_ok() {
                    first = Err(e);
                }
            }
        }
        first
    }
}

/// Opens the embedded Zenoh session, starts the simulated robots, the fleet task and HTTP, and
/// returns once the HTTP socket is bound. Everything stops when `shutdown` fires.
pub async fn start(
    mut config: ServerConfig,
    shutdown: CancellationToken,
) -> Result<Running, ServerError> {
    let generated_token = config.ensure_token()?;
    config.validate()?;
    let keys = KeySpace::new(&config.prefix)
        .map_err(|e| config::ConfigError::Invalid(format!("prefix: {e}")))?;
    let session = robot_agent::link::open(&config.zenoh).await?;
    // One child token: a failing task stops the rest without touching the caller's token.
    let stop = shutdown.child_token();
    let mut tasks = JoinSet::new();

    let fleet = fleet::Fleet::default();
    let tracked = fleet::track(session.clone(), keys, fleet.clone(), stop.clone());
    tasks.spawn(async move { Ok(tracked.await?) });

    for n in 1..=config.sim_robots {
        let agent = AgentConfig {
            robot_id: format!("sim-{n}"),
            prefix: config.prefix.clone(),
            ..AgentConfig::default()
        };
        let drive = plant::build(PlantKind::Dynamic, &agent.robot, 0.0);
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

    let listener = tokio::net::TcpListener::bind(config.bind)
        .await
        .map_err(|source| ServerError::Http {
            addr: config.bind.to_string(),
            source,
        })?;
    let local_addr = listener.local_addr().map_err(|source| ServerError::Http {
        addr: config.bind.to_string(),
        source,
    })?;
    let app = api::app(api::AppState {
        tokens: Arc::new(auth::TokenTable::new(&config.tokens)),
        fleet: fleet.clone(),
    });
    let http_stop = stop.clone();
    tasks.spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(http_stop.cancelled_owned())
            .await
            .map_err(|source| ServerError::Http {
                addr: local_addr.to_string(),
                source,
            })
    });

    Ok(Running {
        local_addr,
        generated_token,
        fleet,
        tasks,
        stop,
    })
}

/// [`start`], print where to reach the server, and wait until shutdown.
pub async fn run(config: ServerConfig, shutdown: CancellationToken) -> Result<(), ServerError> {
    let running = start(config, shutdown).await?;
    let url = format!("http://{}/", running.local_addr);
    match &running.generated_token {
        // The generated token is printed once, on purpose: it is the only way to use the demo.
        Some(token) => println!("msmr-server on {url}?token={token} (operator token generated)"),
        None => println!("msmr-server on {url}"),
    }
    running.wait().await
}
