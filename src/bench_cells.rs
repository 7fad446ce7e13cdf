//! `edgetrace bench cells`: how many cells this host runs with every detector keeping up.
//!
//! N copies of the UR5e cell (see [`crate::bench_cell`]), each its camera replaying recorded
//! frames at 848x480 and 30 fps with no rendering, its detector, kinematics and arm-driver, all
//! separate processes, trace one job after another on one gateway, for N = 1, 2, ... until a
//! cell's detector falls behind. The cells' jobs are out of step (`--stagger-s`; 0 starts them
//! in step, as a fleet job does), and the measured window begins when every cell has ended its
//! first job. A detector keeps up when no frame it observed was older than `--max-age-ms` when
//! its observation was published and it skipped none, by its own count of the gaps in the
//! frames it took (`EdgeObservation.frames_skipped`): frames are held for it two deep, so a
//! frame is passed over only when two more arrive while it is still busy. An observation that
//! did not reach the bench is counted apart (`observations_missed`), not as the detector's.
//! `cells` is the largest N at which every cell kept up.

use crate::bench_cell::{self, CellSettings, Cells, Processes};
use crate::cpu_time::process_cpu_ms;
use crate::stats::percentile;
use edgetrace_bus::{Bus, BusConfig};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The replaying cameras' rate, Hz.
const CAMERA_RATE_HZ: f64 = 30.0;
/// The goal: cells on this host.
const GOAL_CELLS: usize = 8;

#[derive(clap::Args)]
pub struct CellsArgs {
    /// The most cells to try.
    #[arg(long, default_value_t = GOAL_CELLS)]
    max: usize,
    /// The fewest cells to try (start the search there).
    #[arg(long, default_value_t = 1)]
    min: usize,
    /// How long each number of cells traces, seconds.
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
    /// A frame older than this when its observation is published means the detector is behind.
    #[arg(long, default_value_t = 100.0)]
    max_age_ms: f64,
    /// How much later each cell starts its first job than the one before, seconds: cells of a
    /// plant do not start their jobs in step. A job of the replaying cell takes about 6.5 s, and
    /// jobs that start together stay together; 0 starts every cell's jobs at once, as a fleet
    /// job does.
    #[arg(long, default_value_t = 1.3)]
    stagger_s: f64,
    /// The tool speed asked for, m/s.
    #[arg(long, default_value_t = 0.1)]
    tool_speed: f64,
    /// Where the configs, the recorded frames and the logs go.
    #[arg(long, default_value = "out/bench-cells")]
    out: PathBuf,
    /// Frames over the network path instead of Zenoh's shared memory.
    #[arg(long)]
    no_shared_memory: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

/// How one cell's detector did.
struct CellRun {
    cell: String,
    observed: usize,
    skipped: u64,
    /// Observations published that did not reach the bench (not the detector's doing).
    missed: u64,
    p99_age_ms: f64,
    max_age_ms: f64,
    jobs: usize,
    jobs_succeeded: usize,
}

impl CellRun {
    fn keeps_up(&self, max_age_ms: f64) -> bool {
        self.observed > 0 && self.skipped == 0 && self.max_age_ms <= max_age_ms
    }

    fn json(&self, max_age_ms: f64) -> Value {
        json!({
            "cell": self.cell,
            "observed": self.observed,
            "skipped": self.skipped,
            "observations_missed": self.missed,
            "p99_age_ms": self.p99_age_ms,
            "max_age_ms": self.max_age_ms,
            "jobs": self.jobs,
            "jobs_succeeded": self.jobs_succeeded,
            "keeps_up": self.keeps_up(max_age_ms),
        })
    }
}

/// The processes of a run by what they are: the gateway, and each service of every cell.
fn process_groups(cells: &Cells) -> Vec<(&'static str, Vec<String>)> {
    let mut groups = vec![("gateway", vec!["gateway".to_string()])];
    for service in bench_cell::SERVICES {
        let names = cells
            .names
            .iter()
            .map(|cell| bench_cell::process_name(cell, service))
            .collect();
        groups.push((service, names));
    }
    groups
}

/// Each group's CPU time so far, milliseconds.
fn cpu_ms(processes: &Processes, groups: &[(&str, Vec<String>)]) -> anyhow::Result<Vec<f64>> {
    groups
        .iter()
        .map(|(_, names)| {
            names.iter().try_fold(0.0, |sum, name| {
                let pid = processes
                    .pid(name)
                    .ok_or_else(|| anyhow::anyhow!("no process {name}"))?;
                Ok(sum + process_cpu_ms(&pid.to_string())?)
            })
        })
        .collect()
}

/// What the run cost the host, in cores (CPU seconds per second): each service per cell, the
/// gateway, and all of it per cell.
fn cpu_cores(
    groups: &[(&str, Vec<String>)],
    before: &[f64],
    after: &[f64],
    wall: Duration,
    cells: usize,
) -> Value {
    let mut cores = serde_json::Map::new();
    let mut total = 0.0;
    for (((name, members), b), a) in groups.iter().zip(before).zip(after) {
        let used = (a - b) / 1e3 / wall.as_secs_f64();
        total += used;
        // A cell's service: its mean over the cells; the gateway: all of it.
        let share = if *name == "gateway" {
            used
        } else {
            used / members.len() as f64
        };
        cores.insert((*name).to_string(), json!(share));
    }
    cores.insert("per_cell".into(), json!(total / cells as f64));
    Value::Object(cores)
}

/// How each cell's detector did over a run of `n` cells, and what the run cost in cores.
struct Tried {
    runs: Vec<CellRun>,
    cpu_cores: Value,
}

/// Runs `n` cells for `seconds`; how each cell's detector did.
async fn try_cells(
    args: &CellsArgs,
    recorded: &bench_cell::Recorded,
    n: usize,
) -> anyhow::Result<Tried> {
    let settings = CellSettings {
        cells: n,
        camera_rate_hz: CAMERA_RATE_HZ,
        shared_memory: !args.no_shared_memory,
    };
    eprintln!("starting {n} cells");
    let mut cells = Cells::start(recorded, &args.out.join(format!("{n}-cells")), settings).await?;
    let config = BusConfig {
        connect: vec![cells.zenoh.clone()],
        ..Default::default()
    };
    let bus = Bus::open(&config, &bench_cell::CELL.parse()?).await?;
    let duration = Duration::from_secs_f64(args.seconds);
    // Each cell's first job starts a stagger after the one before. The first jobs warm the
    // cells up (a host that starts every cell at once is busy for a second or two: the cameras'
    // first frames into fresh shared memory, the detectors' first frames, the first jobs), so
    // the measured window begins once every cell has ended one job, and the jobs go on until
    // it ends.
    let stagger = Duration::from_secs_f64(args.stagger_s);
    let (window_end, window) = tokio::sync::watch::channel(None::<Instant>);
    let (mut tracing, mut warm_ups) = (Vec::new(), Vec::new());
    for (i, name) in cells.names.iter().enumerate() {
        let (http, cell, window) = (cells.http.clone(), name.clone(), window.clone());
        let first_job = Instant::now() + stagger * i as u32;
        let (warmed, warm_up) = tokio::sync::oneshot::channel();
        warm_ups.push(warm_up);
        tracing.push(tokio::spawn(async move {
            tokio::time::sleep_until(first_job.into()).await;
            let more = move || window.borrow().is_none_or(|end| Instant::now() < end);
            bench_cell::trace_jobs(&http, &cell, Some(warmed), more).await
        }));
    }
    for (i, warm_up) in warm_ups.into_iter().enumerate() {
        if warm_up.await.is_err() {
            // The cell's jobs ended before its first did: that is an error, said by the task.
            let ended = (&mut tracing[i]).await?;
            ended?;
            anyhow::bail!("{}'s first job did not end", cells.names[i]);
        }
    }
    window_end.send_replace(Some(Instant::now() + duration));
    let groups = process_groups(&cells);
    let (started, cpu_before) = (Instant::now(), cpu_ms(&cells.processes, &groups)?);
    let mut running = Vec::new();
    for (name, jobs) in cells.names.iter().zip(tracing) {
        let (bus, cell) = (bus.clone(), name.parse::<edgetrace_bus::CellId>()?);
        let watch =
            tokio::spawn(
                async move { bench_cell::watch_observations(&bus, &cell, duration).await },
            );
        running.push((name.clone(), watch, jobs));
    }
    let mut runs = Vec::new();
    for (cell, watch, jobs) in running {
        let seen = watch.await??;
        let (jobs_succeeded, jobs) = jobs.await??;
        let ages: Vec<f64> = seen.iter().map(bench_cell::Seen::age_ms).collect();
        runs.push(CellRun {
            cell,
            observed: seen.len(),
            skipped: bench_cell::skipped_frames(&seen),
            missed: bench_cell::missed_observations(&seen),
            p99_age_ms: percentile(&ages, 99.0),
            max_age_ms: ages.iter().copied().fold(f64::NAN, f64::max),
            jobs,
            jobs_succeeded,
        });
    }
    cells.processes.check_alive()?;
    let cpu_after = cpu_ms(&cells.processes, &groups)?;
    let cpu_cores = cpu_cores(&groups, &cpu_before, &cpu_after, started.elapsed(), n);
    bus.close().await;
    drop(cells);
    Ok(Tried { runs, cpu_cores })
}

pub async fn run(args: CellsArgs) -> anyhow::Result<bool> {
    anyhow::ensure!(
        args.min >= 1 && args.min <= args.max,
        "--min must be at least 1 and at most --max"
    );
    anyhow::ensure!(
        args.stagger_s.is_finite() && (0.0..=60.0).contains(&args.stagger_s),
        "--stagger-s must be within 0..60 s, got {}",
        args.stagger_s
    );
    let recorded = bench_cell::record(&args.out, args.tool_speed).await?;
    let mut best = 0;
    let mut tried = Vec::new();
    for n in args.min..=args.max {
        let Tried { runs, cpu_cores } = try_cells(&args, &recorded, n).await?;
        let all = runs.iter().all(|r| r.keeps_up(args.max_age_ms));
        if !args.json {
            for r in &runs {
                println!(
                    "{n} cells  {:<8} observed {:>5}  skipped {:>4}  missed {:>3}  age p99 {:>7.1} ms  max {:>7.1} ms  jobs {}/{}  {}",
                    r.cell,
                    r.observed,
                    r.skipped,
                    r.missed,
                    r.p99_age_ms,
                    r.max_age_ms,
                    r.jobs_succeeded,
                    r.jobs,
                    if r.keeps_up(args.max_age_ms) {
                        "keeps up"
                    } else {
                        "behind"
                    }
                );
            }
            let shares: Vec<String> = cpu_cores
                .as_object()
                .into_iter()
                .flatten()
                .map(|(what, cores)| format!("{what} {:.3}", cores.as_f64().unwrap_or(f64::NAN)))
                .collect();
            println!(
                "{n} cells  CPU, cores (a service: per cell): {}",
                shares.join(", ")
            );
        }
        tried.push(json!({
            "cells": n,
            "all_keep_up": all,
            "cpu_cores": cpu_cores,
            "per_cell": runs.iter().map(|r| r.json(args.max_age_ms)).collect::<Vec<_>>(),
        }));
        if !all {
            break;
        }
        best = n;
    }
    if args.json {
        println!(
            "{}",
            json!({
                "cells": best,
                "goal": GOAL_CELLS,
                "bar_met": best >= GOAL_CELLS,
                "camera_rate_hz": CAMERA_RATE_HZ,
                "max_age_ms": args.max_age_ms,
                "seconds_per_try": args.seconds,
                "stagger_s": args.stagger_s,
                "shared_memory": !args.no_shared_memory,
                "tried": tried,
            })
        );
        return Ok(true);
    }
    println!(
        "{best} cells keep up on this host (goal {GOAL_CELLS}: {})",
        if best >= GOAL_CELLS { "met" } else { "not met" }
    );
    Ok(true)
}
