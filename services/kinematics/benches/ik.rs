//! IK speed: full-pose solves of the Mover6 from a nearby seed (the trace
//! loop's case: the previous solution) and from the home configuration.

use criterion::{Criterion, criterion_group, criterion_main};
use edgetrace_kinematics::ik::{IkOptions, solve};
use edgetrace_kinematics::robot::RobotModel;
use std::hint::black_box;

fn bench_ik(c: &mut Criterion) {
    let robot = RobotModel::mover6();
    let opts = IkOptions::default();
    let q = [0.4, 0.3, 0.5, -0.6, -0.7, 0.9];
    let target = robot.forward(&q).expect("six joints");
    let near: Vec<f64> = q.iter().map(|v| v + 0.02).collect();
    let home = robot.home();
    // Time successful solves only.
    assert!(solve(&robot, &target, &near, &opts).is_ok());
    assert!(solve(&robot, &target, &home, &opts).is_ok());
    c.bench_function("ik_mover6_near_seed", |b| {
        b.iter(|| solve(&robot, black_box(&target), black_box(&near), &opts))
    });
    c.bench_function("ik_mover6_from_home", |b| {
        b.iter(|| solve(&robot, black_box(&target), black_box(&home), &opts))
    });
}

criterion_group!(benches, bench_ik);
criterion_main!(benches);
