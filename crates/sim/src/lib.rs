//! Simulation for edgetrace: workpiece scenes with their true edges (world frame, z up,
//! metres), a ray-cast RGB-D renderer that sees them through librealsense-style intrinsics,
//! optional D435-style depth noise and Gaussian colour noise; and a checkerboard target for
//! hand-eye calibration, rendered alone or standing in a scene. Traces are scored against the
//! scenes' true edges by `edgetrace-accuracy`.

mod catalog;
mod checkerboard;
pub mod depth_stats;
mod error;
pub mod errors;
mod gaussian;
mod noise;
pub mod office;
mod profile;
mod ray;
mod render;
mod scene;
mod shading;
mod shapes;
pub mod stereo;

pub use catalog::{scene_by_name, scene_names, target_scene};
pub use checkerboard::{Checkerboard, render_checkerboard};
pub use error::SimError;
pub use noise::{ColorNoise, DepthNoise, NoiseModel, render_noisy, render_noisy_with_board};
pub use render::{RenderedFrame, render};
pub use scene::Scene;
