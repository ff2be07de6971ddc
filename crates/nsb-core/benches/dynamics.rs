//! Criterion benchmarks of `nsb_core::dynamics` on the Panda at a fixed random state:
//! each function alone, and the per-step set {M, C, g, J, dJ} through `compute_all_terms`.
//!
//! `cargo bench -p nullspace-bypass --bench dynamics -- --warm-up-time 1 --measurement-time 3`
//!
//! The Panda is loaded from `assets/panda/panda.urdf`; while the URDF loader is not implemented
//! an equivalent chain (Panda kinematics, generic inertias) is built here instead.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use nsb_core::dynamics::{
    compute_all_terms, coriolis_matrix, crba, forward_kinematics, generalized_gravity, rnea, tcp_jacobian,
    tcp_jacobian_dot, velocity_kinematics,
};
use nsb_core::model::{Data, Inertia, Joint, Model, VecN, DOF};

/// The Panda's joint placements (franka_description) with generic full inertias: the cost of
/// the algorithms does not depend on the numbers.
fn fallback_panda() -> Model {
    use std::f64::consts::FRAC_PI_2 as H;
    let placements = [
        ([0.0, 0.0, 0.333], 0.0),
        ([0.0, 0.0, 0.0], -H),
        ([0.0, -0.316, 0.0], H),
        ([0.0825, 0.0, 0.0], H),
        ([-0.0825, 0.384, 0.0], -H),
        ([0.0, 0.0, 0.0], H),
        ([0.088, 0.0, 0.0], H),
    ];
    let joints: [Joint; DOF] = std::array::from_fn(|i| {
        let (t, roll) = placements[i];
        Joint {
            name: format!("panda_joint{}", i + 1),
            link: format!("panda_link{}", i + 1),
            placement: Isometry3::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_euler_angles(roll, 0.0, 0.0),
            ),
            axis: Vector3::z_axis(),
            lower: -2.8,
            upper: 2.8,
            velocity_limit: 2.1,
            effort_limit: 87.0,
        }
    });
    let bodies: [Inertia; DOF] = std::array::from_fn(|i| Inertia {
        mass: 1.0 + i as f64 * 0.3,
        com: Vector3::new(0.01, -0.02, 0.03 * i as f64),
        rotational: Matrix3::new(0.03, 0.001, -0.002, 0.001, 0.02, 0.0015, -0.002, 0.0015, 0.01),
    });
    Model {
        name: "panda-fallback".into(),
        joints,
        bodies,
        tcp_name: "panda_hand_tcp".into(),
        tcp_placement: Isometry3::translation(0.0, 0.0, 0.2104),
        gravity: Vector3::new(0.0, 0.0, -9.81),
        base: "panda_link0".into(),
        locked: Vec::new(),
    }
}

fn panda() -> Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    match nsb_core::urdf::model_from_urdf_file(path, "panda_hand_tcp") {
        Ok(model) => model,
        Err(e) => {
            eprintln!("benches/dynamics: {e}; using the built-in Panda-like chain");
            fallback_panda()
        }
    }
}

fn bench(c: &mut Criterion) {
    let model = panda();
    let mut data = Data::new(&model);
    // A fixed "random" state inside the Panda's limits.
    let q = VecN::from_column_slice(&[0.31, -0.72, -0.18, -2.11, 0.42, 1.63, 0.87]);
    let dq = VecN::from_column_slice(&[0.61, -0.35, 0.92, 0.27, -1.13, 0.58, 1.41]);
    let ddq = VecN::from_column_slice(&[1.2, 2.3, -0.8, 0.5, 3.1, -2.2, 1.7]);

    let mut group = c.benchmark_group("dynamics");
    group.bench_function("forward_kinematics", |b| b.iter(|| forward_kinematics(&model, &mut data, black_box(&q))));
    group.bench_function("velocity_kinematics", |b| {
        forward_kinematics(&model, &mut data, &q);
        b.iter(|| velocity_kinematics(&model, &mut data, black_box(&dq)))
    });
    group.bench_function("tcp_jacobian", |b| b.iter(|| *tcp_jacobian(&model, &mut data, black_box(&q))));
    group.bench_function("tcp_jacobian_dot", |b| {
        b.iter(|| *tcp_jacobian_dot(&model, &mut data, black_box(&q), black_box(&dq)))
    });
    group.bench_function("crba", |b| b.iter(|| *crba(&model, &mut data, black_box(&q))));
    group.bench_function("coriolis_matrix", |b| {
        b.iter(|| *coriolis_matrix(&model, &mut data, black_box(&q), black_box(&dq)))
    });
    group.bench_function("generalized_gravity", |b| b.iter(|| *generalized_gravity(&model, &mut data, black_box(&q))));
    group.bench_function("rnea", |b| {
        b.iter(|| *rnea(&model, &mut data, black_box(&q), black_box(&dq), black_box(&ddq)))
    });
    group.bench_function("compute_all_terms (M, C, g, J, dJ)", |b| {
        b.iter(|| {
            compute_all_terms(&model, &mut data, black_box(&q), black_box(&dq));
            black_box(&data.coriolis);
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
