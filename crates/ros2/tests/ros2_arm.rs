//! End-to-end tests of the ROS 2 arm client against tests/standins/ros2_arm.py, a stand-in arm
//! (joint_trajectory_controller + joint_state_broadcaster on rmw_zenoh's wire) written in
//! Python with eclipse-zenoh and rosbags, plus CDR checks against rosbags' own serialiser.
//! Every wait is a condition with a deadline.

use edgetrace_ros2::cdr::{
    Duration as RosDuration, Header, JointState, JointTrajectory, JointTrajectoryPoint, Time,
};
use edgetrace_ros2::{ArmConfig, ArmError, ArmState, Distro, Ros2Arm};
use std::path::PathBuf;
use std::process::Stdio;
use std::sync::OnceLock;
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::process::{Child, ChildStdin, Command};
use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, timeout};

const JOINTS: [&str; 6] = [
    "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6",
];
const HALF_DEGREE: f64 = 0.5 * std::f64::consts::PI / 180.0;

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The venv's python, after scripts/install-python-tools.sh made sure eclipse-zenoh and
/// rosbags are in it.
fn python() -> &'static str {
    static PYTHON: OnceLock<String> = OnceLock::new();
    PYTHON.get_or_init(|| {
        let out = std::process::Command::new("bash")
            .arg(workspace().join("scripts/install-python-tools.sh"))
            .stderr(Stdio::inherit())
            .output()
            .expect("run scripts/install-python-tools.sh");
        assert!(out.status.success(), "install-python-tools.sh failed");
        let python = String::from_utf8(out.stdout).unwrap();
        let python = python.lines().last().unwrap().trim().to_string();
        let expected = format!(
            "{}/.cache/edgetrace/venv/bin/python3",
            std::env::var("HOME").unwrap()
        );
        if std::env::var_os("EDGETRACE_VENV").is_none() {
            assert_eq!(python, expected);
        }
        python
    })
}

struct StandIn {
    _child: Child,
    stdin: ChildStdin,
    lines: mpsc::UnboundedReceiver<String>,
    /// The first stdout line: the locator it listens on or connects to.
    locator: String,
}

impl StandIn {
    async fn spawn(args: &[&str]) -> Self {
        let mut child = Command::new(python())
            .arg(workspace().join("tests/standins/ros2_arm.py"))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true)
            .spawn()
            .expect("spawn the stand-in arm");
        let stdin = child.stdin.take().unwrap();
        let mut reader = BufReader::new(child.stdout.take().unwrap()).lines();
        let (tx, lines) = mpsc::unbounded_channel();
        tokio::spawn(async move {
            while let Ok(Some(line)) = reader.next_line().await {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut s = Self {
            _child: child,
            stdin,
            lines,
            locator: String::new(),
        };
        s.locator = s.expect("tcp/", Duration::from_secs(20)).await;
        s
    }

    /// The next stdout line starting with `prefix` (earlier lines are skipped).
    async fn expect(&mut self, prefix: &str, within: Duration) -> String {
        let end = Instant::now() + within;
        loop {
            match timeout(
                end.saturating_duration_since(Instant::now()),
                self.lines.recv(),
            )
            .await
            {
                Ok(Some(line)) if line.starts_with(prefix) => return line,
                Ok(Some(_)) => {}
                Ok(None) => panic!("the stand-in exited while we waited for {prefix:?}"),
                Err(_) => panic!("no {prefix:?} line from the stand-in within {within:?}"),
            }
        }
    }

    async fn command(&mut self, command: &str) {
        self.stdin
            .write_all(format!("{command}\n").as_bytes())
            .await
            .unwrap();
        self.stdin.flush().await.unwrap();
    }
}

/// A peer session on loopback: listening on a free port, connecting to `connect` if given.
async fn session(connect: Option<&str>) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).unwrap();
    set("mode", "\"peer\"".into());
    set("listen/endpoints", "[\"tcp/127.0.0.1:0\"]".into());
    set("scouting/multicast/enabled", "false".into());
    set("scouting/gossip/enabled", "true".into());
    set("transport/shared_memory/enabled", "false".into());
    if let Some(endpoint) = connect {
        set("connect/endpoints", format!("[\"{endpoint}\"]"));
    }
    zenoh::open(c).await.unwrap()
}

async fn wait_flag(rx: &mut watch::Receiver<bool>, value: bool, within: Duration, what: &str) {
    timeout(within, rx.wait_for(|v| *v == value))
        .await
        .unwrap_or_else(|_| panic!("{what} not {value} within {within:?}"))
        .unwrap();
}

fn max_error_deg(state: &ArmState, goal: &[f64]) -> f64 {
    state
        .positions
        .iter()
        .zip(goal)
        .map(|(p, g)| (p - g).abs().to_degrees())
        .fold(0.0, f64::max)
}

/// A stand-in listening, and our client connected to it, with a first joint state in.
async fn arm_on_listening_standin(extra: &[&str], config: ArmConfig) -> (StandIn, Ros2Arm) {
    let standin = StandIn::spawn(extra).await;
    let session = session(Some(&standin.locator)).await;
    let arm = Ros2Arm::open(&session, config).await.unwrap();
    wait_flag(
        &mut arm.controller_present(),
        true,
        Duration::from_secs(10),
        "the controller's subscription",
    )
    .await;
    arm.next_state(Duration::from_secs(10))
        .await
        .expect("a first joint state");
    (standin, arm)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trajectory_is_executed_and_joint_states_arrive_within_half_a_degree() {
    let config = ArmConfig::new("joint_trajectory_controller", &JOINTS);
    let (mut standin, arm) = arm_on_listening_standin(&[], config).await;

    let goal = [0.4, -0.3, 0.6, 0.2, -0.5, 0.7];
    let sent = Instant::now();
    arm.move_to(&goal, Duration::from_millis(1500))
        .await
        .unwrap();
    // The stand-in decoded it with rosbags, and our attachment with zenoh-ext: sequence 1.
    let line = standin.expect("trajectory", Duration::from_secs(5)).await;
    assert_eq!(line, "trajectory 1 1");
    let reached = arm
        .wait_at(&goal, HALF_DEGREE, Duration::from_secs(6))
        .await
        .unwrap();
    let took = sent.elapsed();
    let err = max_error_deg(&reached, &goal);
    println!(
        "goal reached within 0.5 deg after {:.3} s (trajectory 1.5 s), max error {err:.3} deg, seq {:?}",
        took.as_secs_f64(),
        reached.sequence_number
    );
    // It was interpolated over time_from_start, not jumped to.
    assert!(took >= Duration::from_millis(1200), "{took:?}");
    assert!(reached.sequence_number.is_some_and(|s| s > 1));

    // A multi-point trajectory without velocities (linear segments) back through a waypoint.
    let via = [0.2, 0.0, 0.3, 0.0, -0.2, 0.3];
    let home = [0.0; 6];
    let point = |p: &[f64], ms: u64| JointTrajectoryPoint {
        positions: p.to_vec(),
        time_from_start: Duration::from_millis(ms).into(),
        ..Default::default()
    };
    arm.send(vec![point(&via, 500), point(&home, 1000)])
        .await
        .unwrap();
    assert_eq!(
        standin.expect("trajectory", Duration::from_secs(5)).await,
        "trajectory 2 2"
    );
    arm.wait_at(&via, 2.0_f64.to_radians(), Duration::from_secs(3))
        .await
        .unwrap();
    let home_state = arm
        .wait_at(&home, HALF_DEGREE, Duration::from_secs(4))
        .await
        .unwrap();
    println!(
        "2-point trajectory back home: max error {:.3} deg",
        max_error_deg(&home_state, &home)
    );

    // The client refuses what a controller would reject, before sending.
    let e = arm.send(vec![point(&[0.0; 5], 100)]).await.unwrap_err();
    assert!(matches!(e, ArmError::InvalidTrajectory(_)), "{e}");
    let e = arm
        .send(vec![point(&home, 500), point(&via, 500)])
        .await
        .unwrap_err();
    assert!(e.to_string().contains("does not increase"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ros2_graph_sees_our_node_publisher_and_subscription() {
    let mut config = ArmConfig::new("joint_trajectory_controller", &JOINTS);
    config.namespace = "/cell_1".into();
    let (mut standin, arm) = arm_on_listening_standin(&[], config).await;
    let tokens: Vec<&str> = arm.liveliness_tokens().collect();
    assert_eq!(tokens.len(), 3);
    assert!(
        tokens[0].contains("/NN/%/%cell_1/edgetrace_arm"),
        "{}",
        tokens[0]
    );
    assert!(
        tokens[1].ends_with(
            "/MP/%/%cell_1/edgetrace_arm/%joint_trajectory_controller%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e/::,10:,:,:,,"
        ),
        "{}",
        tokens[1]
    );
    assert!(tokens[2].contains("/MS/%/%cell_1/edgetrace_arm/%joint_states/"));

    standin.command("graph").await;
    let line = standin.expect("graph ", Duration::from_secs(10)).await;
    let graph: serde_json::Value = serde_json::from_str(&line["graph ".len()..]).unwrap();
    println!("the stand-in's view of the graph: {graph}");
    let nodes: Vec<&str> = graph["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert!(nodes.contains(&"/cell_1/edgetrace_arm"), "{nodes:?}");
    assert_eq!(
        graph["publishers"]["/joint_trajectory_controller/joint_trajectory"][0],
        "trajectory_msgs::msg::dds_::JointTrajectory_"
    );
    assert_eq!(
        graph["subscriptions"]["/joint_states"][0],
        "sensor_msgs::msg::dds_::JointState_"
    );

    // Closing the client takes it off the graph.
    arm.close().await;
    let end = Instant::now() + Duration::from_secs(5);
    loop {
        standin.command("graph").await;
        let line = standin.expect("graph ", Duration::from_secs(10)).await;
        if !line.contains("edgetrace_arm") {
            break;
        }
        assert!(
            Instant::now() < end,
            "our node is still on the graph: {line}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_holds_the_arm_where_it_was() {
    let config = ArmConfig::new("joint_trajectory_controller", &JOINTS);
    let (mut standin, arm) = arm_on_listening_standin(&[], config).await;
    let goal = [1.0, -0.8, 0.9, 0.6, -0.7, 1.2];
    arm.move_to(&goal, Duration::from_secs(3)).await.unwrap();
    standin.expect("trajectory 1", Duration::from_secs(5)).await;
    // Stop once joint_1 is a third of the way.
    arm.wait_until(Duration::from_secs(5), |s| s.positions[0] > goal[0] / 3.0)
        .await
        .unwrap();
    let hold = arm.stop().await.unwrap();
    assert_eq!(
        standin.expect("trajectory", Duration::from_secs(5)).await,
        "trajectory 1 2"
    );
    // The next 150 joint states (1.5 s at 100 Hz, past the moment the 3 s move would have
    // ended): near the hold throughout, settled on it at the end.
    let mut worst = 0.0_f64;
    let mut last = None;
    for i in 0..150 {
        let s = arm.next_state(Duration::from_secs(1)).await.unwrap();
        let err = max_error_deg(&s, &hold);
        worst = worst.max(err);
        if i >= 100 {
            assert!(err < 0.05, "state {i} is {err:.3} deg from the hold");
        }
        last = Some(s);
    }
    let last = last.unwrap();
    println!(
        "stopped at joint_1 = {:.1} deg of {:.1}; largest excursion from the hold {worst:.3} deg, final {:.4} deg",
        hold[0].to_degrees(),
        goal[0].to_degrees(),
        max_error_deg(&last, &hold)
    );
    // The ramp onto the hold overshoots by about 0.5 deg here; loaded machines add latency.
    assert!(worst < 3.0, "{worst}");
    assert!(
        last.positions[0] < goal[0] * 0.6,
        "it went on towards the goal"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_dropping_off_is_noticed_and_its_return_resumes_states() {
    // Here the stand-in connects to us.
    let session = session(None).await;
    let locator = session
        .info()
        .locators()
        .await
        .first()
        .map(ToString::to_string)
        .unwrap();
    let mut config = ArmConfig::new("joint_trajectory_controller", &JOINTS);
    config.state_timeout = Duration::from_millis(300);
    let arm = Ros2Arm::open(&session, config).await.unwrap();
    let mut standin = StandIn::spawn(&["--connect", &locator]).await;
    let mut present = arm.controller_present();
    wait_flag(&mut present, true, Duration::from_secs(10), "controller").await;
    arm.next_state(Duration::from_secs(10)).await.unwrap();
    arm.latest().unwrap();

    standin.command("drop").await;
    standin.expect("dropped", Duration::from_secs(10)).await;
    let dropped = Instant::now();
    // States still in flight may arrive; then none within the timeout.
    let err = loop {
        match arm.next_state(Duration::from_millis(300)).await {
            Ok(_) => assert!(
                dropped.elapsed() < Duration::from_secs(2),
                "joint states go on after the arm dropped off"
            ),
            Err(e) => break e,
        }
    };
    let noticed = dropped.elapsed();
    match &err {
        ArmError::NoJointStates { topic, .. } => assert_eq!(topic, "/joint_states"),
        other => panic!("expected NoJointStates, got {other}"),
    }
    assert!(err.to_string().contains("/joint_states"), "{err}");
    assert!(matches!(arm.latest(), Err(ArmError::NoJointStates { .. })));
    assert!(matches!(
        arm.stop().await,
        Err(ArmError::NoJointStates { .. })
    ));
    wait_flag(&mut present, false, Duration::from_secs(5), "controller").await;
    println!(
        "drop-off noticed {:.3} s after the stand-in closed: {err}",
        noticed.as_secs_f64()
    );

    standin.command("back").await;
    standin.expect("back", Duration::from_secs(10)).await;
    let back = Instant::now();
    arm.next_state(Duration::from_secs(10)).await.unwrap();
    wait_flag(&mut present, true, Duration::from_secs(10), "controller").await;
    println!(
        "joint states again {:.3} s after the stand-in came back",
        back.elapsed().as_secs_f64()
    );
    // And it obeys again.
    arm.move_to(&[0.1; 6], Duration::from_millis(300))
        .await
        .unwrap();
    arm.wait_at(&[0.1; 6], HALF_DEGREE, Duration::from_secs(5))
        .await
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn humble_keys_interoperate_and_a_distro_mismatch_hears_nothing() {
    let mut config = ArmConfig::new("joint_trajectory_controller", &JOINTS);
    config.distro = Distro::Humble;
    let (standin, arm) = arm_on_listening_standin(&["--distro", "humble"], config).await;
    assert!(arm.trajectory_key().ends_with("/TypeHashNotSupported"));
    // A Jazzy client on the same Humble arm: other keys, so no joint states reach it.
    let session = session(Some(&standin.locator)).await;
    let mut jazzy = ArmConfig::new("joint_trajectory_controller", &JOINTS);
    jazzy.node_name = "edgetrace_jazzy".into();
    let mismatched = Ros2Arm::open(&session, jazzy).await.unwrap();
    let e = mismatched
        .next_state(Duration::from_millis(800))
        .await
        .unwrap_err();
    assert!(matches!(e, ArmError::NoJointStates { .. }), "{e}");
    // The humble client still hears the arm.
    arm.next_state(Duration::from_secs(2)).await.unwrap();
}

/// Asks rosbags (ROS 2 Jazzy definitions) to decode our bytes and to encode given values.
const ROSBAGS_HELPER: &str = r#"
import json, sys
import numpy as np
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS2_JAZZY)
T = ts.types
def plain(v):
    if hasattr(v, '__msgtype__'):
        return {k: plain(getattr(v, k)) for k in v.__dataclass_fields__ if k != '__msgtype__'}
    if isinstance(v, np.ndarray):
        return [float(x) for x in v]
    if isinstance(v, list):
        return [plain(x) for x in v]
    return v
def header(h):
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](**h['stamp']), frame_id=h['frame_id'])
def arr(v):
    return np.array(v, dtype=np.float64)
def build(typ, v):
    if typ == 'sensor_msgs/msg/JointState':
        return T[typ](header=header(v['header']), name=v['name'], position=arr(v['position']),
                      velocity=arr(v['velocity']), effort=arr(v['effort']))
    P = T['trajectory_msgs/msg/JointTrajectoryPoint']
    D = T['builtin_interfaces/msg/Duration']
    points = [P(positions=arr(p['positions']), velocities=arr(p['velocities']),
                accelerations=arr(p['accelerations']), effort=arr(p['effort']),
                time_from_start=D(**p['time_from_start'])) for p in v['points']]
    return T[typ](header=header(v['header']), joint_names=v['joint_names'], points=points)
for line in sys.stdin:
    verb, typ, arg = line.split(' ', 2)
    if verb == 'decode':
        msg = ts.deserialize_cdr(bytes.fromhex(arg.strip()), typ)
        again = bytes(ts.serialize_cdr(msg, typ)).hex()
        print(json.dumps({'value': plain(msg), 'bytes': again}), flush=True)
    else:
        print(bytes(ts.serialize_cdr(build(typ, json.loads(arg)), typ)).hex(), flush=True)
"#;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn header_json(h: &Header) -> serde_json::Value {
    serde_json::json!({"stamp": {"sec": h.stamp.sec, "nanosec": h.stamp.nanosec}, "frame_id": h.frame_id})
}

fn state_json(m: &JointState) -> serde_json::Value {
    serde_json::json!({"header": header_json(&m.header), "name": m.name, "position": m.position,
        "velocity": m.velocity, "effort": m.effort})
}

fn trajectory_json(m: &JointTrajectory) -> serde_json::Value {
    let points: Vec<_> = m
        .points
        .iter()
        .map(|p| {
            serde_json::json!({"positions": p.positions, "velocities": p.velocities,
                "accelerations": p.accelerations, "effort": p.effort,
                "time_from_start": {"sec": p.time_from_start.sec, "nanosec": p.time_from_start.nanosec}})
        })
        .collect();
    serde_json::json!({"header": header_json(&m.header), "joint_names": m.joint_names, "points": points})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cdr_round_trips_with_rosbags_both_ways() {
    let states = [
        JointState::default(),
        JointState {
            header: Header {
                stamp: Time {
                    sec: -5,
                    nanosec: 999_999_999,
                },
                frame_id: "bâse_link".into(),
            },
            name: vec!["a".into(), "".into(), "joint_three".into()],
            position: vec![1.5, -0.0, 1e-300],
            velocity: vec![],
            effort: vec![3.25, -7.0, 0.1],
        },
        JointState {
            header: Header {
                stamp: Time { sec: 7, nanosec: 1 },
                frame_id: "abc".into(),
            },
            name: vec!["j".into()],
            position: vec![],
            velocity: vec![2.0],
            effort: vec![],
        },
    ];
    let point = |n: usize, t: (i32, u32), full: bool| JointTrajectoryPoint {
        positions: (0..n).map(|i| i as f64 * 0.1 - 0.2).collect(),
        velocities: if full { vec![0.5; n] } else { vec![] },
        accelerations: if full { vec![-1.0; n] } else { vec![] },
        effort: if n % 2 == 1 { vec![9.0] } else { vec![] },
        time_from_start: RosDuration {
            sec: t.0,
            nanosec: t.1,
        },
    };
    let trajectories = [
        JointTrajectory::default(),
        JointTrajectory {
            header: Header {
                stamp: Time {
                    sec: 1_700_000_000,
                    nanosec: 5,
                },
                frame_id: "w".into(),
            },
            joint_names: JOINTS.iter().map(|s| s.to_string()).collect(),
            points: vec![
                point(6, (0, 250_000_000), false),
                point(6, (1, 0), true),
                point(6, (2, 500), false),
            ],
        },
        JointTrajectory {
            header: Header::default(),
            joint_names: vec!["x".into()],
            points: vec![point(1, (3, 7), true), point(0, (4, 0), false)],
        },
    ];

    let mut helper = Command::new(python())
        .args(["-c", ROSBAGS_HELPER])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut stdin = helper.stdin.take().unwrap();
    let mut out = BufReader::new(helper.stdout.take().unwrap()).lines();
    let mut ask = async |line: String| -> String {
        stdin.write_all(line.as_bytes()).await.unwrap();
        stdin.write_all(b"\n").await.unwrap();
        stdin.flush().await.unwrap();
        timeout(Duration::from_secs(30), out.next_line())
            .await
            .expect("rosbags helper answers")
            .unwrap()
            .expect("rosbags helper is alive")
    };

    let mut checked = 0;
    for m in &states {
        let ours = m.to_cdr();
        // Ours → rosbags: the same values, and rosbags writes back the very same bytes.
        let reply: serde_json::Value = serde_json::from_str(
            &ask(format!("decode sensor_msgs/msg/JointState {}", hex(&ours))).await,
        )
        .unwrap();
        assert_eq!(reply["value"], state_json(m));
        assert_eq!(reply["bytes"], hex(&ours));
        // rosbags → ours.
        let theirs = ask(format!(
            "encode sensor_msgs/msg/JointState {}",
            state_json(m)
        ))
        .await;
        assert_eq!(JointState::from_cdr(&unhex(&theirs)).unwrap(), *m);
        checked += 1;
    }
    for m in &trajectories {
        let ours = m.to_cdr();
        let reply: serde_json::Value = serde_json::from_str(
            &ask(format!(
                "decode trajectory_msgs/msg/JointTrajectory {}",
                hex(&ours)
            ))
            .await,
        )
        .unwrap();
        assert_eq!(reply["value"], trajectory_json(m));
        assert_eq!(reply["bytes"], hex(&ours));
        let theirs = ask(format!(
            "encode trajectory_msgs/msg/JointTrajectory {}",
            trajectory_json(m)
        ))
        .await;
        assert_eq!(JointTrajectory::from_cdr(&unhex(&theirs)).unwrap(), *m);
        checked += 1;
    }
    println!("{checked} messages: byte-identical with rosbags both ways");
}
