//! Nothing lost when the gateway dies: a real gateway process and a simulated cell (separate
//! processes, Zenoh peers on loopback). The gateway is SIGKILLed while one job traces and another
//! waits; restarted on the same SQLite file, it re-attaches to the running job, which then
//! succeeds with its full result, and the queued one, still queued, runs next: jobs run first in,
//! first out, even two submitted within one millisecond. A job whose
//! cell's kinematics died with the gateway fails with the reason instead of being dropped.

mod common;

use common::*;
use std::time::Duration;

const CELL: &str = "cell-1";

async fn submit(base: &str) -> String {
    let (status, job) = post_job(base, &format!(r#"{{"cell": "{CELL}"}}"#)).await;
    assert_eq!(status, 201, "{job}");
    job["id"].as_str().unwrap().to_string()
}

/// Waits until the job is moving along the edge (past its first segment's progress report).
async fn wait_until_tracing(base: &str, id: &str) {
    wait_for_job_state(base, id, Duration::from_secs(120), |j| {
        j["state"] == "running" && j["progress"]["phase"] == "tracing"
    })
    .await;
}

/// Waits (10 s at most) until the cell's `service` no longer shows alive to a session
/// connected to `endpoint`.
async fn wait_until_gone(endpoint: &str, service: &str) {
    let config = edgetrace_bus::BusConfig {
        connect: vec![endpoint.to_string()],
        ..Default::default()
    };
    let bus = edgetrace_bus::Bus::open(&config, &"observer".parse().unwrap())
        .await
        .unwrap();
    let what = format!("{service} gone after it was killed");
    wait_for(&what, Duration::from_secs(10), Duration::ZERO, async || {
        let alive = bus
            .alive_services(Duration::from_millis(500))
            .await
            .unwrap();
        if alive.iter().any(|(c, s)| c == CELL && s == service) {
            std::ops::ControlFlow::Continue(format!("{alive:?}"))
        } else {
            std::ops::ControlFlow::Break(())
        }
    })
    .await;
    bus.close().await;
}

fn kill(children: &mut Children) {
    for child in &mut children.0 {
        child.kill().unwrap(); // SIGKILL: no chance to clean up
        child.wait().unwrap();
    }
    children.0.clear();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_gateway_loses_no_job() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("gateway.toml");
    let store = dir.path().join("jobs.db");
    std::fs::write(&first, gateway_config(&store, &[], None)).unwrap();
    let log = dir.path().join("gateway.log");
    let Gateway {
        process: mut gateway,
        base,
        zenoh,
    } = start_gateway(&first, &log, &[]);
    let (mut cell, cell_endpoints) = start_sim_cell(dir.path(), CELL, &[zenoh]);
    // A restarted gateway gets new ports: it connects to the cell, which is still there.
    let config = dir.path().join("gateway-restarted.toml");
    std::fs::write(&config, gateway_config(&store, &cell_endpoints, None)).unwrap();
    wait_for_cell(&base, CELL, Duration::from_secs(180)).await;

    let running = submit(&base).await;
    let queued = submit(&base).await;
    wait_until_tracing(&base, &running).await;
    // First in, first out: the job submitted second waits, whichever of the two ids sorts first.
    let job = get_json(&base, &format!("/v1/jobs/{queued}")).await;
    assert_eq!(job["state"], "queued", "the second job did not wait: {job}");
    kill(&mut gateway);

    // Restarted on the same file: both jobs are still there, in the state they were in.
    let Gateway {
        process: mut gateway,
        base,
        ..
    } = start_gateway(&config, &log, &[]);
    let job = get_json(&base, &format!("/v1/jobs/{queued}")).await;
    assert_eq!(job["state"], "queued", "{job}");
    let job = get_json(&base, &format!("/v1/jobs/{running}")).await;
    assert_eq!(job["state"], "running", "{job}");

    // The running job was re-attached: it ends with the cell's full result, scored.
    let first = wait_for_job(&base, &running, Duration::from_secs(180)).await;
    assert_eq!(first["state"], "succeeded", "{first}");
    let accuracy = &first["result"]["accuracy"];
    assert!(accuracy["coverage"].as_f64().unwrap() >= 0.95, "{accuracy}");
    assert!(accuracy["rms_mm"].as_f64().unwrap() <= 2.0, "{accuracy}");
    // The queued job then runs on the freed cell.
    let second = wait_for_job(&base, &queued, Duration::from_secs(180)).await;
    assert_eq!(second["state"], "succeeded", "{second}");

    // A running job whose cell's kinematics died with the gateway: failed, with the reason.
    let orphan = submit(&base).await;
    wait_until_tracing(&base, &orphan).await;
    kill(&mut gateway);
    let kinematics = CELL_SERVICES
        .iter()
        .position(|s| *s == "kinematics")
        .unwrap();
    cell.0[kinematics].kill().unwrap();
    cell.0[kinematics].wait().unwrap();
    // The dead peer's liveliness token is gone from the cell before the gateway asks for it.
    wait_until_gone(&cell_endpoints[0], "kinematics").await;
    let Gateway {
        process: _gateway,
        base,
        ..
    } = start_gateway(&config, &log, &[]);
    let job = wait_for_job(&base, &orphan, Duration::from_secs(60)).await;
    assert_eq!(job["state"], "failed", "{job}");
    let error = job["error"].as_str().unwrap();
    assert!(
        error.contains("restarted") && error.contains("kinematics"),
        "{error}"
    );
    let jobs = get_json(&base, "/v1/jobs").await;
    assert_eq!(jobs["jobs"].as_array().unwrap().len(), 3, "{jobs}");
}
