//! A cell with `[ros2] publish = true` as a ROS 2 user sees it: a simulated cell publishes over
//! rmw_zenoh's wire through a real Zenoh router configured as rmw_zenohd's default config has
//! it, and a viewer that is not ours (tests/standins/ros2_viewer.py: eclipse-zenoh and
//! rosbags' ROS 2 Jazzy definitions) finds every topic from its liveliness tokens, checks its
//! type hash and decodes every message. At rest, the `/tf` chain base → flange → camera it
//! composes is the camera pose the cell's own frames carry; after a job, the traced path is the
//! length the job traced and the images came at most at `[ros2] image_hz`.

mod common;
mod standins;

use common::*;
use edgetrace_proto::v1::RgbdFrame;
use nalgebra::Matrix4;
use serde_json::Value;
use standins::*;
use std::time::Duration;

const CELL: &str = "cell-1";
const IMAGE_HZ: f64 = 4.0;

/// Reports from `viewer` until `done` holds for one, within `within`.
async fn report_until(
    viewer: &mut StandIn,
    what: &str,
    within: Duration,
    done: impl Fn(&Value) -> bool,
) -> Value {
    wait_for(what, within, Duration::from_millis(500), async || {
        let report = viewer.report();
        if done(&report) {
            std::ops::ControlFlow::Break(report)
        } else {
            std::ops::ControlFlow::Continue(report)
        }
    })
    .await
}

fn count(report: &Value, topic: &str) -> u64 {
    report["topics"][topic]["count"].as_u64().unwrap_or(0)
}

/// The pose the cell's next frame carries, as a 4x4 matrix.
async fn camera_pose_in_a_frame(session: &zenoh::Session) -> Matrix4<f64> {
    let cell: edgetrace_bus::CellId = CELL.parse().unwrap();
    let key = edgetrace_bus::keys::camera_frame(&cell).to_string();
    let frames = session.declare_subscriber(key).await.unwrap();
    let sample = tokio::time::timeout(Duration::from_secs(10), frames.recv_async())
        .await
        .expect("no frame from the cell within 10 s")
        .unwrap();
    let frame = <RgbdFrame as prost::Message>::decode(&*sample.payload().to_bytes()).unwrap();
    let pose = edgetrace_proto::isometry_from_pose(&frame.t_base_camera.unwrap()).unwrap();
    pose.to_homogeneous()
}

#[test]
fn a_ros2_viewer_finds_and_decodes_every_topic_and_the_tf_chain_is_the_cells_camera_pose() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (_router, router) = start_router_here(dir.path(), "ros-zenohd", &[]);
    runtime().block_on(async {
        let gateway = start_local_gateway(dir.path());
        let cell_file = CellFile::sim(CELL, std::slice::from_ref(&gateway.zenoh))
            .set("ros2", "publish", true)
            .set("ros2", "connect", vec![router.clone()])
            .set("ros2", "image_hz", IMAGE_HZ)
            .write_in(dir.path());
        let mut viewer = StandIn::ros2_viewer(dir.path(), &router);
        let _services = start_cell(&cell_file, dir.path());
        wait_for_cell(&gateway.base, CELL, Duration::from_secs(120)).await;

        let topics = [
            "/tf",
            "/edgetrace/cell_1/color/image_raw",
            "/edgetrace/cell_1/aligned_depth_to_color/image_raw",
            "/edgetrace/cell_1/color/camera_info",
        ];
        let at_rest = report_until(
            &mut viewer,
            "the viewer decoding /tf, both images and the camera info",
            Duration::from_secs(60),
            |r| topics.iter().all(|t| count(r, t) >= 2) && r["cameras"]["cell_1"].is_object(),
        )
        .await;
        let session = zenoh_session(&gateway.zenoh).await;
        let believed = camera_pose_in_a_frame(&session).await;
        let composed: Vec<f64> = at_rest["cameras"]["cell_1"]["matrix"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
            .collect();
        let composed = Matrix4::from_row_slice(&composed);
        let offset_mm = (composed.fixed_view::<3, 1>(0, 3) - believed.fixed_view::<3, 1>(0, 3))
            .norm()
            * 1e3;
        let rotation = composed.fixed_view::<3, 3>(0, 0).transpose() * believed.fixed_view::<3, 3>(0, 0);
        let angle_deg = ((rotation.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
        println!(
            "at rest: /tf base -> flange -> camera is {offset_mm:.4} mm and {angle_deg:.4}° from the frames' camera pose; links {}",
            at_rest["links"]
        );
        assert!(offset_mm < 0.01, "{offset_mm} mm");
        assert!(angle_deg < 0.001, "{angle_deg}°");
        assert_eq!(at_rest["cameras"]["cell_1"]["parent"], "cell_1/base");
        assert!(
            at_rest["links"]
                .as_array()
                .unwrap()
                .contains(&serde_json::json!(["world", "cell_1/base"])),
            "{}",
            at_rest["links"]
        );

        let id = start_tracing(&gateway.base, CELL, 0.0).await;
        let job = wait_for_job(&gateway.base, &id, Duration::from_secs(240)).await;
        assert_eq!(job["state"], "succeeded", "{job}");
        let traced_m = job["result"]["traced_length_m"]
            .as_f64()
            .or_else(|| job["progress"]["traced_length_m"].as_f64())
            .unwrap();
        let report = report_until(
            &mut viewer,
            "the traced path as long as the job's",
            Duration::from_secs(10),
            |r| {
                r["topics"]["/edgetrace/cell_1/traced"]["latest"]["length_m"].as_f64()
                    > Some(0.9 * traced_m)
            },
        )
        .await;
        println!("after the job ({traced_m:.3} m traced): {report}");

        let t = &report["topics"];
        for (topic, entry) in t.as_object().unwrap() {
            assert_eq!(entry["errors"], serde_json::json!([]), "{topic}: {entry}");
            assert_eq!(entry["hash_ok"], true, "{topic}: its type hash");
            assert_eq!(entry["sequences_increase"], true, "{topic}: sequence numbers");
        }
        let color = &t["/edgetrace/cell_1/color/image_raw"];
        let depth = &t["/edgetrace/cell_1/aligned_depth_to_color/image_raw"];
        let info = &t["/edgetrace/cell_1/color/camera_info"];
        assert_eq!(color["latest"]["encoding"], "rgb8");
        for image in [color, depth] {
            let l = &image["latest"];
            assert_eq!(l["frame_id"], "cell_1/camera_color_optical_frame");
            assert_eq!(l["data_len"], l["step"].as_u64().unwrap() * l["height"].as_u64().unwrap());
            assert_eq!((&l["width"], &l["height"]), (&info["latest"]["width"], &info["latest"]["height"]));
            assert!(l["nonzero"].as_u64() > Some(0), "{l}");
            let rate = image["rate_hz"].as_f64().unwrap();
            assert!((IMAGE_HZ * 0.5..=IMAGE_HZ * 1.1).contains(&rate), "{rate} Hz");
        }
        assert!(matches!(depth["latest"]["encoding"].as_str(), Some("16UC1" | "32FC1")));
        let k = info["latest"]["k"].as_array().unwrap();
        assert!(k[0].as_f64() > Some(100.0) && k[8] == 1.0, "{info}");
        let edge = &t["/edgetrace/cell_1/edge"]["latest"];
        assert_eq!(edge["frame_id"], "cell_1/base");
        assert!(edge["poses"].as_u64() > Some(10), "{edge}");
        let traced = &t["/edgetrace/cell_1/traced"]["latest"];
        assert_eq!(traced["frame_id"], "cell_1/base");
        let traced_len = traced["length_m"].as_f64().unwrap();
        assert!(traced_len < 1.05 * traced_m, "{traced_len} m of {traced_m} m");
        let nodes = report["nodes"].as_array().unwrap();
        for node in ["%edgetrace%cell_1/camera", "%edgetrace%cell_1/kinematics"] {
            assert!(nodes.contains(&Value::from(node)), "{node} in {nodes:?}");
        }
    });
}
