//! Safety: whatever the joystick does, the controller keeps every joint off its end stop.

use nalgebra::Isometry2;
use proptest::prelude::*;
use robot_agent::control::controller::{Controller, Strategy};
use robot_agent::control::desired::DesiredModel;
use robot_agent::control::follower::Law;
use robot_agent::control::kinematics::Twist;
use robot_agent::params::{Gains, Params};
use robot_agent::plant::{self, PlantKind};

/// A joystick segment: a request (possibly extreme) held for some ticks.
fn segment() -> impl proptest::strategy::Strategy<Value = (f64, f64, usize)> {
    let v = prop_oneof![-1.0..1.0f64, Just(10.0), Just(-10.0), Just(0.0)];
    let w = prop_oneof![-5.0..5.0f64, Just(100.0), Just(-100.0), Just(0.0)];
    (v, w, 1usize..200)
}

fn law() -> impl proptest::strategy::Strategy<Value = Law> {
    prop_oneof![Just(Law::Paper), Just(Law::Feedforward), Just(Law::Path)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn joint_never_reaches_its_stop(
        segments in prop::collection::vec(segment(), 1..12),
        law in law(),
        modules in 2usize..5,
        experimental in any::<bool>(),
    ) {
        let gains = if experimental { Gains::EXPERIMENTAL } else { Gains::SIMULATION };
        let params = Params { modules, gains, ..Params::default() };
        let strategy = Strategy { law, desired: DesiredModel::Paper, shaping: true };
        let mut controller = Controller::new(&params, strategy, Isometry2::identity(), 0.0);
        let mut drive = plant::build(PlantKind::Kinematic, &params, 0.0);
        for (v, w, ticks) in segments {
            for _ in 0..ticks {
                let out = controller.step(Twist::new(v, w), drive.reading(), 0.01);
                drive.step(out.wheels(), 0.01).expect("the controller sends valid setpoints");
                let truth = drive.truth().expect("simulated");
                for (j, at_stop) in truth.joint_at_stop.iter().enumerate() {
                    prop_assert!(!at_stop, "joint {} hit its stop: {:?}", j, drive.reading().joint_rad);
                }
                for j in &drive.reading().joint_rad {
                    prop_assert!(j.abs() < params.limits.joint_max_rad);
                }
            }
        }
    }
}
