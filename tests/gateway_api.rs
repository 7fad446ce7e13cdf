//! The gateway's API end to end, against a real gateway process with an API token and a
//! simulated cell (separate processes, Zenoh peers on loopback): mutating requests without the
//! token are refused with a JSON 401 while reads stay open; the cell's health lists every
//! service up with the age of its last message; a job's Server-Sent Events run from its state
//! changes through progress to the result, which the CSV and PLY downloads match point for
//! point; Prometheus metrics count the job and the detector's frames; a queued job cancels at
//! once and a running one stops its arm; a fleet-wide e-stop stops the arm and cancels its job.
//! With a read token as well, reads of jobs and cells need it (or the write token), in the header
//! or the `access_token` query, while the page and the API description stay open; 200 wrong
//! tokens from one loopback address are refused, with 429 and Retry-After from the sixth on, while
//! the right tokens still work from another address and not from the throttled one.

mod common;

use common::*;
use serde_json::Value;
use std::net::IpAddr;
use std::time::Duration;

const CELL: &str = "cell-1";
const TOKEN: &str = "test-token-0123456789abcdef";
const READ_TOKEN: &str = "test-read-token-0123456789abcdef";

fn authed(request: reqwest::RequestBuilder) -> reqwest::RequestBuilder {
    request.header("authorization", format!("Bearer {TOKEN}"))
}

async fn send(request: reqwest::RequestBuilder) -> (u16, Value) {
    let response = request.send().await.unwrap();
    let status = response.status().as_u16();
    (status, response.json().await.unwrap())
}

async fn submit(base: &str) -> String {
    let (status, job) = send(
        authed(http().post(format!("{base}/v1/jobs"))).json(&serde_json::json!({ "cell": CELL })),
    )
    .await;
    assert_eq!(status, 201, "{job}");
    job["id"].as_str().unwrap().to_string()
}

/// Reads a job's event stream to its end: (event name, data) pairs.
async fn read_events(base: &str, id: &str) -> Vec<(String, Value)> {
    // No overall timeout: the stream lasts as long as the job.
    let client = reqwest::Client::new();
    let mut response = client
        .get(format!("{base}/v1/jobs/{id}/events"))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let mut text = String::new();
    let read = async {
        while let Some(chunk) = response.chunk().await.unwrap() {
            text.push_str(&String::from_utf8_lossy(&chunk));
        }
    };
    tokio::time::timeout(Duration::from_secs(240), read)
        .await
        .expect("the event stream did not end with the job");
    text.split("\n\n")
        .filter_map(|block| {
            let field = |name: &str| {
                block
                    .lines()
                    .find_map(|l| l.strip_prefix(name).map(|v| v.trim().to_string()))
            };
            Some((
                field("event:")?,
                serde_json::from_str(&field("data:")?).unwrap(),
            ))
        })
        .collect()
}

fn metric(text: &str, name_and_labels: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name_and_labels)?.trim().parse().ok())
        .unwrap_or_else(|| panic!("{name_and_labels} not in the metrics"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_api_is_secured_live_and_stops_arms() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("gateway.toml");
    let store = dir.path().join("jobs.db");
    std::fs::write(
        &config,
        gateway_config(&store, &[], Some("EDGETRACE_TEST_TOKEN")),
    )
    .unwrap();
    let gateway = start_gateway(
        &config,
        &dir.path().join("gateway.log"),
        &[("EDGETRACE_TEST_TOKEN", TOKEN)],
    );
    let (_cell, _) = start_sim_cell(dir.path(), CELL, std::slice::from_ref(&gateway.zenoh));
    let base = gateway.base.clone();
    wait_for_cell(&base, CELL, Duration::from_secs(180)).await;

    // Mutating requests need the token; reads do not.
    let job = serde_json::json!({ "cell": CELL });
    for request in [
        http().post(format!("{base}/v1/jobs")).json(&job),
        http()
            .post(format!("{base}/v1/jobs"))
            .header("authorization", "Bearer not-the-token-0123456789")
            .json(&job),
        http().post(format!("{base}/v1/estop")),
        http().post(format!("{base}/v1/cells/{CELL}/estop")),
    ] {
        let (status, body) = send(request).await;
        assert_eq!(
            (status, body["field"].as_str()),
            (401, Some("Authorization")),
            "{body}"
        );
    }
    // Every other error is JSON too, saying what was wrong.
    for (request, status, field) in [
        (authed(http().put(format!("{base}/v1/jobs"))), 405, None),
        (http().get(format!("{base}/v1/nothing-here")), 404, None),
        (
            authed(http().post(format!("{base}/v1/jobs")))
                .header("content-type", "text/plain")
                .body(r#"{"cell": "cell-1"}"#),
            415,
            Some("Content-Type"),
        ),
        (
            http().get(format!("{base}/v1/jobs/no-such-job/result.csv")),
            404,
            Some("id"),
        ),
    ] {
        let (got, body) = send(request).await;
        assert_eq!((got, body["field"].as_str()), (status, field), "{body}");
        assert!(body["error"].is_string(), "{body}");
    }
    assert!(
        get_json(&base, "/v1/jobs").await["jobs"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    let doc = get_json(&base, "/openapi.json").await;
    assert!(doc["paths"]["/v1/jobs/{id}/cancel"]["post"].is_object());

    // Health: every service up, each heard from recently (kinematics is quiet until a job).
    let heard = |cell: &Value, service: &str| -> Option<(bool, Option<f64>)> {
        let health = cell["services"]
            .as_array()?
            .iter()
            .find(|s| s["name"] == service)?;
        Some((health["up"] == true, health["last_message_age_s"].as_f64()))
    };
    let every = Duration::from_millis(300);
    let cell = wait_for(
        "every service heard from",
        Duration::from_secs(30),
        every,
        async || {
            let cells = get_json(&base, "/v1/cells").await;
            let cell = cells["cells"][0].clone();
            let all_heard = ["arm-driver", "camera", "detector"]
                .iter()
                .all(|s| heard(&cell, s).is_some_and(|(_, age)| age.is_some()));
            done_if(cell, all_heard)
        },
    )
    .await;
    assert_eq!(
        (cell["id"].as_str(), cell["ready"].as_bool()),
        (Some(CELL), Some(true)),
        "{cell}"
    );
    assert!(cell["current_job"].is_null(), "{cell}");
    for service in CELL_SERVICES {
        let (up, age) =
            heard(&cell, service).unwrap_or_else(|| panic!("{service} missing: {cell}"));
        assert!(up, "{service} down: {cell}");
        if *service != "kinematics" {
            let age = age.unwrap();
            assert!(age < 3.0, "{service} last heard {age} s ago");
        }
    }

    // A job, live: state changes, progress, then the result, and the stream ends.
    let id = submit(&base).await;
    let events = read_events(&base, &id).await;
    let names: Vec<&str> = events.iter().map(|(n, _)| n.as_str()).collect();
    assert!(
        events
            .iter()
            .any(|(n, d)| n == "state" && d["state"] == "running"),
        "{names:?}"
    );
    assert!(names.contains(&"progress"), "{names:?}");
    let (last, job) = events.last().unwrap();
    assert_eq!(last, "result", "{names:?}");
    assert_eq!(job["state"], "succeeded", "{job}");
    // Progress moves while the tool does: the traced length, from the measured joints, never
    // goes back and takes at least ten different values before the end.
    let traced: Vec<f64> = events
        .iter()
        .filter(|(n, _)| n == "progress")
        .filter_map(|(_, d)| d["progress"]["traced_length_m"].as_f64())
        .collect();
    assert!(
        traced.windows(2).all(|w| w[1] >= w[0]),
        "traced length went back: {traced:?}"
    );
    let mut distinct = traced.clone();
    distinct.dedup();
    assert!(
        distinct.iter().filter(|&&m| m > 0.0).count() >= 10,
        "progress did not move during the trace: {traced:?}"
    );
    let observations: Vec<u64> = events
        .iter()
        .filter(|(n, _)| n == "progress")
        .filter_map(|(_, d)| d["progress"]["observations"].as_u64())
        .collect();
    assert!(
        observations.last() > observations.first(),
        "observations did not grow: {observations:?}"
    );
    assert_eq!(job, &get_json(&base, &format!("/v1/jobs/{id}")).await);

    // The downloads carry the traced points of the result.
    let points: Vec<Vec<f64>> =
        serde_json::from_value(job["result"]["traced_points_world"].clone()).unwrap();
    assert!(points.len() > 10);
    let csv = http()
        .get(format!("{base}/v1/jobs/{id}/result.csv"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows, points);
    let ply = http()
        .get(format!("{base}/v1/jobs/{id}/result.ply"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        ply.contains(&format!("element vertex {}\n", points.len())),
        "{ply:.200}"
    );

    // Metrics: the job, and the detector's frames with their latency.
    let metrics = http()
        .get(format!("{base}/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert_eq!(metric(&metrics, "edgetrace_jobs{state=\"succeeded\"}"), 1.0);
    let rate = metric(
        &metrics,
        &format!("edgetrace_cell_frame_rate_hz{{cell=\"{CELL}\"}}"),
    );
    assert!(
        rate > 1.0 && rate <= 12.0,
        "frame rate {rate} Hz for a 10 Hz camera"
    );
    let detections = metric(
        &metrics,
        &format!("edgetrace_detection_latency_seconds_count{{cell=\"{CELL}\"}}"),
    );
    assert!(detections > 10.0, "{detections}");

    // Cancel: a queued job at once and it never runs; a running one stops its arm.
    let session = zenoh_session(&gateway.zenoh).await;
    let running = submit(&base).await;
    let queued = submit(&base).await;
    let (status, job) = send(authed(
        http().post(format!("{base}/v1/jobs/{queued}/cancel")),
    ))
    .await;
    assert_eq!(
        (status, job["state"].as_str()),
        (200, Some("cancelled")),
        "{job}"
    );
    wait_until_tracing(&base, &running).await;
    let (status, job) = send(authed(
        reqwest::Client::new().post(format!("{base}/v1/jobs/{running}/cancel")),
    ))
    .await;
    assert_eq!(
        (status, job["state"].as_str()),
        (200, Some("cancelled")),
        "{job}"
    );
    assert!(
        job["error"].as_str().unwrap().contains("cancelled"),
        "{job}"
    );
    assert_arm_still(&session, CELL).await;
    let (status, body) = send(authed(
        http().post(format!("{base}/v1/jobs/{running}/cancel")),
    ))
    .await;
    assert_eq!(
        (status, body["field"].as_str()),
        (409, Some("id")),
        "{body}"
    );
    let job = get_json(&base, &format!("/v1/jobs/{queued}")).await;
    assert_eq!(
        job["state"], "cancelled",
        "the cancelled queued job ran: {job}"
    );

    // A fleet-wide e-stop stops the arm and cancels the job on it.
    let tracing = submit(&base).await;
    wait_until_tracing(&base, &tracing).await;
    let (status, report) = send(authed(http().post(format!("{base}/v1/estop")))).await;
    assert_eq!(status, 200, "{report}");
    assert_eq!(report["stopped"], serde_json::json!([CELL]), "{report}");
    assert_eq!(
        report["cancelled_jobs"],
        serde_json::json!([tracing]),
        "{report}"
    );
    assert_arm_still(&session, CELL).await;
    let job = wait_for_job(&base, &tracing, Duration::from_secs(30)).await;
    assert_eq!(job["state"], "cancelled", "{job}");
    assert!(job["error"].as_str().unwrap().contains("e-stop"), "{job}");
}

/// An HTTP client whose connections come from `address` (any of 127.0.0.0/8 is loopback).
fn http_from(address: [u8; 4]) -> reqwest::Client {
    reqwest::Client::builder()
        .local_address(IpAddr::from(address))
        .timeout(Duration::from_secs(10))
        .build()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reads_need_the_read_token_and_wrong_tokens_are_slowed_per_address() {
    let dir = tempfile::tempdir().unwrap();
    let gateway = start_gateway_with_tokens(dir.path(), TOKEN, READ_TOKEN);
    let base = gateway.base.clone();
    let bearer = |token: &str| format!("Bearer {token}");

    // Open: the page and the API's description.
    for path in ["/", "/dashboard.js", "/openapi.json", "/docs"] {
        let response = http().get(format!("{base}{path}")).send().await.unwrap();
        assert_eq!(response.status().as_u16(), 200, "{path}");
    }
    // Reads of jobs and cells: the read token or the write token, as a header or in the query.
    for path in ["/v1/jobs", "/v1/cells", "/metrics"] {
        let (status, body) = send(http().get(format!("{base}{path}"))).await;
        assert_eq!(
            (status, body["field"].as_str()),
            (401, Some("Authorization"))
        );
        for token in [READ_TOKEN, TOKEN] {
            let response = http()
                .get(format!("{base}{path}"))
                .header("authorization", bearer(token))
                .send()
                .await
                .unwrap();
            assert_eq!(response.status().as_u16(), 200, "{path}");
            let response = http()
                .get(format!("{base}{path}?access_token={token}"))
                .send()
                .await
                .unwrap();
            assert_eq!(response.status().as_u16(), 200, "{path}?access_token=");
        }
    }
    // The read token starts nothing.
    let job = serde_json::json!({ "cell": CELL });
    let (status, body) = send(
        http()
            .post(format!("{base}/v1/jobs"))
            .header("authorization", bearer(READ_TOKEN))
            .json(&job),
    )
    .await;
    assert_eq!(status, 403, "{body}");

    // 200 wrong tokens from 127.0.0.2: refused, and from the sixth on without looking at the
    // token, 429 saying when to retry.
    let attacker = http_from([127, 0, 0, 2]);
    let mut statuses = Vec::new();
    for i in 0..200 {
        let response = attacker
            .get(format!("{base}/v1/jobs"))
            .header(
                "authorization",
                bearer(&format!("guess-{i:04}-0123456789abcdef")),
            )
            .send()
            .await
            .unwrap();
        let status = response.status().as_u16();
        if status == 429 {
            let retry: u64 = response.headers()["retry-after"]
                .to_str()
                .unwrap()
                .parse()
                .unwrap();
            assert!((1..=15 * 60).contains(&retry), "Retry-After: {retry}");
            let body: Value = response.json().await.unwrap();
            assert!(
                body["error"]
                    .as_str()
                    .unwrap()
                    .contains("too many wrong tokens"),
                "{body}"
            );
        }
        statuses.push(status);
    }
    assert_eq!(statuses[..5], [401; 5], "{statuses:?}");
    assert_eq!(statuses[5], 429, "{statuses:?}");
    assert!(
        statuses.iter().all(|&s| s == 401 || s == 429),
        "{statuses:?}"
    );
    let throttled = statuses.iter().filter(|&&s| s == 429).count();
    assert!(
        throttled >= 190,
        "{throttled} of 200 throttled: {statuses:?}"
    );
    // The right tokens from the throttled address, on a new connection (another port): refused
    // too, until the block passes.
    let response = http_from([127, 0, 0, 2])
        .get(format!("{base}/v1/jobs"))
        .header("authorization", bearer(READ_TOKEN))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 429);
    // From another address they work: the job list, and a POST that gets past the token (to
    // the 404 of a cell that is not on the bus).
    let other = http_from([127, 0, 0, 1]);
    let (status, jobs) = send(
        other
            .get(format!("{base}/v1/jobs"))
            .header("authorization", bearer(READ_TOKEN)),
    )
    .await;
    assert_eq!(
        (status, jobs["jobs"].as_array().map(Vec::len)),
        (200, Some(0))
    );
    let (status, body) = send(
        other
            .post(format!("{base}/v1/jobs"))
            .header("authorization", bearer(TOKEN))
            .json(&job),
    )
    .await;
    assert_eq!(
        (status, body["field"].as_str()),
        (404, Some("cell")),
        "{body}"
    );
    // Requests without a token are no guesses: they never throttle an address.
    let forgetful = http_from([127, 0, 0, 3]);
    for _ in 0..20 {
        let response = forgetful
            .get(format!("{base}/v1/cells"))
            .send()
            .await
            .unwrap();
        assert_eq!(response.status().as_u16(), 401);
    }
}
