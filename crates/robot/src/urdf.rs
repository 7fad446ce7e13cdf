//! Loading a serial arm from a URDF file (parsed by the `urdf-rs` crate) into a
//! [`RobotModel`]: the chain of revolute joints from the root link to the tip,
//! with each joint's position and speed limits.
//!
//! The model is the path from the URDF's root link through every revolute
//! joint. Fixed joints fold into the next revolute joint's origin (before the
//! first one: the base) or, after the last one, into the flange: the chain
//! follows fixed joints past the last revolute joint for as long as each link
//! has exactly one child. Side branches of fixed joints only (sensor or
//! inertia frames) are ignored. Anything else is refused with the reason: a
//! link with two moving branches (not serial), prismatic, continuous, planar
//! or floating joints, mimic joints, a revolute joint without finite
//! position limits or a positive speed limit, no revolute joint at all.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use thiserror::Error;
use urdf_rs::JointType;

use crate::robot::{JointSpec, RobotModel};

/// Why a URDF file does not give a usable robot model.
#[derive(Debug, Error)]
#[error("URDF {}: {problem}", path.display())]
pub struct UrdfError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong with it.
    pub problem: UrdfProblem,
}

/// What is wrong with a URDF.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum UrdfProblem {
    /// The file cannot be read.
    #[error("cannot read the file: {0}")]
    Read(String),
    /// The XML is not a URDF robot.
    #[error("not a valid URDF: {0}")]
    Parse(String),
    /// Joints do not form one tree (no root link, several, or a link with two parents).
    #[error("the links do not form one tree: {0}")]
    NotATree(String),
    /// A link has more than one branch with moving joints.
    #[error("not a serial chain: link {link:?} branches into moving joints {joints:?}")]
    NotSerial {
        /// The link where the chain branches.
        link: String,
        /// The first joint of each moving branch.
        joints: Vec<String>,
    },
    /// A joint type edgetrace does not model.
    #[error(
        "joint {joint:?} is {kind}; only revolute joints with limits (and fixed joints) are supported"
    )]
    UnsupportedJoint {
        /// Joint name.
        joint: String,
        /// Its URDF type.
        kind: String,
    },
    /// The chain has no revolute joint.
    #[error("the chain has no revolute joints")]
    NoRevoluteJoints,
    /// A revolute joint lacks usable limits.
    #[error("joint {joint:?} has no usable {what}: {detail}")]
    MissingLimits {
        /// Joint name.
        joint: String,
        /// "position limits" or "velocity limit".
        what: &'static str,
        /// The values found.
        detail: String,
    },
    /// A joint's axis is zero or not finite, or its origin is not finite.
    #[error("joint {joint:?} has an invalid {what}")]
    BadGeometry {
        /// Joint name.
        joint: String,
        /// "axis" or "origin".
        what: &'static str,
    },
}

/// Reads and checks the URDF at `path`.
pub fn load(path: &Path) -> Result<RobotModel, UrdfError> {
    let error = |problem| UrdfError {
        path: path.to_path_buf(),
        problem,
    };
    let text =
        std::fs::read_to_string(path).map_err(|e| error(UrdfProblem::Read(e.to_string())))?;
    parse(&text).map_err(error)
}

/// Builds a model from URDF text.
pub fn parse(text: &str) -> Result<RobotModel, UrdfProblem> {
    let robot = urdf_rs::read_from_string(text).map_err(|e| UrdfProblem::Parse(e.to_string()))?;
    let chain = serial_chain(&robot)?;
    to_model(&robot.name, &chain)
}

/// The joints from the root link to the tip, in order.
fn serial_chain(robot: &urdf_rs::Robot) -> Result<Vec<&urdf_rs::Joint>, UrdfProblem> {
    let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
    let mut parent_of: HashMap<&str, &str> = HashMap::new();
    for joint in &robot.joints {
        if let Some(other) = parent_of.insert(&joint.child.link, &joint.name) {
            return Err(UrdfProblem::NotATree(format!(
                "link {:?} is the child of joints {other:?} and {:?}",
                joint.child.link, joint.name
            )));
        }
        children.entry(&joint.parent.link).or_default().push(joint);
    }
    if robot.joints.is_empty() {
        return Err(UrdfProblem::NoRevoluteJoints);
    }
    let mut links: Vec<&str> = Vec::new();
    for joint in &robot.joints {
        links.push(&joint.parent.link);
        links.push(&joint.child.link);
    }
    links.sort_unstable();
    links.dedup();
    let roots: Vec<&str> = links
        .into_iter()
        .filter(|l| !parent_of.contains_key(l))
        .collect();
    let root = match roots.as_slice() {
        [root] => *root,
        [] => return Err(UrdfProblem::NotATree("every link has a parent".into())),
        several => {
            return Err(UrdfProblem::NotATree(format!(
                "several root links {several:?}"
            )));
        }
    };

    // Whether the subtree below each joint holds a moving joint.
    let mut moving_memo: HashMap<&str, bool> = HashMap::new();
    fn moves<'a>(
        joint: &'a urdf_rs::Joint,
        children: &HashMap<&str, Vec<&'a urdf_rs::Joint>>,
        memo: &mut HashMap<&'a str, bool>,
    ) -> bool {
        if let Some(&m) = memo.get(joint.name.as_str()) {
            return m;
        }
        let m = joint.joint_type != JointType::Fixed
            || children
                .get(joint.child.link.as_str())
                .is_some_and(|cs| cs.iter().any(|c| moves(c, children, memo)));
        memo.insert(&joint.name, m);
        m
    }

    let mut chain = Vec::new();
    let mut link = root;
    loop {
        let next = children.get(link).map(Vec::as_slice).unwrap_or_default();
        let moving: Vec<&urdf_rs::Joint> = next
            .iter()
            .copied()
            .filter(|j| moves(j, &children, &mut moving_memo))
            .collect();
        let joint = match (moving.as_slice(), next) {
            ([joint], _) => *joint,
            ([], [only]) => *only,
            ([], _) => break,
            (several, _) => {
                return Err(UrdfProblem::NotSerial {
                    link: link.to_owned(),
                    joints: several.iter().map(|j| j.name.clone()).collect(),
                });
            }
        };
        chain.push(joint);
        link = &joint.child.link;
    }
    Ok(chain)
}

fn origin(joint: &urdf_rs::Joint) -> Result<Isometry3<f64>, UrdfProblem> {
    let [x, y, z] = joint.origin.xyz.0;
    let [r, p, yaw] = joint.origin.rpy.0;
    if ![x, y, z, r, p, yaw].iter().all(|v| v.is_finite()) {
        return Err(UrdfProblem::BadGeometry {
            joint: joint.name.clone(),
            what: "origin",
        });
    }
    Ok(Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yaw),
    ))
}

fn revolute(joint: &urdf_rs::Joint, origin: Isometry3<f64>) -> Result<JointSpec, UrdfProblem> {
    if joint.mimic.is_some() {
        return Err(UrdfProblem::UnsupportedJoint {
            joint: joint.name.clone(),
            kind: "a mimic joint".into(),
        });
    }
    let axis = Vector3::from(joint.axis.xyz.0);
    let axis = Unit::try_new(axis, 1e-12)
        .filter(|a| a.iter().all(|v| v.is_finite()))
        .ok_or_else(|| UrdfProblem::BadGeometry {
            joint: joint.name.clone(),
            what: "axis",
        })?;
    let limit = &joint.limit;
    if !(limit.lower.is_finite() && limit.upper.is_finite() && limit.lower < limit.upper) {
        return Err(UrdfProblem::MissingLimits {
            joint: joint.name.clone(),
            what: "position limits",
            detail: format!(
                "lower {} upper {} (a revolute joint needs finite <limit lower upper>, lower < upper)",
                limit.lower, limit.upper
            ),
        });
    }
    if !(limit.velocity.is_finite() && limit.velocity > 0.0) {
        return Err(UrdfProblem::MissingLimits {
            joint: joint.name.clone(),
            what: "velocity limit",
            detail: format!("velocity {} (needs a finite value > 0)", limit.velocity),
        });
    }
    Ok(JointSpec {
        name: joint.name.clone(),
        origin,
        axis,
        lower: limit.lower,
        upper: limit.upper,
        max_velocity: limit.velocity,
    })
}

fn to_model(name: &str, chain: &[&urdf_rs::Joint]) -> Result<RobotModel, UrdfProblem> {
    let mut joints = Vec::new();
    // Fixed transforms since the last revolute joint (or the root).
    let mut pending = Isometry3::identity();
    for joint in chain {
        let t = origin(joint)?;
        match joint.joint_type {
            JointType::Fixed => pending *= t,
            JointType::Revolute => {
                joints.push(revolute(joint, pending * t)?);
                pending = Isometry3::identity();
            }
            ref other => {
                return Err(UrdfProblem::UnsupportedJoint {
                    joint: joint.name.clone(),
                    kind: format!("{other:?}").to_lowercase(),
                });
            }
        }
    }
    if joints.is_empty() {
        return Err(UrdfProblem::NoRevoluteJoints);
    }
    Ok(RobotModel {
        name: name.to_owned(),
        joints,
        t_last_flange: pending,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    fn shipped(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../deploy/robots/{name}"))
    }

    #[test]
    fn shipped_mover6_equals_the_built_in_model() {
        let loaded = load(&shipped("mover6.urdf")).unwrap();
        let built_in = RobotModel::mover6();
        assert_eq!(loaded.name, built_in.name);
        assert_eq!(loaded.dof(), 6);
        for (a, b) in loaded.joints.iter().zip(&built_in.joints) {
            assert_eq!(a.name, b.name);
            assert!((a.lower - b.lower).abs() < 1e-12, "{}", a.name);
            assert!((a.upper - b.upper).abs() < 1e-12, "{}", a.name);
            assert!(
                (a.max_velocity - b.max_velocity).abs() < 1e-12,
                "{}",
                a.name
            );
        }
        let mut rng = StdRng::seed_from_u64(21);
        for _ in 0..200 {
            let q = built_in.random_configuration(&mut rng);
            let diff = (loaded.forward(&q).unwrap().to_homogeneous()
                - built_in.forward(&q).unwrap().to_homogeneous())
            .abs()
            .max();
            assert!(diff < 1e-12, "FK differs by {diff} at {q:?}");
        }
        assert!((loaded.max_reach() - built_in.max_reach()).abs() < 1e-12);
    }

    /// Standard DH link transform Rz(θ) Tz(d) Tx(a) Rx(α), written out.
    fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> Matrix4<f64> {
        let (st, ct) = theta.sin_cos();
        let (sa, ca) = alpha.sin_cos();
        Matrix4::new(
            ct,
            -st * ca,
            st * sa,
            a * ct, //
            st,
            ct * ca,
            -ct * sa,
            a * st, //
            0.0,
            sa,
            ca,
            d, //
            0.0,
            0.0,
            0.0,
            1.0,
        )
    }

    /// The UR5e's published DH table (d, a, α per joint).
    const UR5E_DH: [(f64, f64, f64); 6] = [
        (0.1625, 0.0, std::f64::consts::FRAC_PI_2),
        (0.0, -0.425, 0.0),
        (0.0, -0.3922, 0.0),
        (0.1333, 0.0, std::f64::consts::FRAC_PI_2),
        (0.0997, 0.0, -std::f64::consts::FRAC_PI_2),
        (0.0996, 0.0, 0.0),
    ];

    #[test]
    fn shipped_ur5e_fk_is_the_dh_product() {
        let robot = load(&shipped("ur5e.urdf")).unwrap();
        assert_eq!(robot.name, "UR5e");
        assert_eq!(robot.dof(), 6);
        for j in &robot.joints {
            assert_eq!(
                (j.lower, j.upper),
                (-std::f64::consts::TAU, std::f64::consts::TAU)
            );
            assert_eq!(j.max_velocity, std::f64::consts::PI);
        }
        let mut rng = StdRng::seed_from_u64(22);
        for _ in 0..500 {
            let q = robot.random_configuration(&mut rng);
            let expected = q
                .iter()
                .zip(UR5E_DH)
                .fold(Matrix4::identity(), |t, (&qi, (d, a, alpha))| {
                    t * dh(qi, d, a, alpha)
                });
            let got = robot.forward(&q).unwrap().to_homogeneous();
            let dp = (got.fixed_view::<3, 1>(0, 3) - expected.fixed_view::<3, 1>(0, 3)).norm();
            let dr = (got.fixed_view::<3, 3>(0, 0) - expected.fixed_view::<3, 3>(0, 0))
                .abs()
                .max();
            assert!(dp < 1e-9, "position differs by {dp} m at {q:?}");
            assert!(dr < 1e-9, "rotation differs by {dr} at {q:?}");
        }
        // At q = 0 the arm lies stretched along -x: flange at
        // x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
        let t = robot.forward(&[0.0; 6]).unwrap().translation.vector;
        assert!(
            (t - Vector3::new(-0.8172, -0.2329, 0.0628)).norm() < 1e-12,
            "{t}"
        );
    }

    const HEAD: &str = r#"<?xml version="1.0"?><robot name="test">
        <link name="a"/><link name="b"/><link name="c"/><link name="d"/>"#;

    fn joint(name: &str, kind: &str, parent: &str, child: &str, extra: &str) -> String {
        format!(
            r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>
               <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>{extra}</joint>"#
        )
    }

    const LIMIT: &str = r#"<limit lower="-1" upper="1" velocity="2" effort="0"/>"#;

    fn urdf(joints: &[String]) -> String {
        format!("{HEAD}{}</robot>", joints.concat())
    }

    #[test]
    fn fixed_joints_fold_into_the_base_and_the_flange_and_side_branches_are_ignored() {
        let text = urdf(&[
            joint("mount", "fixed", "a", "b", ""),
            joint("j1", "revolute", "b", "c", LIMIT),
            joint("sensor", "fixed", "b", "s", ""),
            joint("tool", "fixed", "c", "d", ""),
        ]);
        let robot = parse(&text).unwrap();
        assert_eq!(robot.dof(), 1);
        assert!((robot.joints[0].origin.translation.z - 0.2).abs() < 1e-12);
        assert!((robot.t_last_flange.translation.z - 0.1).abs() < 1e-12);
        assert_eq!((robot.joints[0].lower, robot.joints[0].upper), (-1.0, 1.0));
        assert_eq!(robot.joints[0].max_velocity, 2.0);
    }

    fn problem(joints: &[String]) -> UrdfProblem {
        parse(&urdf(joints)).unwrap_err()
    }

    #[test]
    fn bad_urdfs_name_the_problem() {
        let branched = problem(&[
            joint("j1", "revolute", "a", "b", LIMIT),
            joint("j2", "revolute", "a", "c", LIMIT),
        ]);
        assert!(
            matches!(&branched, UrdfProblem::NotSerial { link, joints } if link == "a" && joints.len() == 2),
            "{branched}"
        );
        assert!(branched.to_string().contains("not a serial chain"));

        let fixed_only = problem(&[joint("f", "fixed", "a", "b", "")]);
        assert_eq!(fixed_only, UrdfProblem::NoRevoluteJoints);

        let no_limit = problem(&[joint("j1", "revolute", "a", "b", "")]);
        assert!(
            matches!(&no_limit, UrdfProblem::MissingLimits { joint, what: "position limits", .. } if joint == "j1"),
            "{no_limit}"
        );
        let no_speed = problem(&[joint(
            "j1",
            "revolute",
            "a",
            "b",
            r#"<limit lower="-1" upper="1" velocity="0"/>"#,
        )]);
        assert!(
            matches!(
                &no_speed,
                UrdfProblem::MissingLimits {
                    what: "velocity limit",
                    ..
                }
            ),
            "{no_speed}"
        );

        let continuous = problem(&[joint("j1", "continuous", "a", "b", LIMIT)]);
        assert!(
            matches!(&continuous, UrdfProblem::UnsupportedJoint { joint, kind } if joint == "j1" && kind == "continuous"),
            "{continuous}"
        );
        let prismatic = problem(&[
            joint("j1", "revolute", "a", "b", LIMIT),
            joint("j2", "prismatic", "b", "c", LIMIT),
        ]);
        assert!(matches!(prismatic, UrdfProblem::UnsupportedJoint { .. }));

        let zero_axis = parse(
            &urdf(&[joint("j1", "revolute", "a", "b", LIMIT)])
                .replace(r#"<axis xyz="0 0 1"/>"#, r#"<axis xyz="0 0 0"/>"#),
        )
        .unwrap_err();
        assert!(
            matches!(zero_axis, UrdfProblem::BadGeometry { what: "axis", .. }),
            "{zero_axis}"
        );

        let two_parents = problem(&[
            joint("j1", "revolute", "a", "c", LIMIT),
            joint("j2", "revolute", "b", "c", LIMIT),
        ]);
        assert!(
            matches!(two_parents, UrdfProblem::NotATree(_)),
            "{two_parents}"
        );
        let two_roots = problem(&[
            joint("j1", "revolute", "a", "b", LIMIT),
            joint("j2", "revolute", "c", "d", LIMIT),
        ]);
        assert!(matches!(two_roots, UrdfProblem::NotATree(_)), "{two_roots}");

        assert!(matches!(
            parse("<robot name=\"x\"><joint name=\"j\"/></robot>"),
            Err(UrdfProblem::Parse(_))
        ));
        assert!(matches!(
            parse("not xml at all"),
            Err(UrdfProblem::Parse(_))
        ));
    }

    #[test]
    fn an_unknown_file_names_the_path() {
        let path = Path::new("/nonexistent/arm.urdf");
        let err = load(path).unwrap_err();
        assert!(matches!(err.problem, UrdfProblem::Read(_)));
        let text = err.to_string();
        assert!(
            text.contains("/nonexistent/arm.urdf") && text.contains("cannot read"),
            "{text}"
        );
    }
}
