//! Serial robot models as a URDF describes them: revolute joints with origins, axes,
//! limits and speed limits; forward kinematics, joint frames and limit checks; the
//! built-in CPR Mover6 (the model a cell file names comes from [`crate::source`]).
//!
//! # CPR Mover6
//!
//! [`RobotModel::mover6`] is built from CPR's own description in
//! `CPR-Robots/cpr_robot`:
//!
//! * geometry from `robots/CPRMover6.urdf.xacro` (checked verbatim): joint
//!   origins joint1 xyz (0, 0, 0.130), joint2 (0, 0, 0.0625), joint3
//!   (0, 0, 0.190) with rpy (0, π/2, 0), joint4 (-0.06, 0, 0), joint5
//!   (0, 0, 0.290), joint6 (0, 0, 0.055); axes -z, y, y, z, y, z. The URDF
//!   has no fixed link past `link6`, so the flange is joint6's frame
//!   (`t_last_flange` = identity); the `Joint6.dae` mesh spans z ∈ [-6.6, 0]
//!   mm in that frame, i.e. the frame sits on the flange face.
//! * limits and speeds from `src/CPRMover6.cpp` (the ROS driver that
//!   publishes joint states in this URDF's convention) and, identically,
//!   from CPRog's `robots/CPRMover6/CPR_Mover6.xml` `SoftwareMinMax` /
//!   `JointVelocities`: A1 ±130°, A2 -50/+60°, A3 -110/+75°, A4 ±140°,
//!   A5 -70/+60°, A6 ±120°; 30, 30, 30, 30, 40, 100 °/s. The driver applies
//!   these degree limits to the very joint positions it publishes for the
//!   URDF, so they are used here as URDF joint limits unchanged.
//!
//! Differences noted in the CPR sources: the URDF declares every joint
//! `continuous` with `velocity="30"` (no limits, one speed for all). CPRog's
//! own kinematic model (`StandardSixAxisPlus`: lz0 130, lz1 62.5, lx2 190,
//! lz3 60, lx4 290, lx6 75 mm) matches the URDF except `lx6 = 75 mm` from the
//! wrist to its tool point where the URDF has 55 mm to the flange; its
//! `ManufacturerJointConfig` has every `AnDir = 1` and `A3Offset = 90°`, an
//! offset of CPRog's own A3 zero inside its kinematic model. The ROS driver
//! applies the same degree limits with no offset to the URDF joint angles
//! (at URDF q = 0 the upper arm is vertical and the forearm and flange point
//! along base +x), so this model follows the URDF for angles and lengths.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use thiserror::Error;

/// Errors from evaluating a model at joint angles.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum KinematicsError {
    /// `q` does not have one value per joint.
    #[error("expected {expected} joint values, got {actual}")]
    WrongLength {
        /// The model's number of joints.
        expected: usize,
        /// The number of values given.
        actual: usize,
    },
    /// A joint value is NaN or infinite.
    #[error("joint {index} value {value} is not finite")]
    NonFinite {
        /// Joint index (0-based).
        index: usize,
        /// The offending value.
        value: f64,
    },
}

/// The first joint limit a configuration violates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// Joint index (0-based).
    pub joint: usize,
    /// The joint value (rad).
    pub value: f64,
    /// The joint's lower limit (rad).
    pub lower: f64,
    /// The joint's upper limit (rad).
    pub upper: f64,
}

impl std::fmt::Display for LimitViolation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "joint {} at {:.2} deg is outside its limits [{:.2}, {:.2}] deg",
            self.joint + 1,
            self.value.to_degrees(),
            self.lower.to_degrees(),
            self.upper.to_degrees()
        )
    }
}

/// One revolute joint, as a URDF `<joint type="revolute">`.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    /// Joint name (URDF `name`).
    pub name: String,
    /// Pose of this joint's frame in the previous joint's frame at zero angle
    /// (URDF `<origin xyz rpy>`; for the first joint, in the base frame).
    pub origin: Isometry3<f64>,
    /// Rotation axis in this joint's frame (URDF `<axis>`).
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit (rad).
    pub lower: f64,
    /// Upper position limit (rad).
    pub upper: f64,
    /// Speed limit (rad/s).
    pub max_velocity: f64,
}

impl JointSpec {
    /// Pose of this joint's (child link's) frame in the parent frame at angle `q`.
    pub fn transform(&self, q: f64) -> Isometry3<f64> {
        self.origin * UnitQuaternion::from_axis_angle(&self.axis, q)
    }

    /// Whether `q` lies within `[lower, upper]`.
    pub fn within_limits(&self, q: f64) -> bool {
        (self.lower..=self.upper).contains(&q)
    }
}

/// A serial chain of revolute joints from the robot base to its flange.
#[derive(Debug, Clone)]
pub struct RobotModel {
    /// Model name (URDF `<robot name>`).
    pub name: String,
    /// Joints from the base outward.
    pub joints: Vec<JointSpec>,
    /// Fixed pose of the flange in the last joint's frame.
    pub t_last_flange: Isometry3<f64>,
}

fn deg(d: f64) -> f64 {
    d.to_radians()
}

impl RobotModel {
    /// The CPR Mover6 (see the module docs for sources and conventions).
    pub fn mover6() -> Self {
        let joint = |name: &str,
                     xyz: [f64; 3],
                     rpy: [f64; 3],
                     axis: Vector3<f64>,
                     (lower, upper): (f64, f64),
                     speed: f64| JointSpec {
            name: name.to_owned(),
            origin: Isometry3::from_parts(
                Translation3::new(xyz[0], xyz[1], xyz[2]),
                UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
            ),
            axis: Unit::new_normalize(axis),
            lower: deg(lower),
            upper: deg(upper),
            max_velocity: deg(speed),
        };
        let z0 = [0.0; 3];
        let half_pi = std::f64::consts::FRAC_PI_2;
        Self {
            name: "CPRMover6".to_owned(),
            joints: vec![
                joint(
                    "joint1",
                    [0.0, 0.0, 0.130],
                    z0,
                    -Vector3::z(),
                    (-130.0, 130.0),
                    30.0,
                ),
                joint(
                    "joint2",
                    [0.0, 0.0, 0.0625],
                    z0,
                    Vector3::y(),
                    (-50.0, 60.0),
                    30.0,
                ),
                joint(
                    "joint3",
                    [0.0, 0.0, 0.190],
                    [0.0, half_pi, 0.0],
                    Vector3::y(),
                    (-110.0, 75.0),
                    30.0,
                ),
                joint(
                    "joint4",
                    [-0.06, 0.0, 0.0],
                    z0,
                    Vector3::z(),
                    (-140.0, 140.0),
                    30.0,
                ),
                joint(
                    "joint5",
                    [0.0, 0.0, 0.290],
                    z0,
                    Vector3::y(),
                    (-70.0, 60.0),
                    40.0,
                ),
                joint(
                    "joint6",
                    [0.0, 0.0, 0.055],
                    z0,
                    Vector3::z(),
                    (-120.0, 120.0),
                    100.0,
                ),
            ],
            t_last_flange: Isometry3::identity(),
        }
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Checks that `q` has one finite value per joint.
    pub fn check_len(&self, q: &[f64]) -> Result<(), KinematicsError> {
        if q.len() != self.dof() {
            return Err(KinematicsError::WrongLength {
                expected: self.dof(),
                actual: q.len(),
            });
        }
        match q.iter().position(|v| !v.is_finite()) {
            Some(index) => Err(KinematicsError::NonFinite {
                index,
                value: q[index],
            }),
            None => Ok(()),
        }
    }

    /// `T_base_flange` at joint angles `q`.
    pub fn forward(&self, q: &[f64]) -> Result<Isometry3<f64>, KinematicsError> {
        self.check_len(q)?;
        let last = self
            .joints
            .iter()
            .zip(q)
            .fold(Isometry3::identity(), |t, (j, &qi)| t * j.transform(qi));
        Ok(last * self.t_last_flange)
    }

    /// Poses in the base frame of the base (index 0, identity) and of every
    /// joint's frame at `q` (index `i + 1` for joint `i`), `dof + 1` in all.
    /// The flange is `frames[dof] * t_last_flange`, equal to [`Self::forward`].
    pub fn joint_frames(&self, q: &[f64]) -> Result<Vec<Isometry3<f64>>, KinematicsError> {
        self.check_len(q)?;
        let mut frames = Vec::with_capacity(self.dof() + 1);
        self.joint_frames_into(q, &mut frames);
        Ok(frames)
    }

    /// [`Self::joint_frames`] into a reused buffer, without length checks
    /// (callers have checked `q`); returns `T_base_flange`.
    pub(crate) fn joint_frames_into(
        &self,
        q: &[f64],
        frames: &mut Vec<Isometry3<f64>>,
    ) -> Isometry3<f64> {
        frames.clear();
        let mut t = Isometry3::identity();
        frames.push(t);
        for (j, &qi) in self.joints.iter().zip(q) {
            t *= j.transform(qi);
            frames.push(t);
        }
        t * self.t_last_flange
    }

    /// The first joint whose limits `q` violates (values outside
    /// `[lower, upper]`, or NaN). Extra or missing values are not checked:
    /// use [`Self::check_len`] for that.
    pub fn limit_violation(&self, q: &[f64]) -> Option<LimitViolation> {
        self.joints
            .iter()
            .zip(q)
            .enumerate()
            .find(|(_, (j, qi))| !j.within_limits(**qi))
            .map(|(joint, (j, &value))| LimitViolation {
                joint,
                value,
                lower: j.lower,
                upper: j.upper,
            })
    }

    /// Clamps each value of `q` into its joint's limits.
    pub fn clamp_to_limits(&self, q: &mut [f64]) {
        for (j, qi) in self.joints.iter().zip(q.iter_mut()) {
            *qi = qi.clamp(j.lower, j.upper);
        }
    }

    /// Index of the shoulder joint: the first whose axis is horizontal
    /// (perpendicular to base z) at q = 0; the first joint if none is.
    fn shoulder_index(&self) -> usize {
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            t *= j.origin;
            let axis = t.rotation * j.axis.into_inner();
            if axis.z.abs() < 1e-9 {
                return i;
            }
        }
        0
    }

    /// Position in the base frame of the shoulder: the origin of the first
    /// joint whose axis is horizontal at q = 0 (joint2 for the Mover6). It
    /// does not move with the joints before it when their axes pass through
    /// it, as joint1's does on the Mover6.
    pub fn shoulder(&self) -> Point3<f64> {
        let i = self.shoulder_index();
        let t = self.joints[..=i]
            .iter()
            .fold(Isometry3::identity(), |t, j| t * j.origin);
        Point3::from(t.translation.vector)
    }

    /// Largest possible distance from [`Self::shoulder`] to the flange origin,
    /// ignoring limits and self-collision: the sum of the chain's link lengths
    /// after the shoulder. A link runs from one joint to the next joint whose
    /// rotation moves the points beyond it; offsets along a joint's own axis
    /// (the Mover6's joint4: -0.06 m across, then 0.29 m along its axis)
    /// merge into one rigid link. Mover6: 0.190 + √(0.06² + 0.29²) + 0.055
    /// ≈ 0.5411 m.
    pub fn max_reach(&self) -> f64 {
        let first = self.shoulder_index();
        let mut total = 0.0;
        // The current link: vector from its start point to the current joint's
        // origin, and the current frame's orientation, both in the start frame.
        let mut link = Vector3::zeros();
        let mut rot = UnitQuaternion::identity();
        // Whether a joint inside the current link has been merged into it.
        let mut merged = false;
        let next_origins = self.joints[first + 1..]
            .iter()
            .map(|j| j.origin)
            .chain(std::iter::once(self.t_last_flange));
        for (joint, next) in self.joints[first..].iter().zip(next_origins) {
            let offset = next.translation.vector;
            let along_axis = joint.axis.cross(&offset).norm() <= 1e-9;
            if link == Vector3::zeros() {
                // This joint starts the link: it turns all of it rigidly.
            } else if along_axis && !merged {
                merged = true;
            } else {
                total += link.norm();
                link = Vector3::zeros();
                rot = UnitQuaternion::identity();
                merged = false;
            }
            link += rot * offset;
            rot *= next.rotation;
        }
        total + link.norm()
    }

    /// A configuration drawn uniformly within every joint's limits.
    pub fn random_configuration(&self, rng: &mut impl rand::Rng) -> Vec<f64> {
        self.joints
            .iter()
            .map(|j| rng.random_range(j.lower..=j.upper))
            .collect()
    }

    /// A safe mid-range configuration: the middle of every joint's limits.
    pub fn home(&self) -> Vec<f64> {
        self.joints
            .iter()
            .map(|j| 0.5 * (j.lower + j.upper))
            .collect()
    }

    /// The model of an arm that differs from this one: joint `i` reads `zero_offsets[i]` (rad)
    /// less than its true angle, and its origin offset from the previous joint is
    /// `length_errors[i]` (m) longer along itself (a joint at its parent's origin keeps it).
    /// So `perturbed.forward(q)` is where this arm's flange truly is when it reports `q`.
    pub fn perturbed(
        &self,
        zero_offsets: &[f64],
        length_errors: &[f64],
    ) -> Result<Self, KinematicsError> {
        self.check_len(zero_offsets)?;
        self.check_len(length_errors)?;
        let joints = self
            .joints
            .iter()
            .zip(zero_offsets.iter().zip(length_errors))
            .map(|(j, (&offset, &error))| {
                let t = j.origin.translation.vector;
                let length = t.norm();
                let translation = if length > 0.0 {
                    t * ((length + error) / length)
                } else {
                    t
                };
                JointSpec {
                    origin: Isometry3::from_parts(
                        translation.into(),
                        j.origin.rotation * UnitQuaternion::from_axis_angle(&j.axis, offset),
                    ),
                    ..j.clone()
                }
            })
            .collect();
        Ok(Self {
            joints,
            ..self.clone()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix4, Rotation3};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn trans(x: f64, y: f64, z: f64) -> Matrix4<f64> {
        Matrix4::new(
            1.0, 0.0, 0.0, x, //
            0.0, 1.0, 0.0, y, //
            0.0, 0.0, 1.0, z, //
            0.0, 0.0, 0.0, 1.0,
        )
    }

    fn rot_y(a: f64) -> Matrix4<f64> {
        let (s, c) = a.sin_cos();
        Matrix4::new(
            c, 0.0, s, 0.0, //
            0.0, 1.0, 0.0, 0.0, //
            -s, 0.0, c, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        )
    }

    fn rot_z(a: f64) -> Matrix4<f64> {
        let (s, c) = a.sin_cos();
        Matrix4::new(
            c, -s, 0.0, 0.0, //
            s, c, 0.0, 0.0, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        )
    }

    /// The Mover6 chain written out from the URDF numbers, joint by joint.
    fn hand_chain(q: &[f64]) -> Matrix4<f64> {
        trans(0.0, 0.0, 0.130)
            * rot_z(-q[0])
            * trans(0.0, 0.0, 0.0625)
            * rot_y(q[1])
            * trans(0.0, 0.0, 0.190)
            * rot_y(std::f64::consts::FRAC_PI_2)
            * rot_y(q[2])
            * trans(-0.06, 0.0, 0.0)
            * rot_z(q[3])
            * trans(0.0, 0.0, 0.290)
            * rot_y(q[4])
            * trans(0.0, 0.0, 0.055)
            * rot_z(q[5])
    }

    fn assert_close(iso: &Isometry3<f64>, m: &Matrix4<f64>, tol: f64) {
        let diff = (iso.to_homogeneous() - m).abs().max();
        assert!(diff < tol, "FK differs by {diff}:\n{iso}\nvs\n{m}");
    }

    #[test]
    fn fk_at_zero_is_the_urdf_chain() {
        let robot = RobotModel::mover6();
        let t = robot.forward(&[0.0; 6]).unwrap();
        assert_close(&t, &hand_chain(&[0.0; 6]), 1e-12);
        // Upper arm up, forearm and flange along +x: flange z = +x, x = -z.
        let expected_p = Point3::new(0.290 + 0.055, 0.0, 0.130 + 0.0625 + 0.190 + 0.06);
        assert!((Point3::from(t.translation.vector) - expected_p).norm() < 1e-12);
        let expected_r = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0);
        let r: Rotation3<f64> = t.rotation.to_rotation_matrix();
        assert!((r.matrix() - expected_r).abs().max() < 1e-12);
    }

    #[test]
    fn fk_matches_explicit_matrices_at_random_configurations() {
        let robot = RobotModel::mover6();
        let mut rng = StdRng::seed_from_u64(7);
        for _ in 0..50 {
            let q: Vec<f64> = (0..6).map(|_| rng.random_range(-3.0..3.0)).collect();
            assert_close(&robot.forward(&q).unwrap(), &hand_chain(&q), 1e-12);
        }
    }

    #[test]
    fn joint_frames_end_at_the_flange() {
        let robot = RobotModel::mover6();
        let q = [0.3, -0.2, 0.5, 1.0, -0.4, 0.7];
        let frames = robot.joint_frames(&q).unwrap();
        assert_eq!(frames.len(), 7);
        assert_eq!(frames[0], Isometry3::identity());
        let flange = frames[6] * robot.t_last_flange;
        assert!(
            (flange.to_homogeneous() - robot.forward(&q).unwrap().to_homogeneous())
                .abs()
                .max()
                < 1e-15
        );
        // joint2's frame origin is the shoulder whatever joint1 does.
        assert!((Point3::from(frames[2].translation.vector) - robot.shoulder()).norm() < 1e-12);
    }

    #[test]
    fn wrong_length_and_non_finite_input() {
        let robot = RobotModel::mover6();
        assert_eq!(
            robot.forward(&[0.0; 5]),
            Err(KinematicsError::WrongLength {
                expected: 6,
                actual: 5
            })
        );
        assert!(matches!(
            robot.joint_frames(&[0.0; 7]),
            Err(KinematicsError::WrongLength {
                expected: 6,
                actual: 7
            })
        ));
        let mut q = [0.0; 6];
        q[3] = f64::NAN;
        assert!(matches!(
            robot.forward(&q),
            Err(KinematicsError::NonFinite { index: 3, .. })
        ));
    }

    #[test]
    fn limits_speeds_and_home() {
        let robot = RobotModel::mover6();
        let lims: Vec<(f64, f64)> = robot
            .joints
            .iter()
            .map(|j| (j.lower.to_degrees(), j.upper.to_degrees()))
            .collect();
        let expected = [
            (-130.0, 130.0),
            (-50.0, 60.0),
            (-110.0, 75.0),
            (-140.0, 140.0),
            (-70.0, 60.0),
            (-120.0, 120.0),
        ];
        for (got, want) in lims.iter().zip(expected) {
            assert!((got.0 - want.0).abs() < 1e-9 && (got.1 - want.1).abs() < 1e-9);
        }
        let speeds: Vec<f64> = robot
            .joints
            .iter()
            .map(|j| j.max_velocity.to_degrees().round())
            .collect();
        assert_eq!(speeds, [30.0, 30.0, 30.0, 30.0, 40.0, 100.0]);
        let home = robot.home();
        assert_eq!(robot.limit_violation(&home), None);
        assert!(robot.forward(&home).unwrap().translation.z > 0.3);
    }

    #[test]
    fn limit_violation_reports_the_first_joint() {
        let robot = RobotModel::mover6();
        assert_eq!(robot.limit_violation(&[0.0; 6]), None);
        let mut q = vec![0.0; 6];
        q[2] = 80f64.to_radians();
        q[4] = -1.5;
        let v = robot.limit_violation(&q).unwrap();
        assert_eq!(v.joint, 2);
        assert_eq!(v.value, q[2]);
        assert_eq!(
            (v.lower, v.upper),
            (robot.joints[2].lower, robot.joints[2].upper)
        );
        q[2] = 0.0;
        assert_eq!(robot.limit_violation(&q).unwrap().joint, 4);
        q[4] = robot.joints[4].lower; // the limit itself is allowed
        assert_eq!(robot.limit_violation(&q), None);
        q[0] = f64::NAN;
        assert_eq!(robot.limit_violation(&q).unwrap().joint, 0);
        let mut clamped = vec![10.0; 6];
        robot.clamp_to_limits(&mut clamped);
        assert_eq!(robot.limit_violation(&clamped), None);
    }

    #[test]
    fn a_perturbed_model_shifts_the_zeros_and_stretches_the_links() {
        let nominal = RobotModel::mover6();
        let q = [0.3, -0.2, 0.5, 0.1, -0.4, 0.7];
        let offsets = [0.001, -0.002, 0.003, 0.0, 0.001, -0.001];
        let zeros = nominal.perturbed(&offsets, &[0.0; 6]).unwrap();
        let shifted: Vec<f64> = q.iter().zip(&offsets).map(|(a, b)| a + b).collect();
        let (a, b) = (
            zeros.forward(&q).unwrap(),
            nominal.forward(&shifted).unwrap(),
        );
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
        // Stretching the upper arm (joint 3's origin, 190 mm up) at q = 0 moves the flange by
        // as much, along the upper arm.
        let mut lengths = [0.0; 6];
        lengths[2] = 0.0005;
        let longer = nominal.perturbed(&[0.0; 6], &lengths).unwrap();
        let zero = [0.0; 6];
        let moved = longer.forward(&zero).unwrap().translation.vector
            - nominal.forward(&zero).unwrap().translation.vector;
        assert!(
            (moved - Vector3::new(0.0, 0.0, 0.0005)).norm() < 1e-12,
            "{moved}"
        );
        assert!(nominal.perturbed(&[0.0; 5], &[0.0; 6]).is_err());
    }

    #[test]
    fn shoulder_and_reach() {
        let robot = RobotModel::mover6();
        assert!((robot.shoulder() - Point3::new(0.0, 0.0, 0.1925)).norm() < 1e-12);
        let reach = 0.190 + (0.06f64.powi(2) + 0.29f64.powi(2)).sqrt() + 0.055;
        assert!(
            (robot.max_reach() - reach).abs() < 1e-12,
            "{}",
            robot.max_reach()
        );
        // An upper bound everywhere...
        let mut rng = StdRng::seed_from_u64(3);
        for _ in 0..2000 {
            let q = robot.random_configuration(&mut rng);
            let p = Point3::from(robot.forward(&q).unwrap().translation.vector);
            assert!((p - robot.shoulder()).norm() <= robot.max_reach() + 1e-12);
        }
        // ...and attained with the arm stretched straight up.
        let q3 = -(0.29f64).atan2(0.06);
        let q = [0.0, 0.0, q3, 0.0, -std::f64::consts::FRAC_PI_2 - q3, 0.0];
        let p = Point3::from(robot.forward(&q).unwrap().translation.vector);
        assert!(((p - robot.shoulder()).norm() - robot.max_reach()).abs() < 1e-12);
        assert!(p.x.abs() < 1e-12);
    }
}
