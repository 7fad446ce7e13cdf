//! The Zenoh session that reaches an arm's ROS 2 graph: its mode, its endpoints and rmw_zenoh's
//! own environment variables, turned into a `zenoh::Config`.
//!
//! Which mode works depends on where edgetrace runs relative to the arm's `rmw_zenohd`:
//! - **client** (the default): every sample goes through the router named in `connect`. It
//!   works wherever that router is reachable: on the robot's computer, on another host, or
//!   through a router of edgetrace's own bridged to the robot's.
//! - **peer**: as rmw_zenoh's own nodes are, gossip through the router and direct links to the
//!   peers it tells of. `rmw_zenohd`'s default config does not relay between peers
//!   (`routing/router/peers_failover_brokering: false`), and the robot's nodes listen on its
//!   localhost, so peer mode reaches them only from the robot's own computer.
//!
//! Of rmw_zenoh's environment (what a ROS user already sets for their nodes):
//! - `ZENOH_SESSION_CONFIG_URI`: a Zenoh config file, the base in place of the built-in one (for
//!   what the cell file has no field for: TLS, authentication, buffers). The mode and the
//!   endpoints still come from the cell file.
//! - `ZENOH_CONFIG_OVERRIDE`: `key=value` pairs separated by `;`, each value JSON5, applied
//!   last, over the cell file too, as rmw_zenoh applies it over its own config.
//! - `ROS_DOMAIN_ID` is read by the arm-driver's config, where the domain is chosen.
//!
//! The environment comes in as a lookup function, so this module reads nothing itself.
//!
//! Opening a Zenoh session blocks its thread until the endpoints answer (zenoh 1.x's `open` is
//! synchronous under its future), so the config gives up after [`OPEN_ATTEMPT`] with an error
//! rather than waiting for ever, and the caller, which opens it on a blocking thread, tries
//! again: a robot's router that comes up later is still joined, and a shutdown meanwhile waits
//! one attempt at most.

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;
use thiserror::Error;

/// How long one attempt to open the session waits for its endpoints.
pub const OPEN_ATTEMPT: Duration = Duration::from_secs(2);

/// The environment variable naming a Zenoh config file to start from.
pub const CONFIG_URI_VAR: &str = "ZENOH_SESSION_CONFIG_URI";
/// The environment variable with `key=value;…` overrides applied last.
pub const CONFIG_OVERRIDE_VAR: &str = "ZENOH_CONFIG_OVERRIDE";

/// How the session joins the ROS 2 side.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Through the router: works from any host that reaches it.
    #[default]
    Client,
    /// As rmw_zenoh's nodes: direct links to the arm's peers, found by the router's gossip.
    Peer,
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Mode::Client => "client",
            Mode::Peer => "peer",
        })
    }
}

/// Everything that decides the session's config.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionSettings {
    pub mode: Mode,
    /// Zenoh endpoints of the ROS 2 side, e.g. `tcp/10.0.0.2:7447`.
    pub connect: Vec<String>,
    /// A Zenoh config file to start from (`ZENOH_SESSION_CONFIG_URI`).
    pub base_file: Option<PathBuf>,
    /// `ZENOH_CONFIG_OVERRIDE`'s pairs, in order.
    pub overrides: Vec<(String, String)>,
}

#[derive(Debug, Error, PartialEq)]
pub enum SessionError {
    #[error("{CONFIG_OVERRIDE_VAR}: {0}")]
    Override(String),
    #[error("{CONFIG_URI_VAR} = {path}: {reason}")]
    BaseFile { path: String, reason: String },
    #[error("zenoh {key} = {value}: {reason}")]
    Key {
        key: String,
        value: String,
        reason: String,
    },
}

impl SessionSettings {
    /// The cell file's mode and endpoints, with what `env` gives of rmw_zenoh's variables.
    pub fn new(
        mode: Mode,
        connect: Vec<String>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, SessionError> {
        let set = |name| env(name).filter(|v| !v.trim().is_empty());
        let overrides = match set(CONFIG_OVERRIDE_VAR) {
            Some(text) => parse_overrides(&text)?,
            None => Vec::new(),
        };
        Ok(Self {
            mode,
            connect,
            base_file: set(CONFIG_URI_VAR).map(PathBuf::from),
            overrides,
        })
    }

    /// One line for the log: the mode, the endpoints and where the rest came from.
    pub fn describe(&self) -> String {
        let mut line = format!("{} of {}", self.mode, self.connect.join(", "));
        if let Some(file) = &self.base_file {
            line += &format!(", based on {}", file.display());
        }
        if !self.overrides.is_empty() {
            let keys: Vec<&str> = self.overrides.iter().map(|(k, _)| k.as_str()).collect();
            line += &format!(", {CONFIG_OVERRIDE_VAR} setting {}", keys.join(", "));
        }
        line
    }

    /// What to check when no joint state arrives over this session.
    pub fn what_to_check(&self) -> String {
        let mut advice = format!(
            "check that a Zenoh router (the arm's rmw_zenohd) listens at {} and that the arm's nodes are up on it (`ros2 node list` on the robot), and that domain and distro match the arm's stack",
            self.connect.join(", ")
        );
        if self.mode == Mode::Peer {
            advice += "; in peer mode the joint states come straight from the arm's nodes, which rmw_zenohd does not relay (peers_failover_brokering is off by default) and which listen on the robot's localhost: from another host use mode = \"client\"";
        }
        advice
    }

    /// The Zenoh config: the base file or the built-in base, the mode's settings, the endpoints
    /// and the open's timeout, then the overrides.
    pub fn config(&self) -> Result<zenoh::Config, SessionError> {
        let mut config = match &self.base_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| SessionError::BaseFile {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        let endpoints = self
            .connect
            .iter()
            .map(|e| format!("{e:?}"))
            .collect::<Vec<_>>()
            .join(", ");
        let mut settings = vec![
            ("mode", format!("\"{}\"", self.mode)),
            ("connect/endpoints", format!("[{endpoints}]")),
            // The caller retries: one attempt must not block for ever (module doc).
            ("connect/timeout_ms", OPEN_ATTEMPT.as_millis().to_string()),
            ("connect/exit_on_failure", "true".to_string()),
        ];
        if self.base_file.is_none() {
            settings.extend([
                ("scouting/multicast/enabled", "false".to_string()),
                // Joint states are small, and the workspace builds zenoh with shared memory.
                ("transport/shared_memory/enabled", "false".to_string()),
            ]);
            settings.extend(match self.mode {
                Mode::Client => vec![("listen/endpoints", "[]".to_string())],
                Mode::Peer => vec![
                    ("scouting/gossip/enabled", "true".to_string()),
                    // As rmw_zenoh's nodes: reachable by the robot's other peers on this host.
                    ("listen/endpoints", "[\"tcp/127.0.0.1:0\"]".to_string()),
                ],
            });
        }
        let overrides = self.overrides.iter().map(|(k, v)| (k.as_str(), v.clone()));
        for (key, value) in settings.into_iter().chain(overrides) {
            config
                .insert_json5(key, &value)
                .map_err(|e| SessionError::Key {
                    key: key.to_string(),
                    value: value.clone(),
                    reason: e.to_string(),
                })?;
        }
        Ok(config)
    }
}

/// `key=value;key=value`, as rmw_zenoh reads `ZENOH_CONFIG_OVERRIDE`. A `;` inside brackets,
/// braces or quotes belongs to the value; empty pairs (a trailing `;`) are skipped.
pub fn parse_overrides(text: &str) -> Result<Vec<(String, String)>, SessionError> {
    let mut pairs = Vec::new();
    for part in split_top_level(text) {
        let part = part.trim();
        if part.is_empty() {
            continue;
        }
        let (key, value) = part
            .split_once('=')
            .ok_or_else(|| SessionError::Override(format!("{part:?} is not key=value")))?;
        let (key, value) = (key.trim(), value.trim());
        if key.is_empty() || value.is_empty() {
            return Err(SessionError::Override(format!(
                "{part:?} has an empty key or value"
            )));
        }
        pairs.push((key.to_string(), value.to_string()));
    }
    Ok(pairs)
}

fn split_top_level(text: &str) -> Vec<&str> {
    let (mut parts, mut depth, mut quote, mut start) = (Vec::new(), 0i32, None, 0);
    for (i, c) in text.char_indices() {
        match (quote, c) {
            (Some(q), _) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') => quote = Some(c),
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            (None, ';') if depth <= 0 => {
                parts.push(&text[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&text[start..]);
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn no_env(_: &str) -> Option<String> {
        None
    }

    fn assert_mode_and_endpoint(config: &zenoh::Config, mode: &str, endpoint: &str) {
        assert_eq!(config.get_json("mode").unwrap(), format!("\"{mode}\""));
        let endpoints = config.get_json("connect/endpoints").unwrap();
        assert!(endpoints.contains(endpoint), "{endpoints}");
    }

    fn settings(mode: Mode) -> SessionSettings {
        SessionSettings::new(mode, vec!["tcp/10.0.0.2:7447".into()], no_env).unwrap()
    }

    #[test]
    fn client_mode_connects_to_the_router_and_listens_nowhere() {
        let config = settings(Mode::Client).config().unwrap();
        assert_mode_and_endpoint(&config, "client", "tcp/10.0.0.2:7447");
        assert_eq!(config.get_json("listen/endpoints").unwrap(), "[]");
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
    }

    #[test]
    fn peer_mode_gossips_and_listens_on_localhost_as_rmw_zenoh_nodes_do() {
        let config = settings(Mode::Peer).config().unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(config.get_json("scouting/gossip/enabled").unwrap(), "true");
        assert!(
            config
                .get_json("listen/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:0")
        );
        assert!(settings(Mode::Peer).what_to_check().contains("client"));
        assert!(!settings(Mode::Client).what_to_check().contains("peer mode"));
    }

    #[test]
    fn a_bad_endpoint_names_the_key() {
        let bad = SessionSettings::new(Mode::Client, vec!["not an endpoint".into()], no_env);
        let e = bad.unwrap().config().unwrap_err();
        assert!(e.to_string().contains("connect/endpoints"), "{e}");
    }

    #[test]
    fn overrides_are_split_at_top_level_semicolons_and_applied_last() {
        let text = r#"connect/endpoints=["tcp/10.0.0.3:7447";"tcp/10.0.0.4:7447"]; transport/unicast/max_links = 2;"#;
        assert_eq!(
            parse_overrides(text).unwrap(),
            vec![
                (
                    "connect/endpoints".to_string(),
                    r#"["tcp/10.0.0.3:7447";"tcp/10.0.0.4:7447"]"#.to_string()
                ),
                ("transport/unicast/max_links".to_string(), "2".to_string()),
            ]
        );
        let env = |name: &str| {
            (name == CONFIG_OVERRIDE_VAR)
                .then(|| r#"connect/endpoints=["tcp/10.0.0.3:7447"]"#.into())
        };
        let s = SessionSettings::new(Mode::Client, vec!["tcp/10.0.0.2:7447".into()], env).unwrap();
        let endpoints = s.config().unwrap().get_json("connect/endpoints").unwrap();
        assert!(endpoints.contains("10.0.0.3") && !endpoints.contains("10.0.0.2"));
        assert!(
            s.describe().contains("connect/endpoints"),
            "{}",
            s.describe()
        );
    }

    #[test]
    fn bad_overrides_and_a_missing_base_file_are_errors_naming_the_variable() {
        for bad in ["mode", "=\"peer\"", "mode="] {
            let e = parse_overrides(bad).unwrap_err().to_string();
            assert!(e.starts_with(CONFIG_OVERRIDE_VAR), "{bad}: {e}");
        }
        let env = |name: &str| (name == CONFIG_OVERRIDE_VAR).then(|| "mode=\"router\"x".into());
        let s = SessionSettings::new(Mode::Client, vec!["tcp/10.0.0.2:7447".into()], env).unwrap();
        assert!(matches!(s.config(), Err(SessionError::Key { .. })));
        let env = |name: &str| (name == CONFIG_URI_VAR).then(|| "/nonexistent/zenoh.json5".into());
        let e = SessionSettings::new(Mode::Client, vec![], env)
            .unwrap()
            .config()
            .unwrap_err()
            .to_string();
        assert!(e.starts_with(CONFIG_URI_VAR), "{e}");
    }

    #[test]
    fn a_base_file_gives_the_rest_and_the_cell_file_the_mode_and_endpoints() {
        let dir =
            std::env::temp_dir().join(format!("edgetrace-ros2-session-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("session.json5");
        std::fs::write(
            &file,
            r#"{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:7447"] }, transport: { unicast: { max_links: 3 } } }"#,
        )
        .unwrap();
        let path = file.display().to_string();
        let env = |name: &str| (name == CONFIG_URI_VAR).then(|| path.clone());
        let s = SessionSettings::new(Mode::Client, vec!["tcp/10.0.0.2:7447".into()], env).unwrap();
        let config = s.config().unwrap();
        assert_mode_and_endpoint(&config, "client", "tcp/10.0.0.2:7447");
        assert_eq!(config.get_json("transport/unicast/max_links").unwrap(), "3");
        assert!(s.describe().contains("based on"), "{}", s.describe());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
