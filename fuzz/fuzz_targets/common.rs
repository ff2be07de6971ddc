//! Shared input types of the fuzz targets: numbers biased towards the interesting ones.
#![allow(dead_code)]

use arbitrary::Arbitrary;

/// An f64 drawn so that special values and every decade are likely, not just the bit patterns
/// of uniformly random bytes.
#[derive(Arbitrary, Debug, Clone, Copy)]
pub enum Num {
    /// One of [`SPECIAL`].
    Special(u8),
    /// `±10^(e/8 − 8)`: 1e-8 … 1e8 in 1/8 decades.
    Decade(bool, u8),
    /// In `[-1, 1]` with 16-bit resolution.
    Unit(i16),
    /// Any bit pattern (NaNs, subnormals, ±inf, huge).
    Raw(f64),
}

/// Values that break arithmetic.
pub const SPECIAL: [f64; 16] = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::MIN_POSITIVE,
    5e-324,
    -5e-324,
    f64::MAX,
    f64::MIN,
    f64::EPSILON,
    1e-300,
    1e300,
    std::f64::consts::PI,
];

impl Num {
    pub fn get(self) -> f64 {
        match self {
            Num::Special(i) => SPECIAL[i as usize % SPECIAL.len()],
            Num::Decade(negative, e) => {
                let v = 10f64.powf(e as f64 / 8.0 - 8.0);
                if negative {
                    -v
                } else {
                    v
                }
            }
            Num::Unit(i) => i as f64 / i16::MAX as f64,
            Num::Raw(v) => v,
        }
    }
}

/// The Panda bundled in `assets/panda` (compiled in; not a copy in the fuzz tree).
pub const PANDA_URDF: &str = include_str!("../../assets/panda/panda.urdf");

/// What a loaded model must satisfy (the loader's validation, urdf.rs module docs).
pub fn check_model(model: &nsb_core::model::Model) {
    for (i, joint) in model.joints.iter().enumerate() {
        // Continuous joints have limits ±inf (urdf.rs); never NaN.
        assert!(joint.lower < joint.upper, "joint {i} limits");
        assert!(joint.effort_limit.is_finite() && joint.effort_limit > 0.0, "joint {i} effort");
        assert!(joint.velocity_limit.is_finite() && joint.velocity_limit > 0.0, "joint {i} velocity");
    }
    for (i, body) in model.bodies.iter().enumerate() {
        // Massless bodies are allowed as long as M is regular (checked at load).
        assert!(body.mass.is_finite() && body.mass >= 0.0, "body {i} mass {}", body.mass);
    }
}
