//! The gateway's config file: where it listens (and with which certificate, for HTTPS), where
//! the job store lives, the bus, and where the API tokens come from.

use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayConfig {
    #[serde(default)]
    pub http: HttpConfig,
    #[serde(default)]
    pub store: StoreConfig,
    #[serde(default)]
    pub bus: edgetrace_bus::BusConfig,
    #[serde(default)]
    pub auth: AuthConfig,
    #[serde(default)]
    pub recording: RecordingConfig,
}

/// Each job's recording (`<dir>/<job id>.mcap`).
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordingConfig {
    /// Record jobs at all.
    pub enabled: bool,
    /// Where recordings go; unset: a `recordings` folder beside the job store.
    pub dir: Option<String>,
    /// At most one frame (with the edge found in it) per this many seconds; > 0.
    pub frame_interval_s: f64,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: None,
            frame_interval_s: 1.0,
        }
    }
}

/// Where the API's bearer tokens come from, each from an environment variable or a file (not
/// both): the write token, for mutating requests, and the read token, which reads of job and
/// cell data then need (or the write token). With neither, the gateway runs open (development
/// mode) and says so at start-up; with the write token only, reads are open.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// Name of the environment variable holding the write token, e.g. "EDGETRACE_TOKEN".
    pub token_env: Option<String>,
    /// A file whose content (surrounding whitespace trimmed) is the write token.
    pub token_file: Option<String>,
    /// Name of the environment variable holding the read token, e.g. "EDGETRACE_READ_TOKEN".
    pub read_token_env: Option<String>,
    /// A file whose content (surrounding whitespace trimmed) is the read token.
    pub read_token_file: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    /// Address to serve HTTP on, e.g. "127.0.0.1:8080".
    pub listen: String,
    /// Serve HTTPS with this certificate instead of plain HTTP.
    pub tls: Option<HttpTlsConfig>,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8080".into(),
            tls: None,
        }
    }
}

/// `[http.tls]`: the gateway's certificate for HTTPS. Read at start-up: a missing or unreadable
/// file stops the gateway, naming it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HttpTlsConfig {
    /// PEM file of the certificate chain, the gateway's own certificate first.
    pub certificate: String,
    /// PEM file of the certificate's private key (PKCS#8, PKCS#1 or SEC1).
    pub private_key: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoreConfig {
    /// The SQLite file jobs are kept in.
    pub path: String,
}

impl Default for StoreConfig {
    fn default() -> Self {
        Self {
            path: "edgetrace-jobs.db".into(),
        }
    }
}

impl GatewayConfig {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
        let config: Self =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        config
            .bus
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: [bus] {e}", path.display()))?;
        let interval = config.recording.frame_interval_s;
        if !(interval.is_finite() && interval > 0.0) {
            anyhow::bail!(
                "{}: [recording] frame_interval_s must be a positive number of seconds, got {interval}",
                path.display()
            );
        }
        Ok(config)
    }

    /// Where recordings go and how densely, or `None` when recording is off.
    pub fn recording_settings(&self) -> Option<crate::recorder::RecordingSettings> {
        let r = &self.recording;
        r.enabled.then(|| crate::recorder::RecordingSettings {
            dir: match &r.dir {
                Some(dir) => dir.into(),
                None => Path::new(&self.store.path)
                    .parent()
                    .unwrap_or(Path::new("."))
                    .join("recordings"),
            },
            frame_interval_s: r.frame_interval_s,
        })
    }
}
