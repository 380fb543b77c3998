//! Two operators (a teleop socket each) and an autonomy client (HTTP) fighting over one
//! simulated robot, with e-stops and releases in the middle: a random sequence of 120 actions
//! against a real server, each one's outcome predicted from the rules of the interface and the
//! lease the server reports just before. Throughout: the lease rules hold (teleop over api, no
//! taking from another person or program), e-stop always wins (nothing is applied while it is
//! latched), and nothing moves after it until a release and a fresh, armed command.
//!
//! `MSMR_FIGHT_SEED` replays a sequence (the seed is printed).

mod common;

use anyhow::{Context, Result, bail, ensure};
use common::{OPERATOR, OPERATOR_2, PATIENCE, Socket, TestServer, VIEWER, send_json};
use futures_util::StreamExt;
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

const ROBOT: &str = "sim-1";
const AUTONOMY: &str = "test-autonomy-token";
const STEPS: usize = 120;

/// A small, seedable generator (xorshift64*): the sequence is reproducible from its seed.
struct Dice(u64);

impl Dice {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) % n
    }
}

/// An operator at a teleop socket.
struct Person {
    token: &'static str,
    name: &'static str,
    socket: Socket,
    /// Armed for the current e-stop epoch.
    armed: bool,
    /// When this socket last had a command applied.
    last_applied: Option<Instant>,
}

/// What the server says of the robot now: its lease holder (name, source) and the robot's
/// state as relayed.
async fn lease(server: &TestServer) -> Result<Option<(String, String)>> {
    let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
    let robot = robots
        .as_array()
        .and_then(|l| l.iter().find(|r| r["id"] == ROBOT))
        .context("the robot is listed")?;
    Ok(robot["lease"]["holder"].as_str().map(|h| {
        let source = robot["lease"]["source"].as_str().unwrap_or_default();
        (h.to_owned(), source.to_owned())
    }))
}

async fn state(server: &TestServer) -> Result<Value> {
    let (status, state) = server
        .get(&format!("/api/robots/{ROBOT}/state"), Some(VIEWER))
        .await?;
    ensure!(status == 200, "state: {status}");
    Ok(state)
}

fn applied_seq(state: &Value) -> Option<u64> {
    state["last_cmd"]["seq"].as_u64()
}

fn wheels_zero(state: &Value) -> bool {
    state["modules"].as_array().is_some_and(|ms| {
        ms.iter()
            .all(|m| m["wheel_cmd"]["right"] == 0.0 && m["wheel_cmd"]["left"] == 0.0)
    })
}

/// Sends a command with `seq` on a teleop socket and waits for its fate: applied by the robot
/// (`true`) or refused with an error frame naming `seq` (`false`).
async fn teleop_command(server: &TestServer, person: &mut Person, seq: u64) -> Result<bool> {
    send_json(
        &mut person.socket,
        &json!({"v": 0.05, "omega": 0.1, "seq": seq}),
    )
    .await?;
    let until = Instant::now() + PATIENCE;
    loop {
        ensure!(
            Instant::now() < until,
            "command {seq} of {} had no fate",
            person.name
        );
        match tokio::time::timeout(Duration::from_millis(10), person.socket.next()).await {
            Ok(Some(Ok(Message::Text(text)))) => {
                let frame: Value = serde_json::from_str(&text)?;
                if frame["type"] == "error" && frame["seq"] == seq {
                    return Ok(false);
                }
            }
            Ok(Some(Ok(_))) | Err(_) => {}
            Ok(other) => bail!("{}'s socket ended: {other:?}", person.name),
        }
        if applied_seq(&state(server).await?) == Some(seq) {
            person.last_applied = Some(Instant::now());
            return Ok(true);
        }
    }
}

/// Sends an arm frame; whether the socket is armed now (an e-stopped robot answers with an
/// error frame; notices of earlier disarming still queued on the socket are skipped).
async fn arm(person: &mut Person) -> Result<bool> {
    send_json(&mut person.socket, &json!({"type": "arm"})).await?;
    let frame = common::next_json(&mut person.socket, "an arm answer", |f| {
        (f["type"] == "arm" && f["why"] == "armed by the operator")
            || (f["type"] == "error"
                && f["error"]
                    .as_str()
                    .is_some_and(|e| e.starts_with("cannot arm")))
    })
    .await?;
    Ok(frame["type"] == "arm" && frame["armed"] == true)
}

#[tokio::test(flavor = "multi_thread")]
async fn two_operators_and_an_autonomy_client_fight_and_the_rules_hold() -> Result<()> {
    let seed = std::env::var("MSMR_FIGHT_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| proto::clock::now_ns() | 1);
    println!("MSMR_FIGHT_SEED={seed}");
    let mut dice = Dice(seed);

    let mut config = common::config(1)?;
    config.tokens.operator.push(AUTONOMY.into());
    // No lapses within the test: each outcome follows from who holds the lease.
    config.lease_ms = 600_000;
    let server = common::start_with(config).await?;
    server.wait_online(&[ROBOT]).await?;
    let mut people = Vec::new();
    for (token, name) in [(OPERATOR, "operator-1"), (OPERATOR_2, "operator-2")] {
        let mut socket = server.teleop(ROBOT, token).await?;
        let hello =
            common::next_json(&mut socket, "armed on connect", |f| f["type"] == "arm").await?;
        ensure!(hello["armed"] == true, "{hello}");
        people.push(Person {
            token,
            name,
            socket,
            armed: true,
            last_applied: None,
        });
    }
    const AUTONOMY_NAME: &str = "operator-3";

    let mut estop: Option<&'static str> = None; // the token that engaged it
    let mut seq = 0u64;
    // The newest applied command when the e-stop came: nothing may replace it while latched.
    let mut frozen: Option<Option<u64>> = None;
    let mut checked = 0usize;
    // (applied, refused, e-stops, releases, arms)
    let mut tally = (0usize, 0usize, 0usize, 0usize, 0usize);
    for step in 0..STEPS {
        let roll = dice.below(100);
        let actor = dice.below(3) as usize; // 0, 1: people; 2: autonomy
        let what = match roll {
            0..=59 => "command",
            60..=69 if estop.is_none() => "estop",
            60..=79 if estop.is_some() => "release",
            80..=89 if actor < 2 => "arm",
            _ => "command",
        };
        // A disarmed operator re-arms now and then, as one would.
        let rearm = actor < 2 && !people[actor].armed && estop.is_none() && dice.below(2) == 0;
        let what = if what == "command" && rearm {
            "arm"
        } else {
            what
        };
        let token = if actor < 2 {
            people[actor].token
        } else {
            AUTONOMY
        };
        let context = || format!("step {step} ({what} by actor {actor}), seed {seed}");
        match what {
            "command" => {
                seq += 1;
                let holder = lease(&server).await?;
                // The silence rule (500 ms) may release a quiet socket's lease around now: the
                // holder's last applied command, judged once this command is answered (a slow
                // step makes the holder quieter).
                let holder_last_applied: Option<Option<Instant>> = people
                    .iter()
                    .find(|p| holder.as_ref().is_some_and(|(h, _)| h == p.name))
                    .map(|p| p.last_applied);
                let (name, source) = if actor < 2 {
                    (people[actor].name, "teleop")
                } else {
                    (AUTONOMY_NAME, "api")
                };
                let lease_allows = match &holder {
                    None => true,
                    Some((h, _)) if h == name => true,
                    Some((_, s)) => source == "teleop" && s == "api",
                };
                let armed = actor == 2 || people[actor].armed;
                let expected = estop.is_none() && armed && lease_allows;
                let got = if actor < 2 {
                    teleop_command(&server, &mut people[actor], seq).await?
                } else {
                    let body = json!({"v": 0.05, "omega": 0.1, "seq": seq, "source": "api"});
                    let (status, answer) = server
                        .post(&format!("/api/robots/{ROBOT}/cmd"), AUTONOMY, body)
                        .await?;
                    ensure!(
                        status == 200 || status == 409,
                        "{}: {status} {answer}",
                        context()
                    );
                    status == 200
                };
                let holder_quiet = holder_last_applied.is_some_and(|last| {
                    last.is_none_or(|t| t.elapsed() > Duration::from_millis(300))
                });
                if !holder_quiet {
                    ensure!(
                        got == expected,
                        "{}: command {} with lease {holder:?}, e-stop {estop:?}, armed {armed}",
                        context(),
                        if got { "applied" } else { "refused" }
                    );
                    checked += 1;
                }
                if estop.is_some() {
                    ensure!(
                        !got,
                        "{}: a command was applied during an e-stop",
                        context()
                    );
                }
                if got {
                    tally.0 += 1;
                } else {
                    tally.1 += 1;
                }
            }
            "estop" => {
                let (status, answer) = server
                    .post(&format!("/api/robots/{ROBOT}/estop"), token, json!({}))
                    .await?;
                ensure!(status == 200, "{}: {status} {answer}", context());
                estop = Some(token);
                tally.2 += 1;
                for p in &mut people {
                    p.armed = false;
                }
                let latched = server
                    .get_until(
                        &format!("/api/robots/{ROBOT}/state"),
                        "estop mode",
                        |_, s| s["mode"] == "estop",
                    )
                    .await?;
                frozen = Some(applied_seq(&latched));
                ensure!(
                    lease(&server).await?.is_none(),
                    "{}: the e-stop kept a lease",
                    context()
                );
            }
            "release" => {
                let (status, answer) = server
                    .post(
                        &format!("/api/robots/{ROBOT}/estop/release"),
                        token,
                        json!({}),
                    )
                    .await?;
                if Some(token) == estop {
                    ensure!(status == 200, "{}: {status} {answer}", context());
                    estop = None;
                    frozen = None;
                    tally.3 += 1;
                    // Released, it stands still until a fresh command.
                    let s = server
                        .get_until(&format!("/api/robots/{ROBOT}/state"), "released", |_, s| {
                            s["mode"] != "estop"
                        })
                        .await?;
                    ensure!(
                        wheels_zero(&s),
                        "{}: wheels turn after a release: {s}",
                        context()
                    );
                } else {
                    ensure!(
                        status == 403,
                        "{}: another's release got {status}",
                        context()
                    );
                }
            }
            "arm" => {
                let armed = arm(&mut people[actor]).await?;
                ensure!(armed == estop.is_none(), "{}: armed {armed}", context());
                people[actor].armed = armed;
                tally.4 += 1;
            }
            _ => unreachable!("every action is listed"),
        }
        // E-stop always wins: while latched the robot is in estop, its wheels at zero, and no
        // command since the e-stop has been applied.
        if let Some(before) = frozen {
            let s = state(&server).await?;
            ensure!(
                s["mode"] == "estop",
                "{}: mode {} while latched",
                context(),
                s["mode"]
            );
            ensure!(
                wheels_zero(&s),
                "{}: wheels turn while latched: {s}",
                context()
            );
            ensure!(
                applied_seq(&s) == before,
                "{}: a command was applied while latched",
                context()
            );
        }
    }
    let (applied, refused, estops, releases, arms) = tally;
    println!(
        "{checked} command outcomes checked against the rules in {STEPS} steps: {applied} \
         applied, {refused} refused; {estops} e-stops, {releases} releases, {arms} arm frames"
    );
    // A sequence that never fought proves nothing.
    ensure!(
        checked > STEPS / 4,
        "too few outcomes could be checked: {checked}"
    );
    ensure!(
        applied > 0 && refused > 0 && estops > 0,
        "a sequence without a fight: {tally:?}"
    );
    drop(people);
    server.stop().await
}
