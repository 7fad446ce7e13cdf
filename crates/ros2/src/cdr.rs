//! CDR encoding and decoding of the two ROS 2 messages the arm client needs:
//! `trajectory_msgs/msg/JointTrajectory` (what a joint_trajectory_controller takes) and
//! `sensor_msgs/msg/JointState` (what `/joint_states` carries).
//!
//! The format is plain CDR (XCDR1) little-endian, as rmw_zenoh_cpp sends it (it serialises with
//! Fast-CDR; rmw_zenoh `rmw_zenoh_cpp/src/detail/rmw_publisher_data.cpp`):
//! - a 4-byte encapsulation header `00 01 00 00` (representation CDR_LE, options 0), then
//! - the fields in declaration order, each primitive aligned to its own size (4 for `int32`,
//!   `uint32` and lengths, 8 for `float64`) counted from the first byte *after* the header;
//! - a string is a `uint32` length that counts the terminating NUL, the UTF-8 bytes, the NUL;
//! - a sequence is a `uint32` element count and the elements; an empty `float64[]` adds no
//!   padding (padding goes before an element, and there is none);
//! - a nested message has no alignment of its own: its first field aligns.
//!
//! The byte layout is checked both ways against `rosbags`' serialiser for the real message
//! definitions in `crates/ros2/tests/ros2_arm.rs`. Decoding never panics: short, truncated or
//! inconsistent input is a [`CdrError`], and a length is checked against the bytes left before
//! anything is allocated for it.

use thiserror::Error;

/// The encapsulation header of a little-endian plain CDR payload.
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why bytes did not decode as the expected message.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrError {
    #[error("payload of {0} bytes is shorter than the 4-byte encapsulation header")]
    NoHeader(usize),
    #[error(
        "encapsulation {0:02x} {1:02x} is not little-endian plain CDR (00 01); big-endian and XCDR2 are not supported"
    )]
    Encapsulation(u8, u8),
    #[error("{field}: needs {need} bytes at body offset {offset}, only {left} left")]
    Truncated {
        field: &'static str,
        offset: usize,
        need: usize,
        left: usize,
    },
    #[error("{field}: string at body offset {offset} does not end with NUL")]
    Unterminated { field: &'static str, offset: usize },
    #[error("{field}: string at body offset {offset} is not UTF-8")]
    NotUtf8 { field: &'static str, offset: usize },
    #[error("{0} bytes left over after the message (more than alignment padding)")]
    Trailing(usize),
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch of the clock the stamp is on.
    pub fn as_nanos(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

impl Duration {
    /// The duration in seconds.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

impl From<std::time::Duration> for Duration {
    /// Saturates at `i32::MAX` seconds (68 years).
    fn from(d: std::time::Duration) -> Self {
        Self {
            sec: i32::try_from(d.as_secs()).unwrap_or(i32::MAX),
            nanosec: d.subsec_nanos(),
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointTrajectoryPoint {
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    pub accelerations: Vec<f64>,
    pub effort: Vec<f64>,
    pub time_from_start: Duration,
}

/// `trajectory_msgs/msg/JointTrajectory`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointTrajectory {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub points: Vec<JointTrajectoryPoint>,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl JointTrajectory {
    /// The CDR payload, header included.
    pub fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(&self.header);
        w.strings(&self.joint_names);
        w.u32(len_u32(self.points.len()));
        for p in &self.points {
            w.f64s(&p.positions);
            w.f64s(&p.velocities);
            w.f64s(&p.accelerations);
            w.f64s(&p.effort);
            w.i32(p.time_from_start.sec);
            w.u32(p.time_from_start.nanosec);
        }
        w.finish()
    }

    /// Decodes a CDR payload (header included).
    pub fn from_cdr(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let header = r.header()?;
        let joint_names = r.strings("joint_names")?;
        // A point takes at least 4 counts and a duration: 24 bytes.
        let n = r.count("points", 24)?;
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            points.push(JointTrajectoryPoint {
                positions: r.f64s("points.positions")?,
                velocities: r.f64s("points.velocities")?,
                accelerations: r.f64s("points.accelerations")?,
                effort: r.f64s("points.effort")?,
                time_from_start: Duration {
                    sec: r.i32("points.time_from_start.sec")?,
                    nanosec: r.u32("points.time_from_start.nanosec")?,
                },
            });
        }
        r.finish()?;
        Ok(Self {
            header,
            joint_names,
            points,
        })
    }
}

impl JointState {
    /// The CDR payload, header included.
    pub fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(&self.header);
        w.strings(&self.name);
        w.f64s(&self.position);
        w.f64s(&self.velocity);
        w.f64s(&self.effort);
        w.finish()
    }

    /// Decodes a CDR payload (header included).
    pub fn from_cdr(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let message = Self {
            header: r.header()?,
            name: r.strings("name")?,
            position: r.f64s("position")?,
            velocity: r.f64s("velocity")?,
            effort: r.f64s("effort")?,
        };
        r.finish()?;
        Ok(message)
    }
}

/// A sequence longer than `u32::MAX` cannot be put in CDR; no joint list comes near that.
fn len_u32(len: usize) -> u32 {
    u32::try_from(len).expect("a CDR sequence or string holds at most u32::MAX elements")
}

pub(crate) struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    pub(crate) fn new() -> Self {
        Self {
            buf: ENCAPSULATION_CDR_LE.to_vec(),
        }
    }

    /// Pads with zeros so the next write starts at a multiple of `n` from the body's start.
    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - ENCAPSULATION_CDR_LE.len();
        let pad = (n - offset % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub(crate) fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn string(&mut self, s: &str) {
        self.u32(len_u32(s.len() + 1));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    pub(crate) fn strings(&mut self, v: &[String]) {
        self.u32(len_u32(v.len()));
        for s in v {
            self.string(s);
        }
    }

    pub(crate) fn f64s(&mut self, v: &[f64]) {
        self.u32(len_u32(v.len()));
        for x in v {
            self.align(8);
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }

    pub(crate) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub(crate) fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A fixed-size array (`float64[9]`): the elements, no length.
    pub(crate) fn f64_array(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }

    /// A `uint8[]`: the count, then the bytes as they are.
    pub(crate) fn bytes(&mut self, v: &[u8]) {
        self.u32(len_u32(v.len()));
        self.buf.extend_from_slice(v);
    }

    pub(crate) fn header(&mut self, h: &Header) {
        self.i32(h.stamp.sec);
        self.u32(h.stamp.nanosec);
        self.string(&h.frame_id);
    }

    pub(crate) fn finish(self) -> Vec<u8> {
        self.buf
    }
}

struct Reader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        if bytes.len() < ENCAPSULATION_CDR_LE.len() {
            return Err(CdrError::NoHeader(bytes.len()));
        }
        // Byte 0 is always 0; byte 1 is the representation (0x01 = CDR_LE); bytes 2-3 are
        // options, which plain CDR leaves at 0 and a reader ignores.
        if bytes[0] != 0x00 || bytes[1] != 0x01 {
            return Err(CdrError::Encapsulation(bytes[0], bytes[1]));
        }
        Ok(Self {
            body: &bytes[ENCAPSULATION_CDR_LE.len()..],
            pos: 0,
        })
    }

    fn left(&self) -> usize {
        self.body.len() - self.pos
    }

    fn take(&mut self, field: &'static str, align: usize, n: usize) -> Result<&'a [u8], CdrError> {
        let pad = (align - self.pos % align) % align;
        let need = pad + n;
        if need > self.left() {
            return Err(CdrError::Truncated {
                field,
                offset: self.pos,
                need,
                left: self.left(),
            });
        }
        let start = self.pos + pad;
        self.pos = start + n;
        Ok(&self.body[start..start + n])
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        let b = self.take(field, 4, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        let b = self.take(field, 4, 4)?;
        Ok(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        let b = self.take(field, 8, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }

    /// A sequence count, refused when even `min_size` bytes per element cannot fit in what is
    /// left (so a corrupt count never allocates).
    fn count(&mut self, field: &'static str, min_size: usize) -> Result<usize, CdrError> {
        let offset = self.pos;
        let n = self.u32(field)? as usize;
        let need = n.saturating_mul(min_size);
        if need > self.left() {
            return Err(CdrError::Truncated {
                field,
                offset,
                need,
                left: self.left(),
            });
        }
        Ok(n)
    }

    fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let offset = self.pos;
        let len = self.u32(field)? as usize;
        // A length of 0 is not what Fast-CDR writes for "" (it writes 1 and a NUL), but some
        // writers do; take it as the empty string.
        if len == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(field, 1, len)?;
        let (text, nul) = bytes.split_at(len - 1);
        if nul != [0] {
            return Err(CdrError::Unterminated { field, offset });
        }
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::NotUtf8 { field, offset })
    }

    fn strings(&mut self, field: &'static str) -> Result<Vec<String>, CdrError> {
        // Each string takes at least its 4-byte length.
        let n = self.count(field, 4)?;
        (0..n).map(|_| self.string(field)).collect()
    }

    fn f64s(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.count(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }

    fn header(&mut self) -> Result<Header, CdrError> {
        Ok(Header {
            stamp: Time {
                sec: self.i32("header.stamp.sec")?,
                nanosec: self.u32("header.stamp.nanosec")?,
            },
            frame_id: self.string("header.frame_id")?,
        })
    }

    /// Up to 7 bytes may follow the last field (a writer that pads the end to 8); more means
    /// the bytes were not this message.
    fn finish(self) -> Result<(), CdrError> {
        match self.left() {
            0..=7 => Ok(()),
            n => Err(CdrError::Trailing(n)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_trajectory() -> JointTrajectory {
        JointTrajectory {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 345,
                },
                frame_id: "base_link".into(),
            },
            joint_names: vec!["joint_1".into(), "j2".into()],
            points: vec![
                JointTrajectoryPoint {
                    positions: vec![0.5, -1.25],
                    velocities: vec![],
                    accelerations: vec![],
                    effort: vec![],
                    time_from_start: Duration {
                        sec: 1,
                        nanosec: 500_000_000,
                    },
                },
                JointTrajectoryPoint {
                    positions: vec![1.0, 2.0],
                    velocities: vec![0.0, 0.0],
                    accelerations: vec![],
                    effort: vec![3.0],
                    time_from_start: Duration { sec: 3, nanosec: 0 },
                },
            ],
        }
    }

    #[test]
    fn joint_state_layout_byte_for_byte() {
        // name = ["j1"], one position, no velocity, one effort: the empty velocity adds no
        // padding, so effort's count sits right after it (body offset 44, not 48).
        let m = JointState {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "a".into(),
            },
            name: vec!["j1".into()],
            position: vec![1.0],
            velocity: vec![],
            effort: vec![3.0],
        };
        let expected: Vec<u8> = [
            &[0x00, 0x01, 0x00, 0x00][..],               // encapsulation
            &[1, 0, 0, 0, 2, 0, 0, 0],                   // stamp
            &[2, 0, 0, 0, b'a', 0, 0, 0],                // frame_id "a" + NUL + 2 pad
            &[1, 0, 0, 0, 3, 0, 0, 0, b'j', b'1', 0, 0], // name: 1 string "j1" + NUL + 1 pad
            &[1, 0, 0, 0], // position count 1 at 28: the f64 at 32 needs no pad
            &1.0f64.to_le_bytes(),
            &[0, 0, 0, 0], // velocity: empty
            &[1, 0, 0, 0], // effort count at offset 44, already 4-aligned
            &3.0f64.to_le_bytes(),
        ]
        .concat();
        assert_eq!(m.to_cdr(), expected);
        assert_eq!(JointState::from_cdr(&expected).unwrap(), m);
    }

    #[test]
    fn trajectory_round_trips() {
        let t = sample_trajectory();
        assert_eq!(JointTrajectory::from_cdr(&t.to_cdr()).unwrap(), t);
        let empty = JointTrajectory::default();
        assert_eq!(JointTrajectory::from_cdr(&empty.to_cdr()).unwrap(), empty);
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let bytes = sample_trajectory().to_cdr();
        for n in 0..bytes.len() {
            assert!(
                JointTrajectory::from_cdr(&bytes[..n]).is_err(),
                "{n} bytes decoded"
            );
        }
        let bytes = JointState {
            name: vec!["a".into(); 3],
            position: vec![1.0; 3],
            ..Default::default()
        }
        .to_cdr();
        for n in 0..bytes.len() {
            assert!(JointState::from_cdr(&bytes[..n]).is_err(), "{n} bytes");
        }
    }

    #[test]
    fn corrupt_bytes_never_panic() {
        // Flip every byte of a valid payload through a few values: decoding may succeed or
        // fail, but must return.
        let bytes = sample_trajectory().to_cdr();
        for i in 0..bytes.len() {
            for v in [0x00, 0x01, 0x7f, 0x80, 0xff] {
                let mut b = bytes.clone();
                b[i] = v;
                let _ = JointTrajectory::from_cdr(&b);
                let _ = JointState::from_cdr(&b);
            }
        }
    }

    #[test]
    fn bad_inputs_are_named() {
        assert_eq!(JointState::from_cdr(&[0, 1]), Err(CdrError::NoHeader(2)));
        assert_eq!(
            JointState::from_cdr(&[0, 0, 0, 0]),
            Err(CdrError::Encapsulation(0, 0))
        );
        // A count of 2^32-1 strings with 4 bytes left: refused before allocating.
        let mut b = ENCAPSULATION_CDR_LE.to_vec();
        b.extend_from_slice(&[0; 8]); // stamp
        b.extend_from_slice(&[1, 0, 0, 0, 0, 0, 0, 0]); // frame_id "" + 3 pad
        b.extend_from_slice(&[0xff; 4]);
        let err = JointState::from_cdr(&b).unwrap_err();
        assert!(
            matches!(err, CdrError::Truncated { field: "name", .. }),
            "{err}"
        );
        // A string whose last byte is not NUL.
        let mut b = ENCAPSULATION_CDR_LE.to_vec();
        b.extend_from_slice(&[0; 8]);
        b.extend_from_slice(&[2, 0, 0, 0, b'a', b'b']);
        assert_eq!(
            JointState::from_cdr(&b),
            Err(CdrError::Unterminated {
                field: "header.frame_id",
                offset: 8
            })
        );
        // A JointTrajectory is not a JointState: too much is left over.
        let t = sample_trajectory().to_cdr();
        assert!(JointState::from_cdr(&t).is_err());
    }

    #[test]
    fn durations_convert() {
        let d = Duration::from(std::time::Duration::from_millis(2500));
        assert_eq!(
            d,
            Duration {
                sec: 2,
                nanosec: 500_000_000
            }
        );
        assert_eq!(d.as_secs_f64(), 2.5);
        assert_eq!(Time { sec: 2, nanosec: 5 }.as_nanos(), 2_000_000_005);
    }
}
