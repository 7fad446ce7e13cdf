//! The HTTP gateway. It takes trace jobs over REST ([`api`]), keeps every job in an embedded
//! SQLite file so a restart loses none ([`store`]), runs them on their cells over the bus
//! ([`runner`]), and scores each traced edge against the scene's ground truth when the scene has
//! one ([`report`]).

pub mod api;
pub mod config;
pub mod report;
pub mod runner;
pub mod store;

use std::path::Path;
use std::sync::Arc;

/// Runs the gateway until the process is stopped.
pub async fn run(config_path: &Path) -> anyhow::Result<()> {
    let config = config::GatewayConfig::load(config_path)?;
    let store = Arc::new(store::JobStore::open(Path::new(&config.store.path))?);
    let recovered = store.recover_after_restart()?;
    if recovered > 0 {
        tracing::warn!("{recovered} job(s) were running when the gateway stopped; marked failed");
    }
    let bus = edgetrace_bus::Bus::open(&config.bus, "gateway").await?;
    let runner = runner::Runner::new(bus, store.clone());
    tokio::spawn(runner.clone().dispatch_forever());
    let app = api::router(api::AppState { store, runner });
    let listener = tokio::net::TcpListener::bind(&config.http.listen)
        .await
        .map_err(|e| anyhow::anyhow!("[http] listen {}: {e}", config.http.listen))?;
    tracing::info!("gateway listening on http://{}", listener.local_addr()?);
    axum::serve(listener, app).await?;
    Ok(())
}
