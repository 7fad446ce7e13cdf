//! Shared by the end-to-end tests: runs `edgetrace demo --serve` as a real process tree (gateway
//! and a simulated cell, Zenoh peers on loopback) and talks to it over HTTP and Zenoh.

#![allow(dead_code, unused_imports)] // each test binary uses part of this

mod cell_file;
mod mid_trace;
mod wait;

pub use cell_file::{CellFile, pose};
use edgetrace_bus::Endpoints;
pub use mid_trace::MidTrace;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
pub use wait::{done_if, wait_for};

pub const BIN: &str = env!("CARGO_BIN_EXE_edgetrace");

/// A running `edgetrace demo --serve`; killed (with its children) on drop.
pub struct Served {
    child: Child,
    pub gateway: String,
    pub zenoh: String,
    pub out: tempfile::TempDir,
}

impl Drop for Served {
    fn drop(&mut self) {
        // SIGINT lets the demo stop its children; kill it if it does not go.
        let _ = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts the demo in serve mode and waits for its first job to finish and the endpoints to be printed.
pub fn serve_demo() -> Served {
    let out = tempfile::tempdir().unwrap();
    let mut child = Command::new(BIN)
        .args(["demo", "--serve", "--out"])
        .arg(out.path())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting edgetrace demo --serve");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[demo] {line}");
            let _ = tx.send(line);
        }
    });
    let (mut gateway, mut zenoh) = (None, None);
    let deadline = Instant::now() + Duration::from_secs(240);
    while gateway.is_none() || zenoh.is_none() {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = rx
            .recv_timeout(left)
            .expect("demo --serve did not print its endpoints in time");
        let line = line.trim();
        if let Some(url) = line.strip_prefix("gateway") {
            gateway = Some(url.trim().to_string());
        }
        if let Some(endpoint) = line.strip_prefix("zenoh") {
            zenoh = Some(endpoint.trim().to_string());
        }
    }
    Served {
        child,
        gateway: gateway.unwrap(),
        zenoh: zenoh.unwrap(),
        out,
    }
}

pub fn http() -> reqwest::Client {
    reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .build()
        .unwrap()
}

/// POSTs a raw body to /v1/jobs; returns the status and the JSON answer.
pub async fn post_job(base: &str, body: &str) -> (u16, Value) {
    let response = http()
        .post(format!("{base}/v1/jobs"))
        .header("content-type", "application/json")
        .body(body.to_string())
        .send()
        .await
        .unwrap();
    let status = response.status().as_u16();
    (status, response.json().await.unwrap())
}

/// GETs a path of the gateway as JSON.
pub async fn get_json(base: &str, path: &str) -> Value {
    http()
        .get(format!("{base}{path}"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// Whether a job's JSON says it ended.
pub fn ended(job: &Value) -> bool {
    matches!(
        job["state"].as_str(),
        Some("succeeded" | "failed" | "cancelled")
    )
}

/// Polls a job until it ends.
pub async fn wait_for_job(base: &str, id: &str, timeout: Duration) -> Value {
    let what = format!("job {id} to end");
    wait_for(&what, timeout, Duration::from_millis(300), async || {
        let job = get_json(base, &format!("/v1/jobs/{id}")).await;
        let end = ended(&job);
        done_if(job, end)
    })
    .await
}

/// Waits until the gateway lists `cell` with all its services.
pub async fn wait_for_cell(base: &str, cell: &str, timeout: Duration) {
    let what = format!("cell {cell} ready");
    wait_for(&what, timeout, Duration::from_millis(250), async || {
        let cells = match http().get(format!("{base}/v1/cells")).send().await {
            Ok(response) => response.json::<Value>().await.unwrap_or_default(),
            Err(e) => return ControlFlow::Continue(e.to_string()),
        };
        let ready = cells["cells"]
            .as_array()
            .is_some_and(|c| c.iter().any(|c| c["id"] == cell && c["ready"] == true));
        if ready {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(cells.to_string())
        }
    })
    .await
}

/// Starts `edgetrace <service> --config <config>` with `env`, logging to `log` (appended, so a
/// restarted service's log follows the first one's), and waits until it reports where it
/// listens: every listener binds port 0 and the service writes the ports it got to its ready
/// file (`<log>.ready.json`).
pub fn start_service_with_env(
    service: &str,
    config: &Path,
    log: &Path,
    env: &[(&str, &str)],
) -> (Child, Endpoints) {
    let ready = PathBuf::from(format!("{}.ready.json", log.display()));
    let _ = std::fs::remove_file(&ready);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    let mut command = Command::new(BIN);
    command
        .args([service, "--config"])
        .arg(config)
        .arg("--ready-file")
        .arg(&ready)
        .stdin(Stdio::null())
        .stdout(file.try_clone().unwrap())
        .stderr(file);
    for (k, v) in env {
        command.env(k, v);
    }
    let mut child = command.spawn().unwrap();
    let endpoints = Endpoints::wait_for(&ready, Duration::from_secs(60), || {
        match child.try_wait().unwrap() {
            Some(status) => Err(format!(
                "{service} exited ({status}): {}",
                std::fs::read_to_string(log).unwrap_or_default()
            )
            .into()),
            None => Ok(()),
        }
    })
    .unwrap_or_else(|e| panic!("{service} did not come up: {e}"));
    (child, endpoints)
}

/// Starts one service process of a cell and waits until it is up.
pub fn start_service(service: &str, config: &Path, log: &Path) -> (Child, Endpoints) {
    start_service_with_env(service, config, log, &[])
}

/// The first Zenoh locator a service reported.
pub fn zenoh_of(endpoints: &Endpoints) -> String {
    endpoints
        .zenoh_endpoint()
        .expect("the service listens on Zenoh")
        .to_string()
}

/// The HTTP base URL a gateway reported.
pub fn http_base(endpoints: &Endpoints) -> String {
    format!(
        "http://{}",
        endpoints
            .http
            .expect("the gateway reports its HTTP address")
    )
}

/// Kills the processes on drop.
pub struct Children(pub Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

pub fn path_in(dir: &tempfile::TempDir, name: &str) -> PathBuf {
    dir.path().join(name)
}

/// The services of a cell.
pub const CELL_SERVICES: &[&str] = &["arm-driver", "camera", "detector", "kinematics"];

/// Zenoh endpoints as a TOML list.
pub fn toml_list(endpoints: &[String]) -> String {
    let quoted: Vec<String> = endpoints.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(", "))
}

/// Starts the four services of the cell `config` describes, as separate processes, each
/// logging to `{log_dir}/{cell-file stem}-{service}.log`.
pub fn start_cell(config: &Path, log_dir: &Path) -> Children {
    let stem = config.file_stem().unwrap().to_string_lossy().into_owned();
    Children(
        CELL_SERVICES
            .iter()
            .map(|service| {
                start_service(
                    service,
                    config,
                    &log_dir.join(format!("{stem}-{service}.log")),
                )
                .0
            })
            .collect(),
    )
}

/// Starts a simulated cell ([`CellFile::sim`]) whose services connect to `peers`; returns them
/// and the endpoint each listens on.
pub fn start_sim_cell(dir: &Path, cell: &str, peers: &[String]) -> (Children, Vec<String>) {
    let config = CellFile::sim(cell, peers).write_in(dir);
    let (children, endpoints) = CELL_SERVICES
        .iter()
        .map(|service| {
            let (child, endpoints) =
                start_service(service, &config, &dir.join(format!("{cell}-{service}.log")));
            (child, zenoh_of(&endpoints))
        })
        .unzip();
    (Children(children), endpoints)
}

/// A gateway config: HTTP and Zenoh each on a port the system picks, connecting to `connect`,
/// the job store at `store`, and the API token from `token_env` if given.
pub fn gateway_config(store: &Path, connect: &[String], token_env: Option<&str>) -> String {
    let auth = token_env
        .map(|var| format!("[auth]\ntoken_env = \"{var}\"\n"))
        .unwrap_or_default();
    format!(
        "[http]\nlisten = \"127.0.0.1:0\"\n[store]\npath = \"{}\"\n[bus]\nlisten = [\"tcp/127.0.0.1:0\"]\nconnect = {}\n{auth}",
        store.display(),
        toml_list(connect)
    )
}

/// Starts a gateway with its job store in `dir`, no API token and nothing to connect to (the
/// cells connect to it), logging to `{dir}/gateway.log`.
pub fn start_local_gateway(dir: &Path) -> Gateway {
    let config = dir.join("gateway.toml");
    std::fs::write(&config, gateway_config(&dir.join("jobs.db"), &[], None)).unwrap();
    start_gateway(&config, &dir.join("gateway.log"), &[])
}

/// Starts a gateway with its job store in `dir` that wants `write` on every POST and `read` (or
/// `write`) on every read of jobs and cells, logging to `{dir}/gateway.log`.
pub fn start_gateway_with_tokens(dir: &Path, write: &str, read: &str) -> Gateway {
    let config = dir.join("gateway.toml");
    let file = gateway_config(&dir.join("jobs.db"), &[], Some("EDGETRACE_TEST_TOKEN"))
        + "read_token_env = \"EDGETRACE_TEST_READ_TOKEN\"\n";
    std::fs::write(&config, file).unwrap();
    start_gateway(
        &config,
        &dir.join("gateway.log"),
        &[
            ("EDGETRACE_TEST_TOKEN", write),
            ("EDGETRACE_TEST_READ_TOKEN", read),
        ],
    )
}

/// A running gateway: its process, HTTP base URL and Zenoh endpoint.
pub struct Gateway {
    pub process: Children,
    pub base: String,
    pub zenoh: String,
}

/// Starts the gateway process with `config` and extra environment variables, logging to `log`
/// (appended), and waits until it serves.
pub fn start_gateway(config: &Path, log: &Path, env: &[(&str, &str)]) -> Gateway {
    let (child, endpoints) = start_service_with_env("gateway", config, log, env);
    Gateway {
        process: Children(vec![child]),
        base: http_base(&endpoints),
        zenoh: zenoh_of(&endpoints),
    }
}

/// Polls a job until `done` holds for it; fails, saying where the job got to, when it has
/// ended without, or when `timeout` runs out.
pub async fn wait_for_job_state(
    base: &str,
    id: &str,
    timeout: Duration,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let what = format!("job {id} to get there");
    wait_for(&what, timeout, Duration::from_millis(200), async || {
        let job = match http().get(format!("{base}/v1/jobs/{id}")).send().await {
            Ok(response) => response.json::<Value>().await.unwrap_or_default(),
            Err(e) => return ControlFlow::Continue(Value::String(e.to_string())),
        };
        if done(&job) {
            return ControlFlow::Break(job);
        }
        assert!(!ended(&job), "job {id} ended before it got there: {job}");
        ControlFlow::Continue(job)
    })
    .await
}

/// A Zenoh session connected to `endpoint` (e.g. `tcp/127.0.0.1:7447`).
pub async fn zenoh_session(endpoint: &str) -> zenoh::Session {
    let config = edgetrace_bus::BusConfig {
        connect: vec![endpoint.to_string()],
        ..Default::default()
    };
    zenoh::open(config.to_zenoh().unwrap()).await.unwrap()
}

/// The first reply to a query on `key` with `payload`, asked again until one comes (10 s at
/// most): a session that has just connected may not know yet of the peer that answers, and
/// then its query ends with no reply at all.
pub async fn first_reply(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
) -> zenoh::query::Reply {
    let what = format!("a reply on {key}");
    let every = Duration::from_millis(100);
    wait_for(&what, Duration::from_secs(10), every, async || {
        let replies = session
            .get(key)
            .payload(payload.clone())
            .timeout(Duration::from_secs(5))
            .await
            .unwrap();
        match replies.recv_async().await {
            Ok(reply) => ControlFlow::Break(reply),
            Err(e) => ControlFlow::Continue(e.to_string()),
        }
    })
    .await
}

/// The key of `cell`'s arm states, for a plain Zenoh session.
pub fn arm_state_key(cell: &str) -> String {
    let cell: edgetrace_bus::CellId = cell.parse().unwrap();
    edgetrace_bus::keys::arm_state(&cell).to_string()
}

/// The next `ArmState` the cell's arm driver publishes (it publishes at 100 Hz).
pub async fn latest_arm_state(
    session: &zenoh::Session,
    cell: &str,
) -> edgetrace_proto::v1::ArmState {
    let subscriber = session
        .declare_subscriber(arm_state_key(cell))
        .await
        .unwrap();
    let sample = tokio::time::timeout(Duration::from_secs(5), subscriber.recv_async())
        .await
        .expect("no arm state")
        .unwrap();
    <edgetrace_proto::v1::ArmState as prost::Message>::decode(&*sample.payload().to_bytes())
        .unwrap()
}

/// The next `n` `ArmState`s the cell's arm driver publishes.
pub async fn arm_states(
    session: &zenoh::Session,
    cell: &str,
    n: usize,
) -> Vec<edgetrace_proto::v1::ArmState> {
    let subscriber = session
        .declare_subscriber(arm_state_key(cell))
        .await
        .unwrap();
    let mut states = Vec::new();
    while states.len() < n {
        let sample = tokio::time::timeout(Duration::from_secs(5), subscriber.recv_async())
            .await
            .expect("no arm state")
            .unwrap();
        states.push(
            <edgetrace_proto::v1::ArmState as prost::Message>::decode(
                &*sample.payload().to_bytes(),
            )
            .unwrap(),
        );
    }
    states
}

/// Waits (5 s at most) until the cell's arm is still: 20 arm states in a row (0.2 s at the
/// driver's 100 Hz) none of them moving and the joints the same from first to last.
pub async fn assert_arm_still(session: &zenoh::Session, cell: &str) {
    let what = format!("the arm of {cell} still after the stop");
    wait_for(&what, Duration::from_secs(5), Duration::ZERO, async || {
        let states = arm_states(session, cell, 20).await;
        let (first, last) = (&states[0], &states[states.len() - 1]);
        let not_moving = states
            .iter()
            .all(|s| s.status != edgetrace_proto::v1::ArmStatus::Moving as i32);
        let joints_still = first
            .positions
            .iter()
            .zip(&last.positions)
            .all(|(a, b)| (a - b).abs() < 1e-6);
        if not_moving && joints_still {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(format!(
                "{:?}, joints {:?} -> {:?}",
                last.status, first.positions, last.positions
            ))
        }
    })
    .await
}

/// Waits until `holds` is true of an arm state of the cell, 10 s at most; returns that state.
pub async fn wait_for_arm_state(
    session: &zenoh::Session,
    cell: &str,
    what: &str,
    holds: impl Fn(&edgetrace_proto::v1::ArmState) -> bool,
) -> edgetrace_proto::v1::ArmState {
    let awaited = format!("an arm state of {cell} with {what}");
    wait_for(
        &awaited,
        Duration::from_secs(10),
        Duration::ZERO,
        async || {
            let state = latest_arm_state(session, cell).await;
            if holds(&state) {
                ControlFlow::Break(state)
            } else {
                ControlFlow::Continue(format!("{state:?}"))
            }
        },
    )
    .await
}

/// Submits a job on `cell` and waits until it has traced `at_least_m` of the edge; its id.
pub async fn start_tracing(base: &str, cell: &str, at_least_m: f64) -> String {
    let (status, job) = post_job(base, &format!(r#"{{"cell": "{cell}"}}"#)).await;
    assert_eq!(status, 201, "{job}");
    let id = job["id"].as_str().unwrap().to_string();
    wait_until_tracing(base, &id).await;
    wait_for_job_state(base, &id, Duration::from_secs(60), |j| {
        j["progress"]["traced_length_m"].as_f64() > Some(at_least_m)
    })
    .await;
    id
}

/// Waits until the job is running and moving along the edge.
pub async fn wait_until_tracing(base: &str, id: &str) {
    wait_for_job_state(base, id, Duration::from_secs(120), |j| {
        j["state"] == "running" && j["progress"]["phase"] == "tracing"
    })
    .await;
}

/// Starts the four services of the cell `cell` from `config` (logs `{run}-{service}.log` in
/// `dir`), runs one acute trace job through the gateway at `base`, stops the services and
/// returns the finished job.
pub async fn trace_once(
    base: &str,
    cell: &str,
    config: &Path,
    dir: &tempfile::TempDir,
    run: &str,
) -> Value {
    let services = Children(
        CELL_SERVICES
            .iter()
            .map(|s| start_service(s, config, &path_in(dir, &format!("{run}-{s}.log"))).0)
            .collect(),
    );
    wait_for_cell(base, cell, Duration::from_secs(60)).await;
    let (status, job) = post_job(base, &format!(r#"{{"cell": "{cell}", "mode": "acute"}}"#)).await;
    assert_eq!(status, 201, "{job}");
    let job = wait_for_job(base, job["id"].as_str().unwrap(), Duration::from_secs(240)).await;
    drop(services);
    job
}

/// Starts only the arm-driver and the camera of the cell `config` describes (logs
/// `calibrate-{service}.log` in `dir`): what `edgetrace calibrate` drives.
pub fn start_for_calibration(config: &Path, dir: &tempfile::TempDir) -> Children {
    Children(
        ["arm-driver", "camera"]
            .iter()
            .map(|s| start_service(s, config, &path_in(dir, &format!("calibrate-{s}.log"))).0)
            .collect(),
    )
}

/// Runs `edgetrace calibrate --write --views <views> --config <config>` and returns what it
/// printed; fails the test, with its output, unless it succeeds.
pub fn calibrate_and_write(config: &Path, views: usize) -> String {
    let run = Command::new(BIN)
        .args([
            "calibrate",
            "--write",
            "--views",
            &views.to_string(),
            "--config",
        ])
        .arg(config)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(
        run.status.success(),
        "calibrate failed: {stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    stdout
}
