//! `msmr-server`: parses flags and the configuration, then runs [`server::run`] until Ctrl-C or
//! SIGTERM; `msmr-server log ...` reads session logs offline ([`server::logtool`]).

use clap::Parser;
use server::ServerConfig;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use tokio_util::sync::CancellationToken;

/// MSMR server: fleet registry and HTTP API; with no arguments, the demo (embedded Zenoh, two
/// simulated robots, http://127.0.0.1:8080).
#[derive(Debug, Parser)]
#[command(name = "msmr-server", version)]
struct Args {
    /// Offline tools; without one, the server runs.
    #[command(subcommand)]
    command: Option<Command>,
    /// Server configuration (TOML); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// HTTP address [default: 127.0.0.1:8080].
    #[arg(long)]
    bind: Option<SocketAddr>,
    /// Simulated robots started in-process, sim-1..sim-N; 0 for a real fleet [default: 2].
    #[arg(long)]
    sim_robots: Option<usize>,
    /// Directory for session logs [default: ./msmr-data].
    #[arg(long)]
    data_dir: Option<PathBuf>,
    #[command(flatten)]
    zenoh: bus::ZenohFlags,
    /// Log lines on standard error: text or json (one object per line); filtered by RUST_LOG
    /// [default: info].
    #[arg(long, default_value = "text", global = true)]
    log_format: proto::logging::LogFormat,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Read session logs (MCAP files) offline: info, summary, export, report.
    #[command(subcommand)]
    Log(server::logtool::LogCommand),
}

fn config_from(args: Args) -> Result<ServerConfig, server::config::ConfigError> {
    let mut config = match &args.config {
        Some(path) => ServerConfig::load(path)?,
        None => ServerConfig::default(),
    };
    config.add_env_tokens(|name| std::env::var(name).ok());
    if let Some(bind) = args.bind {
        config.bind = bind;
    }
    if let Some(n) = args.sim_robots {
        config.sim_robots = n;
    }
    if let Some(dir) = args.data_dir {
        config.data_dir = dir;
    }
    args.zenoh.apply(&mut config.zenoh);
    Ok(config)
}

#[tokio::main]
async fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = proto::logging::init(args.log_format) {
        eprintln!("msmr-server: {e}");
        return ExitCode::FAILURE;
    }
    if let Some(Command::Log(log)) = &args.command {
        return match server::logtool::run(log, &mut std::io::stdout().lock()) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("msmr-server log: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let config = match config_from(args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("msmr-server: {e}");
            return ExitCode::FAILURE;
        }
    };
    ensure_file_limit(&config.http);
    for warning in config.warnings().into_iter().chain(config.zenoh.warnings()) {
        eprintln!("msmr-server: warning: {warning}");
    }
    let shutdown = CancellationToken::new();
    let signal = shutdown.clone();
    tokio::spawn(async move {
        bus::shutdown::signal("msmr-server").await;
        signal.cancel();
    });
    match server::run(config, shutdown).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("msmr-server: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Open files the server may need beside its connection caps: Zenoh's sockets, the session
/// files, the data directory, the page's assets.
const FILE_HEADROOM: u64 = 256;

/// Raises the soft limit on open files (up to the hard limit) to what the connection caps need:
/// below it, `accept` fails under a connection flood before the e-stop reserve is reached, and
/// a common soft limit (1024) is below the defaults. Says so when the hard limit is lower.
fn ensure_file_limit(http: &server::config::HttpSettings) {
    let caps = http.max_connections + http.reserve_connections + http.max_websockets;
    let needed = u64::try_from(caps)
        .unwrap_or(u64::MAX)
        .saturating_add(FILE_HEADROOM);
    match rlimit::increase_nofile_limit(needed) {
        Ok(allowed) if allowed >= needed => {}
        Ok(allowed) => eprintln!(
            "msmr-server: warning: at most {allowed} open files (the hard limit), and the \
             connection caps need {needed}: under a connection flood the e-stop reserve may not \
             be reached. Raise the hard limit (`ulimit -Hn`) or lower http.max_connections"
        ),
        Err(e) => eprintln!("msmr-server: warning: cannot raise the open-files limit: {e}"),
    }
}
