//! Which compiled copy of the hot code runs: [`Controller::step`](crate::Controller::step) and
//! [`compute_all_terms`](crate::dynamics::compute_all_terms) are each compiled twice, once for
//! any CPU of the target and, on x86-64, once more for x86-64-v3 (AVX2, FMA, BMI1/2, LZCNT,
//! MOVBE, F16C: Intel since Haswell, AMD since Excavator/Zen), and the copy is chosen at run time
//! from what the CPU reports. So a wheel built for baseline x86-64 still runs on any lab machine,
//! and a machine that has AVX2 runs the step in ~16 % fewer instructions (4-wide instead of
//! 2-wide vector arithmetic in the fixed-size matrix products).
//!
//! Both copies compute bit-identical results: the same IEEE operations in the same order on
//! every lane. Rust never contracts `a·b + c` into a fused multiply-add (only an explicit
//! `mul_add` is one, and it rounds once on both copies), and `sin`, `cos`, `atan2` are the
//! same libm calls. The tests step both copies side by side and compare every report field
//! bit for bit.
//!
//! The hot functions the step calls are `#[inline(always)]` so that each copy holds all of them
//! compiled for its features (a function a `#[target_feature]` function calls without
//! inlining keeps the baseline code).

/// A compiled copy of the hot code (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CodePath {
    /// Compiled for the target's baseline (SSE2 on x86-64): runs on every CPU.
    Portable,
    /// Compiled for x86-64-v3 (AVX2, FMA, BMI1, BMI2, LZCNT, MOVBE, F16C).
    X86_64V3,
}

impl CodePath {
    /// Every code path, portable first.
    pub const ALL: [CodePath; 2] = [CodePath::Portable, CodePath::X86_64V3];

    /// The fastest copy this CPU can run: what [`Controller::new`](crate::Controller::new)
    /// chooses and what [`compute_all_terms`](crate::dynamics::compute_all_terms) runs.
    /// The CPU is queried once per process (the answer is cached).
    #[inline]
    pub fn fastest() -> CodePath {
        if CodePath::X86_64V3.is_supported() {
            CodePath::X86_64V3
        } else {
            CodePath::Portable
        }
    }

    /// Whether this CPU (and this build's target architecture) can run the copy.
    #[inline]
    pub fn is_supported(self) -> bool {
        match self {
            CodePath::Portable => true,
            CodePath::X86_64V3 => x86_64_v3_supported(),
        }
    }

    /// The name used in reports, the Python binding and the docs: `"portable"`, `"x86-64-v3"`.
    pub fn name(self) -> &'static str {
        match self {
            CodePath::Portable => "portable",
            CodePath::X86_64V3 => "x86-64-v3",
        }
    }

    /// The code path called `name` ([`CodePath::name`]), if any.
    pub fn from_name(name: &str) -> Option<CodePath> {
        CodePath::ALL.into_iter().find(|path| path.name() == name)
    }
}

/// Whether the CPU has every feature of [`CodePath::X86_64V3`]: one relaxed load after the
/// first call (the dispatch in `compute_all_terms` asks on every call).
#[inline]
pub(crate) fn x86_64_v3_supported() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::atomic::{AtomicU8, Ordering};
        const UNKNOWN: u8 = 0;
        const YES: u8 = 1;
        const NO: u8 = 2;
        static SUPPORTED: AtomicU8 = AtomicU8::new(UNKNOWN);
        match SUPPORTED.load(Ordering::Relaxed) {
            YES => true,
            NO => false,
            _ => {
                // The feature list of `compiled_for_x86_64_v3!`.
                let supported = std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                    && std::arch::is_x86_feature_detected!("bmi1")
                    && std::arch::is_x86_feature_detected!("bmi2")
                    && std::arch::is_x86_feature_detected!("lzcnt")
                    && std::arch::is_x86_feature_detected!("movbe")
                    && std::arch::is_x86_feature_detected!("f16c");
                SUPPORTED.store(if supported { YES } else { NO }, Ordering::Relaxed);
                supported
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Marks an `unsafe fn` as [`CodePath::X86_64V3`]'s copy: compiled with x86-64-v3's features
/// (the one place that lists them, with [`x86_64_v3_supported`]) and never inlined into a caller
/// without them. Its body calls an `#[inline(always)]` function, which is thereby compiled
/// for those features; the caller checks [`x86_64_v3_supported`] first.
macro_rules! compiled_for_x86_64_v3 {
    ($(#[$meta:meta])* $vis:vis unsafe fn $($rest:tt)*) => {
        $(#[$meta])*
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,movbe,f16c")]
        #[inline(never)]
        $vis unsafe fn $($rest)*
    };
}
pub(crate) use compiled_for_x86_64_v3;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::books::BookKeeping;
    use crate::{Controller, Params, Variant};

    fn panda() -> crate::Model {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
        crate::urdf::model_from_urdf_file(path, crate::urdf::PANDA_TCP).expect("panda")
    }

    type Input = ([f64; 7], [f64; 7], Option<[f64; 6]>);

    /// Four input sequences that reach the step's edge cases: a smooth motion; a motion pushed by
    /// a measured wrench that grows fourfold halfway (empties the budget and the tank); a jerky
    /// random walk with a random wrench every third step; a fast walk through the stretched,
    /// singular poses (some steps refused by the velocity bound, so the error path is compared
    /// too).
    fn sequences() -> Vec<(&'static str, Vec<Input>)> {
        const Q0: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
        const A: [f64; 7] = [1.0, 0.8, 0.6, 0.5, 0.7, 0.4, 0.9];
        const F: [f64; 7] = [0.5, 0.7, 0.3, 0.9, 0.6, 0.4, 0.8];
        let w = |i: usize| 2.0 * std::f64::consts::PI * F[i];
        let smooth = (0..1200)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let q = std::array::from_fn(|i| Q0[i] + 0.3 * A[i] * (w(i) * t).sin());
                let dq = std::array::from_fn(|i| 0.3 * A[i] * w(i) * (w(i) * t).cos());
                (q, dq, None)
            })
            .collect();
        let pushed = (0..3000)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let gain = if k > 1500 { 4.0 } else { 1.0 };
                let wrench =
                    [30.0 * (3.0 * t).sin(), -20.0 * (2.0 * t).cos(), 15.0, 2.0 * (5.0 * t).sin(), -1.0, 3.0 * t.cos()]
                        .map(|f| f * gain);
                let q = std::array::from_fn(|i| Q0[i] + 0.5 * A[i] * (w(i) * t).sin());
                let dq = std::array::from_fn(|i| 0.5 * A[i] * w(i) * (w(i) * t).cos());
                (q, dq, Some(wrench))
            })
            .collect();
        // A fixed pseudo-random sequence (splitmix64), uniform in [−1, 1).
        let mut seed = 7u64;
        let mut uniform = move || {
            seed = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = seed;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as f64 / 2f64.powi(63) - 1.0
        };
        let (lower, upper) = ([-2.8, -1.7, -2.8, -3.0, -2.8, 0.0, -2.8], [2.8, 1.7, 2.8, -0.1, 2.8, 3.7, 2.8]);
        let mut q = Q0;
        let jerky = (0..2000)
            .map(|k| {
                let dq: [f64; 7] = std::array::from_fn(|_| 1.4 * uniform());
                q = std::array::from_fn(|i| (q[i] + 1e-3 * dq[i] + 3e-3 * uniform()).clamp(lower[i], upper[i]));
                let wrench = (k % 3 == 0).then(|| std::array::from_fn(|_| 17.0 * uniform()));
                (q, dq, wrench)
            })
            .collect();
        let targets = [
            [0.0; 7],
            [0.0, 0.0, 0.0, -0.05, 0.0, 0.0, 0.0],
            [0.5, 0.3, 0.0, -1e-9, 0.0, 1.5, 0.0],
            Q0,
            [0.0, 0.4, 0.0, -0.3, 0.0, 0.0, 0.0],
        ];
        let mut singular = Vec::new();
        let mut q = Q0;
        for target in targets {
            for _ in 0..400 {
                let next: [f64; 7] = std::array::from_fn(|i| q[i] + (target[i] - q[i]) * 0.02);
                let dq = std::array::from_fn(|i| (next[i] - q[i]) / 1e-3);
                q = next;
                singular.push((q, dq, None));
            }
            singular.extend(std::iter::repeat_n((target, [0.0; 7], None), 50));
            q = target;
        }
        vec![("smooth", smooth), ("pushed", pushed), ("jerky", jerky), ("singular", singular)]
    }

    /// The x86-64-v3 copy of the step against the portable one, both variants, both book modes,
    /// on every sequence: each step's result (report or error) and the final state bit for bit
    /// (`{:?}` prints every f64 as its shortest round trip, so equal text is equal bits, sign of
    /// zero included). The portable copy is the oracle: it is the code every earlier agreement
    /// test (Pinocchio, the independent reference controller) checked.
    #[test]
    fn code_paths_step_bit_identically() {
        if !CodePath::X86_64V3.is_supported() {
            eprintln!("SKIPPED code_paths_step_bit_identically: this CPU has no x86-64-v3 (AVX2, FMA, BMI)");
            return;
        }
        let model = panda();
        let sequences = sequences();
        let (mut refused, mut steps) = (0, 0);
        for variant in [Variant::Bypass, Variant::ConstantGain] {
            for books in [BookKeeping::Paper, BookKeeping::Sampled] {
                let params = Params { books, ..Params::default() };
                for (name, inputs) in &sequences {
                    let mut controllers = CodePath::ALL.map(|path| {
                        let mut c = Controller::new(model.clone(), params.clone(), variant).unwrap();
                        c.set_code_path(path).unwrap();
                        assert_eq!(c.code_path(), path);
                        c
                    });
                    for (k, (q, dq, wrench)) in inputs.iter().enumerate() {
                        let results = controllers.each_mut().map(|c| {
                            let result = match wrench {
                                Some(w) => c.step_with_wrench(q, dq, w),
                                None => c.step(q, dq),
                            };
                            format!("{result:?}")
                        });
                        assert_eq!(results[0], results[1], "{name}, {variant:?}, {books:?}, step {k}");
                        refused += usize::from(results[0].starts_with("Err"));
                        steps += 1;
                    }
                    let states = controllers.each_ref().map(|c| format!("{:?}", c.state()));
                    assert_eq!(states[0], states[1], "{name}, {variant:?}, {books:?}: final state");
                }
            }
        }
        // The singular walk has refused steps (the error path is compared too), not all of them.
        assert!(refused > 0 && refused < steps / 10, "{refused} of {steps} steps refused");
    }

    /// `compute_all_terms` (the fastest copy) against its portable body, bit for bit, on states
    /// across the Panda's range.
    #[test]
    fn code_paths_compute_all_terms_bit_identically() {
        if !CodePath::X86_64V3.is_supported() {
            eprintln!("SKIPPED code_paths_compute_all_terms_bit_identically: this CPU has no x86-64-v3");
            return;
        }
        let model = panda();
        let (mut fast, mut portable) = (crate::Data::new(&model), crate::Data::new(&model));
        for k in 0..200 {
            let f = |i: usize, a: f64| ((k * 7 + i) as f64 * a).sin();
            let q = crate::model::VecN::from_fn(|i, _| 2.0 * f(i, 0.37));
            let dq = crate::model::VecN::from_fn(|i, _| 3.0 * f(i, 1.13));
            crate::dynamics::compute_all_terms(&model, &mut fast, &q, &dq);
            crate::dynamics::compute_all_terms_portable(&model, &mut portable, &q, &dq);
            assert_eq!(format!("{fast:?}"), format!("{portable:?}"), "state {k}");
        }
    }

    #[test]
    fn names_round_trip() {
        for path in CodePath::ALL {
            assert_eq!(CodePath::from_name(path.name()), Some(path));
        }
        assert_eq!(CodePath::from_name("avx512"), None);
        assert!(CodePath::Portable.is_supported());
        assert!(CodePath::fastest().is_supported());
    }
}
