//! Proves that every dynamics function is allocation-free: a counting global allocator, the
//! model and `Data` built first, the counter reset, then 10,000 evaluations of each function;
//! the count must stay 0. One test only in this binary, so no other test thread allocates
//! while it counts.

use nsb_core::dynamics::{
    compute_all_terms, coriolis_matrix, crba, forward_kinematics, generalized_gravity, rnea, tcp_jacobian,
    tcp_jacobian_dot, velocity_kinematics,
};
use nsb_core::model::{Data, Model, VecN};

mod common;

use common::hand_panda::panda_by_hand;

#[global_allocator]
static GLOBAL: common::Counting = common::Counting;

fn urdf_panda() -> Option<Model> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    nsb_core::urdf::model_from_urdf_file(path, "panda_hand_tcp").ok()
}

#[test]
fn dynamics_functions_do_not_allocate() {
    const N: usize = 10_000;
    let mut models = vec![panda_by_hand()];
    models.extend(urdf_panda());
    for model in &models {
        let mut data = Data::new(model);
        let q0 = VecN::from_column_slice(&[0.1, -0.4, 0.2, -2.0, 0.3, 1.6, 0.5]);
        let dq0 = VecN::from_column_slice(&[0.5, -0.3, 0.8, 0.2, -1.0, 0.6, 1.2]);
        let ddq0 = VecN::from_column_slice(&[1.0, 2.0, -1.0, 0.5, 3.0, -2.0, 1.5]);
        let mut sink = 0.0;
        let before = common::allocations();
        for k in 0..N {
            // Vary the state so nothing is optimised into a constant.
            let t = k as f64 * 1e-4;
            let q = q0.add_scalar(t);
            let dq = dq0.add_scalar(-t);
            forward_kinematics(model, &mut data, &q);
            velocity_kinematics(model, &mut data, &dq);
            sink += tcp_jacobian(model, &mut data, &q)[(0, 1)];
            sink += tcp_jacobian_dot(model, &mut data, &q, &dq)[(1, 2)];
            sink += crba(model, &mut data, &q)[(2, 3)];
            sink += coriolis_matrix(model, &mut data, &q, &dq)[(3, 4)];
            sink += generalized_gravity(model, &mut data, &q)[4];
            sink += rnea(model, &mut data, &q, &dq, &ddq0)[5];
            compute_all_terms(model, &mut data, &q, &dq);
            sink += data.mass_matrix[(6, 6)] + data.coriolis[(0, 6)] + data.tcp_position.x;
        }
        let count = common::allocations() - before;
        assert!(sink.is_finite());
        assert_eq!(count, 0, "{count} allocations in {N} evaluations of the dynamics ({})", model.name);
    }
    // The counter does count: one allocation is seen.
    let before = common::allocations();
    let v: Vec<u8> = std::hint::black_box(Vec::with_capacity(16));
    assert!(common::allocations() > before);
    drop(v);
}
