//! Dynamic plant (being written).
use crate::params::Params;
/// Placeholder.
pub struct DynamicPlant;
impl DynamicPlant { /// Placeholder.
pub fn new(_p: &Params, _v: f64) -> Self { Self } }
impl super::Drive for DynamicPlant {
    fn modules(&self) -> usize { 2 }
    fn step(&mut self, _s: &[crate::control::kinematics::WheelPair], _dt: f64) -> Result<(), super::DriveError> { Err(super::DriveError::Link("not built".into())) }
    fn reading(&self) -> &super::Reading { unreachable!() }
}
