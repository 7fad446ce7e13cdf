//! HTTPS end to end in process: a CA and a gateway certificate for localhost and 127.0.0.1 made
//! with rcgen, the gateway's config naming them in `[http.tls]`, and the gateway's own `serve`
//! (its store in a temporary file, a Zenoh session alone on loopback) on 127.0.0.1 port 0. A
//! client that trusts the CA gets its answers, by either name, the read token checked as over
//! plain HTTP (which takes each request's client address); a client that does not trust the CA,
//! and a plain-HTTP request, get nothing, and the gateway serves on after them.

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use edgetrace_gateway::auth::Auth;
use edgetrace_gateway::config::GatewayConfig;
use edgetrace_gateway::{Setup, tls};
use hyper_util::rt::TokioIo;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::TcpStream;
use tokio_rustls::TlsConnector;
use tokio_rustls::rustls::pki_types::{CertificateDer, ServerName};
use tokio_rustls::rustls::{ClientConfig, RootCertStore};

const TOKEN: &str = "https-test-token-0123456789";
const READ_TOKEN: &str = "https-read-token-0123456789";

/// Makes a CA and a certificate it signs for `names`, writes the certificate and its key to
/// `dir` (`gateway.pem`, `gateway.key`) and returns the CA's certificate.
fn make_certificates(dir: &Path, names: &[&str]) -> CertificateDer<'static> {
    let mut ca = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::CrlSign,
    ];
    ca.distinguished_name
        .push(rcgen::DnType::CommonName, "edgetrace test CA");
    let ca = rcgen::CertifiedIssuer::self_signed(ca, rcgen::KeyPair::generate().unwrap()).unwrap();
    let key = rcgen::KeyPair::generate().unwrap();
    let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
    let leaf = rcgen::CertificateParams::new(names)
        .unwrap()
        .signed_by(&key, &ca)
        .unwrap();
    std::fs::write(dir.join("gateway.pem"), leaf.pem()).unwrap();
    std::fs::write(dir.join("gateway.key"), key.serialize_pem()).unwrap();
    ca.der().clone()
}

fn client_trusting(ca: Option<CertificateDer<'static>>) -> TlsConnector {
    let mut roots = RootCertStore::empty();
    if let Some(ca) = ca {
        roots.add(ca).unwrap();
    }
    let config = ClientConfig::builder_with_provider(tls::crypto_provider())
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    TlsConnector::from(Arc::new(config))
}

/// One HTTP/1.1 GET of `path` over `io`, with the bearer token if given: the status and body.
async fn get(
    io: impl AsyncRead + AsyncWrite + Unpin + Send + 'static,
    path: &str,
    token: Option<&str>,
) -> hyper::Result<(StatusCode, String)> {
    let (mut sender, connection) = hyper::client::conn::http1::handshake(TokioIo::new(io)).await?;
    tokio::spawn(connection);
    let mut request = Request::get(path).header(header::HOST, "localhost");
    if let Some(token) = token {
        request = request.header(header::AUTHORIZATION, format!("Bearer {token}"));
    }
    let response = sender
        .send_request(request.body(Body::empty()).unwrap())
        .await?;
    let status = response.status();
    let body = axum::body::to_bytes(Body::new(response.into_body()), usize::MAX)
        .await
        .unwrap();
    Ok((status, String::from_utf8_lossy(&body).into_owned()))
}

/// A GET over TLS to `name` at `address`, trusting `ca`.
async fn get_over_tls(
    address: SocketAddr,
    name: &str,
    ca: Option<CertificateDer<'static>>,
    path: &str,
    token: Option<&str>,
) -> std::io::Result<(StatusCode, String)> {
    let tcp = TcpStream::connect(address).await?;
    let name = ServerName::try_from(name.to_string()).unwrap();
    let tls = client_trusting(ca).connect(name, tcp).await?;
    get(tls, path, token).await.map_err(std::io::Error::other)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gateway_serves_https_to_a_client_that_trusts_its_ca() {
    let dir = tempfile::tempdir().unwrap();
    let ca = make_certificates(dir.path(), &["localhost", "127.0.0.1"]);
    let config_file = dir.path().join("gateway.toml");
    std::fs::write(
        &config_file,
        format!(
            "[http]\nlisten = \"127.0.0.1:0\"\n[http.tls]\ncertificate = {:?}\nprivate_key = {:?}\n[store]\npath = {:?}\n[bus]\nlisten = [\"tcp/127.0.0.1:0\"]\n",
            dir.path().join("gateway.pem"),
            dir.path().join("gateway.key"),
            dir.path().join("jobs.db"),
        ),
    )
    .unwrap();
    let config = GatewayConfig::load(&config_file).unwrap();
    let tls = tls::server_config(config.http.tls.as_ref().unwrap()).unwrap();
    let bus = edgetrace_bus::Bus::open(&config.bus, &edgetrace_gateway::GATEWAY.parse().unwrap())
        .await
        .unwrap();
    let listener = tokio::net::TcpListener::bind(&config.http.listen)
        .await
        .unwrap();
    let address = listener.local_addr().unwrap();
    let shutdown = edgetrace_bus::Shutdown::new();
    let ready = edgetrace_bus::ReadyFile(None);
    let setup = Setup {
        config,
        auth: Auth::with_token(TOKEN).with_read_token(READ_TOKEN),
        listener,
        tls: Some(tls),
    };
    let gateway = edgetrace_gateway::serve(bus, setup, shutdown.clone(), &ready);
    let (served, ()) = tokio::join!(gateway, clients(address, ca, &shutdown));
    served.unwrap();
}

/// What the clients see; then the gateway is asked to stop.
async fn clients(
    address: SocketAddr,
    ca: CertificateDer<'static>,
    shutdown: &edgetrace_bus::Shutdown,
) {
    // Trusted, by either name the certificate is for; the read token checked as over HTTP.
    for name in ["localhost", "127.0.0.1"] {
        let (status, body) = get_over_tls(address, name, Some(ca.clone()), "/", None)
            .await
            .unwrap();
        assert_eq!(status, StatusCode::OK, "{name}: {body}");
        assert!(body.contains("edgetrace"), "{body:.200}");
    }
    let jobs = get_over_tls(address, "localhost", Some(ca.clone()), "/v1/jobs", None)
        .await
        .unwrap();
    assert_eq!(jobs.0, StatusCode::UNAUTHORIZED, "{}", jobs.1);
    let jobs = get_over_tls(
        address,
        "localhost",
        Some(ca.clone()),
        "/v1/jobs",
        Some(READ_TOKEN),
    )
    .await
    .unwrap();
    assert_eq!(jobs, (StatusCode::OK, r#"{"jobs":[]}"#.to_string()));

    // Not trusted: the handshake fails. Plain HTTP to the HTTPS port: no answer. The gateway
    // serves on after both (a few rounds: a failed handshake finishing while the next
    // connection is taken once left that one unserved).
    for round in 0..5 {
        let e = get_over_tls(address, "localhost", None, "/", None)
            .await
            .unwrap_err();
        assert!(e.to_string().contains("certificate"), "{e}");
        let tcp = TcpStream::connect(address).await.unwrap();
        let plain = get(tcp, "/", None).await;
        assert!(plain.is_err(), "{plain:?}");
        let served = get_over_tls(address, "localhost", Some(ca.clone()), "/docs", None);
        let (status, _) = tokio::time::timeout(Duration::from_secs(5), served)
            .await
            .unwrap_or_else(|_| panic!("round {round}: no answer after a failed handshake"))
            .unwrap();
        assert_eq!(status, StatusCode::OK);
    }
    shutdown.request();
}
