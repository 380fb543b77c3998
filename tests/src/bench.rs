//! What the benchmarks share: latency summaries, `msmr-server` and `robot-agent run` as real
//! processes, the raw Zenoh one-way floor, and a process's CPU time and memory from `/proc`.
//!
//! Every process runs on this machine, so stamps taken in one and compared in another share
//! the system clock.

use crate::{ChildGuard, binary, free_port, zenoh_client_config};
use anyhow::{Context, Result, anyhow, ensure};
use std::io::BufRead;
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The operator token the benchmarks' servers accept.
pub const OPERATOR: &str = "bench-operator-token";
/// The viewer token the benchmarks' servers accept.
pub const VIEWER: &str = "bench-viewer-token";
/// The admin token the benchmarks' servers accept.
pub const ADMIN: &str = "bench-admin-token";

/// How long a process may take to come up before a benchmark gives up.
pub const PATIENCE: Duration = Duration::from_secs(30);

/// Nanoseconds since the Unix epoch, now (the one shared clock).
pub use proto::clock::now_ns;

/// A count read from the environment, or `default`.
pub fn env_count(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(default)
}

/// The machine's load averages (1, 5, 15 min) from `/proc/loadavg`, as text.
pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

/// The median of `xs` (sorted in place), with the least and the greatest; NaN for none.
pub fn median_range(xs: &mut [f64]) -> (f64, f64, f64) {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let median = if n % 2 == 1 {
        xs[n / 2]
    } else {
        (xs[n / 2 - 1] + xs[n / 2]) / 2.0
    };
    (median, xs[0], xs[n - 1])
}

/// Percentiles of a set of durations in nanoseconds, shown in microseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// How many.
    pub n: usize,
    /// Median, us.
    pub p50_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// Largest, us.
    pub max_us: f64,
}

impl Summary {
    /// Summarises `ns` (nearest-rank percentiles; NaN when empty).
    pub fn of(mut ns: Vec<u64>) -> Self {
        ns.sort_unstable();
        let at = |q: f64| {
            if ns.is_empty() {
                return f64::NAN;
            }
            let i = ((ns.len() - 1) as f64 * q).round() as usize;
            ns[i] as f64 / 1e3
        };
        Self {
            n: ns.len(),
            p50_us: at(0.5),
            p99_us: at(0.99),
            max_us: at(1.0),
        }
    }

    /// One aligned line: the name, n, p50, p99, max.
    pub fn row(&self, name: &str) -> String {
        format!(
            "{name:<40} n={:<6} p50 {:>8.1} us  p99 {:>8.1} us  max {:>9.1} us",
            self.n, self.p50_us, self.p99_us, self.max_us
        )
    }
}

/// CPU time and memory of one process, from `/proc/<pid>/stat` and `/proc/<pid>/status`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcUsage {
    /// User plus system CPU time since the process started, s.
    pub cpu_s: f64,
    /// Resident set now, KiB (`VmRSS`).
    pub rss_kib: u64,
    /// Largest resident set so far, KiB (`VmHWM`).
    pub hwm_kib: u64,
}

impl ProcUsage {
    /// Reads the process's counters now.
    pub fn sample(pid: u32) -> Result<Self> {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .with_context(|| format!("/proc/{pid}/stat"))?;
        // The command name (field 2) may hold spaces; the fields after its `)` do not.
        let rest = stat
            .rsplit_once(')')
            .map(|(_, r)| r)
            .ok_or_else(|| anyhow!("malformed /proc/{pid}/stat"))?;
        let fields: Vec<&str> = rest.split_whitespace().collect();
        // After the name: state is field 3, so utime (14) and stime (15) are at 11 and 12.
        let tick = |i: usize| -> Result<u64> {
            fields
                .get(i)
                .and_then(|f| f.parse().ok())
                .ok_or_else(|| anyhow!("no field {} in /proc/{pid}/stat", i + 3))
        };
        let ticks = tick(11)? + tick(12)?;
        let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
            .with_context(|| format!("/proc/{pid}/status"))?;
        let kib = |key: &str| -> Result<u64> {
            status
                .lines()
                .find_map(|l| l.strip_prefix(key))
                .and_then(|v| v.split_whitespace().next())
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| anyhow!("no {key} in /proc/{pid}/status"))
        };
        Ok(Self {
            cpu_s: ticks as f64 / clock_ticks_per_second(),
            rss_kib: kib("VmRSS:")?,
            hwm_kib: kib("VmHWM:")?,
        })
    }
}

/// The kernel's clock ticks per second for `/proc` CPU times (`getconf CLK_TCK`; 100 if unknown).
fn clock_ticks_per_second() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

/// A `msmr-server` process (release build) with the benchmark tokens, its own data folder,
/// HTTP on a free loopback port and Zenoh listening on another.
pub struct ServerProc {
    /// The process; killed when dropped.
    pub process: ChildGuard,
    /// Its HTTP address.
    pub addr: SocketAddr,
    /// `http://addr`.
    pub base: String,
    /// Its Zenoh listen endpoint, for agents to connect to.
    pub zenoh: String,
    /// An HTTP client.
    pub http: reqwest::Client,
    _data: tempfile::TempDir,
}

impl ServerProc {
    /// Starts the server with `sim_robots` simulated robots in-process and waits until it
    /// answers HTTP.
    pub async fn spawn(sim_robots: usize) -> Result<Self> {
        let data = tempfile::tempdir()?;
        let addr: SocketAddr = format!("127.0.0.1:{}", free_port()?).parse()?;
        let zenoh = format!("tcp/127.0.0.1:{}", free_port()?);
        // `MSMR_SERVER_WRAPPER=heaptrack` (or `perf record -g --`...) runs the server under a
        // profiler, from its first allocation. The figures of `pid` are then the wrapper's, and
        // a wrapper that runs the server as its child leaves it running when the benchmark
        // ends: stop it with SIGTERM to let the profiler write its report.
        let mut command = match std::env::var("MSMR_SERVER_WRAPPER") {
            Ok(wrapper) if !wrapper.trim().is_empty() => {
                let mut words = wrapper.split_whitespace();
                let mut command = Command::new(words.next().unwrap_or_default());
                command.args(words).arg(binary("msmr-server")?);
                command
            }
            _ => Command::new(binary("msmr-server")?),
        };
        let child = command
            .args(["--bind", &addr.to_string()])
            .args(["--sim-robots", &sim_robots.to_string()])
            .arg("--data-dir")
            .arg(data.path())
            .args(["--listen", &zenoh, "--no-multicast"])
            .env("MSMR_OPERATOR_TOKEN", OPERATOR)
            .env("MSMR_VIEWER_TOKEN", VIEWER)
            .env("MSMR_ADMIN_TOKEN", ADMIN)
            .stdin(Stdio::null())
            .spawn()
            .context("msmr-server")?;
        let server = Self {
            process: ChildGuard(child),
            addr,
            base: format!("http://{addr}"),
            zenoh,
            http: reqwest::Client::new(),
            _data: data,
        };
        let until = Instant::now() + PATIENCE;
        while server.get("/api/robots", VIEWER).await.is_err() {
            ensure!(Instant::now() < until, "msmr-server did not answer HTTP");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        Ok(server)
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.process.0.id()
    }

    /// `GET path` with `token`: the status and the JSON body.
    pub async fn get(&self, path: &str, token: &str) -> Result<(u16, serde_json::Value)> {
        let response = self
            .http
            .get(format!("{}{path}", self.base))
            .bearer_auth(token)
            .send()
            .await?;
        let status = response.status().as_u16();
        Ok((status, response.json().await?))
    }

    /// `POST path` with `token` and a JSON body: the status and the JSON body.
    pub async fn post(
        &self,
        path: &str,
        token: &str,
        body: &serde_json::Value,
    ) -> Result<(u16, serde_json::Value)> {
        let response = self
            .http
            .post(format!("{}{path}", self.base))
            .bearer_auth(token)
            .json(body)
            .send()
            .await?;
        let status = response.status().as_u16();
        Ok((status, response.json().await?))
    }

    /// Waits until every robot in `ids` is online and has reported a state.
    pub async fn wait_online(&self, ids: &[String]) -> Result<()> {
        let until = Instant::now() + PATIENCE;
        loop {
            let (status, body) = self.get("/api/robots", VIEWER).await?;
            let online = |id: &String| {
                body.as_array().is_some_and(|list| {
                    list.iter()
                        .any(|r| r["id"] == *id && r["online"] == true && r["mode"].is_string())
                })
            };
            if status == 200 && ids.iter().all(online) {
                return Ok(());
            }
            ensure!(
                Instant::now() < until,
                "robots never all online: {status} {body}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// The telemetry counters of `GET /api/stats`.
    pub async fn telemetry_stats(&self) -> Result<TelemetryStats> {
        let (status, body) = self.get("/api/stats", VIEWER).await?;
        ensure!(status == 200, "GET /api/stats: {status} {body}");
        let t = &body["telemetry"];
        let n = |k: &str| {
            t[k].as_u64()
                .ok_or_else(|| anyhow!("GET /api/stats: no telemetry.{k} in {body}"))
        };
        Ok(TelemetryStats {
            viewers: n("viewers")?,
            published: n("published")?,
            delivered: n("delivered")?,
            dropped: n("dropped")?,
        })
    }

    /// The WebSocket URL of `path`, with the token in the query.
    pub fn ws_url(&self, path: &str, token: &str) -> String {
        format!("ws://{}{path}?token={token}", self.addr)
    }

    /// Stops the server with SIGTERM (it drains its sockets first).
    pub fn stop(&mut self) -> Result<std::process::ExitStatus> {
        self.process.terminate()
    }
}

/// The counters of the telemetry fan-out, from `GET /api/stats`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TelemetryStats {
    /// Viewers connected now.
    pub viewers: u64,
    /// States offered to viewers.
    pub published: u64,
    /// Frames handed to viewers' sockets.
    pub delivered: u64,
    /// Frames slow viewers lost.
    pub dropped: u64,
}

impl TelemetryStats {
    /// What happened between `earlier` and `self` (viewers: now).
    pub fn since(&self, earlier: &Self) -> Self {
        Self {
            viewers: self.viewers,
            published: self.published.saturating_sub(earlier.published),
            delivered: self.delivered.saturating_sub(earlier.delivered),
            dropped: self.dropped.saturating_sub(earlier.dropped),
        }
    }
}

/// A `robot-agent run` process simulating the kinematic plant, connected to `endpoint`
/// (a server's Zenoh listen endpoint), publishing its state at `state_hz`.
pub fn spawn_agent(id: &str, endpoint: &str, state_hz: u32) -> Result<ChildGuard> {
    let hz = state_hz.to_string();
    crate::spawn_sim_agent(id, &["--connect", endpoint, "--state-hz", &hz])
}

/// A Zenoh configuration: `mode` (`peer` or `client`), no multicast scouting, and `endpoint`
/// as the only `listen` or `connect` endpoint (`which`).
pub fn zenoh_config(mode: &str, which: &str, endpoint: &str) -> Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode".to_string(), format!("\"{mode}\"")),
        (format!("{which}/endpoints"), format!("[\"{endpoint}\"]")),
        (
            "scouting/multicast/enabled".to_string(),
            "false".to_string(),
        ),
    ] {
        config
            .insert_json5(&k, &v)
            .map_err(|e| anyhow!("zenoh {k}: {e}"))?;
    }
    Ok(config)
}

/// The raw Zenoh one-way floor: a bare publisher in this process and a bare subscriber in a
/// child process (this executable started with [`Floor::ECHO_FLAG`], which must call
/// [`floor_echo`]), connected directly over loopback. Each put carries its send time; the
/// child prints each one-way latency.
pub struct Floor {
    publisher: zenoh::pubsub::Publisher<'static>,
    _session: zenoh::Session,
    child: Child,
    lines: mpsc::Receiver<String>,
}

/// The key the floor's samples go on.
const FLOOR_KEY: &str = "bench/raw";

impl Floor {
    /// The flag that makes a benchmark executable run [`floor_echo`] with the endpoint after it.
    pub const ECHO_FLAG: &'static str = "--floor-echo";

    /// Starts the child and waits until it is subscribed.
    pub async fn start() -> Result<Self> {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
        let config = zenoh_config("peer", "listen", &endpoint)?;
        let session = zenoh::open(config).await.map_err(|e| anyhow!("{e}"))?;
        let publisher = session
            .declare_publisher(FLOOR_KEY)
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let mut child = Command::new(std::env::current_exe()?)
            .args([Self::ECHO_FLAG, &endpoint])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()?;
        let stdout = child.stdout.take().ok_or_else(|| anyhow!("no stdout"))?;
        let (tx, lines) = mpsc::channel::<String>();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let until = Instant::now() + PATIENCE;
        let ready = loop {
            match lines.try_recv() {
                Ok(line) => break line,
                Err(mpsc::TryRecvError::Empty) if Instant::now() < until => {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                Err(e) => return Err(anyhow!("the floor's subscriber did not start: {e}")),
            }
        };
        ensure!(ready == "ready", "the floor's subscriber said {ready}");
        // Its subscription has to reach this side before puts are routed to it.
        tokio::time::sleep(Duration::from_millis(500)).await;
        Ok(Self {
            publisher,
            _session: session,
            child,
            lines,
        })
    }

    /// Puts one sample stamped now.
    pub async fn put(&self) -> Result<()> {
        self.publisher
            .put(now_ns().to_string())
            .await
            .map_err(|e| anyhow!("{e}"))
    }

    /// Tells the child to stop and returns every one-way latency it measured, ns.
    pub async fn finish(mut self) -> Result<Vec<u64>> {
        self.publisher.put("0").await.map_err(|e| anyhow!("{e}"))?;
        let until = Instant::now() + PATIENCE;
        while self.child.try_wait()?.is_none() {
            ensure!(
                Instant::now() < until,
                "the floor's subscriber did not stop"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        // The reader thread ends at the child's end of file; collect everything it read.
        let mut out = Vec::new();
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            if let Ok(ns) = line.parse() {
                out.push(ns);
            }
        }
        Ok(out)
    }
}

/// The floor's subscriber (the child side of [`Floor`]): prints `ready`, then one latency (ns)
/// per line until a sample says `0`.
pub async fn floor_echo(endpoint: &str) -> Result<()> {
    let session = zenoh::open(zenoh_client_config(endpoint)?)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let sub = session
        .declare_subscriber(FLOOR_KEY)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    println!("ready");
    while let Ok(sample) = sub.recv_async().await {
        let received = now_ns();
        let bytes = sample.payload().to_bytes();
        let Some(sent) = std::str::from_utf8(&bytes)
            .ok()
            .and_then(|s| s.parse::<u64>().ok())
        else {
            continue;
        };
        if sent == 0 {
            break;
        }
        println!("{}", received.saturating_sub(sent));
    }
    Ok(())
}
