//! The Zenoh session configuration every service shares: peer mode, explicit endpoints,
//! multicast scouting off unless asked for, mutual TLS when `[bus.tls]` names a certificate,
//! a second session that holds the liveliness token alone when `presence_connect` names its
//! endpoints, and a `ZENOH_CONFIG` file override.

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
    #[error(
        "bus.tls is set, so every endpoint must be tls/... or quic/...: {0:?} would be an unauthenticated link"
    )]
    PlainEndpoint(String),
    #[error("bus.tls.{field}: cannot read {path:?}: {reason}")]
    TlsFile {
        field: &'static str,
        path: String,
        reason: String,
    },
}

/// The `[bus.tls]` section: mutual TLS on every link. The service presents `certificate`
/// (whose common name is what the router's access control knows it by) and trusts only peers
/// whose certificate `root_ca` signed. `edgetrace certs` makes all three files.
///
/// One cell file serves the cell's four services, each with a certificate of its own: `{service}`
/// in a path stands for the running service's name (`camera`, `detector`, `kinematics`,
/// `arm-driver`, `calibration`, `gateway`), as the binary sets it with [`set_service_name`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The CA certificate (PEM) that signed the router's and every service's certificate.
    pub root_ca: String,
    /// This service's certificate (PEM), e.g. `/run/secrets/cell-1-{service}.pem`.
    pub certificate: String,
    /// This service's private key (PEM, PKCS#8), e.g. `/run/secrets/cell-1-{service}.key`.
    pub private_key: String,
}

static SERVICE_NAME: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// Names the service this process runs, for `{service}` in `[bus.tls]` paths. The first call wins.
pub fn set_service_name(name: &str) {
    let _ = SERVICE_NAME.set(name.to_string());
}

impl TlsConfig {
    /// The paths with `{service}` replaced (left as it is when no service name was set, so the
    /// file check names the unresolved path).
    pub fn resolved(&self) -> TlsConfig {
        let fill = |path: &str| match SERVICE_NAME.get() {
            Some(name) => path.replace("{service}", name),
            None => path.to_string(),
        };
        TlsConfig {
            root_ca: fill(&self.root_ca),
            certificate: fill(&self.certificate),
            private_key: fill(&self.private_key),
        }
    }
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
    /// Endpoints of a second session that holds this service's liveliness token and nothing
    /// else (e.g. `tls/router:7447`); empty (the default): the token is on the one session.
    /// The compose stack's data goes over QUIC (`connect = ["quic/router:7447"]`), since
    /// zenoh-link-tls 1.10.2 drops busy TLS links (docs/deployment.md), and its tokens over TLS
    /// on TCP, whose link closes the moment its process dies: over UDP that death would show
    /// only when the session's lease ran out (10 s).
    pub presence_connect: Vec<String>,
    /// UDP multicast scouting: off by default (it fails in containers and CI).
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 config file used instead of the fields above. The `ZENOH_CONFIG`
    /// environment variable, when set, overrides this too.
    pub zenoh_config_file: Option<String>,
    /// Mutual TLS (`[bus.tls]`); without it links are plain TCP (the demo's loopback default).
    pub tls: Option<TlsConfig>,
    /// Zenoh's shared memory for large messages (frames) to peers on this host; on by default:
    /// `edgetrace bench shm` measured half the CPU per 848x480 frame on both ends, and the
    /// same frame rates (docs/performance.md). Links to other hosts use the network whatever
    /// this says.
    pub shared_memory: bool,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![],
            presence_connect: vec![],
            multicast_scouting: false,
            zenoh_config_file: None,
            tls: None,
            shared_memory: true,
        }
    }
}

impl BusConfig {
    /// Checks the fields before any session is opened, so a bad config fails with its name.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.mode != "peer" && self.mode != "client" {
            return Err(ConfigError::Mode(self.mode.clone()));
        }
        for endpoint in self
            .listen
            .iter()
            .chain(&self.connect)
            .chain(&self.presence_connect)
        {
            match endpoint.split_once('/') {
                Some((proto, addr)) if !proto.is_empty() && !addr.is_empty() => {}
                _ => return Err(ConfigError::Endpoint(endpoint.clone())),
            }
            let authenticated = endpoint.starts_with("tls/") || endpoint.starts_with("quic/");
            if self.tls.is_some() && !authenticated {
                return Err(ConfigError::PlainEndpoint(endpoint.clone()));
            }
        }
        Ok(())
    }

    /// The config of the presence session (`presence_connect`): this one, connecting only
    /// there and listening nowhere. `None` when the token shares the one session.
    pub fn presence_session(&self) -> Option<BusConfig> {
        if self.presence_connect.is_empty() {
            return None;
        }
        Some(BusConfig {
            listen: vec![],
            connect: self.presence_connect.clone(),
            presence_connect: vec![],
            ..self.clone()
        })
    }

    /// Checks that the `[bus.tls]` files can be read, so a missing certificate fails with the
    /// field and the path before the session tries its links. `Bus::open` calls it.
    pub fn check_tls_files(&self) -> Result<(), ConfigError> {
        if let Some(tls) = &self.tls {
            let tls = tls.resolved();
            for (field, path) in [
                ("root_ca", &tls.root_ca),
                ("certificate", &tls.certificate),
                ("private_key", &tls.private_key),
            ] {
                std::fs::File::open(path).map_err(|e| ConfigError::TlsFile {
                    field,
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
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
        // A link that goes (the router restarted, the network cut) is retried soon and then
        // every second, so a client is back within about a second of its router (Zenoh's
        // default backs off to once every 4 s).
        set(
            &mut config,
            "connect/retry",
            r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#.into(),
        )?;
        if let Some(tls) = self.tls.as_ref().map(TlsConfig::resolved) {
            // The same certificate serves both ends of a link: when this service connects
            // (client side) and when a peer connects to one of its listeners (server side).
            let base = "transport/link/tls";
            set(
                &mut config,
                &format!("{base}/root_ca_certificate"),
                json_string(&tls.root_ca),
            )?;
            set(
                &mut config,
                &format!("{base}/connect_certificate"),
                json_string(&tls.certificate),
            )?;
            set(
                &mut config,
                &format!("{base}/connect_private_key"),
                json_string(&tls.private_key),
            )?;
            set(
                &mut config,
                &format!("{base}/listen_certificate"),
                json_string(&tls.certificate),
            )?;
            set(
                &mut config,
                &format!("{base}/listen_private_key"),
                json_string(&tls.private_key),
            )?;
            set(&mut config, &format!("{base}/enable_mtls"), "true".into())?;
        }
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
    fn tls_sets_mutual_tls_and_refuses_plain_endpoints() {
        let dir = tempfile::tempdir().unwrap();
        let file = |name: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, "pem").unwrap();
            path.to_string_lossy().into_owned()
        };
        let tls = TlsConfig {
            root_ca: file("ca.pem"),
            certificate: file("svc.pem"),
            private_key: file("svc.key"),
        };
        let mut c = BusConfig {
            mode: "client".into(),
            listen: vec![],
            connect: vec!["tls/router:7447".into()],
            tls: Some(tls.clone()),
            ..Default::default()
        };
        let config = c.to_zenoh().unwrap();
        assert_eq!(
            config.get_json("transport/link/tls/enable_mtls").unwrap(),
            "true"
        );
        assert!(
            config
                .get_json("transport/link/tls/connect_certificate")
                .unwrap()
                .contains("svc.pem")
        );
        c.connect = vec!["tcp/router:7447".into()];
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("tcp/router:7447"), "{err}");
        c.connect = vec!["quic/router:7447".into()];
        c.presence_connect = vec!["udp/router:7447".into()];
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("udp/router:7447"), "{err}");
        c.presence_connect = vec!["tls/router:7447".into()];
        c.validate().unwrap();
        let presence = c.presence_session().unwrap();
        assert_eq!(presence.connect, ["tls/router:7447"]);
        assert!(presence.listen.is_empty() && presence.presence_session().is_none());
        assert_eq!(presence.tls, c.tls);
        c.tls = Some(TlsConfig {
            private_key: "/nowhere/svc.key".into(),
            ..tls
        });
        let err = c.check_tls_files().unwrap_err().to_string();
        assert!(
            err.contains("private_key") && err.contains("/nowhere/svc.key"),
            "{err}"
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
