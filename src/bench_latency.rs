//! `edgetrace bench latency`: frame-to-command latency of a cell tracing, per stage.
//!
//! The UR5e demo cell's frames are recorded once over a trace (its camera rendering); then the
//! cell runs again, its camera replaying them at 848x480 and 30 fps (`--fps`: up to the D435's
//! 90 at that size; no rendering; each frame
//! stamped at capture), its detector, kinematics and arm-driver separate processes, and traces
//! the aerostructure over and over for a while (see [`crate::bench_cell`]). A recorder on the
//! bus ([`edgetrace_kinematics::latency`]) takes each frame's capture stamp, the time its edge
//! observation was published and the time the continuation planned from it arrived; each
//! observation's detection time splits the first stage into the detector's work and the rest
//! (the camera's encoding, the Zenoh hand-off, decoding and waiting for the detector). The
//! detector's share of a core over the traces is read from its process's CPU time.

use crate::bench_cell::{self, CELL, CellSettings, Cells};
use crate::cpu_time::process_cpu_ms;
use crate::stats::percentile;
use anyhow::{Context, bail};
use edgetrace_bus::{Bus, BusConfig};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The bar: p99 of capture -> command, milliseconds, at 30 frames a second...
const BAR_P99_MS: f64 = 10.0;
/// ...and from [`FAST_FPS`] up: at 90 fps and 200 mm/s the tool moves 1.5 mm a frame, and the
/// loop must keep its margin (issue 28).
const FAST_BAR_P99_MS: f64 = 7.0;
const FAST_FPS: f64 = 60.0;

/// The bar at `fps`.
fn bar_p99_ms(fps: f64) -> f64 {
    if fps >= FAST_FPS {
        FAST_BAR_P99_MS
    } else {
        BAR_P99_MS
    }
}

#[derive(clap::Args)]
pub struct LatencyArgs {
    /// How long to trace (jobs one after the other), seconds.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// The tool speed asked for, m/s.
    #[arg(long, default_value_t = 0.1)]
    tool_speed: f64,
    /// The replaying camera's frames a second (1 to 90, the D435's fastest at 848x480).
    #[arg(long, default_value_t = 30.0, value_parser = fps_in_range)]
    fps: f64,
    /// Where the configs, the recorded frames and the logs go.
    #[arg(long, default_value = "out/bench-latency")]
    out: PathBuf,
    /// Frames between the cell's processes over the network path instead of Zenoh's shared
    /// memory (`[bus] shared_memory = false`).
    #[arg(long)]
    no_shared_memory: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

fn fps_in_range(text: &str) -> Result<f64, String> {
    let fps: f64 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if (1.0..=90.0).contains(&fps) {
        Ok(fps)
    } else {
        Err(format!("{fps} is not within 1..=90 frames a second"))
    }
}

pub async fn run(args: LatencyArgs) -> anyhow::Result<bool> {
    let recorded = bench_cell::record(&args.out, args.tool_speed).await?;
    let settings = CellSettings {
        cells: 1,
        camera_rate_hz: args.fps,
        shared_memory: !args.no_shared_memory,
    };
    let mut cells = Cells::start(&recorded, &args.out.join("replay"), settings).await?;
    let config = BusConfig {
        connect: vec![cells.zenoh.clone()],
        ..Default::default()
    };
    let cell: edgetrace_bus::CellId = CELL.parse()?;
    let bus = Bus::open(&config, &cell).await?;
    eprintln!("a first trace of the replaying cell (not measured)");
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .build()?;
    if !bench_cell::run_job(&http, &cells.http, CELL).await? {
        bail!(
            "the replaying cell's first trace failed; see {}",
            args.out.display()
        );
    }
    let duration = Duration::from_secs_f64(args.seconds);
    eprintln!("tracing for {:.0} s", args.seconds);
    let recorder = edgetrace_kinematics::latency::record(&bus, &cell, duration);
    let observations = bench_cell::watch_observations(&bus, &cell, duration);
    let detector = cells
        .processes
        .pid(&bench_cell::process_name(CELL, "detector"))
        .context("the detector's process")?
        .to_string();
    let (started, detector_before) = (Instant::now(), process_cpu_ms(&detector)?);
    let until = Instant::now() + duration;
    let jobs = bench_cell::trace_jobs(&cells.http, CELL, None, || Instant::now() < until);
    let (latencies, observations, jobs) = tokio::join!(recorder, observations, jobs);
    let (latencies, observations, (succeeded, ran)) = (latencies?, observations?, jobs?);
    let detector_cores =
        (process_cpu_ms(&detector)? - detector_before) / 1e3 / started.elapsed().as_secs_f64();
    cells.processes.check_alive()?;
    bus.close().await;
    drop(cells);
    let detection_ms: Vec<f64> = observations.iter().map(|o| o.detect_s * 1e3).collect();
    let hand_off_ms: Vec<f64> = observations
        .iter()
        .map(|o| o.age_ms() - o.detect_s * 1e3)
        .collect();
    let stages = [
        ("frame_to_observation", &latencies.frame_to_observation_ms),
        ("of_which_detection", &detection_ms),
        ("of_which_hand_off_and_queue", &hand_off_ms),
        (
            "observation_to_command",
            &latencies.observation_to_command_ms,
        ),
        ("frame_to_command", &latencies.frame_to_command_ms),
    ];
    let p99_ms = percentile(&latencies.frame_to_command_ms, 99.0);
    let bar = bar_p99_ms(args.fps);
    let skipped = bench_cell::skipped_frames(&observations);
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
        out.insert("bar_p99_ms".into(), json!(bar));
        out.insert("bar_met".into(), json!(p99_ms <= bar));
        out.insert("jobs".into(), json!(ran));
        out.insert("jobs_succeeded".into(), json!(succeeded));
        out.insert("seconds".into(), json!(args.seconds));
        out.insert("frames_recorded".into(), json!(recorded.count));
        out.insert("camera_rate_hz".into(), json!(args.fps));
        out.insert("frames_skipped".into(), json!(skipped));
        out.insert("detector_cores".into(), json!(detector_cores));
        out.insert("shared_memory".into(), json!(settings.shared_memory));
        println!("{}", Value::Object(out));
        return Ok(true);
    }
    println!(
        "{:<28} {:>8} {:>9} {:>9}",
        "stage", "samples", "p50 ms", "p99 ms"
    );
    for (name, values) in stages {
        println!(
            "{name:<28} {:>8} {:>9.2} {:>9.2}",
            values.len(),
            percentile(values, 50.0),
            percentile(values, 99.0)
        );
    }
    println!(
        "capture -> command p99 {p99_ms:.2} ms (bar {bar} ms: {}); {succeeded} of {ran} \
         jobs succeeded in {:.0} s at {} fps; {skipped} frames skipped; the detector used \
         {detector_cores:.2} of a core; shared memory {}",
        if p99_ms <= bar { "met" } else { "not met" },
        args.seconds,
        args.fps,
        if settings.shared_memory { "on" } else { "off" }
    );
    Ok(true)
}
