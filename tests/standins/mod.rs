//! Shared by tests/driver_cri.rs and tests/driver_ros2.rs: runs the stand-in robots of this
//! directory (cri_robot.py, ros2_arm.py, the ROS 2 viewer ros2_viewer.py) as processes, on this host or inside a robot's
//! computer of their own ([`RobotHost`], robot_host.rs), talks to their control channel (a
//! line on stdin, events on stdout), builds a simulated cell's file whose arm-driver drives
//! one, and runs `edgetrace demo --json`. Every wait has a deadline.

#![allow(dead_code)] // each test binary uses part of this

mod robot_host;

pub use robot_host::*;

use parking_lot::{Mutex, MutexGuard};
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// One test at a time: each runs a whole cell, and the machine has two cores.
pub fn serial() -> MutexGuard<'static, ()> {
    static SERIAL: Mutex<()> = Mutex::new(());
    SERIAL.lock()
}

pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/standins")
        .join(name)
}

/// The Mover6's home (mid-range of every joint), where the simulated arm starts, radians.
pub fn mover6_home() -> Vec<f64> {
    edgetrace_robot::robot::RobotModel::mover6().home()
}

/// A running stand-in; killed when dropped.
pub struct StandIn {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<String>,
    /// Its first stdout line: where it listens.
    pub first: String,
}

impl Drop for StandIn {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl StandIn {
    fn start(program: &Path, args: &[String], log: &Path) -> Self {
        let (_, stderr) = into_log(log);
        let mut child = Command::new(program)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut standin = Self {
            child,
            stdin,
            lines,
            first: String::new(),
        };
        standin.first = standin.expect("", Duration::from_secs(30));
        standin
    }

    /// The CRI stand-in at the Mover6's home.
    pub fn cri(dir: &Path) -> Self {
        let initial: Vec<String> = mover6_home()
            .iter()
            .map(|q| q.to_degrees().to_string())
            .collect();
        Self::start(
            Path::new("python3"),
            &[
                "-u".into(),
                script("cri_robot.py").display().to_string(),
                "--initial".into(),
                initial.join(","),
            ],
            &dir.join("cri-robot.log"),
        )
    }

    /// The CRI port it listens on.
    pub fn cri_port(&self) -> u16 {
        self.first
            .strip_prefix("listening on ")
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("unexpected first line {:?}", self.first))
    }

    /// The ROS 2 stand-in at the Mover6's home, listening (its locator is [`StandIn::first`]).
    pub fn ros2(dir: &Path) -> Self {
        let standin = Self::ros2_with(dir, None, &[]);
        assert!(standin.first.starts_with("tcp/"), "{:?}", standin.first);
        standin
    }

    /// The ROS 2 stand-in at the Mover6's home, its nodes as rmw_zenoh's are: a peer that
    /// connects to the router at `router` and listens on localhost, inside `host` if given.
    pub fn ros2_on_router(dir: &Path, router: &str, host: Option<&RobotHost>) -> Self {
        Self::ros2_with(dir, host, &["--connect".into(), router.into()])
    }

    /// The stand-in ROS 2 viewer (ros2_viewer.py), a client of the router at `router`.
    pub fn ros2_viewer(dir: &Path, router: &str) -> Self {
        let args = [
            "-u".into(),
            script("ros2_viewer.py").display().to_string(),
            "--connect".into(),
            router.into(),
        ];
        let viewer = Self::start(&python_for_ros2(), &args, &dir.join("ros2-viewer.log"));
        assert!(viewer.first.starts_with("connected "), "{:?}", viewer.first);
        viewer
    }

    /// The viewer's `report`: what it has seen so far.
    pub fn report(&mut self) -> Value {
        self.send("report");
        let line = self.expect("report ", Duration::from_secs(10));
        serde_json::from_str(&line["report ".len()..]).unwrap()
    }

    fn ros2_with(dir: &Path, host: Option<&RobotHost>, extra: &[String]) -> Self {
        let initial: Vec<String> = mover6_home().iter().map(f64::to_string).collect();
        let mut args = vec![
            "-u".into(),
            script("ros2_arm.py").display().to_string(),
            "--initial".into(),
            initial.join(","),
        ];
        args.extend_from_slice(extra);
        let python = python_for_ros2();
        let log = dir.join("ros2-arm.log");
        match host {
            None => Self::start(&python, &args, &log),
            Some(host) => {
                let mut inside = vec!["netns".into(), "exec".into(), host.name.clone()];
                inside.push(python.display().to_string());
                inside.extend(args);
                Self::start(Path::new("ip"), &inside, &log)
            }
        }
    }

    /// Sends one control line.
    pub fn send(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
        self.stdin.flush().unwrap();
    }

    /// The next stdout line starting with `prefix` (earlier ones are skipped).
    pub fn expect(&mut self, prefix: &str, within: Duration) -> String {
        let deadline = Instant::now() + within;
        loop {
            match self
                .lines
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            {
                Ok(line) if line.starts_with(prefix) => return line,
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => {
                    panic!("no stdout line starting {prefix:?} from the stand-in within {within:?}")
                }
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("the stand-in exited while we waited for {prefix:?}")
                }
            }
        }
    }

    /// Forgets the stdout lines received so far.
    pub fn drain(&mut self) {
        while self.lines.try_recv().is_ok() {}
    }

    /// A CRI control command, confirmed (`ok <line>`).
    pub fn control(&mut self, line: &str) {
        self.send(line);
        self.expect(&format!("ok {line}"), Duration::from_secs(5));
    }
}

/// A child's stdout and stderr, both into `log` (made afresh).
pub fn into_log(log: &Path) -> (Stdio, Stdio) {
    let file =
        std::fs::File::create(log).unwrap_or_else(|e| panic!("creating {}: {e}", log.display()));
    (Stdio::from(file.try_clone().unwrap()), Stdio::from(file))
}

/// The venv's python, after scripts/install-python-tools.sh made sure eclipse-zenoh and rosbags
/// are in it (as crates/ros2's tests do).
fn python_for_ros2() -> PathBuf {
    installed_by("install-python-tools.sh")
}

/// Runs `scripts/<script>`, which installs what is missing and prints a path as its last
/// stdout line; that path.
pub fn installed_by(script: &str) -> PathBuf {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scripts")
        .join(script);
    let out = Command::new("bash")
        .arg(&path)
        .stderr(Stdio::inherit())
        .output()
        .unwrap_or_else(|e| panic!("running scripts/{script}: {e}"));
    assert!(out.status.success(), "scripts/{script} failed");
    let stdout = String::from_utf8(out.stdout).unwrap();
    PathBuf::from(
        stdout
            .lines()
            .last()
            .unwrap_or_else(|| panic!("scripts/{script} printed no path"))
            .trim(),
    )
}

/// The `[arm]` section for the CRI stand-in on `port`.
pub fn cri_arm_section(port: u16) -> String {
    format!("[arm]\ndriver = \"cri\"\n[arm.cri]\nhost = \"127.0.0.1\"\nport = {port}\n")
}

/// The `[arm]` section for the ROS 2 stand-in reached at `locator` (its own listener or a
/// router), in the default mode.
pub fn ros2_arm_section(locator: &str) -> String {
    format!(
        "[arm]\ndriver = \"ros2\"\n[arm.ros2]\ncontroller = \"joint_trajectory_controller\"\njoint_names = [\"joint_1\", \"joint_2\", \"joint_3\", \"joint_4\", \"joint_5\", \"joint_6\"]\ndistro = \"jazzy\"\nconnect = [\"{locator}\"]\n"
    )
}

/// [`ros2_arm_section`] with `mode = "<mode>"`.
pub fn ros2_arm_section_in_mode(locator: &str, mode: &str) -> String {
    format!("{}mode = \"{mode}\"\n", ros2_arm_section(locator))
}

/// What the CRI stand-in reports of its joints in `frames` STATUS frames, read over a second
/// connection of our own (degrees, A1..A6).
pub fn cri_joints(port: u16, frames: usize) -> Vec<Vec<f64>> {
    let mut stream = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut text = String::new();
    let mut seen = Vec::new();
    let mut buffer = [0u8; 8192];
    while seen.len() < frames {
        let n = stream.read(&mut buffer).expect("STATUS from the stand-in");
        assert!(n > 0, "the stand-in closed our connection");
        text.push_str(&String::from_utf8_lossy(&buffer[..n]));
        while let Some(end) = text.find("CRIEND") {
            let frame: String = text.drain(..end + "CRIEND".len()).collect();
            let tokens: Vec<&str> = frame.split_whitespace().collect();
            if let Some(i) = tokens.iter().position(|t| *t == "POSJOINTCURRENT") {
                seen.push(
                    tokens[i + 1..i + 7]
                        .iter()
                        .map(|t| t.parse().unwrap())
                        .collect(),
                );
            }
        }
    }
    seen
}

/// `edgetrace demo --json` with `args`, its out dir a temporary one; the result object.
pub fn demo_json(args: &[&str]) -> Value {
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_edgetrace"))
        .arg("demo")
        .args(args)
        .args(["--json", "--out"])
        .arg(out.path())
        .output()
        .expect("running edgetrace demo");
    let stderr = String::from_utf8_lossy(&run.stderr);
    let stdout = String::from_utf8(run.stdout).unwrap();
    let result: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("demo {args:?} printed no result ({e}): {stdout}\n{stderr}"));
    assert!(
        run.status.success(),
        "demo {args:?} failed: {result}\n{stderr}"
    );
    result
}

/// The bars a demo with a stand-in arm must meet: succeeded, RMS <= 0.5 mm, coverage >= 0.99,
/// nothing refused; prints the figures.
pub fn assert_demo_bars(driver: &str, result: &Value) {
    assert_eq!(result["state"], "succeeded", "{result}");
    assert_eq!(result["driver"], driver, "{result}");
    let rms = result["accuracy"]["rms_mm"].as_f64().unwrap();
    let max = result["accuracy"]["max_mm"].as_f64().unwrap();
    let coverage = result["accuracy"]["coverage"].as_f64().unwrap();
    let speed = result["tool_speed_mm_s"].as_f64().unwrap();
    println!(
        "demo --driver {driver}: RMS {rms:.3} mm, max {max:.3} mm, coverage {coverage:.3}, tool speed {speed:.1} mm/s, trace {:.1} s",
        result["timing"]["total_time_s"].as_f64().unwrap()
    );
    assert!(rms <= 0.5, "rms {rms} mm");
    assert!(coverage >= 0.99, "coverage {coverage}");
    assert_eq!(result["rejected_commands"], 0, "{result}");
    assert!(speed >= 15.0, "tool speed {speed} mm/s (set 20)");
}

/// Sends SIGTERM to `child` and waits (10 s at most) for it to exit; its exit code.
pub fn terminate(child: &mut Child) -> Option<i32> {
    let sent = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status.code();
        }
        assert!(
            Instant::now() < deadline,
            "still running 10 s after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
