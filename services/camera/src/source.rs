//! Frame sources. A source captures colour with depth aligned to it; the service stamps the
//! pose. The simulated source ray-casts a scene from the pose the eye-in-hand camera has now;
//! [`crate::replay`] plays a recording and, with the `realsense` feature, `crate::realsense`
//! streams a live D435.

use edgetrace_optics::Intrinsics;
use edgetrace_proto::Bytes;
use edgetrace_sim::errors::TrueWorld;
use edgetrace_sim::{Checkerboard, NoiseModel, RenderedFrame, Scene};
use nalgebra::{Isometry3, Point3};

/// One capture in the form a frame carries it: row-major RGB8, and depth in `depth_scale_m`
/// units (0 = no data) as [`edgetrace_proto::depth_bytes`] packs it. A clone shares the
/// buffers, so a recording keeps its frames in this form and plays them without a copy.
#[derive(Debug, Clone)]
pub struct Capture {
    pub color_rgb: Bytes,
    pub depth_u16le: Bytes,
}

impl Capture {
    pub fn new(color_rgb: Vec<u8>, depth: &[u16]) -> Self {
        Self {
            color_rgb: color_rgb.into(),
            depth_u16le: edgetrace_proto::depth_bytes(depth),
        }
    }

    /// The depth values.
    pub fn depth(&self) -> Vec<u16> {
        edgetrace_proto::depth_values(&self.depth_u16le)
    }
}

pub trait FrameSource: Send {
    /// Intrinsics of the colour stream (depth is aligned to it).
    fn intrinsics(&self) -> &Intrinsics;
    /// Metres per depth unit.
    fn depth_scale_m(&self) -> f64;
    /// "sim:<scene>", "realsense:<serial>", ...
    fn describe(&self) -> String;
    /// The scene's true edge in world frame, when the source knows it.
    fn ground_truth(&self) -> Option<(&str, &[Point3<f64>])>;
    /// Captures a frame; `t_world_camera` is where the camera is (used by simulated sources).
    /// Fails when a device delivers no usable frame.
    fn capture(&mut self, t_world_camera: &Isometry3<f64>) -> anyhow::Result<Capture>;
    /// [`Self::capture`] for a camera the cell believes at `t_base_camera`; with the pose the
    /// frame was really taken from when the source knows it better (a recording with poses
    /// plays the frame taken nearest and says where that was). By default: `capture`, and the
    /// cell's belief stands.
    fn capture_at(
        &mut self,
        t_world_camera: &Isometry3<f64>,
        _t_base_camera: &Isometry3<f64>,
    ) -> anyhow::Result<(Capture, Option<Isometry3<f64>>)> {
        Ok((self.capture(t_world_camera)?, None))
    }
}

/// A simulated D435 looking at a scene with known ground truth, placed in the world at
/// `t_world_scene` (scenes are modelled in their own frame), and at a checkerboard target
/// standing in the world (when there is one, at its T_world_board), with sensor noise drawn
/// afresh for every frame. In a true world that differs from the believed one
/// ([`SimSource::with_truth`]) it renders through the true intrinsics and measures depth with
/// the true depth scale and field, while reporting the believed intrinsics and scale.
pub struct SimSource {
    scene: Scene,
    board: Option<(Checkerboard, Isometry3<f64>)>,
    intrinsics: Intrinsics,
    /// The true intrinsics rendered through and the true world's depth errors, when set.
    truth: Option<(Intrinsics, TrueWorld)>,
    t_world_scene: Isometry3<f64>,
    truth_world: Option<Vec<Point3<f64>>>,
    noise: NoiseModel,
    frames: u64,
}

impl SimSource {
    pub fn new(
        scene: Scene,
        board: Option<(Checkerboard, Isometry3<f64>)>,
        intrinsics: Intrinsics,
        t_world_scene: Isometry3<f64>,
        noise: NoiseModel,
    ) -> Self {
        let truth_world = scene
            .ground_truth()
            .map(|truth| truth.iter().map(|p| t_world_scene * p).collect());
        Self {
            scene,
            board,
            intrinsics,
            truth: None,
            t_world_scene,
            truth_world,
            noise,
            frames: 0,
        }
    }

    /// This camera in the true world `world`: rendered through its true intrinsics, its depth
    /// measured with its true scale and field; the believed intrinsics are still reported.
    pub fn with_truth(self, world: TrueWorld) -> Self {
        Self {
            truth: Some((world.true_intrinsics(&self.intrinsics), world)),
            ..self
        }
    }
}

impl FrameSource for SimSource {
    fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }
    fn depth_scale_m(&self) -> f64 {
        0.001
    }
    fn describe(&self) -> String {
        format!("sim:{}", self.scene.name())
    }
    fn ground_truth(&self) -> Option<(&str, &[Point3<f64>])> {
        self.truth_world.as_deref().map(|g| (self.scene.name(), g))
    }
    fn capture(&mut self, t_world_camera: &Isometry3<f64>) -> anyhow::Result<Capture> {
        // The scene is modelled in its own frame: the camera and the board go there too.
        let t_scene_world = self.t_world_scene.inverse();
        let board = self
            .board
            .as_ref()
            .map(|(board, t_world_board)| (board, t_scene_world * t_world_board));
        let intrinsics = self.truth.as_ref().map_or(&self.intrinsics, |(k, _)| k);
        let RenderedFrame {
            color_rgb,
            mut depth_mm,
            width,
            height,
        } = edgetrace_sim::render_noisy_with_board(
            &self.scene,
            board
                .as_ref()
                .map(|(board, t_scene_board)| (*board, t_scene_board)),
            intrinsics,
            &(t_scene_world * t_world_camera),
            &self.noise,
            self.frames,
        );
        if let Some((_, world)) = &self.truth {
            world.measure_depth(&mut depth_mm, width, height);
        }
        self.frames += 1;
        Ok(Capture::new(color_rgb, &depth_mm))
    }
}
