//! `ControllerBatch::step` once built, with and without a measured period: nothing allocated on
//! one thread (the caller's); with a rayon pool, only rayon's (the boxed job of each worker's
//! share, and its queue's blocks; the members' steps allocate nothing, as on one thread);
//! nothing for a step refused for one member's bad input.
//! Without libtest (`harness = false`): the process's only threads are this one and the
//! batch's pool, so the count over all threads is exactly the batch's.

mod common;

use std::sync::Arc;

use nsb_core::{ControllerBatch, Params, Variant};

#[global_allocator]
static GLOBAL: common::Counting = common::Counting;

const MEMBERS: usize = 16;
const DOF: usize = 7;
const STEPS: usize = 6300;
/// Jobs per block of crossbeam-deque's `Injector` (its `BLOCK_CAP`).
const INJECTOR_BLOCK: usize = 63;

fn main() {
    let model = Arc::new(common::panda());
    for threads in [1, 2] {
        for variant in Variant::ALL {
            // Members differ in tank size, so the edge rules fire at different steps.
            let params =
                (0..MEMBERS).map(|i| Params { tank_initial: 0.05 * (i + 1) as f64, ..Params::default() }).collect();
            let mut batch = ControllerBatch::new(Arc::clone(&model), params, variant, threads).unwrap();
            let q0 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
            let mut q = vec![0.0; MEMBERS * DOF];
            let mut dq = vec![0.0; MEMBERS * DOF];
            let mut torque = vec![0.0; MEMBERS * DOF];
            for (i, chunk) in q.chunks_exact_mut(DOF).enumerate() {
                chunk.copy_from_slice(&q0);
                chunk[0] += 0.01 * i as f64;
            }
            batch.reset(&q).unwrap();
            let mut step = |k: usize, q: &mut [f64], dq: &mut [f64], torque: &mut [f64]| {
                let t = k as f64 * 1e-3;
                for (i, (q, dq)) in q.chunks_exact_mut(DOF).zip(dq.chunks_exact_mut(DOF)).enumerate() {
                    for j in 0..DOF {
                        dq[j] = 0.3 * (t * (1.0 + 0.2 * j as f64) + i as f64).sin();
                        q[j] += 1e-3 * dq[j];
                    }
                }
                let period = if k % 3 == 0 { Some(1.2e-3) } else { None };
                batch.step(q, dq, period, torque)
            };
            // Warm up: rayon starts its workers lazily and their first jobs set up thread-locals.
            for k in 0..50 {
                step(k, &mut q, &mut dq, &mut torque).unwrap();
            }
            let before = common::allocations_all_threads();
            for k in 50..STEPS + 50 {
                step(k, &mut q, &mut dq, &mut torque).unwrap();
            }
            let allocated = common::allocations_all_threads() - before;
            // Member 3's NaN position is refused before any member steps: that error path
            // allocates nothing either.
            let saved = q[3 * DOF + 2];
            q[3 * DOF + 2] = f64::NAN;
            let before_error = common::allocations_all_threads();
            let error = step(STEPS + 50, &mut q, &mut dq, &mut torque).unwrap_err();
            assert_eq!(common::allocations_all_threads() - before_error, 0, "the refused step allocated");
            assert_eq!(error.member, Some(3));
            q[3 * DOF + 2] = saved;
            // One thread: the caller's, no rayon, nothing. A pool: each step spawns one job per
            // worker (rayon boxes a spawned job: one allocation), and the spawns go through the
            // pool's injector queue (crossbeam's `Injector`, a list of 63-slot blocks, a new block
            // every 63 pushes).
            let jobs = STEPS * (threads - 1);
            let bound = if threads == 1 { 0 } else { jobs + jobs.div_ceil(INJECTOR_BLOCK) };
            assert!(
                allocated <= bound,
                "{threads} thread(s), {variant:?}: {allocated} allocations in {STEPS} steps (bound {bound})"
            );
            eprintln!("alloc_batch: {threads} thread(s), {variant:?}: {allocated} allocations in {STEPS} steps of {MEMBERS} members");
            assert!(torque.iter().all(|t| t.is_finite()));
        }
    }
}
