//! The agent's configuration: one typed struct, loaded from TOML and overridden by flags.

use crate::control::desired::DesiredModel;
use crate::control::follower::{AntiWindup, Law};
use crate::params::Params;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How the agent joins the Zenoh network (shared with the server).
pub use bus::{ZenohFlags, ZenohSettings};

/// The control rates a live loop (`robot-agent run`) accepts, Hz.
pub use control::params::LIVE_CONTROL_HZ;

/// Everything `robot-agent run` needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// Robot id (`[a-z0-9_-]{1,64}`).
    pub robot_id: String,
    /// Key-expression prefix.
    pub prefix: String,
    /// Rate of the state key, Hz.
    pub state_hz: f64,
    /// Follower law.
    pub law: Law,
    /// Desired-angle model.
    pub desired: DesiredModel,
    /// The PIDs' anti-windup (`hold` or `tracking`); absent: the law's own.
    pub anti_windup: Option<AntiWindup>,
    /// Zenoh.
    pub zenoh: ZenohSettings,
    /// The robot (Table 1, gains, limits, control rate).
    pub robot: Params,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            robot_id: "crawler-1".into(),
            prefix: proto::keys::DEFAULT_PREFIX.into(),
            state_hz: 50.0,
            // The core's own defaults, which the server's preview assumes too.
            law: Law::default(),
            desired: DesiredModel::default(),
            anti_windup: None,
            zenoh: ZenohSettings::default(),
            robot: Params::default(),
        }
    }
}

/// A configuration file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable file.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Malformed TOML or unknown keys.
    #[error("cannot parse {path}: {source}")]
    Toml {
        /// The file.
        path: String,
        /// Why.
        source: toml::de::Error,
    },
    /// A value out of range.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

impl AgentConfig {
    /// Reads a TOML file; keys left out keep their defaults.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: shown.clone(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| ConfigError::Toml {
            path: shown,
            source,
        })
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        proto::keys::RobotId::new(&self.robot_id)
            .map_err(|e| ConfigError::Invalid(format!("robot_id: {e}")))?;
        proto::keys::KeySpace::new(&self.prefix)
            .map_err(|e| ConfigError::Invalid(format!("prefix: {e}")))?;
        if !(self.state_hz.is_finite() && self.state_hz > 0.0 && self.state_hz <= 1000.0) {
            return Err(ConfigError::Invalid(format!(
                "state_hz must be within (0, 1000], got {}",
                self.state_hz
            )));
        }
        // The simulator runs any rate off the clock; a live loop must keep its deadlines.
        if !(LIVE_CONTROL_HZ.contains(&self.robot.control_hz)) {
            return Err(ConfigError::Invalid(format!(
                "robot.control_hz must be within 10..=2000 for a live loop (the watchdog must \
                 act within the motor controller's 100 ms, and a tick needs time for its \
                 deadline), got {}",
                self.robot.control_hz
            )));
        }
        if let Some(mode) = &self.zenoh.mode
            && !["peer", "client"].contains(&mode.as_str())
        {
            return Err(ConfigError::Invalid(format!(
                "zenoh.mode must be peer or client, got {mode}"
            )));
        }
        self.robot
            .validate()
            .map_err(|e| ConfigError::Invalid(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use std::path::PathBuf;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        zenoh: ZenohFlags,
    }

    #[test]
    fn zenoh_flags_add_endpoints_and_replace_the_rest() {
        let mut settings = ZenohSettings {
            listen: vec!["tcp/127.0.0.1:7000".into()],
            multicast_scouting: Some(true),
            ..ZenohSettings::default()
        };
        let cli = Cli::try_parse_from([
            "x",
            "--listen",
            "tcp/127.0.0.1:7001",
            "--connect",
            "tcp/127.0.0.1:7002",
            "--no-multicast",
            "--zenoh-config",
            "z.json5",
        ])
        .expect("valid flags");
        cli.zenoh.apply(&mut settings);
        assert_eq!(
            settings.listen,
            ["tcp/127.0.0.1:7000", "tcp/127.0.0.1:7001"]
        );
        assert_eq!(settings.connect, ["tcp/127.0.0.1:7002"]);
        assert_eq!(settings.multicast_scouting, Some(false));
        assert_eq!(settings.config_file, Some(PathBuf::from("z.json5")));
        // No flags change nothing.
        let before = settings.clone();
        Cli::try_parse_from(["x"])
            .expect("valid")
            .zenoh
            .apply(&mut settings);
        assert_eq!(settings, before);
    }

    #[test]
    fn toml_overrides_nested_fields() {
        let c: AgentConfig = toml::from_str(
            "robot_id = \"crawler-7\"\nlaw = \"path\"\nanti_windup = \"hold\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\n[robot]\ncontrol_hz = 1000.0\n",
        )
        .expect("valid");
        assert_eq!(c.robot_id, "crawler-7");
        assert_eq!(c.law, Law::Path);
        assert_eq!(c.anti_windup, Some(AntiWindup::Hold));
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert_eq!(c.robot.control_hz, 1000.0);
        c.validate().expect("valid");
    }

    #[test]
    fn bad_values_are_refused() {
        assert!(toml::from_str::<AgentConfig>("robot_idd = \"x\"\n").is_err());
        let c = AgentConfig {
            robot_id: "Bad Id".into(),
            ..AgentConfig::default()
        };
        assert!(c.validate().is_err());
        let c = AgentConfig {
            state_hz: 0.0,
            ..AgentConfig::default()
        };
        assert!(c.validate().is_err());
    }

    #[test]
    fn a_live_loop_keeps_its_rate_and_its_watchdog_within_reach() {
        let with = |control_hz: f64, watchdog_ms: u64| {
            let mut c = AgentConfig::default();
            c.robot.control_hz = control_hz;
            c.robot.limits.watchdog_ms = watchdog_ms;
            c.validate()
        };
        for hz in [10.0, 100.0, 2000.0] {
            with(hz, 250).expect("a live rate");
        }
        for hz in [1.0, 9.9, 2000.5, 5000.0, f64::NAN] {
            let err = with(hz, 250).expect_err("no live rate").to_string();
            assert!(err.contains("control_hz"), "{err}");
        }
        with(100.0, 5000).expect("a long but real watchdog");
        for ms in [0, 5001, 250_000] {
            let err = with(100.0, ms).expect_err("no watchdog").to_string();
            assert!(err.contains("watchdog_ms"), "{err}");
        }
    }
}
