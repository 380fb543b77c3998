//! A real fleet's Zenoh, as `docs/security.md` deploys it: a `robot-agent` listening on mutual
//! TLS with Zenoh's access control (`docs/examples/zenoh-robot.json5`), `msmr-server`
//! connecting with the certificate named `msmr-server` (`docs/examples/zenoh-server.json5`),
//! certificates generated here from one CA. The server commands and e-stops the robot; an
//! intruder with a certificate of the same CA but another name sees the robot's state, yet its
//! `estop` release and its commands are refused by the robot; a client without a certificate
//! gets nothing at all.

use anyhow::{Context, Result, anyhow, ensure};
use msmr_tests::{ChildGuard, binary, free_port, workspace_root};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{Value, json};
use std::path::Path;
use std::time::{Duration, Instant};

const OPERATOR: &str = "tls-operator-token";
const VIEWER: &str = "tls-viewer-token";
const PATIENCE: Duration = Duration::from_secs(30);
/// How long the robot is watched for a refused command having taken effect.
const WATCH: Duration = Duration::from_millis(1500);

/// A CA and certificates it signs, written as PEM files into a folder.
struct Pki<'a> {
    dir: &'a Path,
    issuer: Issuer<'static, KeyPair>,
}

impl<'a> Pki<'a> {
    fn new(dir: &'a Path) -> Result<Self> {
        let mut params = CertificateParams::new(Vec::<String>::new())?;
        params
            .distinguished_name
            .push(DnType::CommonName, "MSMR test fleet CA");
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        let key = KeyPair::generate()?;
        let cert = params.self_signed(&key)?;
        std::fs::write(dir.join("ca.pem"), cert.pem())?;
        Ok(Self {
            dir,
            issuer: Issuer::new(params, key),
        })
    }

    /// `{name}.pem` and `{name}-key.pem`, for `common_name`, valid for loopback.
    fn issue(&self, name: &str, common_name: &str) -> Result<()> {
        let mut params =
            CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()])?;
        params
            .distinguished_name
            .push(DnType::CommonName, common_name);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &self.issuer)?;
        std::fs::write(self.dir.join(format!("{name}.pem")), cert.pem())?;
        std::fs::write(
            self.dir.join(format!("{name}-key.pem")),
            key.serialize_pem(),
        )?;
        Ok(())
    }
}

/// A documented example configuration with its certificate folder and endpoints replaced.
fn example(name: &str, tls_dir: &Path, replace: &[(&str, &str)]) -> Result<String> {
    let path = workspace_root().join("docs/examples").join(name);
    let mut text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    text = text.replace("/etc/msmr/tls", &tls_dir.display().to_string());
    for (from, to) in replace {
        ensure!(text.contains(from), "{name} has no `{from}`");
        text = text.replace(from, to);
    }
    Ok(text)
}

/// A Zenoh client of the robot's endpoint with `cert` (none: no client certificate).
fn client_config(tls: &Path, endpoint: &str, cert: Option<&str>) -> Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: Value| {
        config
            .insert_json5(key, &value.to_string())
            .map_err(|e| anyhow!("zenoh config {key}: {e}"))
    };
    set(&mut config, "mode", json!("client"))?;
    set(&mut config, "connect/endpoints", json!([endpoint]))?;
    set(&mut config, "scouting/multicast/enabled", json!(false))?;
    let mut link = json!({
        "root_ca_certificate": tls.join("ca.pem"),
        "enable_mtls": cert.is_some(),
    });
    if let Some(name) = cert {
        link["connect_certificate"] = json!(tls.join(format!("{name}.pem")));
        link["connect_private_key"] = json!(tls.join(format!("{name}-key.pem")));
    }
    set(&mut config, "transport/link/tls", link)?;
    Ok(config)
}

struct Http {
    base: String,
    client: reqwest::Client,
}

impl Http {
    async fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Value>,
    ) -> Result<(u16, Value)> {
        let mut request = self
            .client
            .request(method, format!("{}{path}", self.base))
            .bearer_auth(OPERATOR);
        if let Some(body) = body {
            request = request.json(&body);
        }
        let response = request.send().await?;
        let status = response.status().as_u16();
        Ok((status, response.json().await.unwrap_or(Value::Null)))
    }

    async fn state_until(&self, what: &str, done: impl Fn(&Value) -> bool) -> Result<Value> {
        let until = Instant::now() + PATIENCE;
        loop {
            let response = self
                .client
                .get(format!("{}/api/robots/crawler-1/state", self.base))
                .bearer_auth(VIEWER)
                .send()
                .await;
            if let Ok(r) = response
                && r.status().as_u16() == 200
            {
                let state: Value = r.json().await?;
                if done(&state) {
                    return Ok(state);
                }
            }
            ensure!(Instant::now() < until, "timed out waiting for {what}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn robots_take_commands_over_mutual_tls_from_the_server_only() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let tls = dir.path();
    let pki = Pki::new(tls)?;
    pki.issue("robot", "crawler-1")?;
    pki.issue("server", "msmr-server")?;
    pki.issue("intruder", "intruder")?;

    let endpoint = format!("tls/127.0.0.1:{}", free_port()?);
    let robot_config = tls.join("robot.json5");
    std::fs::write(
        &robot_config,
        example("zenoh-robot.json5", tls, &[("tls/0.0.0.0:7447", &endpoint)])?,
    )?;
    let _robot = ChildGuard::spawn(
        &binary("robot-agent")?,
        &[
            "run",
            "--id",
            "crawler-1",
            "--sim",
            "kinematic",
            "--zenoh-config",
            &robot_config.display().to_string(),
        ],
    )?;
    let server_config = tls.join("server.json5");
    std::fs::write(
        &server_config,
        example(
            "zenoh-server.json5",
            tls,
            &[("tls/crawler-1.fleet.example:7447", &endpoint)],
        )?,
    )?;
    let port = free_port()?;
    let data = tls.join("data");
    let _server = ChildGuard(
        std::process::Command::new(binary("msmr-server")?)
            .args(["--bind", &format!("127.0.0.1:{port}"), "--sim-robots", "0"])
            .arg("--data-dir")
            .arg(&data)
            .arg("--zenoh-config")
            .arg(&server_config)
            .env("MSMR_OPERATOR_TOKEN", OPERATOR)
            .env("MSMR_VIEWER_TOKEN", VIEWER)
            .stdin(std::process::Stdio::null())
            .spawn()?,
    );
    let http = Http {
        base: format!("http://127.0.0.1:{port}"),
        client: reqwest::Client::new(),
    };

    // The server reaches the robot over TLS and commands it.
    http.state_until("the robot seen through TLS", |s| s["mode"].is_string())
        .await?;
    let until = Instant::now() + PATIENCE;
    loop {
        let (status, answer) = http
            .call(
                reqwest::Method::POST,
                "/api/robots/crawler-1/cmd",
                Some(json!({"v": 0.05, "omega": 0.0, "seq": 7})),
            )
            .await?;
        if status == 200 {
            break;
        }
        ensure!(
            Instant::now() < until,
            "commands refused: {status} {answer}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    http.state_until("the server's command applied", |s| {
        s["last_cmd"]["seq"] == 7 && s["mode"] == "api"
    })
    .await?;
    let (status, _) = http
        .call(reqwest::Method::POST, "/api/robots/crawler-1/estop", None)
        .await?;
    ensure!(status == 200);
    http.state_until("e-stopped by the server", |s| s["mode"] == "estop")
        .await?;

    // An intruder with a certificate of the fleet's CA: it may watch...
    let intruder = zenoh::open(client_config(tls, &endpoint, Some("intruder"))?)
        .await
        .map_err(|e| anyhow!("intruder session: {e}"))?;
    let states = intruder
        .declare_subscriber("msmr/robot/crawler-1/state")
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let events = intruder
        .declare_subscriber("msmr/robot/crawler-1/event")
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let seen = tokio::time::timeout(PATIENCE, states.recv_async())
        .await
        .context("the intruder never saw a state")?
        .map_err(|e| anyhow!("{e}"))?;
    let seen: Value = serde_json::from_slice(&seen.payload().to_bytes())?;
    ensure!(seen["robot"] == "crawler-1", "{seen}");
    // ...but not release the e-stop or drive.
    // (Puts that wait out congestion: each one surely leaves this session.)
    let put_from = |session: &zenoh::Session, key: &'static str, body: Value| {
        let session = session.clone();
        async move {
            session
                .put(key, body.to_string())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(|e| anyhow!("{e}"))
        }
    };
    let put = |key: &'static str, body: Value| put_from(&intruder, key, body);
    put(
        "msmr/robot/crawler-1/estop",
        json!({"engage": false, "source": "intruder"}),
    )
    .await?;
    put(
        "msmr/robot/crawler-1/cmd",
        json!({"v": 0.1, "omega": 0.0, "seq": 4242}),
    )
    .await?;
    let watch_until = Instant::now() + WATCH;
    while Instant::now() < watch_until {
        if let Ok(Ok(event)) =
            tokio::time::timeout(Duration::from_millis(50), events.recv_async()).await
        {
            let event: Value = serde_json::from_slice(&event.payload().to_bytes())?;
            ensure!(
                !event["detail"]
                    .as_str()
                    .is_some_and(|d| d.contains("intruder")),
                "the robot took the intruder's e-stop release: {event}"
            );
        }
        let state = http.state_until("a state", |_| true).await?;
        ensure!(
            state["mode"] == "estop" && state["last_cmd"]["seq"] != 4242,
            "the intruder's put took effect: {state}"
        );
    }
    // Released through the server, the robot would take a command: the intruder's is still
    // refused, and the same put from the server's identity drives (the refusal is the access
    // control's, not the e-stop's or the network's).
    let (status, _) = http
        .call(
            reqwest::Method::POST,
            "/api/robots/crawler-1/estop/release",
            None,
        )
        .await?;
    ensure!(status == 200);
    http.state_until("released", |s| s["mode"] == "idle")
        .await?;
    put(
        "msmr/robot/crawler-1/cmd",
        json!({"v": 0.1, "omega": 0.0, "seq": 4244}),
    )
    .await?;
    let watch_until = Instant::now() + WATCH;
    while Instant::now() < watch_until {
        let state = http.state_until("a state", |_| true).await?;
        ensure!(
            state["last_cmd"]["seq"] != 4244 && state["mode"] != "api",
            "the intruder's command drove the robot: {state}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let allowed = zenoh::open(client_config(tls, &endpoint, Some("server"))?)
        .await
        .map_err(|e| anyhow!("a session with the server's certificate: {e}"))?;
    put_from(
        &allowed,
        "msmr/robot/crawler-1/cmd",
        json!({"v": 0.1, "omega": 0.0, "seq": 4245}),
    )
    .await?;
    http.state_until("the same put from the server's identity applied", |s| {
        s["last_cmd"]["seq"] == 4245
    })
    .await?;

    // Nor speak for another robot: a state it puts as `crawler-9` (through the robot it is
    // a client of) never reaches the server's fleet.
    let forged = {
        let mut state = seen.clone();
        state["robot"] = json!("crawler-9");
        state
    };
    for _ in 0..10 {
        put("msmr/robot/crawler-9/state", forged.clone()).await?;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Ten states of the real robot later, the fleet still has no crawler-9.
    let later = http.state_until("a state", |_| true).await?;
    let seq = later["seq"].as_u64().context("seq")?;
    http.state_until("ten states on", |s| {
        s["seq"].as_u64().is_some_and(|n| n >= seq + 10)
    })
    .await?;
    let (_, robots) = http.call(reqwest::Method::GET, "/api/robots", None).await?;
    ensure!(
        robots
            .as_array()
            .is_some_and(|l| l.iter().all(|r| r["id"] != "crawler-9")),
        "a robot's client spoke for another robot: {robots}"
    );

    // Without a certificate there is no link at all.
    let stranger = zenoh::open(client_config(tls, &endpoint, None)?).await;
    if let Ok(stranger) = stranger {
        let subscriber = stranger
            .declare_subscriber("msmr/robot/crawler-1/state")
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let got = tokio::time::timeout(WATCH, subscriber.recv_async()).await;
        ensure!(got.is_err(), "a client without a certificate got a state");
    }
    Ok(())
}

/// A valid state of `robot`, standing.
fn standing(robot: &str, seq: u64) -> Result<Vec<u8>> {
    use proto::{CmdInForce, JointState, Message as _, ModuleState, RobotId, RobotState};
    let state = RobotState {
        robot: RobotId::new(robot)?,
        seq,
        stamp_ns: proto::clock::now_ns(),
        mode: proto::Mode::Idle,
        modules: vec![ModuleState::default(), ModuleState::default()],
        joints: vec![JointState::default()],
        cmd: CmdInForce { v: 0.0, omega: 0.0 },
        last_cmd: None,
        estop_input: false,
    };
    Ok(state.to_json()?)
}

/// A robot's computer taken over (its certificate and key in an attacker's hands) puts states
/// as another robot on its link to the server: the server's access control (the example
/// configuration) takes from it only what it says of itself.
#[tokio::test(flavor = "multi_thread")]
async fn a_robot_speaks_to_the_server_only_for_itself() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let tls = dir.path();
    let pki = Pki::new(tls)?;
    pki.issue("robot", "crawler-1")?;
    pki.issue("server", "msmr-server")?;
    let endpoint = format!("tls/127.0.0.1:{}", free_port()?);
    // The taken-over robot: its own Zenoh configuration, code of the attacker's.
    let taken = zenoh::open(
        zenoh::Config::from_json5(&example(
            "zenoh-robot.json5",
            tls,
            &[("tls/0.0.0.0:7447", &endpoint)],
        )?)
        .map_err(|e| anyhow!("{e}"))?,
    )
    .await
    .map_err(|e| anyhow!("the robot's session: {e}"))?;
    let server_config = tls.join("server.json5");
    std::fs::write(
        &server_config,
        example(
            "zenoh-server.json5",
            tls,
            &[("tls/crawler-1.fleet.example:7447", &endpoint)],
        )?,
    )?;
    let port = free_port()?;
    let _server = ChildGuard(
        std::process::Command::new(binary("msmr-server")?)
            .args(["--bind", &format!("127.0.0.1:{port}"), "--sim-robots", "0"])
            .arg("--data-dir")
            .arg(tls.join("data"))
            .arg("--zenoh-config")
            .arg(&server_config)
            .env("MSMR_OPERATOR_TOKEN", OPERATOR)
            .env("MSMR_VIEWER_TOKEN", VIEWER)
            .stdin(std::process::Stdio::null())
            .spawn()?,
    );
    let http = Http {
        base: format!("http://127.0.0.1:{port}"),
        client: reqwest::Client::new(),
    };
    let listed = |robots: &Value, id: &str| {
        robots
            .as_array()
            .is_some_and(|l| l.iter().any(|r| r["id"] == id))
    };
    // What it says of itself reaches the server (the link and the rules work)...
    let until = Instant::now() + PATIENCE;
    let mut seq = 0;
    loop {
        seq += 1;
        for robot in ["crawler-1", "crawler-9"] {
            taken
                .put(format!("msmr/robot/{robot}/state"), standing(robot, seq)?)
                .await
                .map_err(|e| anyhow!("{e}"))?;
        }
        // (Refused until the server listens.)
        let (status, robots) = http
            .call(reqwest::Method::GET, "/api/robots", None)
            .await
            .unwrap_or((0, Value::Null));
        if status == 200 && listed(&robots, "crawler-1") {
            // ...what it says as another robot does not, then or ever.
            ensure!(
                !listed(&robots, "crawler-9"),
                "a robot spoke for another: {robots}"
            );
            break;
        }
        ensure!(
            Instant::now() < until,
            "the robot's own states never reached the server: {status} {robots}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    for _ in 0..20 {
        seq += 1;
        taken
            .put("msmr/robot/crawler-9/state", standing("crawler-9", seq)?)
            .await
            .map_err(|e| anyhow!("{e}"))?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (_, robots) = http.call(reqwest::Method::GET, "/api/robots", None).await?;
    ensure!(
        !listed(&robots, "crawler-9"),
        "a robot spoke for another: {robots}"
    );
    Ok(())
}
