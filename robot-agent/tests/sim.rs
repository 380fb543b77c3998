//! The simulator against the paper's claims and our own goals.

use robot_agent::control::controller::Strategy;
use robot_agent::control::desired::DesiredModel;
use robot_agent::control::follower::Law;
use robot_agent::params::{Gains, Params};
use robot_agent::plant::PlantKind;
use robot_agent::sim::{self, Metrics, Scenario};

fn scenario(plant: PlantKind, speed: f64, law: Law, gains: Gains) -> Scenario {
    Scenario {
        speed_m_s: speed,
        plant,
        strategy: Strategy {
            law,
            desired: DesiredModel::Paper,
            shaping: true,
        },
        params: Params {
            gains,
            ..Params::default()
        },
        ..Scenario::default()
    }
}

fn metrics(s: &Scenario) -> Metrics {
    sim::run(s, |_| {}).expect("scenario runs").metrics
}

#[test]
fn paper_law_converges_and_faster_in_path_length_at_low_speed() {
    let slow = metrics(&scenario(
        PlantKind::Kinematic,
        0.08,
        Law::Paper,
        Gains::SIMULATION,
    ));
    let fast = metrics(&scenario(
        PlantKind::Kinematic,
        0.20,
        Law::Paper,
        Gains::SIMULATION,
    ));
    for m in [&slow, &fast] {
        // The rear settles on the front's path and the front holds its commanded 1 m circle.
        assert!(m.settle_time_s.is_some(), "{m:?}");
        assert!(m.rear_xtrack_final_m.abs() < 0.002, "{m:?}");
        assert!((m.front_radius_m.expect("fit") - 1.0).abs() < 1e-3);
        assert!((m.rear_radius_m.expect("fit") - 1.0).abs() < 5e-3);
    }
    let (d_slow, d_fast) = (
        slow.settle_distance_m.expect("settled"),
        fast.settle_distance_m.expect("settled"),
    );
    assert!(
        d_slow < d_fast,
        "settling distance {d_slow} m at 8 cm/s vs {d_fast} m at 20 cm/s"
    );
    // The turn-entry transient of the paper's law is about 2 cm at R = 1 m.
    assert!(
        (0.012..0.035).contains(&slow.rear_xtrack_max_m),
        "{}",
        slow.rear_xtrack_max_m
    );
}

#[test]
fn experimental_gains_leave_a_steady_error_of_omega_over_kp() {
    let m = metrics(&scenario(
        PlantKind::Kinematic,
        0.08,
        Law::Paper,
        Gains::EXPERIMENTAL,
    ));
    // Nearly pure P on phi_dot = w - u: the joint settles where Kp e = w, e = 0.08 / 0.35.
    let expected = 0.08 / 0.35;
    assert!(
        (m.joint_error_final_rad - expected).abs() < 0.1 * expected,
        "{} vs {expected}",
        m.joint_error_final_rad
    );
}

#[test]
fn path_law_cuts_the_turn_entry_transient_four_fold() {
    for speed in [0.08, 0.20] {
        let paper = metrics(&scenario(
            PlantKind::Kinematic,
            speed,
            Law::Paper,
            Gains::SIMULATION,
        ));
        let path = metrics(&scenario(
            PlantKind::Kinematic,
            speed,
            Law::Path,
            Gains::SIMULATION,
        ));
        assert!(
            path.rear_xtrack_max_m * 4.0 < paper.rear_xtrack_max_m,
            "at {speed} m/s: path {} m vs paper {} m",
            path.rear_xtrack_max_m,
            paper.rear_xtrack_max_m
        );
        // ...without hurting the steady state.
        assert!(path.rear_xtrack_final_m.abs() <= paper.rear_xtrack_final_m.abs() + 2e-4);
    }
}

#[test]
fn straight_driving_keeps_the_joint_at_zero() {
    for plant in [PlantKind::Kinematic, PlantKind::Trailer] {
        for law in [Law::Paper, Law::Feedforward, Law::Path] {
            let s = Scenario {
                straight_m: 2.0,
                duration_s: Some(20.0),
                ..scenario(plant, 0.1, law, Gains::SIMULATION)
            };
            let m = metrics(&s);
            assert!(
                m.joint_max_rad < 1e-9,
                "{plant:?} {law:?}: {}",
                m.joint_max_rad
            );
            assert!(m.rear_xtrack_max_m < 1e-9);
        }
    }
}

#[test]
fn bad_scenarios_are_refused() {
    let base = Scenario::default();
    for bad in [
        Scenario {
            speed_m_s: -0.1,
            ..base.clone()
        },
        Scenario {
            speed_m_s: f64::NAN,
            ..base.clone()
        },
        Scenario {
            speed_m_s: 1.0,
            ..base.clone()
        },
        Scenario {
            radius_m: 0.2,
            ..base.clone()
        },
        Scenario {
            radius_m: 0.0,
            ..base.clone()
        },
        Scenario {
            duration_s: Some(-1.0),
            ..base.clone()
        },
        Scenario {
            params: Params {
                modules: 1,
                ..Params::default()
            },
            ..base.clone()
        },
    ] {
        assert!(bad.validate().is_err(), "{bad:?}");
    }
    base.validate().expect("the default scenario is valid");
}

#[test]
fn longer_chains_follow_too() {
    let s = Scenario {
        params: Params {
            modules: 4,
            ..Params::default()
        },
        ..scenario(PlantKind::Kinematic, 0.1, Law::Path, Gains::SIMULATION)
    };
    let m = metrics(&s);
    assert!(m.settle_time_s.is_some(), "{m:?}");
    assert!(m.rear_xtrack_max_m < 0.01, "{m:?}");
}
