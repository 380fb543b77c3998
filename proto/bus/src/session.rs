//! Opening a Zenoh session from [`ZenohSettings`]: the one place that turns the settings into
//! Zenoh's configuration, with the defaults that keep a process closed (peer mode, listening
//! nowhere, no multicast scouting) unless told otherwise.

use crate::settings::ZenohSettings;
use zenoh::Session;

/// Why a session could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// Zenoh refused a configuration value.
    #[error("zenoh configuration `{key}`: {reason}")]
    Config {
        /// The key.
        key: &'static str,
        /// Why.
        reason: String,
    },
    /// Zenoh could not open the session (an endpoint in use, a router refused, TLS files).
    #[error("zenoh: {0}")]
    Open(String),
}

/// Builds a Zenoh configuration from the settings (file first, then the fields on top).
pub fn zenoh_config(settings: &ZenohSettings) -> Result<zenoh::Config, BusError> {
    let mut config = match &settings.config_file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::Config {
            key: "config_file",
            reason: e.to_string(),
        })?,
        None => zenoh::Config::default(),
    };
    let set = |config: &mut zenoh::Config, key: &'static str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| BusError::Config {
                key,
                reason: e.to_string(),
            })
    };
    // A value given here wins over the file; what is not given keeps the file's (or Zenoh's
    // default), so `--zenoh-config` can set client mode to a router.
    let mode = match (&settings.mode, &settings.config_file) {
        (Some(mode), _) => Some(mode.clone()),
        (None, None) => Some("peer".to_string()),
        (None, Some(_)) => None,
    };
    if let Some(mode) = mode {
        set(&mut config, "mode", format!("{mode:?}"))?;
    }
    // Without a file, nothing given means nothing open: Zenoh's own default listens on every
    // interface and scouts by multicast, which lets anyone on the network in.
    let defaults = settings.config_file.is_none();
    if !settings.listen.is_empty() || defaults {
        set(
            &mut config,
            "listen/endpoints",
            serde_json::json!(settings.listen).to_string(),
        )?;
    }
    if !settings.connect.is_empty() {
        set(
            &mut config,
            "connect/endpoints",
            serde_json::json!(settings.connect).to_string(),
        )?;
    }
    let multicast = settings.multicast_scouting.or(defaults.then_some(false));
    if let Some(multicast) = multicast {
        set(
            &mut config,
            "scouting/multicast/enabled",
            multicast.to_string(),
        )?;
    }
    Ok(config)
}

/// Where a Zenoh configuration listens, whether it scouts and where it connects, in words,
/// for the start-up lines of the binaries.
pub fn describe(config: &zenoh::Config) -> String {
    let get = |key: &str| config.get_json(key).unwrap_or_else(|_| "?".into());
    let listen = get("listen/endpoints");
    let connect = get("connect/endpoints");
    let multicast = get("scouting/multicast/enabled");
    let listen = if listen == "[]" || listen == "{}" {
        "listens nowhere".to_owned()
    } else {
        format!("listens on {listen}")
    };
    let connect = if connect == "[]" || connect == "{}" {
        "connects to nothing".to_owned()
    } else {
        format!("connects to {connect}")
    };
    let scouting = if multicast == "true" {
        "scouts by multicast"
    } else {
        "does not scout"
    };
    format!(
        "zenoh {} mode: {listen}, {connect}, {scouting}",
        get("mode").trim_matches('"')
    )
}

/// Opens a Zenoh session from the settings.
pub async fn open(settings: &ZenohSettings) -> Result<Session, BusError> {
    zenoh::open(zenoh_config(settings)?)
        .await
        .map_err(|e| BusError::Open(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_the_file_and_the_file_keeps_what_flags_leave_alone() {
        let dir = tempfile::tempdir().expect("temp dir");
        let file = dir.path().join("zenoh.json5");
        std::fs::write(
            &file,
            r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }"#,
        )
        .expect("write config");
        let from_file = ZenohSettings {
            config_file: Some(file.clone()),
            ..ZenohSettings::default()
        };
        let c = zenoh_config(&from_file).expect("valid");
        assert_eq!(c.get_json("mode").expect("mode"), "\"client\"");
        let overridden = ZenohSettings {
            mode: Some("peer".into()),
            multicast_scouting: Some(false),
            config_file: Some(file),
            ..ZenohSettings::default()
        };
        let c = zenoh_config(&overridden).expect("valid");
        assert_eq!(c.get_json("mode").expect("mode"), "\"peer\"");
        assert_eq!(
            c.get_json("scouting/multicast/enabled").expect("scouting"),
            "false"
        );
        // No file and no mode: an embedded peer that listens nowhere and does not scout.
        let c = zenoh_config(&ZenohSettings::default()).expect("valid");
        assert_eq!(c.get_json("mode").expect("mode"), "\"peer\"");
        assert_eq!(c.get_json("listen/endpoints").expect("listen"), "[]");
        assert_eq!(
            c.get_json("scouting/multicast/enabled").expect("scouting"),
            "false"
        );
        let said = describe(&c);
        assert!(
            said.contains("listens nowhere") && said.contains("does not scout"),
            "{said}"
        );
    }

    #[test]
    fn a_bad_endpoint_is_a_config_error() {
        let bad = ZenohSettings {
            listen: vec!["nonsense".into()],
            ..ZenohSettings::default()
        };
        assert!(matches!(zenoh_config(&bad), Err(BusError::Config { .. })));
    }
}
