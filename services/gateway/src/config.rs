//! The gateway's config file: where it listens, where the job store lives, the bus, and where
//! the API token comes from.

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

/// Where the bearer token for mutating requests comes from: an environment variable or a file
/// (not both). With neither, the gateway runs open (development mode) and says so at start-up.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// Name of the environment variable holding the token, e.g. "EDGETRACE_TOKEN".
    pub token_env: Option<String>,
    /// A file whose content (surrounding whitespace trimmed) is the token.
    pub token_file: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    /// Address to serve HTTP on, e.g. "127.0.0.1:8080".
    pub listen: String,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8080".into(),
        }
    }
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
