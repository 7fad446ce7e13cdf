//! The Zenoh session configuration every service shares: peer mode, explicit endpoints,
//! multicast scouting off unless asked for, and a `ZENOH_CONFIG` file override.

use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("bus.mode must be \"peer\" or \"client\", got {0:?}")]
    Mode(String),
    #[error("bus endpoint {0:?} is not of the form proto/address, e.g. tcp/127.0.0.1:7447")]
    Endpoint(String),
    #[error("zenoh configuration: {0}")]
    Zenoh(String),
}

/// The `[bus]` section of a service's config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    /// "peer" (default) or "client" (talk through a zenohd router).
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`; `tcp/127.0.0.1:0` picks a free port.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// UDP multicast scouting: off by default (it fails in containers and CI).
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 config file used instead of the fields above. The `ZENOH_CONFIG`
    /// environment variable, when set, overrides this too.
    pub zenoh_config_file: Option<String>,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![],
            multicast_scouting: false,
            zenoh_config_file: None,
        }
    }
}

impl BusConfig {
    /// Checks the fields before any session is opened, so a bad config fails with its name.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.mode != "peer" && self.mode != "client" {
            return Err(ConfigError::Mode(self.mode.clone()));
        }
        for endpoint in self.listen.iter().chain(&self.connect) {
            match endpoint.split_once('/') {
                Some((proto, addr)) if !proto.is_empty() && !addr.is_empty() => {}
                _ => return Err(ConfigError::Endpoint(endpoint.clone())),
            }
        }
        Ok(())
    }

    /// The Zenoh config: `ZENOH_CONFIG` or `zenoh_config_file` if given, else built from the fields.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, ConfigError> {
        let file = std::env::var("ZENOH_CONFIG")
            .ok()
            .filter(|f| !f.is_empty())
            .or_else(|| self.zenoh_config_file.clone());
        if let Some(file) = file {
            return zenoh::Config::from_file(&file)
                .map_err(|e| ConfigError::Zenoh(format!("{file}: {e}")));
        }
        self.validate()?;
        let mut config = zenoh::Config::default();
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| ConfigError::Zenoh(format!("{key}: {e}")))
        };
        set(&mut config, "mode", json_string(&self.mode))?;
        set(&mut config, "listen/endpoints", json_list(&self.listen))?;
        set(&mut config, "connect/endpoints", json_list(&self.connect))?;
        set(
            &mut config,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        // Peers that connect to one peer learn of the others by gossip and connect directly.
        set(&mut config, "scouting/gossip/enabled", "true".into())?;
        // Keep retrying a connect endpoint that is not up yet instead of failing the start.
        set(&mut config, "connect/timeout_ms", "-1".into())?;
        set(&mut config, "connect/exit_on_failure", "false".into())?;
        Ok(config)
    }
}

fn json_string(value: &str) -> String {
    serde_json::Value::String(value.to_string()).to_string()
}

fn json_list(values: &[String]) -> String {
    serde_json::Value::from(values.to_vec()).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_peer_on_loopback_without_multicast() {
        let config = BusConfig::default().to_zenoh().unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        assert!(
            config
                .get_json("listen/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:0")
        );
    }

    #[test]
    fn bad_fields_are_named() {
        let mut c = BusConfig {
            mode: "router".into(),
            ..Default::default()
        };
        assert!(matches!(c.validate(), Err(ConfigError::Mode(_))));
        c.mode = "peer".into();
        c.connect = vec!["127.0.0.1:7447".into()];
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("127.0.0.1:7447"), "{err}");
    }
}
