//! The simulator against the paper's claims and our own goals.

use robot_agent::control::controller::Strategy;
use robot_agent::control::desired::{self, DesiredModel};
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
            anti_windup: None,
        },
        params: Params {
            gains,
            ..Params::default()
        },
        ..Scenario::default()
    }
}

fn metrics(s: &Scenario) -> Metrics {
    sim::run(s, |_| {}, |_| {}).expect("scenario runs").metrics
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

/// Three circles at three speeds: (speed m/s, radius m).
const CIRCLES: [(f64, f64); 3] = [(0.05, 1.5), (0.08, 1.0), (0.15, 1.2)];

/// The paper's law on the kinematic plant driving into `radius` at `speed`.
fn paper_circle(speed: f64, radius: f64, gains: Gains) -> (Scenario, Metrics) {
    let mut s = scenario(PlantKind::Kinematic, speed, Law::Paper, gains);
    s.radius_m = radius;
    let m = metrics(&s);
    (s, m)
}

/// Asserts the last lap's mean joint error is `expected` within 1%.
fn assert_joint_error(m: &Metrics, expected: f64, scene: &str) {
    let off = (m.joint_error_final_rad - expected).abs() / expected;
    assert!(
        off < 0.01,
        "{scene}: {} rad vs {expected} rad ({:.2}% off)",
        m.joint_error_final_rad,
        100.0 * off
    );
}

#[test]
fn pure_p_leaves_a_steady_error_of_omega_over_kp() {
    // The paper's law on the kinematic plant: phi_dot = w - u with u = Kp e, so the joint
    // settles where Kp e = w. Nothing but Eq. 11-15 may move it off that.
    let kp = 0.35;
    for (speed, radius) in CIRCLES {
        let gains = Gains {
            kp,
            ki: 0.0,
            kd: 0.0,
        };
        let (_, m) = paper_circle(speed, radius, gains);
        let scene = format!("{speed} m/s on {radius} m");
        assert_joint_error(&m, speed / radius / kp, &scene);
    }
}

#[test]
fn experimental_gains_leave_omega_over_kp_fading_with_the_slow_integral() {
    // With Ki = 5e-5 the error's slow mode is e = (w / Kp) exp(-Ki t / Kp) after the turn:
    // 1% in 80 s. The last lap's mean error is that curve's mean over the lap.
    let g = Gains::EXPERIMENTAL;
    for (speed, radius) in CIRCLES {
        let (s, m) = paper_circle(speed, radius, g);
        let (end, lap) = (s.duration_s() - s.turn_entry_s(), s.lap_s());
        let rate = g.ki / g.kp;
        let mean_decay = ((-rate * (end - lap)).exp() - (-rate * end).exp()) / (rate * lap);
        let scene = format!("{speed} m/s on {radius} m");
        assert_joint_error(&m, speed / radius / g.kp * mean_decay, &scene);
    }
}

#[test]
fn simulation_gains_hold_the_joint_at_eq_10() {
    // The integral removes the error: the joint settles at Eq. 10's (d1 + d2) / R.
    for (speed, radius) in CIRCLES {
        let (s, m) = paper_circle(speed, radius, Gains::SIMULATION);
        let eq10 = desired::paper_rad(1.0 / radius, &s.params.geometry);
        let off_deg = (m.joint_final_rad - eq10).abs().to_degrees();
        assert!(
            off_deg < 0.01,
            "{speed} m/s on {radius} m: {} rad vs Eq. 10's {eq10} rad ({off_deg:.4} deg off)",
            m.joint_final_rad
        );
    }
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

#[test]
fn halving_the_plant_step_changes_the_metrics_by_less_than_the_tolerance() {
    // Stated tolerances: 0.1 mm on cross-track and radii, 1 mrad on joint angles, 10 ms on the
    // settling time, 1% on the battery energy.
    for plant in [PlantKind::Kinematic, PlantKind::Dynamic] {
        for speed in [0.08, 0.2] {
            let base = scenario(plant, speed, Law::Paper, Gains::SIMULATION);
            let coarse = metrics(&Scenario {
                plant_step_s: Some(1e-3),
                ..base.clone()
            });
            let fine = metrics(&Scenario {
                plant_step_s: Some(5e-4),
                ..base.clone()
            });
            let close = |a: f64, b: f64, tol: f64, what: &str| {
                assert!((a - b).abs() <= tol, "{plant:?} {speed}: {what} {a} vs {b}");
            };
            close(
                coarse.rear_xtrack_max_m,
                fine.rear_xtrack_max_m,
                1e-4,
                "xtrack max",
            );
            close(
                coarse.rear_xtrack_final_m,
                fine.rear_xtrack_final_m,
                1e-4,
                "xtrack final",
            );
            close(
                coarse.front_radius_m.expect("fit"),
                fine.front_radius_m.expect("fit"),
                1e-4,
                "front radius",
            );
            close(
                coarse.rear_radius_m.expect("fit"),
                fine.rear_radius_m.expect("fit"),
                1e-4,
                "rear radius",
            );
            close(coarse.joint_max_rad, fine.joint_max_rad, 1e-3, "joint max");
            close(
                coarse.joint_final_rad,
                fine.joint_final_rad,
                1e-3,
                "joint final",
            );
            close(
                coarse.settle_time_s.unwrap_or(-1.0),
                fine.settle_time_s.unwrap_or(-1.0),
                0.01,
                "settle",
            );
            if let (Some(a), Some(b)) = (coarse.battery_energy_j, fine.battery_energy_j) {
                close(a, b, 0.01 * b.abs(), "energy");
            }
        }
    }
}

#[test]
fn on_the_dynamic_plant_the_rear_converges_and_the_better_laws_spend_less() {
    for speed in [0.08, 0.2] {
        let paper = metrics(&scenario(
            PlantKind::Dynamic,
            speed,
            Law::Paper,
            Gains::SIMULATION,
        ));
        let ff = metrics(&scenario(
            PlantKind::Dynamic,
            speed,
            Law::Feedforward,
            Gains::SIMULATION,
        ));
        let path = metrics(&scenario(
            PlantKind::Dynamic,
            speed,
            Law::Path,
            Gains::SIMULATION,
        ));
        for (name, m) in [("paper", &paper), ("feedforward", &ff), ("path", &path)] {
            assert!(m.settle_time_s.is_some(), "{name} at {speed}: {m:?}");
            assert!(
                m.rear_xtrack_final_m.abs() < 0.002,
                "{name} at {speed}: {m:?}"
            );
            // The rear must not push the front more than 2 cm off its commanded circle.
            assert!(
                m.front_radius_error_m.expect("fit").abs() < 0.02,
                "{name} at {speed}: {m:?}"
            );
            assert!(
                m.joint_max_rad < 0.8 * std::f64::consts::FRAC_PI_4 + 0.2,
                "{name} at {speed}: {m:?}"
            );
        }
        let energy = |m: &Metrics| {
            m.battery_energy_j
                .expect("the dynamic plant meters its battery")
        };
        assert!(
            energy(&ff) < energy(&paper),
            "at {speed}: feedforward {} J vs paper {} J",
            energy(&ff),
            energy(&paper)
        );
        assert!(
            path.rear_xtrack_max_m <= paper.rear_xtrack_max_m,
            "at {speed}"
        );
    }
}
