//! How a process joins the Zenoh network: the settings of a configuration file and the flags
//! that add to them, shared by `robot-agent run` and `msmr-server`.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// How a process joins the Zenoh network: the `[zenoh]` table of both binaries' TOML.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// `peer` or `client` (to a `zenohd` router); unset: the config file's, else `peer`.
    pub mode: Option<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`; none (and no config file): Zenoh
    /// listens nowhere, so nothing on the network reaches this process unless asked for.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Whether to discover peers by UDP multicast; unset: the config file's, else off (peers
    /// are found through explicit endpoints only).
    pub multicast_scouting: Option<bool>,
    /// A Zenoh JSON5 configuration file to start from; the fields above override it.
    pub config_file: Option<PathBuf>,
}

/// The command-line flags that join a Zenoh network, shared by `robot-agent run` and
/// `msmr-server` (flatten them into a clap parser); they add to a [`ZenohSettings`] from a file.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohFlags {
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh JSON5 configuration file (client mode to a router, and anything else).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Disable Zenoh's UDP multicast scouting (the default now; kept for old scripts).
    #[arg(long, conflicts_with = "multicast")]
    pub no_multicast: bool,
    /// Discover peers by UDP multicast on the local network (off by default: anyone on the
    /// network could join).
    #[arg(long)]
    pub multicast: bool,
}

impl ZenohFlags {
    /// Applies the flags on top of `settings`: endpoints are added, a file or `--no-multicast`
    /// replaces what was set.
    pub fn apply(self, settings: &mut ZenohSettings) {
        settings.listen.extend(self.listen);
        settings.connect.extend(self.connect);
        if self.zenoh_config.is_some() {
            settings.config_file = self.zenoh_config;
        }
        if self.no_multicast {
            settings.multicast_scouting = Some(false);
        }
        if self.multicast {
            settings.multicast_scouting = Some(true);
        }
    }
}

impl ZenohSettings {
    /// What these settings open to anyone on the network, in words (for a warning at
    /// start-up): listening without TLS on an address other than loopback (anyone who
    /// reaches it may put commands and e-stop releases: `docs/security.md` sets up mutual TLS
    /// and access control), and multicast scouting (anyone on the local network may join).
    /// The endpoints of a configuration file are its author's choice, and not looked at.
    pub fn warnings(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .listen
            .iter()
            .filter(|endpoint| open_without_tls(endpoint))
            .map(|endpoint| {
                format!(
                    "Zenoh listens on {endpoint} without TLS: anyone who reaches it may command \
                     and release the robots on this network; use mutual TLS and access control \
                     (docs/security.md), or listen on loopback"
                )
            })
            .collect();
        if self.multicast_scouting == Some(true) {
            out.push(
                "Zenoh multicast scouting is on: any process on the local network may join"
                    .to_owned(),
            );
        }
        out
    }
}

/// Whether `endpoint` (`proto/host:port`, maybe with `?`/`#` options) listens in the clear on
/// an address other than loopback.
fn open_without_tls(endpoint: &str) -> bool {
    let endpoint = endpoint.split(['?', '#']).next().unwrap_or(endpoint);
    let Some((protocol, address)) = endpoint.split_once('/') else {
        return false;
    };
    if !matches!(protocol, "tcp" | "udp" | "ws") {
        return false;
    }
    let host = address
        .rsplit_once(':')
        .map_or(address, |(host, _port)| host)
        .trim_start_matches('[')
        .trim_end_matches(']');
    let loopback = host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback());
    !loopback
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listening_in_the_clear_beyond_loopback_is_warned_of() {
        let with = |listen: &[&str]| ZenohSettings {
            listen: listen.iter().map(|e| (*e).to_owned()).collect(),
            ..ZenohSettings::default()
        };
        for open in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "udp/10.0.0.5:7447",
            "tcp/robot.example:7447",
        ] {
            assert_eq!(with(&[open]).warnings().len(), 1, "{open}");
        }
        for closed in [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
            "tls/0.0.0.0:7447",
            "quic/0.0.0.0:7447",
            "unixsock-stream//tmp/z.sock",
        ] {
            assert!(with(&[closed]).warnings().is_empty(), "{closed}");
        }
        let scouting = ZenohSettings {
            multicast_scouting: Some(true),
            ..ZenohSettings::default()
        };
        assert_eq!(scouting.warnings().len(), 1);
    }
}
