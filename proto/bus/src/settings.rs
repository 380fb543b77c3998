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
