//! The HTTP gateway. It takes trace jobs over REST ([`api`], described by OpenAPI in [`docs`]),
//! keeps every job in an embedded SQLite file so a restart loses none ([`store`]), runs them on
//! their cells over the bus and re-attaches to running ones after a restart ([`runner`]), streams
//! their progress ([`events`]), exports their points ([`export`]), scores each traced edge against
//! the scene's ground truth when the scene has one ([`report`]), shows the fleet's health
//! ([`cells`], [`fleet`]) and metrics ([`metrics`]), guards mutating requests with a bearer token
//! and reads with another when configured ([`auth`]), slowing down wrong ones ([`throttle`]), and
//! serves HTTPS when given a certificate ([`tls`]). A fleet job splits a region of the workpiece
//! among cells by reach ([`fleet_plan`], [`split`]), runs the parts at once and stitches their
//! edges into one ([`fleet_jobs`], [`stitch`]). A dashboard page for people is at `/`
//! ([`dashboard`]). The runner watches the cells' liveliness ([`cell_watch`]) to end a job whose
//! cell service went away, and resyncs running jobs with their cells after a lost link
//! ([`resync`]).

pub mod api;
pub mod auth;
pub mod cell_watch;
pub mod cells;
pub mod config;
pub mod dashboard;
pub mod docs;
pub mod error;
pub mod events;
pub mod export;
pub mod fleet;
pub mod fleet_jobs;
pub mod fleet_plan;
pub mod job;
pub mod metrics;
pub mod recorder;
pub mod report;
pub mod request;
pub mod resync;
pub mod routes;
pub mod runner;
pub mod snapshot;
pub mod split;
pub mod state;
pub mod stitch;
pub mod store;
pub mod throttle;
pub mod tls;

use axum::serve::ListenerExt;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// After a shutdown request, how long requests in flight may take to finish.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);
/// What the gateway's session stamps in the headers it sends where a cell's would be.
pub const GATEWAY: &str = "gateway";

/// What the gateway serves with, besides its bus: its config, the API's token check, the HTTP
/// listener, already bound, and the TLS config when it serves HTTPS.
pub struct Setup {
    pub config: config::GatewayConfig,
    pub auth: auth::Auth,
    pub listener: tokio::net::TcpListener,
    pub tls: Option<Arc<tokio_rustls::rustls::ServerConfig>>,
}

/// Runs the gateway until the process is stopped (SIGTERM or Ctrl-C); once it serves, `ready`
/// learns where it listens (HTTP and Zenoh).
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let config = config::GatewayConfig::load(config_path)?;
    let auth = auth::Auth::from_config(
        &config.auth,
        |name| std::env::var(name).ok(),
        |path| std::fs::read_to_string(path),
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
    if auth.is_open() {
        tracing::warn!(
            "DEVELOPMENT MODE: no API token configured ([auth] token_env or token_file in {}); anyone who can reach the gateway can submit and cancel jobs and e-stop cells",
            config_path.display()
        );
    } else if !auth.guards_reads() {
        tracing::info!(
            "reads of jobs and cells are open: no read token configured ([auth] read_token_env or read_token_file in {})",
            config_path.display()
        );
    }
    let tls = config
        .http
        .tls
        .as_ref()
        .map(tls::server_config)
        .transpose()
        .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
    let shutdown = edgetrace_bus::Shutdown::on_signals()?;
    let bus = edgetrace_bus::Bus::open(&config.bus, &GATEWAY.parse()?).await?;
    let listener = tokio::net::TcpListener::bind(&config.http.listen)
        .await
        .map_err(|e| anyhow::anyhow!("[http] listen {}: {e}", config.http.listen))?;
    let served = serve(
        bus.clone(),
        Setup {
            config,
            auth,
            listener,
            tls,
        },
        shutdown,
        ready,
    )
    .await;
    bus.close().await;
    served
}

/// Serves the API on `setup`'s listener and runs jobs over `bus` until `shutdown` fires; then
/// stops taking requests, lets those in flight finish (for [`SHUTDOWN_GRACE`] at most) and
/// returns, leaving the session to the caller. Once it serves, `ready` learns where.
pub async fn serve(
    bus: edgetrace_bus::Bus,
    setup: Setup,
    shutdown: edgetrace_bus::Shutdown,
    ready: &edgetrace_bus::ReadyFile,
) -> anyhow::Result<()> {
    let Setup {
        config,
        auth,
        listener,
        tls,
    } = setup;
    let store = Arc::new(store::JobStore::open(Path::new(&config.store.path))?);
    let fleet = fleet::Fleet::new(Arc::new(metrics::Metrics::new()));
    fleet.watch(&bus).await?;
    let scheme = if tls.is_some() { "https" } else { "http" };
    tracing::info!("gateway listening on {scheme}://{}", listener.local_addr()?);
    let runner =
        runner::Runner::new(bus.clone(), store.clone()).with_recording(config.recording_settings());
    tokio::spawn(runner.clone().watch_cells());
    tokio::spawn(runner.clone().dispatch_forever());
    ready.report(&bus, Some(listener.local_addr()?)).await?;
    let app = routes::router(
        state::AppState {
            store,
            runner,
            fleet,
        },
        auth,
    );
    // On SIGTERM or Ctrl-C: stop taking requests, give those in flight a moment to finish (an
    // event stream would last as long as its job, so it is cut after the grace). Jobs are in
    // the store: a restarted gateway carries on with them.
    let stopping = shutdown.clone();
    let serve = serve_http(
        listener,
        tls,
        app,
        async move { stopping.requested().await },
    );
    tokio::select! {
        served = serve => served?,
        _ = async {
            shutdown.requested().await;
            tokio::time::sleep(SHUTDOWN_GRACE).await;
        } => tracing::warn!("requests still open {SHUTDOWN_GRACE:?} after the shutdown: cut"),
    }
    tracing::info!("gateway stopped");
    Ok(())
}

/// Serves `app` on `listener`, over HTTPS when `tls` is given, until `stop` completes; then lets
/// the requests in flight finish. Each request carries its client's address
/// (`ConnectInfo<SocketAddr>`), which the API's token throttle counts wrong tokens by.
async fn serve_http(
    listener: tokio::net::TcpListener,
    tls: Option<Arc<tokio_rustls::rustls::ServerConfig>>,
    app: axum::Router,
    stop: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let app = app.into_make_service_with_connect_info::<SocketAddr>();
    match tls {
        None => {
            axum::serve(listener, app)
                .with_graceful_shutdown(stop)
                .await
        }
        // axum gives `ConnectInfo<SocketAddr>` for a listener of its own, or one wrapped by
        // `tap_io` whose address is a `SocketAddr`: the TLS listener is wrapped, with nothing
        // to do on each connection.
        Some(config) => {
            let listener = tls::TlsListener::new(listener, config).tap_io(|_| ());
            axum::serve(listener, app)
                .with_graceful_shutdown(stop)
                .await
        }
    }
}
