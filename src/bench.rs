//! `edgetrace bench`: performance figures of the loop a cell runs, each measured in one run and
//! printed as a table (or one JSON object with `--json`).
//!
//! `bench detector`: edgetrace's acute detector against a straightforward Python + OpenCV
//! implementation of the paper's method (tools/detect_reference.py) on the same real D435
//! frame, one after the other in the same run, both on one thread; and the detector alone on
//! simulated 848x480 and 1280x720 frames, and on the same frames all the detector service does
//! with a frame once it has arrived (depth unpacked, the edge, its surface normals, base-frame
//! points), as the loop pays for it. Each frame's time is taken on the wall clock and as
//! the thread's CPU time, which a host shared with other work disturbs far less; the ratio is
//! of CPU medians.
//!
//! `bench latency` ([`crate::bench_latency`]): frame-to-command latency per stage of a cell
//! tracing with its camera replaying recorded frames. `bench shm` ([`crate::bench_shm`]): frames
//! between processes through Zenoh's shared memory and over the network path. `bench cells`
//! ([`crate::bench_cells`]): how many cells this host runs with every detector keeping up.

use anyhow::{Context, bail};
use edgetrace_camera::replay::{Recording, load_color_png, load_depth_png};
use edgetrace_detect::{
    DetectorConfig, DetectorSection, ImageView, Intrinsics, Method, NormalCache, detect_acute,
};
use edgetrace_proto::pose_from_isometry;
use edgetrace_proto::v1::RgbdFrame;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::cell::{Cell, RefCell};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The figure to measure.
#[derive(clap::Subcommand)]
pub enum Bench {
    /// The acute detector's time per frame on one core against the Python + OpenCV reference.
    Detector(DetectorArgs),
    /// Frame-to-command latency per stage of a cell tracing, its camera replaying recorded
    /// 848x480 frames.
    Latency(crate::bench_latency::LatencyArgs),
    /// Frames per second and CPU per frame between two processes, with and without Zenoh's
    /// shared memory.
    Shm(crate::bench_shm::ShmArgs),
    /// The most cells (replaying camera, detector, trace planning) this host runs with every
    /// detector keeping up.
    Cells(crate::bench_cells::CellsArgs),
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
        Bench::Latency(args) => crate::bench_latency::run(args).await,
        Bench::Shm(args) => crate::bench_shm::run(args).await,
        Bench::Cells(args) => crate::bench_cells::run(args).await,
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
    let detect = || detect_acute(&view, k, &cfg).map(|e| e.points_camera.len());
    time_rows(frame, "edgetrace acute", iterations, detect)
}

/// How the service rows' frames meet the detector's cache of surface planes.
#[derive(Clone, Copy)]
enum Planes {
    /// Every frame a first one: no plane to reuse (the cost of a new view).
    Cold,
    /// The camera moving along at 20 mm/s, 30 fps: each frame's pose 0.7 mm on from the last.
    /// With the image unchanged the edge moves in the base frame instead of staying put, so
    /// fewer planes are reused than on a real trace.
    Moving,
}

/// Camera travel per frame in [`Planes::Moving`], metres.
const MOVING_STEP_M: f64 = 0.02 / 30.0;

/// What the detector service does with `frame` once it has arrived
/// ([`edgetrace_detect::observe`]): the depth unpacked, the acute edge found, its
/// surface normals and the base-frame points: one row of the table.
fn time_service(frame: &Frame, iterations: usize, planes: Planes) -> anyhow::Result<Value> {
    let wire = RefCell::new(RgbdFrame {
        header: None,
        width: frame.intrinsics.width,
        height: frame.intrinsics.height,
        color_rgb8: frame.color.clone().into(),
        depth_u16le: edgetrace_proto::depth_bytes(&frame.depth),
        depth_scale_m: frame.depth_scale_m,
        t_base_camera: None,
    });
    let config = DetectorSection::default();
    let cache = RefCell::new(NormalCache::default());
    let frames = Cell::new(0u32);
    let observe = || {
        let at = match planes {
            Planes::Cold => {
                *cache.borrow_mut() = NormalCache::default();
                Isometry3::identity()
            }
            Planes::Moving => {
                frames.set(frames.get() + 1);
                Isometry3::translation(f64::from(frames.get()) * MOVING_STEP_M, 0.0, 0.0)
            }
        };
        wire.borrow_mut().t_base_camera = Some(pose_from_isometry(&at));
        let observation = edgetrace_detect::observe(
            &wire.borrow(),
            &frame.intrinsics,
            &config,
            Method::Acute,
            &mut cache.borrow_mut(),
        );
        match observation.error.is_empty() {
            true => Ok(observation.points_base.len()),
            false => Err(observation.error),
        }
    };
    let implementation = match planes {
        Planes::Cold => "edgetrace service (+ normals, no plane to reuse)",
        Planes::Moving => "edgetrace service (+ normals, camera moving)",
    };
    let mut row = time_rows(frame, implementation, iterations, observe)?;
    let cache = cache.borrow();
    row["planes_reused"] = json!(cache.reused as f64 / cache.sampled.max(1) as f64);
    Ok(row)
}

/// `run` on `frame` timed `iterations` times after a warm-up: one row of the table.
fn time_rows<E: std::fmt::Display>(
    frame: &Frame,
    implementation: &str,
    iterations: usize,
    run: impl Fn() -> Result<usize, E>,
) -> anyhow::Result<Value> {
    let points = run().map_err(|e| anyhow::anyhow!("{}: {implementation}: {e}", frame.name))?;
    for _ in 0..iterations.div_ceil(10) {
        std::hint::black_box(run().ok());
    }
    let (wall, cpu): (Vec<f64>, Vec<f64>) = (0..iterations)
        .map(|_| {
            let (started, cpu) = (Instant::now(), thread_cpu_ms());
            std::hint::black_box(run().ok());
            (started.elapsed().as_secs_f64() * 1e3, thread_cpu_ms() - cpu)
        })
        .unzip();
    let (median, mean) = summary(wall);
    let (cpu_median, cpu_mean) = summary(cpu);
    Ok(json!({
        "frame": frame.name,
        "implementation": implementation,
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
    edgetrace_detect::set_opencv_threads(1)?;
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
        let frame = simulated_frame(w, h)?;
        rows.push(time_edgetrace(&frame, args.iterations)?);
        rows.push(time_service(&frame, args.iterations, Planes::Cold)?);
        rows.push(time_service(&frame, args.iterations, Planes::Moving)?);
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
        "{:<20} {:<48} {:>11} {:>11} {:>10} {:>7}",
        "frame", "implementation", "cpu med ms", "cpu mean ms", "wall med ms", "points"
    );
    for row in &rows {
        println!(
            "{:<20} {:<48} {:>11.3} {:>11.3} {:>10.3} {:>7}",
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
