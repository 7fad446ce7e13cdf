//! `edgetrace bench`: performance figures of the loop a cell runs, each measured in one run and
//! printed as a table (or one JSON object with `--json`).
//!
//! `bench detector`: edgetrace's acute detector against a straightforward Python + OpenCV
//! implementation of the paper's method (tools/detect_reference.py) on the same real D435
//! frame, one after the other in the same run, both on one thread; and the detector alone on
//! simulated 848x480 and 1280x720 frames. Each frame's time is taken on the wall clock and as
//! the thread's CPU time, which a host shared with other work disturbs far less; the ratio is
//! of CPU medians.
//!
//! `bench latency`: a simulated UR5e cell (`edgetrace demo --serve`, its services as separate
//! processes) traces the aerostructure over and over for a while; a recorder on the bus
//! ([`edgetrace_kinematics::latency`]) takes each frame's capture stamp, the time its edge
//! observation was published and the time the continuation planned from it arrived, and the
//! percentiles of each stage are printed.

use anyhow::{Context, bail};
use edgetrace_camera::replay::{Recording, load_color_png, load_depth_png};
use edgetrace_detector::{DetectorConfig, ImageView, Intrinsics, detect_acute};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The figure to measure.
#[derive(clap::Subcommand)]
pub enum Bench {
    /// The acute detector's time per frame on one core against the Python + OpenCV reference.
    Detector(DetectorArgs),
    /// Frame-to-command latency per stage over a trace of a simulated cell.
    Latency(LatencyArgs),
}

#[derive(clap::Args)]
pub struct LatencyArgs {
    /// How long to trace (jobs one after the other), seconds.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// The tool speed asked for, m/s.
    #[arg(long, default_value_t = 0.1)]
    tool_speed: f64,
    /// Where the demo's configs and logs go.
    #[arg(long, default_value = "out/bench-latency")]
    out: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct DetectorArgs {
    /// The real D435 recording (color_000.png, depth_000.png, intrinsics.json).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/realsense-d435-office"))]
    data: PathBuf,
    /// Timed frames per measurement (after a warm-up of a tenth as many).
    #[arg(long, default_value_t = 300)]
    iterations: usize,
    /// Python with numpy and opencv-python (default: the venv of
    /// scripts/install-python-tools.sh, $EDGETRACE_VENV or ~/.cache/edgetrace/venv).
    #[arg(long)]
    python: Option<PathBuf>,
    /// Leave the Python reference out (e.g. to profile edgetrace's detector alone).
    #[arg(long)]
    no_reference: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

pub async fn run(bench: Bench) -> anyhow::Result<bool> {
    match bench {
        Bench::Detector(args) => detector(args),
        Bench::Latency(args) => latency(args).await,
    }
}

/// One frame, owned.
struct Frame {
    name: String,
    intrinsics: Intrinsics,
    color: Vec<u8>,
    depth: Vec<u16>,
    depth_scale_m: f64,
}

impl Frame {
    fn view(&self) -> ImageView<'_> {
        ImageView {
            width: self.intrinsics.width,
            height: self.intrinsics.height,
            color_rgb: &self.color,
            depth: &self.depth,
            depth_scale_m: self.depth_scale_m,
        }
    }
}

/// The recording's first frame, depth as recorded (not aligned to colour, as the reference
/// reads it), with the colour intrinsics.
fn real_frame(dir: &Path) -> anyhow::Result<Frame> {
    let recording = Recording::load(dir)?;
    let k = recording.color;
    anyhow::ensure!(
        (recording.depth.width, recording.depth.height) == (k.width, k.height),
        "{}: depth and colour differ in size",
        dir.display()
    );
    Ok(Frame {
        name: format!("real D435 {}x{}", k.width, k.height),
        color: load_color_png(&dir.join("color_000.png"), &k)?,
        depth: load_depth_png(&dir.join("depth_000.png"), &recording.depth)?,
        intrinsics: k,
        depth_scale_m: recording.depth_scale_m,
    })
}

/// The aerostructure-600 panel's top edge from 0.10 m in front of it, as the criterion bench
/// renders it: camera at (0.30, 0.15, 0.17) looking along world +x.
fn simulated_frame(width: u32, height: u32) -> anyhow::Result<Frame> {
    let scene = edgetrace_sim::scene_by_name("aerostructure-600")?;
    let r = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let pose = Isometry3::from_parts(Translation3::new(0.30, 0.15, 0.17), rotation);
    let intrinsics = Intrinsics::d435_at(width, height);
    let frame = edgetrace_sim::render(&scene, &intrinsics, &pose);
    Ok(Frame {
        name: format!("sim {width}x{height}"),
        intrinsics,
        color: frame.color_rgb,
        depth: frame.depth_mm,
        depth_scale_m: 0.001,
    })
}

/// Times per frame, milliseconds: (median, mean).
fn summary(mut times_ms: Vec<f64>) -> (f64, f64) {
    let mean = times_ms.iter().sum::<f64>() / times_ms.len() as f64;
    times_ms.sort_by(f64::total_cmp);
    let n = times_ms.len();
    let median = (times_ms[(n - 1) / 2] + times_ms[n / 2]) / 2.0;
    (median, mean)
}

#[repr(C)]
struct Timespec {
    seconds: i64,
    nanoseconds: i64,
}

unsafe extern "C" {
    fn clock_gettime(clock: i32, time: *mut Timespec) -> i32;
}

/// Linux's CLOCK_THREAD_CPUTIME_ID.
const THREAD_CPU_CLOCK: i32 = 3;

/// CPU time the calling thread has used, milliseconds.
fn thread_cpu_ms() -> f64 {
    let mut t = Timespec {
        seconds: 0,
        nanoseconds: 0,
    };
    // SAFETY: clock_gettime writes one timespec to the pointer given, which is valid.
    let failed = unsafe { clock_gettime(THREAD_CPU_CLOCK, &mut t) } != 0;
    if failed {
        return f64::NAN;
    }
    t.seconds as f64 * 1e3 + t.nanoseconds as f64 * 1e-6
}

/// edgetrace's acute detector on `frame`: one row of the table.
fn time_edgetrace(frame: &Frame, iterations: usize) -> anyhow::Result<Value> {
    let cfg = DetectorConfig::default();
    let view = frame.view();
    let k = &frame.intrinsics;
    let points = detect_acute(&view, k, &cfg)
        .with_context(|| format!("{}: the detector finds no edge", frame.name))?
        .points_camera
        .len();
    for _ in 0..iterations.div_ceil(10) {
        std::hint::black_box(detect_acute(&view, k, &cfg).ok());
    }
    let (wall, cpu): (Vec<f64>, Vec<f64>) = (0..iterations)
        .map(|_| {
            let (started, cpu) = (Instant::now(), thread_cpu_ms());
            std::hint::black_box(detect_acute(&view, k, &cfg).ok());
            (started.elapsed().as_secs_f64() * 1e3, thread_cpu_ms() - cpu)
        })
        .unzip();
    let (median, mean) = summary(wall);
    let (cpu_median, cpu_mean) = summary(cpu);
    Ok(json!({
        "frame": frame.name,
        "implementation": "edgetrace acute",
        "median_ms": median,
        "mean_ms": mean,
        "cpu_median_ms": cpu_median,
        "cpu_mean_ms": cpu_mean,
        "points": points,
    }))
}

/// The venv's Python, checked to have numpy and OpenCV.
fn reference_python(given: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    let python = match given {
        Some(p) => p,
        None => match std::env::var_os("EDGETRACE_VENV") {
            Some(v) => PathBuf::from(v),
            None => std::env::var_os("HOME")
                .map(|h| PathBuf::from(h).join(".cache/edgetrace/venv"))
                .context("neither EDGETRACE_VENV nor HOME is set")?,
        }
        .join("bin/python3"),
    };
    let ok = Command::new(&python)
        .args(["-c", "import numpy, cv2"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        bail!(
            "{} cannot import numpy and cv2: run scripts/install-python-tools.sh (or pass --python)",
            python.display()
        );
    }
    Ok(python)
}

/// The Python + OpenCV reference on the recording's first frame: one row of the table.
fn time_reference(
    python: &Path,
    dir: &Path,
    frame: &str,
    iterations: usize,
) -> anyhow::Result<Value> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/detect_reference.py");
    let out = Command::new(python)
        .arg(script)
        .arg(dir)
        .args(["--iterations", &iterations.to_string()])
        .args(["--warmup", &iterations.div_ceil(10).to_string()])
        .output()
        .with_context(|| format!("running {script}"))?;
    if !out.status.success() {
        bail!(
            "{script} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let result: Value =
        serde_json::from_slice(&out.stdout).with_context(|| format!("{script} printed no JSON"))?;
    Ok(json!({
        "frame": frame,
        "implementation": "python + opencv (tools/detect_reference.py)",
        "median_ms": result["median_ms"],
        "mean_ms": result["mean_ms"],
        "cpu_median_ms": result["cpu_median_ms"],
        "cpu_mean_ms": result["cpu_mean_ms"],
        "points": result["points"],
    }))
}

fn detector(args: DetectorArgs) -> anyhow::Result<bool> {
    edgetrace_detector::set_opencv_threads(1)?;
    let real = real_frame(&args.data)?;
    let mut rows = Vec::new();
    if !args.no_reference {
        let python = reference_python(args.python)?;
        rows.push(time_reference(
            &python,
            &args.data,
            &real.name,
            args.iterations,
        )?);
    }
    rows.push(time_edgetrace(&real, args.iterations)?);
    for (w, h) in [(848, 480), (1280, 720)] {
        rows.push(time_edgetrace(&simulated_frame(w, h)?, args.iterations)?);
    }
    let number = |row: &Value, key: &str| row[key].as_f64().unwrap_or(f64::NAN);
    let ratio = |key: &str| number(&rows[0], key) / number(&rows[1], key);
    let speedup = (!args.no_reference).then(|| ratio("cpu_median_ms"));
    let wall_speedup = (!args.no_reference).then(|| ratio("median_ms"));
    if args.json {
        println!(
            "{}",
            json!({
                "rows": rows,
                "speedup_real_frame": speedup,
                "wall_speedup_real_frame": wall_speedup,
            })
        );
        return Ok(true);
    }
    println!(
        "{:<20} {:<46} {:>11} {:>11} {:>10} {:>7}",
        "frame", "implementation", "cpu med ms", "cpu mean ms", "wall med ms", "points"
    );
    for row in &rows {
        println!(
            "{:<20} {:<46} {:>11.3} {:>11.3} {:>10.3} {:>7}",
            row["frame"].as_str().unwrap_or(""),
            row["implementation"].as_str().unwrap_or(""),
            number(row, "cpu_median_ms"),
            number(row, "cpu_mean_ms"),
            number(row, "median_ms"),
            row["points"]
        );
    }
    if let (Some(s), Some(w)) = (speedup, wall_speedup) {
        println!(
            "edgetrace is {s:.2}x the Python + OpenCV reference on the real frame (CPU medians, \
             one thread each, this run; {w:.2}x on the wall clock)"
        );
    }
    Ok(true)
}

/// The demo's cell.
const CELL: &str = "cell-1";

/// `edgetrace demo --serve`, stopped (SIGINT, so it stops its services) on drop.
struct Served(Child);

impl Drop for Served {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-INT", &self.0.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if matches!(self.0.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts the UR5e demo in serve mode; after its first job, its gateway URL and Zenoh endpoint.
fn serve_demo(args: &LatencyArgs) -> anyhow::Result<(Served, String, String)> {
    let mut child = Command::new(std::env::current_exe()?)
        .args(["demo", "--serve", "--robot", "ur5e", "--depth-noise"])
        .args(["--tool-speed", &args.tool_speed.to_string(), "--out"])
        .arg(&args.out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting edgetrace demo --serve")?;
    let stderr = child.stderr.take().context("the demo's stderr")?;
    let served = Served(child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let (mut gateway, mut zenoh) = (None, None);
    let deadline = Instant::now() + Duration::from_secs(240);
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
    Ok((served, gateway.expect("set"), zenoh.expect("set")))
}

/// Submits trace jobs one after the other until `until`; how many succeeded.
async fn trace_until(base: &str, until: Instant) -> anyhow::Result<usize> {
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .build()?;
    let mut succeeded = 0;
    while Instant::now() < until {
        let job: Value = http
            .post(format!("{base}/v1/jobs"))
            .json(&json!({ "cell": CELL, "mode": "acute" }))
            .send()
            .await?
            .json()
            .await?;
        let id = job["id"].as_str().context("job without an id")?.to_string();
        loop {
            tokio::time::sleep(Duration::from_millis(200)).await;
            let job: Value = http
                .get(format!("{base}/v1/jobs/{id}"))
                .send()
                .await?
                .json()
                .await?;
            match job["state"].as_str() {
                Some("succeeded") => succeeded += 1,
                Some("failed" | "cancelled") => {}
                _ => continue,
            }
            break;
        }
    }
    Ok(succeeded)
}

/// The `p`-th percentile (nearest rank) of `values`, NaN when empty.
fn percentile(values: &[f64], p: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

async fn latency(args: LatencyArgs) -> anyhow::Result<bool> {
    eprintln!("starting the UR5e demo (its first job runs before the measurement)");
    let (served, gateway, zenoh) = serve_demo(&args)?;
    let config = edgetrace_bus::BusConfig {
        connect: vec![zenoh],
        ..Default::default()
    };
    let bus = edgetrace_bus::Bus::open(&config, CELL).await?;
    let duration = Duration::from_secs_f64(args.seconds);
    eprintln!("tracing for {:.0} s", args.seconds);
    let recorder = edgetrace_kinematics::latency::record(&bus, CELL, duration);
    let jobs = trace_until(&gateway, Instant::now() + duration);
    let (recorded, jobs) = tokio::join!(recorder, jobs);
    let (recorded, jobs) = (recorded?, jobs?);
    bus.close().await;
    drop(served);
    let stages = [
        ("frame_to_observation", &recorded.frame_to_observation_ms),
        (
            "observation_to_command",
            &recorded.observation_to_command_ms,
        ),
        ("frame_to_command", &recorded.frame_to_command_ms),
    ];
    let p99_ms = percentile(&recorded.frame_to_command_ms, 99.0);
    if args.json {
        let mut out = serde_json::Map::new();
        for (name, values) in stages {
            out.insert(
                name.into(),
                json!({
                    "samples": values.len(),
                    "p50_ms": percentile(values, 50.0),
                    "p99_ms": percentile(values, 99.0),
                }),
            );
        }
        out.insert("p99_ms".into(), json!(p99_ms));
        out.insert("jobs_succeeded".into(), json!(jobs));
        out.insert("seconds".into(), json!(args.seconds));
        println!("{}", Value::Object(out));
        return Ok(true);
    }
    println!(
        "{:<24} {:>8} {:>9} {:>9}",
        "stage", "samples", "p50 ms", "p99 ms"
    );
    for (name, values) in stages {
        println!(
            "{name:<24} {:>8} {:>9.2} {:>9.2}",
            values.len(),
            percentile(values, 50.0),
            percentile(values, 99.0)
        );
    }
    println!("{jobs} jobs succeeded in {:.0} s", args.seconds);
    Ok(true)
}
