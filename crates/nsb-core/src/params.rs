//! placeholder
/// placeholder
pub struct Params;
/// placeholder
pub enum Gain { /// a
Scalar(f64) }
