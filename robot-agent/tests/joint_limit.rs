//! Safety: whatever the joystick does, the controller keeps every joint off its end stop.

use nalgebra::Isometry2;
use proptest::prelude::*;
use robot_agent::control::controller::{Controller, Strategy};
use robot_agent::control::desired::DesiredModel;
use robot_agent::control::follower::Law;
use robot_agent::control::kinematics::Twist;
use robot_agent::params::{Gains, Params};
use robot_agent::plant::{self, PlantKind};

/// A joystick segment: a request (v m/s, omega rad/s; possibly extreme) held for some ticks.
type Segment = (f64, f64, usize);

fn segment() -> impl proptest::strategy::Strategy<Value = Segment> {
    let v = prop_oneof![-1.0..1.0f64, Just(10.0), Just(-10.0), Just(0.0)];
    let w = prop_oneof![-5.0..5.0f64, Just(100.0), Just(-100.0), Just(0.0)];
    (v, w, 1usize..200)
}

fn law() -> impl proptest::strategy::Strategy<Value = Law> {
    prop_oneof![Just(Law::Paper), Just(Law::Feedforward), Just(Law::Path)]
}

/// Drives the kinematic plant through `segments` at 100 Hz; the first tick at which a joint
/// touches its stop is an error.
fn drive(segments: &[Segment], law: Law, modules: usize, gains: Gains) -> Result<(), String> {
    let params = Params {
        modules,
        gains,
        ..Params::default()
    };
    let strategy = Strategy {
        law,
        desired: DesiredModel::Paper,
        shaping: true,
        anti_windup: None,
    };
    let mut controller =
        Controller::new(&params, strategy, Isometry2::identity(), 0.0).expect("valid parameters");
    let mut drive = plant::build(PlantKind::Kinematic, &params, 0.0);
    for (i, &(v, w, ticks)) in segments.iter().enumerate() {
        for tick in 0..ticks {
            let out = controller.step(Twist::new(v, w), drive.reading(), 0.01);
            drive
                .step(out.wheels(), 0.01)
                .map_err(|e| format!("invalid setpoints: {e}"))?;
            let truth = drive.truth().ok_or("the plant reports no ground truth")?;
            let joints = &drive.reading().joint_rad;
            let at_stop = truth.joint_at_stop.iter().any(|s| *s);
            if at_stop
                || joints
                    .iter()
                    .any(|j| j.abs() >= params.limits.joint_max_rad)
            {
                return Err(format!(
                    "segment {i}, tick {tick}: a joint hit its stop: {joints:?}"
                ));
            }
        }
    }
    Ok(())
}

/// Found by the property test: reversing, a four-module chain jackknifes faster than the
/// follower can correct (module 1 also has joint 1 behind it to keep off its stop), so the
/// front's own turn has to be guarded.
#[test]
fn a_long_chain_reversing_into_a_hard_turn_stays_off_the_stop() {
    let segments = [
        (0.232_099_548_981_196_7, 1.982_525_898_361_226_4, 78),
        (-0.035_901_561_334_662_484, -100.0, 197),
        (0.0, 0.0, 45),
    ];
    assert_eq!(
        drive(&segments, Law::Feedforward, 4, Gains::SIMULATION),
        Ok(())
    );
}

// 256 cases by default; `PROPTEST_CASES=20000` searches harder.
proptest! {
    #[test]
    fn joint_never_reaches_its_stop(
        segments in prop::collection::vec(segment(), 1..12),
        law in law(),
        modules in 2usize..5,
        experimental in any::<bool>(),
    ) {
        let gains = if experimental { Gains::EXPERIMENTAL } else { Gains::SIMULATION };
        if let Err(e) = drive(&segments, law, modules, gains) {
            prop_assert!(false, "{}", e);
        }
    }
}
