//! `edgetrace`: runs any edgetrace service by subcommand, and `edgetrace demo`, which starts a
//! simulated cell's four services and the gateway as separate processes, submits a trace job
//! over HTTP, shows its progress and prints (and draws) the result; and `edgetrace eval`, the
//! paper's experiments in simulation; and `edgetrace calibrate`, hand-eye calibration of a
//! running cell's camera over the bus; `edgetrace replay`, a job's recording run through the
//! detector again; `edgetrace detect`, the detector on a user's own files; `edgetrace
//! bench`, performance figures; and `edgetrace certs`, the bus's certificates and the router's
//! access control.

mod bench;
mod bench_cell;
mod bench_cells;
mod bench_latency;
mod bench_shm;
mod calibrate;
mod certs;
mod cpu_time;
mod demo;
mod detect;
mod evaluate;
mod plot;
mod processes;
mod replay;
mod stats;
mod summary;
mod venv;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "edgetrace",
    version,
    about = "Finds and traces workpiece edges with an eye-in-hand depth camera"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Camera service: publishes intrinsics and RGB-D frames stamped with the camera pose.
    Camera(ServiceArgs),
    /// Detector service: finds the edge in each frame, publishes EdgeObservation.
    Detector(ServiceArgs),
    /// Kinematics service: FK/IK, reach checks and the cell's trace loop.
    Kinematics(ServiceArgs),
    /// Arm driver service: executes trajectories within limits, publishes arm state.
    ArmDriver(ServiceArgs),
    /// HTTP gateway: REST jobs, SQLite job store.
    Gateway(ServiceArgs),
    /// Runs a simulated cell and the gateway, traces an edge end to end, prints the result.
    /// Its bus is plain TCP on 127.0.0.1 (no TLS: nothing is reachable from another host); the
    /// deployment's is mutual TLS with access control (`edgetrace certs`, deploy/README.md).
    Demo(demo::DemoArgs),
    /// Runs the paper's experiments in simulation and prints paper vs edgetrace, with plots.
    Eval(evaluate::EvalArgs),
    /// Hand-eye calibration of a simulated cell's camera from views of a checkerboard.
    Calibrate(calibrate::CalibrateArgs),
    /// Runs the detector on a job's recording (.mcap) and compares with what was recorded.
    Replay(replay::ReplayArgs),
    /// Runs the detector on your own files: colour + depth PNGs, a folder, a .bag or a .mcap.
    Detect(detect::DetectArgs),
    /// Performance figures, each measured in one run: the detector against a Python reference,
    /// the frame-to-command latency, frames through shared memory, cells per host.
    #[command(subcommand)]
    Bench(bench::Bench),
    /// Makes the bus's CA, a certificate per service and the router's mTLS + access-control config.
    Certs(certs::CertsArgs),
}

#[derive(clap::Args)]
struct ServiceArgs {
    /// The cell file (gateway: the gateway file).
    #[arg(long, short)]
    config: PathBuf,
    /// Once up, write where the service listens (its Zenoh locators and, for the gateway, its
    /// HTTP address) to this file as JSON: listeners on port 0 get their ports from the system.
    #[arg(long)]
    ready_file: Option<PathBuf>,
}

impl ServiceArgs {
    fn ready(&self) -> edgetrace_bus::ReadyFile {
        edgetrace_bus::ReadyFile(self.ready_file.clone())
    }
}

/// A service logs to stderr through a writer thread of its own, so that its loops never wait on
/// a log write (stderr is often a file, on a disk that may be busy writing back recordings).
/// Nothing is dropped (a full queue, 128 000 lines, waits); the guard writes out what is queued
/// when the service ends.
fn init_logging() -> tracing_appender::non_blocking::WorkerGuard {
    let (writer, guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
        .lossy(false)
        .thread_name("log-writer")
        .finish(std::io::stderr());
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .init();
    guard
}

#[tokio::main]
async fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // Names the service for `{service}` in `[bus.tls]` certificate paths.
    let service_name = match &cli.command {
        Command::Camera(_) => Some("camera"),
        Command::Detector(_) => Some("detector"),
        Command::Kinematics(_) => Some("kinematics"),
        Command::ArmDriver(_) => Some("arm-driver"),
        Command::Gateway(_) => Some("gateway"),
        Command::Calibrate(_) => Some("calibration"),
        _ => None,
    };
    if let Some(name) = service_name {
        edgetrace_bus::set_service_name(name);
    }
    let outcome = match cli.command {
        Command::Demo(args) => demo::run(args).await,
        Command::Eval(args) => evaluate::run(args),
        Command::Calibrate(args) => calibrate::run(args).await,
        Command::Replay(args) => replay::run(args),
        Command::Detect(args) => detect::run(args),
        Command::Bench(bench) => bench::run(bench).await,
        Command::Certs(args) => certs::run(args),
        service => {
            let _logs = init_logging();
            let ran = match service {
                Command::Camera(a) => edgetrace_camera::service::run(&a.config, &a.ready()).await,
                Command::Detector(a) => {
                    edgetrace_detector::service::run(&a.config, &a.ready()).await
                }
                Command::Kinematics(a) => {
                    edgetrace_kinematics::service::run(&a.config, &a.ready()).await
                }
                Command::ArmDriver(a) => {
                    edgetrace_arm_driver::service::run(&a.config, &a.ready()).await
                }
                Command::Gateway(a) => edgetrace_gateway::run(&a.config, &a.ready()).await,
                Command::Demo(_)
                | Command::Eval(_)
                | Command::Calibrate(_)
                | Command::Replay(_)
                | Command::Detect(_)
                | Command::Bench(_)
                | Command::Certs(_) => {
                    unreachable!("handled above")
                }
            };
            ran.map(|()| true)
        }
    };
    match outcome {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
