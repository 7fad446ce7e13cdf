//! Where the simulated camera truly is when a frame is exposed, in a cell whose true world
//! (`[sim.errors]`, [`edgetrace_sim::errors`]) differs from the believed one: the arm's states
//! are kept by the instant they were truly sampled (the simulated driver's stamping delay
//! undone), and a frame arriving now was exposed its true lag ago, at the joints interpolated
//! there, through the arm's true kinematics and the camera's true mount. Pure logic: the
//! service feeds it states and asks it for poses.

use crate::pose_history::{Blend, Coverage, History};
use edgetrace_proto::isometry_from_pose;
use edgetrace_proto::v1::ArmState;
use edgetrace_robot::RobotModel;
use edgetrace_sim::errors::TrueWorld;
use nalgebra::Isometry3;

/// One arm state at the instant it was truly sampled.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledArm {
    pub joints: Vec<f64>,
    /// The flange pose the driver reported (the believed kinematics).
    pub t_base_flange: Isometry3<f64>,
    /// A simulated mobile base's true pose, when the cell has one.
    pub t_world_base: Option<Isometry3<f64>>,
}

impl Blend for SampledArm {
    fn blend(&self, other: &Self, s: f64) -> Self {
        let joints = if self.joints.len() == other.joints.len() {
            self.joints
                .iter()
                .zip(&other.joints)
                .map(|(a, b)| a + (b - a) * s)
                .collect()
        } else {
            self.joints.clone()
        };
        Self {
            joints,
            t_base_flange: self.t_base_flange.blend(&other.t_base_flange, s),
            t_world_base: match (&self.t_world_base, &other.t_world_base) {
                (Some(a), Some(b)) => Some(a.blend(b, s)),
                (a, _) => *a,
            },
        }
    }
}

/// How long a history of states the true camera keeps, ns: well beyond any lag.
const HISTORY_NS: u64 = 2_000_000_000;

/// The simulated camera's true pose at each exposure.
pub struct TrueCamera {
    world: TrueWorld,
    /// The arm's true kinematics, when they differ from the believed ones.
    true_arm: Option<RobotModel>,
    /// Where the camera truly sits on the flange.
    t_flange_camera: Isometry3<f64>,
    history: History<SampledArm>,
    frames: u64,
}

impl TrueCamera {
    /// A camera truly mounted at `t_flange_camera` on an arm whose true kinematics are
    /// `true_arm` (`None`: as believed).
    pub fn new(
        world: TrueWorld,
        true_arm: Option<RobotModel>,
        t_flange_camera: Isometry3<f64>,
    ) -> Self {
        Self {
            world,
            true_arm,
            t_flange_camera,
            history: History::new(HISTORY_NS),
            frames: 0,
        }
    }

    /// The true world it is in.
    pub fn world(&self) -> &TrueWorld {
        &self.world
    }

    /// Takes in an arm state as the simulated driver stamped it; one without a header or a
    /// valid flange pose is left out.
    pub fn receive(&mut self, state: &ArmState) {
        let (Some(header), Some(flange)) = (
            state.header.as_ref(),
            state.t_base_flange.as_ref().and_then(isometry_from_pose),
        ) else {
            return;
        };
        let delay_ns = (self.world.stamp_delay_of_s(header.sequence) * 1e9).round() as u64;
        let sampled = SampledArm {
            joints: state.positions.clone(),
            t_base_flange: flange,
            t_world_base: state.sim_t_world_base.as_ref().and_then(isometry_from_pose),
        };
        self.history
            .push(header.stamp_ns.saturating_sub(delay_ns), sampled);
    }

    /// T_world_camera at the true exposure of the next frame, which arrives at `arrival_ns`
    /// (the frames are counted: each has its own lag), with `t_world_base` where the cell has
    /// no mobile base; and how the history covered the exposure. `None` before any state.
    pub fn exposure_pose(
        &mut self,
        arrival_ns: u64,
        t_world_base: &Isometry3<f64>,
    ) -> Option<(Isometry3<f64>, Coverage)> {
        let lag_ns = (self.world.frame_lag_s(self.frames) * 1e9).round() as u64;
        self.frames += 1;
        let (arm, coverage) = self.history.at(arrival_ns.saturating_sub(lag_ns))?;
        let t_base_flange = match &self.true_arm {
            Some(model) => model.forward(&arm.joints).unwrap_or(arm.t_base_flange),
            None => arm.t_base_flange,
        };
        let base = arm.t_world_base.unwrap_or(*t_world_base);
        Some((base * t_base_flange * self.t_flange_camera, coverage))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_proto::pose_from_isometry;
    use edgetrace_proto::v1::Header;
    use edgetrace_sim::errors::{ErrorSettings, ErrorSource};

    const MS: u64 = 1_000_000;

    /// The arm at true instant `t_ns` of a steady motion of joint 1 (0.5 rad/s from 1 s).
    fn joints(t_ns: u64) -> Vec<f64> {
        let t = (t_ns as f64 - 1e9) * 1e-9;
        vec![0.5 * t, 0.1, 0.2, 0.0, 0.3, 0.0]
    }

    fn world(sources: &[ErrorSource]) -> TrueWorld {
        ErrorSettings {
            sources: sources.to_vec(),
            ..ErrorSettings::seeded(5)
        }
        .draw(6)
        .unwrap()
    }

    /// States sampled every 10 ms from 1 s, stamped as the simulated driver stamps them.
    fn feed(camera: &mut TrueCamera, world: &TrueWorld, model: &RobotModel) {
        for sequence in 1..=50u64 {
            let sampled = 1_000 * MS + sequence * 10 * MS;
            let q = joints(sampled);
            let delay = (world.stamp_delay_of_s(sequence) * 1e9).round() as u64;
            camera.receive(&ArmState {
                header: Some(Header {
                    cell_id: "c".into(),
                    sequence,
                    stamp_ns: sampled + delay,
                }),
                t_base_flange: Some(pose_from_isometry(&model.forward(&q).unwrap())),
                positions: q,
                ..ArmState::default()
            });
        }
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64) -> bool {
        (a.translation.vector - b.translation.vector).norm() < tol
            && a.rotation.angle_to(&b.rotation) < tol
    }

    #[test]
    fn a_frame_is_rendered_where_the_camera_truly_was_at_its_exposure() {
        let model = RobotModel::mover6();
        let mount = Isometry3::translation(0.0, 0.05, 0.02);
        let base = Isometry3::translation(1.0, 0.0, 0.0);
        let w = world(&[
            ErrorSource::Lag,
            ErrorSource::Stamping,
            ErrorSource::Kinematics,
        ]);
        let truth = model
            .perturbed(&w.joint_zero_offsets_rad, &w.link_length_errors_m)
            .unwrap();
        let mut camera = TrueCamera::new(w.clone(), Some(truth.clone()), mount);
        assert!(camera.exposure_pose(1_300 * MS, &base).is_none());
        feed(&mut camera, &w, &model);
        let arrival = 1_400 * MS;
        // The first frame was counted above, before any state: this is frame 1.
        let exposure = arrival - (w.frame_lag_s(1) * 1e9).round() as u64;
        let (pose, coverage) = camera.exposure_pose(arrival, &base).unwrap();
        assert_eq!(coverage, Coverage::Within);
        let expected = base * truth.forward(&joints(exposure)).unwrap() * mount;
        // Joints lerped between 10 ms samples of a steady motion: exact but for rounding.
        assert!(close(&pose, &expected, 1e-9), "{pose} vs {expected}");
        // Not where the believed arm was at arrival, nor at the exposure.
        let believed = base * model.forward(&joints(exposure)).unwrap() * mount;
        assert!(!close(&pose, &believed, 1e-6));
        let at_arrival = base * truth.forward(&joints(arrival)).unwrap() * mount;
        assert!(
            (pose.translation.vector - at_arrival.translation.vector).norm() > 1e-3,
            "a lag of {} ms at 0.5 rad/s moves the camera by millimetres",
            w.lag_s * 1e3
        );
    }

    #[test]
    fn without_lag_or_stamping_the_frame_is_rendered_at_the_latest_state() {
        let model = RobotModel::mover6();
        let w = world(&[ErrorSource::HandEye]);
        let mut camera = TrueCamera::new(w.clone(), None, Isometry3::identity());
        feed(&mut camera, &w, &model);
        let (pose, coverage) = camera
            .exposure_pose(1_500 * MS, &Isometry3::identity())
            .unwrap();
        assert_eq!(coverage, Coverage::Within);
        assert!(close(
            &pose,
            &model.forward(&joints(1_500 * MS)).unwrap(),
            1e-12
        ));
    }
}
