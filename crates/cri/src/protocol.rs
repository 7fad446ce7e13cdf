//! The CRI wire format of igus Robot Control, as logic only (no I/O): building the frames a
//! client sends, splitting a TCP byte stream into frames, and parsing what the robot sends.
//!
//! A frame is ASCII, tokens separated by whitespace (frames may span lines):
//! `CRISTART <counter> <TYPE> ... CRIEND`. Each side numbers its own frames 1..=9999 and then
//! starts again at 1. The client sends `CMD ...` commands, each answered by `CMDACK <counter>`
//! or `CMDERROR <counter> <reason>` carrying the command's counter, and `ALIVEJOG` with nine jog
//! velocities (A1..A6, E1..E3) in percent of each axis's maximum speed, which is also the
//! keep-alive. The robot sends `STATUS` frames: keyword segments such as `MODE joint`,
//! `POSJOINTSETPOINT` and `POSJOINTCURRENT` (16 values, degrees), `OVERRIDE <percent>`,
//! `ESTOP <bits>`, `ERROR <summary> <16 per-axis bytes>`, `KINSTATE <code>`; and `EXECACK`,
//! `EXECEND`, `EXECERROR` for motion commands it executes. Anything else is kept as
//! [`Message::Unknown`].
//!
//! Written against CRI protocol V17 (2022-08), the version CommonplaceRobotics/iRC_ROS targets
//! (`irc_ros_hardware/README.md`), and checked against its `src/CRI/cri_messages.cpp`,
//! `include/irc_ros_hardware/CRI/cri_keywords.hpp`, `src/irc_ros_cri.cpp`, and against
//! CommonplaceRobotics/CRI-Python-Lib (`cri_lib/cri_protocol_parser.py`, `cri_lib/robot_state.py`,
//! `cri_lib/cri_controller.py`, `tests/test_cri_parser.py`). Where those differ, STATUS is
//! parsed by keyword rather than by position, so segments may come in any order, be missing, or
//! be unknown to this module (they are skipped).

use std::fmt;
use thiserror::Error;

/// The controller's CRI port (igus Robot Control on the embedded controller; its desktop
/// simulation usually listens on 3921).
pub const DEFAULT_PORT: u16 = 3920;
/// The keyword that opens a frame.
pub const START: &str = "CRISTART";
/// The keyword that closes a frame.
pub const END: &str = "CRIEND";
/// Axes in an `ALIVEJOG` or `Move Joint`: A1..A6 and the external axes E1..E3.
pub const JOG_AXES: usize = 9;
/// The largest counter before it wraps to 1.
pub const MAX_COUNTER: u16 = 9999;
/// A frame longer than this without its `CRIEND` is dropped (a STATUS is about 1 KiB).
pub const MAX_FRAME_BYTES: usize = 64 * 1024;

/// The client's frame counter: 1, 2, ..., 9999, 1, ...
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Counter(u16);

impl Default for Counter {
    fn default() -> Self {
        Self(1)
    }
}

impl Counter {
    /// The counter for the next frame; advances, wrapping after [`MAX_COUNTER`].
    pub fn next_value(&mut self) -> u16 {
        let value = self.0;
        self.0 = if value >= MAX_COUNTER { 1 } else { value + 1 };
        value
    }
}

/// Why a command could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BuildError {
    #[error("Move Joint takes at most {JOG_AXES} axis values, got {0}")]
    TooManyAxes(usize),
    #[error("Move Joint axis {axis} is not finite")]
    NotFinite { axis: usize },
    #[error("Move Joint velocity must be within (0, 100] %, got {0}")]
    Velocity(f64),
}

/// A `CMD` the client sends. Each is answered by `CMDACK` or `CMDERROR` with its counter.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// `CMD Connect`: connect the controller to the robot's drives.
    Connect,
    /// `CMD Reset`: clear the drives' errors.
    Reset,
    /// `CMD Enable`: switch the motors on.
    Enable,
    /// `CMD Disable`: switch the motors off.
    Disable,
    /// `CMD SetActive true|false`: take or give back active control (newer Robot Control
    /// versions allow one controlling client among several).
    SetActive(bool),
    /// `CMD MotionTypeJoint`: jog values are joint velocities (rather than Cartesian).
    MotionTypeJoint,
    /// `CMD Move Joint <A1..A6 E1..E3, degrees> <velocity %>`: a point-to-point move; built
    /// with [`Command::move_joint`].
    MoveJoint {
        target_deg: [f64; JOG_AXES],
        velocity_percent: f64,
    },
    /// `CMD Move Stop`: stop the motion being executed.
    MoveStop,
}

impl Command {
    /// A `Move Joint` to `target_deg` (up to nine axes; missing ones are sent as 0) at
    /// `velocity_percent` of the maximum speed.
    pub fn move_joint(target_deg: &[f64], velocity_percent: f64) -> Result<Self, BuildError> {
        if target_deg.len() > JOG_AXES {
            return Err(BuildError::TooManyAxes(target_deg.len()));
        }
        if let Some(axis) = target_deg.iter().position(|v| !v.is_finite()) {
            return Err(BuildError::NotFinite { axis });
        }
        if !(velocity_percent > 0.0 && velocity_percent <= 100.0) {
            return Err(BuildError::Velocity(velocity_percent));
        }
        let mut target = [0.0; JOG_AXES];
        target[..target_deg.len()].copy_from_slice(target_deg);
        Ok(Self::MoveJoint {
            target_deg: target,
            velocity_percent,
        })
    }

    /// The frame's body, without `CRISTART <counter>` and `CRIEND`.
    pub fn body(&self) -> String {
        match self {
            Self::Connect => "CMD Connect".into(),
            Self::Reset => "CMD Reset".into(),
            Self::Enable => "CMD Enable".into(),
            Self::Disable => "CMD Disable".into(),
            Self::SetActive(active) => format!("CMD SetActive {active}"),
            Self::MotionTypeJoint => "CMD MotionTypeJoint".into(),
            Self::MoveJoint {
                target_deg,
                velocity_percent,
            } => {
                let mut body = String::from("CMD Move Joint");
                for value in target_deg {
                    body.push_str(&format!(" {value:.3}"));
                }
                body.push_str(&format!(" {velocity_percent:.1}"));
                body
            }
            Self::MoveStop => "CMD Move Stop".into(),
        }
    }
}

/// The body of an `ALIVEJOG` with the given jog velocities in percent (A1 first; missing axes,
/// up to nine, are 0). Values are clamped to ±100 % and a non-finite value is sent as 0.
pub fn alive_jog(percent: &[f64]) -> String {
    let mut body = String::from("ALIVEJOG");
    for axis in 0..JOG_AXES {
        let value = percent.get(axis).copied().unwrap_or(0.0);
        let value = if value.is_finite() {
            value.clamp(-100.0, 100.0)
        } else {
            0.0
        };
        // Four decimals; never "-0.0000" on the wire.
        let value = (value * 1e4).round() / 1e4;
        let value = if value == 0.0 { 0.0 } else { value };
        body.push_str(&format!(" {value:.4}"));
    }
    body
}

/// One whole frame on the wire: `CRISTART <counter> <body> CRIEND`, with a newline after it.
pub fn frame(counter: u16, body: &str) -> String {
    format!("{START} {counter} {body} {END}\n")
}

/// Finds frames in a TCP byte stream split anywhere. Bytes outside frames are dropped; a frame
/// cut short by a new `CRISTART` is dropped; so is one that grows past [`MAX_FRAME_BYTES`].
#[derive(Debug, Default)]
pub struct FrameSplitter {
    buffer: Vec<u8>,
    dropped_bytes: u64,
}

impl FrameSplitter {
    /// Appends bytes as they came off the socket.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buffer.extend_from_slice(bytes);
    }

    /// Bytes dropped so far for lying outside any complete frame.
    pub fn dropped_bytes(&self) -> u64 {
        self.dropped_bytes
    }

    /// The next complete frame, `CRISTART` to `CRIEND` inclusive (invalid UTF-8 replaced).
    pub fn next_frame(&mut self) -> Option<String> {
        loop {
            let Some(start) = find(&self.buffer, START.as_bytes(), 0) else {
                // Keep a tail that may be the beginning of a `CRISTART`.
                let keep = (START.len() - 1).min(self.buffer.len());
                self.discard(self.buffer.len() - keep);
                return None;
            };
            self.discard(start);
            let end = find_end(&self.buffer, START.len());
            let restart = find(&self.buffer, START.as_bytes(), 1);
            match (end, restart) {
                (Some(end), Some(restart)) if restart < end => self.discard(restart),
                (Some(end), _) => {
                    let stop = end + END.len();
                    let text = String::from_utf8_lossy(&self.buffer[..stop]).into_owned();
                    self.buffer.drain(..stop);
                    return Some(text);
                }
                (None, Some(restart)) => self.discard(restart),
                (None, None) => {
                    if self.buffer.len() > MAX_FRAME_BYTES {
                        let n = self.buffer.len() - (START.len() - 1);
                        self.discard(n);
                    }
                    return None;
                }
            }
        }
    }

    fn discard(&mut self, n: usize) {
        self.buffer.drain(..n);
        self.dropped_bytes += n as u64;
    }
}

fn find(haystack: &[u8], needle: &[u8], from: usize) -> Option<usize> {
    haystack
        .get(from..)?
        .windows(needle.len())
        .position(|w| w == needle)
        .map(|p| p + from)
}

/// The first `CRIEND` at or after `from` that stands as its own token (whitespace before it).
fn find_end(buffer: &[u8], from: usize) -> Option<usize> {
    let mut at = from;
    while let Some(p) = find(buffer, END.as_bytes(), at) {
        if buffer[p - 1].is_ascii_whitespace() {
            return Some(p);
        }
        at = p + 1;
    }
    None
}

/// One frame from the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The robot's own frame counter.
    pub counter: u16,
    pub message: Message,
}

/// What a frame from the robot says.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Status(Status),
    /// The command with this (client) counter was accepted.
    CmdAck {
        counter: u16,
    },
    /// The command with this counter was refused; the counter is `None` if the robot sent none.
    CmdError {
        counter: Option<u16>,
        reason: String,
    },
    /// A motion command started executing.
    ExecAck,
    /// A motion command finished.
    ExecEnd,
    /// A motion command failed while executing.
    ExecError(String),
    /// A frame of a type this module does not interpret: its type and the rest of its body.
    Unknown {
        kind: String,
        body: String,
    },
}

/// Why a frame could not be parsed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParseError {
    #[error("frame does not begin with CRISTART")]
    NoStart,
    #[error("frame does not end with CRIEND")]
    NoEnd,
    #[error("frame has no counter")]
    NoCounter,
    #[error("frame counter `{0}` is not a number in 0..=65535")]
    BadCounter(String),
    #[error("frame has no type")]
    NoType,
    #[error("{kind}: `{token}` is not a command counter")]
    BadAck { kind: String, token: String },
    #[error("STATUS segment {segment}: {problem}")]
    BadSegment {
        segment: &'static str,
        problem: String,
    },
}

/// The robot's motion mode: what jog values mean.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mode {
    Joint,
    CartBase,
    CartTool,
    Platform,
    /// A finite state machine mode; no jogging.
    Fsm,
    Other(String),
}

impl Mode {
    fn parse(token: &str) -> Self {
        match token.to_ascii_lowercase().as_str() {
            "joint" => Self::Joint,
            "cartbase" => Self::CartBase,
            "carttool" => Self::CartTool,
            "platform" => Self::Platform,
            "fsm" => Self::Fsm,
            _ => Self::Other(token.to_string()),
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Joint => f.write_str("joint"),
            Self::CartBase => f.write_str("cartbase"),
            Self::CartTool => f.write_str("carttool"),
            Self::Platform => f.write_str("platform"),
            Self::Fsm => f.write_str("fsm"),
            Self::Other(s) => f.write_str(s),
        }
    }
}

/// The `ESTOP` bits: bit 0 set while the emergency-stop circuit is closed (not pressed), bit 1
/// while the main relay is closed (per CRI-Python-Lib; iRC_ROS leaves the value uninterpreted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Estop(pub u32);

impl Estop {
    /// The emergency stop is pressed (its circuit is open).
    pub fn active(self) -> bool {
        self.0 & 1 == 0
    }
    /// The main power relay is closed.
    pub fn main_relay(self) -> bool {
        self.0 & 2 != 0
    }
}

/// One axis's error bits from the `ERROR` segment (bit order per CRI-Python-Lib).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AxisErrors(pub u8);

impl AxisErrors {
    const NAMES: [&'static str; 8] = [
        "over temperature",
        "emergency stop or low voltage",
        "motor not enabled",
        "communication",
        "position lag",
        "encoder",
        "over current",
        "driver",
    ];

    /// The names of the bits set.
    pub fn names(self) -> Vec<&'static str> {
        (0..8)
            .filter(|bit| self.0 & (1 << bit) != 0)
            .map(|bit| Self::NAMES[bit])
            .collect()
    }
}

/// The `ERROR` segment: a summary word, then one byte of error bits per axis.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ErrorState {
    pub summary: String,
    pub axes: Vec<AxisErrors>,
}

impl Default for ErrorState {
    fn default() -> Self {
        Self {
            summary: "NoError".into(),
            axes: Vec::new(),
        }
    }
}

impl ErrorState {
    /// Whether the robot reports an error. The summary for none is `NoError` (CRI-Python-Lib
    /// waits for it; its test data also has `no_error`): compared ignoring case and `_`.
    pub fn is_error(&self) -> bool {
        let normal: String = self
            .summary
            .chars()
            .filter(|c| *c != '_')
            .flat_map(char::to_lowercase)
            .collect();
        normal != "noerror" || self.axes.iter().any(|a| a.0 != 0)
    }

    /// The summary with each faulty axis and its error names, e.g. `Lag (A2: position lag)`.
    pub fn describe(&self) -> String {
        let axes: Vec<String> = self
            .axes
            .iter()
            .enumerate()
            .filter(|(_, a)| a.0 != 0)
            .map(|(i, a)| format!("A{}: {}", i + 1, a.names().join(", ")))
            .collect();
        if axes.is_empty() {
            self.summary.clone()
        } else {
            format!("{} ({})", self.summary, axes.join("; "))
        }
    }
}

/// The `KINSTATE` code of the kinematics (codes and names per CRI-Python-Lib's
/// `KinematicsState`; iRC_ROS numbers the singularities differently, 21/23/24).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct KinState(pub i32);

impl KinState {
    /// A name for the code.
    pub fn name(self) -> &'static str {
        match self.0 {
            -1 => "general error",
            0 => "no error",
            12 => "linkage limited",
            13 => "joint at minimum limit",
            14 => "joint at maximum limit",
            17 => "joint difference at minimum",
            18 => "joint difference at maximum",
            21 => "singularity (centre)",
            22 => "singularity (reach)",
            23 => "singularity (wrist)",
            24 => "out of working space",
            28 => "trilateration error",
            30..=35 => "tool at virtual box limit",
            50 => "joint value not a number",
            51 => "velocity limit exceeded",
            61 => "variable not found",
            98 => "brake active",
            99 => "motion not allowed",
            _ => "unknown state",
        }
    }

    /// Whether the state stops joint motion. Cartesian singularities and workspace states
    /// (21–24, 28) do not bind a joint-space jog and are let through.
    pub fn blocks_motion(self) -> bool {
        !matches!(self.0, 0 | 21..=24 | 28)
    }
}

impl fmt::Display for KinState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.0, self.name())
    }
}

/// A parsed `STATUS`; a segment the frame did not carry is `None`. Angles are the robot's,
/// in degrees, all 16 axes (A1..A6, E1..E3, then tool and platform axes).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Status {
    pub mode: Option<Mode>,
    pub joints_setpoint_deg: Option<Vec<f64>>,
    pub joints_current_deg: Option<Vec<f64>>,
    pub override_percent: Option<f64>,
    pub estop: Option<Estop>,
    pub error: Option<ErrorState>,
    pub kinstate: Option<KinState>,
}

/// Parses one frame, `CRISTART` to `CRIEND` inclusive (as [`FrameSplitter`] returns it).
pub fn parse_frame(text: &str) -> Result<Frame, ParseError> {
    let mut tokens: Vec<&str> = text.split_ascii_whitespace().collect();
    if tokens.first() != Some(&START) {
        return Err(ParseError::NoStart);
    }
    if tokens.last() != Some(&END) {
        return Err(ParseError::NoEnd);
    }
    tokens.pop();
    let counter_token = tokens.get(1).ok_or(ParseError::NoCounter)?;
    let counter = counter_token
        .parse::<u16>()
        .map_err(|_| ParseError::BadCounter(counter_token.to_string()))?;
    let kind = *tokens.get(2).ok_or(ParseError::NoType)?;
    let body = &tokens[3..];
    let message = match kind {
        "STATUS" => Message::Status(parse_status(body)?),
        "CMDACK" => Message::CmdAck {
            counter: ack_counter(kind, body.first())?,
        },
        "CMDERROR" => {
            let counter = body.first().and_then(|t| t.parse::<u16>().ok());
            let rest = if counter.is_some() { &body[1..] } else { body };
            Message::CmdError {
                counter,
                reason: rest.join(" "),
            }
        }
        "EXECACK" => Message::ExecAck,
        "EXECEND" => Message::ExecEnd,
        "EXECERROR" => Message::ExecError(body.join(" ")),
        _ => Message::Unknown {
            kind: kind.to_string(),
            body: body.join(" "),
        },
    };
    Ok(Frame { counter, message })
}

fn ack_counter(kind: &str, token: Option<&&str>) -> Result<u16, ParseError> {
    let token = token.copied().unwrap_or("");
    token.parse::<u16>().map_err(|_| ParseError::BadAck {
        kind: kind.to_string(),
        token: token.to_string(),
    })
}

/// Fewest joint values accepted in a joint position segment (the six arm axes).
const MIN_JOINT_VALUES: usize = 6;

fn parse_status(tokens: &[&str]) -> Result<Status, ParseError> {
    let mut status = Status::default();
    let mut i = 0;
    while i < tokens.len() {
        let keyword = tokens[i];
        i += 1;
        match keyword {
            "MODE" => {
                let token = single("MODE", tokens.get(i))?;
                status.mode = Some(Mode::parse(token));
                i += 1;
            }
            "POSJOINTSETPOINT" => {
                let (values, used) = numbers("POSJOINTSETPOINT", &tokens[i..])?;
                status.joints_setpoint_deg = Some(values);
                i += used;
            }
            "POSJOINTCURRENT" => {
                let (values, used) = numbers("POSJOINTCURRENT", &tokens[i..])?;
                status.joints_current_deg = Some(values);
                i += used;
            }
            "OVERRIDE" => {
                let token = single("OVERRIDE", tokens.get(i))?;
                status.override_percent = Some(number("OVERRIDE", token)?);
                i += 1;
            }
            "ESTOP" => {
                let token = single("ESTOP", tokens.get(i))?;
                let value = token.parse::<u32>().map_err(|_| ParseError::BadSegment {
                    segment: "ESTOP",
                    problem: format!("`{token}` is not a non-negative integer"),
                })?;
                status.estop = Some(Estop(value));
                i += 1;
            }
            "ERROR" => {
                let summary = single("ERROR", tokens.get(i))?;
                i += 1;
                let mut axes = Vec::new();
                while let Some(value) = tokens.get(i).and_then(|t| t.parse::<u8>().ok()) {
                    axes.push(AxisErrors(value));
                    i += 1;
                }
                status.error = Some(ErrorState {
                    summary: summary.to_string(),
                    axes,
                });
            }
            "KINSTATE" => {
                let token = single("KINSTATE", tokens.get(i))?;
                let value = token.parse::<i32>().map_err(|_| ParseError::BadSegment {
                    segment: "KINSTATE",
                    problem: format!("`{token}` is not an integer"),
                })?;
                status.kinstate = Some(KinState(value));
                i += 1;
            }
            // A segment not interpreted here, or one of its values: skipped token by token.
            _ => {}
        }
    }
    Ok(status)
}

fn single<'a>(segment: &'static str, token: Option<&&'a str>) -> Result<&'a str, ParseError> {
    token.copied().ok_or(ParseError::BadSegment {
        segment,
        problem: "no value".into(),
    })
}

fn number(segment: &'static str, token: &str) -> Result<f64, ParseError> {
    match token.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(ParseError::BadSegment {
            segment,
            problem: format!("`{token}` is not a finite number"),
        }),
    }
}

/// The numbers at the start of `tokens` (up to the next keyword), at least the six arm axes.
fn numbers(segment: &'static str, tokens: &[&str]) -> Result<(Vec<f64>, usize), ParseError> {
    let values: Vec<f64> = tokens.iter().map_while(|t| t.parse::<f64>().ok()).collect();
    if values.len() < MIN_JOINT_VALUES {
        return Err(ParseError::BadSegment {
            segment,
            problem: format!(
                "{} values, at least {MIN_JOINT_VALUES} needed",
                values.len()
            ),
        });
    }
    if let Some(axis) = values.iter().position(|v| !v.is_finite()) {
        return Err(ParseError::BadSegment {
            segment,
            problem: format!("axis {} is not finite", axis + 1),
        });
    }
    let used = values.len();
    Ok((values, used))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A STATUS as the controller sends it (layout per CRI V17: every segment, fixed order).
    const STATUS: &str = "CRISTART 1234 STATUS MODE joint \
POSJOINTSETPOINT 1.00 2.00 3.00 4.00 5.00 6.00 7.00 8.00 9.00 0.00 0.00 0.00 0.00 0.00 0.00 0.00 \
POSJOINTCURRENT 1.50 -2.25 3.00 4.00 5.00 6.00 7.00 8.00 9.00 0.00 0.00 0.00 0.00 0.00 0.00 0.00 \
POSCARTROBOT 10.0 20.0 30.0 0.00 90.00 0.00 POSCARTPLATTFORM 0.0 0.0 0.0 OVERRIDE 80.0 \
DIN 0000000000000FF00 DOUT 0000000000000FF00 ESTOP 3 SUPPLY 23000 CURRENTALL 2600 \
CURRENTJOINTS 10 20 30 40 50 60 70 80 90 100 110 120 130 140 150 160 \
ERROR NoError 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 KINSTATE 0 CRIEND";

    #[test]
    fn counter_runs_from_1_to_9999_and_wraps() {
        let mut c = Counter::default();
        assert_eq!(c.next_value(), 1);
        assert_eq!(c.next_value(), 2);
        let mut c = Counter(9998);
        assert_eq!(c.next_value(), 9998);
        assert_eq!(c.next_value(), 9999);
        assert_eq!(c.next_value(), 1);
    }

    #[test]
    fn builds_commands() {
        assert_eq!(
            frame(7, &Command::Connect.body()),
            "CRISTART 7 CMD Connect CRIEND\n"
        );
        assert_eq!(Command::Reset.body(), "CMD Reset");
        assert_eq!(Command::Enable.body(), "CMD Enable");
        assert_eq!(Command::Disable.body(), "CMD Disable");
        assert_eq!(Command::SetActive(true).body(), "CMD SetActive true");
        assert_eq!(Command::MotionTypeJoint.body(), "CMD MotionTypeJoint");
        assert_eq!(Command::MoveStop.body(), "CMD Move Stop");
        let mv = Command::move_joint(&[10.0, -20.5, 30.0, 0.0, 45.0, 90.0], 50.0).unwrap();
        assert_eq!(
            mv.body(),
            "CMD Move Joint 10.000 -20.500 30.000 0.000 45.000 90.000 0.000 0.000 0.000 50.0"
        );
        assert_eq!(
            Command::move_joint(&[0.0; 10], 50.0),
            Err(BuildError::TooManyAxes(10))
        );
        assert_eq!(
            Command::move_joint(&[0.0, f64::NAN], 50.0),
            Err(BuildError::NotFinite { axis: 1 })
        );
        assert_eq!(
            Command::move_joint(&[0.0], 0.0),
            Err(BuildError::Velocity(0.0))
        );
    }

    #[test]
    fn alive_jog_has_nine_clamped_values() {
        assert_eq!(
            alive_jog(&[12.5, -150.0, f64::NAN, -0.0, -0.00001, 100.0]),
            "ALIVEJOG 12.5000 -100.0000 0.0000 0.0000 0.0000 100.0000 0.0000 0.0000 0.0000"
        );
        assert_eq!(alive_jog(&[]), format!("ALIVEJOG{}", " 0.0000".repeat(9)));
    }

    #[test]
    fn parses_a_full_status() {
        let frame = parse_frame(STATUS).unwrap();
        assert_eq!(frame.counter, 1234);
        let Message::Status(s) = frame.message else {
            panic!("not a status: {frame:?}");
        };
        assert_eq!(s.mode, Some(Mode::Joint));
        let current = s.joints_current_deg.unwrap();
        assert_eq!(current.len(), 16);
        assert_eq!(&current[..2], &[1.5, -2.25]);
        assert_eq!(s.joints_setpoint_deg.unwrap()[5], 6.0);
        assert_eq!(s.override_percent, Some(80.0));
        let estop = s.estop.unwrap();
        assert!(!estop.active());
        assert!(estop.main_relay());
        let error = s.error.unwrap();
        assert!(!error.is_error());
        assert_eq!(error.axes.len(), 16);
        assert_eq!(s.kinstate, Some(KinState(0)));
    }

    #[test]
    fn status_segments_in_any_order_and_unknown_ones_skipped() {
        let text = "CRISTART 5 STATUS FRAMEROBOT MyFrame 1 2 3 4 5 6 KINSTATE 13 \
                    ERROR Lag 0 16 0 0 0 0 ESTOP 0 UNKNOWNSEGMENT 1 2 MODE cartbase CRIEND";
        let Message::Status(s) = parse_frame(text).unwrap().message else {
            panic!()
        };
        assert_eq!(s.mode, Some(Mode::CartBase));
        assert_eq!(s.kinstate, Some(KinState(13)));
        assert!(s.kinstate.unwrap().blocks_motion());
        assert!(s.estop.unwrap().active());
        let error = s.error.unwrap();
        assert!(error.is_error());
        assert_eq!(error.describe(), "Lag (A2: position lag)");
        assert!(s.joints_current_deg.is_none());
    }

    #[test]
    fn error_summaries_for_no_error() {
        for summary in ["NoError", "no_error", "NOERROR"] {
            let e = ErrorState {
                summary: summary.into(),
                axes: vec![AxisErrors(0); 6],
            };
            assert!(!e.is_error(), "{summary}");
        }
        let bits = ErrorState {
            summary: "NoError".into(),
            axes: vec![AxisErrors(0), AxisErrors(0b101)],
        };
        assert!(bits.is_error());
        assert_eq!(
            bits.describe(),
            "NoError (A2: over temperature, motor not enabled)"
        );
        assert!(!KinState(23).blocks_motion());
        assert!(KinState(99).blocks_motion());
        assert_eq!(KinState(99).to_string(), "99 (motion not allowed)");
    }

    #[test]
    fn parses_acks_errors_exec_and_unknown() {
        let msg = |t: &str| parse_frame(t).unwrap().message;
        assert_eq!(
            msg("CRISTART 1 CMDACK 42 CRIEND"),
            Message::CmdAck { counter: 42 }
        );
        assert_eq!(
            msg("CRISTART 2 CMDERROR 43 drives not ready CRIEND"),
            Message::CmdError {
                counter: Some(43),
                reason: "drives not ready".into()
            }
        );
        assert_eq!(
            msg("CRISTART 3 CMDERROR unknown command CRIEND"),
            Message::CmdError {
                counter: None,
                reason: "unknown command".into()
            }
        );
        assert_eq!(msg("CRISTART 4 EXECACK CRIEND"), Message::ExecAck);
        assert_eq!(msg("CRISTART 5 EXECEND CRIEND"), Message::ExecEnd);
        assert_eq!(
            msg("CRISTART 6 EXECERROR joint limit CRIEND"),
            Message::ExecError("joint limit".into())
        );
        assert_eq!(
            msg("CRISTART 7 RUNSTATE MAIN a.xml a.xml 12 3 0 2 CRIEND"),
            Message::Unknown {
                kind: "RUNSTATE".into(),
                body: "MAIN a.xml a.xml 12 3 0 2".into()
            }
        );
    }

    #[test]
    fn malformed_frames_are_errors_not_panics() {
        let bad = [
            "",
            "CRIEND",
            "CRISTART",
            "CRISTART CRIEND",
            "CRISTART x STATUS CRIEND",
            "CRISTART 99999 STATUS CRIEND",
            "CRISTART 1 CRIEND",
            "CRISTART 1 CMDACK CRIEND",
            "CRISTART 1 CMDACK x CRIEND",
            "CRISTART 1 STATUS MODE CRIEND",
            "CRISTART 1 STATUS POSJOINTCURRENT 1 2 3 CRIEND",
            "CRISTART 1 STATUS POSJOINTCURRENT 1 2 3 4 5 inf CRIEND",
            "CRISTART 1 STATUS ESTOP -1 CRIEND",
            "CRISTART 1 STATUS OVERRIDE nan CRIEND",
            "CRISTART 1 STATUS KINSTATE x CRIEND",
            "CRISTART 1 STATUS ERROR CRIEND",
            "CRISTART 1 STATUS",
        ];
        for text in bad {
            assert!(parse_frame(text).is_err(), "{text:?} parsed");
        }
        // Garbage that still has the frame keywords parses as far as it can.
        assert!(parse_frame("CRISTART 1 \u{fffd}\u{0} CRIEND").is_ok());
    }

    #[test]
    fn splitter_finds_frames_split_anywhere() {
        let stream = format!(
            "junk{}CRISTART 2 CMDACK 5 CRIEND\nCRISTART 3 EXECEND\nCRIEND",
            STATUS
        );
        let bytes = stream.as_bytes();
        // Every split point, and byte-by-byte.
        for split in 0..bytes.len() {
            let mut s = FrameSplitter::default();
            s.push(&bytes[..split]);
            let mut frames = Vec::new();
            while let Some(f) = s.next_frame() {
                frames.push(f);
            }
            s.push(&bytes[split..]);
            while let Some(f) = s.next_frame() {
                frames.push(f);
            }
            assert_eq!(frames.len(), 3, "split at {split}: {frames:?}");
            assert_eq!(frames[0], STATUS);
            assert!(matches!(
                parse_frame(&frames[2]).unwrap().message,
                Message::ExecEnd
            ));
        }
        let mut s = FrameSplitter::default();
        let mut n = 0;
        for b in bytes {
            s.push(&[*b]);
            while s.next_frame().is_some() {
                n += 1;
            }
        }
        assert_eq!(n, 3);
        assert_eq!(s.dropped_bytes(), ("junk".len() + "\n".len()) as u64);
    }

    #[test]
    fn splitter_drops_truncated_and_oversized_frames() {
        let mut s = FrameSplitter::default();
        s.push(b"CRISTART 1 STATUS MODE jo CRISTART 2 CMDACK 1 CRIEND");
        assert_eq!(s.next_frame().unwrap(), "CRISTART 2 CMDACK 1 CRIEND");
        assert!(s.next_frame().is_none());
        // CRIEND glued to a value is not the end keyword.
        s.push(b"CRISTART 3 MESSAGE xCRIEND y CRIEND");
        assert_eq!(
            s.next_frame().unwrap(),
            "CRISTART 3 MESSAGE xCRIEND y CRIEND"
        );
        s.push(b"CRISTART 4 STATUS ");
        s.push(&vec![b'1'; MAX_FRAME_BYTES]);
        assert!(s.next_frame().is_none());
        s.push(b" CRIEND CRISTART 5 EXECACK CRIEND");
        assert_eq!(s.next_frame().unwrap(), "CRISTART 5 EXECACK CRIEND");
    }
}
