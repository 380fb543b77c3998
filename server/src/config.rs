//! The server's configuration: one typed struct, loaded from TOML, then the environment, then flags.

use bus::ZenohSettings;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::net::{Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};

/// Tokens shorter than this many characters are warned of at start-up (16 random hex
/// characters are 64 bits; 32, as `openssl rand -hex 16` gives, are 128).
pub const TOKEN_MIN_CHARS: usize = 16;

/// Environment variables holding comma-separated tokens, per role.
pub const ADMIN_TOKEN_ENV: &str = "MSMR_ADMIN_TOKEN";
/// See [`ADMIN_TOKEN_ENV`].
pub const OPERATOR_TOKEN_ENV: &str = "MSMR_OPERATOR_TOKEN";
/// See [`ADMIN_TOKEN_ENV`].
pub const VIEWER_TOKEN_ENV: &str = "MSMR_VIEWER_TOKEN";

/// The bearer tokens accepted, per role. `Debug` never shows them.
#[derive(Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TokenLists {
    /// May do everything, including overriding another operator's lease.
    pub admin: Vec<String>,
    /// May command, take the control lease and e-stop.
    pub operator: Vec<String>,
    /// May read and watch.
    pub viewer: Vec<String>,
}

impl TokenLists {
    /// Whether no token is configured for any role.
    pub fn is_empty(&self) -> bool {
        self.admin.is_empty() && self.operator.is_empty() && self.viewer.is_empty()
    }
}

impl fmt::Debug for TokenLists {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Counts only: tokens must never reach a log line.
        f.debug_struct("TokenLists")
            .field("admin", &self.admin.len())
            .field("operator", &self.operator.len())
            .field("viewer", &self.viewer.len())
            .finish()
    }
}

/// Limits the server enforces on top of each robot's own.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerLimits {
    /// A site-wide cap on |v|, m/s (e.g. a slower speed while people work near a hull); the
    /// robot's own `v_max` still applies when lower. `None`: the robots' limits only. The old
    /// name `v_max` still loads.
    #[serde(alias = "v_max")]
    pub v_max_m_s: Option<f64>,
}

/// How the HTTP side protects itself: timeouts, connection caps, and the names it answers to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpSettings {
    /// A request's headers must arrive within this, ms; it is also how long a kept-alive
    /// connection may sit idle between requests.
    pub header_timeout_ms: u64,
    /// A request's body must arrive within this, ms.
    pub body_timeout_ms: u64,
    /// Connections open at once, in all (beyond it only the reserve is served).
    pub max_connections: usize,
    /// Connections open at once from one IP address.
    pub max_connections_per_ip: usize,
    /// Connections over the caps that are still accepted, to serve e-stops and the health
    /// check only, so that an operator can stop a robot while the server is flooded.
    pub reserve_connections: usize,
    /// WebSockets (teleop and telemetry) open at once.
    pub max_websockets: usize,
    /// Host names the server answers to besides IP addresses and `localhost` (for example
    /// `msmr.ship.example`); a request naming another host is refused (DNS rebinding).
    pub allowed_hosts: Vec<String>,
}

impl Default for HttpSettings {
    fn default() -> Self {
        Self {
            header_timeout_ms: 10_000,
            body_timeout_ms: 10_000,
            max_connections: 1024,
            max_connections_per_ip: 256,
            reserve_connections: 16,
            max_websockets: 512,
            allowed_hosts: Vec::new(),
        }
    }
}

/// Smallest size a session may be split at, bytes: a few chunks, so a split file is never a
/// sliver.
pub const SPLIT_BYTES_MIN: u64 = 1024 * 1024;

/// How session files are cut, besides one per robot per stretch online and per mission.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderSettings {
    /// Goes on in a new file (the next part) once a file has this many bytes, at least
    /// [`SPLIT_BYTES_MIN`]. `None`: no split by size.
    pub split_bytes: Option<u64>,
    /// Goes on in a new file once a file covers this many seconds. `None`: no split by time.
    pub split_duration_s: Option<u64>,
}

/// Everything `msmr-server` needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// HTTP address.
    pub bind: SocketAddr,
    /// Where session logs go.
    pub data_dir: PathBuf,
    /// Simulated robots started in-process (`sim-1` .. `sim-N`); 0 for a real fleet. Only a
    /// build with the `sim` feature (the default) has them.
    pub sim_robots: usize,
    /// How long a control lease lasts without commands, ms.
    pub lease_ms: u64,
    /// Command limits on top of the robots' own.
    pub limits: ServerLimits,
    /// Accepted tokens.
    pub tokens: TokenLists,
    /// Zenoh.
    pub zenoh: ZenohSettings,
    /// Key-expression prefix.
    pub prefix: String,
    /// Web origins (e.g. `https://console.example`) whose pages may open the WebSockets and
    /// send commands, besides the server's own.
    pub allowed_origins: Vec<String>,
    /// HTTP timeouts, caps and host names.
    pub http: HttpSettings,
    /// How session files are split.
    pub recorder: RecorderSettings,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from((Ipv4Addr::LOCALHOST, 8080)),
            data_dir: PathBuf::from("./msmr-data"),
            sim_robots: if cfg!(feature = "sim") { 2 } else { 0 },
            lease_ms: 2000,
            limits: ServerLimits::default(),
            tokens: TokenLists::default(),
            zenoh: ZenohSettings::default(),
            prefix: proto::keys::DEFAULT_PREFIX.into(),
            allowed_origins: Vec::new(),
            http: HttpSettings::default(),
            recorder: RecorderSettings::default(),
        }
    }
}

/// A configuration that cannot be used.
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
    /// The operating system gave no randomness for a token.
    #[error("cannot generate a token: {0}")]
    Random(String),
}

/// Length of a generated token in bytes (printed as twice as many hex digits).
const GENERATED_TOKEN_BYTES: usize = 16;

impl ServerConfig {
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

    /// Adds the tokens of the `MSMR_*_TOKEN` variables, read through `var` (so tests need not
    /// touch the process environment).
    pub fn add_env_tokens(&mut self, var: impl Fn(&str) -> Option<String>) {
        let lists = [
            (ADMIN_TOKEN_ENV, &mut self.tokens.admin),
            (OPERATOR_TOKEN_ENV, &mut self.tokens.operator),
            (VIEWER_TOKEN_ENV, &mut self.tokens.viewer),
        ];
        for (name, list) in lists {
            if let Some(value) = var(name) {
                list.extend(
                    value
                        .split(',')
                        .map(str::trim)
                        .filter(|t| !t.is_empty())
                        .map(String::from),
                );
            }
        }
    }

    /// With no token configured, generates one operator token, returns it, and moves the bind
    /// address to loopback (keeping the port): an unprotected server must not face a network.
    pub fn ensure_token(&mut self) -> Result<Option<String>, ConfigError> {
        if !self.tokens.is_empty() {
            return Ok(None);
        }
        let token = generate_token()?;
        self.tokens.operator.push(token.clone());
        if !self.bind.ip().is_loopback() {
            self.bind = SocketAddr::from((Ipv4Addr::LOCALHOST, self.bind.port()));
        }
        Ok(Some(token))
    }

    /// What a valid configuration should not have, in words (for stderr at start-up): tokens
    /// short enough to guess (under [`TOKEN_MIN_CHARS`] characters). Never the tokens
    /// themselves.
    pub fn warnings(&self) -> Vec<String> {
        [
            ("admin", &self.tokens.admin),
            ("operator", &self.tokens.operator),
            ("viewer", &self.tokens.viewer),
        ]
        .into_iter()
        .filter_map(|(role, tokens)| {
            let short = tokens
                .iter()
                .filter(|t| t.trim().chars().count() < TOKEN_MIN_CHARS)
                .count();
            (short > 0).then(|| {
                format!(
                    "{short} {role} token(s) of fewer than {TOKEN_MIN_CHARS} characters: a \
                     token that short can be guessed; use at least {TOKEN_MIN_CHARS} random \
                     characters (e.g. `openssl rand -hex 16`)"
                )
            })
        })
        .collect()
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        proto::keys::KeySpace::new(&self.prefix)
            .map_err(|e| ConfigError::Invalid(format!("prefix: {e}")))?;
        if let Some(v) = self.limits.v_max_m_s
            && !(v.is_finite() && v > 0.0)
        {
            return Err(ConfigError::Invalid(format!(
                "limits.v_max_m_s must be finite and > 0, got {v}"
            )));
        }
        let h = &self.http;
        if h.header_timeout_ms == 0 || h.body_timeout_ms == 0 {
            return Err(ConfigError::Invalid(
                "http.header_timeout_ms and http.body_timeout_ms must be positive".into(),
            ));
        }
        if h.max_connections == 0 || h.max_connections_per_ip == 0 || h.max_websockets == 0 {
            return Err(ConfigError::Invalid(
                "http.max_connections, max_connections_per_ip and max_websockets must be positive"
                    .into(),
            ));
        }
        if self
            .recorder
            .split_bytes
            .is_some_and(|b| b < SPLIT_BYTES_MIN)
        {
            return Err(ConfigError::Invalid(format!(
                "recorder.split_bytes must be at least {SPLIT_BYTES_MIN} (1 MiB)"
            )));
        }
        if self.recorder.split_duration_s == Some(0) {
            return Err(ConfigError::Invalid(
                "recorder.split_duration_s must be positive (leave it out for no split)".into(),
            ));
        }
        if self.sim_robots > 0 && !cfg!(feature = "sim") {
            return Err(ConfigError::Invalid(format!(
                "sim_robots = {}: this server was built without simulated robots (cargo feature \
                 `sim`); set sim_robots = 0",
                self.sim_robots
            )));
        }
        if self.lease_ms == 0 {
            return Err(ConfigError::Invalid("lease_ms must be positive".into()));
        }
        let all = [
            &self.tokens.admin,
            &self.tokens.operator,
            &self.tokens.viewer,
        ];
        if all
            .iter()
            .flat_map(|l| l.iter())
            .any(|t| t.trim().is_empty())
        {
            return Err(ConfigError::Invalid("tokens must not be empty".into()));
        }
        if let Some(mode) = &self.zenoh.mode
            && !["peer", "client"].contains(&mode.as_str())
        {
            return Err(ConfigError::Invalid(format!(
                "zenoh.mode must be peer or client, got {mode}"
            )));
        }
        Ok(())
    }
}

/// A random token of 32 hex digits.
pub fn generate_token() -> Result<String, ConfigError> {
    let mut bytes = [0u8; GENERATED_TOKEN_BYTES];
    getrandom::fill(&mut bytes).map_err(|e| ConfigError::Random(e.to_string()))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_tokens_are_warned_of_without_being_named() {
        let mut c = ServerConfig::default();
        c.tokens.operator = vec!["operator".into(), "a".repeat(TOKEN_MIN_CHARS)];
        c.tokens.viewer = vec!["v".into()];
        let warnings = c.warnings();
        assert_eq!(warnings.len(), 2, "{warnings:?}");
        assert!(
            warnings[0].starts_with("1 operator token(s)"),
            "{warnings:?}"
        );
        assert!(warnings[1].starts_with("1 viewer token(s)"), "{warnings:?}");
        assert!(
            warnings
                .iter()
                .all(|w| !w.contains("`operator`") && !w.contains("\"v\"")),
            "no token in a warning: {warnings:?}"
        );
        c.tokens.operator.remove(0);
        c.tokens.viewer.clear();
        assert!(c.warnings().is_empty());
    }

    #[test]
    fn defaults_are_the_demo() {
        let c = ServerConfig::default();
        assert_eq!(c.bind.to_string(), "127.0.0.1:8080");
        assert_eq!(c.sim_robots, 2);
        assert_eq!(c.lease_ms, 2000);
        assert_eq!(c.data_dir, PathBuf::from("./msmr-data"));
        c.validate().expect("valid");
    }

    #[test]
    fn toml_overrides_nested_fields_and_refuses_unknown_keys() {
        let c: ServerConfig = toml::from_str(
            "bind = \"0.0.0.0:9000\"\nsim_robots = 0\n[tokens]\nviewer = [\"v1\"]\n[zenoh]\nconnect = [\"tcp/10.0.0.1:7447\"]\n",
        )
        .expect("valid");
        assert_eq!(c.bind.port(), 9000);
        assert_eq!(c.sim_robots, 0);
        assert_eq!(c.tokens.viewer, vec!["v1".to_string()]);
        assert_eq!(c.zenoh.connect, vec!["tcp/10.0.0.1:7447".to_string()]);
        assert!(toml::from_str::<ServerConfig>("bindd = \"x\"\n").is_err());
        assert!(toml::from_str::<ServerConfig>("[tokens]\nroot = [\"x\"]\n").is_err());
        let capped: ServerConfig = toml::from_str("[limits]\nv_max = 0.1\n").expect("valid");
        assert_eq!(capped.limits.v_max_m_s, Some(0.1));
        let renamed: ServerConfig = toml::from_str("[limits]\nv_max_m_s = 0.1\n").expect("valid");
        assert_eq!(renamed, capped);
        capped.validate().expect("a positive cap");
        let bad: ServerConfig = toml::from_str("[limits]\nv_max = -0.1\n").expect("parses");
        assert!(bad.validate().is_err());
        let split: ServerConfig =
            toml::from_str("[recorder]\nsplit_bytes = 104857600\nsplit_duration_s = 600\n")
                .expect("valid");
        assert_eq!(split.recorder.split_bytes, Some(100 * 1024 * 1024));
        split.validate().expect("valid split settings");
        let sliver: ServerConfig =
            toml::from_str("[recorder]\nsplit_bytes = 1000\n").expect("parses");
        assert!(sliver.validate().is_err(), "a 1000-byte split is refused");
    }

    #[test]
    fn env_tokens_are_split_on_commas() {
        let mut c = ServerConfig::default();
        c.add_env_tokens(|name| match name {
            OPERATOR_TOKEN_ENV => Some("a, b,,".into()),
            VIEWER_TOKEN_ENV => Some("v".into()),
            _ => None,
        });
        assert_eq!(c.tokens.operator, vec!["a".to_string(), "b".to_string()]);
        assert_eq!(c.tokens.viewer, vec!["v".to_string()]);
        assert!(c.tokens.admin.is_empty());
    }

    #[test]
    fn no_token_generates_one_operator_token_and_forces_loopback() {
        let mut c = ServerConfig {
            bind: "0.0.0.0:9000".parse().expect("address"),
            ..ServerConfig::default()
        };
        let token = c.ensure_token().expect("random").expect("generated");
        assert_eq!(token.len(), 32);
        assert!(token.chars().all(|ch| ch.is_ascii_hexdigit()));
        assert_eq!(c.tokens.operator, vec![token]);
        assert_eq!(c.bind.to_string(), "127.0.0.1:9000");
        // Configured tokens: nothing generated, the bind address is left alone.
        let mut c = ServerConfig {
            bind: "0.0.0.0:9000".parse().expect("address"),
            ..ServerConfig::default()
        };
        c.tokens.viewer.push("v".into());
        assert!(c.ensure_token().expect("random").is_none());
        assert_eq!(c.bind.to_string(), "0.0.0.0:9000");
    }

    #[test]
    fn token_values_never_appear_in_debug_output() {
        let mut c = ServerConfig::default();
        c.tokens.admin.push("secret-admin-token".into());
        assert!(!format!("{c:?}").contains("secret-admin-token"));
    }
}
