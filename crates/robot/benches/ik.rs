//! IK speed for both shipped arms, the built-in Mover6 and the UR5e loaded from
//! `deploy/robots/ur5e.urdf`: full-pose solves from a nearby seed (the trace
//! loop's case: the previous point's solution, 0.02 rad off on every joint) and
//! from the home configuration.

use criterion::{Criterion, criterion_group, criterion_main};
use edgetrace_robot::ik::{IkOptions, solve};
use edgetrace_robot::robot::RobotModel;
use std::hint::black_box;
use std::path::Path;

fn bench_arm(c: &mut Criterion, label: &str, robot: &RobotModel, q: &[f64]) {
    let opts = IkOptions::default();
    let target = robot.forward(q).expect("one value per joint");
    let near: Vec<f64> = q.iter().map(|v| v + 0.02).collect();
    let home = robot.home();
    // Time successful solves only.
    assert!(solve(robot, &target, &near, &opts).is_ok());
    assert!(solve(robot, &target, &home, &opts).is_ok());
    c.bench_function(&format!("ik_{label}_near_seed"), |b| {
        b.iter(|| solve(robot, black_box(&target), black_box(&near), &opts))
    });
    c.bench_function(&format!("ik_{label}_from_home"), |b| {
        b.iter(|| solve(robot, black_box(&target), black_box(&home), &opts))
    });
}

fn bench_ik(c: &mut Criterion) {
    let mover6 = RobotModel::mover6();
    bench_arm(c, "mover6", &mover6, &[0.4, 0.3, 0.5, -0.6, -0.7, 0.9]);
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/robots/ur5e.urdf");
    let ur5e = edgetrace_robot::urdf::load(&urdf).expect("the shipped UR5e URDF");
    bench_arm(c, "ur5e", &ur5e, &[0.4, -1.2, 1.5, -1.9, -1.6, 0.9]);
}

criterion_group!(benches, bench_ik);
criterion_main!(benches);
