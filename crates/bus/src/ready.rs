//! The ready file: how a service started with port 0 tells whoever started it where it
//! listens. Every listener binds port 0 (or the configured port) and the service writes, once
//! it is up, the endpoints it actually got as one JSON object ([`Endpoints`]). The file is
//! written whole and renamed into place, so a reader that sees it sees all of it. Whoever
//! started the service waits for the file with [`Endpoints::wait_for`] instead of picking a
//! "free" port in advance, which races with every other socket on the machine.

use crate::Bus;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Where a running service can be reached.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Endpoints {
    /// The Zenoh locators the service's session listens on, e.g. `tcp/127.0.0.1:40123`.
    pub zenoh: Vec<String>,
    /// The HTTP address, for a service that serves HTTP (the gateway).
    #[serde(default)]
    pub http: Option<SocketAddr>,
}

/// Why a ready file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ReadyError {
    #[error("writing the ready file {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} did not appear within {timeout:?}")]
    Timeout { path: PathBuf, timeout: Duration },
    #[error("the ready file {path} is not valid: {message}")]
    Invalid { path: PathBuf, message: String },
    /// The wait's `alive` check failed (e.g. the process that was to write the file exited).
    #[error("the ready file {path} is not valid: {reason}")]
    Abandoned {
        path: PathBuf,
        reason: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl Endpoints {
    /// The locators `bus` listens on, and `http` if the service serves HTTP.
    pub async fn of(bus: &Bus, http: Option<SocketAddr>) -> Self {
        Self {
            zenoh: bus.listening().await,
            http,
        }
    }

    /// The first Zenoh locator, for a peer to connect to.
    pub fn zenoh_endpoint(&self) -> Option<&str> {
        self.zenoh.first().map(String::as_str)
    }

    /// Writes the file atomically: to a sibling first, then renamed over `path`.
    pub fn write(&self, path: &Path) -> Result<(), ReadyError> {
        let fail = |source| ReadyError::Write {
            path: path.to_path_buf(),
            source,
        };
        let text = serde_json::to_vec(self).expect("endpoints serialise");
        let partial = path.with_extension("partial");
        std::fs::write(&partial, text).map_err(fail)?;
        std::fs::rename(&partial, path).map_err(fail)
    }

    /// Reads the file, waiting for it to appear for up to `timeout`; `alive` is asked between
    /// looks and may end the wait early (e.g. with the exit status of the process that was to
    /// write it).
    pub fn wait_for(
        path: &Path,
        timeout: Duration,
        mut alive: impl FnMut() -> Result<(), Box<dyn std::error::Error + Send + Sync>>,
    ) -> Result<Self, ReadyError> {
        let deadline = Instant::now() + timeout;
        loop {
            match std::fs::read(path) {
                Ok(bytes) => {
                    return serde_json::from_slice(&bytes).map_err(|e| ReadyError::Invalid {
                        path: path.to_path_buf(),
                        message: e.to_string(),
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => {
                    return Err(ReadyError::Invalid {
                        path: path.to_path_buf(),
                        message: e.to_string(),
                    });
                }
            }
            alive().map_err(|reason| ReadyError::Abandoned {
                path: path.to_path_buf(),
                reason,
            })?;
            if Instant::now() >= deadline {
                return Err(ReadyError::Timeout {
                    path: path.to_path_buf(),
                    timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Where a service writes its [`Endpoints`] once it is up, if anywhere (`--ready-file`).
#[derive(Debug, Clone, Default)]
pub struct ReadyFile(pub Option<PathBuf>);

impl ReadyFile {
    /// Logs where the service listens and writes the ready file if one was asked for.
    pub async fn report(&self, bus: &Bus, http: Option<SocketAddr>) -> Result<(), ReadyError> {
        let endpoints = Endpoints::of(bus, http).await;
        tracing::info!(zenoh = ?endpoints.zenoh, http = ?endpoints.http, "listening");
        match &self.0 {
            Some(path) => endpoints.write(path),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_file_reads_back_and_a_missing_one_times_out() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("svc.ready.json");
        let endpoints = Endpoints {
            zenoh: vec!["tcp/127.0.0.1:40123".into()],
            http: Some("127.0.0.1:8080".parse().unwrap()),
        };
        endpoints.write(&path).unwrap();
        let read = Endpoints::wait_for(&path, Duration::from_secs(1), || Ok(())).unwrap();
        assert_eq!(read, endpoints);
        assert!(!path.with_extension("partial").exists());

        let missing = dir.path().join("none.json");
        let e = Endpoints::wait_for(&missing, Duration::from_millis(50), || Ok(())).unwrap_err();
        assert!(matches!(e, ReadyError::Timeout { .. }), "{e}");
        let e = Endpoints::wait_for(
            &missing,
            Duration::from_secs(5),
            || Err("exited (1)".into()),
        )
        .unwrap_err();
        assert!(e.to_string().contains("exited (1)"), "{e}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_session_on_port_0_reports_the_port_it_got() {
        let config = crate::BusConfig {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..Default::default()
        };
        let bus = Bus::open(&config, &"cell-1".parse().unwrap())
            .await
            .unwrap();
        let zenoh = bus.listening().await;
        assert_eq!(zenoh.len(), 1, "{zenoh:?}");
        let port: u16 = zenoh[0].rsplit(':').next().unwrap().parse().unwrap();
        assert_ne!(port, 0, "{zenoh:?}");
        // Someone else can connect to it.
        let other = crate::BusConfig {
            connect: vec![zenoh[0].clone()],
            ..Default::default()
        };
        let peer = Bus::open(&other, &"cell-1".parse().unwrap()).await.unwrap();
        peer.close().await;
        bus.close().await;
    }
}
