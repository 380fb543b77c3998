//! Kinematic chain plant (being written).
use crate::params::Params;
/// Follower model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Followers { /// Wheel-steered, sliding.
Steered, /// Passive trailers.
Passive }
/// Placeholder.
pub struct KinematicPlant;
impl KinematicPlant { /// Placeholder.
pub fn new(_p: &Params, _f: Followers, _v: f64) -> Self { Self } }
impl super::Drive for KinematicPlant {
    fn modules(&self) -> usize { 2 }
    fn step(&mut self, _s: &[crate::control::kinematics::WheelPair], _dt: f64) -> Result<(), super::DriveError> { Err(super::DriveError::Link("not built".into())) }
    fn reading(&self) -> &super::Reading { unreachable!() }
}
