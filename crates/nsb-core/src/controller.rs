//! placeholder
/// placeholder
pub struct Controller;
/// placeholder
pub struct ControllerState;
/// placeholder
pub struct Report;
/// placeholder
pub enum Variant { /// a
 Bypass, /// b
 ConstantGain }
