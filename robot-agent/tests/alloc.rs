//! The control step must not allocate: checked with an allocator that aborts on allocation
//! inside `assert_no_alloc` (which only checks in builds with debug assertions).
#![cfg(debug_assertions)]

use assert_no_alloc::{AllocDisabler, assert_no_alloc};
use nalgebra::Isometry2;
use robot_agent::control::controller::{Controller, Strategy};
use robot_agent::control::desired::DesiredModel;
use robot_agent::control::follower::Law;
use robot_agent::control::kinematics::{Twist, WheelPair};
use robot_agent::params::{MAX_MODULES, Params};
use robot_agent::plant::{self, PlantKind};

#[global_allocator]
static ALLOCATOR: AllocDisabler = AllocDisabler;

#[test]
fn control_step_does_not_allocate() {
    for law in [Law::Paper, Law::Feedforward, Law::Path] {
        for modules in [2, 5] {
            let params = Params {
                modules,
                ..Params::default()
            };
            let strategy = Strategy {
                law,
                desired: DesiredModel::Exact,
                shaping: true,
                anti_windup: None,
            };
            let mut controller = Controller::new(&params, strategy, Isometry2::identity(), 0.1)
                .expect("valid parameters");
            let mut drive = plant::build(PlantKind::Kinematic, &params, 0.1);
            for tick in 0..500 {
                let request = Twist::new(0.1, if tick > 100 { 0.2 } else { 0.0 });
                // Only the controller's step is checked; the plant is the world, not the robot.
                let wheels = assert_no_alloc(|| {
                    let out = controller.step(request, drive.reading(), 0.01);
                    let mut w = [WheelPair::default(); MAX_MODULES];
                    w[..modules].copy_from_slice(out.wheels());
                    w
                });
                drive
                    .step(&wheels[..modules], 0.01)
                    .expect("valid setpoints");
            }
        }
    }
}
