//! The `[arm]` section of the cell file, with `[arm.cri]` and `[arm.ros2]` for the real arms,
//! and its checks: [`ArmConfig::backend`] turns it into the settings of the plant it names, or
//! fails naming the field. Unknown fields are refused when the file is read.

use edgetrace_robot::robot::RobotModel;
use edgetrace_ros2::session::SessionSettings;
use serde::Deserialize;
use std::time::Duration;

/// Which plant moves the joints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Driver {
    /// The simulated arm: the joints follow the accepted trajectory exactly.
    #[default]
    Sim,
    /// An igus Robot Control (a CPR Mover6) over CRI: `[arm.cri]`.
    Cri,
    /// A ROS 2 arm's joint_trajectory_controller over rmw_zenoh: `[arm.ros2]`.
    Ros2,
}

/// The watchdog's default, seconds.
pub const DEFAULT_WATCHDOG_S: f64 = 0.2;

/// The `[arm]` section of the cell file.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// "sim" (default), "cri" or "ros2".
    pub driver: Driver,
    /// How often the state is published (and the simulated arm stepped), Hz (50..1000).
    pub rate_hz: f64,
    /// A motion stops when no command for it (a trajectory or a keep-alive) arrives for this
    /// long, seconds: 0.2 by default, so the arm is still within 250 ms of its commander dying
    /// (MoveIt Servo's command timeout is 0.1 s). The kinematics sends keep-alives at 20 Hz.
    pub watchdog_s: f64,
    /// Where the simulated arm starts, degrees; the robot's home if absent. A real arm starts
    /// where it is.
    pub initial_joints_deg: Option<Vec<f64>>,
    /// `[arm.cri]`, for driver = "cri".
    pub cri: Option<CriSection>,
    /// `[arm.ros2]`, for driver = "ros2".
    pub ros2: Option<Ros2Section>,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            driver: Driver::Sim,
            rate_hz: 100.0,
            watchdog_s: DEFAULT_WATCHDOG_S,
            initial_joints_deg: None,
            cri: None,
            ros2: None,
        }
    }
}

/// `[arm.cri]`: where the robot controller listens.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriSection {
    /// The controller's address, e.g. "192.168.3.11".
    pub host: String,
    /// Its CRI port (3920 on the embedded controller).
    #[serde(default = "default_cri_port")]
    pub port: u16,
    /// Added to the robot's joint angles to give the model's, degrees (A1..A6).
    #[serde(default)]
    pub joint_offsets_deg: [f64; 6],
    /// A motion has ended when every joint is this close to its end, degrees.
    #[serde(default = "default_settle_tolerance_deg")]
    pub settle_tolerance_deg: f64,
    /// Ask for active control when connecting (`CMD SetActive true`): newer Robot Control
    /// versions give motion control to one client at a time.
    #[serde(default)]
    pub request_active_control: bool,
}

fn default_cri_port() -> u16 {
    edgetrace_cri::DEFAULT_PORT
}

/// `[arm.ros2]`: the arm's controller, its joints and how to reach its ROS 2 graph.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Section {
    /// The joint_trajectory_controller's name (with its namespace, if any): trajectories go to
    /// `/<controller>/joint_trajectory`.
    pub controller: String,
    /// The arm's ROS joint names, in the robot model's joint order.
    pub joint_names: Vec<String>,
    /// `ROS_DOMAIN_ID` of the arm's stack; without it, the `ROS_DOMAIN_ID` environment
    /// variable, else 0.
    #[serde(default)]
    pub domain_id: Option<u32>,
    /// "jazzy" (default) or "humble".
    #[serde(default)]
    pub distro: edgetrace_ros2::Distro,
    /// Zenoh endpoints of the ROS 2 side: its `rmw_zenohd` router, e.g. "tcp/10.0.0.2:7447".
    pub connect: Vec<String>,
    /// "client" (default: through the router in `connect`, from any host) or "peer" (as
    /// rmw_zenoh's nodes, only on the robot's own computer); see [`edgetrace_ros2::session`].
    #[serde(default)]
    pub mode: edgetrace_ros2::session::Mode,
    /// No joint state on /joint_states for this long is a fault, seconds.
    #[serde(default = "default_state_timeout_s")]
    pub state_timeout_s: f64,
    /// A motion has ended when every joint is this close to its end, degrees.
    #[serde(default = "default_goal_tolerance_deg")]
    pub goal_tolerance_deg: f64,
}

fn default_state_timeout_s() -> f64 {
    0.5
}

/// How close to its end a motion must come, degrees. A commander plans the next trajectory
/// from where the last one ended; from rest, its first 40 ms sample reads an offset of a
/// twentieth of a degree as an acceleration of about 1 rad/s², so the arm has to be there
/// closely for the limit check to pass.
const SETTLE_TOLERANCE_DEG: f64 = 0.005;

fn default_settle_tolerance_deg() -> f64 {
    SETTLE_TOLERANCE_DEG
}

fn default_goal_tolerance_deg() -> f64 {
    SETTLE_TOLERANCE_DEG
}

fn positive(value: f64) -> bool {
    value > 0.0 && value.is_finite()
}

/// What the plant is made from, checked.
pub enum Backend {
    /// The simulated arm, starting at these joints (radians).
    Sim { initial: Vec<f64> },
    Cri {
        host: String,
        port: u16,
        config: edgetrace_cri::CriConfig,
    },
    Ros2 {
        arm: edgetrace_ros2::ArmConfig,
        session: SessionSettings,
        goal_tolerance_rad: f64,
    },
}

/// Why an `[arm]` section cannot drive the cell's robot, naming the field at fault.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error("[arm] rate_hz must be within 50..1000, got {0}")]
    RateHz(f64),
    /// A field that must be a positive number (named with its section).
    #[error("{field} must be > 0, got {value}")]
    NotPositive { field: &'static str, value: f64 },
    /// `[arm.<section>]` given for a cell whose driver is another.
    #[error(
        "[arm.{section}] is only for driver = \"{section}\"; this cell's driver is \"{driver}\""
    )]
    SectionForOtherDriver {
        section: &'static str,
        driver: &'static str,
    },
    #[error(
        "[arm] initial_joints_deg is only for driver = \"sim\": a real arm ({driver}) starts where it is"
    )]
    InitialJointsForRealArm { driver: &'static str },
    #[error("[arm] initial_joints_deg needs {dof} values")]
    InitialJointsCount { dof: usize },
    #[error("[arm] initial_joints_deg: {0}")]
    InitialJointsOutsideLimits(edgetrace_robot::robot::LimitViolation),
    /// The driver's own section is missing.
    #[error("[arm] driver = \"{driver}\" needs an [arm.{driver}] section with {needs}")]
    MissingSection {
        driver: &'static str,
        needs: &'static str,
    },
    #[error("[arm.cri] host must not be empty")]
    EmptyHost,
    #[error("[arm.cri] port must be > 0")]
    ZeroPort,
    #[error("[arm] driver = \"cri\" drives six joints; the {robot} has {dof}")]
    CriJoints { robot: String, dof: usize },
    #[error("[arm.cri] joint_offsets_deg: value {index} is not finite")]
    JointOffsetNotFinite {
        /// 1-based.
        index: usize,
    },
    #[error("[arm.ros2] joint_names has {names} names; the {robot} has {dof} joints")]
    JointNames {
        names: usize,
        robot: String,
        dof: usize,
    },
    #[error(
        "[arm.ros2] connect must list the Zenoh endpoint of the arm's rmw_zenohd, e.g. \"tcp/10.0.0.2:7447\""
    )]
    NoConnect,
    #[error("[arm.ros2] connect: {0:?} is not of the form proto/address, e.g. tcp/10.0.0.2:7447")]
    BadConnect(String),
    /// The ROS 2 arm's own check refused the settings.
    #[error("[arm.ros2] {0}")]
    Ros2(edgetrace_ros2::ArmError),
    #[error("ROS_DOMAIN_ID = {0:?} is not a domain number (and [arm.ros2] sets no domain_id)")]
    DomainEnv(String),
    /// rmw_zenoh's environment variables for the session are wrong.
    #[error("the ROS 2 session: {0}")]
    Session(edgetrace_ros2::session::SessionError),
}

impl ArmConfig {
    /// Checks the section for `robot` and returns the plant's settings, with what `env` gives
    /// of rmw_zenoh's environment variables for a ROS 2 arm; an error names the field at fault.
    pub fn backend(
        &self,
        robot: &RobotModel,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Backend, BackendError> {
        if !(50.0..=1000.0).contains(&self.rate_hz) {
            return Err(BackendError::RateHz(self.rate_hz));
        }
        let positive_or = |field: &'static str, value: f64| {
            if positive(value) {
                Ok(())
            } else {
                Err(BackendError::NotPositive { field, value })
            }
        };
        positive_or("[arm] watchdog_s", self.watchdog_s)?;
        let name = |d: Driver| match d {
            Driver::Sim => "sim",
            Driver::Cri => "cri",
            Driver::Ros2 => "ros2",
        };
        let driver = name(self.driver);
        for (section, given, wanted) in [
            ("cri", self.cri.is_some(), Driver::Cri),
            ("ros2", self.ros2.is_some(), Driver::Ros2),
        ] {
            if given && self.driver != wanted {
                return Err(BackendError::SectionForOtherDriver { section, driver });
            }
        }
        if self.driver != Driver::Sim && self.initial_joints_deg.is_some() {
            return Err(BackendError::InitialJointsForRealArm { driver });
        }
        match self.driver {
            Driver::Sim => {
                let initial: Vec<f64> = match &self.initial_joints_deg {
                    Some(deg) => deg.iter().map(|d| d.to_radians()).collect(),
                    None => robot.home(),
                };
                if initial.len() != robot.dof() {
                    return Err(BackendError::InitialJointsCount { dof: robot.dof() });
                }
                if let Some(v) = robot.limit_violation(&initial) {
                    return Err(BackendError::InitialJointsOutsideLimits(v));
                }
                Ok(Backend::Sim { initial })
            }
            Driver::Cri => {
                let cri = self.cri.as_ref().ok_or(BackendError::MissingSection {
                    driver,
                    needs: "the robot's host (and port)",
                })?;
                if cri.host.trim().is_empty() {
                    return Err(BackendError::EmptyHost);
                }
                if cri.port == 0 {
                    return Err(BackendError::ZeroPort);
                }
                if robot.dof() != edgetrace_cri::control::JOINTS {
                    return Err(BackendError::CriJoints {
                        robot: robot.name.clone(),
                        dof: robot.dof(),
                    });
                }
                positive_or("[arm.cri] settle_tolerance_deg", cri.settle_tolerance_deg)?;
                if let Some(j) = cri.joint_offsets_deg.iter().position(|o| !o.is_finite()) {
                    return Err(BackendError::JointOffsetNotFinite { index: j + 1 });
                }
                Ok(Backend::Cri {
                    host: cri.host.clone(),
                    port: cri.port,
                    config: edgetrace_cri::CriConfig {
                        joint_offsets_deg: cri.joint_offsets_deg,
                        settle_tolerance_deg: cri.settle_tolerance_deg,
                        request_active_control: cri.request_active_control,
                        ..Default::default()
                    },
                })
            }
            Driver::Ros2 => {
                let ros2 = self.ros2.as_ref().ok_or(BackendError::MissingSection {
                    driver,
                    needs: "controller, joint_names and connect",
                })?;
                if ros2.joint_names.len() != robot.dof() {
                    return Err(BackendError::JointNames {
                        names: ros2.joint_names.len(),
                        robot: robot.name.clone(),
                        dof: robot.dof(),
                    });
                }
                if ros2.connect.is_empty() {
                    return Err(BackendError::NoConnect);
                }
                if let Some(bad) = ros2.connect.iter().find(|e| {
                    !e.split_once('/')
                        .is_some_and(|(proto, addr)| !proto.is_empty() && !addr.is_empty())
                }) {
                    return Err(BackendError::BadConnect(bad.clone()));
                }
                positive_or("[arm.ros2] state_timeout_s", ros2.state_timeout_s)?;
                positive_or("[arm.ros2] goal_tolerance_deg", ros2.goal_tolerance_deg)?;
                let names: Vec<&str> = ros2.joint_names.iter().map(String::as_str).collect();
                let mut arm = edgetrace_ros2::ArmConfig::new(&ros2.controller, &names);
                arm.node_name = "edgetrace_arm_driver".into();
                arm.domain_id = match (ros2.domain_id, env("ROS_DOMAIN_ID")) {
                    (Some(domain), _) => domain,
                    (None, Some(text)) if !text.trim().is_empty() => text
                        .trim()
                        .parse()
                        .map_err(|_| BackendError::DomainEnv(text))?,
                    (None, _) => 0,
                };
                arm.distro = ros2.distro;
                arm.state_timeout = Duration::from_secs_f64(ros2.state_timeout_s);
                arm.validate().map_err(BackendError::Ros2)?;
                let session = SessionSettings::new(ros2.mode, ros2.connect.clone(), &env)
                    .map_err(BackendError::Session)?;
                // A bad base file or override is an error now, not when the arm is reached.
                session.config().map_err(BackendError::Session)?;
                Ok(Backend::Ros2 {
                    arm,
                    session,
                    goal_tolerance_rad: ros2.goal_tolerance_deg.to_radians(),
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    const COMMON: &str = r#"
cell = "cell-1"
[robot]
t_flange_camera = { xyz = [0.0, 0.05, 0.0] }
t_flange_tool = { xyz = [0.0, 0.0, 0.1] }
"#;

    fn backend(arm: &str) -> Result<Backend, String> {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        write!(f, "{COMMON}{arm}").unwrap();
        let config: ArmConfig =
            edgetrace_cell::section(f.path(), "arm").map_err(|e| e.to_string())?;
        config
            .backend(&RobotModel::mover6(), |_| None)
            .map_err(|e| e.to_string())
    }

    fn error(arm: &str) -> String {
        match backend(arm) {
            Ok(_) => panic!("accepted: {arm}"),
            Err(e) => e,
        }
    }

    #[test]
    fn the_default_is_the_simulated_arm_at_home() {
        let Ok(Backend::Sim { initial }) = backend("") else {
            panic!("not sim")
        };
        assert_eq!(initial, RobotModel::mover6().home());
    }

    #[test]
    fn cri_and_ros2_sections_are_read() {
        let Ok(Backend::Cri { host, port, config }) = backend(
            "[arm]\ndriver = \"cri\"\n[arm.cri]\nhost = \"10.0.0.5\"\njoint_offsets_deg = [0, 0, 90, 0, 0, 0]\nrequest_active_control = true\n",
        ) else {
            panic!("not cri")
        };
        assert_eq!((host.as_str(), port), ("10.0.0.5", 3920));
        assert_eq!(config.joint_offsets_deg[2], 90.0);
        assert!(config.request_active_control);
        assert_eq!(config.settle_tolerance_deg, 0.005);
        let Ok(Backend::Ros2 { arm, session, .. }) = backend(
            "[arm]\ndriver = \"ros2\"\n[arm.ros2]\ncontroller = \"arm_controller\"\njoint_names = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\"]\ndomain_id = 7\ndistro = \"humble\"\nconnect = [\"tcp/10.0.0.2:7447\"]\n",
        ) else {
            panic!("not ros2")
        };
        assert_eq!(arm.trajectory_topic(), "/arm_controller/joint_trajectory");
        assert_eq!(
            (arm.domain_id, arm.distro),
            (7, edgetrace_ros2::Distro::Humble)
        );
        assert_eq!(session.connect, vec!["tcp/10.0.0.2:7447".to_string()]);
        assert_eq!(session.mode, edgetrace_ros2::session::Mode::Client);
    }

    #[test]
    fn the_ros2_domain_and_session_take_rmw_zenohs_environment() {
        const ROS2: &str = "[arm]\ndriver = \"ros2\"\n[arm.ros2]\ncontroller = \"c\"\njoint_names = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\"]\nconnect = [\"tcp/10.0.0.2:7447\"]\n";
        let read = |extra: &str, vars: &[(&str, &str)]| {
            let mut f = tempfile::NamedTempFile::new().unwrap();
            write!(f, "{COMMON}{ROS2}{extra}").unwrap();
            let config: ArmConfig =
                edgetrace_cell::section(f.path(), "arm").map_err(|e| e.to_string())?;
            let vars: Vec<(String, String)> = vars
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect();
            config
                .backend(&RobotModel::mover6(), move |name| {
                    vars.iter().find(|(k, _)| k == name).map(|(_, v)| v.clone())
                })
                .map_err(|e| e.to_string())
        };
        let domain = |extra, vars| match read(extra, vars) {
            Ok(Backend::Ros2 { arm, .. }) => arm.domain_id,
            Ok(_) => panic!("not ros2"),
            Err(e) => panic!("{e}"),
        };
        assert_eq!(domain("", &[]), 0);
        assert_eq!(domain("", &[("ROS_DOMAIN_ID", "42")]), 42);
        assert_eq!(domain("domain_id = 7\n", &[("ROS_DOMAIN_ID", "42")]), 7);
        let e = read("", &[("ROS_DOMAIN_ID", "forty")]).err().unwrap();
        assert!(e.contains("ROS_DOMAIN_ID"), "{e}");
        let Ok(Backend::Ros2 { session, .. }) = read(
            "mode = \"peer\"\n",
            &[("ZENOH_CONFIG_OVERRIDE", "transport/unicast/max_links=2")],
        ) else {
            panic!("refused")
        };
        assert_eq!(session.mode, edgetrace_ros2::session::Mode::Peer);
        assert_eq!(session.overrides.len(), 1);
        let e = read("", &[("ZENOH_CONFIG_OVERRIDE", "max_links")])
            .err()
            .unwrap();
        assert!(e.contains("ZENOH_CONFIG_OVERRIDE"), "{e}");
        let e = read("", &[("ZENOH_SESSION_CONFIG_URI", "/nonexistent.json5")])
            .err()
            .unwrap();
        assert!(e.contains("ZENOH_SESSION_CONFIG_URI"), "{e}");
        let e = read("mode = \"router\"\n", &[]).err().unwrap();
        assert!(e.contains("router"), "{e}");
    }

    #[test]
    fn mistakes_name_the_field() {
        let cases = [
            ("[arm]\ndriver = \"kuka\"\n", "kuka"),
            ("[arm]\ndriver = \"cri\"\n[arm.cri]\nhots = \"x\"\n", "hots"),
            (
                "[arm]\ndriver = \"ros2\"\n[arm.ros2]\ncontroller = \"c\"\njoint_names = []\nconnect = []\ndomian_id = 1\n",
                "domian_id",
            ),
            ("[arm]\ndriver = \"cri\"\n", "[arm.cri]"),
            (
                "[arm]\n[arm.cri]\nhost = \"x\"\n",
                "[arm.cri] is only for driver = \"cri\"",
            ),
            (
                "[arm]\ndriver = \"cri\"\ninitial_joints_deg = [0, 0, 0, 0, 0, 0]\n[arm.cri]\nhost = \"x\"\n",
                "initial_joints_deg",
            ),
            (
                "[arm]\ndriver = \"ros2\"\n[arm.ros2]\ncontroller = \"c\"\njoint_names = [\"a\"]\nconnect = [\"tcp/h:1\"]\n",
                "joint_names",
            ),
            (
                "[arm]\ndriver = \"ros2\"\n[arm.ros2]\ncontroller = \"c\"\njoint_names = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\"]\nconnect = [\"h:1\"]\n",
                "connect",
            ),
            (
                "[arm]\ndriver = \"ros2\"\n[arm.ros2]\ncontroller = \"bad name\"\njoint_names = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\"]\nconnect = [\"tcp/h:1\"]\n",
                "controller",
            ),
            ("[arm]\nrate_hz = 10\n", "rate_hz"),
        ];
        for (arm, named) in cases {
            let e = error(arm);
            assert!(
                e.contains(named),
                "{arm:?} gave {e:?}, which does not name {named:?}"
            );
        }
    }
}
