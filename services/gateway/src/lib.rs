//! The HTTP gateway. It takes trace jobs over REST ([`api`], described by OpenAPI in [`docs`]),
//! keeps every job in an embedded SQLite file so a restart loses none ([`store`]), runs them on
//! their cells over the bus and re-attaches to running ones after a restart ([`runner`]), streams
//! their progress ([`events`]), exports their points ([`export`]), scores each traced edge
//! against the scene's ground truth when the scene has one ([`report`]), shows the fleet's health
//! ([`cells`], [`fleet`]) and metrics ([`metrics`]), and guards mutating requests with a bearer
//! token ([`auth`]). A fleet job splits a region of the workpiece among cells by reach
//! ([`fleet_plan`], [`split`]), runs the parts at once and stitches their edges into one
//! ([`fleet_jobs`], [`stitch`]). A dashboard page for people is at `/` ([`dashboard`]).

pub mod api;
pub mod auth;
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
pub mod metrics;
pub mod report;
pub mod runner;
pub mod snapshot;
pub mod split;
pub mod stitch;
pub mod store;

use std::path::Path;
use std::sync::Arc;

/// Runs the gateway until the process is stopped.
pub async fn run(config_path: &Path) -> anyhow::Result<()> {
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
    }
    let store = Arc::new(store::JobStore::open(Path::new(&config.store.path))?);
    let bus = edgetrace_bus::Bus::open(&config.bus, "gateway").await?;
    let fleet = fleet::Fleet::new(Arc::new(metrics::Metrics::new()));
    fleet.watch(&bus).await?;
    let runner = runner::Runner::new(bus, store.clone());
    tokio::spawn(runner.clone().dispatch_forever());
    let app = api::router(
        api::AppState {
            store,
            runner,
            fleet,
        },
        auth,
    );
    let listener = tokio::net::TcpListener::bind(&config.http.listen)
        .await
        .map_err(|e| anyhow::anyhow!("[http] listen {}: {e}", config.http.listen))?;
    tracing::info!("gateway listening on http://{}", listener.local_addr()?);
    axum::serve(listener, app).await?;
    Ok(())
}
