//! The MSMR server: the fleet registry and the HTTP API over a Zenoh network of robot agents,
//! with simulated robots in-process for the demo.
//!
//! Map:
//! - [`config`]: [`ServerConfig`], from TOML, the environment and flags; token generation.
//! - [`auth`]: roles ([`auth::Role`]), the token table, the [`auth::Caller`] extractor.
//! - [`error`]: [`error::ApiError`], the one HTTP error type (`{"error": "..."}`).
//! - [`fleet`]: which robots are online, their newest states and descriptions, from Zenoh.
//! - [`lease`]: the control lease rules ([`lease::LeaseBook`]) and their shared book.
//! - [`relay`]: what the server puts on the robots' keys.
//! - [`command`]: the one path of every drive command (HTTP and teleop socket).
//! - [`fanout`]: telemetry to many viewers, with bounded queues.
//! - [`recorder`]: the MCAP session logs and their index ([`recorder::Sessions`]).
//! - [`review`]: a session file read for the browser: its track, events, cross-track error.
//! - [`logtool`]: `msmr-server log info|summary|export|report`, session logs read offline.
//! - [`api`]: the router ([`api::app`]), its handlers and its OpenAPI description.
//! - [`web`]: the operator's page, embedded, served at `/` under a strict CSP.
//! - [`http`]: the listener: connection caps with a reserve for e-stops, and timeouts.
//! - `demo` (cargo feature `sim`, on by default): the in-process simulated robots, started
//!   through the agent's public API.
//!
//! The server depends on `proto` (the contract), `bus` (the Zenoh plumbing), `control` (the
//! pure control core, for the command clamp and the path preview) and `figure` (log reports);
//! on `robot-agent` only for the demo's robots.
//!
//! [`start`] brings everything up and returns a [`Running`] server; [`run`] also prints the
//! URL and waits for shutdown.

pub mod api;
pub mod auth;
pub mod command;
pub mod config;
#[cfg(feature = "sim")]
pub mod demo;
pub mod error;
pub mod fanout;
pub mod fleet;
pub mod hold;
pub mod http;
pub mod lease;
pub mod logtool;
pub mod recorder;
pub mod relay;
pub mod review;
pub mod web;

pub use config::ServerConfig;

use proto::keys::KeySpace;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast;
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// How often lapsed leases are noticed and announced.
const LEASE_SWEEP: Duration = Duration::from_millis(100);
/// How long shutdown waits for open WebSockets to stop their robots.
const SOCKET_DRAIN: Duration = Duration::from_secs(2);
/// Server events a slow listener may fall behind by.
const EVENT_QUEUE: usize = 256;

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// Zenoh could not be configured or opened.
    #[error(transparent)]
    Bus(#[from] bus::BusError),
    /// The HTTP address could not be bound or served.
    #[error("http on {addr}: {source}")]
    Http {
        /// The address.
        addr: String,
        /// Why.
        source: std::io::Error,
    },
    /// A simulated robot failed.
    #[cfg(feature = "sim")]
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
    /// The session recorder failed.
    #[error(transparent)]
    Recorder(#[from] recorder::RecorderError),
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
    /// Events the server itself makes (lease changes), as they happen.
    pub events: broadcast::Sender<proto::Event>,
    /// The session logs.
    pub sessions: recorder::Sessions,
    /// The embedded Zenoh session (tests and embedders may run more agents on it).
    pub session: zenoh::Session,
    /// Where Zenoh listens, whether it scouts and where it connects, in words.
    pub zenoh: String,
    /// What the shutdown did, filled in as it happens.
    pub report: Arc<std::sync::Mutex<ShutdownReport>>,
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

/// What a shutdown did, for the lines `msmr-server` prints as it stops.
#[derive(Debug, Clone, Default)]
pub struct ShutdownReport {
    /// When the shutdown began, ns since the Unix epoch (0 until then).
    pub began_ns: u64,
    /// WebSockets open when it began (each stops the robot it drove as it closes).
    pub sockets: usize,
    /// Robots driven over HTTP at the time, stopped by the shutdown: id and lease holder.
    pub robots_stopped: Vec<(String, String)>,
}

impl ShutdownReport {
    /// The lines to print once the server has stopped, given its session index.
    pub fn lines(&self, sessions: &recorder::Sessions, data_dir: &std::path::Path) -> Vec<String> {
        let stopped = match self.robots_stopped.as_slice() {
            [] => "no robot was being driven over HTTP".to_owned(),
            robots => format!(
                "stopped {}",
                robots
                    .iter()
                    .map(|(robot, holder)| format!("{robot} (driven by {holder})"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let finished: Vec<String> = sessions
            .list()
            .into_iter()
            .filter(|s| self.began_ns > 0 && s.end_ns.is_some_and(|end| end >= self.began_ns))
            .map(|s| s.id)
            .collect();
        vec![
            format!(
                "msmr-server: stopping: HTTP closed, {} WebSocket(s) closed (each stopped the \
                 robot it drove); {stopped}",
                self.sockets
            ),
            format!(
                "msmr-server: finished {} session file(s) in {}{}",
                finished.len(),
                data_dir.display(),
                if finished.is_empty() {
                    String::new()
                } else {
                    format!(": {}.mcap", finished.join(".mcap, "))
                }
            ),
        ]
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
    let zenoh_config = bus::zenoh_config(&config.zenoh)?;
    let zenoh = bus::describe(&zenoh_config);
    let session = zenoh::open(zenoh_config)
        .await
        .map_err(|e| bus::BusError::Open(e.to_string()))?;
    // One child token: a failing task stops the rest without touching the caller's token.
    let stop = shutdown.child_token();
    // Shutdown runs in stages. `stop` ends HTTP and the sockets (each stops its robot) and
    // starts `drain`, which stops the robots leased over HTTP and fires `drained`; the lease
    // keeper then forwards the last lease changes to the session logs and fires `logged`. Only
    // then does the recorder finish its files; the fleet tracker and the simulated robots stop
    // at `drained`, so the last commands still reach them.
    let drained = CancellationToken::new();
    let logged = CancellationToken::new();
    let mut tasks = JoinSet::new();

    let fleet = fleet::Fleet::default();
    let fanout = fanout::Fanout::default();
    let sessions = recorder::Sessions::default();
    let intake = recorder::Intake::default();
    let relay = relay::Relay::new(session.clone(), keys.clone(), intake.tap(&sessions));
    let commander = command::Commander {
        relay: relay.clone(),
        fleet: fleet.clone(),
        leases: lease::Leases::new(config.lease_ms.saturating_mul(1_000_000)),
        v_cap: config.limits.v_max_m_s.unwrap_or(f64::INFINITY),
        holds: hold::Holds::default(),
        stopping: stop.clone(),
    };
    let (events, _) = broadcast::channel(EVENT_QUEUE);
    let (missions, mission_inbox) = recorder::Missions::new();
    let recording = recorder::run(
        session.clone(),
        keys,
        config.data_dir.clone(),
        config.recorder,
        events.subscribe(),
        mission_inbox,
        sessions.clone(),
        intake,
        logged.clone(),
    );
    tasks.spawn(async move { Ok(recording.await?) });
    let sockets = TaskTracker::new();
    let tracked = fleet::track(
        relay,
        fleet.clone(),
        fanout.clone(),
        events.clone(),
        drained.clone(),
    );
    tasks.spawn(async move { Ok(tracked.await?) });
    tasks.spawn(lease_keeper(
        commander.clone(),
        events.clone(),
        drained.clone(),
        logged.clone(),
    ));
    let report = Arc::new(std::sync::Mutex::new(ShutdownReport::default()));
    tasks.spawn(drain(
        commander.clone(),
        sockets.clone(),
        stop.clone(),
        drained.clone(),
        report.clone(),
    ));

    #[cfg(feature = "sim")]
    demo::spawn(
        &mut tasks,
        &session,
        &config.prefix,
        config.sim_robots,
        &drained,
    );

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
    let state = api::AppState::new(api::Shared {
        tokens: Arc::new(auth::TokenTable::new(&config.tokens)),
        fleet: fleet.clone(),
        commander,
        fanout,
        allowed_origins: config.allowed_origins.clone().into(),
        stop: stop.clone(),
        sockets,
        max_sockets: config.http.max_websockets,
        guard: api::guard::Guard {
            hosts: config.http.allowed_hosts.clone().into(),
            origins: config.allowed_origins.clone().into(),
        },
        body_timeout: Duration::from_millis(config.http.body_timeout_ms),
        link_key: api::LinkKey::generate()?,
        summaries: api::SummaryCache::new(4096),
        overviews: api::OverviewCache::new(64),
        growing: api::GrowingReads::new(64),
        server_events: events.clone(),
        sessions: sessions.clone(),
        missions,
    });
    let app = api::app(state.clone());
    let reserve = api::reserve_app(state);
    let http_stop = stop.clone();
    let limits = config.http.clone();
    tasks.spawn(async move {
        http::serve(listener, app, reserve, limits, http_stop).await;
        Ok(())
    });

    Ok(Running {
        local_addr,
        generated_token,
        fleet,
        events,
        sessions,
        session,
        zenoh,
        report,
        tasks,
        stop,
    })
}

/// Announces lapsed leases, and forwards every lease change as a server event (for the session
/// logs), until `drained` fires; then forwards the changes still queued and fires `logged`.
async fn lease_keeper(
    commander: command::Commander,
    events: broadcast::Sender<proto::Event>,
    drained: CancellationToken,
    logged: CancellationToken,
) -> Result<(), ServerError> {
    let _logged = logged.drop_guard();
    let mut changes = commander.leases.subscribe();
    // Every e-stop, the robot's own ones too, ends the robot's leases and its held command.
    let mut estops = commander.fleet.estop_notices();
    let mut sweep = tokio::time::interval(LEASE_SWEEP);
    sweep.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // No listener is fine: nothing records right now.
    let forward = |change: lease::LeaseChange| {
        let _ = events.send(change.to_event());
    };
    loop {
        tokio::select! {
            () = drained.cancelled() => {
                while let Ok(change) = changes.try_recv() {
                    forward(change);
                }
                return Ok(());
            }
            _ = sweep.tick() => commander.leases.sweep(),
            notice = estops.recv() => match notice {
                Ok(notice) => commander.estop_seen(&notice.robot),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    // (Each hold's own re-send is refused after an e-stop all the same.)
                    tracing::warn!("server: {n} e-stop notices were missed by the lease keeper");
                }
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
            change = changes.recv() => match change {
                Ok(change) => forward(change),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!("server: {n} lease changes were not logged (listener too slow)");
                }
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
        }
    }
}

/// At shutdown (`stop`): lets every WebSocket stop its robot and close, then sends one zero
/// command to each robot still leased through this server (HTTP clients), so nothing this
/// server drove is left moving on its last command; fires `drained` when done (or if it fails).
async fn drain(
    commander: command::Commander,
    sockets: TaskTracker,
    stop: CancellationToken,
    drained: CancellationToken,
    report: Arc<std::sync::Mutex<ShutdownReport>>,
) -> Result<(), ServerError> {
    let _drained = drained.drop_guard();
    stop.cancelled().await;
    let note = |f: &dyn Fn(&mut ShutdownReport)| {
        // A poisoned lock only means a panic mid-update of plain data; keep going.
        f(&mut report.lock().unwrap_or_else(|e| e.into_inner()));
    };
    note(&|r| {
        r.began_ns = command::now_ns();
        r.sockets = sockets.len();
    });
    // Held commands end first, so none re-sends after the robots are stopped below.
    commander.holds.end_all();
    sockets.close();
    if tokio::time::timeout(SOCKET_DRAIN, sockets.wait())
        .await
        .is_err()
    {
        tracing::warn!("server: some WebSockets did not close in time");
    }
    // Every robot's stop at once: one on a stalled link must not hold up the others'.
    let leased: Vec<_> = commander
        .fleet
        .list()
        .into_iter()
        .filter_map(|(robot, _)| Some((commander.leases.current(&robot)?, robot)))
        .collect();
    let stops = leased.into_iter().map(|(lease, robot)| {
        let commander = commander.clone();
        async move {
            let sent = commander.zero(&robot, lease.holder.source).await;
            commander
                .leases
                .release(&robot, |holder| holder.is(&lease.holder));
            (robot, lease, sent)
        }
    });
    for (robot, lease, sent) in futures_util::future::join_all(stops).await {
        match sent {
            Ok(()) => note(&|r| {
                r.robots_stopped
                    .push((robot.to_string(), lease.holder.name.to_string()));
            }),
            Err(e) => tracing::warn!(
                "server: cannot send {robot} its stop ({e}); its watchdog stops it within its \
                 watchdog time"
            ),
        }
    }
    Ok(())
}

/// [`start`], print where to reach the server, and wait until shutdown.
pub async fn run(config: ServerConfig, shutdown: CancellationToken) -> Result<(), ServerError> {
    let data_dir = config.data_dir.clone();
    let sim_robots = config.sim_robots;
    let zenoh_settings = config.zenoh.clone();
    let running = start(config, shutdown).await?;
    let url = format!("http://{}/", running.local_addr);
    match &running.generated_token {
        // The generated token is printed once, on purpose: it is the only way to use the demo.
        // It rides in the fragment, which browsers never send to servers or write to logs.
        Some(token) => println!("msmr-server on {url}#token={token} (operator token generated)"),
        None => println!("msmr-server on {url}"),
    }
    println!("msmr-server: {}", running.zenoh);
    if sim_robots > 0 {
        println!(
            "msmr-server: simulated robots in-process: sim-1..sim-{sim_robots}; \
             for a real fleet: --sim-robots 0 --connect tls/ROBOT:7447 (see docs/security.md)"
        );
    } else if let Some(endpoint) = zenoh_settings.listen.first() {
        println!(
            "msmr-server: robots join with: robot-agent run --connect {endpoint} (this machine's \
             address in place of 127.0.0.1 or 0.0.0.0)"
        );
    } else if zenoh_settings.connect.is_empty() {
        println!(
            "msmr-server: no simulated robots and no Zenoh endpoint: no robot can reach this \
             server; give it --connect ROBOT_ENDPOINT or --listen tcp/ADDRESS:7447"
        );
    }
    println!("msmr-server: session logs in {}", data_dir.display());
    let (sessions, report) = (running.sessions.clone(), running.report.clone());
    let outcome = running.wait().await;
    let report = report.lock().unwrap_or_else(|e| e.into_inner()).clone();
    for line in report.lines(&sessions, &data_dir) {
        println!("{line}");
    }
    match &outcome {
        Ok(()) => println!("msmr-server: stopped"),
        Err(e) => println!("msmr-server: stopped on an error: {e}"),
    }
    outcome
}
