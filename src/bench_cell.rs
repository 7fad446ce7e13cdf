//! The cells `edgetrace bench latency` and `bench cells` measure: the UR5e demo cell, with its
//! camera replaying frames recorded from that cell instead of rendering them.
//!
//! [`record`] runs the demo cell once (`edgetrace demo --serve`, its simulated camera rendering)
//! and keeps every frame its camera publishes during one trace, with the pose it was taken from,
//! as a replay folder (`edgetrace_camera::replay::write_folder`). [`Cells::start`] then starts a
//! gateway and any number of copies of the cell, each its camera, detector, kinematics and
//! arm-driver as separate processes, the camera replaying that folder at 848x480: each capture is
//! the recorded frame taken nearest to where the arm has the camera now, stamped when it is
//! captured and with the pose it was taken from, as a real camera stamps its frames. The trace
//! loop runs as it does live, with no rendering on the host.

pub use crate::processes::Processes;
use anyhow::{Context, bail};
use edgetrace_bus::{Bus, BusConfig, CellId, keys};
use edgetrace_camera::replay::{RecordedFrame, write_folder};
use edgetrace_proto::isometry_from_pose;
use serde_json::{Value, json};
use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tokio::sync::oneshot;

/// The demo's cell, and the first of the copies.
pub const CELL: &str = "cell-1";
/// A cell's services, each a process.
pub const SERVICES: &[&str] = &["arm-driver", "camera", "detector", "kinematics"];
/// How long a gateway or cell may take to come up (a replaying camera decodes its folder first).
const STARTUP_TIMEOUT: Duration = Duration::from_secs(180);
/// How long one trace job may take.
const JOB_TIMEOUT: Duration = Duration::from_secs(180);
/// Fewer recorded frames than this cannot stand in for a trace.
const MIN_RECORDED_FRAMES: usize = 10;

/// The process of `cell`'s `service`, as [`Cells::start`] names it.
pub fn process_name(cell: &str, service: &str) -> String {
    format!("{cell}-{service}")
}

/// A cell's frames recorded for replay, and the cell file they were recorded with.
pub struct Recorded {
    /// The demo's cell file (its UR5e URDF beside it).
    pub cell_file: PathBuf,
    /// The replay folder: PNG frames, intrinsics.json, poses.json.
    pub frames: PathBuf,
    pub count: usize,
}

/// Starts the UR5e demo in serve mode with its output in `out`; after its first job, its
/// process (stopped on drop), its gateway URL and its Zenoh endpoint.
fn serve_demo(out: &Path, tool_speed: f64) -> anyhow::Result<(Processes, String, String)> {
    let mut processes = Processes::new(&out.join("logs"))?;
    let mut child = Command::new(std::env::current_exe()?)
        .args(["demo", "--serve", "--robot", "ur5e", "--depth-noise"])
        .args(["--tool-speed", &tool_speed.to_string(), "--out"])
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting edgetrace demo --serve")?;
    let stderr = child.stderr.take().context("the demo's stderr")?;
    processes.adopt("demo", child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let (mut gateway, mut zenoh) = (None, None);
    let deadline = Instant::now() + STARTUP_TIMEOUT;
    while gateway.is_none() || zenoh.is_none() {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = rx
            .recv_timeout(left)
            .context("the demo did not print its endpoints in time")?;
        let line = line.trim();
        if let Some(url) = line.strip_prefix("gateway") {
            gateway = Some(url.trim().to_string());
        }
        if let Some(endpoint) = line.strip_prefix("zenoh") {
            zenoh = Some(endpoint.trim().to_string());
        }
    }
    Ok((processes, gateway.expect("set"), zenoh.expect("set")))
}

/// Runs the demo cell for one trace job and keeps the frames its camera published meanwhile,
/// as the replay folder `<out>/frames`.
pub async fn record(out: &Path, tool_speed: f64) -> anyhow::Result<Recorded> {
    let demo_out = out.join("record");
    eprintln!("recording the UR5e demo cell's frames over one trace (its first job runs first)");
    let (demo, gateway, zenoh) = serve_demo(&demo_out, tool_speed)?;
    let config = BusConfig {
        connect: vec![zenoh],
        ..Default::default()
    };
    let cell: CellId = CELL.parse()?;
    let bus = Bus::open(&config, &cell).await?;
    let info = bus.subscribe_latest(keys::camera_info(&cell)).await?;
    let frames = bus.subscribe(keys::camera_frame(&cell)).await?;
    let intrinsics = tokio::time::timeout(Duration::from_secs(10), info.recv())
        .await
        .context("no camera info from the demo cell")??;
    let intrinsics =
        edgetrace_detect::intrinsics_from_info(&intrinsics).map_err(anyhow::Error::msg)?;
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .build()?;
    let job = run_job(&http, &gateway, CELL);
    tokio::pin!(job);
    let mut recorded = Vec::new();
    let mut depth_scale_m = 0.001;
    let succeeded = loop {
        tokio::select! {
            done = &mut job => break done?,
            frame = frames.recv() => {
                let frame = frame?;
                depth_scale_m = frame.depth_scale_m;
                recorded.push(RecordedFrame {
                    color_rgb: frame.color_rgb8.to_vec(),
                    depth: edgetrace_proto::depth_values(&frame.depth_u16le),
                    t_base_camera: frame.t_base_camera.as_ref().and_then(isometry_from_pose),
                });
            }
        }
    };
    bus.close().await;
    drop(demo);
    if !succeeded {
        bail!(
            "the demo cell's recorded trace did not succeed; see {}",
            demo_out.join("logs").display()
        );
    }
    if recorded.len() < MIN_RECORDED_FRAMES {
        bail!(
            "only {} frames were recorded over the demo's trace",
            recorded.len()
        );
    }
    let dir = out.join("frames");
    let _ = std::fs::remove_dir_all(&dir);
    write_folder(&dir, &intrinsics, depth_scale_m, &recorded)?;
    eprintln!(
        "recorded {} frames ({}x{}) in {}",
        recorded.len(),
        intrinsics.width,
        intrinsics.height,
        dir.display()
    );
    Ok(Recorded {
        cell_file: demo_out.join(format!("{CELL}.toml")),
        frames: std::fs::canonicalize(&dir)?,
        count: recorded.len(),
    })
}

/// A gateway and copies of the recorded cell, all running.
pub struct Cells {
    pub processes: Processes,
    /// The gateway's base URL.
    pub http: String,
    /// The gateway's Zenoh endpoint.
    pub zenoh: String,
    pub names: Vec<String>,
}

/// How the cells run.
#[derive(Clone, Copy)]
pub struct CellSettings {
    /// How many copies of the cell.
    pub cells: usize,
    /// The replaying camera's rate, Hz.
    pub camera_rate_hz: f64,
    /// Zenoh shared memory on every session (`[bus] shared_memory`).
    pub shared_memory: bool,
}

fn table(value: Option<&mut toml::Value>) -> anyhow::Result<&mut toml::Table> {
    value
        .and_then(toml::Value::as_table_mut)
        .context("the recorded cell file lacks a section")
}

/// The recorded cell file as the cell `name`'s, its camera replaying `recorded`.
fn cell_file(
    recorded: &Recorded,
    name: &str,
    gateway_zenoh: &str,
    settings: &CellSettings,
) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(&recorded.cell_file)
        .with_context(|| format!("reading {}", recorded.cell_file.display()))?;
    let mut cell: toml::Table = text.parse()?;
    cell.insert("cell".into(), name.into());
    let mut bus = toml::Table::new();
    bus.insert("connect".into(), vec![gateway_zenoh.to_string()].into());
    bus.insert("listen".into(), vec!["tcp/127.0.0.1:0".to_string()].into());
    bus.insert("shared_memory".into(), settings.shared_memory.into());
    cell.insert("bus".into(), bus.into());
    let dir = recorded
        .cell_file
        .parent()
        .context("the recorded cell file has no folder")?;
    let robot = table(cell.get_mut("robot"))?;
    let urdf = robot
        .get("urdf")
        .and_then(toml::Value::as_str)
        .map(str::to_owned);
    if let Some(urdf) = urdf {
        let absolute = std::fs::canonicalize(dir.join(urdf))?;
        robot.insert(
            "urdf".into(),
            absolute.to_string_lossy().into_owned().into(),
        );
    }
    let camera = table(cell.get_mut("camera"))?;
    camera.insert("source".into(), "replay".into());
    camera.insert(
        "replay_dir".into(),
        recorded.frames.to_string_lossy().into_owned().into(),
    );
    camera.insert("rate_hz".into(), settings.camera_rate_hz.into());
    Ok(format!(
        "# {name}: the bench's copy of the recorded UR5e cell, its camera replaying.\n{}",
        toml::to_string(&cell)?
    ))
}

impl Cells {
    /// Starts a gateway and `settings.cells` copies of the recorded cell in `out`, and waits
    /// until the gateway reports every cell ready.
    pub async fn start(
        recorded: &Recorded,
        out: &Path,
        settings: CellSettings,
    ) -> anyhow::Result<Self> {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        let mut processes = Processes::new(&out.join("logs"))?;
        for stale in ["jobs.db", "jobs.db-wal", "jobs.db-shm"] {
            let _ = std::fs::remove_file(out.join(stale));
        }
        let gateway_file = out.join("gateway.toml");
        std::fs::write(
            &gateway_file,
            format!(
                "[http]\nlisten = \"127.0.0.1:0\"\n\n[store]\npath = \"{}\"\n\n[bus]\nlisten = [\"tcp/127.0.0.1:0\"]\nshared_memory = {}\n",
                out.join("jobs.db").display(),
                settings.shared_memory
            ),
        )?;
        let endpoints = processes.spawn_gateway(&gateway_file, STARTUP_TIMEOUT)?;
        let (Some(http), Some(zenoh)) = (endpoints.http, endpoints.zenoh_endpoint()) else {
            bail!("the gateway's ready file lacks its HTTP address or Zenoh locator");
        };
        let zenoh = zenoh.to_string();
        let names: Vec<String> = (1..=settings.cells).map(|i| format!("cell-{i}")).collect();
        for name in &names {
            let file = out.join(format!("{name}.toml"));
            std::fs::write(&file, cell_file(recorded, name, &zenoh, &settings)?)?;
            for service in SERVICES {
                processes.spawn(
                    &process_name(name, service),
                    &[
                        OsStr::new(service),
                        OsStr::new("--config"),
                        file.as_os_str(),
                    ],
                )?;
            }
        }
        let mut cells = Self {
            processes,
            http: format!("http://{http}"),
            zenoh,
            names,
        };
        cells.wait_ready().await?;
        Ok(cells)
    }

    async fn wait_ready(&mut self) -> anyhow::Result<()> {
        let http = reqwest::Client::builder()
            .timeout(Duration::from_secs(10))
            .build()?;
        let deadline = Instant::now() + STARTUP_TIMEOUT;
        loop {
            self.processes.check_alive()?;
            if let Ok(response) = http.get(format!("{}/v1/cells", self.http)).send().await
                && let Ok(listed) = response.json::<Value>().await
                && let Some(listed) = listed["cells"].as_array()
                && self.names.iter().all(|name| {
                    listed
                        .iter()
                        .any(|c| c["id"] == name.as_str() && c["ready"] == true)
                })
            {
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!(
                    "the cells were not ready within {} s",
                    STARTUP_TIMEOUT.as_secs()
                );
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }
}

/// Submits a trace job on `cell` and waits for its end: whether it succeeded.
pub async fn run_job(http: &reqwest::Client, base: &str, cell: &str) -> anyhow::Result<bool> {
    let job: Value = http
        .post(format!("{base}/v1/jobs"))
        .json(&json!({ "cell": cell, "mode": "acute" }))
        .send()
        .await?
        .json()
        .await?;
    let id = job["id"]
        .as_str()
        .with_context(|| format!("the gateway refused the job: {job}"))?
        .to_string();
    let deadline = Instant::now() + JOB_TIMEOUT;
    while Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let job: Value = http
            .get(format!("{base}/v1/jobs/{id}"))
            .send()
            .await?
            .json()
            .await?;
        match job["state"].as_str() {
            Some("succeeded") => return Ok(true),
            Some("failed" | "cancelled") => return Ok(false),
            _ => {}
        }
    }
    bail!(
        "job {id} on {cell} did not end within {} s",
        JOB_TIMEOUT.as_secs()
    )
}

/// Submits trace jobs on `cell` one after the other, at least one, while `more()` holds when a
/// job ends; how many succeeded and how many ran. `first_ended`, when given, is told when the
/// first job has ended.
pub async fn trace_jobs(
    base: &str,
    cell: &str,
    mut first_ended: Option<oneshot::Sender<()>>,
    more: impl Fn() -> bool,
) -> anyhow::Result<(usize, usize)> {
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .build()?;
    let (mut succeeded, mut ran) = (0, 0);
    loop {
        succeeded += usize::from(run_job(&http, base, cell).await?);
        ran += 1;
        if let Some(told) = first_ended.take() {
            let _ = told.send(());
        }
        if !more() {
            return Ok((succeeded, ran));
        }
    }
}

/// One edge observation as the bench saw it.
pub struct Seen {
    /// The frame's sequence number (per camera, one more per published frame).
    pub sequence: u64,
    /// The frame's capture stamp and the observation's publication, ns.
    pub captured_ns: u64,
    pub published_ns: u64,
    /// The detector's time on the frame, seconds.
    pub detect_s: f64,
    /// Frames the detector had not taken when it published this one, since it started.
    pub frames_skipped: u64,
}

impl Seen {
    /// The frame's age when its observation was published, milliseconds.
    pub fn age_ms(&self) -> f64 {
        edgetrace_bus::clock::seconds_between(self.captured_ns, self.published_ns) * 1e3
    }
}

/// Every edge observation the cell `cell`'s detector publishes within `duration`, in order, read
/// for its stamps and counts only.
pub async fn watch_observations(
    bus: &Bus,
    cell: &CellId,
    duration: Duration,
) -> anyhow::Result<Vec<Seen>> {
    let edges = bus.subscribe(keys::detector_edge_summary(cell)).await?;
    let deadline = tokio::time::Instant::now() + duration;
    let mut seen = Vec::new();
    loop {
        tokio::select! {
            observation = edges.recv() => {
                let observation = observation?;
                let Some(header) = observation.header else { continue };
                if observation.published_ns > 0 {
                    seen.push(Seen {
                        sequence: header.sequence,
                        captured_ns: header.stamp_ns,
                        published_ns: observation.published_ns,
                        detect_s: observation.detect_seconds,
                        frames_skipped: observation.frames_skipped,
                    });
                }
            }
            _ = tokio::time::sleep_until(deadline) => return Ok(seen),
        }
    }
}

/// Frames the detector did not take between the first and the last observation seen, by its
/// own count (a detector that started again in between counts from zero).
pub fn skipped_frames(seen: &[Seen]) -> u64 {
    seen.windows(2)
        .map(|w| w[1].frames_skipped.saturating_sub(w[0].frames_skipped))
        .sum()
}

/// Observations the bench did not receive between the first and the last it did: gaps in the
/// frame sequence of those seen that the detector's skipped frames do not account for (lost on
/// the way to the bench, not passed over by the detector).
pub fn missed_observations(seen: &[Seen]) -> u64 {
    let gaps: u64 = seen
        .windows(2)
        .map(|w| w[1].sequence.saturating_sub(w[0].sequence + 1))
        .sum();
    gaps.saturating_sub(skipped_frames(seen))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_detectors_count_gives_the_skipped_frames_and_other_gaps_are_missed_observations() {
        let seen = |sequence, frames_skipped| Seen {
            sequence,
            captured_ns: 1_000_000,
            published_ns: 6_000_000,
            detect_s: 0.002,
            frames_skipped,
        };
        // The detector skipped frame 6 and 7; the bench missed the observation of frame 10.
        let run: Vec<Seen> = [(3, 4), (4, 4), (5, 4), (8, 6), (9, 6), (11, 6)]
            .into_iter()
            .map(|(sequence, skipped)| seen(sequence, skipped))
            .collect();
        assert_eq!(skipped_frames(&run), 2);
        assert_eq!(missed_observations(&run), 1);
        assert_eq!(skipped_frames(&run[..3]), 0);
        assert_eq!(missed_observations(&run[..3]), 0);
        assert!((run[0].age_ms() - 5.0).abs() < 1e-9);
        // A detector that started again counts from zero: no frames skipped from the drop.
        let restarted = [seen(20, 9), seen(1, 0), seen(2, 0)];
        assert_eq!(skipped_frames(&restarted), 0);
    }
}
