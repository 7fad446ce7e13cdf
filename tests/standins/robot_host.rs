//! A robot's computer for the ROS 2 topology tests: a Linux network namespace of its own, joined
//! to the test's by a veth pair (the robot at `address`, this side at `host_address`, a /30 of
//! 10.213.0.0/16 picked from the process id), with the real Zenoh router (`zenohd` 1.10.2,
//! scripts/install-zenohd.sh) configured as rmw_zenohd's default config has it. The robot's
//! nodes there listen on its localhost, which nothing outside the namespace reaches, as on a
//! real robot's computer. Needs root (CAP_NET_ADMIN) for `ip netns`; removed on drop. And that
//! router on this host ([`start_router_here`]), for a ROS 2 side without a namespace.

use super::{StandIn, into_log};
use crate::common::wait_for;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// The port rmw_zenohd listens on by default.
pub const RMW_ZENOHD_PORT: u16 = 7447;

/// The settings of rmw_zenoh's default router config (DEFAULT_RMW_ZENOH_ROUTER_CONFIG.json5)
/// that decide who reaches whom: a router on every interface at 7447, no multicast, gossip
/// to routers and peers, and no brokering between peers.
pub fn rmw_zenohd_default_config(connect: &[String]) -> String {
    let connect: Vec<String> = connect.iter().map(|e| format!("{e:?}")).collect();
    format!(
        r#"{{
  mode: "router",
  connect: {{ endpoints: [{}] }},
  listen: {{ endpoints: ["tcp/[::]:{RMW_ZENOHD_PORT}"] }},
  scouting: {{
    multicast: {{ enabled: false }},
    gossip: {{
      enabled: true,
      multihop: false,
      target: {{ router: ["router", "peer"], peer: ["router"] }},
      autoconnect: {{ router: [], peer: ["router", "peer"] }},
    }},
  }},
  timestamping: {{ enabled: {{ router: true, peer: true, client: true }}, drop_future_timestamp: false }},
  routing: {{ router: {{ peers_failover_brokering: false }} }},
}}
"#,
        connect.join(", ")
    )
}

/// The router binary, installed if missing.
pub fn zenohd() -> PathBuf {
    super::installed_by("install-zenohd.sh")
}

/// Starts `command` (zenohd, or `ip netns exec … zenohd`) with the router config `text`
/// written to `config`, logging at info level to `log`.
pub fn spawn_zenohd(mut command: Command, text: &str, config: &Path, log: &Path) -> Child {
    std::fs::write(config, text).unwrap();
    let (stdout, stderr) = into_log(log);
    command
        .arg("-c")
        .arg(config)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(stderr)
        .spawn()
        .expect("starting zenohd")
}

/// A network namespace standing for the robot's computer.
pub struct RobotHost {
    /// The namespace's name (`ip netns exec <name>`).
    pub name: String,
    /// The robot's address, as other hosts reach it.
    pub address: String,
    /// This side's address on the link to the robot.
    pub host_address: String,
    veth: String,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .expect("running ip (iproute2)");
    assert!(
        out.status.success(),
        "ip {}: {} (the ROS 2 topology tests make network namespaces: they need root)",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

impl RobotHost {
    pub fn new() -> Self {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let block = (pid * 8 + n) % 16384;
        let (third, fourth) = (block / 64, (block % 64) * 4);
        let host = Self {
            name: format!("et-robot-{pid}-{n}"),
            address: format!("10.213.{third}.{}", fourth + 2),
            host_address: format!("10.213.{third}.{}", fourth + 1),
            veth: format!("etr{pid}n{n}"),
        };
        let peer = format!("{}p", host.veth);
        ip(&["netns", "add", &host.name]);
        ip(&[
            "link", "add", &host.veth, "type", "veth", "peer", "name", &peer,
        ]);
        ip(&["link", "set", &peer, "netns", &host.name]);
        ip(&[
            "addr",
            "add",
            &format!("{}/30", host.host_address),
            "dev",
            &host.veth,
        ]);
        ip(&["link", "set", &host.veth, "up"]);
        let inside = |args: &[&str]| {
            let mut all = vec!["netns", "exec", &host.name, "ip"];
            all.extend_from_slice(args);
            ip(&all);
        };
        inside(&["addr", "add", &format!("{}/30", host.address), "dev", &peer]);
        inside(&["link", "set", &peer, "up"]);
        inside(&["link", "set", "lo", "up"]);
        host
    }

    /// `program` run inside the robot's namespace.
    pub fn command(&self, program: &Path) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", &self.name]).arg(program);
        command
    }

    /// Starts the robot's router (rmw_zenohd's default config, logging to `log`) and waits
    /// until it accepts connections at `address`:7447.
    pub fn start_router(&self, dir: &Path, log: &Path) -> Child {
        let config = dir.join(format!("{}-zenohd.json5", self.name));
        let child = spawn_zenohd(
            self.command(&zenohd()),
            &rmw_zenohd_default_config(&[]),
            &config,
            log,
        );
        wait_for_listener(&format!("{}:{RMW_ZENOHD_PORT}", self.address), log);
        child
    }

    /// The robot's router as another host reaches it.
    pub fn router_endpoint(&self) -> String {
        format!("tcp/{}:{RMW_ZENOHD_PORT}", self.address)
    }
}

impl Drop for RobotHost {
    fn drop(&mut self) {
        // Deleting the namespace deletes its end of the pair, and with it ours.
        let _ = Command::new("ip")
            .args(["netns", "del", &self.name])
            .status();
        let _ = Command::new("ip")
            .args(["link", "del", &self.veth])
            .output();
    }
}

/// A robot's computer with its router up and the stand-in ROS 2 arm on it; the router, the
/// arm, then the namespace go on drop.
pub struct RobotComputer {
    pub arm: StandIn,
    router: Child,
    pub host: RobotHost,
}

impl Drop for RobotComputer {
    fn drop(&mut self) {
        let _ = self.router.kill();
        let _ = self.router.wait();
    }
}

impl RobotComputer {
    /// The router as rmw_zenohd's default has it, and the stand-in's nodes connected to it on
    /// the robot's localhost (logs in `dir`).
    pub fn start(dir: &Path) -> Self {
        let host = RobotHost::new();
        let router = host.start_router(dir, &dir.join("robot-zenohd.log"));
        let local = format!("tcp/127.0.0.1:{RMW_ZENOHD_PORT}");
        let arm = StandIn::ros2_on_router(dir, &local, Some(&host));
        Self { arm, router, host }
    }
}

/// Waits (30 s at most) until a TCP connection to `address` succeeds; a failure shows `log`.
pub fn wait_for_listener(address: &str, log: &Path) {
    let target: std::net::SocketAddr = address.parse().unwrap();
    super::runtime().block_on(wait_for(
        &format!("a listener at {address}"),
        Duration::from_secs(30),
        Duration::from_millis(50),
        async || match std::net::TcpStream::connect_timeout(&target, Duration::from_millis(200)) {
            Ok(_) => ControlFlow::Break(()),
            Err(e) => ControlFlow::Continue(format!(
                "{e}; its log: {}",
                std::fs::read_to_string(log).unwrap_or_default()
            )),
        },
    ));
}

/// A real router on this host with rmw_zenohd's default config, but on a port the system
/// picks (tcp/127.0.0.1:0), connecting to `connect`; the process and the endpoint its log says
/// it listens on (within 30 s).
pub fn start_router_here(
    dir: &Path,
    name: &str,
    connect: &[String],
) -> (crate::common::Children, String) {
    let text = rmw_zenohd_default_config(connect)
        .replace(&format!("tcp/[::]:{RMW_ZENOHD_PORT}"), "tcp/127.0.0.1:0");
    let log = dir.join(format!("{name}.log"));
    let command = Command::new(zenohd());
    let mut child = spawn_zenohd(command, &text, &dir.join(format!("{name}.json5")), &log);
    let endpoint = super::runtime().block_on(wait_for(
        "zenohd saying where it listens",
        Duration::from_secs(30),
        Duration::from_millis(50),
        async || {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if let Some(status) = child.try_wait().unwrap() {
                panic!("zenohd exited ({status}): {text}");
            }
            match listening_endpoint(&text) {
                Some(endpoint) => ControlFlow::Break(endpoint),
                None => ControlFlow::Continue(text),
            }
        },
    ));
    (crate::common::Children(vec![child]), endpoint)
}

/// The endpoint of zenohd's "Zenoh can be reached at: tcp/127.0.0.1:<port>" line in `log`.
pub fn listening_endpoint(log: &str) -> Option<String> {
    const REACHED: &str = "can be reached at: tcp/127.0.0.1:";
    log.match_indices(REACHED).find_map(|(at, prefix)| {
        let digits: String = log[at + prefix.len()..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        let port: u16 = digits.parse().ok()?;
        Some(format!("tcp/127.0.0.1:{port}"))
    })
}
