//! Shared by the end-to-end tests: runs `edgetrace demo --serve` as a real process tree (gateway
//! and a simulated cell, Zenoh peers on loopback) and talks to it over HTTP and Zenoh.

#![allow(dead_code)] // each test binary uses part of this

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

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

/// Polls a job until it ends.
pub async fn wait_for_job(base: &str, id: &str, timeout: Duration) -> Value {
    let deadline = Instant::now() + timeout;
    loop {
        let job = get_json(base, &format!("/v1/jobs/{id}")).await;
        if matches!(
            job["state"].as_str(),
            Some("succeeded" | "failed" | "cancelled")
        ) {
            return job;
        }
        assert!(
            Instant::now() < deadline,
            "job {id} did not end in time: {job}"
        );
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
}

/// Waits until the gateway lists `cell` with all its services.
pub async fn wait_for_cell(base: &str, cell: &str, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    loop {
        if let Ok(response) = http().get(format!("{base}/v1/cells")).send().await
            && let Ok(cells) = response.json::<Value>().await
            && cells["cells"]
                .as_array()
                .is_some_and(|c| c.iter().any(|c| c["id"] == cell && c["ready"] == true))
        {
            return;
        }
        assert!(Instant::now() < deadline, "cell {cell} not ready in time");
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// Starts one service process of a cell.
pub fn spawn_service(service: &str, config: &Path, log: &Path) -> Child {
    let log = std::fs::File::create(log).unwrap();
    Command::new(BIN)
        .args([service, "--config"])
        .arg(config)
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap()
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

/// A free loopback TCP port.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The services of a cell.
pub const CELL_SERVICES: &[&str] = &["arm-driver", "camera", "detector", "kinematics"];

/// A simulated Mover6 cell tracing the 600 mm aerostructure edge; the service listens on
/// `listen` and connects to the `connect` ports (Zenoh peers on loopback).
pub fn sim_cell_config(cell: &str, listen: u16, connect: &[u16]) -> String {
    let connect: Vec<String> = connect
        .iter()
        .map(|p| format!("\"tcp/127.0.0.1:{p}\""))
        .collect();
    format!(
        r#"cell = "{cell}"
[bus]
connect = [{}]
listen = ["tcp/127.0.0.1:{listen}"]
[robot]
model = "mover6"
t_flange_tool = {{ xyz = [0.0, 0.0, 0.10] }}
t_flange_camera = {{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}
[camera]
source = "sim"
scene = "aerostructure-600"
rate_hz = 10.0
[trace]
standoff_m = 0.10
tool_speed_m_s = 0.04
"#,
        connect.join(", ")
    )
}

/// Starts a simulated cell's four services as separate processes, each listening on its own
/// fixed port and connecting to `peers`; returns them and their ports.
pub fn start_sim_cell(dir: &Path, cell: &str, peers: &[u16]) -> (Children, Vec<u16>) {
    let ports: Vec<u16> = CELL_SERVICES.iter().map(|_| free_port()).collect();
    let children = CELL_SERVICES
        .iter()
        .zip(&ports)
        .map(|(service, port)| {
            let config = dir.join(format!("{cell}-{service}.toml"));
            std::fs::write(&config, sim_cell_config(cell, *port, peers)).unwrap();
            spawn_service(service, &config, &dir.join(format!("{cell}-{service}.log")))
        })
        .collect();
    (Children(children), ports)
}

/// A gateway config: HTTP on `http`, Zenoh listening on `zenoh` and connecting to `connect`,
/// the job store at `store`, and the API token from `token_env` if given.
pub fn gateway_config(
    http: u16,
    zenoh: u16,
    connect: &[u16],
    store: &Path,
    token_env: Option<&str>,
) -> String {
    let connect: Vec<String> = connect
        .iter()
        .map(|p| format!("\"tcp/127.0.0.1:{p}\""))
        .collect();
    let auth = token_env
        .map(|var| format!("[auth]\ntoken_env = \"{var}\"\n"))
        .unwrap_or_default();
    format!(
        "[http]\nlisten = \"127.0.0.1:{http}\"\n[store]\npath = \"{}\"\n[bus]\nlisten = [\"tcp/127.0.0.1:{zenoh}\"]\nconnect = [{}]\n{auth}",
        store.display(),
        connect.join(", ")
    )
}

/// Starts the gateway process with `config` and extra environment variables; logs to `log`
/// (appended, so a restarted gateway's log follows the first one's).
pub fn spawn_gateway(config: &Path, log: &Path, env: &[(&str, &str)]) -> Child {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    let mut command = Command::new(BIN);
    command
        .args(["gateway", "--config"])
        .arg(config)
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log);
    for (k, v) in env {
        command.env(k, v);
    }
    command.spawn().unwrap()
}

/// Polls a job until `done` holds for it.
pub async fn wait_for_job_state(
    base: &str,
    id: &str,
    timeout: Duration,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = Instant::now() + timeout;
    loop {
        if let Ok(response) = http().get(format!("{base}/v1/jobs/{id}")).send().await
            && let Ok(job) = response.json::<Value>().await
            && done(&job)
        {
            return job;
        }
        assert!(
            Instant::now() < deadline,
            "job {id} did not get there in time"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// A Zenoh session connected to `endpoint` (e.g. `tcp/127.0.0.1:7447`).
pub async fn zenoh_session(endpoint: &str) -> zenoh::Session {
    let config = edgetrace_bus::BusConfig {
        connect: vec![endpoint.to_string()],
        ..Default::default()
    };
    zenoh::open(config.to_zenoh().unwrap()).await.unwrap()
}

/// The next `ArmState` the cell's arm driver publishes (it publishes at 100 Hz).
pub async fn latest_arm_state(
    session: &zenoh::Session,
    cell: &str,
) -> edgetrace_proto::v1::ArmState {
    let subscriber = session
        .declare_subscriber(edgetrace_bus::keys::arm_state(cell))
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
        .declare_subscriber(edgetrace_bus::keys::arm_state(cell))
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

/// The cell's arm is not moving: stopped or idle, and its joints still over a few samples.
pub async fn assert_arm_still(session: &zenoh::Session, cell: &str) {
    tokio::time::sleep(Duration::from_millis(300)).await;
    let states = arm_states(session, cell, 20).await;
    let (first, last) = (&states[0], &states[states.len() - 1]);
    assert!(
        states
            .iter()
            .all(|s| s.status != edgetrace_proto::v1::ArmStatus::Moving as i32),
        "the arm of {cell} still moves: {:?}",
        last.status
    );
    for (a, b) in first.positions.iter().zip(&last.positions) {
        assert!(
            (a - b).abs() < 1e-6,
            "a joint of {cell} moved after the stop"
        );
    }
}

/// Waits until the job is running and moving along the edge.
pub async fn wait_until_tracing(base: &str, id: &str) {
    wait_for_job_state(base, id, Duration::from_secs(120), |j| {
        j["state"] == "running" && j["progress"]["phase"] == "moving"
    })
    .await;
}
