//! Surface normals in the detector's observation, on a simulated box seen from in front with
//! D435 depth noise: beside the front top edge the dominant face is the front face, whose
//! outward normal is world -x. So it stays for the frames after, whose planes the detector's
//! cache mostly reuses.

use edgetrace_detect::{DetectorSection, Method, NormalCache, observe};
use edgetrace_optics::Intrinsics;
use edgetrace_proto::v1::{Header, RgbdFrame};
use edgetrace_proto::{point_from_vec3, pose_from_isometry};
use edgetrace_sim::{NoiseModel, render_noisy, scene_by_name};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A camera at `(x, y, z)` looking along world +x, image-down = world -z.
fn camera_looking_along_x(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    let forward = Vector3::x();
    let down = -Vector3::z();
    let right = down.cross(&forward);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]));
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The detector's observation of the box from `pose`, through `cache`; the angles between its
/// normals and the front face's outward normal, degrees.
fn normal_errors_deg(pose: &Isometry3<f64>, seed: u64, cache: &mut NormalCache) -> Vec<f64> {
    let scene = scene_by_name("box-1000x500x300").unwrap();
    let k = Intrinsics::d435_848x480();
    let rendered = render_noisy(&scene, &k, pose, &NoiseModel::d435(), seed);
    let frame = RgbdFrame {
        header: Some(Header::default()),
        width: rendered.width,
        height: rendered.height,
        color_rgb8: rendered.color_rgb.clone().into(),
        depth_u16le: edgetrace_proto::depth_bytes(&rendered.depth_mm),
        depth_scale_m: 0.001,
        t_base_camera: Some(pose_from_isometry(pose)),
    };
    let observation = observe(
        &frame,
        &k,
        &DetectorSection::default(),
        Method::Acute,
        cache,
    );
    assert!(observation.error.is_empty(), "{}", observation.error);
    assert_eq!(
        observation.normals_base.len(),
        observation.points_base.len()
    );
    let outward = -Vector3::x();
    observation
        .normals_base
        .iter()
        .map(|n| {
            let n = point_from_vec3(n).coords;
            assert!((n.norm() - 1.0).abs() < 1e-9);
            n.dot(&outward).clamp(-1.0, 1.0).acos().to_degrees()
        })
        .collect()
}

#[test]
fn normals_beside_the_front_top_edge_are_the_front_face_normal() {
    let mut cache = NormalCache::default();
    // The camera sliding along the edge by 1 mm a frame (30 mm/s at 30 fps).
    for frame in 0..10u32 {
        let pose = camera_looking_along_x(0.0, 0.1 + f64::from(frame) * 0.001, 0.35);
        let angles = normal_errors_deg(&pose, 7 + u64::from(frame), &mut cache);
        let mean = angles.iter().sum::<f64>() / angles.len() as f64;
        let worst = angles.iter().copied().fold(0.0, f64::max);
        assert!(mean < 2.0, "frame {frame}: mean {mean:.2}°");
        assert!(worst < 5.0, "frame {frame}: worst {worst:.2}°");
    }
    let reused = cache.reused as f64 / cache.sampled as f64;
    assert!(
        reused > 0.5,
        "{:.0}% of the samples reused a plane",
        reused * 100.0
    );
}
