//! One full `Controller::step` (dynamics included) for both variants, on a moving arm, with the
//! paper's books (the default) and the sampled ones, on the fastest code path this CPU runs
//! (`nsb_core::cpu`); and the portable copy of the first two, for the ratio between the copies.

use criterion::{criterion_group, criterion_main, Criterion};
use nsb_core::{CodePath, Controller, Params, Variant};

fn panda() -> nsb_core::Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    nsb_core::urdf::model_from_urdf_file(path, nsb_core::urdf::PANDA_TCP).expect("bundled Panda")
}

fn step(c: &mut Criterion) {
    let sampled = Params { books: nsb_core::books::BookKeeping::Sampled, ..Params::default() };
    let fastest = CodePath::fastest();
    for (name, variant, params, path) in [
        ("step_bypass", Variant::Bypass, Params::default(), fastest),
        ("step_constant_gain", Variant::ConstantGain, Params::default(), fastest),
        ("step_bypass_sampled", Variant::Bypass, sampled.clone(), fastest),
        ("step_constant_gain_sampled", Variant::ConstantGain, sampled, fastest),
        ("step_bypass_portable", Variant::Bypass, Params::default(), CodePath::Portable),
        ("step_constant_gain_portable", Variant::ConstantGain, Params::default(), CodePath::Portable),
    ] {
        let mut controller = Controller::new(panda(), params, variant).unwrap();
        controller.set_code_path(path).unwrap();
        let q = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
        let dq = [0.1, -0.2, 0.15, 0.1, -0.05, 0.2, 0.1];
        controller.step(&q, &dq).unwrap();
        c.bench_function(name, |b| {
            b.iter(|| {
                let report = controller.step(std::hint::black_box(&q), std::hint::black_box(&dq)).unwrap();
                std::hint::black_box(report.torque[0])
            })
        });
    }
}

criterion_group!(benches, step);
criterion_main!(benches);
