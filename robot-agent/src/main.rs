//! `robot-agent`: the MSMR robot agent binary. Thin: parses flags, loads config, calls the
//! library.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use robot_agent::control::controller::Strategy;
use robot_agent::control::desired::DesiredModel;
use robot_agent::control::follower::{AntiWindup, Law};
use robot_agent::params::{Gains, Params};
use robot_agent::plant::PlantKind;
use robot_agent::sim::Scenario;
use robot_agent::sim_output::{self, Outputs};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "robot-agent",
    version,
    about = "MSMR robot agent and headless simulator"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Log lines on standard error: text or json (one object per line); filtered by RUST_LOG
    /// [default: info].
    #[arg(long, default_value = "text", global = true)]
    log_format: proto::logging::LogFormat,
}

#[derive(Subcommand)]
enum Command {
    /// Run the agent: the control loop on a simulated plant (default) or the hardware, served
    /// over Zenoh until Ctrl-C or SIGTERM (the wheels are commanded to zero before exiting).
    Run(RunArgs),
    /// Run a scenario headless: straight, then a left circle; writes metrics.json, track.csv,
    /// path.svg and run.mcap into --out.
    Sim(SimArgs),
    /// Run many scenarios on every core (a grid, or a random draw; from flags or --spec) and
    /// write sweep.csv with every metric and heatmap.svg; --optimize searches the gains.
    Sweep(Box<SweepArgs>),
    /// Emulate the motor controller on a pseudo-terminal: prints `pty <device>` on stdout, then
    /// serves the serial protocol with a simulated plant in real time until Ctrl-C or SIGTERM.
    EmulateMcu(EmulateArgs),
}

#[derive(clap::Args)]
struct SweepArgs {
    /// The sweep (TOML: speeds, radii, plants, laws, kp, ki, kd, modules, random, seed,
    /// straight_m, duration_s, desired, anti_windup, shaping); flags override it.
    #[arg(long)]
    spec: Option<PathBuf>,
    /// Speeds of the front, m/s, comma-separated.
    #[arg(long, value_delimiter = ',')]
    speeds: Option<Vec<f64>>,
    /// Radii of the circle, m.
    #[arg(long, value_delimiter = ',')]
    radii: Option<Vec<f64>>,
    /// Plants: kinematic, trailer, dynamic.
    #[arg(long, value_delimiter = ',')]
    plants: Option<Vec<PlantKind>>,
    /// Follower laws: paper, feedforward, path.
    #[arg(long, value_delimiter = ',')]
    laws: Option<Vec<Law>>,
    /// Proportional gains.
    #[arg(long, value_delimiter = ',')]
    kp: Option<Vec<f64>>,
    /// Integral gains.
    #[arg(long, value_delimiter = ',')]
    ki: Option<Vec<f64>>,
    /// Derivative gains.
    #[arg(long, value_delimiter = ',')]
    kd: Option<Vec<f64>>,
    /// Module counts.
    #[arg(long, value_delimiter = ',')]
    modules: Option<Vec<usize>>,
    /// Draw this many scenarios at random from the lists' ranges instead of the full grid.
    #[arg(long)]
    random: Option<usize>,
    /// Seed of the random draw.
    #[arg(long)]
    seed: Option<u64>,
    /// Simulated seconds of each run [default: turn entry plus 1.5 laps].
    #[arg(long)]
    duration: Option<f64>,
    /// Command shaping: on, or off for the paper's step.
    #[arg(long, value_parser = ["on", "off"])]
    shaping: Option<String>,
    /// The PIDs' anti-windup: hold or tracking [default: each law's].
    #[arg(long)]
    anti_windup: Option<AntiWindup>,
    /// Robot parameters (TOML); the sweep's lists replace its gains and module count.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The metric of heatmap.svg (a metrics.json name, or `objective`).
    #[arg(long, default_value = "rear_xtrack_max_m")]
    heatmap: String,
    /// The heat map's horizontal parameter: speed_m_s, radius_m, modules, kp, ki or kd.
    #[arg(long, default_value = "speed_m_s")]
    heatmap_x: String,
    /// Its vertical parameter.
    #[arg(long, default_value = "radius_m")]
    heatmap_y: String,
    /// Search the gains that minimise the objective over the sweep's scenarios (the rear's
    /// largest cross-track error, plus how far the front was pushed off its circle, 0.1 m per
    /// rad of joint overshoot and 1 m if it never settles, on the worst scenario), starting
    /// from the first gains of the lists.
    #[arg(long)]
    optimize: bool,
    /// Most simplex steps of the search.
    #[arg(long, default_value_t = 60)]
    iterations: u64,
    /// Largest gain the search tries (the model has no sensor noise, so on it high gains
    /// always look better) [default: 10, at most 1000].
    #[arg(long, default_value_t = robot_agent::sweep::optimize::GAIN_MAX)]
    gain_max: f64,
    /// Worker threads [default: one per core].
    #[arg(long)]
    threads: Option<usize>,
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/sweep")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct EmulateArgs {
    /// Plant model behind the emulated MCU: kinematic, trailer or dynamic.
    #[arg(long, default_value = "kinematic")]
    plant: PlantKind,
    /// Number of modules in the chain [default: 2, or the config file's].
    #[arg(long)]
    modules: Option<usize>,
    /// Also make a symbolic link to the pseudo-terminal's device at this path.
    #[arg(long)]
    link: Option<PathBuf>,
    /// Telemetry frames per second.
    #[arg(long, default_value_t = robot_agent::driver::emulator::DEFAULT_TELEMETRY_HZ)]
    telemetry_hz: f64,
    /// Robot parameters (TOML); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct SimArgs {
    /// Forward speed of the front module, m/s.
    #[arg(long, default_value_t = 0.08, allow_negative_numbers = true)]
    speed: f64,
    /// Radius of the front module's circle after the straight run, m.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    radius: f64,
    /// Length of the straight run before the turn, m.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    straight: f64,
    /// Simulated seconds [default: turn entry plus 1.5 laps].
    #[arg(long, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Controller gains KP,KI,KD [default: 1,2,0.5, or the config file's].
    #[arg(long, value_parser = parse_gains, allow_negative_numbers = true)]
    gains: Option<Gains>,
    /// Plant model: kinematic, trailer or dynamic.
    #[arg(long, default_value = "dynamic")]
    plant: PlantKind,
    /// Desired joint angle: paper (Eq. 10) or exact (off-axle geometry).
    #[arg(long, default_value = "paper")]
    desired: DesiredModel,
    /// Follower law: paper (Eq. 11-15), feedforward, or path.
    #[arg(long, default_value = "paper")]
    law: Law,
    /// The PIDs' anti-windup: hold (the paper's: bounded, held while saturated) or tracking
    /// (also back-calculation from the IMU) [default: hold for the paper's law, tracking for
    /// the others].
    #[arg(long)]
    anti_windup: Option<AntiWindup>,
    /// Command shaping (limits and turn-rate rate limit): on, or off for the paper's step.
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    shaping: String,
    /// Number of modules in the chain [default: 2, or the config file's].
    #[arg(long)]
    modules: Option<usize>,
    /// Control loop rate, Hz [default: 100, or the config file's].
    #[arg(long)]
    control_hz: Option<f64>,
    /// Robot parameters (TOML); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Files to write, comma-separated: metrics, track, svg, mcap.
    #[arg(long, value_delimiter = ',', default_value = "metrics,track,svg,mcap")]
    outputs: Vec<robot_agent::sim_output::Output>,
    /// Rows a second in track.csv [default: the control rate, every tick].
    #[arg(long)]
    track_hz: Option<f64>,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Robot id ([a-z0-9_-], 1-64 chars) [default: crawler-1, or the config file's].
    #[arg(long)]
    id: Option<String>,
    /// Drive a simulated plant: kinematic, trailer or dynamic (the default backend).
    #[arg(long, num_args = 0..=1, default_missing_value = "dynamic", conflicts_with = "serial")]
    sim: Option<PlantKind>,
    /// Drive the hardware through the motor controller on this serial device.
    #[arg(long)]
    serial: Option<PathBuf>,
    /// Agent configuration (TOML); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    zenoh: bus::ZenohFlags,
    /// Key-expression prefix [default: msmr].
    #[arg(long)]
    prefix: Option<String>,
    /// Control loop rate, Hz [default: 100].
    #[arg(long)]
    control_hz: Option<f64>,
    /// State publication rate, Hz [default: 50].
    #[arg(long)]
    state_hz: Option<f64>,
    /// Follower law: paper, feedforward or path.
    #[arg(long)]
    law: Option<Law>,
    /// The PIDs' anti-windup: hold or tracking [default: the law's].
    #[arg(long)]
    anti_windup: Option<AntiWindup>,
}

fn parse_gains(text: &str) -> Result<Gains, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [kp, ki, kd] = parts.as_slice() else {
        return Err(format!("expected KP,KI,KD (three numbers), got `{text}`"));
    };
    let num = |s: &str| {
        s.parse::<f64>()
            .map_err(|e| format!("`{s}` is not a number: {e}"))
    };
    let gains = Gains {
        kp: num(kp)?,
        ki: num(ki)?,
        kd: num(kd)?,
    };
    gains.validate().map_err(|e| e.to_string())?;
    Ok(gains)
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    if let Err(e) = proto::logging::init(cli.log_format) {
        eprintln!("error: {e}");
        return std::process::ExitCode::from(2);
    }
    let result = match cli.command {
        Command::Sim(args) => run_sim(args),
        Command::Sweep(args) => run_sweep(*args),
        Command::Run(args) => run_agent(args),
        Command::EmulateMcu(args) => run_emulator(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run_sim(args: SimArgs) -> Result<()> {
    let mut params = match &args.config {
        Some(path) => Params::load(path)?,
        None => Params::default(),
    };
    if let Some(g) = args.gains {
        params.gains = g;
    }
    if let Some(m) = args.modules {
        params.modules = m;
    }
    if let Some(hz) = args.control_hz {
        params.control_hz = hz;
    }
    let scenario = Scenario {
        speed_m_s: args.speed,
        radius_m: args.radius,
        straight_m: args.straight,
        duration_s: args.duration,
        plant: args.plant,
        strategy: Strategy {
            law: args.law,
            desired: args.desired,
            shaping: args.shaping == "on",
            anti_windup: args.anti_windup,
        },
        params,
        plant_step_s: None,
    };
    if let Err(e) = scenario.validate() {
        bail!("{e}");
    }
    let outputs = Outputs {
        track_every: match args.track_hz {
            Some(hz) => Outputs::track_every_for(hz, scenario.params.control_hz)?,
            None => 1,
        },
        files: args.outputs,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let bar = progress_bar(1000, "{spinner} simulating [{bar:40}] {percent}% {elapsed}");
    bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    let started = Instant::now();
    let mut shown = false;
    let progress = |fraction: f64| {
        if !shown && started.elapsed() > Duration::from_secs(1) {
            bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            shown = true;
        }
        bar.set_position((fraction * 1000.0) as u64);
    };
    let run = sim_output::run(
        &scenario,
        &outputs,
        &args.out,
        proto::clock::now_ns(),
        progress,
    )?;
    bar.finish_and_clear();
    let out = &args.out;
    let m = &run.metrics;
    println!(
        "{} s simulated in {:.2} s: rear cross-track max {:.4} m, final {:+.4} m, settle {}, joint max {:.3} rad; wrote {}",
        m.sim_seconds,
        m.wall_seconds,
        m.rear_xtrack_max_m,
        m.rear_xtrack_final_m,
        m.settle_time_s
            .map_or("never".into(), |s| format!("{s:.1} s")),
        m.joint_max_rad,
        out.display()
    );
    Ok(())
}

/// A progress bar of `len` steps drawn with `template` (on standard error).
fn progress_bar(len: u64, template: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

fn run_sweep(args: SweepArgs) -> Result<()> {
    use robot_agent::sweep::{self, SweepSpec, optimize};
    let mut spec = match &args.spec {
        Some(path) => SweepSpec::load(path)?,
        None => SweepSpec::default(),
    };
    let base = match &args.config {
        Some(path) => Params::load(path)?,
        None => Params::default(),
    };
    if args.config.is_some() && args.spec.is_none() {
        // The robot file's gains and module count are the lists' defaults.
        spec.kp = vec![base.gains.kp];
        spec.ki = vec![base.gains.ki];
        spec.kd = vec![base.gains.kd];
        spec.modules = vec![base.modules];
    }
    macro_rules! set {
        ($($field:ident),*) => { $(if let Some(v) = args.$field { spec.$field = v; })* };
    }
    set!(
        speeds, radii, plants, laws, kp, ki, kd, modules, random, seed
    );
    if let Some(d) = args.duration {
        spec.duration_s = Some(d);
    }
    if let Some(s) = &args.shaping {
        spec.shaping = s == "on";
    }
    if args.anti_windup.is_some() {
        spec.anti_windup = args.anti_windup;
    }
    let scenarios = spec.scenarios(&base)?;
    if !(args.gain_max > 0.0 && args.gain_max <= proto::Gains::MAX) {
        bail!(
            "--gain-max must be above 0 and at most {}, got {}",
            proto::Gains::MAX,
            args.gain_max
        );
    }
    let threads = args.threads.unwrap_or(0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the worker threads")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let bar = progress_bar(
        scenarios.len() as u64,
        "{spinner} sweeping [{bar:40}] {pos}/{len} {elapsed} (eta {eta})",
    );
    let started = Instant::now();
    let runs = pool.install(|| sweep::run_all(&scenarios, || bar.inc(1)));
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    sweep::write_csv(&args.out.join("sweep.csv"), &runs)?;
    let map = sweep::heatmap(&runs, &args.heatmap, &args.heatmap_x, &args.heatmap_y)
        .map_err(anyhow::Error::msg)?;
    let map_path = args.out.join("heatmap.svg");
    svg::save(&map_path, &map.to_svg())
        .with_context(|| format!("cannot write {}", map_path.display()))?;
    let refused = runs.iter().filter(|r| r.outcome.is_err()).count();
    println!(
        "{} scenarios in {wall:.2} s ({:.1} per second on {} threads){}; wrote {}",
        runs.len(),
        runs.len() as f64 / wall.max(1e-9),
        pool.current_num_threads(),
        if refused > 0 {
            format!(", {refused} refused (see the error column)")
        } else {
            String::new()
        },
        args.out.display()
    );
    if args.optimize {
        let start = scenarios.first().map_or(base.gains, |s| s.params.gains);
        let bar = progress_bar(
            args.iterations,
            "{spinner} searching gains [{bar:40}] {pos}/{len} {msg} {elapsed}",
        );
        let shown = bar.clone();
        let progress: optimize::Progress = std::sync::Arc::new(move |step, best| {
            shown.set_position(step);
            shown.set_message(format!("best {best:.5} m"));
        });
        let objective = optimize::Objective::default();
        let found = pool.install(|| {
            optimize::optimize(
                &scenarios,
                start,
                objective,
                (args.iterations, args.gain_max),
                progress,
            )
        })?;
        bar.finish_and_clear();
        let worst = |runs: &[sweep::SweepRun], name: &str| {
            runs.iter()
                .filter_map(|r| r.outcome.as_ref().ok())
                .filter_map(|m| sweep::metric(m, name))
                .fold(f64::NAN, f64::max)
        };
        let worst_abs = |runs: &[sweep::SweepRun], name: &str| {
            runs.iter()
                .filter_map(|r| r.outcome.as_ref().ok())
                .filter_map(|m| sweep::metric(m, name))
                .fold(f64::NAN, |w, v| w.max(v.abs()))
        };
        println!(
            "{:<10} {:>8} {:>10} {:>8} {:>12} {:>14} {:>14} {:>14}",
            "gains",
            "kp",
            "ki",
            "kd",
            "objective m",
            "xtrack max m",
            "front off m",
            "joint max rad"
        );
        for (name, g, cost, runs) in [
            ("start", found.start, found.start_cost, &found.start_runs),
            ("optimum", found.gains, found.cost, &found.runs),
        ] {
            println!(
                "{name:<10} {:>8.4} {:>10.4} {:>8.4} {cost:>12.5} {:>14.5} {:>14.5} {:>14.4}",
                g.kp,
                g.ki,
                g.kd,
                worst(runs, "rear_xtrack_max_m"),
                worst_abs(runs, "front_radius_error_m"),
                worst(runs, "joint_max_rad")
            );
        }
        println!(
            "{} evaluations of {} scenarios each; try: --gains {},{},{}",
            found.evaluations,
            scenarios.len(),
            found.gains.kp,
            found.gains.ki,
            found.gains.kd
        );
        let path = args.out.join("optimum.json");
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "objective": {
                "front_off_m_per_m": objective.front_off_m_per_m,
                "overshoot_m_per_rad": objective.overshoot_m_per_rad,
                "no_settle_m": objective.no_settle_m,
            },
            "start": {"kp": found.start.kp, "ki": found.start.ki, "kd": found.start.kd, "cost": found.start_cost},
            "optimum": {"kp": found.gains.kp, "ki": found.gains.ki, "kd": found.gains.kd, "cost": found.cost},
            "evaluations": found.evaluations,
        }))?;
        std::fs::write(&path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

fn run_agent(args: RunArgs) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => robot_agent::config::AgentConfig::load(path)?,
        None => robot_agent::config::AgentConfig::default(),
    };
    if let Some(id) = args.id {
        config.robot_id = id;
    }
    if let Some(prefix) = args.prefix {
        config.prefix = prefix;
    }
    if let Some(hz) = args.control_hz {
        config.robot.control_hz = hz;
    }
    if let Some(hz) = args.state_hz {
        config.state_hz = hz;
    }
    if let Some(law) = args.law {
        config.law = law;
    }
    if let Some(anti_windup) = args.anti_windup {
        config.anti_windup = Some(anti_windup);
    }
    args.zenoh.apply(&mut config.zenoh);
    for warning in config.zenoh.warnings() {
        eprintln!("robot-agent: warning: {warning}");
    }
    config.validate()?;
    let (drive, backend): (Box<dyn robot_agent::plant::Drive>, String) = match args.serial {
        Some(port) => {
            use robot_agent::driver::serial::{SerialConfig, SerialDrive};
            let drive = SerialDrive::open(&port, &config.robot, SerialConfig::default())
                .with_context(|| format!("--serial {}", port.display()))?;
            let hello = drive.hello();
            let backend = format!(
                "serial {}, MCU protocol v{} with {} modules",
                port.display(),
                hello.protocol_version,
                hello.modules
            );
            (Box::new(drive), backend)
        }
        None => {
            let plant = args.sim.unwrap_or(PlantKind::Dynamic);
            let drive = robot_agent::plant::build(plant, &config.robot, 0.0);
            let drive = robot_agent::driver::live_plant::LivePlant::new(drive);
            (Box::new(drive), format!("{plant:?} plant"))
        }
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let zenoh_config = bus::zenoh_config(&config.zenoh)?;
        let zenoh_said = bus::describe(&zenoh_config);
        let session = zenoh::open(zenoh_config)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        let signal = shutdown.clone();
        tokio::spawn(async move {
            bus::shutdown::signal("robot-agent").await;
            signal.cancel();
        });
        tracing::info!(
            robot = %config.robot_id,
            zenoh_id = %session.zid(),
            "robot-agent: {} up ({backend})",
            config.robot_id
        );
        tracing::info!("robot-agent: {zenoh_said}");
        tracing::info!("robot-agent: {}", join_hint(&config.zenoh));
        let stats = robot_agent::agent::run_on(&session, &config, drive, shutdown).await?;
        tracing::info!(
            robot = %config.robot_id,
            states = stats.states,
            commands = stats.commands,
            bad_inputs = stats.bad_inputs,
            "robot-agent: {} stopped after {} states, {} commands, {} bad inputs",
            config.robot_id,
            stats.states,
            stats.commands,
            stats.bad_inputs
        );
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing zenoh: {e}"))?;
        Ok(())
    })
}

fn run_emulator(args: EmulateArgs) -> Result<()> {
    use robot_agent::driver::emulator::{Emulator, EmulatorConfig};
    use std::io::Write;
    let mut params = match &args.config {
        Some(path) => Params::load(path)?,
        None => Params::default(),
    };
    if let Some(m) = args.modules {
        params.modules = m;
    }
    params.validate()?;
    let modules = params.modules;
    let emulator = Emulator::start(EmulatorConfig {
        plant: args.plant,
        params,
        telemetry_hz: args.telemetry_hz,
        ..EmulatorConfig::default()
    })?;
    let device = emulator.device_path().to_path_buf();
    if let Some(link) = &args.link {
        // Replace a stale link from an earlier run, never anything else.
        if std::fs::symlink_metadata(link).is_ok_and(|m| m.file_type().is_symlink()) {
            std::fs::remove_file(link)
                .with_context(|| format!("removing the old link {}", link.display()))?;
        }
        std::os::unix::fs::symlink(&device, link)
            .with_context(|| format!("linking {} to {}", link.display(), device.display()))?;
    }
    let mut stdout = std::io::stdout();
    writeln!(stdout, "pty {}", device.display())
        .and_then(|()| stdout.flush())
        .context("writing the device path")?;
    tracing::info!(
        "emulate-mcu: {:?} plant, {modules} modules, telemetry {} Hz on {}",
        args.plant,
        args.telemetry_hz,
        device.display()
    );
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut check = tokio::time::interval(Duration::from_millis(100));
        tokio::select! {
            () = bus::shutdown::signal("robot-agent") => {}
            () = async {
                while emulator.is_running() {
                    check.tick().await;
                }
            } => {}
        }
    });
    let failure = emulator.stop();
    if let Some(link) = &args.link
        && std::fs::read_link(link).is_ok_and(|target| target == device)
    {
        std::fs::remove_file(link).with_context(|| format!("removing {}", link.display()))?;
    }
    match failure {
        Some(why) => bail!("the emulator stopped: {why}"),
        None => Ok(()),
    }
}

/// How a server reaches this agent, in one line for the start-up output.
fn join_hint(zenoh: &bus::ZenohSettings) -> String {
    match (zenoh.listen.first(), zenoh.connect.is_empty()) {
        (Some(endpoint), _) => format!(
            "to join a fleet, start msmr-server with --connect {endpoint} (this machine's \
             address in place of 127.0.0.1 or 0.0.0.0; docs/security.md for TLS)"
        ),
        (None, false) => "joins the fleet through the endpoints it connects to".to_owned(),
        (None, true) => "reachable by nothing: give it --listen tcp/ADDRESS:7447 (a server then \
             connects there) or --connect to a server's --listen endpoint"
            .to_owned(),
    }
}
