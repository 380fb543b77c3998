//! A teleop client that measures the relay: `DriveCommand` text frames on a robot's teleop
//! WebSocket, each stamped with its `sent_ns`, and the robot's telemetry WebSocket read for the
//! agent's `received_ns` (echoed in its state's `last_cmd`). Shared by the teleop latency and
//! fleet load benchmarks.

use anyhow::{Context, Result, anyhow, bail};
use futures_util::{SinkExt, StreamExt};
use msmr_tests::bench::{OPERATOR, ServerProc, VIEWER, now_ns};
use proto::{Message, RobotState};
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Message as WsMessage;

/// A client WebSocket.
pub type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The operator's two sockets on `robot` of `server`: (telemetry, teleop).
pub async fn connect(server: &ServerProc, robot: &str) -> Result<(Socket, Socket)> {
    let (telemetry, _) = tokio_tungstenite::connect_async(
        server.ws_url(&format!("/api/robots/{robot}/telemetry"), VIEWER),
    )
    .await
    .with_context(|| format!("the telemetry socket of {robot}"))?;
    let (teleop, _) = tokio_tungstenite::connect_async(
        server.ws_url(&format!("/api/robots/{robot}/teleop"), OPERATOR),
    )
    .await
    .with_context(|| format!("the teleop socket of {robot}"))?;
    Ok((telemetry, teleop))
}

/// Sends one teleop command stamped now; returns the stamp.
pub async fn send(teleop: &mut Socket, seq: u64) -> Result<u64> {
    let t = now_ns();
    let cmd =
        format!(r#"{{"v": 0.05, "omega": 0.0, "seq": {seq}, "source": "teleop", "sent_ns": {t}}}"#);
    teleop.send(WsMessage::text(cmd)).await?;
    Ok(t)
}

/// What one case has seen so far.
pub struct Run {
    /// `sent_ns` per measured `seq` (0: not sent).
    pub sent: Vec<u64>,
    /// `received_ns` per measured `seq`, from the first state that echoed it (0: never seen).
    pub received: Vec<u64>,
    /// Error frames on the teleop socket.
    pub errors: u64,
}

impl Run {
    /// Room for `commands` measured commands (`seq` 0 to `commands - 1`).
    pub fn new(commands: usize) -> Self {
        Self {
            sent: vec![0; commands],
            received: vec![0; commands],
            errors: 0,
        }
    }

    /// Records that measured command `seq` was sent at `t` (ns).
    pub fn sent_at(&mut self, seq: u64, t: u64) {
        if let Some(slot) = usize::try_from(seq).ok().and_then(|i| self.sent.get_mut(i)) {
            *slot = t;
        }
    }

    /// The relay latency of every measured command the robot echoed, ns.
    pub fn latencies(&self) -> Vec<u64> {
        self.sent
            .iter()
            .zip(&self.received)
            .filter(|&(&t, &r)| t > 0 && r > 0)
            .map(|(&t, &r)| r.saturating_sub(t))
            .collect()
    }

    /// Reads both sockets until `deadline`.
    pub async fn listen_until(
        &mut self,
        deadline: Instant,
        telemetry: &mut Socket,
        teleop: &mut Socket,
    ) -> Result<()> {
        loop {
            tokio::select! {
                () = tokio::time::sleep_until(deadline) => return Ok(()),
                frame = telemetry.next() => self.on_state(frame)?,
                frame = teleop.next() => self.on_teleop(frame)?,
            }
        }
    }

    fn on_state(
        &mut self,
        frame: Option<Result<WsMessage, tokio_tungstenite::tungstenite::Error>>,
    ) -> Result<()> {
        let text = match frame {
            Some(Ok(WsMessage::Text(text))) => text,
            Some(Ok(_)) => return Ok(()),
            Some(Err(e)) => bail!("telemetry socket: {e}"),
            None => bail!("telemetry socket closed"),
        };
        let state = RobotState::from_json(text.as_bytes())?;
        if let Some(c) = state.last_cmd
            && let Some(slot) = c
                .seq
                .and_then(|seq| usize::try_from(seq).ok())
                .and_then(|i| self.received.get_mut(i))
            && *slot == 0
        {
            *slot = c.received_ns;
        }
        Ok(())
    }

    fn on_teleop(
        &mut self,
        frame: Option<Result<WsMessage, tokio_tungstenite::tungstenite::Error>>,
    ) -> Result<()> {
        match frame {
            Some(Ok(WsMessage::Text(text))) => {
                let value: serde_json::Value = serde_json::from_str(&text)?;
                if value["type"] == "error" {
                    if self.errors < 5 {
                        println!("teleop error frame: {value}");
                    }
                    self.errors += 1;
                }
                Ok(())
            }
            Some(Ok(_)) => Ok(()),
            Some(Err(e)) => Err(anyhow!("teleop socket: {e}")),
            None => Err(anyhow!("teleop socket closed")),
        }
    }
}
