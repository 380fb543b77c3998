//! The HTTP listener: accepts connections under caps, serves each with hyper under timeouts,
//! and keeps a reserve so that an e-stop gets through while the server is flooded.
//!
//! - A connection's request headers must arrive within `http.header_timeout_ms`, which is
//!   also how long a kept-alive connection may sit idle (slow-header clients and idle sockets
//!   are closed, not kept forever); a body must arrive within `http.body_timeout_ms`.
//! - At most `http.max_connections` connections in all and `http.max_connections_per_ip`
//!   from one address are served in full. Beyond that, `http.reserve_connections` more are
//!   accepted and served only the e-stop and the health check ([`crate::api::reserve_app`]),
//!   at most [`RESERVE_PER_IP`] of them from one address, each for one request whose head
//!   must come within [`RESERVE_HEAD_TIMEOUT`] (a flooder cannot sit on the reserve);
//!   beyond those, a connection gets a JSON 503 and is closed at once.
//! - The accept loop never spins: when the process is out of file descriptors it waits a
//!   moment and tries again.
//!
//! WebSocket upgrades leave hyper's connection; their sockets are capped and tracked by the
//! API ([`crate::api`]).

use crate::config::HttpSettings;
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::ServiceExt;

/// How long the accept loop waits after an accept error (out of file descriptors) before
/// trying again.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(50);
/// How long a refused connection's request is waited for before the answer.
const REFUSAL_READ: Duration = Duration::from_millis(100);
/// How long a refused connection is given to take its 503 answer.
const REFUSAL_WRITE: Duration = Duration::from_secs(1);
/// How long shutdown waits for open HTTP connections to finish their requests.
const CONNECTION_DRAIN: Duration = Duration::from_secs(5);
/// Largest buffer hyper reads a request's head into, bytes. The API refuses smaller heads
/// itself with a JSON answer ([`crate::api`]); beyond this hyper answers 431 alone.
const HEAD_BUFFER: usize = 64 * 1024;
/// Most header lines hyper parses (the API refuses more than its own, smaller, limit).
const HEADER_LINES: usize = 200;
/// Reserve connections one address may hold at once: one flooding address cannot take the
/// reserve from an operator's e-stop coming from another.
pub const RESERVE_PER_IP: usize = 2;
/// How long a reserve connection waits for its one request's head (at most; the configured
/// header timeout if shorter).
pub const RESERVE_HEAD_TIMEOUT: Duration = Duration::from_secs(1);

/// Which service a connection gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    /// Everything.
    Full,
    /// The e-stop and the health check only (over the caps).
    Reserve,
}

/// Open connections, in all and per address; shared by the accept loop and the connections'
/// guards.
#[derive(Debug, Default)]
struct Counts {
    full: usize,
    reserve: usize,
    per_ip: HashMap<IpAddr, usize>,
    /// Of those, the reserve connections per address.
    reserve_per_ip: HashMap<IpAddr, usize>,
}

/// Keeps a connection counted while it lives.
struct Slot {
    counts: Arc<Mutex<Counts>>,
    ip: IpAddr,
    class: Class,
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut c = self.counts.lock().unwrap_or_else(|e| e.into_inner());
        match self.class {
            Class::Full => c.full = c.full.saturating_sub(1),
            Class::Reserve => {
                c.reserve = c.reserve.saturating_sub(1);
                if let Some(n) = c.reserve_per_ip.get_mut(&self.ip) {
                    *n = n.saturating_sub(1);
                    if *n == 0 {
                        c.reserve_per_ip.remove(&self.ip);
                    }
                }
            }
        }
        if let Some(n) = c.per_ip.get_mut(&self.ip) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                c.per_ip.remove(&self.ip);
            }
        }
    }
}

/// Takes a slot for a connection from `ip`, if any is left.
fn admit(counts: &Arc<Mutex<Counts>>, ip: IpAddr, limits: &HttpSettings) -> Option<Slot> {
    let mut c = counts.lock().unwrap_or_else(|e| e.into_inner());
    let from_ip = c.per_ip.get(&ip).copied().unwrap_or(0);
    let class = if c.full < limits.max_connections && from_ip < limits.max_connections_per_ip {
        c.full += 1;
        Class::Full
    } else if c.reserve < limits.reserve_connections
        && c.reserve_per_ip.get(&ip).copied().unwrap_or(0) < RESERVE_PER_IP
    {
        c.reserve += 1;
        *c.reserve_per_ip.entry(ip).or_insert(0) += 1;
        Class::Reserve
    } else {
        return None;
    };
    *c.per_ip.entry(ip).or_insert(0) += 1;
    Some(Slot {
        counts: counts.clone(),
        ip,
        class,
    })
}

/// Serves `app` on `listener` until `stop` fires (then lets open requests finish, for a
/// while); `reserve` is what connections over the caps get.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    reserve: Router,
    limits: HttpSettings,
    stop: CancellationToken,
) {
    let counts = Arc::new(Mutex::new(Counts::default()));
    let connections = TaskTracker::new();
    let limits = Arc::new(limits);
    loop {
        let accepted = tokio::select! {
            () = stop.cancelled() => break,
            accepted = listener.accept() => accepted,
        };
        let (stream, peer) = match accepted {
            Ok(pair) => pair,
            Err(e) => {
                // Out of file descriptors, mostly: the caps keep this rare; never spin on it.
                tracing::warn!("http: cannot accept a connection: {e}");
                tokio::time::sleep(ACCEPT_BACKOFF).await;
                continue;
            }
        };
        let Some(slot) = admit(&counts, peer.ip(), &limits) else {
            connections.spawn(refuse(stream));
            continue;
        };
        let service = match slot.class {
            Class::Full => app.clone(),
            Class::Reserve => reserve.clone(),
        };
        connections.spawn(connection(
            stream,
            peer,
            service,
            limits.clone(),
            slot,
            stop.clone(),
        ));
    }
    connections.close();
    if tokio::time::timeout(CONNECTION_DRAIN, connections.wait())
        .await
        .is_err()
    {
        tracing::warn!("http: some connections did not finish in time");
    }
}

/// Serves one connection under the timeouts; `slot` is given back when it ends.
async fn connection(
    stream: TcpStream,
    peer: SocketAddr,
    service: Router,
    limits: Arc<HttpSettings>,
    slot: Slot,
    stop: CancellationToken,
) {
    let reserve = slot.class == Class::Reserve;
    let _slot = slot;
    let _ = stream.set_nodelay(true);
    let hyper_service = hyper::service::service_fn(move |request: hyper::Request<Incoming>| {
        service.clone().oneshot(request.map(axum::body::Body::new))
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    let header_timeout = Duration::from_millis(limits.header_timeout_ms);
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(if reserve {
            header_timeout.min(RESERVE_HEAD_TIMEOUT)
        } else {
            header_timeout
        })
        .keep_alive(!reserve)
        .max_buf_size(HEAD_BUFFER)
        .max_headers(HEADER_LINES);
    let conn = builder
        .serve_connection(TokioIo::new(stream), hyper_service)
        .with_upgrades();
    tokio::pin!(conn);
    let outcome = tokio::select! {
        outcome = conn.as_mut() => outcome,
        () = stop.cancelled() => {
            conn.as_mut().graceful_shutdown();
            conn.await
        }
    };
    if let Err(e) = outcome {
        // Timeouts and clients that go away mid-request are routine; say so only for the rest.
        let routine = e.is_timeout() || e.is_incomplete_message() || e.is_canceled();
        if !routine && !e.to_string().contains("connection") {
            tracing::debug!("http: connection from {peer}: {e}");
        }
    }
}

/// Tells a connection over every cap why it is closed.
async fn refuse(mut stream: TcpStream) {
    let body = br#"{"error": "server at its connection limit: try again shortly (e-stops are served on a reserve of connections while one is free)"}"#;
    let head = format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\ncontent-length: {}\r\nretry-after: 1\r\nconnection: close\r\n\r\n",
        body.len()
    );
    let write = async {
        // Take in what the client sent first: closing on unread data resets the connection,
        // and the client would see a broken connection instead of this answer.
        let mut request = [0u8; 4096];
        let _ = tokio::time::timeout(REFUSAL_READ, stream.read(&mut request)).await;
        stream.write_all(head.as_bytes()).await?;
        stream.write_all(body).await?;
        stream.shutdown().await
    };
    let _ = tokio::time::timeout(REFUSAL_WRITE, write).await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn connections_over_the_caps_go_to_the_reserve_then_are_refused() {
        let limits = HttpSettings {
            max_connections: 3,
            max_connections_per_ip: 2,
            reserve_connections: 1,
            ..HttpSettings::default()
        };
        let counts = Arc::new(Mutex::new(Counts::default()));
        let a: IpAddr = "10.0.0.1".parse().expect("ip");
        let b: IpAddr = "10.0.0.2".parse().expect("ip");
        let class = |slot: &Option<Slot>| slot.as_ref().map(|s| s.class);
        let a1 = admit(&counts, a, &limits);
        let a2 = admit(&counts, a, &limits);
        assert_eq!(
            (class(&a1), class(&a2)),
            (Some(Class::Full), Some(Class::Full))
        );
        // Over the per-address cap: the reserve.
        let a3 = admit(&counts, a, &limits);
        assert_eq!(class(&a3), Some(Class::Reserve));
        // Another address still gets a full slot, up to the total.
        let b1 = admit(&counts, b, &limits);
        assert_eq!(class(&b1), Some(Class::Full));
        // Every cap and the reserve used up: refused.
        assert!(admit(&counts, b, &limits).is_none());
        drop(a3);
        let b2 = admit(&counts, b, &limits);
        assert_eq!(class(&b2), Some(Class::Reserve));
        drop(a1);
        assert_eq!(class(&admit(&counts, a, &limits)), Some(Class::Full));
        drop((a2, b1, b2));
        let c = counts.lock().expect("lock");
        assert_eq!((c.full, c.reserve, c.per_ip.len()), (0, 0, 0));
    }

    #[test]
    fn one_address_holds_at_most_its_share_of_the_reserve() {
        let limits = HttpSettings {
            max_connections: 1,
            max_connections_per_ip: 1,
            reserve_connections: 8,
            ..HttpSettings::default()
        };
        let counts = Arc::new(Mutex::new(Counts::default()));
        let flooder: IpAddr = "10.0.0.1".parse().expect("ip");
        let operator: IpAddr = "10.0.0.2".parse().expect("ip");
        let class = |slot: &Option<Slot>| slot.as_ref().map(|s| s.class);
        let held: Vec<Option<Slot>> = (0..20).map(|_| admit(&counts, flooder, &limits)).collect();
        let reserve = held
            .iter()
            .filter(|s| class(s) == Some(Class::Reserve))
            .count();
        assert_eq!(reserve, RESERVE_PER_IP, "the flooder's share");
        // The operator's e-stop from another address still finds a reserve slot.
        let estop = admit(&counts, operator, &limits);
        assert_eq!(class(&estop), Some(Class::Reserve));
        drop((held, estop));
        let c = counts.lock().expect("lock");
        assert_eq!(
            (c.full, c.reserve, c.per_ip.len(), c.reserve_per_ip.len()),
            (0, 0, 0, 0)
        );
    }
}
