//! `edgetrace demo`: one simulated cell and the gateway as separate processes on loopback (Zenoh
//! peer mode, SQLite job store), a trace job over HTTP with its progress shown, a result table,
//! and a PNG of the traced edge against the ground truth. With `--driver cri` or `--driver ros2`
//! the arm-driver drives a stand-in robot process (a CRI robot controller, a ROS 2 arm) that the
//! demo starts, instead of simulating the arm itself.

use crate::processes::Processes;
use crate::{plot, summary};
use anyhow::{Context, bail};
use edgetrace_calibration::routine;
use serde_json::{Value, json};
use std::ffi::OsStr;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Print the result as one JSON object on stdout (progress goes to stderr).
    #[arg(long)]
    json: bool,
    /// Keep everything running after the job until interrupted.
    #[arg(long)]
    serve: bool,
    /// Scene to trace.
    #[arg(long, default_value = "aerostructure-600")]
    scene: String,
    /// Where configs, logs, the job store and the plot go.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Camera frame rate, Hz.
    #[arg(long, default_value_t = 15.0)]
    camera_rate_hz: f64,
    /// Simulate the D435's depth noise (off: a noise-free camera).
    #[arg(long)]
    depth_noise: bool,
    /// The trace mode: "acute" (sharp edges) or "obtuse" (where a flat face starts to curve).
    #[arg(long, default_value = "acute")]
    mode: String,
    /// The arm: "mover6" (built in) or "ur5e" (from deploy/robots/ur5e.urdf, written beside
    /// the cell file), each with its own base placement and observation pose.
    #[arg(long, default_value = "mover6")]
    robot: String,
    /// The arm driver: "sim" (the arm-driver simulates the arm), "cri" (it drives a stand-in
    /// igus Robot Control over CRI, tests/standins/cri_robot.py, started by the demo) or "ros2"
    /// (a stand-in ROS 2 arm on rmw_zenoh, tests/standins/ros2_arm.py, run with eclipse-zenoh
    /// and rosbags from the venv, which is set up the first time they are missing).
    #[arg(long, value_enum, default_value_t = Driver::Sim)]
    driver: Driver,
    /// A named scenario, which sets the scene, the depth noise and the cell (overriding
    /// --scene and --depth-noise): "spar-1500-mobile", a Mover6 on a simulated mobile base
    /// tracing a 1.5 m spar, past its reach from one place, with the D435's depth noise;
    /// "spar-3000-fleet", three Mover6 cells on mobile bases tracing a 3 m spar in one fleet job.
    #[arg(long)]
    scenario: Option<String>,
    /// The tool speed asked for along the edge, m/s ([trace] tool_speed_m_s); the arm goes
    /// slower where its joint limits require (the result's speed_bound says which, where).
    /// Default 0.1, or a scenario's own.
    #[arg(long)]
    tool_speed: Option<f64>,
    /// A realistic cell: the simulated world differs from what the cell believes by errors
    /// drawn from --seed ([sim.errors]: hand-eye, intrinsics, depth scale and field, joint
    /// zeros and link lengths, a camera lag of 30–90 ms, the arm's states stamped late). Before
    /// the trace the cell is calibrated as a user would (`edgetrace calibrate --write`, a
    /// checkerboard standing beside the robot): the hand-eye, the depth scale and the camera's
    /// time offset are measured and written into the cell file. The JSON gives the drawn
    /// errors and the calibration.
    #[arg(long)]
    realistic: bool,
    /// With --realistic: trace on the cell file's nominal beliefs, uncalibrated; the camera's
    /// believed lag ([camera] time_offset_s) is then the drawn mean lag, as if measured on the
    /// cell, unless --time-offset says otherwise.
    #[arg(long, requires = "realistic")]
    skip_calibration: bool,
    /// The D435's depth as its stereo matcher makes it ([camera] noise = "d435-stereo":
    /// correlated disparity noise, disparity levels, shadow bands, mixed pixels, an invalid
    /// left border, holes) instead of --depth-noise's Gaussian model. The acute detector does
    /// not yet find the aerostructure's edge in it: the job fails at the observation pose.
    #[arg(long)]
    stereo_depth: bool,
    /// The seed the realistic cell's errors are drawn from.
    #[arg(long, default_value_t = 1, requires = "realistic")]
    seed: u64,
    /// The sources of error a realistic cell has, e.g. "lag,stamping" (default: all of
    /// hand_eye, intrinsics, depth, kinematics, lag, stamping).
    #[arg(long, value_delimiter = ',', requires = "realistic")]
    error_sources: Vec<String>,
    /// The camera's believed latency from exposure to arrival, s ([camera] time_offset_s); with
    /// --realistic --skip-calibration, the drawn mean lag by default (0: the lag left
    /// uncorrected).
    #[arg(long)]
    time_offset: Option<f64>,
}

/// The tool speed the demo asks for along the edge, m/s: the Mover6 reaches about 80 % of it
/// on the aerostructure, where its joints allow about 95 mm/s.
const DEFAULT_TOOL_SPEED_M_S: f64 = 0.1;

/// What a named scenario sets.
struct Scenario {
    scene: &'static str,
    depth_noise: bool,
    /// The tool speed asked for unless --tool-speed says otherwise, m/s.
    tool_speed_m_s: f64,
    /// The cell's base placement in world and any further sections of its cell file.
    robot_placement: &'static str,
    extra_sections: &'static str,
    /// A fleet of cells instead of one: each cell's name and base position along world y, and
    /// the edge's approximate start and end for the job's region.
    fleet: Option<Fleet>,
}

struct Fleet {
    cells: &'static [(&'static str, f64)],
    start: [f64; 3],
    end: [f64; 3],
}

const SCENARIOS: &[&str] = &["spar-1500-mobile", "spar-3000-fleet"];

fn scenario(name: &str) -> anyhow::Result<Scenario> {
    match name {
        // The spar runs along y from +0.75 to -0.75 m; the base starts with its near end in
        // view and drives along it twice.
        "spar-1500-mobile" => Ok(Scenario {
            scene: "spar-1500",
            depth_noise: true,
            // The base's moves and the re-acquisition after each were tuned at this speed.
            tool_speed_m_s: 0.02,
            robot_placement: "t_world_base = { xyz = [0.0, 0.5, 0.0] }\n",
            // The tool axis follows the spar's normals (averaged and rate-limited, so the
            // Mover6's wrist keeps within its acceleration limits at the set speed).
            extra_sections: "tool_axis = \"normal\"\n\n[base]\nmax_speed_m_s = 0.10\nreacquire_at_xy = [0.50, 0.25]\n",
            fleet: None,
        }),
        // The 3 m spar runs along y from +1.5 to -1.5 m. Each cell sees the start of its part
        // from its observation pose; a base may drive on once, 0.8 m at most, which the split
        // counts as 0.8 m of travel.
        "spar-3000-fleet" => Ok(Scenario {
            scene: "spar-3000",
            depth_noise: true,
            // Three cells' simulated cameras share the host's two cores.
            tool_speed_m_s: 0.02,
            robot_placement: "",
            extra_sections: "\n[base]\nmax_speed_m_s = 0.10\nreacquire_at_xy = [0.50, 0.25]\nmax_move_m = 0.8\nmax_moves = 1\n",
            fleet: Some(Fleet {
                cells: &[("cell-1", 1.25), ("cell-2", 0.40), ("cell-3", -0.60)],
                start: [0.5, 1.5, 0.21],
                end: [0.5, -1.5, 0.21],
            }),
        }),
        other => bail!(
            "--scenario: unknown scenario {other:?}; valid: {}",
            SCENARIOS.join(", ")
        ),
    }
}

const CELL: &str = "cell-1";
/// A fleet's cameras run at most this fast, Hz: a cell's four services times three on two cores.
const FLEET_CAMERA_RATE_HZ: f64 = 8.0;
const SERVICES: &[&str] = &["arm-driver", "camera", "detector", "kinematics"];
const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);
const JOB_TIMEOUT: Duration = Duration::from_secs(600);

/// The demo's own ways of starting processes: a service, a stand-in robot.
impl Processes {
    /// Starts `service` with `config`, logging to `{name}.log`; `name` also names it in errors.
    fn spawn_service(&mut self, service: &str, name: &str, config: &Path) -> anyhow::Result<()> {
        let config = config.as_os_str();
        self.spawn(name, &[OsStr::new(service), OsStr::new("--config"), config])
    }
}

/// Calibrates the cell of `cell_file` as `edgetrace calibrate --write` does, with its arm-driver
/// and camera started for it (and stopped after); returns the calibration's summary and the
/// time offset it wrote.
async fn calibrate_cell(
    cell_file: &Path,
    logs: &Path,
    say: &dyn Fn(String),
) -> anyhow::Result<(Value, f64)> {
    let started = Instant::now();
    let mut processes = Processes::new(logs)?;
    for service in ["arm-driver", "camera"] {
        processes.spawn_service(service, &format!("calibrate-{service}"), cell_file)?;
    }
    say(
        "calibrating the cell: hand-eye, depth scale and time offset from views of the board \
         beside the robot"
            .into(),
    );
    let report = routine::calibrate(cell_file, routine::DEFAULT_VIEWS, &mut |progress| {
        if let routine::Progress::Swept { frames, found } = progress {
            say(format!(
                "  swept: the board found in {found} of {frames} frames"
            ));
        }
    })
    .await
    .context("calibrating the realistic cell")?;
    drop(processes);
    // The summary's truth is read from the cell file as it was calibrated, before the write.
    let summary = crate::calibrate::summary(cell_file, &report)?;
    for line in crate::calibrate::write(cell_file, &report)? {
        say(format!("  {line}"));
    }
    say(format!(
        "calibrated in {:.0} s: {summary}",
        started.elapsed().as_secs_f64()
    ));
    Ok((
        summary,
        report.calibrated_time_offset_s().unwrap_or(0.0).max(0.0),
    ))
}

/// The cell file of the demo's simulated Mover6 cell: the base placement line (empty: at the
/// world origin), further lines of the [camera] section, and what follows the [trace]
/// section's fixed lines (the tool speed, and any further sections, e.g. a scenario's mobile
/// base) are the caller's.
#[allow(clippy::too_many_arguments)]
fn cell_config(
    cell: &str,
    gateway_zenoh: &str,
    scene: &str,
    camera_rate_hz: f64,
    noise: &str,
    robot_placement: &str,
    camera_lines: &str,
    extra_sections: &str,
) -> String {
    format!(
        r#"# A simulated Mover6 with an eye-in-hand D435, looking along +x at the workpiece.
cell = "{cell}"

[bus]
connect = ["{gateway_zenoh}"]
listen = ["tcp/127.0.0.1:0"]

[robot]
model = "mover6"
{robot_placement}# The tool: 100 mm along the flange axis. The camera: 50 mm below the tool axis, looking along it.
t_flange_tool = {{ xyz = [0.0, 0.0, 0.10] }}
t_flange_camera = {{ xyz = [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}

[camera]
source = "sim"
scene = "{scene}"
rate_hz = {camera_rate_hz}
noise = "{noise}"
{camera_lines}
[trace]
standoff_m = 0.10
segment_length_m = 0.20
{extra_sections}"#
    )
}

/// The UR5e as the demo loads it: the URDF shipped in deploy/robots/.
const UR5E_URDF: &str = include_str!("../deploy/robots/ur5e.urdf");

/// Makes the demo's cell file one for the arm `robot` ("mover6": unchanged). The UR5e's DH base
/// frame has the arm stretched along its -x at zero angles, so the cell mounts it turned by π
/// about z, 0.35 m behind the Mover6's base: its zero pose points at the workpiece, which lies
/// about 0.85 m from its shoulder axis, well inside its 0.98 m reach. The observation tool pose
/// is the Mover6's in world (tool at (0.40, 0.15, 0.22) m looking along world +x), written in
/// the UR5e's base frame; the arm starts upright (shoulder -90°, elbow 90°, the wrist as at
/// the observation pose) rather than stretched out.
fn configure_robot(robot: &str, cell_file: &Path) -> anyhow::Result<()> {
    match robot {
        "mover6" => return Ok(()),
        "ur5e" => {}
        other => bail!("--robot: unknown arm {other:?}; valid: mover6, ur5e"),
    }
    let text = std::fs::read_to_string(cell_file)?;
    let mut cell: toml::Table = text.parse()?;
    let table = |cell: &mut toml::Table, name: &str| -> anyhow::Result<toml::Table> {
        match cell.remove(name) {
            Some(toml::Value::Table(t)) => Ok(t),
            None => Ok(toml::Table::new()),
            Some(_) => bail!("[{name}] of the demo cell is not a table"),
        }
    };
    let transform = |xyz: [f64; 3], rpy: [f64; 3]| -> toml::Value {
        let mut t = toml::Table::new();
        t.insert("xyz".into(), xyz.to_vec().into());
        t.insert("rpy".into(), rpy.to_vec().into());
        toml::Value::Table(t)
    };
    let pi = std::f64::consts::PI;
    let mut robot_section = table(&mut cell, "robot")?;
    if robot_section.contains_key("t_world_base") {
        bail!("--robot ur5e places its own base; it does not combine with a scenario that does");
    }
    robot_section.remove("model");
    robot_section.insert("urdf".into(), "ur5e.urdf".into());
    robot_section.insert(
        "t_world_base".into(),
        transform([-0.35, 0.0, 0.0], [0.0, 0.0, pi]),
    );
    let mut trace = table(&mut cell, "trace")?;
    trace.insert(
        "observation_tool_pose".into(),
        transform([-0.75, -0.15, 0.22], [0.0, pi / 2.0, pi]),
    );
    let mut arm = table(&mut cell, "arm")?;
    arm.insert(
        "initial_joints_deg".into(),
        vec![0.0, -90.0, 90.0, -30.0, 90.0, -90.0].into(),
    );
    cell.insert("robot".into(), robot_section.into());
    cell.insert("trace".into(), trace.into());
    cell.insert("arm".into(), arm.into());
    let urdf = cell_file.with_file_name("ur5e.urdf");
    std::fs::write(&urdf, UR5E_URDF).with_context(|| format!("writing {}", urdf.display()))?;
    std::fs::write(
        cell_file,
        format!(
            "# The demo cell with a simulated UR5e (deploy/robots/ur5e.urdf) instead of the Mover6.\n{}",
            toml::to_string(&cell)?
        ),
    )?;
    Ok(())
}

/// The demo gateway's file: HTTP and Zenoh on loopback, each on a port the system picks.
fn gateway_config(store: &Path) -> String {
    format!(
        r#"[http]
listen = "127.0.0.1:0"

[store]
path = "{}"

[bus]
listen = ["tcp/127.0.0.1:0"]
"#,
        store.display()
    )
}

/// What moves the demo cell's arm (`[arm] driver`).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Driver {
    Sim,
    Cri,
    Ros2,
}

impl Driver {
    fn name(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Cri => "cri",
            Self::Ros2 => "ros2",
        }
    }
}

/// The stand-ins, written into the demo's out dir and run from there.
const CRI_ROBOT_PY: &str = include_str!("../tests/standins/cri_robot.py");
const ROS2_ARM_PY: &str = include_str!("../tests/standins/ros2_arm.py");
/// The ROS 2 stand-in's joint names and controller, as the cell file gives them.
const ROS2_JOINTS: [&str; 6] = [
    "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6",
];
const ROS2_CONTROLLER: &str = "joint_trajectory_controller";

impl Processes {
    /// Starts a stand-in robot, `program` with `args`, logging to `{name}.log`, and
    /// returns the first line it prints: where it listens. The rest of its output goes to the
    /// log; its stdin stays open until the demo ends.
    fn spawn_standin(
        &mut self,
        name: &str,
        program: &Path,
        args: &[String],
    ) -> anyhow::Result<String> {
        use std::io::BufRead;
        let mut log = self.log_for(name)?;
        let mut child = Command::new(program)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(log.try_clone()?)
            .spawn()
            .with_context(|| format!("starting {name} ({})", program.display()))?;
        let stdout = child.stdout.take().expect("stdout is piped");
        self.adopt(name, child);
        let (tx, first) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = std::io::BufReader::new(stdout).lines();
            if let Some(Ok(line)) = lines.next() {
                let _ = tx.send(line);
            }
            for line in lines.map_while(Result::ok) {
                let _ = writeln!(log, "{line}");
            }
        });
        let deadline = Instant::now() + STARTUP_TIMEOUT;
        loop {
            match first.recv_timeout(Duration::from_millis(100)) {
                Ok(line) => return Ok(line),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    self.check_alive()?;
                    if Instant::now() > deadline {
                        bail!(
                            "{name} did not say where it listens within {} s; see {}",
                            STARTUP_TIMEOUT.as_secs(),
                            self.logs().display()
                        );
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    self.check_alive()?;
                    bail!("{name} closed its output without saying where it listens");
                }
            }
        }
    }
}

/// For `--driver cri` or `ros2`: writes the stand-in robot into `out`, starts it at the
/// Mover6's home and returns the cell file's `[arm]` section that points the arm-driver at it
/// (empty for `sim`), and what was started, for the progress.
fn start_standin(
    driver: Driver,
    processes: &mut Processes,
    out: &Path,
) -> anyhow::Result<(String, String)> {
    let home = edgetrace_robot::robot::RobotModel::mover6().home();
    let list = |values: Vec<f64>| {
        values
            .iter()
            .map(f64::to_string)
            .collect::<Vec<_>>()
            .join(",")
    };
    let (name, (file, source), program, initial) = match driver {
        Driver::Sim => return Ok((String::new(), "the simulated arm".into())),
        Driver::Cri => (
            "cri-robot",
            ("cri_robot.py", CRI_ROBOT_PY),
            PathBuf::from("python3"),
            list(home.iter().map(|q| q.to_degrees()).collect()),
        ),
        Driver::Ros2 => (
            "ros2-arm",
            ("ros2_arm.py", ROS2_ARM_PY),
            python_for_ros2()?,
            list(home),
        ),
    };
    let dir = out.join("standins");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let script = dir.join(file);
    std::fs::write(&script, source).with_context(|| format!("writing {}", script.display()))?;
    let args = vec![
        "-u".to_string(),
        script.display().to_string(),
        "--initial".to_string(),
        initial,
    ];
    let first = processes.spawn_standin(name, &program, &args)?;
    if driver == Driver::Cri {
        let port: u16 = first
            .strip_prefix("listening on ")
            .and_then(|p| p.trim().parse().ok())
            .with_context(|| format!("the CRI stand-in said {first:?}, not where it listens"))?;
        return Ok((
            format!(
                "\n[arm]\ndriver = \"cri\"\n\n[arm.cri]\nhost = \"127.0.0.1\"\nport = {port}\n"
            ),
            format!(
                "a stand-in igus Robot Control on CRI port {port} ({})",
                script.display()
            ),
        ));
    }
    let locator = first.trim();
    anyhow::ensure!(
        locator.starts_with("tcp/"),
        "the ROS 2 stand-in said {first:?}, not its Zenoh locator"
    );
    let joints: Vec<String> = ROS2_JOINTS.iter().map(|j| format!("{j:?}")).collect();
    Ok((
        format!(
            "\n[arm]\ndriver = \"ros2\"\n\n[arm.ros2]\ncontroller = \"{ROS2_CONTROLLER}\"\njoint_names = [{}]\ndomain_id = 0\ndistro = \"jazzy\"\nconnect = [\"{locator}\"]\n",
            joints.join(", ")
        ),
        format!("a stand-in ROS 2 arm at {locator} ({})", script.display()),
    ))
}

/// The venv's Python (see [`crate::venv`]) with what the ROS 2 stand-in imports: eclipse-zenoh
/// 1.10 and rosbags 0.11 (the same pins as scripts/install-python-tools.sh).
fn python_for_ros2() -> anyhow::Result<PathBuf> {
    crate::venv::python_with(&crate::venv::Requirement {
        purpose: "the ROS 2 stand-in",
        check: "import sys, zenoh, rosbags.typesys\nfrom importlib.metadata import version\nsys.exit(not (version('eclipse-zenoh').startswith('1.10.') and version('rosbags').startswith('0.11.')))",
        packages: &["eclipse-zenoh>=1.10,<1.11", "rosbags>=0.11,<0.12"],
    })
}

pub async fn run(args: DemoArgs) -> anyhow::Result<bool> {
    let started = Instant::now();
    let chosen = args.scenario.as_deref().map(scenario).transpose()?;
    let scene = chosen.as_ref().map_or(args.scene.as_str(), |s| s.scene);
    let depth_noise = chosen.as_ref().map_or(args.depth_noise, |s| s.depth_noise);
    edgetrace_sim::scene_by_name(scene).map_err(|e| anyhow::anyhow!("--scene: {e}"))?;
    let logs = args.out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let store = args.out.join("jobs.db");
    for stale in ["jobs.db", "jobs.db-wal", "jobs.db-shm"] {
        let _ = std::fs::remove_file(args.out.join(stale));
    }
    let gateway_file = args.out.join("gateway.toml");
    let noise = match (depth_noise, args.stereo_depth) {
        (_, true) => "d435-stereo",
        (true, false) => "d435",
        (false, false) => "none",
    };
    let fleet = chosen.as_ref().and_then(|s| s.fleet.as_ref());
    // Each cell's name and base placement line.
    let cells: Vec<(String, String)> = match fleet {
        Some(f) => f
            .cells
            .iter()
            .map(|(cell, y)| {
                (
                    cell.to_string(),
                    format!("t_world_base = {{ xyz = [0.0, {y}, 0.0] }}\n"),
                )
            })
            .collect(),
        None => vec![(
            CELL.to_string(),
            chosen
                .as_ref()
                .map_or("", |s| s.robot_placement)
                .to_string(),
        )],
    };
    if fleet.is_some() && args.robot != "mover6" {
        bail!("--robot: the fleet scenario's cells are Mover6s");
    }
    if args.driver != Driver::Sim && (fleet.is_some() || args.robot != "mover6") {
        bail!(
            "--driver {}: the stand-in robot is one Mover6; it does not combine with --robot {} or a fleet scenario",
            args.driver.name(),
            args.robot
        );
    }
    let camera_rate_hz = match fleet {
        Some(_) => args.camera_rate_hz.min(FLEET_CAMERA_RATE_HZ),
        None => args.camera_rate_hz,
    };
    let mut realism = Realism::from_args(&args)?;
    std::fs::write(&gateway_file, gateway_config(&store))?;
    let mut processes = Processes::new(&logs)?;
    let gateway = processes.spawn_gateway(&gateway_file, STARTUP_TIMEOUT)?;
    let gateway_zenoh = gateway
        .zenoh_endpoint()
        .expect("checked when read")
        .to_string();
    let http_addr = gateway.http.expect("checked when read");
    let say = |line: String| {
        let mut err = std::io::stderr();
        let _ = writeln!(err, "{line}");
    };
    let (arm_section, arm) = start_standin(args.driver, &mut processes, &args.out)?;
    if args.driver != Driver::Sim {
        say(format!("started {arm}"));
    }
    let tool_speed = args.tool_speed.unwrap_or_else(|| {
        chosen
            .as_ref()
            .map_or(DEFAULT_TOOL_SPEED_M_S, |s| s.tool_speed_m_s)
    });
    let mut cell_files = Vec::new();
    for (cell, placement) in &cells {
        let cell_file = args.out.join(format!("{cell}.toml"));
        let text = cell_config(
            cell,
            &gateway_zenoh,
            scene,
            camera_rate_hz,
            noise,
            placement,
            &realism.camera_lines(),
            &format!(
                "tool_speed_m_s = {}\n{}",
                tool_speed,
                chosen.as_ref().map_or("", |s| s.extra_sections)
            ),
        );
        std::fs::write(&cell_file, text + &arm_section + &realism.sim_section)?;
        configure_robot(&args.robot, &cell_file)?;
        cell_files.push(cell_file);
    }
    let sim_errors = realism.drawn(&cell_files[0])?;
    if let Some(drawn) = &sim_errors {
        say(format!(
            "realistic cell (seed {}): the camera lags {:.1} ms (± {:.1} ms); [camera] \
             time_offset_s = {} ({})",
            drawn.seed, drawn.lag_ms, drawn.lag_jitter_ms, realism.time_offset_s, realism.note
        ));
    }
    let calibration = if realism.calibrates {
        if chosen.is_some() || args.robot != "mover6" {
            bail!(
                "--realistic calibrates the demo's one Mover6 cell, with its board beside the \
                 robot; with --scenario or --robot {} add --skip-calibration",
                args.robot
            );
        }
        let (summary, offset) = calibrate_cell(&cell_files[0], &logs, &say).await?;
        realism.time_offset_s = offset;
        Some(summary)
    } else {
        None
    };

    for ((cell, _), cell_file) in cells.iter().zip(&cell_files) {
        for service in SERVICES {
            // One cell keeps the plain log names it always had.
            let name = if fleet.is_some() {
                format!("{cell}-{service}")
            } else {
                service.to_string()
            };
            processes.spawn_service(service, &name, cell_file)?;
        }
    }
    let names: Vec<&str> = cells.iter().map(|(c, _)| c.as_str()).collect();
    say(format!(
        "started gateway and {} ({} each) as separate processes; logs in {}",
        names.join(", "),
        SERVICES.join(", "),
        logs.display()
    ));

    let base = format!("http://{http_addr}");
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .build()?;
    for cell in &names {
        wait_for_cell(&http, &base, cell, &mut processes).await?;
        say(format!(
            "{cell} is ready ({:.1} s)",
            started.elapsed().as_secs_f64()
        ));
    }

    let request = match fleet {
        Some(f) => json!({
            "cells": names,
            "region": {"start": f.start, "end": f.end},
            "mode": args.mode,
        }),
        None => json!({ "cell": CELL, "mode": args.mode }),
    };
    let response = http
        .post(format!("{base}/v1/jobs"))
        .json(&request)
        .send()
        .await?;
    let status = response.status();
    let job: Value = response.json().await?;
    if !status.is_success() {
        bail!("the gateway refused the job ({status}): {job}");
    }
    let id = job["id"].as_str().context("job without an id")?.to_string();
    say(format!("job {id} submitted"));

    let job = follow_job(&http, &base, &id, &mut processes).await?;
    let png = args.out.join("trace.png");
    let drawn = plot::draw_trace(&job, &png);
    if let Err(e) = &drawn {
        say(format!("could not draw {}: {e:#}", png.display()));
    }
    let recording = download_recording(&http, &base, &id, &args.out).await;
    if let Err(e) = &recording {
        say(format!("no recording: {e:#}"));
    }
    let wall = started.elapsed().as_secs_f64();
    let succeeded = job["state"] == "succeeded";
    if args.json {
        let result = &job["result"];
        let out = json!({
            "job_id": id,
            "state": job["state"],
            "error": job["error"],
            "accuracy": result["accuracy"],
            "estimated_rms_mm": result["uncertainty"]["estimated_rms_mm"],
            "uncertainty": result["uncertainty"],
            "points": result["points"],
            "timing": {
                "time_to_first_motion_s": result["timing"]["time_to_first_motion_s"],
                "time_to_edge_motion_s": result["timing"]["time_to_edge_motion_s"],
                "total_time_s": result["timing"]["total_time_s"],
                "demo_wall_time_s": wall,
            },
            "rejected_commands": result["rejected_commands"],
            "limit_violations": result["limit_violations"],
            "tool_speed_mm_s": result["tool_speed_mm_s"],
            "bound_tool_speed_mm_s": result["speed_bound"]["tool_speed_mm_s"],
            "bound_trace_s": result["speed_bound"]["trace_s"],
            "bound_limits": result["speed_bound"]["limits"],
            "asked_trace_s": result["speed_bound"]["asked_trace_s"],
            "edge_s": result["speed_bound"]["edge_s"],
            "still_along_edge_s": result["still_along_edge_s"],
            "base_moves": result["base_moves"],
            "max_tool_tilt_deg": result["max_tool_tilt_deg"],
            "mean_tool_axis_off_normal_deg": result["mean_tool_axis_off_normal_deg"],
            "gaps": result["gaps"],
            "cells": result["cells"].as_array().map(|cells| {
                cells
                    .iter()
                    .map(|c| json!({
                        "cell": c["cell"],
                        "state": c["state"],
                        "error": c["error"],
                        "from_m": c["from_m"],
                        "to_m": c["to_m"],
                        "accuracy": c["accuracy"],
                    }))
                    .collect::<Vec<_>>()
            }),
            "scenario": args.scenario,
            "driver": args.driver.name(),
            "sim_errors": sim_errors,
            "time_offset_s": realism.time_offset_s,
            "time_offset_note": realism.note,
            "calibration": calibration,
            "plot": drawn.is_ok().then(|| png.display().to_string()),
            "recording": recording.as_ref().ok().map(|p| p.display().to_string()),
        });
        println!("{out}");
    } else {
        println!("{}", summary::table(&job, wall));
        if drawn.is_ok() {
            println!("plot: {}", png.display());
        }
        if let Ok(path) = &recording {
            println!("recording: {}", path.display());
        }
    }
    if args.serve {
        say(format!(
            "serving until interrupted (Ctrl-C):\n  gateway  {base}\n  zenoh    {gateway_zenoh}"
        ));
        tokio::signal::ctrl_c().await?;
    }
    drop(processes);
    Ok(succeeded)
}

/// What `--realistic` (or `--time-offset`) puts in the cell file: `[sim.errors]` and the
/// camera's believed lag, and whether the cell is calibrated before it traces.
struct Realism {
    /// `[sim.errors]` as the services will read it, and its text in the cell file.
    errors: Option<edgetrace_sim::errors::ErrorSettings>,
    sim_section: String,
    /// The cell is calibrated before the trace; its file then has a board in its simulated
    /// world.
    calibrates: bool,
    /// `[camera] time_offset_s` and where it came from.
    time_offset_s: f64,
    note: &'static str,
}

impl Realism {
    fn from_args(args: &DemoArgs) -> anyhow::Result<Self> {
        let mut body = format!("seed = {}\n", args.seed);
        if !args.error_sources.is_empty() {
            let sources: Vec<String> = args
                .error_sources
                .iter()
                .map(|s| format!("{s:?}"))
                .collect();
            body += &format!("sources = [{}]\n", sources.join(", "));
        }
        let errors: Option<edgetrace_sim::errors::ErrorSettings> = args
            .realistic
            .then(|| toml::from_str(&body))
            .transpose()
            .map_err(|e| anyhow::anyhow!("--error-sources: {}", e.message()))?;
        let sim_section = match &errors {
            Some(_) => format!("\n[sim.errors]\n{body}"),
            None => String::new(),
        };
        let calibrates = args.realistic && !args.skip_calibration;
        if calibrates && args.time_offset.is_some() {
            bail!(
                "--time-offset: a realistic cell measures its own time offset by calibrating; \
                 add --skip-calibration to give one"
            );
        }
        let (time_offset_s, note) = match (args.time_offset, &errors) {
            _ if calibrates => (0.0, "measured by edgetrace calibrate before the trace"),
            (Some(s), _) => (s, "given by --time-offset"),
            // The lag does not depend on the arm: any number of joints draws the same.
            (None, Some(e)) => (
                e.draw(0)?.lag_s,
                "the drawn truth's mean lag, standing in for one measured on the cell",
            ),
            (None, None) => (0.0, "the default: frames stamped at their arrival"),
        };
        Ok(Self {
            errors,
            sim_section,
            calibrates,
            time_offset_s,
            note,
        })
    }

    /// The lines the `[camera]` section gets: the believed lag, and for a cell to be
    /// calibrated its simulated world's true camera mount, the board, where `[calibration]`
    /// expects it by default (beside the robot), and the D435's colour noise.
    fn camera_lines(&self) -> String {
        let mut lines = String::new();
        if self.time_offset_s != 0.0 {
            lines += &format!("time_offset_s = {}\n", self.time_offset_s);
        }
        if self.calibrates {
            // The true mount is pinned to the nominal one (the hand-eye error is drawn about
            // it), so that the calibration rewriting [robot] t_flange_camera does not move it.
            lines += "\n[camera.sim]\ncolor_noise = \"d435\"\ntrue_t_flange_camera = { xyz = \
                      [0.05, 0.0, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }\nboard = { cols = \
                      9, rows = 6, square_m = 0.02, t_world_board = { xyz = [-0.08, 0.62, 0.30], \
                      rpy = [-1.5707963267948966, 0.0, 0.0] } }\n";
        }
        lines
    }

    /// The true world the services draw from `cell_file`, drawn here alike for the report.
    fn drawn(
        &self,
        cell_file: &Path,
    ) -> anyhow::Result<Option<edgetrace_sim::errors::ErrorSummary>> {
        let Some(settings) = &self.errors else {
            return Ok(None);
        };
        let common = edgetrace_cell::load_common(cell_file)?;
        let robot = edgetrace_robot::RobotModel::load(common.robot.source())?;
        Ok(Some(settings.draw(robot.dof())?.summary()))
    }
}

async fn wait_for_cell(
    http: &reqwest::Client,
    base: &str,
    cell: &str,
    processes: &mut Processes,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + STARTUP_TIMEOUT;
    loop {
        processes.check_alive()?;
        if let Ok(response) = http.get(format!("{base}/v1/cells")).send().await
            && let Ok(cells) = response.json::<Value>().await
            && cells["cells"]
                .as_array()
                .is_some_and(|c| c.iter().any(|c| c["id"] == cell && c["ready"] == true))
        {
            return Ok(());
        }
        if Instant::now() > deadline {
            bail!(
                "{cell} was not ready within {} s; see {}",
                STARTUP_TIMEOUT.as_secs(),
                processes.logs().display()
            );
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

async fn follow_job(
    http: &reqwest::Client,
    base: &str,
    id: &str,
    processes: &mut Processes,
) -> anyhow::Result<Value> {
    let deadline = Instant::now() + JOB_TIMEOUT;
    let mut last_line = String::new();
    loop {
        processes.check_alive()?;
        let job: Value = http
            .get(format!("{base}/v1/jobs/{id}"))
            .send()
            .await?
            .json()
            .await?;
        let line = summary::progress_line(&job);
        if line != last_line {
            eprintln!("{line}");
            last_line = line;
        }
        if matches!(
            job["state"].as_str(),
            Some("succeeded" | "failed" | "cancelled")
        ) {
            return Ok(job);
        }
        if Instant::now() > deadline {
            bail!("job {id} did not finish within {} s", JOB_TIMEOUT.as_secs());
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// Downloads the job's recording (`GET /v1/jobs/{id}/recording.mcap`) into `out` (a fleet job:
/// its first part's, the parts being the cell jobs that are recorded).
async fn download_recording(
    http: &reqwest::Client,
    base: &str,
    id: &str,
    out: &Path,
) -> anyhow::Result<PathBuf> {
    let job: Value = http
        .get(format!("{base}/v1/jobs/{id}"))
        .send()
        .await?
        .json()
        .await?;
    let recorded = match job["plan"]["parts"].as_array().and_then(|p| p.first()) {
        Some(part) => part["job"].as_str().unwrap_or(id).to_string(),
        None => id.to_string(),
    };
    let response = http
        .get(format!("{base}/v1/jobs/{recorded}/recording.mcap"))
        .timeout(Duration::from_secs(60))
        .send()
        .await?;
    let status = response.status();
    let bytes = response.bytes().await?;
    if !status.is_success() {
        bail!(
            "GET /v1/jobs/{recorded}/recording.mcap: {status}: {}",
            String::from_utf8_lossy(&bytes)
        );
    }
    let path = out.join("recording.mcap");
    std::fs::write(&path, &bytes).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}
