//! The dashboard in a real headless browser (Debian's chromium through chromedriver, driven over
//! WebDriver), against a real gateway process with an API token and a simulated cell (separate
//! processes, Zenoh peers on loopback). A start with a wrong token shows the gateway's 401 on the
//! page and starts nothing; with the right token the page starts a job, follows it live to
//! `succeeded`, and draws the traced edge against ground truth with the figures the API reports;
//! the camera panel shows the cell's frame with the detected edge. The snapshot endpoint answers
//! a PNG with the edge drawn and a JSON error for a bad or unknown cell name. Screenshots of the
//! finished page and of the refusal are left in the target directory (`target/tmp/dashboard.png`,
//! `target/tmp/dashboard-401.png`). With a read token as well, the page opened without it shows
//! the 401 of its reads; opened as `/?access_token=<read token>` it takes the token out of the
//! address bar and reads with it: the fleet, the camera, a job it starts (with the write token)
//! followed over its event stream, and a download link that works as it is.

mod common;

use common::*;
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};
use std::ops::ControlFlow;
use std::process::{Command, Stdio};
use std::time::Duration;

const CELL: &str = "cell-1";
const TOKEN: &str = "dashboard-token-0123456789abcdef";
const READ_TOKEN: &str = "dashboard-read-token-0123456789";

/// One test of this file at a time: each runs a gateway, a whole simulated cell and a browser,
/// and two of them at once on the 2-core machine slowed a job past the tests' deadlines.
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// Starts chromedriver on a port the system picks (it prints which) and opens a headless
/// chromium session through it.
async fn browser(dir: &std::path::Path) -> (Children, Client) {
    let log = std::fs::File::create(dir.join("chromedriver.log")).unwrap();
    let mut driver = Command::new("chromedriver")
        .arg("--port=0")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .expect("chromedriver is not installed: run scripts/install-deps.sh (chromium, chromium-driver)");
    let stdout = driver.stdout.take().unwrap();
    let driver = Children(vec![driver]);
    let port = tokio::task::spawn_blocking(move || {
        use std::io::BufRead;
        let mut lines = std::io::BufReader::new(stdout).lines();
        let port = lines.by_ref().map_while(Result::ok).find_map(|line| {
            let rest = line.split("started successfully on port ").nth(1)?;
            rest.trim_end_matches('.').trim().parse::<u16>().ok()
        });
        // Keep reading so chromedriver never blocks on a full pipe.
        std::thread::spawn(move || lines.for_each(drop));
        port
    })
    .await
    .unwrap()
    .expect("chromedriver exited without saying its port");
    let profile = dir.join("chromium-profile");
    let capabilities: serde_json::Map<String, Value> = serde_json::from_value(json!({
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": "/usr/bin/chromium",
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1400,1500", format!("--user-data-dir={}", profile.display())],
        }
    }))
    .unwrap();
    let url = format!("http://127.0.0.1:{port}");
    let every = Duration::from_millis(250);
    let client = wait_for(
        "a WebDriver session",
        Duration::from_secs(30),
        every,
        async || {
            let connector = hyper_util::client::legacy::connect::HttpConnector::new();
            match ClientBuilder::new(connector)
                .capabilities(capabilities.clone())
                .connect(&url)
                .await
            {
                Ok(client) => ControlFlow::Break(client),
                Err(e) => ControlFlow::Continue(e.to_string()),
            }
        },
    )
    .await;
    (driver, client)
}

async fn text_of(client: &Client, css: &str) -> String {
    client
        .find(Locator::Css(css))
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

/// Waits for an element matching `css` and returns it, or fails naming what was awaited.
async fn wait_for_element(
    client: &Client,
    css: &str,
    timeout: Duration,
) -> fantoccini::elements::Element {
    client
        .wait()
        .at_most(timeout)
        .every(Duration::from_millis(200))
        .for_element(Locator::Css(css))
        .await
        .unwrap_or_else(|e| panic!("the page never showed {css}: {e}"))
}

/// Waits until the live panel shows the job in `state`; fails at once, with the state and
/// message shown, when it shows the job ended in another state.
async fn wait_for_live_state(client: &Client, state: &str, timeout: Duration) {
    let what = format!("the job shown {state}");
    wait_for(&what, timeout, Duration::from_millis(200), async || {
        let shown = client
            .execute(
                "return [document.getElementById('live-state').textContent,
                         document.getElementById('live-message').textContent,
                         document.getElementById('error').textContent];",
                vec![],
            )
            .await
            .unwrap();
        let [current, message, error] =
            [0, 1, 2].map(|i| shown[i].as_str().unwrap_or("").to_string());
        let seen = format!("it shows {current:?} ({message:?}), banner {error:?}");
        if current == state {
            return ControlFlow::Break(());
        }
        let ended = ["succeeded", "failed", "cancelled"].contains(&current.as_str());
        assert!(!ended, "the job never showed {state}: {seen}");
        ControlFlow::Continue(seen)
    })
    .await
}

/// Waits for an element matching `css` and reads its `property`, in one step: the tables are
/// drawn anew at each poll, so an element found first may be gone by the time it is read.
async fn property_of(client: &Client, css: &str, property: &str, timeout: Duration) -> String {
    let what = format!("the page showing {css}");
    wait_for(&what, timeout, Duration::from_millis(200), async || {
        let value = client
            .execute(
                "const e = document.querySelector(arguments[0]); return e ? e[arguments[1]] : null;",
                vec![json!(css), json!(property)],
            )
            .await
            .unwrap();
        match value.as_str() {
            Some(value) => ControlFlow::Break(value.to_string()),
            None => ControlFlow::Continue(value.to_string()),
        }
    })
    .await
}

/// Waits until the text of the element matching `css` satisfies `done`, or fails with `what`
/// and the text shown.
async fn wait_for_text(
    client: &Client,
    css: &str,
    what: &str,
    timeout: Duration,
    done: impl Fn(&str) -> bool,
) {
    let element = wait_for_element(client, css, Duration::from_secs(5)).await;
    wait_for(what, timeout, Duration::from_millis(300), async || {
        let shown = element.text().await.unwrap();
        if done(&shown) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(shown)
        }
    })
    .await
}

async fn type_into(client: &Client, css: &str, text: &str) {
    let field = client.find(Locator::Css(css)).await.unwrap();
    field.clear().await.unwrap();
    field.send_keys(text).await.unwrap();
}

async fn start_from_page(client: &Client, token: &str) {
    type_into(client, "#token", token).await;
    client
        .find(Locator::Css("#cell"))
        .await
        .unwrap()
        .select_by_value(CELL)
        .await
        .unwrap();
    client
        .find(Locator::Css("#submit"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

/// Fills the page's fleet form (the right token, the region's corners as typed, the cells chosen)
/// and submits it.
async fn start_fleet_from_page(client: &Client, start: [&str; 3], end: [&str; 3], cells: &[&str]) {
    type_into(client, "#token", TOKEN).await;
    for (corner, values) in [("#region-start", start), ("#region-end", end)] {
        for (axis, value) in ["x", "y", "z"].into_iter().zip(values) {
            type_into(client, &format!("{corner} input[name={axis}]"), value).await;
        }
    }
    client
        .execute(
            "const chosen = arguments[0];
             for (const o of document.getElementById('region-cells').options) o.selected = chosen.includes(o.value);",
            vec![json!(cells)],
        )
        .await
        .unwrap();
    client
        .find(Locator::Css("#submit-fleet"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

/// The snapshot of the cell: status, edge pixels drawn, body.
async fn snapshot(base: &str) -> (u16, usize, Vec<u8>) {
    let response = http()
        .get(format!("{base}/v1/cells/{CELL}/snapshot.png"))
        .send()
        .await
        .unwrap();
    let status = response.status().as_u16();
    let drawn = response
        .headers()
        .get("x-edgetrace-edge-pixels")
        .map_or(0, |v| v.to_str().unwrap().parse().unwrap());
    if status == 200 {
        assert_eq!(response.headers()["content-type"], "image/png");
    }
    (status, drawn, response.bytes().await.unwrap().to_vec())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_starts_a_job_and_shows_it_finish_against_ground_truth() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("gateway.toml");
    std::fs::write(
        &config,
        gateway_config(
            &dir.path().join("jobs.db"),
            &[],
            Some("EDGETRACE_TEST_TOKEN"),
        ),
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

    // The snapshot endpoint: a PNG (the arm at home may see no edge yet); a bad cell name is a
    // JSON 400.
    let (status, _, png) = snapshot(&base).await;
    assert_eq!(status, 200);
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
    let bad = http()
        .get(format!("{base}/v1/cells/bad$cell/snapshot.png"))
        .send()
        .await
        .unwrap();
    assert_eq!(bad.status().as_u16(), 400);
    assert_eq!(bad.json::<Value>().await.unwrap()["field"], "id");
    let unknown = http()
        .get(format!("{base}/v1/cells/no-such-cell/snapshot.png"))
        .send()
        .await
        .unwrap();
    assert_eq!(unknown.status().as_u16(), 404);
    assert!(
        unknown.json::<Value>().await.unwrap()["error"]
            .as_str()
            .unwrap()
            .contains(CELL)
    );

    let (_driver, client) = browser(dir.path()).await;
    client.goto(&base).await.unwrap();
    wait_for_element(
        &client,
        &format!("#cell option[value='{CELL}']"),
        Duration::from_secs(20),
    )
    .await;
    assert!(text_of(&client, "#cells").await.contains(CELL));

    // A wrong token: the gateway's 401 is on the page and no job was made.
    start_from_page(&client, "not-the-token-0123456789").await;
    let banner = wait_for_element(&client, "#error:not([hidden])", Duration::from_secs(10)).await;
    let message = banner.text().await.unwrap();
    assert!(message.contains("401"), "{message}");
    assert!(message.contains("bearer token is wrong"), "{message}");
    std::fs::write(
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-401.png"),
        client.screenshot().await.unwrap(),
    )
    .unwrap();
    assert_eq!(get_json(&base, "/v1/jobs").await["jobs"], json!([]));
    // A fleet job with a coordinate that is not a number: the API's 400 naming the region is on
    // the page, and no job was made.
    start_fleet_from_page(
        &client,
        ["0.5", "zero", "0.2"],
        ["0.5", "0.3", "0.2"],
        &["any"],
    )
    .await;
    let banner = wait_for_element(&client, "#error:not([hidden])", Duration::from_secs(10)).await;
    let message = banner.text().await.unwrap();
    assert!(message.contains("400"), "{message}");
    assert!(message.contains("(region)"), "{message}");
    assert!(
        message.contains("region.start must be [x, y, z]"),
        "{message}"
    );
    assert_eq!(get_json(&base, "/v1/jobs").await["jobs"], json!([]));
    // With no job yet the page still draws the fleet: the empty job list and the cell's base.
    assert!(text_of(&client, "#jobs").await.contains("no jobs yet"));
    wait_for_element(&client, "#topview circle", Duration::from_secs(5)).await;
    assert!(text_of(&client, "#topview").await.contains(CELL));

    // The right token: the job starts, runs live and succeeds on the page.
    start_from_page(&client, TOKEN).await;
    wait_for_element(&client, "#error[hidden]", Duration::from_secs(5)).await;
    wait_for_live_state(&client, "running", Duration::from_secs(60)).await;
    // While it traces, the snapshot has the detected edge drawn, and the camera panel shows it.
    let every = Duration::from_millis(300);
    wait_for(
        "an edge in the snapshots while tracing",
        Duration::from_secs(60),
        every,
        async || {
            let (status, drawn, _) = snapshot(&base).await;
            assert_eq!(status, 200);
            if drawn > 20 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(format!("{drawn} edge pixels drawn"))
            }
        },
    )
    .await;
    wait_for_text(
        &client,
        "#camera-note",
        "camera panel",
        Duration::from_secs(20),
        |shown| shown.contains("detected edge"),
    )
    .await;
    let width = client
        .execute(
            "return document.getElementById('snapshot').naturalWidth;",
            vec![],
        )
        .await
        .unwrap();
    assert!(width.as_u64().unwrap() > 0, "{width}");
    wait_for_live_state(&client, "succeeded", Duration::from_secs(240)).await;
    let jobs = get_json(&base, "/v1/jobs").await;
    let job = &jobs["jobs"][0];
    assert_eq!(jobs["jobs"].as_array().unwrap().len(), 1);
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["cell"], CELL);

    // The traced edge against ground truth: the page draws every traced point, prints the API's
    // figures, and its own point-to-truth distances agree with the API's max.
    let accuracy = &job["result"]["accuracy"];
    let rms = accuracy["rms_mm"].as_f64().unwrap();
    let shown = wait_for_element(&client, "#accuracy:not(.muted)", Duration::from_secs(10))
        .await
        .text()
        .await
        .unwrap();
    assert!(
        shown.contains(&format!("RMS {rms:.2} mm")),
        "{shown} vs {accuracy}"
    );
    // Beside it, the job's estimate of its own error.
    let estimated = job["result"]["uncertainty"]["estimated_rms_mm"]
        .as_f64()
        .expect("a traced job estimates its error");
    assert!(
        shown.contains(&format!("estimated RMS {estimated:.2} mm")),
        "{shown}"
    );
    // The motion's figures beside it: the same tool tilt and angle to the normal as the API.
    let result = &job["result"];
    let motion = text_of(&client, "#motion").await;
    let tilt = result["max_tool_tilt_deg"].as_f64().unwrap();
    assert!(
        motion.contains(&format!("max tool tilt {tilt:.2}°")),
        "{motion} vs {result}"
    );
    let off_normal = match result["mean_tool_axis_off_normal_deg"].as_f64() {
        Some(deg) => format!("off normal {deg:.2}°"),
        None => "off normal no normal known".to_string(),
    };
    assert!(motion.contains(&off_normal), "{motion} vs {off_normal}");
    let speed = result["tool_speed_mm_s"].as_f64().unwrap();
    assert!(
        motion.contains(&format!("tool speed {speed:.1} mm/s")),
        "{motion}"
    );
    let traced = job["result"]["traced_points_world"]
        .as_array()
        .unwrap()
        .len();
    let drawn_points = client
        .find(Locator::Css("#edge-plan polyline.traced"))
        .await
        .unwrap()
        .attr("points")
        .await
        .unwrap()
        .unwrap();
    assert_eq!(drawn_points.split_whitespace().count(), traced);
    let page_max_mm = client
        .execute(
            "const r = arguments[0].result;
             return Math.max(...r.traced_points_world.map(p => 1000 * distanceToPolyline(p, r.ground_truth_world)));",
            vec![job.clone()],
        )
        .await
        .unwrap()
        .as_f64()
        .unwrap();
    let api_max_mm = accuracy["max_mm"].as_f64().unwrap();
    assert!(
        (page_max_mm - api_max_mm).abs() <= 0.01 * api_max_mm + 0.01,
        "page max {page_max_mm} mm, API max {api_max_mm} mm"
    );

    // A fleet job from the page over the edge the cell just traced (its true ends), on the cell
    // chosen by name: created, and listed as a fleet job with its part.
    let truth = result["ground_truth_world"].as_array().unwrap();
    let corner =
        |p: &Value| -> [String; 3] { [0, 1, 2].map(|k| p[k].as_f64().unwrap().to_string()) };
    let (start, end) = (corner(&truth[0]), corner(truth.last().unwrap()));
    start_fleet_from_page(
        &client,
        start.each_ref().map(String::as_str),
        end.each_ref().map(String::as_str),
        &[CELL],
    )
    .await;
    let shown = wait_for_element(&client, "#start-result", Duration::from_secs(5)).await;
    let every = Duration::from_millis(200);
    wait_for(
        "a fleet job started",
        Duration::from_secs(10),
        every,
        async || {
            if shown.text().await.unwrap().contains("fleet job") {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(format!("banner {}", text_of(&client, "#error").await))
            }
        },
    )
    .await;
    let jobs = get_json(&base, "/v1/jobs").await;
    let fleet = jobs["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|j| j["kind"] == "fleet")
        .unwrap_or_else(|| panic!("no fleet job: {jobs}"));
    assert_eq!(fleet["plan"]["requested"], json!([CELL]), "{fleet}");
    let parts = fleet["plan"]["parts"].as_array().unwrap();
    assert_eq!(parts.len(), 1, "{fleet}");
    let fleet_row = property_of(
        &client,
        &format!("tr[data-job='{}']", fleet["id"].as_str().unwrap()),
        "innerText",
        Duration::from_secs(5),
    )
    .await;
    assert!(fleet_row.contains(&format!("fleet: {CELL}")), "{fleet}");
    let part_text = property_of(
        &client,
        &format!("tr[data-job='{}']", parts[0]["job"].as_str().unwrap()),
        "innerText",
        Duration::from_secs(5),
    )
    .await;
    assert!(
        part_text.starts_with('↳') && part_text.contains(CELL),
        "{part_text}"
    );

    let png = client.screenshot().await.unwrap();
    std::fs::write(
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png"),
        png,
    )
    .unwrap();
    client.close().await.unwrap();
}

/// Polls `path` (read with the read token in its query) until `done` holds for its JSON.
async fn wait_for_read(base: &str, path: &str, timeout: Duration, done: impl Fn(&Value) -> bool) {
    let separator = if path.contains('?') { '&' } else { '?' };
    let url = format!("{base}{path}{separator}access_token={READ_TOKEN}");
    wait_for(path, timeout, Duration::from_millis(300), async || {
        let last = match http().get(&url).send().await {
            Ok(response) => response.json::<Value>().await.unwrap_or(Value::Null),
            Err(e) => Value::String(e.to_string()),
        };
        let done = done(&last);
        done_if(last, done)
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_read_token_the_page_reads_with_the_token_it_was_opened_with() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let gateway = start_gateway_with_tokens(dir.path(), TOKEN, READ_TOKEN);
    let (_cell, _) = start_sim_cell(dir.path(), CELL, std::slice::from_ref(&gateway.zenoh));
    let base = gateway.base.clone();
    wait_for_read(&base, "/v1/cells", Duration::from_secs(180), |cells| {
        cells["cells"]
            .as_array()
            .is_some_and(|c| c.iter().any(|c| c["id"] == CELL && c["ready"] == true))
    })
    .await;

    let (_driver, client) = browser(dir.path()).await;
    // Without the token the page loads, and says its reads are refused.
    client.goto(&base).await.unwrap();
    let banner = wait_for_element(&client, "#error:not([hidden])", Duration::from_secs(10)).await;
    let message = banner.text().await.unwrap();
    assert!(message.contains("401"), "{message}");

    // With it: the fleet shows, and the token is no longer in the address bar.
    client
        .goto(&format!("{base}/?access_token={READ_TOKEN}"))
        .await
        .unwrap();
    wait_for_element(
        &client,
        &format!("#cell option[value='{CELL}']"),
        Duration::from_secs(20),
    )
    .await;
    let url = client.current_url().await.unwrap();
    assert!(!url.as_str().contains(READ_TOKEN), "{url}");
    let metrics = client
        .find(Locator::Css("#metrics-link"))
        .await
        .unwrap()
        .attr("href")
        .await
        .unwrap()
        .unwrap();
    assert!(
        metrics.ends_with(&format!("/metrics?access_token={READ_TOKEN}")),
        "{metrics}"
    );
    // The camera's snapshot comes (with or without an edge in it).
    wait_for_text(
        &client,
        "#camera-note",
        "camera panel",
        Duration::from_secs(20),
        |shown| shown.contains("edge") && !shown.contains("failed"),
    )
    .await;

    // A job started from the page with the write token, followed over its event stream.
    start_from_page(&client, TOKEN).await;
    wait_for_live_state(&client, "running", Duration::from_secs(60)).await;
    let every = Duration::from_millis(200);
    wait_for(
        "an open event stream",
        Duration::from_secs(10),
        every,
        async || {
            let open = client
                .execute(
                    "return state.source ? state.source.readyState === EventSource.OPEN : false;",
                    vec![],
                )
                .await
                .unwrap();
            if open == json!(true) {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(format!("banner {}", text_of(&client, "#error").await))
            }
        },
    )
    .await;
    assert!(text_of(&client, "#error").await.is_empty());
    let jobs = http()
        .get(format!("{base}/v1/jobs"))
        .header("authorization", format!("Bearer {READ_TOKEN}"))
        .send()
        .await
        .unwrap()
        .json::<Value>()
        .await
        .unwrap();
    let id = jobs["jobs"][0]["id"].as_str().unwrap().to_string();
    let cancelled = http()
        .post(format!("{base}/v1/jobs/{id}/cancel"))
        .header("authorization", format!("Bearer {TOKEN}"))
        .send()
        .await
        .unwrap();
    assert_eq!(cancelled.status().as_u16(), 200);
    wait_for_live_state(&client, "cancelled", Duration::from_secs(30)).await;
    // Its recording's link carries the token: it downloads as it is.
    let href = property_of(
        &client,
        &format!("tr[data-job='{id}'] a.recording"),
        "href",
        Duration::from_secs(10),
    )
    .await;
    assert!(
        href.contains(&format!("access_token={READ_TOKEN}")),
        "{href}"
    );
    let download = http().get(&href).send().await.unwrap();
    assert_eq!(download.status().as_u16(), 200, "{href}");
    assert!(download.bytes().await.unwrap().starts_with(b"\x89MCAP"));
    client.close().await.unwrap();
}
