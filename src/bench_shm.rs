//! `edgetrace bench shm`: camera frames between two processes through Zenoh's shared memory
//! and over the network path, at 848x480 at 30 and 90 fps and 1280x720 at 30.
//!
//! For each size a few frames of the aerostructure are rendered once into a replay folder; a
//! camera process replays them (a Mover6 arm-driver process tells it where the arm is), and
//! this process subscribes to its frames latest-only and decodes each as the detector does.
//! Each case runs with `[bus] shared_memory` on and then off on both sessions, and gives the
//! frames received per second and the CPU time per frame of the camera process and of the
//! receiving one (from /proc, user + system), and how many frames arrived in shared memory.
//!
//! Where the copies go, per frame: the camera copies the recorded frame out of its folder and
//! packs depth into little-endian bytes, then encodes the message. With shared memory it encodes
//! straight into a buffer of the session's SHM pool and Zenoh sends only a reference to it; the
//! receiver decodes the message where it lies in the mapped pool (prost copies the two image
//! fields out). Over the network path the encoded vector is cut into batches, written to and
//! read from the loopback socket, and the fragments joined into one buffer before decoding.

use crate::bench_cell::Processes;
use crate::cpu_time;
use anyhow::Context;
use edgetrace_bus::{Bus, BusConfig, Latest, keys};
use edgetrace_camera::replay::{RecordedFrame, write_folder};
use edgetrace_optics::Intrinsics;
use edgetrace_proto::v1::RgbdFrame;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The bench's cell.
const CELL: &str = "shm-bench";
/// Frames rendered per size, replayed in a loop.
const FRAMES: usize = 4;
/// Frames received before the measurement starts.
const WARM_UP_FRAMES: usize = 30;
/// How long a frame may take to come (the camera decodes its folder first).
const FRAME_TIMEOUT: Duration = Duration::from_secs(60);
/// The cases: width, height, frames per second.
const CASES: [(u32, u32, f64); 3] = [(848, 480, 30.0), (848, 480, 90.0), (1280, 720, 30.0)];

#[derive(clap::Args)]
pub struct ShmArgs {
    /// How long each case is measured, seconds.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Where the frames, configs and logs go.
    #[arg(long, default_value = "out/bench-shm")]
    out: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

/// Renders `FRAMES` views of the aerostructure's top edge at `width` x `height` into `dir`.
fn render_frames(dir: &Path, width: u32, height: u32) -> anyhow::Result<()> {
    let scene = edgetrace_sim::scene_by_name("aerostructure-600")?;
    let r = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let k = Intrinsics::d435_at(width, height);
    let frames: Vec<RecordedFrame> = (0..FRAMES)
        .map(|i| {
            let y = 0.15 - 0.05 * i as f64;
            let pose = Isometry3::from_parts(Translation3::new(0.30, y, 0.17), rotation);
            let frame = edgetrace_sim::render(&scene, &k, &pose);
            RecordedFrame {
                color_rgb: frame.color_rgb,
                depth: frame.depth_mm,
                t_base_camera: None,
            }
        })
        .collect();
    write_folder(dir, &k, 0.001, &frames)
}

/// The next frame, its depth read as values as the detector does before detecting (in place
/// when it can be, see [`edgetrace_proto::depth_view`]);
/// fails within half a second, with its log, when a process of the case has exited.
async fn receive(
    frames: &Latest<RgbdFrame>,
    processes: &mut Processes,
) -> anyhow::Result<RgbdFrame> {
    let deadline = Instant::now() + FRAME_TIMEOUT;
    let frame = loop {
        if let Ok(frame) = tokio::time::timeout(Duration::from_millis(500), frames.recv()).await {
            break frame?;
        }
        processes.check_alive()?;
        anyhow::ensure!(
            Instant::now() < deadline,
            "no frame from the camera within {FRAME_TIMEOUT:?}"
        );
    };
    std::hint::black_box(&*edgetrace_proto::depth_view(&frame.depth_u16le));
    Ok(frame)
}

/// One case measured: frames per second and CPU per frame.
async fn measure(
    args: &ShmArgs,
    frames_dir: &Path,
    (width, height, rate_hz): (u32, u32, f64),
    shared_memory: bool,
) -> anyhow::Result<Value> {
    let name = format!(
        "{width}x{height}-{rate_hz}fps-{}",
        if shared_memory { "shm" } else { "network" }
    );
    let dir = args.out.join(&name);
    let mut processes = Processes::new(&dir.join("logs"))?;
    let config = BusConfig {
        shared_memory,
        ..Default::default()
    };
    let cell: edgetrace_bus::CellId = CELL.parse()?;
    let bus = Bus::open(&config, &cell).await?;
    let endpoint = bus
        .listening()
        .await
        .into_iter()
        .next()
        .context("the bench's session listens nowhere")?;
    let cell_file = dir.join("cell.toml");
    std::fs::write(
        &cell_file,
        format!(
            "cell = \"{CELL}\"\n\n[bus]\nconnect = [\"{endpoint}\"]\nlisten = [\"tcp/127.0.0.1:0\"]\nshared_memory = {shared_memory}\n\n[robot]\nmodel = \"mover6\"\nt_flange_camera = {{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}\nt_flange_tool = {{ xyz = [0.0, 0.0, 0.1], rpy = [0.0, 0.0, 0.0] }}\n\n[camera]\nsource = \"replay\"\nreplay_dir = \"{}\"\nrate_hz = {rate_hz}\n",
            std::fs::canonicalize(frames_dir)?.display()
        ),
    )?;
    let frames = bus.subscribe_latest(keys::camera_frame(&cell)).await?;
    for service in ["arm-driver", "camera"] {
        processes.spawn(
            service,
            &[
                OsStr::new(service),
                OsStr::new("--config"),
                cell_file.as_os_str(),
            ],
        )?;
    }
    let camera_pid = processes
        .pid("camera")
        .context("the camera's process")?
        .to_string();
    for _ in 0..WARM_UP_FRAMES {
        receive(&frames, &mut processes).await?;
    }
    let shm_before = bus.shm_received();
    let (camera_before, own_before) = (
        cpu_time::process_cpu_ms(&camera_pid)?,
        cpu_time::process_cpu_ms("self")?,
    );
    let started = Instant::now();
    let first = receive(&frames, &mut processes).await?;
    let first_sequence = first.header.map_or(0, |h| h.sequence);
    let mut received = 1u64;
    let mut last_sequence = first_sequence;
    while started.elapsed().as_secs_f64() < args.seconds {
        let frame = receive(&frames, &mut processes).await?;
        last_sequence = frame.header.map_or(last_sequence, |h| h.sequence);
        received += 1;
    }
    let wall_s = started.elapsed().as_secs_f64();
    let camera_ms = cpu_time::process_cpu_ms(&camera_pid)? - camera_before;
    let own_ms = cpu_time::process_cpu_ms("self")? - own_before;
    let in_shm = bus.shm_received() - shm_before;
    processes.check_alive()?;
    drop(processes);
    bus.close().await;
    let published = (last_sequence - first_sequence + 1) as f64;
    Ok(json!({
        "case": name,
        "width": width,
        "height": height,
        "rate_hz": rate_hz,
        "shared_memory": shared_memory,
        "frames_received": received,
        "frames_per_s": received as f64 / wall_s,
        "frames_published_per_s": published / wall_s,
        "received_in_shm": in_shm,
        "camera_cpu_ms_per_frame": camera_ms / published,
        "receiver_cpu_ms_per_frame": own_ms / received as f64,
        "frame_bytes": u64::from(width) * u64::from(height) * 5,
    }))
}

pub async fn run(args: ShmArgs) -> anyhow::Result<bool> {
    let mut rows = Vec::new();
    for case in CASES {
        let (width, height, _) = case;
        let frames_dir = args.out.join(format!("frames-{width}x{height}"));
        if !frames_dir
            .join(edgetrace_camera::replay::INTRINSICS_FILE)
            .exists()
        {
            eprintln!("rendering {FRAMES} frames at {width}x{height}");
            render_frames(&frames_dir, width, height)?;
        }
        for shared_memory in [true, false] {
            eprintln!(
                "{width}x{height} at {} fps, shared memory {}",
                case.2,
                if shared_memory { "on" } else { "off" }
            );
            rows.push(measure(&args, &frames_dir, case, shared_memory).await?);
        }
    }
    if args.json {
        println!(
            "{}",
            json!({ "rows": rows, "seconds_per_case": args.seconds })
        );
        return Ok(true);
    }
    let number = |row: &Value, key: &str| row[key].as_f64().unwrap_or(f64::NAN);
    println!(
        "{:<28} {:>8} {:>10} {:>8} {:>14} {:>16}",
        "case", "fps", "published", "in shm", "camera ms/frm", "receiver ms/frm"
    );
    for row in &rows {
        println!(
            "{:<28} {:>8.1} {:>10.1} {:>8} {:>14.3} {:>16.3}",
            row["case"].as_str().unwrap_or(""),
            number(row, "frames_per_s"),
            number(row, "frames_published_per_s"),
            row["received_in_shm"],
            number(row, "camera_cpu_ms_per_frame"),
            number(row, "receiver_cpu_ms_per_frame"),
        );
    }
    Ok(true)
}
