//! End-to-end tests of the CRI client against the stand-in robot controller
//! (`tests/standins/cri_robot.py`, run with python3). Every wait is a condition with a deadline.

use edgetrace_cri::control::JOINTS;
use edgetrace_cri::protocol::{self, Command, Counter, FrameSplitter, Message};
use edgetrace_cri::{CriClient, CriConfig, CriError, Link, RobotStatus};
use std::process::Stdio;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader, Lines};
use tokio::net::TcpStream;
use tokio::process::{Child, ChildStdin, ChildStdout, Command as Process};
use tokio::sync::watch;
use tokio::time::timeout;

const SCRIPT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/standins/cri_robot.py"
);

/// A running stand-in; killed when dropped.
struct StandIn {
    _child: Child,
    stdin: ChildStdin,
    stdout: Lines<BufReader<ChildStdout>>,
    port: u16,
}

impl StandIn {
    async fn start(args: &[&str]) -> Self {
        let mut child = Process::new("python3")
            .arg("-u")
            .arg(SCRIPT)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .expect("python3 runs the stand-in");
        let stdin = child.stdin.take().unwrap();
        let mut stdout = BufReader::new(child.stdout.take().unwrap()).lines();
        let first = timeout(Duration::from_secs(10), stdout.next_line())
            .await
            .expect("the stand-in says where it listens within 10 s")
            .unwrap()
            .expect("a first line");
        let port = first
            .strip_prefix("listening on ")
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("unexpected first line {first:?}"));
        Self {
            _child: child,
            stdin,
            stdout,
            port,
        }
    }

    /// Sends a control line and waits for the stand-in to confirm it.
    async fn control(&mut self, line: &str) {
        self.stdin
            .write_all(format!("{line}\n").as_bytes())
            .await
            .unwrap();
        let want = format!("ok {line}");
        timeout(Duration::from_secs(5), async {
            while let Some(l) = self.stdout.next_line().await.unwrap() {
                if l == want {
                    return;
                }
            }
            panic!("the stand-in ended");
        })
        .await
        .unwrap_or_else(|_| panic!("no `{want}` within 5 s"));
    }

    async fn client(&self, config: CriConfig) -> CriClient {
        CriClient::connect("127.0.0.1", self.port, config)
            .await
            .expect("connects to the stand-in")
    }
}

/// Waits for a status that satisfies `pred`.
async fn wait_status(
    rx: &mut watch::Receiver<Option<RobotStatus>>,
    within: Duration,
    what: &str,
    pred: impl Fn(&RobotStatus) -> bool,
) -> RobotStatus {
    let status = timeout(within, rx.wait_for(|s| s.as_ref().is_some_and(&pred)))
        .await
        .unwrap_or_else(|_| panic!("{what}: not within {within:?}"))
        .expect("status channel open");
    status.clone().unwrap()
}

/// From `start`, a smooth (1 − cos) move by `amplitude_deg` over `duration` s, every 0.1 s.
fn smooth_move(
    start: &[f64; JOINTS],
    amplitude_deg: [f64; JOINTS],
    duration: f64,
) -> Vec<(f64, Vec<f64>)> {
    let steps = (duration / 0.1).round() as usize;
    (0..=steps)
        .map(|i| {
            let t = duration * i as f64 / steps as f64;
            let s = (1.0 - (std::f64::consts::PI * t / duration).cos()) / 2.0;
            let q = (0..JOINTS)
                .map(|j| start[j] + amplitude_deg[j].to_radians() * s)
                .collect();
            (t, q)
        })
        .collect()
}

fn max_abs_deg(a: &[f64; JOINTS], b: &[f64]) -> f64 {
    (0..JOINTS)
        .map(|j| (a[j] - b[j]).abs().to_degrees())
        .fold(0.0, f64::max)
}

/// Peak speeds (1 − cos over 3 s peaks at amplitude · π / 6 per s): 10–47 °/s, within limits.
const AMPLITUDE_DEG: [f64; JOINTS] = [20.0, -15.0, 25.0, -30.0, 35.0, 90.0];

async fn ready_client(standin: &StandIn) -> CriClient {
    let client = standin.client(CriConfig::default()).await;
    client.init().await.expect("init");
    client
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connects_resets_and_enables() {
    let standin = StandIn::start(&[]).await;
    let config = CriConfig {
        request_active_control: true,
        ..Default::default()
    };
    let client = standin.client(config).await;
    let mut status = client.status();
    // Before Reset and Enable the robot reports its motors off and will not move.
    let before = wait_status(&mut status, Duration::from_secs(5), "first status", |_| {
        true
    })
    .await;
    assert!(before.fault().is_some(), "{before:?}");
    assert!(!before.main_relay);
    assert!(matches!(
        client.follow(&[(0.0, vec![0.0; JOINTS])]).await,
        Err(CriError::RobotError(_))
    ));
    let ready = client.init().await.expect("init");
    assert!(ready.fault().is_none());
    assert!(!ready.estop_active && ready.main_relay);
    assert_eq!(ready.mode, protocol::Mode::Joint);
    assert_eq!(ready.override_percent, 100.0);
    // A trajectory that does not start at the arm, or is too fast, is refused before moving.
    let far = vec![0.1; JOINTS];
    assert!(matches!(
        client.follow(&[(0.0, far)]).await,
        Err(CriError::StartTooFar { joint: 1, .. })
    ));
    let fast = vec![
        (0.0, vec![0.0; JOINTS]),
        (0.1, vec![0.1, 0.0, 0.0, 0.0, 0.0, 0.0]),
    ];
    assert!(matches!(
        client.follow(&fast).await,
        Err(CriError::Trajectory(_))
    ));
    // A command the robot refuses fails with its reason.
    let outside = Command::move_joint(&[200.0, 0.0, 0.0, 0.0, 0.0, 0.0], 10.0).unwrap();
    match client.command(outside).await {
        Err(CriError::CommandRefused { command, reason }) => {
            assert!(command.starts_with("CMD Move Joint 200.000"));
            assert!(reason.contains("A1"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    println!("ready: {ready:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn follows_a_three_second_six_joint_trajectory() {
    let standin = StandIn::start(&[]).await;
    let client = ready_client(&standin).await;
    let start = client.status().borrow().clone().unwrap().joints;
    let trajectory = smooth_move(&start, AMPLITUDE_DEG, 3.0);
    let target = trajectory.last().unwrap().1.clone();
    let report = client.follow(&trajectory).await.expect("follows");
    let end = client.status().borrow().clone().unwrap();
    let off = max_abs_deg(&end.joints, &target);
    println!(
        "max tracking error {:.3}° (joint {}), final error {:.4}°, {:.2} s, {} jogs; at the end {off:.4}° off",
        report.max_tracking_error_rad.to_degrees(),
        report.max_tracking_error_joint,
        report.final_error_rad.to_degrees(),
        report.duration.as_secs_f64(),
        report.jogs_sent,
    );
    assert!(off < 0.5, "ended {off}° from the target");
    assert!(report.duration >= Duration::from_secs(3));
    // It holds still there: two statuses later it is still within 0.5°.
    let mut status = client.status();
    let frames = end.frames;
    let later = wait_status(&mut status, Duration::from_secs(2), "two statuses", |s| {
        s.frames >= frames + 2
    })
    .await;
    assert!(max_abs_deg(&later.joints, &target) < 0.5);
    assert!(max_abs_deg(&later.joints, &end.joints) < 0.1, "drifted");
}

/// The first status whose positions equal the next one's, after `since`.
async fn wait_still(
    rx: &mut watch::Receiver<Option<RobotStatus>>,
    since: Instant,
    within: Duration,
) -> RobotStatus {
    timeout(within, async {
        let mut previous: Option<RobotStatus> = None;
        loop {
            rx.changed().await.expect("status channel open");
            let current = rx.borrow_and_update().clone().unwrap();
            if current.received_at < since {
                continue;
            }
            if let Some(p) = previous.take()
                && max_abs_deg(&p.joints, &current.joints) < 1e-3
            {
                return p;
            }
            previous = Some(current);
        }
    })
    .await
    .expect("the arm stands still")
}

async fn moving(client: &CriClient) -> RobotStatus {
    let start = client.status().borrow().clone().unwrap().joints;
    let mut status = client.status();
    wait_status(&mut status, Duration::from_secs(3), "moving", |s| {
        max_abs_deg(&s.joints, &start) > 5.0
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_stills_the_joints_within_100_ms() {
    // STATUS at 50 Hz here, to time the stop to 20 ms.
    let standin = StandIn::start(&["--status-hz", "50"]).await;
    let client = Arc::new(ready_client(&standin).await);
    let start = client.status().borrow().clone().unwrap().joints;
    let trajectory = smooth_move(&start, AMPLITUDE_DEG, 3.0);
    let follower = {
        let client = client.clone();
        tokio::spawn(async move { client.follow(&trajectory).await })
    };
    moving(&client).await;
    let mut status = client.status();
    let stop_at = Instant::now();
    client.stop().await.expect("stop");
    let result = timeout(Duration::from_secs(2), follower)
        .await
        .expect("follow ends")
        .unwrap();
    assert!(matches!(result, Err(CriError::Stopped)), "{result:?}");
    let still = wait_still(&mut status, stop_at, Duration::from_secs(2)).await;
    let stilled = still.received_at.duration_since(stop_at);
    println!("stilled {:.0} ms after stop()", stilled.as_secs_f64() * 1e3);
    assert!(stilled <= Duration::from_millis(100), "{stilled:?}");
    // And it stays there: the keep-alive holds it still.
    let frames = still.frames;
    let later = wait_status(&mut status, Duration::from_secs(2), "ten statuses", |s| {
        s.frames >= frames + 10
    })
    .await;
    assert!(max_abs_deg(&later.joints, &still.joints) < 1e-3);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn emergency_stop_ends_a_motion_and_reaches_the_status() {
    let mut standin = StandIn::start(&[]).await;
    let client = Arc::new(ready_client(&standin).await);
    let start = client.status().borrow().clone().unwrap().joints;
    let trajectory = smooth_move(&start, AMPLITUDE_DEG, 3.0);
    let follower = {
        let client = client.clone();
        tokio::spawn(async move { client.follow(&trajectory).await })
    };
    moving(&client).await;
    let pressed = Instant::now();
    standin.control("estop").await;
    let result = timeout(Duration::from_secs(2), follower)
        .await
        .expect("follow ends")
        .unwrap();
    println!(
        "e-stop ended the motion {:.0} ms after it was pressed: {}",
        pressed.elapsed().as_secs_f64() * 1e3,
        result.as_ref().unwrap_err()
    );
    assert!(matches!(result, Err(CriError::EmergencyStop)), "{result:?}");
    let mut status = client.status();
    let s = wait_status(
        &mut status,
        Duration::from_secs(1),
        "e-stop in status",
        |s| s.estop_active,
    )
    .await;
    assert!(matches!(s.fault(), Some(CriError::EmergencyStop)));
    // While it is pressed the robot refuses the Reset.
    match client.init().await {
        Err(CriError::CommandRefused { command, reason }) => {
            assert_eq!(command, "CMD Reset");
            assert!(reason.contains("emergency"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // Released, Reset and Enable bring it back.
    standin.control("clear").await;
    let ready = client.init().await.expect("init after the e-stop");
    assert!(ready.fault().is_none());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_error_ends_a_motion_and_reaches_the_status() {
    let mut standin = StandIn::start(&[]).await;
    let client = Arc::new(ready_client(&standin).await);
    let start = client.status().borrow().clone().unwrap().joints;
    let trajectory = smooth_move(&start, AMPLITUDE_DEG, 3.0);
    let follower = {
        let client = client.clone();
        tokio::spawn(async move { client.follow(&trajectory).await })
    };
    moving(&client).await;
    standin.control("error drive overheated").await;
    let result = timeout(Duration::from_secs(2), follower)
        .await
        .expect("follow ends")
        .unwrap();
    println!("{}", result.as_ref().unwrap_err());
    match &result {
        Err(CriError::RobotError(message)) => assert!(message.contains("drive_overheated")),
        other => panic!("{other:?}"),
    }
    let mut status = client.status();
    let s = wait_status(
        &mut status,
        Duration::from_secs(1),
        "error in status",
        |s| s.error.summary == "drive_overheated",
    )
    .await;
    assert!(s.error.is_error() && !s.estop_active);
    let ready = client.init().await.expect("Reset clears the error");
    assert!(ready.fault().is_none());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dropped_connection_ends_a_motion_with_the_reason_and_reconnects() {
    let mut standin = StandIn::start(&[]).await;
    let client = Arc::new(ready_client(&standin).await);
    let start = client.status().borrow().clone().unwrap().joints;
    let trajectory = smooth_move(&start, AMPLITUDE_DEG, 3.0);
    let follower = {
        let client = client.clone();
        tokio::spawn(async move { client.follow(&trajectory).await })
    };
    moving(&client).await;
    let dropped = Instant::now();
    standin.control("drop").await;
    let result = timeout(Duration::from_secs(2), follower)
        .await
        .expect("follow ends")
        .unwrap();
    println!(
        "{} ({:.0} ms after the drop)",
        result.as_ref().unwrap_err(),
        dropped.elapsed().as_secs_f64() * 1e3
    );
    match &result {
        Err(CriError::ConnectionLost(reason)) => {
            assert!(
                reason.contains("closed") || reason.contains("reset"),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(&*client.link().borrow(), Link::Lost(_)));
    assert!(matches!(
        client.command(Command::Reset).await,
        Err(CriError::ConnectionLost(_))
    ));
    let last = client.status().borrow().clone().unwrap().joints;
    drop(client);

    // A new connection to the same controller finds the arm where it was left and moves it.
    let again = standin.client(CriConfig::default()).await;
    let ready = again.init().await.expect("init after reconnecting");
    assert!(
        max_abs_deg(&ready.joints, &last) < 3.0,
        "the arm moved while disconnected"
    );
    let back = smooth_move(&ready.joints, [-5.0, 5.0, -5.0, 5.0, -5.0, -10.0], 1.0);
    let target = back.last().unwrap().1.clone();
    let report = again
        .follow(&back)
        .await
        .expect("follows after reconnecting");
    println!(
        "after reconnecting: max tracking error {:.3}°",
        report.max_tracking_error_rad.to_degrees()
    );
    let end = again.status().borrow().clone().unwrap();
    assert!(max_abs_deg(&end.joints, &target) < 0.5);
}

/// The stand-in's own watchdog: one ALIVEJOG and then silence moves the arm for about 0.2 s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn standin_watchdog_stops_a_jog_that_is_not_renewed() {
    let standin = StandIn::start(&[]).await;
    let mut stream = TcpStream::connect(("127.0.0.1", standin.port))
        .await
        .unwrap();
    let mut counter = Counter::default();
    let mut send = |body: String| protocol::frame(counter.next_value(), &body);
    let setup = [send(Command::Reset.body()), send(Command::Enable.body())].concat();
    stream.write_all(setup.as_bytes()).await.unwrap();
    let mut splitter = FrameSplitter::default();
    let mut buffer = [0u8; 4096];
    let mut acks = 0;
    let mut positions: Vec<(Instant, f64)> = Vec::new();
    let mut jogged_at = None;
    let result = timeout(Duration::from_secs(5), async {
        loop {
            let n = stream.read(&mut buffer).await.unwrap();
            assert!(n > 0, "closed");
            splitter.push(&buffer[..n]);
            while let Some(text) = splitter.next_frame() {
                match protocol::parse_frame(&text).unwrap().message {
                    Message::CmdAck { .. } => {
                        acks += 1;
                        if acks == 2 {
                            let jog = send(protocol::alive_jog(&[50.0]));
                            stream.write_all(jog.as_bytes()).await.unwrap();
                            jogged_at = Some(Instant::now());
                        }
                    }
                    Message::Status(s) if jogged_at.is_some() => {
                        let a1 = s.joints_current_deg.unwrap()[0];
                        positions.push((Instant::now(), a1));
                        let n = positions.len();
                        if n >= 3 && a1 > 0.0 && positions[n - 2].1 == a1 {
                            return;
                        }
                    }
                    _ => {}
                }
            }
        }
    })
    .await;
    assert!(result.is_ok(), "the jog did not stop: {positions:?}");
    let jogged_at = jogged_at.unwrap();
    let travelled = positions.last().unwrap().1;
    let stopped = positions
        .iter()
        .find(|(_, p)| *p == travelled)
        .unwrap()
        .0
        .duration_since(jogged_at);
    println!(
        "one 50 % jog of A1 moved it {travelled:.2}° and stopped after {:.0} ms",
        stopped.as_secs_f64() * 1e3
    );
    // 15 °/s for the 0.2 s watchdog: about 3°, ending 0.2–0.3 s after the jog.
    assert!((2.0..4.0).contains(&travelled), "{travelled}");
    assert!(stopped < Duration::from_millis(400), "{stopped:?}");
}

/// `track`: the reference is replaced while the arm moves (a splice on the same clock), and the
/// arm follows the new one from where it is to its end, without stopping at the join.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn track_follows_a_reference_replaced_mid_motion() {
    use edgetrace_cri::Reference;
    use edgetrace_cri::control::Trajectory;
    let standin = StandIn::start(&["--status-hz", "50"]).await;
    let client = Arc::new(ready_client(&standin).await);
    let start = client.status().borrow().clone().unwrap().joints;
    let speeds = CriConfig::default().max_speed_rad_s();
    // Joint 1 at 10 °/s for 2 s; at 1 s it is told to go on at that speed for another 1.5 s.
    let ramp = |from: f64, to: f64| -> Vec<(f64, Vec<f64>)> {
        let steps = ((to - from) / 0.1).round() as usize;
        (0..=steps)
            .map(|i| {
                let t = from + (to - from) * i as f64 / steps as f64;
                let mut q = start.to_vec();
                q[0] += (10.0 * t).to_radians();
                (t, q)
            })
            .collect()
    };
    let origin = Instant::now();
    let first = Trajectory::new(&ramp(0.0, 2.0), &speeds).unwrap();
    let (tx, rx) = watch::channel(Reference {
        origin,
        trajectory: first,
    });
    let follower = {
        let client = client.clone();
        tokio::spawn(async move { client.track(rx).await })
    };
    let mut status = client.status();
    wait_status(&mut status, Duration::from_secs(3), "a second in", |s| {
        s.received_at.duration_since(origin) > Duration::from_secs(1)
    })
    .await;
    let spliced = Trajectory::new(&ramp(0.0, 3.5), &speeds).unwrap();
    let end = *spliced.end();
    tx.send_replace(Reference {
        origin,
        trajectory: spliced,
    });
    // Between 1.8 and 2.4 s, where the first reference would have stopped, it keeps moving.
    let at = |s: f64| origin + Duration::from_secs_f64(s);
    let early = wait_status(&mut status, Duration::from_secs(3), "1.8 s in", |s| {
        s.received_at > at(1.8)
    })
    .await;
    let late = wait_status(&mut status, Duration::from_secs(3), "2.4 s in", |s| {
        s.received_at > at(2.4)
    })
    .await;
    let speed = (late.joints[0] - early.joints[0]).to_degrees()
        / late
            .received_at
            .duration_since(early.received_at)
            .as_secs_f64();
    let report = timeout(Duration::from_secs(6), follower)
        .await
        .expect("track ends")
        .unwrap()
        .expect("tracks the replaced reference");
    let last = client.status().borrow().clone().unwrap();
    println!(
        "across the join joint 1 moved at {speed:.2} °/s (reference 10); ended {:.4}° from the new end after {:.2} s, max tracking error {:.3}°",
        max_abs_deg(&last.joints, &end),
        report.duration.as_secs_f64(),
        report.max_tracking_error_rad.to_degrees()
    );
    assert!((speed - 10.0).abs() < 1.0, "{speed} °/s across the join");
    assert!(max_abs_deg(&last.joints, &end) < 0.2);
    assert!(report.duration >= Duration::from_millis(3400));
}
