//! HTTPS: the gateway's certificate chain and private key, read from the PEM files `[http.tls]`
//! names into a rustls server config (the rustls and ring the bus's Zenoh already uses), and a
//! listener that does each connection's TLS handshake before axum serves it. Handshakes run on
//! tasks of their own, so a client that stalls in one holds up no other; one that takes longer
//! than [`HANDSHAKE_TIMEOUT`] is dropped, as is one that does not speak TLS.

use crate::config::HttpTlsConfig;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::pki_types::pem::{self, PemObject};
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::{self, ServerConfig};
use tokio_rustls::server::TlsStream;

/// How long a client may take over its TLS handshake.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Why `[http.tls]` gives no usable certificate; each names the field and its file.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("[http.tls] {field}: reading {path}: {source}")]
    Read {
        field: &'static str,
        path: String,
        source: std::io::Error,
    },
    #[error("[http.tls] {field}: {path} holds no {what} in PEM: {source}")]
    Pem {
        field: &'static str,
        path: String,
        what: &'static str,
        source: pem::Error,
    },
    #[error(
        "[http.tls] certificate {certificate} and private_key {private_key} are refused: {source}"
    )]
    Refused {
        certificate: String,
        private_key: String,
        source: rustls::Error,
    },
}

/// The crypto of rustls's ring provider, which the tree already builds for Zenoh. rustls
/// deprecates it for having no post-quantum key exchange; its other provider, aws-lc-rs, would
/// build a C library for the sake of this one listener.
#[allow(deprecated)]
pub fn crypto_provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn pem_error(
    field: &'static str,
    path: &str,
    what: &'static str,
) -> impl FnOnce(pem::Error) -> TlsError + use<> {
    let path = path.to_string();
    move |source| TlsError::Pem {
        field,
        path,
        what,
        source,
    }
}

fn read(field: &'static str, path: &str) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read {
        field,
        path: path.to_string(),
        source,
    })
}

/// The server config of `[http.tls]`: HTTP/1.1 over TLS 1.2 or 1.3 with the certificate chain
/// and key its files hold.
pub fn server_config(config: &HttpTlsConfig) -> Result<Arc<ServerConfig>, TlsError> {
    let chain = read("certificate", &config.certificate)?;
    let chain = CertificateDer::pem_slice_iter(&chain)
        .collect::<Result<Vec<_>, _>>()
        .and_then(|chain| {
            if chain.is_empty() {
                Err(pem::Error::NoItemsFound)
            } else {
                Ok(chain)
            }
        })
        .map_err(pem_error("certificate", &config.certificate, "certificate"))?;
    let key = read("private_key", &config.private_key)?;
    let key = PrivateKeyDer::from_pem_slice(&key).map_err(pem_error(
        "private_key",
        &config.private_key,
        "private key",
    ))?;
    let refused = |source| TlsError::Refused {
        certificate: config.certificate.clone(),
        private_key: config.private_key.clone(),
        source,
    };
    let mut server = ServerConfig::builder_with_provider(crypto_provider())
        .with_safe_default_protocol_versions()
        .map_err(refused)?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .map_err(refused)?;
    server.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Arc::new(server))
}

/// Accepts TCP connections and hands them on once their TLS handshake is done.
pub struct TlsListener {
    tcp: TcpListener,
    acceptor: TlsAcceptor,
    handshakes: JoinSet<Option<(TlsStream<TcpStream>, SocketAddr)>>,
}

impl TlsListener {
    pub fn new(tcp: TcpListener, config: Arc<ServerConfig>) -> Self {
        Self {
            tcp,
            acceptor: TlsAcceptor::from(config),
            handshakes: JoinSet::new(),
        }
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            tokio::select! {
                (tcp, client) = axum::serve::Listener::accept(&mut self.tcp) => {
                    let acceptor = self.acceptor.clone();
                    self.handshakes.spawn(async move {
                        match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
                            Ok(Ok(tls)) => Some((tls, client)),
                            Ok(Err(e)) => {
                                tracing::debug!(%client, "TLS handshake failed: {e}");
                                None
                            }
                            Err(_) => {
                                tracing::debug!(%client, "no TLS handshake within {HANDSHAKE_TIMEOUT:?}");
                                None
                            }
                        }
                    });
                }
                // Only an empty set may fail this pattern (then nothing can finish before the
                // next connection is taken). A failed handshake failing it would switch the
                // branch off for the rest of this `select!`, leaving the next one unserved.
                Some(done) = self.handshakes.join_next() => {
                    if let Ok(Some(accepted)) = done {
                        return accepted;
                    }
                }
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        self.tcp.local_addr()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn files(dir: &std::path::Path, certificate: &str, key: &str) -> HttpTlsConfig {
        let (c, k) = (dir.join("gateway.pem"), dir.join("gateway.key"));
        std::fs::write(&c, certificate).unwrap();
        std::fs::write(&k, key).unwrap();
        HttpTlsConfig {
            certificate: c.display().to_string(),
            private_key: k.display().to_string(),
        }
    }

    #[test]
    fn a_certificate_and_its_key_make_a_config_and_each_fault_names_its_field_and_file() {
        let dir = tempfile::tempdir().unwrap();
        let key = rcgen::KeyPair::generate().unwrap();
        let params = rcgen::CertificateParams::new(vec!["localhost".to_string()]).unwrap();
        let cert = params.self_signed(&key).unwrap();
        let good = files(dir.path(), &cert.pem(), &key.serialize_pem());
        assert_eq!(
            server_config(&good).unwrap().alpn_protocols,
            [b"http/1.1".to_vec()]
        );

        let missing = HttpTlsConfig {
            certificate: dir.path().join("nope.pem").display().to_string(),
            ..good.clone()
        };
        let e = server_config(&missing).unwrap_err().to_string();
        assert!(
            e.contains("[http.tls] certificate") && e.contains("nope.pem"),
            "{e}"
        );
        let no_key = HttpTlsConfig {
            private_key: dir.path().join("nope.key").display().to_string(),
            ..good.clone()
        };
        let e = server_config(&no_key).unwrap_err().to_string();
        assert!(
            e.contains("[http.tls] private_key") && e.contains("nope.key"),
            "{e}"
        );

        let other = tempfile::tempdir().unwrap();
        let swapped = files(other.path(), &key.serialize_pem(), &cert.pem());
        let e = server_config(&swapped).unwrap_err().to_string();
        assert!(
            e.contains("[http.tls] certificate") && e.contains("holds no certificate"),
            "{e}"
        );
        let other = tempfile::tempdir().unwrap();
        let not_its_key = rcgen::KeyPair::generate().unwrap();
        let mismatched = files(other.path(), &cert.pem(), &not_its_key.serialize_pem());
        let e = server_config(&mismatched).unwrap_err().to_string();
        assert!(e.contains("refused"), "{e}");
    }
}
