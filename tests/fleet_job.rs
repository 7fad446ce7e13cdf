//! A fleet job end to end: two simulated Mover6 cells (separate processes, Zenoh peers on
//! loopback) stand 0.45 m apart along the 1 m `aerostructure-1000` edge, more than either
//! reaches from its place. Each announces its robot, base pose and reach on `cell/info`, which
//! `GET /v1/cells` shows; one job over both with the edge's approximate start and end is split
//! by reach, each cell traces its part at once, and the stitched edge covers the whole true
//! edge with no gap, scored against the simulator's ground truth overall and per cell. A second
//! such job, cancelled as soon as a part traces, ends `cancelled` with every part, both arms
//! stop, and a cell then traces a short stretch again.

mod common;

use common::*;
use serde_json::{Value, json};
use std::path::Path;
use std::time::Duration;

/// Each cell's base along world y, metres.
const CELLS: [(&str, f64); 2] = [("cell-a", 0.25), ("cell-b", -0.20)];
/// The edge's approximate ends: the plate's front top edge runs along y at x = 0.5.
const START: [f64; 3] = [0.5, 0.5, 0.22];
const END: [f64; 3] = [0.5, -0.5, 0.22];

/// A simulated cell with its base `base_y` along world y, looking at the 1 m plate.
fn start_cell(dir: &Path, cell: &str, base_y: f64, gateway: &str) -> Children {
    let config = CellFile::sim(cell, &[gateway.to_string()])
        .base_at(0.0, base_y)
        .set("camera", "scene", "aerostructure-1000")
        .set("camera", "rate_hz", 6.0)
        .write_in(dir);
    common::start_cell(&config, dir)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_cells_trace_one_edge_split_by_reach_and_stitched_without_gaps() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("gateway.toml");
    let store = dir.path().join("jobs.db");
    std::fs::write(&config, gateway_config(&store, &[], None)).unwrap();
    let gateway = start_gateway(&config, &dir.path().join("gateway.log"), &[]);
    let _cells: Vec<Children> = CELLS
        .iter()
        .map(|(cell, y)| start_cell(dir.path(), cell, *y, &gateway.zenoh))
        .collect();
    let base = gateway.base.clone();
    for (cell, _) in CELLS {
        wait_for_cell(&base, cell, Duration::from_secs(90)).await;
    }

    // The registry: each cell's robot, base pose in world, fixed, and reach.
    let cells = get_json(&base, "/v1/cells").await;
    for (cell, y) in CELLS {
        let entry = cells["cells"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["id"] == cell)
            .unwrap_or_else(|| panic!("{cell} missing: {cells}"));
        let info = &entry["info"];
        assert_eq!(info["robot_model"], "CPRMover6", "{entry}");
        assert_eq!(info["mobile"], false);
        let t = &info["base_translation"];
        assert!((t[1].as_f64().unwrap() - y).abs() < 1e-9, "{info}");
        assert!(info["edge_reach_m"].as_f64().unwrap() > 0.3);
    }

    // A region job over both: bad cells are refused before anything runs.
    let region = json!({"start": START, "end": END});
    let (status, refused) = post_job(
        &base,
        &json!({"cells": ["cell-a", "nowhere"], "region": region}).to_string(),
    )
    .await;
    assert_eq!((status, refused["field"].as_str()), (404, Some("cell")));
    let (status, job) = post_job(
        &base,
        &json!({"cells": ["cell-a", "cell-b"], "region": region}).to_string(),
    )
    .await;
    assert_eq!(status, 201, "{job}");
    assert_eq!(job["kind"], "fleet");
    let parts = job["plan"]["parts"].as_array().unwrap().clone();
    let cells_planned: Vec<&str> = parts.iter().map(|p| p["cell"].as_str().unwrap()).collect();
    assert_eq!(cells_planned, ["cell-a", "cell-b"]);
    // The parts overlap: the first ends past where the second begins.
    assert!(parts[0]["to_m"].as_f64().unwrap() > parts[1]["from_m"].as_f64().unwrap());
    let id = job["id"].as_str().unwrap();

    let done = wait_for_job(&base, id, Duration::from_secs(300)).await;
    let result = &done["result"];
    let summary = json!({
        "state": done["state"], "error": done["error"], "accuracy": result["accuracy"],
        "gaps": result["gaps"], "cells": result["cells"].as_array().map(|c| c.iter().map(|c| json!({"cell": c["cell"], "state": c["state"], "error": c["error"], "accuracy": c["accuracy"]})).collect::<Vec<_>>()),
    });
    assert_eq!(done["state"], "succeeded", "{summary}");
    let accuracy = &result["accuracy"];
    assert!(accuracy["coverage"].as_f64().unwrap() >= 0.98, "{summary}");
    assert!(accuracy["rms_mm"].as_f64().unwrap() <= 2.0, "{summary}");
    assert_eq!(result["gaps"], json!([]), "{summary}");
    // The stitched edge runs in order from the start to the end.
    let points: Vec<f64> = result["traced_points_world"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p[1].as_f64().unwrap())
        .collect();
    assert!(points.windows(2).all(|w| w[1] < w[0] + 1e-3), "{summary}");
    // Each cell traced its part: covered within its stretch, at sub-millimetre-class error.
    for cell in result["cells"].as_array().unwrap() {
        let a = &cell["accuracy"];
        assert!(a["coverage"].as_f64().unwrap() >= 0.95, "{summary}");
        assert!(a["rms_mm"].as_f64().unwrap() <= 2.0, "{summary}");
    }
    let part_jobs: Vec<Value> = {
        let mut v = Vec::new();
        for p in &parts {
            v.push(get_json(&base, &format!("/v1/jobs/{}", p["job"].as_str().unwrap())).await);
        }
        v
    };
    assert!(
        part_jobs
            .iter()
            .all(|j| j["parent"] == id && j["state"] == "succeeded")
    );
    eprintln!("fleet job: {summary}");

    // A second fleet job over both, cancelled once a part traces: every part ends cancelled
    // (whether it was tracing or still queued), so does the fleet job, and both arms stop.
    let session = zenoh_session(&gateway.zenoh).await;
    let (status, job) = post_job(
        &base,
        &json!({"cells": ["cell-a", "cell-b"], "region": region}).to_string(),
    )
    .await;
    assert_eq!(status, 201, "{job}");
    let id = job["id"].as_str().unwrap();
    let parts: Vec<String> = job["plan"]["parts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["job"].as_str().unwrap().to_string())
        .collect();
    // At once, while the fleet job itself may still be marked queued (its parts start first).
    wait_until_tracing(&base, &parts[0]).await;
    let response = http()
        .post(format!("{base}/v1/jobs/{id}/cancel"))
        .timeout(Duration::from_secs(30))
        .send()
        .await
        .unwrap();
    let status = response.status().as_u16();
    let cancelled: Value = response.json().await.unwrap();
    assert_eq!(
        (status, cancelled["state"].as_str()),
        (200, Some("cancelled")),
        "{cancelled}"
    );
    for part in &parts {
        let part = get_json(&base, &format!("/v1/jobs/{part}")).await;
        assert_eq!(part["state"], "cancelled", "{part}");
        assert!(
            part["error"].as_str().unwrap().contains("cancelled"),
            "{part}"
        );
    }
    for (cell, _) in CELLS {
        assert_arm_still(&session, cell).await;
    }

    // The cells take work again: a short stretch on one of them succeeds.
    let short = json!({"start": [0.5, 0.30, 0.22], "end": [0.5, 0.15, 0.22]});
    let (status, job) = post_job(
        &base,
        &json!({"cells": ["cell-a"], "region": short}).to_string(),
    )
    .await;
    assert_eq!(status, 201, "{job}");
    let done = wait_for_job(&base, job["id"].as_str().unwrap(), Duration::from_secs(120)).await;
    assert_eq!(done["state"], "succeeded", "{}", done["error"]);
    let traced = done["result"]["accuracy"]["points"].as_u64().unwrap();
    assert!(traced > 50, "{}", done["result"]["accuracy"]);
}
